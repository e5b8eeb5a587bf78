"""Behaviour of quad_gym.tasks: exact derivatives, closed forms, bounds, validation."""

import math

import gymnasium as gym
import numpy as np
import pytest

from quad_gym.tasks import (
    MAX_WAYPOINTS,
    R,
    TASK_NAMES,
    TASK_PARAM_SIZE,
    HelixTask,
    TaskSpec,
    WaypointsTask,
    make_task,
    reference,
    reference_batch,
    reference_trajectory,
    waypoint_schedule,
)

H = 1e-5  # finite-difference step, s


def _wrap(a):
    return np.pi - np.mod(np.pi - a, 2 * np.pi)


def _specs():
    """Default specs plus variants that exercise every code path."""
    return [
        make_task("hover"),
        make_task("hover", spread=2.0, yaw_spread=1.0),
        make_task("waypoints"),
        make_task(
            "waypoints",
            waypoints=[(0, 0, 2, 3.0), (4, -3, 6, -3.0), (4, -3, 6, 1.0), (-2, 1, 3), (-2, 1, 3)],
            hold=0.0,
            start_hold=0.0,
        ),
        make_task("helix"),
        make_task("helix", ramp=4.0, radius=5.0, frequency=0.1, z_max=30.0),
        make_task("random"),
        make_task("random", yaw_amplitude=1.0),
    ]


def _times(spec, n=400):
    ts = list(np.linspace(0.0, spec.duration + 5.0, n))
    if isinstance(spec, WaypointsTask):
        for _, ta, tl in waypoint_schedule(spec):
            ts += [ta, tl]  # segment boundaries
    if isinstance(spec, HelixTask):
        ts += [spec.ramp, spec.cap_time - 0.5 * spec.blend_time, spec.cap_time + 0.5 * spec.blend_time]
    ts = np.array(ts)
    return np.clip(ts, 2 * H, None)  # reference is defined for t >= 0


@pytest.mark.parametrize("idx", range(len(_specs())))
def test_derivatives_match_finite_differences(idx):
    spec = _specs()[idx]
    tp = spec.sample_params(np.random.default_rng(idx))
    ts = _times(spec)
    c = reference_trajectory(tp, ts)
    p = reference_trajectory(tp, ts + H)
    m = reference_trajectory(tp, ts - H)
    # position -> velocity -> acceleration (central differences; error O(H^2 jerk) + roundoff)
    scale = 1.0 + np.abs(c[:, R.POS]).max()
    tol_v = 1e-15 * scale / H + 1e-7  # roundoff of x(t +- H) over 2H, plus H^2 jerk / 6
    # vel -> acc: at a waypoint segment end the jerk jumps (position is C2, not C3), which
    # costs H * jump / 4 ~ 1e-5 * 3 / 4 there; elsewhere the error is ~1e-9
    tol_a = 2e-5
    np.testing.assert_allclose((p[:, R.POS] - m[:, R.POS]) / (2 * H), c[:, R.VEL], atol=tol_v, rtol=0)
    np.testing.assert_allclose((p[:, R.VEL] - m[:, R.VEL]) / (2 * H), c[:, R.ACC], atol=tol_a, rtol=0)
    dyaw = _wrap(p[:, R.YAW] - m[:, R.YAW])
    np.testing.assert_allclose(dyaw / (2 * H), c[:, R.YAW_RATE], atol=1e-6, rtol=0)
    np.testing.assert_allclose(
        (p[:, R.YAW_RATE] - m[:, R.YAW_RATE]) / (2 * H), c[:, R.YAW_ACC], atol=tol_a, rtol=0
    )
    # C2: no jumps in acceleration across the grid (incl. boundaries)
    assert np.all(np.abs(p[:, R.ACC] - m[:, R.ACC]) < 1e-3)
    assert np.all(np.abs(c[:, R.YAW]) <= np.pi + 1e-12)
    assert np.all(np.isfinite(c))


