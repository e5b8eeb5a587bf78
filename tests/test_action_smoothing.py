"""The action rate limit (``action_rate_limit``) after the low-pass, in every action mode: its
closed form, combined with the low-pass, one definition for the kernel and
``QuadBatch.applied_actions``, batched == single env, the training config and the input checks.
(The low-pass alone: tests/test_action_filter.py.)"""

import hashlib
import json
import math
import shutil

import gymnasium as gym
import numpy as np
import pytest

import quad_gym  # noqa: F401
from quad_gym.envs import layout as L
from quad_gym.envs.kernel import ACTION_MODES
from quad_gym.envs.vector_env import QuadAGDIVectorEnv
from quad_gym.train.config import TrainConfig

CALM = dict(task="hover", wind="none", randomize="none")
DT = 0.01


def _step_target(u0):
    """A step in the action from the reset's applied action ``u0``."""
    return np.clip(u0 + np.array([0.3, -0.2, 0.1, -0.05]), -1.0, 1.0)


@pytest.mark.parametrize("mode", ACTION_MODES)
def test_a_step_is_a_linear_ramp_that_arrives_after_step_over_limit_seconds(mode):
    limit = 5.0  # action units per second: 0.05 per 10 ms step
    env = gym.make("QuadAGDI-v0", action_mode=mode, action_rate_limit=limit, episode_length=1.0, **CALM)
    obs, _ = env.reset(seed=0)
    u0 = obs[L.OBS_PREV_ACTION].astype(np.float64)
    target = _step_target(u0)
    arrive = np.abs(target - u0) / limit  # s
    for k in range(1, 11):
        obs, *_ = env.step(target.astype(np.float32))
        t = k * DT
        expected = np.where(t >= arrive - 1e-12, target, u0 + np.sign(target - u0) * limit * t)
        np.testing.assert_allclose(obs[L.OBS_PREV_ACTION], expected, atol=1e-6)  # float32 observation
    assert np.allclose(obs[L.OBS_PREV_ACTION], target, atol=1e-6)  # every entry arrived by 0.06 s


@pytest.mark.parametrize("mode", ["rotors", "residual_accel"])
def test_low_pass_then_rate_limit_follows_its_recursion_and_applied_actions_bit_for_bit(mode):
    tau, limit = 0.05, 3.0
    alpha, m = math.exp(-DT / tau), limit * DT
    env = QuadAGDIVectorEnv(num_envs=2, action_mode=mode, action_time_constant=tau, action_rate_limit=limit,
                            episode_length=1.0, **CALM)
    env.reset(seed=2)
    u = env.batch.prev_action.copy()
    rng = np.random.default_rng(0)
    bound = False
    for _ in range(30):
        a = rng.uniform(-1.2, 1.2, (2, 4))
        predicted = env.batch.applied_actions(np.clip(a, -1.0, 1.0))
        low = alpha * u + (1.0 - alpha) * np.clip(a, -1.0, 1.0)
        step = np.clip(low - u, -m, m)
        bound |= bool(np.any(np.abs(low - u) > m))
        u = u + step
        env.step(a)
        np.testing.assert_array_equal(env.batch.prev_action, predicted)  # the kernel's arithmetic
        np.testing.assert_allclose(env.batch.prev_action, u, rtol=0, atol=1e-12)
    assert bound  # the limit acted


def test_batched_equals_single_envs_bit_for_bit():
    kw = dict(task="random", action_mode="residual", action_time_constant=0.03, action_rate_limit=4.0,
              episode_length=0.3)
    rng = np.random.default_rng(5)
    actions = rng.uniform(-1, 1, (35, 3, 4))
    venv = QuadAGDIVectorEnv(num_envs=3, autoreset_mode="SameStep", **kw)
    vobs, _ = venv.reset(seed=11)
    singles = [gym.make("QuadAGDI-v0", **kw) for _ in range(3)]
    sobs = [e.reset(seed=11 + i)[0] for i, e in enumerate(singles)]
    np.testing.assert_array_equal(vobs, np.array(sobs))
    for a in actions:
        vobs, vr, vterm, vtrunc, _ = venv.step(a)
        for i, e in enumerate(singles):
            o, r, term, trunc, _ = e.step(a[i])
            if term or trunc:
                o, _ = e.reset()
            np.testing.assert_array_equal(vobs[i], o)
            assert vr[i] == r


