"""quad_gym.metrics on hand-made series with known answers, and bootstrap interval coverage."""

import json
import math

import numpy as np
import pytest

from quad_gym.metrics import episode_metrics, rmse, wrap_angle
from quad_gym.stats import bootstrap_ci
from quad_gym.envs import layout as L

DT = 0.01


def _t(n):
    return np.arange(n) * DT


def test_constant_offset_gives_rmse_and_max_equal_to_offset():
    n, d = 500, 0.37
    ref = np.column_stack([np.sin(_t(n)), np.cos(_t(n)), 2 + _t(n)])
    direction = np.array([2.0, -1.0, 2.0]) / 3.0  # unit vector
    m = episode_metrics(_t(n), ref + d * direction, ref)
    assert m["position_rmse"] == pytest.approx(d, rel=1e-12)
    assert m["position_max"] == pytest.approx(d, rel=1e-12)


def test_sinusoid_over_whole_periods_gives_amplitude_over_sqrt2():
    A, period, periods = 0.8, 2.0, 3
    n = int(round(periods * period / DT))  # whole periods, endpoint excluded
    t = _t(n)
    ref = np.zeros((n, 3))
    pos = ref.copy()
    pos[:, 1] = A * np.sin(2 * np.pi * t / period)
    m = episode_metrics(t, pos, ref)
    assert m["position_rmse"] == pytest.approx(A / math.sqrt(2), rel=1e-9)
    assert m["position_max"] == pytest.approx(A, rel=1e-6)


def test_skip_window_excludes_the_start():
    n = 1000
    t = _t(n)
    ref = np.zeros((n, 3))
    pos = ref.copy()
    pos[t < 2.0, 0] = 5.0  # a large transient in the first 2 s
    pos[t >= 2.0, 0] = 0.1
    m = episode_metrics(t, pos, ref, skip=2.0, bound=0.2)
    assert m["position_rmse"] == pytest.approx(0.1)
    assert m["position_max"] == pytest.approx(0.1)
    assert m["success"]
    assert not episode_metrics(t, pos, ref, skip=0.0, bound=0.2)["success"]


def test_success_needs_no_termination_and_error_within_bound():
    n = 100
    ref = np.zeros((n, 3))
    pos = ref + [0.3, 0, 0]
    assert episode_metrics(_t(n), pos, ref, bound=0.5)["success"]
    assert not episode_metrics(_t(n), pos, ref, bound=0.25)["success"]
    assert not episode_metrics(_t(n), pos, ref, bound=0.5, terminated=True)["success"]


@pytest.mark.parametrize("center", [math.pi, -math.pi])
def test_attitude_error_wraps_around_pi(center):
    n = 200
    att = np.zeros((n, 3))
    des = np.zeros((n, 3))
    # yaw just below +pi against a command just above -pi: 0.02 rad apart, not 2 pi - 0.02
    att[:, 2] = math.pi - 0.01
    des[:, 2] = -math.pi + 0.01
    if center < 0:
        att, des = des, att
    m = episode_metrics(_t(n), np.zeros((n, 3)), np.zeros((n, 3)), att, attitude_command=des)
    assert m["attitude_cmd_rmse_deg"] == pytest.approx(math.degrees(0.02), rel=1e-9)


def test_attitude_rmse_combines_the_three_angles():
    """The geodesic angle of R_cmd^T R: for a command Ry(theta) Rx(phi) against level flight,
    cos(angle) = (trace - 1) / 2 with trace = cos(theta) + cos(phi) + cos(theta) cos(phi)."""
    n = 100
    att = np.zeros((n, 3))
    des = np.tile([0.03, -0.04, 0.0], (n, 1))
    m = episode_metrics(_t(n), np.zeros((n, 3)), np.zeros((n, 3)), att, attitude_command=des)
    tr = math.cos(0.04) + math.cos(0.03) + math.cos(0.04) * math.cos(0.03)
    assert m["attitude_cmd_rmse_deg"] == pytest.approx(math.degrees(math.acos((tr - 1) / 2)), rel=1e-9)
    assert m["attitude_cmd_rmse_deg"] == pytest.approx(math.degrees(0.05), rel=1e-3)  # ~ the Euler norm
    assert "attitude_cmd_rmse_deg" not in episode_metrics(_t(n), np.zeros((n, 3)), np.zeros((n, 3)), att)
    # A policy commands no attitude: all-NaN commands give NaN, not an error.
    nan = episode_metrics(_t(n), np.zeros((n, 3)), np.zeros((n, 3)), att, attitude_command=np.full((n, 3), np.nan))
    assert math.isnan(nan["attitude_cmd_rmse_deg"])


