"""``action_mode="residual_accel"``: the action corrects the acceleration the reference
controller's outer loop tracks. Exactly AGDI at a zero action, exactly AGDI with a shifted
feed-forward at a constant one, the low-pass in between, the runner's record of the command
the env applies, the training interface, and input checks."""

import math

import gymnasium as gym
import numpy as np
import pytest

import quad_gym  # noqa: F401
from quad_gym.baselines.agdi import AGDI
from quad_gym.baselines.rollout import policy_rollout
from quad_gym.envs import layout as L
from quad_gym.envs.batch import compute_peek
from quad_gym.envs.vector_env import QuadAGDIVectorEnv

SCENE = dict(task="helix", wind="paper", randomize="paper", episode_length=1.5)


class ShiftedAGDI:
    """AGDI tracking the reference with a fixed feed-forward shift: what a constant action
    of ``residual_accel`` mode must fly (reference controller interface)."""

    def __init__(self, vehicle, dt, num_envs, shift, scale=2.0):
        self.agdi = AGDI(vehicle=vehicle, dt=dt, num_envs=num_envs)
        self.shift = scale * np.asarray(shift, dtype=np.float64)

    def reset(self, mask=None):
        self.agdi.reset(mask)

    def compute(self, measured, reference):
        ref = reference.copy()
        ref[:, L.REF_ACC] += self.shift[:3]
        ref[:, L.REF_YAW_ACC] += self.shift[3]
        return self.agdi.compute(measured, ref)


def _fly(actions, n=3, seed=5, **kw):
    env = QuadAGDIVectorEnv(num_envs=n, **{**SCENE, **kw})
    obs, _ = env.reset(seed=seed)
    states, rewards, obs_rows = [], [], [obs]
    for a in actions:
        obs, r, *_ = env.step(a)
        states.append(env.batch.state.copy())
        rewards.append(r)
        obs_rows.append(obs)
    return np.array(states), np.array(rewards), obs_rows, env


def test_a_zero_action_flies_exactly_the_agdi_episode_of_residual_mode():
    zeros = np.zeros((120, 3, 4))
    s_acc, r_acc, o_acc, env = _fly(zeros, action_mode="residual_accel")
    s_res, r_res, o_res, _ = _fly(zeros, action_mode="residual")
    assert np.array_equal(s_acc, s_res) and np.array_equal(r_acc, r_res)
    assert env.single_observation_space.shape == (L.OBS_SIZE,)  # no reference-command entries
    for a, b in zip(o_acc, o_res):
        assert np.array_equal(a, b[:, :L.OBS_SIZE])


def test_a_constant_action_is_agdi_with_the_feed_forward_shifted_by_scale_times_the_action():
    shift = np.array([0.4, -0.3, 0.2, 0.5])
    acts = np.tile(shift, (120, 3, 1))
    s_acc, *_ = _fly(acts, action_mode="residual_accel", residual_accel_scale=1.5)
    shifted = lambda vehicle, dt, num_envs: ShiftedAGDI(vehicle, dt, num_envs, shift, scale=1.5)  # noqa: E731
    s_ref, *_ = _fly(np.zeros((120, 3, 4)), action_mode="residual", reference_controller=shifted)
    s_zero, *_ = _fly(np.zeros((120, 3, 4)), action_mode="residual_accel")
    assert np.array_equal(s_acc, s_ref)
    assert np.abs(s_acc[:, :, 0:3] - s_zero[:, :, 0:3]).max() > 0.02  # the correction moves the vehicle (PD holds it to cm)


def test_the_low_pass_filters_the_correction_before_it_shapes_the_reference():
    tau, dt = 0.05, 0.01
    alpha = math.exp(-dt / tau)
    env = QuadAGDIVectorEnv(num_envs=2, action_mode="residual_accel", action_time_constant=tau, **SCENE)
    env.reset(seed=2)
    target = np.array([[0.5, -0.5, 0.25, 0.0]] * 2)
    for k in range(1, 6):
        u = env.batch.applied_actions(target)
        np.testing.assert_allclose(u, target * (1.0 - alpha ** k), rtol=1e-12)  # from the zero (hover) action
        ref_before = env.batch.info[:, L.INFO_REF].copy()
        shaped = env.batch.shaped_reference(u)
        np.testing.assert_array_equal(shaped[:, L.REF_ACC], ref_before[:, L.REF_ACC] + 2.0 * u[:, :3])
        np.testing.assert_array_equal(shaped[:, L.REF_POS], ref_before[:, L.REF_POS])
        obs, *_ = env.step(target)
        np.testing.assert_allclose(obs[:, L.OBS_PREV_ACTION], u, atol=1e-7)  # float32 observation


