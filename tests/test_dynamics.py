"""Physics of quad_gym.dynamics.simulate against closed-form solutions and conservation laws.

Every expected value here comes from the equations of motion (docs/conventions.md and the
dynamics module docstring), never from a previous run of the code.
"""

import math

import numpy as np
import pytest

from quad_gym.dynamics import (
    S,
    STATE_SIZE,
    make_state,
    quat_to_euler,
    quat_to_rotmat,
    simulate,
    states_to_measured,
)
from quad_gym.envs import layout as L
from quad_gym.vehicle import X4_FLYER, Vehicle, pack_params

DT = 0.002  # physics step of the default env (500 Hz)
NO_DRAG = dict(drag_lin=0.0, drag_quad=0.0)


def _sim(state, omega, vehicle, steps, dt=DT, wind=(0.0, 0.0, 0.0)):
    """Advance one vehicle in place by ``steps`` RK4 steps; returns the contact flag."""
    s = state.reshape(1, STATE_SIZE)
    cmd = np.asarray(omega, dtype=np.float64).reshape(1, 4).copy()
    w = np.asarray(wind, dtype=np.float64).reshape(1, 3).copy()
    params = vehicle.to_array()[None].copy()
    contact = np.zeros(1, dtype=np.bool_)
    simulate(s, cmd, w, params, dt, steps, contact)
    return bool(contact[0])


def _mixer_eq6(vehicle):
    """W of eq (6) written from eqs (1)-(5) as printed (rotor 1 +x, 2 -y, 3 -x, 4 +y)."""
    b, d, k = vehicle.b, vehicle.arm, vehicle.k
    return np.array([[b, b, b, b], [0, -d * b, 0, d * b], [-d * b, 0, d * b, 0], [k, -k, k, -k]], dtype=np.float64)


def test_vehicle_mixer_is_eq6():
    v = Vehicle(arm=0.3, b=1.1e-5, k=2e-7)
    assert np.array_equal(v.mixer, _mixer_eq6(v))


def _rotors_for(vehicle, wrench):
    """Rotor speeds that produce ``wrench = [T, tau_x, tau_y, tau_z]`` through W (eq 6)."""
    w2 = np.linalg.solve(_mixer_eq6(vehicle), np.asarray(wrench, dtype=np.float64))
    assert np.all(w2 > vehicle.omega_min**2) and np.all(w2 < vehicle.omega_max**2)
    return np.sqrt(w2)


def _euler(state):
    return np.array(quat_to_euler(*state[S.QUAT]))


# --- hover and free fall ----------------------------------------------------------------


def test_hover_rotor_speed_holds_position_for_10_s():
    v = Vehicle(**NO_DRAG)
    w_h = math.sqrt(v.mass * v.g / (4.0 * v.b))
    assert w_h == pytest.approx(v.hover_omega, rel=1e-15)
    x0 = make_state(position=(1.0, -2.0, 5.0), rotors=(w_h,) * 4)
    x = x0.copy()
    for _ in range(100):  # 100 control periods of 0.1 s
        _sim(x, [w_h] * 4, v, 50)
    assert np.max(np.abs(x[S.POS] - x0[S.POS])) < 1e-9
    assert np.max(np.abs(x[S.VEL])) < 1e-9
    assert np.allclose(x[S.QUAT], [1, 0, 0, 0], atol=1e-15, rtol=0)
    assert np.all(x[S.RATES] == 0.0)


def test_free_fall_with_rotors_stopped_is_a_parabola():
    v = Vehicle(omega_min=0.0, **NO_DRAG)
    z0, vx0 = 2000.0, 1.5
    x = make_state(position=(0.0, 0.0, z0), velocity=(vx0, 0.0, 0.0))
    t = 0.0
    for _ in range(10):
        _sim(x, [0.0] * 4, v, 250)  # 0.5 s per call
        t += 250 * DT
        # RK4 is exact for a constant acceleration: only rounding remains.
        assert x[2] == pytest.approx(z0 - 0.5 * v.g * t * t, abs=1e-8)
        assert x[5] == pytest.approx(-v.g * t, abs=1e-10)
        assert x[0] == pytest.approx(vx0 * t, abs=1e-10)
        assert np.all(x[S.ROTORS] == 0.0)