def _reference(n, acc=(0.0, 0.0, 0.0), yaw=0.0):
    ref = np.zeros((n, 12))
    ref[:, L.REF_ACC] = acc
    ref[:, 9] = yaw
    return ref


def test_reference_attitude_is_the_flat_output_attitude():
    """Hovering at the reference's heading is exact; a reference accelerating along +x at
    a = g tan(theta) asks for pitch theta (thrust tilted towards +x); heading errors count."""
    n, g = 50, 9.81
    zeros = np.zeros((n, 3))
    att = np.tile([0.0, 0.0, 0.7], (n, 1))
    m = episode_metrics(_t(n), zeros, zeros, att, reference=_reference(n, yaw=0.7), g=g)
    assert m["attitude_rmse_deg"] == pytest.approx(0.0, abs=1e-12)
    theta = 0.3
    att = np.tile([0.0, theta, 0.0], (n, 1))
    m = episode_metrics(_t(n), zeros, zeros, att, reference=_reference(n, acc=(g * math.tan(theta), 0, 0)), g=g)
    assert m["attitude_rmse_deg"] == pytest.approx(0.0, abs=1e-9)
    m = episode_metrics(_t(n), zeros, zeros, np.zeros((n, 3)), reference=_reference(n, acc=(g * math.tan(theta), 0, 0)))
    assert m["attitude_rmse_deg"] == pytest.approx(math.degrees(theta), rel=1e-9)
    m = episode_metrics(_t(n), zeros, zeros, np.zeros((n, 3)), reference=_reference(n, yaw=-0.2))
    assert m["attitude_rmse_deg"] == pytest.approx(math.degrees(0.2), rel=1e-9)
    # Tiny errors keep their precision (an inner loop tracking to 1e-5 deg).
    tiny = math.radians(1e-5)
    m = episode_metrics(_t(n), zeros, zeros, np.tile([tiny, 0, 0], (n, 1)), reference=_reference(n))
    assert m["attitude_rmse_deg"] == pytest.approx(1e-5, rel=1e-6)


def test_reference_attitude_matches_random_rotations():
    from quad_gym.metrics import attitude_angle, euler_to_quaternion, reference_attitude

    rng = np.random.default_rng(3)
    n = 200
    ref = np.zeros((n, 12))
    ref[:, L.REF_ACC] = rng.normal(0, 3, (n, 3))
    ref[:, 9] = rng.uniform(-math.pi, math.pi, n)
    q = reference_attitude(ref)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
    from quad_gym.dynamics import quat_to_rotmat

    for i in range(0, n, 17):
        R = quat_to_rotmat(q[i])
        thrust = ref[i, 6:9] + [0, 0, 9.81]
        np.testing.assert_allclose(R[:, 2], thrust / np.linalg.norm(thrust), atol=1e-12)
        # heading: body y is perpendicular to (cos psi, sin psi, 0), so body x lies in its plane with z
        assert abs(R[0, 1] * math.cos(ref[i, 9]) + R[1, 1] * math.sin(ref[i, 9])) < 1e-12
    e = rng.uniform(-1, 1, (n, 3))
    f = e + rng.normal(0, 0.1, (n, 3))
    a = attitude_angle(euler_to_quaternion(e), euler_to_quaternion(f))
    for i in range(0, n, 23):
        Ra, Rb = quat_to_rotmat(euler_to_quaternion(e[i])), quat_to_rotmat(euler_to_quaternion(f[i]))
        assert a[i] == pytest.approx(math.acos(np.clip((np.trace(Ra.T @ Rb) - 1) / 2, -1, 1)), abs=1e-7)


