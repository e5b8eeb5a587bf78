"""examples/cleanrl_ppo.py runs a few PPO iterations on the native vector env (NEXT_STEP)."""

import importlib.util
import math
import sys
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.slow  # trains, runs Ray or spawns Pythons: the slow tier

pytest.importorskip("torch")

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "cleanrl_ppo.py"


def _load():
    spec = importlib.util.spec_from_file_location("cleanrl_ppo", EXAMPLE)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses look their module up there
    spec.loader.exec_module(mod)
    return mod


def test_cleanrl_ppo_runs_a_few_iterations_and_masks_the_reset_steps(capsys):
    ppo = _load()
    args = ppo.Args(num_envs=16, num_steps=32, total_timesteps=16 * 32 * 2, update_epochs=1, num_minibatches=2,
                    env_kwargs=dict(task="hover", wind="light_turbulence", randomize="uniform15",
                                    episode_length=0.2))  # 20-step episodes: resets in every rollout
    stats = ppo.train(args)
    assert stats["iteration"] == 2 and stats["global_step"] == 1024
    assert stats["episodes"] >= 16  # RecordEpisodeStatistics saw NEXT_STEP episodes end
    # Every episode end is followed by one reset step that is not a transition (masked out).
    assert 0.8 < stats["valid_fraction"] < 1.0
    for key in ("value_loss", "policy_loss", "approx_kl", "sps"):
        assert math.isfinite(stats[key]), key
    assert "iter 2/2" in capsys.readouterr().out


def test_cleanrl_ppo_command_line_maps_to_args():
    ppo = _load()
    args = ppo.parse_args(["--num-envs", "8", "--no-anneal-lr", "--target-kl", "0.02"])
    assert args.num_envs == 8 and args.anneal_lr is False and args.target_kl == 0.02
    assert args.env_kwargs == ppo.Args().env_kwargs and isinstance(args.learning_rate, float)
    assert np.isclose(args.learning_rate, 3e-4)