# --- torques through the mixer -----------------------------------------------------------


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_pure_body_torque_from_rest_gives_tau_over_J(axis):
    v = Vehicle(Jx=0.07, Jy=0.09, Jz=0.149, omega_min=0.0, **NO_DRAG)
    tau = np.zeros(3)
    tau[axis] = [0.4, -0.3, 0.05][axis]
    w = _rotors_for(v, [v.mass * v.g, *tau])
    J = np.array([v.Jx, v.Jy, v.Jz])
    alpha = tau / J
    x = make_state(position=(0.0, 0.0, 50.0), rotors=w)
    t = 0.0
    for _ in range(5):
        _sim(x, w, v, 10)
        t += 10 * DT
        # Rotation about one principal axis from rest: Omega x J Omega = 0 throughout,
        # so Omega = alpha t and the rotation angle is alpha t^2 / 2 (exact kinematics).
        assert np.allclose(x[S.RATES], alpha * t, rtol=1e-12, atol=1e-14)
        angle = 0.5 * alpha[axis] * t * t
        half = 0.5 * angle
        q_exp = np.zeros(4)
        q_exp[0] = math.cos(half)
        q_exp[1 + axis] = math.sin(half)
        assert np.allclose(x[S.QUAT], q_exp, rtol=0, atol=1e-12)
    euler = _euler(x)
    assert euler[axis] == pytest.approx(0.5 * alpha[axis] * t * t, rel=1e-9)
    assert np.allclose(np.delete(euler, axis), 0.0, atol=1e-14)


def test_torque_signs_follow_the_conventions():
    """+tau_x rolls the thrust towards -y, +tau_y pitches it towards +x (docs/conventions.md)."""
    v = Vehicle(**NO_DRAG)
    for wrench, check in (
        ([v.mass * v.g, 0.3, 0.0, 0.0], lambda x, rz: rz[1] < 0 and abs(rz[0]) < 1e-12),
        ([v.mass * v.g, 0.0, 0.3, 0.0], lambda x, rz: rz[0] > 0 and abs(rz[1]) < 1e-12),
        ([v.mass * v.g, 0.0, 0.0, 0.03], lambda x, rz: x[12] > 1e-3 and abs(x[10]) < 1e-12 and abs(x[11]) < 1e-12),
    ):
        w = _rotors_for(v, wrench)
        x = make_state(position=(0.0, 0.0, 10.0), rotors=w)
        _sim(x, w, v, 50)
        rz = quat_to_rotmat(x[S.QUAT])[:, 2]
        assert check(x, rz), (wrench, rz, x[S.RATES])


# --- torque-free rigid body ------------------------------------------------------------


def test_torque_free_tumbling_conserves_world_momentum_and_energy():
    v = Vehicle(omega_min=0.0, Jx=0.082, Jy=0.11, Jz=0.149, **NO_DRAG)
    J = np.diag([v.Jx, v.Jy, v.Jz])
    x = make_state(position=(0.0, 0.0, 1000.0), rates=(2.0, 0.1, 3.0))

    def invariants(s):
        om = s[S.RATES]
        L = quat_to_rotmat(s[S.QUAT]) @ (J @ om)
        return L, 0.5 * om @ J @ om

    L0, E0 = invariants(x)
    max_dL = max_dE = max_dq = 0.0
    moved = 0.0
    for _ in range(100):  # 10 s
        _sim(x, [0.0] * 4, v, 50)
        L, E = invariants(x)
        max_dL = max(max_dL, np.linalg.norm(L - L0) / np.linalg.norm(L0))
        max_dE = max(max_dE, abs(E - E0) / E0)
        max_dq = max(max_dq, abs(np.linalg.norm(x[S.QUAT]) - 1.0))
        moved = max(moved, np.linalg.norm(x[S.RATES] - [2.0, 0.1, 3.0]))
    assert moved > 0.5  # the body rates really change (non-trivial tumbling)
    assert max_dL < 1e-9  # RK4 at 500 Hz: ~3e-12 observed
    assert max_dE < 1e-9
    assert max_dq < 1e-14