@pytest.mark.parametrize("value", [-1.0, float("nan"), float("inf"), "fast", True])
def test_bad_rate_limit_is_a_one_line_error_naming_it(value):
    with pytest.raises(ValueError, match="action_rate_limit") as e:
        gym.make("QuadAGDI-v0", action_rate_limit=value)
    assert "\n" not in str(e.value)


def test_off_is_the_unlimited_env_bit_for_bit():
    from test_action_filter import flown_rows

    actions = np.random.default_rng(3).uniform(-1.3, 1.3, (30, 2, 4))
    for x, y in zip(flown_rows(actions, action_mode="residual"),
                    flown_rows(actions, action_mode="residual", action_rate_limit=0.0)):
        assert np.array_equal(x, y)


def test_training_config_passes_the_rate_limit_to_the_env_only_when_on():
    assert all("action_rate_limit" not in kw for kw in TrainConfig().env_kwargs_list())
    cfg = TrainConfig(action_rate_limit=2.5)
    assert [kw["action_rate_limit"] for kw in cfg.env_kwargs_list()] == [2.5] * len(cfg.tasks)
    assert cfg.eval_env_kwargs()["action_rate_limit"] == 2.5
    for bad in (-1.0, float("nan")):
        with pytest.raises(ValueError, match="action_rate_limit"):
            TrainConfig(action_rate_limit=bad)


def test_the_policy_interface_carries_the_rate_limit():
    from quad_gym.train.inference.interface import policy_env_kwargs, policy_interface

    kw = policy_env_kwargs(policy_interface({"action_mode": "rotors", "action_rate_limit": 2.0}), {"task": "hover"})
    assert kw["action_rate_limit"] == 2.0


@pytest.mark.slow  # an export, a C build and two short flights
def test_c_export_emits_the_rate_limit(tmp_path):
    from quad_gym.baselines.rollout import run_episodes
    from quad_gym.train.export import export
    from quad_gym.train.export.build import compiler, exported_factory
    from quad_gym.train.export.exporter import SHIPPED_DIR
    from quad_gym.train.inference.actor import ExactActor
    from quad_gym.train.inference.augment import augmenter_spec, wrap_actor
    from quad_gym.train.inference.interface import policy_env_kwargs, policy_interface
    from quad_gym.train.inference.policy import load_policy

    if compiler() is None:
        pytest.skip("no C compiler (cc or $CC) on this host")
    run = tmp_path / "limited"
    shutil.copytree(SHIPPED_DIR / "ppo_hover_fast" / "seed0", run)
    cfg = json.loads((run / "config.json").read_text())
    cfg["action_rate_limit"] = 2.0  # 0.02 per step: binds on this policy's commands
    (run / "config.json").write_text(json.dumps(cfg))
    export(str(run), "c", tmp_path / "c")
    assert "QG_ACTION_MAX_STEP" in (tmp_path / "c" / next(p.name for p in (tmp_path / "c").glob("*.c"))).read_text()
    pol = load_policy(run)
    assert pol.env_kwargs()["action_rate_limit"] == 2.0
    kw = {"task": "hover", "wind": "gusts", "randomize": "none", "episode_length": 2.0}
    actor = wrap_actor(ExactActor(pol.actor_spec()), augmenter_spec(pol.config))
    py = run_episodes(actor, policy_env_kwargs(policy_interface(pol.env_kwargs()), kw), [3, 4], traces=("omega_cmd",))
    c = run_episodes(exported_factory(tmp_path / "c", build_dir=tmp_path / "build"), kw, [3, 4], traces=("omega_cmd",))
    w_py, w_c = py.rollout.omega_cmd, c.rollout.omega_cmd
    both = np.isfinite(w_py).all(-1) & np.isfinite(w_c).all(-1)
    assert both.sum() > 300
    assert np.max(np.abs(w_c[both] - w_py[both]) / np.abs(w_py[both])) < 1e-3
    unlimited = policy_env_kwargs(policy_interface(dict(pol.env_kwargs(), action_rate_limit=None)), kw)
    free = run_episodes(actor, unlimited, [3, 4], traces=("omega_cmd",)).rollout.omega_cmd
    assert np.nanmax(np.abs(free[:10] - w_py[:10])) > 1.0  # the limit changed the commands (rad/s)