def test_helix_closed_form_climb_and_cap():
    spec = make_task("helix")
    assert (spec.radius, spec.frequency, spec.climb_rate, spec.z0, spec.z_max, spec.duration) == (
        10.0,
        0.05,
        2.0,
        2.0,
        200.0,
        100.0,
    )
    tp = spec.sample_params(None)
    w = 2 * math.pi * 0.05
    t = np.array([0.0, 1.3, 5.0, 17.2, 42.0, 77.7, 96.0])
    ref = reference_trajectory(tp, t)
    np.testing.assert_allclose(ref[:, 0], 10 * np.sin(w * t), atol=1e-12)
    np.testing.assert_allclose(ref[:, 1], 10 * np.cos(w * t), atol=1e-12)
    np.testing.assert_allclose(ref[:, 2], 2.0 + 2.0 * t, atol=1e-12)
    np.testing.assert_allclose(ref[:, 3], 10 * w * np.cos(w * t), atol=1e-12)
    np.testing.assert_allclose(ref[:, 4], -10 * w * np.sin(w * t), atol=1e-12)
    np.testing.assert_allclose(ref[:, 5], 2.0, atol=1e-12)
    np.testing.assert_allclose(ref[:, 6], -10 * w**2 * np.sin(w * t), atol=1e-12)
    np.testing.assert_allclose(ref[:, 7], -10 * w**2 * np.cos(w * t), atol=1e-12)
    np.testing.assert_allclose(ref[:, 8], 0.0, atol=1e-12)
    np.testing.assert_allclose(ref[:, 9:], 0.0, atol=0)
    # cap: linear climb meets 200 m at 99 s; blend centred there; never above the cap
    dense = reference_trajectory(tp, np.linspace(0, 150, 30001))
    assert dense[:, 2].max() <= 200.0 + 1e-9
    assert np.all(np.diff(dense[:, 2]) >= -1e-12)  # monotone climb
    assert np.abs(dense[:, 8]).max() <= spec.cap_acc + 1e-9
    late = reference_trajectory(tp, [spec.cap_time + 0.5 * spec.blend_time, 110.0, 150.0])
    np.testing.assert_allclose(late[:, 2], 200.0, atol=1e-9)
    np.testing.assert_allclose(late[:, 5], 0.0, atol=1e-9)
    assert spec.cap_time == pytest.approx(99.0)
    assert 199.0 < reference_trajectory(tp, [100.0])[0, 2] < 200.0


def test_helix_ramp_starts_from_rest():
    spec = make_task("helix", ramp=5.0)
    tp = spec.sample_params(None)
    ref0 = reference_trajectory(tp, [0.0])[0]
    np.testing.assert_allclose(ref0[R.VEL], 0.0, atol=0)
    np.testing.assert_allclose(ref0[R.ACC], 0.0, atol=0)
    # after the ramp: the paper's curve with a phase lag of ramp/2
    w, t = 2 * math.pi * 0.05, 30.0
    ref = reference_trajectory(tp, [t])[0]
    assert ref[0] == pytest.approx(10 * math.sin(w * (t - 2.5)))
    assert ref[2] == pytest.approx(2 + 2 * (t - 2.5))


def test_waypoints_hold_and_schedule():
    spec = make_task("waypoints")
    sched = waypoint_schedule(spec)
    expected = [(0, 0, 5), (5, 0, 5), (5, 5, 5), (0, 5, 5), (0, 0, 5)]
    assert [s[0] for s in sched] == [tuple(map(float, e)) for e in expected]
    assert sched[0][1] == 0.0 and sched[0][2] == spec.start_hold
    assert spec.duration == pytest.approx(sched[-1][2]) == pytest.approx(31.75)
    tp = spec.sample_params(np.random.default_rng(0))
    for xyz, ta, tl in sched:
        assert tl - ta == pytest.approx(spec.hold if ta > 0 else spec.start_hold)
        ts = np.linspace(ta, tl, 13)
        ref = reference_trajectory(tp, ts)
        np.testing.assert_allclose(ref[:, R.POS], np.tile(xyz, (13, 1)), atol=1e-12)
        np.testing.assert_allclose(ref[:, 3:], 0.0, atol=1e-12)
    # after the end: hold the last waypoint
    np.testing.assert_allclose(reference_trajectory(tp, [1e4])[0, R.POS], expected[-1])