@pytest.mark.parametrize("case", ["pitch_90", "flip"])
def test_gimbal_lock_and_flip_stay_finite(case):
    v = Vehicle(omega_min=0.0, **NO_DRAG)
    if case == "pitch_90":
        # Start exactly at theta = 90 deg (the Euler singularity) and keep pitching.
        x = make_state(position=(0.0, 0.0, 500.0), euler=(0.0, math.pi / 2, 0.0), rates=(0.3, 0.5, -0.2))
    else:
        # A full flip about the pitch axis in 1 s, through +-90 deg and upside down.
        x = make_state(position=(0.0, 0.0, 500.0), rates=(0.0, 2.0 * math.pi, 0.0))
    thetas = []
    meas = np.empty((1, 12))
    for _ in range(250):
        _sim(x, [0.0] * 4, v, 2)
        assert np.all(np.isfinite(x))
        states_to_measured(x[None], meas)
        assert np.all(np.isfinite(meas))
        phi, theta, psi = meas[0, L.MEAS_EULER]
        assert -math.pi <= phi <= math.pi and -math.pi / 2 <= theta <= math.pi / 2 and -math.pi <= psi <= math.pi
        thetas.append(theta)
    if case == "flip":
        # The body z axis went all the way round: upside down half-way, upright at the end.
        R = quat_to_rotmat(x[S.QUAT])
        assert R[2, 2] == pytest.approx(1.0, abs=1e-9)
        assert max(thetas) > 1.5 and min(thetas) < -1.5


# --- aerodynamics and motors -------------------------------------------------------------


def test_drag_at_rest_in_steady_wind():
    v = X4_FLYER
    wind = np.array([4.0, -3.0, 1.2])
    speed = np.linalg.norm(wind)
    a_exp = (v.drag_lin + v.drag_quad * speed) * wind / v.mass
    h = 1e-5
    x = make_state(position=(0.0, 0.0, 10.0), rotors=(v.hover_omega,) * 4)
    _sim(x, [v.hover_omega] * 4, v, 1, dt=h, wind=wind)
    a = x[S.VEL] / h
    # Forward-difference error is O(h * c / m) relative: ~1e-6 here.
    assert np.allclose(a, a_exp, rtol=1e-5, atol=1e-9)
    # Towards the wind direction.
    assert np.dot(a, wind) / (np.linalg.norm(a) * speed) == pytest.approx(1.0, abs=1e-9)


def test_drag_acts_on_air_relative_velocity():
    """Moving with the air gives no drag; the terminal speed solves (c1 + c2 v) v = m g."""
    v = Vehicle(omega_min=0.0)
    wind = np.array([3.0, 1.0, 0.0])
    x = make_state(position=(0.0, 0.0, 5000.0), velocity=wind, rotors=(0.0,) * 4)
    _sim(x, [0.0] * 4, v, 10, wind=wind)
    assert np.allclose(x[3:5], wind[:2], rtol=0, atol=1e-9)  # horizontal: no drag
    # Fall until terminal speed (c2 v^2 + c1 v - m g = 0).
    x = make_state(position=(0.0, 0.0, 50000.0))
    for _ in range(60):
        _sim(x, [0.0] * 4, v, 500)
    c1, c2, mg = v.drag_lin, v.drag_quad, v.mass * v.g
    v_term = (-c1 + math.sqrt(c1 * c1 + 4 * c2 * mg)) / (2 * c2)
    assert -x[5] == pytest.approx(v_term, rel=1e-6)


