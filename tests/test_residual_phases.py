"""scripts/residual_phases.py: its error is the bench metric's, and AGDI's RMSE over the metric
window is the one the bench records for the same episode."""

import types

import numpy as np
import pytest

pytest.importorskip("torch")


def test_position_error_is_the_distance_to_the_reference(load_script):
    mod = load_script("residual_phases")
    measured = np.zeros((2, 1, 12))
    measured[1, 0, 0:3] = [3.0, 4.0, 0.0]
    reference = np.zeros((2, 1, 20))
    reference[:, 0, 0:3] = [0.0, 0.0, 12.0]
    e = mod.position_error(types.SimpleNamespace(measured=measured, reference=reference))
    np.testing.assert_allclose(e, [[12.0], [13.0]])


def test_agdi_window_rmse_is_the_bench_record_and_the_policy_flies_every_step(load_script):
    from quad_gym.baselines.rollout import run_episodes
    from quad_gym.bench.scenarios import SCENARIOS
    from quad_gym.metrics import rmse
    from quad_gym.train.config import VALIDATION_SEED_BASE

    mod = load_script("residual_phases")
    sc = SCENARIOS["hover_gusts"]
    t, e_pol, e_agdi, actions = mod.fly(mod.ROOT / "train/policies/ppo_residual_agdi/seed0", "hover_gusts", 1)
    record = run_episodes("agdi", dict(episode_length=sc.length, **sc.env), [VALIDATION_SEED_BASE], skip=sc.skip)
    assert rmse(e_agdi[t >= sc.skip].ravel()) == pytest.approx(record.records[0]["position_rmse"], rel=1e-12)
    assert e_pol.shape == e_agdi.shape == (len(t), 1)
    assert actions.shape[1:] == (1, 4) and len(actions) >= len(t) - 1 and np.isfinite(actions).all()
    assert mod.main(["--scenario", "hover_gusts", "--episodes", "1"]) == 0
    with pytest.raises(SystemExit):
        mod.main(["--episodes", "0"])