def test_waypoints_custom_yaw_and_wrap():
    spec = make_task("waypoints", waypoints=[(0, 0, 5, 3.0), (1, 0, 5, -3.0)])
    tp = spec.sample_params(None)
    ref = reference_trajectory(tp, np.linspace(0, spec.duration, 2001))
    # shortest way from 3.0 to -3.0 is through pi (yaw rate positive), never via 0
    assert ref[:, R.YAW_RATE].min() >= 0.0
    assert np.all(np.abs(ref[:, R.YAW]) > 2.9)
    assert ref[-1, R.YAW] == pytest.approx(-3.0)
    assert np.abs(ref[:, R.YAW_RATE]).max() <= spec.max_yaw_rate + 1e-9
    assert np.abs(ref[:, R.YAW_ACC]).max() <= spec.max_yaw_acc + 1e-9


@pytest.mark.parametrize(
    "options",
    [
        {},
        {"max_speed": 1.0, "max_acc": 0.5},
        {"max_speed": 5.0, "max_acc": 1.0},
        {"waypoints": [(0, 0, 1), (20, 0, 1), (20, 0.5, 1), (20, 0.5, 12), (-3, 7, 2)], "max_speed": 4.0},
    ],
)
def test_waypoints_speed_and_acc_bounds(options):
    spec = make_task("waypoints", **options)
    tp = spec.sample_params(None)
    ref = reference_trajectory(tp, np.linspace(0, spec.duration, 50001))
    speed = np.linalg.norm(ref[:, R.VEL], axis=1)
    acc = np.linalg.norm(ref[:, R.ACC], axis=1)
    assert speed.max() <= spec.max_speed * (1 + 1e-9)
    assert acc.max() <= spec.max_acc * (1 + 1e-9)
    # the bound is attained on some segment (segments are as short as allowed)
    assert max(speed.max() / spec.max_speed, acc.max() / spec.max_acc) > 0.99


def _random_bound_ratio(spec, tp):
    """max(bound |v| / max_speed, bound |a| / max_acc) for all time, from the parameters:
    per axis |p'| <= B1 = sum_k A_k w_k, |p''| <= B2 = sum_k A_k w_k^2 in warped time, so
    |v| <= tau' |B1| and |a| <= |tau'^2 B2 + tau'' B1| (tau' = s(t/ramp) on the ramp)."""
    from quad_gym.tasks import random as rnd

    sines = tp[rnd.SINES_AT : rnd.SINES_AT + rnd.CHANNELS * rnd.SINES * 3].reshape(rnd.CHANNELS, rnd.SINES, 3)
    amp, w = sines[:3, :, 0], sines[:3, :, 1]
    b1, b2 = (amp * w).sum(axis=1), (amp * w * w).sum(axis=1)
    u = np.linspace(0.0, 1.0, 10001)[:, None]
    s, ds = 10 * u**3 - 15 * u**4 + 6 * u**5, 30 * u**2 - 60 * u**3 + 30 * u**4
    acc = np.linalg.norm(s * s * b2 + ds / spec.ramp * b1, axis=1).max() if spec.ramp > 0 else np.linalg.norm(b2)
    return max(np.linalg.norm(b1) / spec.max_speed, acc / spec.max_acc)


def _random_batch(spec, seeds, times):
    """(n_seeds, n_times, 12) references of episodes drawn with the given seeds."""
    return np.stack([reference_trajectory(spec.sample_params(np.random.default_rng(s)), times) for s in seeds])