def test_peek_computes_the_command_without_advancing_the_controller():
    env = QuadAGDIVectorEnv(num_envs=2, action_mode="residual_accel", **SCENE)
    env.reset(seed=0)
    a = np.array([[0.3, 0.1, -0.2, 0.4], [-0.6, 0.2, 0.0, 0.0]])
    for _ in range(30):
        env.step(a)
    twin = QuadAGDIVectorEnv(num_envs=2, action_mode="residual_accel", **SCENE)
    twin.reset(seed=0)
    for _ in range(30):
        twin.step(a)
    peeked = env.batch.accel_residual_command(a, peek=True)
    peeked_again = compute_peek(env.batch.controller, np.ascontiguousarray(env.batch.info[:, L.INFO_MEASURED]),
                                env.batch.shaped_reference(a))
    np.testing.assert_array_equal(peeked, peeked_again)
    env.step(a)
    twin.step(a)
    assert np.array_equal(env.batch.state, twin.batch.state)
    np.testing.assert_array_equal(env.batch.base_cmd, peeked)  # the command the step flew


def test_the_runner_records_the_command_the_env_applies():
    kw = dict(SCENE, action_mode="residual_accel", action_time_constant=0.03, plant_overrides={"motor_tau": 0.0},
              randomize="none")
    rng = np.random.default_rng(1)
    table = rng.uniform(-1, 1, (200, 2, 4))
    calls = iter(range(10 ** 6))
    r = policy_rollout(lambda obs: table[next(calls)], [3, 4], kw)
    # Replay: the rotor command of each step is the one the env's batch flew.
    env = QuadAGDIVectorEnv(num_envs=2, **kw)
    env.reset(seed=3)
    flown = []
    for k in range(r.omega_cmd.shape[0] - 1):
        env.step(table[k])
        flown.append(env.batch.base_cmd.copy())
    assert r.omega_cmd.shape == (151, 2, 4)
    np.testing.assert_array_equal(r.omega_cmd[:-1], np.array(flown))


def test_non_finite_actions_are_refused_before_the_controller_runs():
    env = QuadAGDIVectorEnv(num_envs=2, action_mode="residual_accel", **SCENE)
    env.reset(seed=0)
    before = {k: v.copy() for k, v in vars(env.batch.controller).items() if isinstance(v, np.ndarray)}
    state = env.batch.state.copy()
    with pytest.raises(ValueError, match=r"actions\[1\] must be finite"):
        env.step(np.array([[0.0] * 4, [0.0, np.nan, 0.0, 0.0]]))
    assert np.array_equal(env.batch.state, state)
    for k, v in before.items():
        assert np.array_equal(getattr(env.batch.controller, k), v), k


def test_checkers_pass_and_the_single_env_matches_the_batch():
    import warnings

    from gymnasium.utils.env_checker import check_env

    env = gym.make("QuadAGDI-v0", action_mode="residual_accel", **SCENE)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped)
    venv = QuadAGDIVectorEnv(num_envs=2, action_mode="residual_accel", **SCENE)
    obs_v, _ = venv.reset(seed=8)
    single = gym.make("QuadAGDI-v0", action_mode="residual_accel", **SCENE)
    obs_s, _ = single.reset(seed=9)
    assert np.array_equal(obs_v[1], obs_s)
    rng = np.random.default_rng(0)
    for _ in range(40):
        a = rng.uniform(-1, 1, (2, 4)).astype(np.float32)
        obs_v, r_v, *_ = venv.step(a)
        obs_s, r_s, *_ = single.step(a[1])
        assert np.array_equal(obs_v[1], obs_s) and r_v[1] == r_s