def test_motor_lag_is_the_exact_first_order_step_response():
    tau = 0.05
    v = Vehicle(motor_tau=tau, **NO_DRAG)
    w0, wc = 400.0, 1000.0
    x = make_state(position=(0.0, 0.0, 100.0), rotors=(w0,) * 4)
    t = 0.0
    for k in range(1, 41):
        _sim(x, [wc] * 4, v, 5)
        t += 5 * DT
        w_exp = wc + (w0 - wc) * math.exp(-t / tau)
        assert np.allclose(x[S.ROTORS], w_exp, rtol=1e-12, atol=0)
        # The lag acts inside the integration: the climb speed is the integral of the
        # lagged thrust, int_0^t b sum w(s)^2 ds / m - g t, in closed form.
        d = w0 - wc
        integral = wc * wc * t + 2 * wc * d * tau * (1 - math.exp(-t / tau)) + d * d * tau / 2 * (1 - math.exp(-2 * t / tau))
        vz_exp = 4 * v.b * integral / v.mass - v.g * t
        # RK4 on a time-only forcing is Simpson's rule: error h^5/2880 max|f''''| per step,
        # ~2e-10 m/s here; holding the rotors at their start-of-step speed would be ~1e-3.
        assert x[5] == pytest.approx(vz_exp, rel=0, abs=1e-8 * k)


def test_ideal_motors_reach_the_command_in_one_step():
    v = Vehicle(**NO_DRAG)
    x = make_state(position=(0.0, 0.0, 100.0), rotors=(300.0,) * 4)
    _sim(x, [700.0, 800.0, 900.0, 1000.0], v, 1)
    assert np.array_equal(x[S.ROTORS], [700.0, 800.0, 900.0, 1000.0])


@pytest.mark.parametrize("tau", [0.0, 0.03])
def test_rotor_commands_are_saturated_to_the_vehicle_range(tau):
    v = Vehicle(omega_min=150.0, omega_max=1100.0, motor_tau=tau, **NO_DRAG)
    w0 = 600.0
    x = make_state(position=(0.0, 0.0, 1000.0), rotors=(w0,) * 4)
    cmd = np.array([5000.0, -300.0, 0.0, 1e9])
    target = np.array([1100.0, 150.0, 150.0, 1100.0])
    t = 0.0
    for _ in range(20):
        _sim(x, cmd, v, 5)
        t += 5 * DT
        e = math.exp(-t / tau) if tau > 0 else 0.0
        assert np.allclose(x[S.ROTORS], target + (w0 - target) * e, rtol=1e-12, atol=1e-9)
        assert np.all(x[S.ROTORS] <= 1100.0 + 1e-9) and np.all(x[S.ROTORS] >= 150.0 - 1e-9)
    # The command array is an input, not modified.
    assert cmd[3] == 1e9


# --- ground ------------------------------------------------------------------------------


def test_dropped_vehicle_lands_and_stays_on_the_ground():
    v = X4_FLYER
    x = make_state(position=(0.0, 0.0, 1.0), rotors=(v.omega_min,) * 4)
    contacts = []
    for _ in range(300):  # 3 s at 100 Hz control
        contacts.append(_sim(x, [v.omega_min] * 4, v, 5))
        assert x[2] >= 0.0  # never below the ground plane
        if contacts[-1]:
            assert x[2] == 0.0
    first = contacts.index(True)
    # Lands after roughly sqrt(2 h / g) = 0.45 s (the idle thrust and drag slow it a bit).
    assert 0.40 <= (first + 1) * 5 * DT <= 0.55
    assert all(contacts[first:])  # contact every call once landed
    assert x[2] == 0.0 and np.all(x[S.VEL] == 0.0) and np.all(x[S.RATES] == 0.0)


def test_contact_flag_is_false_in_the_air():
    v = X4_FLYER
    x = make_state(position=(0.0, 0.0, 3.0), rotors=(v.hover_omega,) * 4)
    assert not _sim(x, [v.hover_omega] * 4, v, 5)