def test_wrap_angle_range():
    a = np.array([-3 * math.pi, -math.pi, 0.0, math.pi, 3 * math.pi + 0.1, 7.0])
    w = wrap_angle(a)
    assert np.all(w > -math.pi - 1e-12) and np.all(w <= math.pi + 1e-12)
    np.testing.assert_allclose(np.cos(w), np.cos(a), atol=1e-12)
    assert wrap_angle(math.pi) == pytest.approx(math.pi)
    assert wrap_angle(-math.pi) == pytest.approx(math.pi)  # (-pi, pi]


def test_saturation_fraction_on_a_constructed_series():
    lo, hi = 100.0, 1200.0
    n = 400
    omega = np.full((n, 4), 800.0)
    omega[:50, 2] = hi  # 50 steps at the upper limit (one rotor is enough)
    omega[100:130, 0] = lo  # 30 steps at the lower limit
    omega[200:210, :] = hi - 0.5e-3 * (hi - lo)  # within 0.1 % of the limit: saturated
    omega[300:320, 1] = hi - 2e-3 * (hi - lo)  # 0.2 % away: not saturated
    m = episode_metrics(_t(n), np.zeros((n, 3)), np.zeros((n, 3)), omega=omega, omega_limits=(lo, hi))
    assert m["saturation"] == pytest.approx((50 + 30 + 10) / n)


def test_chatter_and_effort_on_constructed_series():
    n, hover, delta = 301, 860.0, 7.5
    omega = np.full((n, 4), hover)
    omega[1::2, :] += delta  # alternates every step: |diff| = delta on every rotor and step
    m = episode_metrics(_t(n), np.zeros((n, 3)), np.zeros((n, 3)), omega=omega, omega_hover=hover)
    assert m["chatter"] == pytest.approx(delta, rel=1e-12)
    expected_effort = (151 * 1.0 + 150 * ((hover + delta) / hover) ** 2) / n
    assert m["effort"] == pytest.approx(expected_effort, rel=1e-12)
    steady = episode_metrics(_t(n), np.zeros((n, 3)), np.zeros((n, 3)), omega=np.full((n, 4), math.sqrt(2) * hover),
                             omega_hover=hover)
    assert steady["effort"] == pytest.approx(2.0)
    assert steady["chatter"] == 0.0


def test_non_finite_command_rows_are_ignored():
    n = 100
    omega = np.full((n, 4), 500.0)
    omega[-1] = np.nan  # the command at an episode's final state is not part of the record
    m = episode_metrics(_t(n), np.zeros((n, 3)), np.zeros((n, 3)), omega=omega, omega_limits=(100.0, 1200.0),
                        omega_hover=500.0)
    assert m["saturation"] == 0.0 and m["effort"] == pytest.approx(1.0) and m["chatter"] == 0.0
    assert rmse(np.array([[3.0, 4.0], [np.nan, 1.0]])) == pytest.approx(5.0)


def test_bootstrap_ci_basic_properties():
    assert bootstrap_ci([2.5]) == (2.5, 2.5, 2.5)
    assert all(math.isnan(v) for v in bootstrap_ci([]))
    assert all(math.isnan(v) for v in bootstrap_ci([np.nan]))
    v = np.random.default_rng(1).normal(size=40)
    a, b = bootstrap_ci(v, seed=3), bootstrap_ci(v, seed=3)
    assert a == b  # deterministic for a seed
    mean, lo, hi = a
    assert lo < mean < hi
    assert mean == pytest.approx(v.mean())
    assert bootstrap_ci(np.append(v, np.nan), seed=3) == a  # NaNs dropped


