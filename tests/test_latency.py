"""Latency against closed-form delayed responses, per-episode randomization, bad input."""

import warnings

import gymnasium as gym
import numpy as np
import pytest

import quad_gym  # noqa: F401
from quad_gym.envs import layout as L
from quad_gym.latency import MAX_LATENCY, LatencySpec, make_latency
from quad_gym.vehicle import X4_FLYER

# No drag, ideal motors: a constant collective thrust from hover gives z = z0 + a t^2 / 2,
# which RK4 integrates exactly.
BARE = X4_FLYER.replace(drag_lin=0.0, drag_quad=0.0)
UP = 0.3  # rotors action above hover


def _climb(latency, steps=12):
    env = gym.make("QuadAGDI-v0", vehicle=BARE, task="hover", wind="none", randomize="none", latency=latency)
    obs, info = env.reset(seed=0)
    b = env.unwrapped.batch
    a = (b.hover_action + UP).astype(np.float32)
    omega = BARE.omega_min + 0.5 * (float(a[0]) + 1.0) * (BARE.omega_max - BARE.omega_min)
    acc = 4 * BARE.b * omega**2 / BARE.mass - BARE.g
    z0 = info["position"][2]
    true, measured = [], []
    for _ in range(steps):
        obs, r, te, tr, info = env.step(a)
        true.append(info["position"][2])
        measured.append(info["measured"][2])
    t = 0.01 * np.arange(1, steps + 1)
    return np.array(true), np.array(measured), t, z0, acc


@pytest.mark.parametrize("delay", [0.0, 0.004, 0.014, 0.02, 0.046])
def test_actuation_delay_shifts_the_climb_by_exactly_the_delay(delay):
    true, measured, t, z0, acc = _climb({"actuation": delay})
    expected = z0 + 0.5 * acc * np.maximum(t - delay, 0.0) ** 2
    assert np.allclose(true, expected, rtol=0, atol=1e-12)
    assert np.array_equal(true, measured)  # no measurement delay, no noise


@pytest.mark.parametrize("delay", [0.006, 0.014, 0.03])
def test_measurement_delay_reports_the_state_of_delay_seconds_ago(delay):
    true, measured, t, z0, acc = _climb({"measurement": delay})
    assert np.allclose(true, z0 + 0.5 * acc * t**2, rtol=0, atol=1e-12)
    assert np.allclose(measured, z0 + 0.5 * acc * np.maximum(t - delay, 0.0) ** 2, rtol=0, atol=1e-12)


def test_both_delays_add_up_in_the_measurement():
    true, measured, t, z0, acc = _climb({"measurement": 0.012, "actuation": 0.018})
    assert np.allclose(measured, z0 + 0.5 * acc * np.maximum(t - 0.030, 0.0) ** 2, rtol=0, atol=1e-12)


def test_random_latency_is_drawn_per_episode_and_batched_equals_sequential():
    kw = dict(task="random", wind="moderate_turbulence", randomize="uniform15", sensors="onboard",
              latency={"measurement": (0.0, 0.05), "actuation": (0.0, 0.03)})
    n = 3
    venv = gym.make_vec("QuadAGDI-v0", num_envs=n, vectorization_mode="vector_entry_point", **kw)
    venv.reset(seed=[5, 6, 7])
    singles = [gym.make("QuadAGDI-v0", **kw) for _ in range(n)]
    for i, e in enumerate(singles):
        e.reset(seed=5 + i)
    lat = venv.unwrapped.batch.latency
    assert len({tuple(r) for r in lat}) == n  # three different draws
    rng = np.random.default_rng(0)
    for _ in range(40):
        a = rng.uniform(-0.2, 0.6, (n, 4)).astype(np.float32)
        obs, r, te, tr, infos = venv.step(a)
        for i, e in enumerate(singles):
            o, ri, tei, tri, info = e.step(a[i])
            assert np.array_equal(o, obs[i]) and ri == r[i]
            assert np.array_equal(info["measured"], infos["measured"][i])
            assert np.array_equal(info["position"], infos["position"][i])
        if (te | tr).any():
            break


def test_fixed_latency_draws_nothing_so_episodes_are_unchanged():
    """A fixed latency leaves the reset draws (plant, task, wind, initial state) alone."""
    infos = []
    for latency in (None, {"measurement": 0.02, "actuation": 0.01}):
        env = gym.make("QuadAGDI-v0", task="random", randomize="uniform15", initial_noise=0.2, latency=latency)
        obs, info = env.reset(seed=3)
        infos.append(info)
    assert np.array_equal(infos[0]["position"], infos[1]["position"])
    assert infos[0]["params"] == infos[1]["params"]
    assert np.array_equal(infos[0]["reference_vector"], infos[1]["reference_vector"])


@pytest.mark.parametrize("latency,match", [
    (-0.01, "measurement"), ({"actuation": -1e-3}, "actuation"), (MAX_LATENCY + 0.1, "measurement"),
    ({"measurement": (0.03, 0.01)}, "measurement"), ({"delay": 0.01}, "unknown"), ("20ms", "latency"),
    ({"actuation": float("nan")}, "actuation"), ({"measurement": (0.0, 0.01, 0.02)}, "measurement"),
])
def test_bad_latency_is_rejected_at_construction(latency, match):
    with pytest.raises(ValueError, match=match):
        gym.make("QuadAGDI-v0", latency=latency)


def test_make_latency_forms():
    assert make_latency(None) == LatencySpec()
    assert make_latency(0.02) == LatencySpec(measurement=0.02)
    assert make_latency({"actuation": (0.0, 0.01)}).is_random
    assert not LatencySpec().enabled
    # Rounded to physics substeps: 0.014 s = 7 substeps of 2 ms = 1 control step + 2 substeps.
    assert list(LatencySpec(measurement=0.014, actuation=0.046).sample(None, 0.002, 5)) == [4, 3, 1, 2]
    assert L.LATENCY_SIZE == 4


@pytest.mark.parametrize("delay_ms, substeps", [(1, 1), (3, 2), (5, 3), (7, 4), (9, 5), (4, 2), (0.9, 0), (15, 8)])
def test_delays_round_to_the_nearest_substep_with_halves_up(delay_ms, substeps):
    # Python's round() (halves to even) made 5 ms act as 4 ms and 1 ms as none at 2 ms substeps.
    assert LatencySpec().substeps(delay_ms / 1000.0, 0.002) == substeps


def test_a_fixed_delay_off_the_substep_grid_warns_what_it_acts_as():
    with pytest.warns(UserWarning, match=r"latency.actuation = 0.005 s .* acts as 0.006 s"):
        LatencySpec(actuation=0.005).warn_off_grid(0.002)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        LatencySpec(measurement=0.016, actuation=(0.001, 0.005)).warn_off_grid(0.002)  # on the grid / random
