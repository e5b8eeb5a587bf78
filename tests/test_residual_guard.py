"""The residual guard (``residual_guard``): it hands control to the reference controller at once
when the envelope is left, holds it for ``hold_s``, counts its triggers per episode in info,
batched == single env, the bench's default for residual entrants, and its input checks."""

import gymnasium as gym
import numpy as np
import pytest

import quad_gym  # noqa: F401
from quad_gym.envs import layout as L
from quad_gym.envs.vector_env import QuadAGDIVectorEnv
from quad_gym.train.inference.interface import RESIDUAL_GUARD, with_residual_guard

CALM = dict(task="hover", wind="none", randomize="none")
RESIDUAL_MODES = ("residual", "residual_accel")


@pytest.mark.parametrize("key", ["max_tilt_deg", "max_rate", "max_residual", "hold_s"])
@pytest.mark.parametrize("value", [0.0, -1.0, float("nan"), float("inf"), "big", True])
def test_a_non_positive_or_non_finite_bound_is_a_one_line_error_naming_the_key(key, value):
    guard = {"max_rate": 2.0, key: value}
    with pytest.raises(ValueError, match=f"residual_guard\\['{key}'\\]") as e:
        gym.make("QuadAGDI-v0", action_mode="residual", residual_guard=guard)
    assert "\n" not in str(e.value)


@pytest.mark.parametrize("guard,match", [
    ({"max_speed": 1.0}, "unknown keys"), ({"hold_s": 1.0}, "at least one bound"), ([2.0], "must be None or a dict"),
    ({"max_tilt_deg": 200.0}, r"in \(0, 180\]"),
])
def test_bad_guards_are_named(guard, match):
    with pytest.raises(ValueError, match=match):
        gym.make("QuadAGDI-v0", action_mode="residual", residual_guard=guard)


def test_the_guard_needs_a_residual_mode():
    with pytest.raises(ValueError, match="residual_guard .* needs action_mode"):
        gym.make("QuadAGDI-v0", action_mode="rotors", residual_guard={"max_rate": 2.0})


@pytest.mark.parametrize("mode", RESIDUAL_MODES)
def test_a_residual_too_large_is_zeroed_at_once_held_for_hold_s_then_returns(mode):
    hold_steps, alpha = 5, np.exp(-0.01 / 0.05)  # hold_s 0.05 s at 100 Hz; the low-pass's weight
    env = gym.make("QuadAGDI-v0", action_mode=mode, action_time_constant=0.05, episode_length=1.0,
                   residual_guard={"max_residual": 0.5, "hold_s": 0.05}, **CALM)
    env.reset(seed=0)
    b = env.unwrapped.batch
    big = np.full(4, 1.0, np.float32)
    u, triggers_at = 0.0, []
    for k in range(40):
        candidate = alpha * u + (1 - alpha) * 1.0  # the low-pass towards 1
        obs, _, _, _, info = env.step(big)
        if triggers_at and k < triggers_at[-1] + hold_steps:  # held for hold_s from the trigger
            assert info["guard_active"], k
        elif candidate > 0.5:  # leaves the envelope: zeroed at once, not through the low-pass
            triggers_at.append(k)
            assert info["guard_active"], k
        else:
            assert not info["guard_active"], k
        u = 0.0 if info["guard_active"] else candidate
        np.testing.assert_allclose(obs[L.OBS_PREV_ACTION], u, rtol=1e-6, atol=0)
        np.testing.assert_array_equal(b.prev_action[0] == 0.0, np.full(4, bool(info["guard_active"])))
        assert info["guard_triggers"] == len(triggers_at)
    assert len(triggers_at) >= 3 and np.all(np.diff(triggers_at) > hold_steps)  # back through the low-pass


@pytest.mark.parametrize("mode", RESIDUAL_MODES)
def test_while_held_the_vehicle_flies_exactly_the_reference_controller_alone(mode):
    kw = dict(task="random", action_mode=mode, action_time_constant=0.05, episode_length=1.0)
    guarded = QuadAGDIVectorEnv(num_envs=2, residual_guard={"max_residual": 1e-9}, **kw)
    alone = QuadAGDIVectorEnv(num_envs=2, **kw)
    guarded.reset(seed=4)
    alone.reset(seed=4)
    rng = np.random.default_rng(0)
    for _ in range(100):
        og, rg, *_, ig = guarded.step(rng.uniform(-1, 1, (2, 4)))
        oa, ra, *_, ia = alone.step(np.zeros((2, 4)))
        np.testing.assert_array_equal(og, oa)
        np.testing.assert_array_equal(rg, ra)
        np.testing.assert_array_equal(guarded.batch.state, alone.batch.state)
        assert ig["guard_active"].all()
    assert (ig["guard_triggers"] == 1).all()