@pytest.mark.parametrize("value", [0, -1.0, 25.0, float("nan"), "2", True])
def test_a_bad_accel_scale_is_a_named_error_at_construction(value):
    with pytest.raises(ValueError, match=r"residual_accel_scale must be a finite number in \(0, 20\] m/s\^2"):
        gym.make("QuadAGDI-v0", action_mode="residual_accel", residual_accel_scale=value)


def test_training_config_maps_accel_to_the_env_mode_and_refuses_what_it_cannot_do():
    from quad_gym.train.config import TrainConfig

    cfg = TrainConfig(residual=True, action_mode="accel", residual_accel_scale=3.0, task="helix")
    kw = cfg.env_kwargs_list()[0]
    assert kw["action_mode"] == "residual_accel" and kw["residual_accel_scale"] == 3.0
    assert "residual_accel_scale" not in TrainConfig(residual=True, task="helix").env_kwargs_list()[0]
    assert TrainConfig(action_mode="residual_accel", task="helix").residual  # the env's name normalises too
    with pytest.raises(ValueError, match="action_mode.*needs residual=True"):
        TrainConfig(action_mode="accel")
    assert TrainConfig(residual=True, action_mode="accel", chatter_penalty=0.1).chatter_penalty == 0.1
    with pytest.raises(ValueError, match="residual_accel_scale"):
        TrainConfig(residual=True, action_mode="accel", residual_accel_scale=0.0)
    with pytest.raises(ValueError, match="residual_accel_scale must be a finite number in"):
        TrainConfig(residual=True, action_mode="accel", residual_accel_scale=50.0)


def test_the_residual_penalty_reads_the_applied_correction():
    from quad_gym.train.vec_env import QuadSB3VecEnv, ResidualPenaltyWrapper

    make = lambda: QuadSB3VecEnv(QuadAGDIVectorEnv(num_envs=2, action_mode="residual_accel",  # noqa: E731
                                                   autoreset_mode="SameStep", **SCENE))
    raw, wrapped = make(), ResidualPenaltyWrapper(make(), weight=0.5)
    raw.seed(0), wrapped.seed(0)
    raw.reset(), wrapped.reset()
    a = np.array([[0.5, -1.0, 0.0, 0.2]] * 2, dtype=np.float32)
    np.testing.assert_allclose(raw.step(a)[1] - wrapped.step(a)[1], 0.5 * np.mean(a[0].astype(np.float64) ** 2),
                               rtol=1e-5)


def test_the_chatter_penalty_reads_the_command_each_part_of_a_task_mix_flew():
    from quad_gym import X4_FLYER
    from quad_gym.train.vec_env import ChatterPenaltyWrapper, QuadSB3VecEnv

    def make():
        parts = [QuadAGDIVectorEnv(num_envs=k, action_mode="residual_accel", autoreset_mode="SameStep",
                                   **dict(SCENE, task=task, episode_length=0.05))
                 for k, task in ((2, "helix"), (1, "hover"))]
        return QuadSB3VecEnv(parts)

    raw, wrapped = make(), ChatterPenaltyWrapper(make(), weight=0.7)
    raw.seed(3), wrapped.seed(3)
    raw.reset(), wrapped.reset()
    batches = [p.batch for p in wrapped.venv.parts]
    lo, hi = X4_FLYER.omega_min, X4_FLYER.omega_max
    rng = np.random.default_rng(2)
    prev, fresh, ends = np.zeros((3, 4)), np.ones(3, dtype=bool), 0
    for _ in range(12):  # every 5th step ends the episodes (0.05 s): the next first step is not penalised
        a = rng.uniform(-1, 1, (3, 4)).astype(np.float32)
        r_raw = raw.step(a)[1]
        _, r_wrapped, dones, _ = wrapped.step(a)
        w = np.concatenate([b.base_cmd for b in batches])
        u = np.clip(2.0 * (w - lo) / (hi - lo) - 1.0, -1.0, 1.0)
        expected = np.where(fresh, 0.0, 0.7 * 0.5 * (hi - lo) * np.mean(np.abs(u - prev), axis=1))
        np.testing.assert_allclose(r_raw - r_wrapped, expected, rtol=1e-4, atol=1e-5)
        prev, fresh = u, np.asarray(dones, dtype=bool)
        ends += int(fresh.sum())
    assert ends == 6 and expected.max() > 0.1  # two episode ends per env, and real penalties
