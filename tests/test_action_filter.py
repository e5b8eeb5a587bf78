"""The action low-pass (``action_time_constant``): closed form, one definition for the env,
the runner's applied-command record and the penalty wrappers, and input checks."""

import math

import gymnasium as gym
import numpy as np
import pytest

import quad_gym  # noqa: F401
from quad_gym.baselines.rollout import policy_rollout
from quad_gym import X4_FLYER
from quad_gym.envs import layout as L
from quad_gym.envs.vector_env import QuadAGDIVectorEnv

CALM = dict(task="hover", wind="none", randomize="none")


@pytest.mark.parametrize("mode", ["rotors", "wrench", "residual"])
def test_a_constant_action_is_approached_as_the_first_order_step_response(mode):
    tau, dt = 0.05, 0.01
    env = gym.make("QuadAGDI-v0", action_mode=mode, action_time_constant=tau, episode_length=1.0, **CALM)
    obs, _ = env.reset(seed=0)
    u0 = obs[L.OBS_PREV_ACTION].astype(np.float64)  # the hover action (residual: zero)
    target = np.array([0.3, -0.2, 0.1, -0.05]) + (0.0 if mode == "residual" else u0)
    alpha = math.exp(-dt / tau)
    for k in range(1, 21):
        obs, *_ = env.step(target.astype(np.float32))
        expected = target + (u0 - target) * alpha ** k
        np.testing.assert_allclose(obs[L.OBS_PREV_ACTION], expected, atol=2e-7)  # float32 observation


def flown_rows(actions, **env_kwargs) -> list:
    """The observations and rewards of a random-task vector env (seed 7) flying ``actions`` (T, N, 4)."""
    env = QuadAGDIVectorEnv(num_envs=actions.shape[1], task="random", **env_kwargs)
    obs, _ = env.reset(seed=7)
    rows = [obs]
    for a in actions:
        obs, r, *_ = env.step(a)
        rows += [obs, r]
    return rows


def test_off_by_default_and_zero_is_the_unfiltered_env_bit_for_bit():
    actions = np.random.default_rng(3).uniform(-1.3, 1.3, (40, 4, 4))
    for x, y in zip(flown_rows(actions), flown_rows(actions, action_time_constant=0.0)):
        assert np.array_equal(x, y)


def test_the_filter_state_is_the_observed_previous_action_and_restarts_at_hover():
    env = QuadAGDIVectorEnv(num_envs=2, action_time_constant=0.03, autoreset_mode="SameStep", task="hover",
                            episode_length=0.1, **{k: v for k, v in CALM.items() if k != "task"})
    obs, _ = env.reset(seed=1)
    hover = env.batch.hover_action
    np.testing.assert_array_equal(env.batch.prev_action, np.tile(hover, (2, 1)))
    rng = np.random.default_rng(0)
    for _ in range(10):  # the 10th step ends the episodes (0.1 s)
        a = rng.uniform(-1, 1, (2, 4))
        expected = env.batch.applied_actions(np.clip(a, -1, 1))
        obs, r, term, trunc, info = env.step(a)
    assert trunc.all()
    np.testing.assert_array_equal(info["final_obs"][0][L.OBS_PREV_ACTION], expected[0].astype(np.float32))
    np.testing.assert_array_equal(obs[:, L.OBS_PREV_ACTION], np.tile(hover, (2, 1)).astype(np.float32))


def test_the_runner_records_the_filtered_command_the_env_applies():
    # rotors mode, no motor lag: the rotor state after a step is the applied command itself
    kw = dict(CALM, action_mode="rotors", action_time_constant=0.04, episode_length=0.3)
    rng = np.random.default_rng(5)
    table = rng.uniform(-0.2, 0.9, (40, 2, 4))
    calls = iter(range(10 ** 6))
    r = policy_rollout(lambda obs: table[next(calls)], [0, 1], kw)
    sent = np.clip(table[: r.omega_cmd.shape[0] - 1], -1, 1)
    u = np.empty_like(sent)
    prev = np.tile(QuadAGDIVectorEnv(num_envs=1, **kw).batch.hover_action, (2, 1))
    alpha = math.exp(-0.01 / 0.04)
    for k in range(len(sent)):
        prev = u[k] = alpha * prev + (1.0 - alpha) * sent[k]
    lo, hi = X4_FLYER.omega_min, X4_FLYER.omega_max
    applied = lo + 0.5 * (u + 1.0) * (hi - lo)
    np.testing.assert_allclose(r.omega_cmd[:-1], applied, rtol=1e-12)
    np.testing.assert_allclose(r.rotor_speeds[1:], applied, rtol=1e-9)


def test_the_chatter_penalty_reads_the_filtered_command():
    from quad_gym.train.vec_env import ChatterPenaltyWrapper, QuadSB3VecEnv

    tau = 0.05
    alpha = math.exp(-0.01 / tau)
    make = lambda: QuadSB3VecEnv(QuadAGDIVectorEnv(num_envs=2, action_mode="rotors", action_time_constant=tau,  # noqa: E731
                                                   autoreset_mode="SameStep", **CALM))
    raw, wrapped = make(), ChatterPenaltyWrapper(make(), weight=1.0)
    raw.seed(0), wrapped.seed(0)
    raw.reset(), wrapped.reset()
    bang = np.array([[1.0, -1.0, 1.0, -1.0]] * 2, dtype=np.float32)
    hover = raw.get_attr("batch", indices=[0])[0].hover_action
    u1 = alpha * hover + (1 - alpha) * bang[0]
    u2 = alpha * u1 - (1 - alpha) * bang[0]
    for a in (bang, -bang):  # the first step of an episode is not penalised
        r_raw = raw.step(a)[1]
        r_wrapped = wrapped.step(a)[1]
    half_range = 0.5 * (X4_FLYER.omega_max - X4_FLYER.omega_min)
    np.testing.assert_allclose(r_raw - r_wrapped, half_range * np.mean(np.abs(u2 - u1)), rtol=1e-5)
    assert half_range * np.mean(np.abs(u2 - u1)) < 0.6 * 2 * half_range  # a fraction of the unfiltered switch