def test_bootstrap_interval_covers_the_true_mean_at_the_nominal_rate():
    reps, n, mu, sigma = 200, 40, 1.5, 2.0
    rng = np.random.default_rng(12345)
    covered = 0
    for k in range(reps):
        x = rng.normal(mu, sigma, size=n)
        _, lo, hi = bootstrap_ci(x, level=0.95, n_boot=1000, seed=k)
        covered += lo <= mu <= hi
    # Binomial(200, 0.95): sd = 3.1; percentile intervals under-cover slightly at n = 40.
    sd = math.sqrt(reps * 0.95 * 0.05)
    assert reps * 0.95 - 3.5 * sd <= covered <= reps, covered


def test_bootstrap_interval_level_is_honoured():
    reps, n = 200, 40
    rng = np.random.default_rng(7)
    covered = 0
    for k in range(reps):
        x = rng.normal(0.0, 1.0, size=n)
        _, lo, hi = bootstrap_ci(x, level=0.5, n_boot=1000, seed=k)
        covered += lo <= 0.0 <= hi
    sd = math.sqrt(reps * 0.5 * 0.5)
    assert abs(covered - reps * 0.5) <= 3.5 * sd + 0.05 * reps, covered


@pytest.mark.slow  # near the fast tier's 2 CPU-s guard on a fresh machine
def test_metric_stream_row_by_row_equals_blocks_bit_for_bit():
    """MetricStream fed one row at a time (add_row, folded every ``block`` rows) gives the
    same bits as the same rows in blocks of that size (add), and the episode_metrics values:
    random episodes of different lengths (blocks crossed), commands beyond the limits."""
    from quad_gym.metrics import MetricStream

    rng = np.random.default_rng(5)
    T, N, dt = 150, 5, 0.01
    pos, ref = rng.normal(size=(T, N, 3)), rng.normal(size=(T, N, 12))
    att, cmd = 0.3 * rng.normal(size=(T, N, 3)), 0.3 * rng.normal(size=(T, N, 3))
    omega = rng.uniform(50.0, 1250.0, size=(T, N, 4))
    reward = rng.normal(size=(T, N))
    steps = np.array([149, 120, 64, 3, 100])
    omega[steps, np.arange(N)] = np.nan  # no command at an episode's last row (as the runner gives)
    alive = np.arange(T)[:, None] <= steps[None, :]
    lims = (np.full(N, 100.0), np.full(N, 1200.0))
    kw = dict(skip=0.5, steady_after=0.2, bound=2.0)
    rows, blocks = (MetricStream(N, dt, lims, np.full(N, 600.0), np.full(N, 9.81), block=64, **kw) for _ in range(2))
    clipped = np.clip(omega, 100.0, 1200.0)
    for k in range(T):
        rows.add_row(k, alive[k], pos[k], ref[k], att[k], cmd[k], omega[k], reward[k])
    for k0 in range(0, T, 64):
        sl = slice(k0, k0 + 64)
        blocks.add(k0, alive[sl], pos[sl], ref[sl], att[sl], cmd[sl], clipped[sl], reward[sl])
    t = np.arange(T) * dt
    for n in range(N):
        a, b = rows.result(n, n == 3), blocks.result(n, n == 3)
        assert json.dumps(a) == json.dumps(b)
        last = steps[n] + 1
        m = episode_metrics(t[:last], pos[:last, n], ref[:last, n, 0:3], att[:last, n], omega=clipped[:last, n],
                            omega_limits=(100.0, 1200.0), omega_hover=600.0, terminated=n == 3,
                            reference=ref[:last, n], attitude_command=cmd[:last, n], **kw)
        for key, value in m.items():
            assert a[key] == pytest.approx(value, rel=1e-12, abs=0.0, nan_ok=True), (n, key)
    with pytest.raises(ValueError, match="rows must follow"):
        rows.add_row(T + 1, alive[0], pos[0], ref[0], att[0], cmd[0], omega[0], reward[0])
