"""The native vector env's three Gymnasium autoreset modes, bit for bit against
``SyncVectorEnv`` over single ``QuadAGDI-v0`` envs in the same mode (the equivalence
Gymnasium's own tests/vector/test_autoreset_mode.py defines), plus ``max_episode_steps``."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.envs.registration import registry
from gymnasium.vector import AutoresetMode
from gymnasium.wrappers import vector as vw

import quad_gym  # noqa: F401  (registers QuadAGDI-v0)
from quad_gym.envs.vector_env import QuadAGDIVectorEnv
from quad_gym.vehicle import PARAM_NAMES, X4_FLYER

HOVER = 2.0 * (X4_FLYER.hover_omega - X4_FLYER.omega_min) / (X4_FLYER.omega_max - X4_FLYER.omega_min) - 1.0
INFO_KEYS = ("position", "velocity", "euler", "body_rates", "rotor_speeds", "wind", "time", "tilt")
MODES = [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP, AutoresetMode.DISABLED]
CASES = [
    pytest.param(dict(task="hover", wind="moderate_turbulence", randomize="uniform15", initial_noise=0.3,
                      episode_length=0.25), id="hover"),
    pytest.param(dict(task="hover", wind="paper", randomize="uniform15", episode_length=0.2, action_mode="residual"),
                 id="residual"),
    pytest.param(dict(task="hover", wind="paper", randomize="uniform15", episode_length=0.2,
                      action_mode="residual_accel"), id="residual_accel"),
]


def _native(n, mode, **kw):
    return gym.make_vec("QuadAGDI-v0", num_envs=n, vectorization_mode="vector_entry_point", autoreset_mode=mode, **kw)


def _sync(n, mode, **kw):
    return gym.make_vec("QuadAGDI-v0", num_envs=n, vectorization_mode="sync",
                        vector_kwargs={"autoreset_mode": mode}, **kw)


def _actions(rng, n):
    """Hover plus noise, and now and then a hard push that ends the episode early."""
    a = HOVER + rng.normal(0.0, 0.08, (n, 4))
    crash = rng.random(n) < 0.05
    a[crash] = rng.choice([-1.0, 1.0], (crash.sum(), 4)) * 1.5
    return a


def _assert_infos_match(native, sync, rows):
    """The native env's info arrays equal SyncVectorEnv's where Sync reports the env."""
    for key in INFO_KEYS:
        for i in rows:
            assert sync[f"_{key}"][i]
            assert np.array_equal(native[key][i], sync[key][i]), key
    if "params" in sync:
        for i in rows:
            if sync["_params"][i]:
                assert native["_params_true"][i]
                true = [sync["params"]["true"][k][i] for k in PARAM_NAMES]
                assert np.array_equal(native["params_true"][i], true)


@pytest.mark.parametrize("mode", MODES, ids=[m.value for m in MODES])
@pytest.mark.parametrize("case", [c.values[0] for c in CASES], ids=[c.id for c in CASES])
def test_every_autoreset_mode_replays_sync_vector_env_bit_for_bit(mode, case):
    n, seed = 3, 11
    nat, syn = _native(n, mode, **case), _sync(n, mode, **case)
    assert nat.metadata["autoreset_mode"] == syn.metadata["autoreset_mode"] == mode
    assert nat.unwrapped.autoreset_mode == mode
    o1, i1 = nat.reset(seed=seed)
    o2, i2 = syn.reset(seed=seed)
    assert np.array_equal(o1, o2)
    _assert_infos_match(i1, i2, range(n))
    rng = np.random.default_rng(5)
    ends = resets = 0
    for _ in range(60):
        a = _actions(rng, n)
        o1, r1, te1, tr1, i1 = nat.step(a)
        o2, r2, te2, tr2, i2 = syn.step(a)
        assert np.array_equal(o1, o2) and np.array_equal(r1, r2)
        assert np.array_equal(te1, te2) and np.array_equal(tr1, tr2)
        _assert_infos_match(i1, i2, range(n))
        done = te1 | tr1
        ends += int(done.sum())
        if mode == AutoresetMode.SAME_STEP:
            assert ("final_obs" in i1) == ("final_obs" in i2) == done.any()
            for i in np.flatnonzero(done):
                assert np.array_equal(i1["final_obs"][i], i2["final_obs"][i])
                for key in INFO_KEYS:
                    assert np.array_equal(i1["final_info"][key][i], i2["final_info"][key][i]), key
        else:
            assert "final_obs" not in i1
        if mode == AutoresetMode.NEXT_STEP and "_params" in i2:
            resets += int(i2["_params"].sum())
        if mode == AutoresetMode.DISABLED and done.any():
            # Gymnasium's partial reset; the mask's envs only, seeded s + i like a full reset.
            o1, i1 = nat.reset(seed=100, options={"reset_mask": done.copy()})
            o2, i2 = syn.reset(seed=[100 + i for i in range(n)], options={"reset_mask": done.copy()})
            assert np.array_equal(o1, o2)
            _assert_infos_match(i1, i2, np.flatnonzero(done))
            assert np.array_equal(i1["_params_true"], done)
            resets += int(done.sum())
    assert ends >= 4
    if mode != AutoresetMode.SAME_STEP:
        assert resets >= 3


def test_default_mode_is_gymnasiums_next_step():
    env = gym.make_vec("QuadAGDI-v0", num_envs=2, vectorization_mode="vector_entry_point")
    assert env.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP == env.unwrapped.autoreset_mode
    # Per instance: another mode does not change the class or other instances.
    other = QuadAGDIVectorEnv(2, autoreset_mode="SameStep")
    assert other.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    assert QuadAGDIVectorEnv.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    assert env.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP


@pytest.mark.parametrize("bad", ["same_step", 3, None])
def test_unknown_autoreset_mode_is_a_named_value_error(bad):
    with pytest.raises(ValueError, match="autoreset_mode"):
        QuadAGDIVectorEnv(2, autoreset_mode=bad)


def test_disabled_mode_refuses_to_step_an_ended_env_and_checks_the_mask():
    env = QuadAGDIVectorEnv(2, autoreset_mode=AutoresetMode.DISABLED, task="hover", wind=None, episode_length=0.02)
    env.reset(seed=0)
    _, _, te, tr, _ = env.step(np.zeros((2, 4)))
    _, _, te, tr, _ = env.step(np.zeros((2, 4)))
    assert (te | tr).all()
    with pytest.raises(RuntimeError, match="reset_mask"):
        env.step(np.zeros((2, 4)))
    for mask in (np.array([1, 0]), np.zeros(2, bool), np.ones(3, bool)):
        with pytest.raises(ValueError, match="reset_mask"):
            env.reset(options={"reset_mask": mask})
    env.reset(options={"reset_mask": np.array([True, False])})
    with pytest.raises(RuntimeError, match=r"\[1\]"):
        env.step(np.zeros((2, 4)))
    env.reset(options={"reset_mask": np.array([False, True])})
    env.step(np.zeros((2, 4)))


def test_next_step_mode_ignores_the_actions_of_the_envs_it_resets():
    env = QuadAGDIVectorEnv(2, task="hover", wind=None, episode_length=0.02)
    env.reset(seed=0)
    env.step(np.zeros((2, 4)))
    _, _, _, tr, _ = env.step(np.zeros((2, 4)))
    assert tr.all()
    # A NaN action for an env being reset is ignored (Gymnasium ignores it too).
    obs, rew, te, tr, infos = env.step(np.full((2, 4), np.nan))
    assert not (te | tr).any() and np.all(rew == 0.0) and np.all(infos["time"] == 0.0)
    assert infos["_params_true"].all()


@pytest.mark.parametrize("mode", MODES, ids=[m.value for m in MODES])
def test_max_episode_steps_truncates_like_gym_make_time_limit(mode):
    kw = dict(task="hover", wind="paper", randomize="uniform15", max_episode_steps=4)
    nat, syn = _native(2, mode, **kw), _sync(2, mode, **kw)
    o1, _ = nat.reset(seed=3)
    o2, _ = syn.reset(seed=3)
    truncations = 0
    for _ in range(10):
        a = np.full((2, 4), HOVER)
        o1, r1, te1, tr1, _ = nat.step(a)
        o2, r2, te2, tr2, _ = syn.step(a)
        assert np.array_equal(o1, o2) and np.array_equal(r1, r2)
        assert np.array_equal(te1, te2) and np.array_equal(tr1, tr2)
        truncations += int(tr1.sum())
        if mode == AutoresetMode.DISABLED and tr1.any():
            nat.reset(options={"reset_mask": tr1.copy()})
            syn.reset(options={"reset_mask": tr1.copy()})
    assert truncations >= 2


def test_registered_max_episode_steps_is_honoured_by_make_vec():
    env_id = "QuadAGDITest-v0"
    gym.register(env_id, entry_point="quad_gym.envs.quad_env:QuadAGDIEnv",
                 vector_entry_point="quad_gym.envs.vector_env:QuadAGDIVectorEnv", max_episode_steps=3)
    try:
        env = gym.make_vec(env_id, num_envs=2, vectorization_mode="vector_entry_point", task="hover")
        assert env.unwrapped.max_episode_steps == 3
        env.reset(seed=0)
        trunc = [env.step(np.full((2, 4), HOVER))[3].all() for _ in range(3)]
        assert trunc == [False, False, True]
    finally:
        del registry[env_id]


@pytest.mark.parametrize("bad", [0, -1, 2.5, "3", True])
def test_max_episode_steps_is_validated(bad):
    with pytest.raises(ValueError, match="max_episode_steps"):
        QuadAGDIVectorEnv(2, max_episode_steps=bad)


def test_gymnasium_vector_observation_wrappers_run_on_next_step():
    env = gym.make_vec("QuadAGDI-v0", num_envs=4, vectorization_mode="vector_entry_point",
                       task="hover", episode_length=0.05)
    env = vw.FlattenObservation(env)
    env = vw.TransformObservation(env, lambda o: np.clip(o, -5, 5), env.observation_space)
    env = vw.NormalizeObservation(env)
    env = vw.RecordEpisodeStatistics(env)
    obs, _ = env.reset(seed=0)
    episodes = 0
    for _ in range(12):
        obs, rew, te, tr, infos = env.step(np.full((4, 4), HOVER))
        assert obs.shape == (4, 30) and np.all(np.isfinite(obs))
        episodes += int(infos.get("_episode", np.zeros(4, bool)).sum())
    assert episodes == 8  # 5-step episodes, reset on the 6th: two per env in 12 steps