@pytest.mark.parametrize("value", [-0.01, 1.5, float("nan"), "0.1", True])
def test_a_bad_time_constant_is_a_named_error_at_construction(value):
    with pytest.raises(ValueError, match=r"action_time_constant must be a finite number in \[0, 1\] s"):
        gym.make("QuadAGDI-v0", action_time_constant=value)


def test_controllers_refuse_a_filter_their_recorded_command_would_not_match():
    from quad_gym.baselines.rollout import run_episodes

    with pytest.raises(ValueError, match="action_time_constant must be 0 for a controller"):
        run_episodes("agdi", dict(CALM, action_time_constant=0.02, episode_length=0.1), [0])


# -- two stages (action_filter_order=2) ------------------------------------------------------


@pytest.mark.parametrize("mode", ["rotors", "residual", "residual_accel"])
def test_two_stages_follow_the_closed_form_and_the_first_stage_is_observed(mode):
    tau, dt = 0.1, 0.01
    env = gym.make("QuadAGDI-v0", action_mode=mode, action_time_constant=tau, action_filter_order=2,
                   episode_length=1.0, **CALM)
    obs, _ = env.reset(seed=0)
    base = 34 if mode == "residual" else 30
    assert obs.shape == (base + 4,) and env.observation_space.shape == (base + 4,)
    u0 = obs[L.OBS_PREV_ACTION].astype(np.float64)  # the hover action (residuals: zero)
    np.testing.assert_array_equal(obs[base:], obs[L.OBS_PREV_ACTION])  # both stages start there
    target = u0 + np.array([0.3, -0.2, 0.1, -0.05])
    alpha = math.exp(-dt / tau)
    for k in range(1, 21):
        obs, *_ = env.step(target.astype(np.float32))
        # two cascaded first-order stages from rest: 1 - a^k - k (1 - a) a^k of the step
        np.testing.assert_allclose(obs[L.OBS_PREV_ACTION], target + (u0 - target) * (alpha ** k + k * (1 - alpha) * alpha ** k),
                                   atol=2e-7)
        np.testing.assert_allclose(obs[base:], target + (u0 - target) * alpha ** k, atol=2e-7)


def test_two_stages_attenuate_white_noise_far_more_than_one():
    rng = np.random.default_rng(0)
    noise = rng.uniform(-1, 1, (400, 1, 4))
    steps = {}
    for order in (1, 2):
        env = QuadAGDIVectorEnv(num_envs=1, action_mode="residual_accel", action_time_constant=0.2,
                                action_filter_order=order, **CALM)
        env.reset(seed=0)
        prev, total = np.zeros(4), 0.0
        for a in noise:
            obs, *_ = env.step(a)
            total += np.abs(obs[0, L.OBS_PREV_ACTION] - prev).mean()
            prev = obs[0, L.OBS_PREV_ACTION].astype(np.float64)
        steps[order] = total / len(noise)
    assert steps[2] < steps[1] / 4  # per-step change of the applied action


def test_the_runner_and_the_env_agree_on_the_two_stage_command():
    kw = dict(CALM, action_mode="rotors", action_time_constant=0.05, action_filter_order=2, episode_length=0.3)
    rng = np.random.default_rng(5)
    table = rng.uniform(-0.2, 0.9, (40, 2, 4))
    calls = iter(range(10 ** 6))
    r = policy_rollout(lambda obs: table[next(calls)], [0, 1], kw)
    env = QuadAGDIVectorEnv(num_envs=2, **kw)
    env.reset(seed=0)
    lo, hi = X4_FLYER.omega_min, X4_FLYER.omega_max
    for k in range(r.omega_cmd.shape[0] - 1):
        obs, *_ = env.step(table[k])
        applied = lo + 0.5 * (obs[:, L.OBS_PREV_ACTION].astype(np.float64) + 1.0) * (hi - lo)
        np.testing.assert_allclose(r.omega_cmd[k], applied, rtol=1e-6)  # float32 observation


@pytest.mark.parametrize("kw, match", [
    ({"action_filter_order": 2}, r"action_filter_order=2 needs action_time_constant > 0"),
    ({"action_filter_order": 3, "action_time_constant": 0.1}, r"action_filter_order must be 1 or 2"),
    ({"action_filter_order": True, "action_time_constant": 0.1}, r"action_filter_order must be 1 or 2"),
    ({"action_filter_order": "2", "action_time_constant": 0.1}, r"action_filter_order must be 1 or 2"),
])
def test_a_bad_filter_order_is_a_named_error_at_construction(kw, match):
    with pytest.raises(ValueError, match=match):
        gym.make("QuadAGDI-v0", **kw)
    from quad_gym.train.config import TrainConfig

    with pytest.raises(ValueError, match="action_filter_order"):
        TrainConfig(**kw)