@pytest.mark.parametrize("start,guard", [
    ({"euler": [0.45, 0.0, 0.0]}, {"max_tilt_deg": 20.0}),  # 25.8 deg of tilt
    ({"rates": [0.0, 2.5, 0.0]}, {"max_rate": 2.0}),
])
def test_tilt_and_body_rates_outside_the_envelope_trigger(start, guard):
    env = gym.make("QuadAGDI-v0", action_mode="residual", residual_guard=guard, **CALM)
    _, info = env.reset(seed=0, options={"initial_state": start})
    assert not info["guard_active"] and info["guard_triggers"] == 0
    _, _, _, _, info = env.step(np.zeros(4, np.float32))
    assert info["guard_active"] and info["guard_triggers"] == 1
    env2 = gym.make("QuadAGDI-v0", action_mode="residual", residual_guard=guard, **CALM)
    env2.reset(seed=0)
    assert not env2.step(np.zeros(4, np.float32))[4]["guard_active"]  # level and at rest: inside


def test_batched_equals_single_envs_and_a_new_episode_starts_at_zero_triggers():
    kw = dict(task="random", action_mode="residual", action_time_constant=0.03, episode_length=0.4,
              residual_guard={"max_residual": 0.4, "max_rate": 1.0, "hold_s": 0.05})
    venv = QuadAGDIVectorEnv(num_envs=3, autoreset_mode="SameStep", **kw)
    venv.reset(seed=21)
    singles = [gym.make("QuadAGDI-v0", **kw) for _ in range(3)]
    for i, e in enumerate(singles):
        e.reset(seed=21 + i)
    rng = np.random.default_rng(2)
    ended_with = []
    for _ in range(45):
        a = rng.uniform(-1, 1, (3, 4))
        vobs, vr, vterm, vtrunc, vinfo = venv.step(a)
        for i, e in enumerate(singles):
            o, r, term, trunc, info = e.step(a[i])
            assert info["guard_triggers"] == (vinfo["final_info"] if term or trunc else vinfo)["guard_triggers"][i]
            if term or trunc:
                ended_with.append(info["guard_triggers"])
                o, info = e.reset()
                assert info["guard_triggers"] == 0 and vinfo["guard_triggers"][i] == 0
            np.testing.assert_array_equal(vobs[i], o)
            assert vr[i] == r
    assert len(ended_with) == 3 and max(ended_with) > 0


def test_info_keys_numeric_and_absent_without_the_guard():
    env = gym.make("QuadAGDI-v0", action_mode="residual", info_format="numeric",
                   residual_guard={"max_rate": 2.0}, **CALM)
    _, info = env.reset(seed=0)
    assert isinstance(info["guard_active"], np.bool_) and isinstance(info["guard_triggers"], np.int64)
    venv = QuadAGDIVectorEnv(num_envs=2, action_mode="residual", residual_guard={"max_rate": 2.0}, **CALM)
    _, vinfo = venv.reset(seed=0)
    assert vinfo["guard_triggers"].shape == (2,) and vinfo["_guard_triggers"].all()
    plain = gym.make("QuadAGDI-v0", action_mode="residual", **CALM)
    _, info = plain.reset(seed=0)
    assert "guard_active" not in info and "guard_triggers" not in info


def test_the_bench_default_guards_residual_entrants_only():
    assert with_residual_guard({"action_mode": "residual_accel"})["residual_guard"] == RESIDUAL_GUARD
    assert with_residual_guard({"action_mode": "residual"})["residual_guard"] == RESIDUAL_GUARD
    assert "residual_guard" not in with_residual_guard({"action_mode": "rotors"})
    assert with_residual_guard({"action_mode": "residual", "residual_guard": None})["residual_guard"] is None
    gym.make("QuadAGDI-v0", action_mode="residual", residual_guard=RESIDUAL_GUARD)  # a valid envelope


def test_a_bench_row_of_a_residual_entrant_counts_its_guard_triggers():
    from quad_gym.bench.jobs import Entrant, Job, run_job
    from quad_gym.train.export.exporter import SHIPPED_DIR
    from quad_gym.train.inference.augment import augmenter_spec
    from quad_gym.train.inference.interface import policy_interface
    from quad_gym.train.inference.policy import load_policy

    pol = load_policy(SHIPPED_DIR / "ppo_residual_agdi" / "seed0")
    ent = Entrant(name="ppo_residual_agdi", kind="policy", path=str(SHIPPED_DIR / "ppo_residual_agdi" / "seed0"))
    job = Job(scenario="hard", full=False, entrants=(ent,), episodes=(0, 1), seeds=(3_000_040_000, 3_000_040_001),
              length_cap=3.0, actors=(pol.actor_spec(),), policy_env=policy_interface(pol.env_kwargs()),
              obs_augment=augmenter_spec(pol.config))
    rows = run_job(job)["rows"]
    assert [isinstance(r["metrics"]["guard_triggers"], int) for r in rows] == [True, True]
    assert sum(r["metrics"]["guard_triggers"] for r in rows) > 0  # the hard wind leaves the envelope