@pytest.mark.parametrize(
    "options",
    [{}, {"yaw_amplitude": 1.0, "max_speed": 6.0, "ramp": 0.0}, {"duration": 60.0, "intensity": (1.0, 1.0)}],
)
def test_random_bounds_and_altitude(options):
    spec = make_task("random", **options)
    times = np.linspace(0.0, spec.duration, int(spec.duration / 0.003) + 1)  # 3x the 10 ms sizing grid
    ref = _random_batch(spec, range(int(4000 / spec.duration)), times)
    speed = np.linalg.norm(ref[..., R.VEL], axis=-1)
    acc = np.linalg.norm(ref[..., R.ACC], axis=-1)
    assert speed.max() <= spec.max_speed
    assert acc.max() <= spec.max_acc
    assert ref[..., 2].min() >= spec.min_altitude
    assert np.abs(ref[..., R.YAW_RATE]).max() <= spec.max_yaw_rate
    assert np.abs(ref[..., R.YAW_ACC]).max() <= spec.max_yaw_acc
    if spec.yaw_amplitude == 0.0:
        assert np.all(ref[..., R.YAW :] == 0.0)
    else:
        assert np.abs(ref[..., R.YAW]).max() > 0.1
    # Episode intensity: the all-time bound / limit spans the intensity range (scaling is
    # not vacuous), and the peaks reached in the episode are a good part of it.
    bound = np.array([_random_bound_ratio(spec, spec.sample_params(np.random.default_rng(s)))
                      for s in range(int(4000 / spec.duration))])
    ratio = np.maximum(speed.max(axis=1) / spec.max_speed, acc.max(axis=1) / spec.max_acc)
    lo, hi = spec.intensity
    assert np.all(ratio <= bound + 1e-9)
    assert bound.max() > 0.98 * hi and bound.max() <= 0.995 * hi * (1 + 1e-5)
    assert bound.min() < lo + 0.1 * (hi - lo) + 0.02
    assert ratio.max() > 0.6 * hi
    if spec.ramp > 0:  # start at rest
        np.testing.assert_allclose(ref[:, 0, 3:9], 0.0, atol=0)


def test_random_altitude_tight():
    spec = make_task("random", center=(0, 0, 5), center_spread=(0, 0, 1), amplitude=(1, 1, 10), min_altitude=3.0)
    ref = _random_batch(spec, range(100), np.linspace(0, 100, 2001))
    assert ref[..., 2].min() >= 3.0


def test_seed_determinism():
    spec = make_task("random")
    a = spec.sample_params(np.random.default_rng(7))
    b = spec.sample_params(np.random.default_rng(7))
    c = spec.sample_params(np.random.default_rng(8))
    assert a.shape == (TASK_PARAM_SIZE,) and a.dtype == np.float64
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    h = make_task("hover", spread=1.0)
    np.testing.assert_array_equal(h.sample_params(np.random.default_rng(3)), h.sample_params(np.random.default_rng(3)))
    assert not np.array_equal(h.sample_params(np.random.default_rng(3)), h.sample_params(np.random.default_rng(4)))
    # deterministic tasks ignore the generator
    for name in ("hover", "waypoints", "helix"):
        s = make_task(name)
        np.testing.assert_array_equal(s.sample_params(np.random.default_rng(1)), s.sample_params(np.random.default_rng(2)))


def test_param_vector_type_ids_and_defaults():
    for i, name in enumerate(TASK_NAMES):
        spec = make_task(name)
        assert isinstance(spec, TaskSpec) and spec.name == name
        tp = spec.sample_params(np.random.default_rng(0))
        assert tp.shape == (TASK_PARAM_SIZE,) and tp[0] == i
    assert make_task("hover").duration == 10.0
    assert make_task("random").duration == 20.0
    ref = reference_trajectory(make_task("hover").sample_params(None), [0.0, 3.0])
    np.testing.assert_array_equal(ref[:, R.POS], [[0, 0, 5], [0, 0, 5]])
    assert make_task("helix", duration=50.0).duration == 50.0