# --- batching ----------------------------------------------------------------------------


def test_batched_simulate_equals_single_calls_bit_for_bit():
    rng = np.random.default_rng(7)
    n = 6
    vehicles = [
        Vehicle(
            mass=rng.uniform(2.0, 5.0), arm=rng.uniform(0.2, 0.4), Jx=rng.uniform(0.05, 0.1),
            Jy=rng.uniform(0.05, 0.1), Jz=rng.uniform(0.1, 0.2), b=1.323e-5 * rng.uniform(0.9, 1.1),
            k=1.069e-7 * rng.uniform(0.8, 1.2), drag_lin=rng.uniform(0, 0.2), drag_quad=rng.uniform(0, 0.1),
            motor_tau=[0.0, 0.02, 0.05][i % 3], omega_max=1300.0,
        )
        for i in range(n)
    ]
    params = pack_params(vehicles)
    states = np.stack([
        make_state(rng.uniform([-5, -5, 0.2], [5, 5, 20]), rng.normal(0, 2, 3), rng.uniform(-1, 1, 3),
                   rng.normal(0, 2, 3), rng.uniform(100, 1200, 4))
        for _ in range(n)
    ])
    states[0, 2] = 0.01  # one about to touch the ground
    states[0, 5] = -3.0
    cmd = rng.uniform(0, 1400, (n, 4))
    wind = rng.normal(0, 4, (n, 3))
    batch = states.copy()
    contact = np.zeros(n, dtype=np.bool_)
    simulate(batch, cmd, wind, params, DT, 7, contact)
    for i in range(n):
        one = states[i : i + 1].copy()
        c1 = np.zeros(1, dtype=np.bool_)
        simulate(one, cmd[i : i + 1].copy(), wind[i : i + 1].copy(), params[i : i + 1].copy(), DT, 7, c1)
        assert np.array_equal(one[0], batch[i])
        assert c1[0] == contact[i]
    assert contact[0] and not np.array_equal(batch, states)


def test_spin_up_and_spin_down_follow_their_own_exact_first_order_responses():
    up, down = 0.0125, 0.025  # RotorS's Hummingbird constants
    v = Vehicle(motor_tau=up, motor_tau_down=down, **NO_DRAG)
    w0 = np.array([900.0, 700.0, 900.0, 700.0])
    wc = np.array([1000.0, 500.0, 1000.0, 500.0])  # rotors 1, 3 spin up; 2, 4 spin down
    x = make_state(position=(0.0, 0.0, 100.0), rotors=tuple(w0))
    t = 0.0
    for _ in range(20):
        _sim(x, wc, v, 5)
        t += 5 * DT
        tau = np.where(wc > w0, up, down)
        assert np.allclose(x[S.ROTORS], wc + (w0 - wc) * np.exp(-t / tau), rtol=1e-12, atol=0)
    # A command that reverses mid-flight switches each rotor to the other constant at once.
    w1 = x[S.ROTORS].copy()
    _sim(x, w0, v, 5)
    tau = np.where(w0 > w1, up, down)
    assert np.allclose(x[S.ROTORS], w0 + (w1 - w0) * np.exp(-5 * DT / tau), rtol=1e-12, atol=0)


def test_equal_up_and_down_constants_are_the_symmetric_lag_bit_for_bit():
    rng = np.random.default_rng(3)
    x0 = make_state(position=(0.0, 0.0, 50.0), euler=(0.2, -0.1, 0.3), rates=(1.0, -2.0, 0.5), rotors=(850.0,) * 4)
    cmds = rng.uniform(300.0, 1150.0, (30, 4))
    runs = []
    for v in (Vehicle(motor_tau=0.03), Vehicle(motor_tau=0.03, motor_tau_down=0.03)):
        x = x0.copy()
        for c in cmds:
            _sim(x, c, v, 5)
        runs.append(x)
    assert np.array_equal(runs[0], runs[1])
