"""``info_format="numeric"``: numbers only, the same keys at every call, in both envs."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import data_equivalence
from gymnasium.vector import AutoresetMode, SyncVectorEnv

import quad_gym  # noqa: F401  (registers QuadAGDI-v0)
from quad_gym.envs.info import INFO_FORMATS, NON_NUMERIC_KEYS
from quad_gym.envs.layout import REASONS
from quad_gym.envs.quad_env import QuadAGDIEnv
from quad_gym.envs.vector_env import QuadAGDIVectorEnv
from quad_gym.vehicle import NUM_FIELDS
from tests.test_vector_env import _actions

# Ends episodes within the test's 40 steps (flips, boxes left, crashes).
KW = dict(task="waypoints", wind="gusts", randomize="uniform15", max_tilt_deg=3, max_position_error=0.3)


def _native(n, mode, **kw):
    return gym.make_vec("QuadAGDI-v0", num_envs=n, vectorization_mode="vector_entry_point", autoreset_mode=mode, **kw)


def _is_numeric(value):
    """A numpy number or numeric array (TorchRL reads every value's ``dtype``)."""
    return isinstance(value, (np.number, np.bool_, np.ndarray)) and value.dtype.kind in "biuf"


def test_numeric_format_keeps_the_numeric_twins_of_what_it_drops():
    _, infos = _native(3, "SameStep").reset(seed=0)
    _, numeric = _native(3, "SameStep", info_format="numeric").reset(seed=0)
    assert set(numeric) == set(infos) - {"reference", "_reference", "termination", "_termination"}
    assert np.array_equal(numeric["reference_vector"], infos["reference_vector"])
    assert [REASONS[c] for c in numeric["termination_code"]] == list(infos["termination"])
    assert np.array_equal(numeric["params_true"], infos["params_true"])


def test_single_env_numeric_info_has_the_same_numeric_keys_at_every_step():
    env = gym.make("QuadAGDI-v0", info_format="numeric", **KW)
    _, first = env.reset(seed=1)
    _, default = gym.make("QuadAGDI-v0", **KW).reset(seed=1)
    assert set(first) == set(default) - set(NON_NUMERIC_KEYS)
    assert np.array_equal(first["params_true"], default["params_true"])
    assert first["params_true"].shape == (NUM_FIELDS,) and all(_is_numeric(v) for v in first.values())
    for _ in range(5):
        *_, info = env.step(np.zeros(4))
        assert set(info) == set(first) and all(_is_numeric(v) for v in info.values())
        # params_true at a step: the plant of the episode in progress, as drawn at reset
        assert np.array_equal(info["params_true"], first["params_true"])


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_numeric_infos_of_the_native_vector_env_equal_gymnasiums_over_the_single_env(mode):
    """Gymnasium's vector env over the single env is what TorchRL's ``GymEnv(num_envs=N)`` builds:
    key for key, dtype for dtype, value for value, episode ends included (``final_info``: the
    ended envs' rows, the only ones SyncVectorEnv fills and masks)."""
    n = 4
    venv = _native(n, mode, info_format="numeric", **KW)
    sync = SyncVectorEnv([lambda: gym.make("QuadAGDI-v0", info_format="numeric", **KW) for _ in range(n)],
                         autoreset_mode=mode)
    r1, r2 = venv.reset(seed=2), sync.reset(seed=2)
    assert data_equivalence(r1, r2, exact=True)
    rng = np.random.default_rng(0)
    ended = 0
    for _ in range(40):
        a = _actions(rng, n)
        s1, s2 = venv.step(a), sync.step(a)
        infos, f1, f2 = s1[4], s1[4].pop("final_info", None), s2[4].pop("final_info", None)
        assert data_equivalence(s1, s2, exact=True)
        if f2 is not None:
            ended_now = s2[4]["_final_info"]
            assert set(f1) == set(f2) and ended_now.any()
            for key in (k for k in f2 if not k.startswith("_")):
                assert f1[key].dtype == f2[key].dtype and np.array_equal(f1[key][ended_now], f2[key][ended_now]), key
        assert set(infos) >= {"params_true", "_params_true"} and infos["_params_true"].all()
        assert all(_is_numeric(v) for k, v in infos.items() if k != "final_obs")
        ended += int((s1[2] | s1[3]).sum())
    assert ended >= 2


@pytest.mark.parametrize("cls", [QuadAGDIEnv, QuadAGDIVectorEnv])
def test_bad_info_format_is_a_value_error_naming_the_allowed_values(cls):
    with pytest.raises(ValueError, match=r"info_format must be one of \['gymnasium', 'numeric'\], got 'tensor'"):
        cls(info_format="tensor")
    assert INFO_FORMATS[0] == "gymnasium" and cls().config.info_format == "gymnasium"