def test_make_task_accepts_spec_and_replaces():
    spec = make_task("waypoints")
    assert make_task(spec) is spec
    slow = make_task(spec, max_speed=1.0)
    assert slow.max_speed == 1.0 and slow.duration > spec.duration  # derived duration recomputed
    assert make_task(make_task("helix"), ramp=2.0).ramp == 2.0


@pytest.mark.parametrize(
    "name, options, word",
    [
        ("waypoints", {"max_speed": -1.0}, "max_speed"),
        ("waypoints", {"max_acc": 0.0}, "max_acc"),
        ("random", {"max_speed": -2.0}, "max_speed"),
        ("random", {"max_acc": -2.0}, "max_acc"),
        ("waypoints", {"waypoints": [(0, 0, 5)] * (MAX_WAYPOINTS + 1)}, "waypoints"),
        ("waypoints", {"waypoints": []}, "waypoints"),
        ("waypoints", {"waypoints": [(0, 0, -1)]}, "waypoints"),
        ("waypoints", {"waypoints": [(0, 0)]}, "waypoints"),
        ("waypoints", {"hold": -1.0}, "hold"),
        ("helix", {"frequency": 0.0}, "frequency"),
        ("helix", {"frequency": -0.1}, "frequency"),
        ("helix", {"radius": 0.0}, "radius"),
        ("helix", {"climb_rate": -1.0}, "climb_rate"),
        ("helix", {"z_max": 1.0}, "z_max"),
        ("helix", {"frequency": float("nan")}, "frequency"),
        ("random", {"freq_min": 0.0}, "freq_min"),
        ("random", {"freq_min": 0.3, "freq_max": 0.2}, "freq_max"),
        ("random", {"min_altitude": 20.0}, "min_altitude"),
        ("random", {"yaw_amplitude": 2.0}, "yaw_amplitude"),
        ("random", {"intensity": (0.0, 1.0)}, "intensity"),
        ("random", {"intensity": (0.5, 1.5)}, "intensity"),
        ("hover", {"position": (0, 0)}, "position"),
        ("hover", {"position": (0, 0, 1), "spread": 2.0}, "spread"),
        ("hover", {"duration": 0.0}, "duration"),
        ("helix", {"bogus": 1.0}, "bogus"),
    ],
)
def test_bad_options_raise(name, options, word):
    with pytest.raises(ValueError, match=word):
        make_task(name, **options)


def test_unknown_task_lists_names():
    with pytest.raises(ValueError) as err:
        make_task("loop")
    for name in TASK_NAMES:
        assert name in str(err.value)
    with pytest.raises(ValueError):
        waypoint_schedule("helix")


def test_reference_batch_matches_single():
    rng = np.random.default_rng(0)
    specs = _specs()
    tps = np.stack([specs[i % len(specs)].sample_params(rng) for i in range(64)])
    t = rng.uniform(0.0, 120.0, 64)
    out = np.empty((64, 12))
    reference_batch(tps, t, out)
    one = np.empty(12)
    for i in range(64):
        reference(tps[i], t[i], one)
        np.testing.assert_array_equal(out[i], one)


def test_random_task_reset_cost_does_not_grow_with_the_duration():
    """A 10^6 s episode resets like a 20 s one (the old peak search allocated a 10 ms grid
    over the whole duration: MemoryError at 10^6 s) and stays within its limits at its end."""
    spec = make_task("random", duration=1e6, intensity=(1.0, 1.0))
    env = gym.make("QuadAGDI-v0", task=spec, wind=None, randomize=None)
    env.reset(seed=0)
    env.reset(seed=1)
    tp = env.unwrapped.batch.task_params[0]
    times = np.linspace(1e6 - 60.0, 1e6, 20001)
    ref = reference_trajectory(tp, times)
    assert np.linalg.norm(ref[:, R.VEL], axis=1).max() <= spec.max_speed
    assert np.linalg.norm(ref[:, R.ACC], axis=1).max() <= spec.max_acc
    assert ref[:, 2].min() >= spec.min_altitude