#: Digests of short rollouts flown at commit 5171691 (before the rate limit and the guard
#: existed), with the same code as below: with both off, every env and policy flies those bits.
#: (ppo_hover_fast: the set retrained with a random motor lag, flown on the 5171691 code.)
BEFORE = {"ppo_tracking": "f64805acc8ac4007", "ppo_hover_fast": "851b4c20c2100713", "ppo_residual_agdi": "93dd0d18f9cc6ea7",
          "rotors": "d00ca6232e1ffb04", "wrench": "5b41e6692a022ed7", "rates": "48651b21c53722e5",
          "residual": "48c64184f4d6e597", "residual_accel": "5ac45c3233761e82"}


def _policy_digest(entrant):
    from quad_gym.baselines.rollout import policy_rollout
    from quad_gym.train.export.exporter import SHIPPED_DIR
    from quad_gym.train.inference.actor import ExactActor
    from quad_gym.train.inference.augment import augmenter_spec, wrap_actor
    from quad_gym.train.inference.interface import policy_env_kwargs, policy_interface
    from quad_gym.train.inference.policy import load_policy

    folder = SHIPPED_DIR / entrant
    pol = load_policy(folder if (folder / "config.json").exists() else folder / "seed0")
    kw = policy_env_kwargs(policy_interface(pol.env_kwargs()), {"task": "random", "wind": "moderate_turbulence",
                                                                  "randomize": "uniform15", "episode_length": 1.0})
    r = policy_rollout(wrap_actor(ExactActor(pol.actor_spec()), augmenter_spec(pol.config)), [5, 6], kw)
    h = hashlib.sha256()
    for a in (r.measured, r.omega_cmd, r.reward, r.rotor_speeds, r.sensed):
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()[:16]


def _env_digest(mode):
    # the residual modes' reference: the law the digests were recorded with (agdi before its model-error terms)
    ref = {"reference_controller": "agdi_nominal"} if mode.startswith("residual") else {}
    env = QuadAGDIVectorEnv(num_envs=3, task="random", action_mode=mode, autoreset_mode="SameStep", episode_length=0.5,
                            **ref)
    obs, info = env.reset(seed=9)
    h = hashlib.sha256(obs.tobytes())
    rng = np.random.default_rng(1)
    for _ in range(60):
        obs, r, te, tr, info = env.step(rng.uniform(-1.1, 1.1, (3, 4)))
        for a in (obs, r, te, info["measured"], info["position"], info["rotor_speeds"]):
            h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()[:16]


@pytest.mark.parametrize("entrant", ["ppo_tracking", "ppo_hover_fast", "ppo_residual_agdi"])  # rotors, wrench, residual
def test_a_rotors_and_a_residual_policy_fly_as_before_bit_for_bit(entrant):
    assert _policy_digest(entrant) == BEFORE[entrant]


@pytest.mark.parametrize("mode", ACTION_MODES)
def test_every_action_mode_flies_as_before_bit_for_bit(mode):
    assert _env_digest(mode) == BEFORE[mode]
