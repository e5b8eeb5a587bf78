"""Tests of baselines.agdi (AGDI / GDI of the paper, sections IV-VI)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from quad_gym.baselines.agdi import (
    MODEL_ERROR_OFF,
    AGDI,
    D,
    FLAG_TILT,
    GDI,
    AGDIGains,
    AGDIPaper,
    CHAT_UNIT_GAINS,
    LAG_BANDWIDTH,
    LAG_LOOPS,
    NU_MIN,
    NU_UNIT_GAINS,
    gains_for_vehicle,
    inertia_scale,
    nu_floor_for_stability,
    paper_gains,
    sampled_stiffness_limit,
)
from quad_gym.baselines.agdi_equations import attitude_F_G, null_projector, particular_torques, scaled_inverse
from quad_gym.baselines.rollout import run_episodes
from quad_gym.baselines.tuning.agdi import AT_REST, SCENARIOS, Scenario, scenario_env
from quad_gym.tasks import make_task, reference_trajectory
from quad_gym.vehicle import CRAZYFLIE2, HUMMINGBIRD, X4_FLYER, P
from quad_gym.envs import layout as L

G = X4_FLYER.g
M = X4_FLYER.mass


def _at_ref(ref, att=(0.0, 0.0, 0.0), rates=(0.0, 0.0, 0.0)):
    """A measured state sitting exactly on the reference (zero position/velocity error)."""
    meas = np.zeros((ref.shape[0], 12))
    meas[:, L.MEAS_POS] = ref[:, L.REF_POS]
    meas[:, L.MEAS_VEL] = ref[:, L.REF_VEL]
    meas[:, L.MEAS_EULER] = att
    meas[:, L.MEAS_RATES] = rates
    return meas


# ---------------------------------------------------------------- pure helpers


def test_scaled_inverse_tends_to_pinv():
    rng = np.random.default_rng(1)
    for _ in range(20):
        A = rng.normal(size=3) * 10.0 ** rng.uniform(-2, 2)
        pinv = np.linalg.pinv(A[None, :]).ravel()
        prev = np.inf
        for nu in (1e-1, 1e-3, 1e-6, 1e-9):
            err = np.linalg.norm(scaled_inverse(A, nu) - pinv)
            assert err <= prev + 1e-15
            prev = err
        np.testing.assert_allclose(scaled_inverse(A, 1e-12 * (A @ A)), pinv, rtol=1e-9)
        np.testing.assert_allclose(scaled_inverse(A, 0.0), pinv, rtol=1e-12)
        # eq (41) as written
        nu = 0.37
        np.testing.assert_allclose(scaled_inverse(A, nu), A / (A @ A + nu), rtol=1e-14)
    assert np.all(scaled_inverse(np.zeros(3), 0.0) == 0.0)
    assert np.all(scaled_inverse(np.zeros(3), 1.0) == 0.0)


def test_projector_identities():
    rng = np.random.default_rng(2)
    for _ in range(20):
        A = rng.normal(size=3)
        P = null_projector(A, np.linalg.pinv(A[None, :]).ravel())
        np.testing.assert_allclose(P @ P, P, atol=1e-12)  # idempotent
        np.testing.assert_allclose(P, P.T, atol=1e-12)  # symmetric
        np.testing.assert_allclose(A @ P, 0.0, atol=1e-12)  # A P = 0
        np.testing.assert_allclose(P @ A, 0.0, atol=1e-12)  # P A^T = 0: P A+ B = 0
        assert abs(np.trace(P) - 2.0) < 1e-12  # rank 2
        # Scaled projector I - A* A: P A^T = A^T nu / (A A^T + nu), eigenvalue along A
        nu = 0.5
        Ps = null_projector(A, scaled_inverse(A, nu))
        lam = nu / (A @ A + nu)
        np.testing.assert_allclose(Ps @ A, lam * A, atol=1e-12)
        np.testing.assert_allclose(A @ Ps, lam * A, atol=1e-12)
        np.testing.assert_allclose(Ps, Ps.T, atol=1e-12)
        assert np.all(np.linalg.eigvalsh(Ps) > 0.0)


def test_F_G_match_euler_kinematics():
    """theta'' = F + G tau (eq 15) against a finite difference of eqs (9) and (13)."""
    rng = np.random.default_rng(3)
    J = X4_FLYER.inertia

    def euler_rates(att, om):
        phi, th = att[0], att[1]
        gam = np.array([[1, math.sin(phi) * math.tan(th), math.cos(phi) * math.tan(th)],
                        [0, math.cos(phi), -math.sin(phi)],
                        [0, math.sin(phi) / math.cos(th), math.cos(phi) / math.cos(th)]])
        return gam @ om

    for _ in range(10):
        att = rng.uniform(-0.6, 0.6, 3)
        om = rng.normal(size=3)
        tau = rng.normal(size=3) * 0.2
        F, Gm = attitude_F_G(att, om)
        om_dot = np.linalg.solve(J, tau - np.cross(om, J @ om))
        h = 1e-6
        r0 = euler_rates(att, om)
        r1 = euler_rates(att + h * r0, om + h * om_dot)
        np.testing.assert_allclose((r1 - r0) / h, F + Gm @ tau, rtol=1e-4, atol=1e-4)


def test_kernel_matches_numpy_reference():
    """The kernel's particular torque A* B (and chi, chi') equals the numpy version."""
    rng = np.random.default_rng(4)
    c = AGDI(num_envs=3, gains=AGDIGains(kappa1=0.7, kappa2=1.3, kappa3=0.4, **MODEL_ERROR_OFF))  # the printed law
    meas = rng.normal(size=(3, 12)) * 0.2
    ref = rng.normal(size=(3, 12)) * 0.2
    for _ in range(3):
        c.compute(meas, ref)
    for n in range(3):
        d = c.diag[n]
        r = particular_torques(meas[n, 6:9], meas[n, 9:12], d[D.ATT_DES], d[D.ATT_DES_DOT],
                               d[D.ATT_DES_DDOT], c.gains, X4_FLYER, nu=d[D.NU])
        np.testing.assert_allclose(d[D.TAU_GDI], r["tau_scaled"], rtol=1e-9, atol=1e-12)
        assert d[D.CHI] == pytest.approx(r["chi"], rel=1e-12)
        assert d[D.CHI_DOT] == pytest.approx(r["chi_dot"], rel=1e-9)


def test_null_term_in_null_space_exact_projector():
    """With the exact projector, A (P zeta) = 0: the null control (eq 52, pre-multiplied
    by P) does not disturb the attitude constraint A tau = B."""
    rng = np.random.default_rng(8)
    c = AGDI(num_envs=4, projector="exact", gains=AGDIGains(kappa1=0.7, kappa2=1.3, kappa3=0.4, **MODEL_ERROR_OFF))
    meas = rng.normal(size=(4, 12)) * 0.3
    ref = rng.normal(size=(4, 12)) * 0.3
    for _ in range(3):
        c.compute(meas, ref)
    for n in range(4):
        d = c.diag[n]
        r = particular_torques(meas[n, 6:9], meas[n, 9:12], d[D.ATT_DES], d[D.ATT_DES_DOT],
                               d[D.ATT_DES_DDOT], c.gains, X4_FLYER, nu=d[D.NU])
        tn = d[D.TAU_NULL]
        assert np.linalg.norm(tn) > 1e-3
        assert abs(r["A"] @ tn) <= 1e-12 * np.linalg.norm(r["A"]) * np.linalg.norm(tn)


def test_nu_update_and_guard():
    """eq (40) integrated exactly over the step, with |e_a|^2 floored at ea_guard: at zero
    attitude error with a rate error nu is finite and follows the closed form."""
    g = AGDIGains(gamma=0.01, nu0=2.0, ea_guard=1e-6)
    c = AGDI(num_envs=1, gains=g)
    ref = np.zeros((1, 12))
    ref[0, 2] = 5.0
    rates = np.array([0.2, -0.1, 0.05])
    c.compute(_at_ref(ref, rates=rates), ref)
    assert np.all(c.diag[0, D.E_A] == 0.0)
    e = math.exp(-c.dt)
    expected = e * g.nu0 + (1.0 - e) * g.gamma * (rates @ rates) / g.ea_guard
    assert c.nu[0] == pytest.approx(expected, rel=1e-12)
    assert np.all(np.isfinite(c.omega))


def test_scaled_inverse_removes_blow_up():
    """Passing through zero attitude error with a non-zero error rate: A+ B grows like
    1/|e_a|, A* B stays bounded (eqs 38 vs 42)."""
    rates = np.array([0.3, -0.2, 0.1])
    pinv, scaled = [], []
    for e in (1e-1, 1e-2, 1e-3, 1e-4, 1e-5):
        att_d = np.array([e, -e, 0.5 * e])
        r = particular_torques(np.zeros(3), rates, att_d, np.zeros(3), np.zeros(3), nu=0.01)
        pinv.append(np.linalg.norm(r["tau_pinv"]))
        scaled.append(np.linalg.norm(r["tau_scaled"]))
    assert pinv[-1] > 1e3 * pinv[0]  # blows up
    assert pinv[-1] > 100.0  # N m, ~15x what the rotors can give (~6 N m)
    assert max(scaled) < 1.0 and scaled[-1] < scaled[0]  # bounded, vanishes


# ---------------------------------------------------------------- outer loop


def _outer(att, acc, yaw=0.0):
    c = AGDI(num_envs=1)
    ref = np.zeros((1, 12))
    ref[0, 2] = 5.0
    ref[0, L.REF_ACC] = acc
    ref[0, 9] = yaw
    meas = _at_ref(ref, att=(att[0], att[1], yaw))
    c.compute(meas, ref)
    return c, c.diag[0, D.ATT_CMD], c.wrench[0, 0]


@pytest.mark.parametrize("a", [0.5, 1.0, 2.0, 4.0])
def test_tilt_from_level_pure_x(a):
    # Linearised from level with psi = 0: M = T/m diag(1, -1), N = 0, T = m g, so the
    # 2x2 solve gives exactly theta_d = a / g, phi_d = 0; its error against the exact
    # tilt atan(a / g) is below (a/g)^3 / 3.
    c, (phi_c, theta_c), T = _outer((0.0, 0.0), (a, 0.0, 0.0))
    assert T == pytest.approx(M * G, rel=1e-12)
    assert phi_c == pytest.approx(0.0, abs=1e-12)
    assert theta_c == pytest.approx(a / G, rel=1e-12)
    assert abs(theta_c - math.atan(a / G)) <= (a / G) ** 3 / 3 + 1e-12


@pytest.mark.parametrize("a", [0.5, 2.0, 4.0])
def test_tilt_exact_at_fixed_point(a):
    # Measured attitude already at the exact tilt atan(a/g): the Newton step is zero and
    # eq (28) gives T = m sqrt(a^2 + g^2).
    th = math.atan(a / G)
    c, (phi_c, theta_c), T = _outer((0.0, th), (a, 0.0, 0.0))
    assert theta_c == pytest.approx(th, abs=1e-12)
    assert phi_c == pytest.approx(0.0, abs=1e-12)
    assert T == pytest.approx(M * math.hypot(a, G), rel=1e-12)
    # pure y acceleration: positive roll tilts the thrust towards -y
    ph = math.atan(a / G)
    c, (phi_c, theta_c), T = _outer((-ph, 0.0), (0.0, a, 0.0))
    assert phi_c == pytest.approx(-ph, abs=1e-12)
    assert theta_c == pytest.approx(0.0, abs=1e-12)
    assert T == pytest.approx(M * math.hypot(a, G), rel=1e-12)


def _f_xy(T, phi, theta, psi):
    """Horizontal acceleration of thrust T at attitude (phi, theta, psi), eq (20) z-up."""
    cf, sf, _ct, st, cp, sp = (math.cos(phi), math.sin(phi), math.cos(theta), math.sin(theta),
                              math.cos(psi), math.sin(psi))
    return T / M * np.array([cp * st * cf + sp * sf, sp * st * cf - cp * sf])


def test_tilt_newton_step_general_attitude():
    """At a general attitude (yaw, roll and pitch all non-zero) the 2x2 solve with the
    derived M = df/d(theta, phi), N = f is a Newton step: the residual of eq (20) after
    the step is quadratically small, |r1| <= |r0|^2 / g (a wrong M or N, e.g. the printed
    eqs 22-23 or M with its off-diagonal entries swapped, gives ratios of 10-30)."""
    rng = np.random.default_rng(7)
    worst = 0.0
    for _ in range(40):
        psi = rng.uniform(-math.pi, math.pi)
        phi0, th0 = rng.uniform(-0.45, 0.45, 2)  # where f equals the request
        phi, th = phi0 + rng.uniform(-0.03, 0.03), th0 + rng.uniform(-0.03, 0.03)  # measured
        T = M * G / (math.cos(phi) * math.cos(th))  # eq (28) with a_z = 0
        a = _f_xy(T, phi0, th0, psi)
        c = AGDI(num_envs=1, gains=AGDIGains(acc_xy_max=20.0))
        ref = np.zeros((1, 12))
        ref[0, 2] = 5.0
        ref[0, L.REF_ACC][L.HORIZONTAL] = a
        ref[0, 9] = psi
        c.compute(_at_ref(ref, att=(phi, th, psi)), ref)
        assert c.wrench[0, 0] == pytest.approx(T, rel=1e-12)
        assert not c.flags[0].any()
        phi_c, th_c = c.diag[0, D.ATT_CMD]
        r0 = np.linalg.norm(_f_xy(T, phi, th, psi) - a)
        r1 = np.linalg.norm(_f_xy(T, phi_c, th_c, psi) - a)
        worst = max(worst, r1 / (r0**2 / G))
    assert worst <= 1.0, worst


def test_tilt_with_yaw_and_limit():
    # Heading +y (psi = 90 deg): an acceleration towards +y is a positive pitch.
    c, (phi_c, theta_c), _ = _outer((0.0, 0.0), (0.0, 1.0, 0.0), yaw=math.pi / 2)
    assert theta_c == pytest.approx(1.0 / G, rel=1e-9)
    assert phi_c == pytest.approx(0.0, abs=1e-9)
    # A large request is clamped to the tilt limit (30 deg) and flagged.
    c, (phi_c, theta_c), _ = _outer((0.0, 0.0), (5.9, 0.0, 0.0))
    assert theta_c == pytest.approx(math.radians(c.gains.tilt_max_deg))
    assert c.flags[0, FLAG_TILT]


def test_hover_rotor_speeds():
    c = AGDI(num_envs=1)
    ref = np.zeros((1, 12))
    ref[0, 2] = 5.0
    meas = _at_ref(ref)
    for _ in range(5):
        w = c.compute(meas, ref)
    assert np.all(np.isfinite(w))
    np.testing.assert_allclose(w[0], X4_FLYER.hover_omega, rtol=1e-9)
    assert X4_FLYER.hover_omega == pytest.approx(861.1, abs=0.1)  # sqrt(m g / 4 b)
    np.testing.assert_allclose(c.wrench[0, 1:], 0.0, atol=1e-12)
    assert not c.saturated[0]
    assert c.attitude_desired.shape == (1, 3)
    assert np.array_equal(c.attitude_desired, c.diag[:, D.ATT_DES])  # at rest: command == filtered
    assert c.nu[0] > 0.0


def test_attitude_desired_is_the_position_loops_command_before_the_filter():
    """For the attitude RMSE, every controller reports the attitude its position loop
    commands; AGDI's is the outer-loop (phi_d, theta_d) before the command filter."""
    c = AGDI(num_envs=1)
    ref = np.zeros((1, 12))
    ref[0, 2] = 5.0
    ref[0, 9] = 0.3
    meas = _at_ref(ref)
    c.compute(meas, ref)  # the filter starts at the first command
    meas[0, 0] = 0.05  # then 5 cm off in x: a pitch step the filter only follows gradually
    c.compute(meas, ref)
    np.testing.assert_array_equal(c.attitude_desired[0, L.EULER_ROLL_PITCH], c.diag[0, D.ATT_CMD])
    assert c.attitude_desired[0, 2] == c.diag[0, D.ATT_DES][2] == pytest.approx(0.3)
    assert abs(c.attitude_desired[0, 1]) > abs(c.diag[0, D.ATT_DES][1])
    # What the inner loop tracks is the filter's output (base-class attitude_command).
    np.testing.assert_array_equal(c.attitude_command[0], c.diag[0, D.ATT_DES])
    assert c.attitude_command.shape == (1, 3)
    assert abs(c.attitude_command[0, 1]) < abs(c.attitude_desired[0, 1])
    c.reset()
    assert np.all(c.attitude_command == 0.0)


def test_sampled_stiffness_limit_is_the_zoh_stability_boundary():
    """K_lim = q / ((1 + eps) dt): just below it the sampled double integrator with the null
    term's damping c = q / (2 (1 + eps)) is stable, just above it is not."""
    g = AGDIGains()
    for dt in (0.01, 0.005, 0.002):
        k_lim = sampled_stiffness_limit(g, dt)
        for K, q in zip(k_lim, (g.q_rp, g.q_rp, g.q_yaw)):
            c = q / (2.0 * (1.0 + g.eps))
            for f, stable in ((0.99, True), (1.01, False)):
                A = np.array([[1.0, dt], [0.0, 1.0]]) - np.outer([dt * dt / 2, dt], [f * K, c])
                assert (np.abs(np.linalg.eigvals(A)).max() < 1.0) == stable
    # 100 Hz with the paper variant's gains: the review's 9292 s^-2 and nu 2.08e-3
    p = paper_gains()
    assert sampled_stiffness_limit(p, 0.01)[0] == pytest.approx(9292.3, abs=0.1)
    assert nu_floor_for_stability(p, X4_FLYER, 0.01) == pytest.approx(2.0806e-3, rel=1e-4)
    assert nu_floor_for_stability(p, X4_FLYER, 0.01, margin=5.0) == pytest.approx(5 * 2.0806e-3, rel=1e-4)
    with pytest.raises(ValueError, match="margin"):
        nu_floor_for_stability(p, X4_FLYER, 0.01, margin=0.0)


def test_nu_floor_is_a_projection():
    """nu = max(eq (40)'s exact step, nu_min); nu_min = 0 is eq (40) itself, and a floor
    above nu(0) starts nu at the floor."""
    ref = np.zeros((1, 12))
    ref[0, 2] = 5.0
    meas = _at_ref(ref, rates=(1e-3, 0.0, 0.0))
    e = math.exp(-0.01)
    for nu_min in (0.0, 0.5, 5.0):
        g = AGDIGains(gamma=0.01, nu0=2.0, ea_guard=1e-6, nu_min=nu_min)
        c = AGDI(num_envs=1, gains=g)
        assert c.nu[0] == max(2.0, nu_min)
        c.compute(meas, ref)
        law = e * max(2.0, nu_min) + (1.0 - e) * 0.01 * 1e-6 / 1e-6
        assert c.nu[0] == pytest.approx(max(law, nu_min), rel=1e-12)
    with pytest.raises(ValueError, match="nu_min"):
        AGDIGains(nu_min=-1e-3)


def test_shipped_gains_and_the_paper_variant():
    """AGDIGains() is baselines/tuned/agdi.json (the retune with the floor); AGDIPaper and
    GDI use baselines/tuned/agdi_paper.json, the first tuning with nu_min = 0."""
    assert AGDIGains() == AGDIGains.from_json()
    assert AGDIGains().nu_min > 0.0
    p = paper_gains()
    assert p.nu_min == 0.0
    assert AGDIPaper(num_envs=1).gains == p == GDI(num_envs=1).gains
    assert AGDI(num_envs=1).gains == AGDIGains()


def test_yaw_error_wrapped():
    c = AGDI(num_envs=1)
    ref = np.zeros((1, 12))
    ref[0, 2] = 5.0
    ref[0, 9] = math.pi - 0.01
    meas = _at_ref(ref, att=(0.0, 0.0, -math.pi + 0.01))
    c.compute(meas, ref)
    assert c.diag[0, D.E_A][2] == pytest.approx(0.02, abs=1e-12)


# ---------------------------------------------------------------- batching, reset, gains


def _random_inputs(rng, n):
    meas = rng.normal(size=(n, 12)) * 0.2
    meas[:, 2] += 5.0
    ref = rng.normal(size=(n, 12)) * 0.2
    ref[:, 2] += 5.0
    return meas, ref


def test_batched_equals_single_bit_for_bit():
    rng = np.random.default_rng(5)
    n = 5
    gains = [AGDIGains(), AGDIGains(c2=12.0, eta=0.2), AGDIGains(), AGDIGains(gamma=0.1), AGDIGains()]
    for cls in (AGDI, GDI):
        batch = cls(num_envs=n)
        for i, g in enumerate(gains):
            batch.set_env_gains(g, np.array([i]))
        singles = [cls(num_envs=1, gains=g) for g in gains]
        for _ in range(30):
            meas, ref = _random_inputs(rng, n)
            wb = batch.compute(meas, ref).copy()
            for i, s in enumerate(singles):
                ws = s.compute(meas[i : i + 1].copy(), ref[i : i + 1].copy())
                assert np.array_equal(ws[0], wb[i])
                assert np.array_equal(s.diag[0], batch.diag[i])
                assert np.array_equal(s.wrench[0], batch.wrench[i])


def test_reset_mask_only_those_envs():
    rng = np.random.default_rng(6)
    n = 4
    c = AGDI(num_envs=n)
    fresh = AGDI(num_envs=n)
    meas, ref = _random_inputs(rng, n)
    for _ in range(20):
        c.compute(meas, ref)
    before = c._state.copy()
    mask = np.array([True, False, True, False])
    c.reset(mask)
    assert np.array_equal(c._state[~mask], before[~mask])
    assert np.array_equal(c._state[mask], fresh._state[mask])
    assert not np.array_equal(c._state[mask], before[mask])
    # after reset, the reset envs behave exactly like fresh controllers
    meas2, ref2 = _random_inputs(rng, n)
    w = c.compute(meas2, ref2).copy()
    w_fresh = fresh.compute(meas2, ref2)
    assert np.array_equal(w[mask], w_fresh[mask])
    assert not np.array_equal(w[~mask], w_fresh[~mask])
    with pytest.raises(ValueError):
        c.reset(np.ones(3, dtype=bool))


@pytest.mark.parametrize("name", ["c1", "c6", "gamma", "eta", "q_rp", "filt_wn", "ea_guard", "g1"])
@pytest.mark.parametrize("value", [-1.0, float("nan"), float("inf")])
def test_bad_gains_raise(name, value):
    with pytest.raises(ValueError, match=name):
        AGDIGains(**{name: value})


def test_zero_allowed_only_where_documented():
    AGDIGains(gamma=0.0, eta=0.0, g2=0.0, chat0=0.0, pdot_weight=0.0)
    with pytest.raises(ValueError, match="a1"):
        AGDIGains(a1=0.0)
    with pytest.raises(ValueError, match="tilt_max_deg"):
        AGDIGains(tilt_max_deg=85.0)
    with pytest.raises(TypeError):
        AGDI(gains={"c1": 1.0})
    with pytest.raises(ValueError):
        AGDI(projector="nope")
    c = AGDI(num_envs=2)
    with pytest.raises(ValueError):
        c.compute(np.zeros((1, 12)), np.zeros((1, 12)))


def _flown(ctrl, sc, seeds=(0,), t0=5.0):
    """Closed loop through the project's runner (from rest on the reference, tuners' crash
    tilt 80 deg); returns (records, rollout, the rows where a command was computed)."""
    res = run_episodes(ctrl, scenario_env(sc), list(seeds), initial_state=AT_REST, skip=t0, traces=True)
    r = res.rollout
    return res.records, r, np.isfinite(r.extras["diag"][..., D.NU])


def _diag_stats(r, rows, t0=5.0):
    d = r.extras["diag"]
    late = rows & (r.t[:, None] >= t0)
    ea2 = np.where(late, np.sum(d[..., D.E_A] ** 2, axis=-1), np.nan)
    return {"nu_min": np.nanmin(np.where(rows, d[..., D.NU], np.nan), axis=0),
            "nu_max": np.nanmax(np.where(rows, d[..., D.NU], np.nan), axis=0),
            "chat_max": np.nanmax(np.where(rows, d[..., D.CHAT], np.nan), axis=0),
            "att_rmse_deg": np.degrees(np.sqrt(np.nanmean(ea2, axis=0)))}  # vs the filtered command


def test_gdi_is_agdi_without_sliding_term():
    """With the sliding term switched off in AGDI (eta = 0, C_hat = 0) both give the same
    rotor commands bit for bit over a closed-loop run; with it on they differ."""
    sc = Scenario("t", "helix", "paper", "paper", 0.0, 3.0)
    g_off = AGDIGains().replace(eta=0.0, g2=0.0, chat0=0.0)
    _, a, rows = _flown(AGDI(num_envs=1, gains=g_off), sc)
    _, b, _ = _flown(GDI(num_envs=1, gains=g_off), sc)
    assert a.omega_cmd.shape == b.omega_cmd.shape
    np.testing.assert_array_equal(a.omega_cmd, b.omega_cmd)  # omega, NaN where no command
    _, c, _ = _flown(AGDI(num_envs=1), sc)
    last = int(np.flatnonzero(rows[:, 0]).max())
    assert not np.array_equal(c.omega_cmd[last], b.omega_cmd[last])
    assert np.all(c.extras["diag"][last][:, D.TAU_SM] != 0.0)
    assert np.all(b.extras["diag"][last][:, D.TAU_SM] == 0.0)


# ---------------------------------------------------------------- closed loop


def test_closed_loop_helix_and_hover():
    """10 s of the helix (scenario B: paper wind, -10 % parameters) and of hover with
    +-15 % parameters and moderate turbulence, AGDI and GDI: no crash, bounded errors,
    nu positive and bounded, C_hat within its projection bound."""
    scs = [Scenario("helix", "helix", "paper", "paper", 0.0, 10.0),
           Scenario("hover", "hover", "moderate_turbulence", "uniform15", 0.0, 10.0)]
    for cls in (AGDI, GDI):
        for sc in scs:
            c = cls(num_envs=2)
            records, r, rows = _flown(c, sc, seeds=(0, 1))
            m = _diag_stats(r, rows)
            assert not any(x["terminated"] for x in records)
            pos = np.array([x["position_rmse"] for x in records])
            pmax = np.array([x["position_max"] for x in records])
            assert np.all(pos < 0.15), pos
            assert np.all(pmax < 0.4), pmax
            assert np.all(m["att_rmse_deg"] < 0.5), m["att_rmse_deg"]
            assert np.all(m["nu_min"] > 0.0) and np.all(m["nu_max"] < 1e3)
            if cls is AGDI:
                assert np.all(m["chat_max"] <= c.gains.chat_max)


def test_closed_loop_rotor_lag_50ms():
    """Unmodelled 50 ms rotor lag on the plant only (helix with the start transient)."""
    sc = SCENARIOS["helix_lag50"]
    sc = Scenario(sc.name, sc.task, sc.wind, sc.randomize, 0.05, 12.0)
    records, r, _ = _flown(AGDI(num_envs=2), sc, seeds=(0, 1))
    assert np.all(r.params_true[:, P.MOTOR_TAU] == 0.05)
    assert not any(x["terminated"] for x in records)
    assert all(x["position_rmse"] < 0.3 for x in records)


def test_reference_start_matches_helix():
    # The helix the rollouts fly starts at (0, 10, 2) (x = 10 sin, y = 10 cos).
    tp = make_task("helix").sample_params(np.random.default_rng(0))
    r = reference_trajectory(tp, [0.0])[0]
    np.testing.assert_allclose(r[:3], [0.0, 10.0, 2.0], atol=1e-12)


def test_sliding_variable_stays_positive():
    """Documented behaviour (docs/agdi.md): chi >= 0, so int chi never decreases and
    s = chi' + a1 chi + a2 int chi stays positive after the start: sat(s / Phi) is then a
    constant +1 and the surface s = 0 is never reached. nu stays positive, C_hat bounded."""
    sc = Scenario("t", "helix", "paper", "paper", 0.0, 10.0)
    c = AGDI(num_envs=1)
    _, r, rows = _flown(c, sc)
    t = r.t[rows[:, 0]]
    d = r.extras["diag"][rows[:, 0], 0]
    assert np.all(d[:, D.CHI] >= 0.0)
    assert np.all(np.diff(d[:, D.INT_CHI]) >= 0.0)
    assert np.all(d[t > 1.0, D.S] > c.gains.phi_bl)
    assert np.all(d[:, D.NU] > 0.0)
    assert np.all((d[:, D.CHAT] >= 0.0) & (d[:, D.CHAT] <= c.gains.chat_max))


def test_null_space_control_is_needed():
    """Without the null-space control (eq 52) the body rates are not stabilised."""
    sc = Scenario("t", "helix", "paper", "paper", 0.0, 5.0)
    records, _, _ = _flown(AGDI(num_envs=1, null_space=False), sc, t0=0.0)
    assert records[0]["terminated"]
    records, _, _ = _flown(AGDI(num_envs=1), sc, t0=0.0)
    assert not records[0]["terminated"]


def test_inertia_dependent_gains_scale_with_the_vehicle():
    """The gains are in the X-4 Flyer's units: on it they are flown as they are (the same
    object, so its numbers stay bit-identical); on another vehicle the nu-like gains are
    multiplied by nu_lim(vehicle) / nu_lim(X-4) (the floor stays the same multiple of the
    sampled loop's limit, the near-zero-error stiffness 2 kappa eta / (J^2 nu_min) the same
    in s^-2), C_hat's by its square root; the kinematic ones (eta, ea_guard) are unchanged."""
    g = AGDIGains()
    x4 = AGDI(X4_FLYER, num_envs=1)
    assert x4.vehicle_gains is x4.gains and x4.vehicle_gains.nu_min == 0.3084463221063573
    assert x4._gains[0, NU_MIN] == g.nu_min
    multiple = g.nu_min / nu_floor_for_stability(g, X4_FLYER, 0.01)
    for v in (CRAZYFLIE2, HUMMINGBIRD):
        c = AGDI(v, num_envs=1)
        vg = c.vehicle_gains
        assert vg.nu_min / c.nu_floor_for_stability() == pytest.approx(multiple, rel=1e-12)
        stiffness = 2 * g.eta / (np.array([v.Jx, X4_FLYER.Jx]) ** 2 * np.array([vg.nu_min, g.nu_min]))
        assert stiffness[0] == pytest.approx(stiffness[1], rel=1e-12)
        s = vg.nu_min / g.nu_min
        assert s > 100.0  # both are far lighter than the X-4 Flyer
        for name in NU_UNIT_GAINS:
            assert getattr(vg, name) == pytest.approx(s * getattr(g, name), rel=1e-12)
        for name in CHAT_UNIT_GAINS:
            assert getattr(vg, name) == pytest.approx(math.sqrt(s) * getattr(g, name), rel=1e-12)
        assert (vg.eta, vg.ea_guard, vg.q_rp, vg.c1) == (g.eta, g.ea_guard, g.q_rp, g.c1)
        assert c._gains[0, NU_MIN] == vg.nu_min and c.gains == g
    # A vehicle with a tenth of the X-4's inertia on every axis: (J_ref / J)^2 = 100.
    small = dataclasses.replace(X4_FLYER, Jx=X4_FLYER.Jx / 10, Jy=X4_FLYER.Jy / 10, Jz=X4_FLYER.Jz / 10)
    assert inertia_scale(g, small, X4_FLYER) == pytest.approx(100.0, rel=1e-12)
    assert gains_for_vehicle(paper_gains(), small).nu_min == 0.0  # the paper variant keeps no floor


def test_loops_faster_than_the_vehicles_motors_allow_are_slowed_to_them():
    """A loop whose natural frequency sqrt(k) exceeds LAG_BANDWIDTH / tau (the vehicle's
    slower motor constant) is slowed to it, both gains by their dimension; the others and the
    ideal-motor X-4 Flyer keep their numbers; a lag only the plant has changes nothing."""
    g = AGDIGains()
    assert gains_for_vehicle(g, X4_FLYER) is g  # ideal motors: the same object
    assert gains_for_vehicle(g, X4_FLYER.replace(motor_tau=0.3 / math.sqrt(g.a2))) is g  # at the bound
    for v in (CRAZYFLIE2, HUMMINGBIRD):
        tau = max(v.motor_tau, v.spin_down_tau)  # 64.7 ms; 25 ms (spin-down)
        vg = gains_for_vehicle(g, v)
        for rate, stiffness in LAG_LOOPS:
            k0, k = getattr(g, stiffness), getattr(vg, stiffness)
            f = min(1.0, LAG_BANDWIDTH / (tau * math.sqrt(k0)))
            assert math.sqrt(k) == pytest.approx(min(math.sqrt(k0), LAG_BANDWIDTH / tau), rel=1e-12)
            assert getattr(vg, rate) == pytest.approx(f * getattr(g, rate), rel=1e-12)  # same damping ratio
    cf = gains_for_vehicle(g, CRAZYFLIE2)
    assert (cf.c1, cf.c2, cf.c3, cf.c4) == (g.c1, g.c2, g.c3, g.c4)  # 3.8 rad/s: slow enough
    assert cf.c6 < g.c6 and cf.a2 < g.a2
    assert AGDI(CRAZYFLIE2.replace(motor_tau=0.0)).vehicle_gains.a2 == g.a2


def test_agdi_chatter_on_a_crazyflie_under_gusts_is_like_se3s():
    """With the gains converted to its inertia, AGDI hovers the Crazyflie 2.x under gusts
    with chatter within 2x SE(3)'s (bound chosen before the run; with the X-4's numbers
    flown as they are it chattered ~2000x SE(3)'s, 6 % of steps saturated) and no rotor at
    a limit."""
    env = {"task": "hover", "wind": "gusts", "randomize": "none", "vehicle": "crazyflie2", "episode_length": 3.0}
    rec = {c: run_episodes(c, env, [0, 1], streaming=True).records for c in ("agdi", "se3")}
    chatter = {c: np.mean([r["chatter"] for r in rs]) for c, rs in rec.items()}
    assert chatter["agdi"] <= 2.0 * chatter["se3"]
    assert all(r["saturation"] == 0.0 and not r["terminated"] for r in rec["agdi"])


# ---------------------------------------------------------------- model error: mass estimate, tilt taper

#: sha256 (first 16 hex) of the rotor commands of agdi, agdi_paper and gdi flying a 150 deg roll
#: recovery and a helix, 2 s each, on a plant 40 % heavier than nominal (baselines.probes): with
#: ki_z and tilt_thrust_taper at 0 every variant flies the bits it flew before they existed. First
#: flown at commit 388d5c1 on the probes' own loop ("d02e2e802c1d67df", which that loop still gave
#: at 43ec646); re-anchored when the probes moved onto the env runner (the commands pass the rotors
#: action map: ~1e-13 rad/s apart), the controllers' code unchanged.
TODAYS_LAW_DIGEST = "0f23456ef1c29e68"
HEAVY = X4_FLYER.replace(mass=1.4 * M)


def test_model_error_terms_at_zero_fly_todays_law_bit_for_bit():
    import hashlib

    from quad_gym.baselines.probes import probe

    h = hashlib.sha256()
    for name in ("agdi_nominal", "agdi_paper", "gdi"):  # agdi_nominal: agdi before the terms became its default
        for kw in (dict(task_options={"position": (0.0, 0.0, 10.0)}, euler0=(math.radians(150), 0.0, 0.0)),
                   dict(task="helix")):
            r = probe(name, duration=2.0, plant=HEAVY, **kw)
            h.update(np.ascontiguousarray(r["omega"]).tobytes())
    assert h.hexdigest()[:16] == TODAYS_LAW_DIGEST
    from quad_gym.baselines.agdi import AGDINominal

    for cls in (AGDINominal, AGDIPaper, GDI):
        g = cls(num_envs=1).gains
        assert g.ki_z == 0.0 and g.tilt_thrust_taper == 0.0 and g.yaw_defer_deg == 0.0


def _hover_at_10m(plant, gains, duration):
    from quad_gym.baselines.probes import probe

    holder = {}

    def make(**k):
        holder["c"] = AGDI(gains=gains, **k)
        return holder["c"]

    r = probe(make, duration=duration, task_options={"position": (0.0, 0.0, 10.0)}, plant=plant)
    return r, holder["c"]


@pytest.mark.parametrize("ratio", [0.8, 1.3])
def test_mass_estimate_rejects_a_thrust_deficit_to_zero_altitude_error(ratio):
    """Hover on a plant of ``ratio`` times the nominal mass. Without the estimate the PD loop
    settles where c6 dz = g (1 - ratio), i.e. dz = -g (ratio - 1) / c6; with it the steady
    state of rho' = -(ki_z / g) dz is dz = 0, so the thrust m (1 + rho) g equals the plant's
    weight: rho = ratio - 1 exactly (both to the decay of the slowest closed-loop pole)."""
    plant = X4_FLYER.replace(mass=ratio * M)
    g0 = AGDIGains(ki_z=0.0)
    r, c = _hover_at_10m(plant, g0, 15.0)
    dz = r["measured"][-50:, 0, 2] - 10.0
    np.testing.assert_allclose(dz, -G * (ratio - 1.0) / g0.c6, rtol=1e-4)
    assert c.mass_ratio[0] == 1.0
    g1 = g0.replace(ki_z=20.0)
    r, c = _hover_at_10m(plant, g1, 40.0)
    dz = r["measured"][-50:, 0, 2] - 10.0
    assert np.max(np.abs(dz)) < 1e-5, dz
    assert c.mass_ratio[0] == pytest.approx(ratio, abs=1e-5)


def test_mass_estimate_is_bounded_and_frozen_under_saturation():
    """Anti-windup: (a) a steady altitude error above the reference drives rho down by
    ki_z dz dt / g per step, exactly, until it stops at -mass_est_max; (b) below the
    reference the thrust saturates at once, so rho moves on the first step only (no
    saturation has been seen yet) and then stays frozen."""
    g = AGDIGains(ki_z=20.0, mass_est_max=0.3)
    c = AGDI(num_envs=1, gains=g)
    ref = np.zeros((1, 12))
    ref[0, 2] = 5.0
    above = _at_ref(ref)
    above[0, 2] += 0.05
    step = g.ki_z / G * 0.05 * c.dt
    for k in range(1, 11):
        c.compute(above, ref)
        assert not c.flags[0, 3] and not c.saturated[0]
        assert c.mass_ratio[0] == pytest.approx(1.0 - k * step, rel=1e-12)
    seen = []
    for _ in range(1000):
        c.compute(above, ref)
        seen.append(c.mass_ratio[0])
    assert min(seen) == pytest.approx(1.0 - g.mass_est_max, rel=1e-15) == seen[-1]
    c.reset()
    below = _at_ref(ref)
    below[0, 2] -= 1.0
    c.compute(below, ref)
    first = c.mass_ratio[0]
    assert first == pytest.approx(1.0 + g.ki_z / G * 1.0 * c.dt, rel=1e-12)
    for _ in range(200):
        c.compute(below, ref)
        assert c.flags[0, 3]  # the thrust limit
    assert c.mass_ratio[0] == first
    c.reset()
    assert c.mass_ratio[0] == 1.0


@pytest.mark.parametrize("roll_deg", [50.0, 70.0, 120.0, 150.0])
def test_tilt_thrust_taper_closed_form(roll_deg):
    """On the reference (zero errors, hover), the thrust at a measured roll phi is
    m g / max(cos phi, 0.5), times 1 - w (1 - 2 cos phi) beyond 60 deg, clamped to the limits:
    the taper changes nothing below 60 deg and, at w = 1, gives the thrust floor when inverted."""
    ref = np.zeros((1, 12))
    ref[0, 2] = 5.0
    meas = _at_ref(ref, att=(math.radians(roll_deg), 0.0, 0.0))
    cphi = math.cos(math.radians(roll_deg))
    lo, hi = 0.2 * M * G, 0.85 * 4.0 * X4_FLYER.b * X4_FLYER.omega_max**2
    for w in (0.0, 0.5, 1.0):
        c = AGDI(num_envs=1, gains=AGDIGains(tilt_thrust_taper=w))
        c.compute(meas, ref)
        taper = 1.0 if cphi >= 0.5 else 1.0 - w * (1.0 - 2.0 * cphi)
        expect = min(max(M * G / max(cphi, 0.5) * taper, lo), hi)
        assert c.wrench[0, 0] == pytest.approx(expect, rel=1e-12), (w, roll_deg)
    if roll_deg == 150.0:
        assert c.wrench[0, 0] == pytest.approx(lo, rel=1e-12)


def test_tilt_thrust_taper_cuts_the_height_lost_from_a_150_deg_roll():
    """From hover at 10 m rolled 150 deg, today's law pushes at full thrust towards the
    ground until it is past 90 deg; the taper does not. Measured: 5.1 m lost without,
    3.3 m with (benchmarks/agdi_claims.py, section 1)."""
    from quad_gym.baselines.probes import probe, recovery_metrics

    lost = {}
    for w in (0.0, 1.0):
        r = probe(lambda _w=w, **k: AGDI(gains=AGDIGains(tilt_thrust_taper=_w), **k), duration=6.0,
                  task_options={"position": (0.0, 0.0, 10.0)}, euler0=(math.radians(150), 0.0, 0.0))
        m = recovery_metrics(r)
        assert not m["crashed"][0]
        lost[w] = float(m["altitude_loss"][0])
    assert lost[1.0] < 0.75 * lost[0.0], lost


@pytest.mark.parametrize("tilt_deg", [10.0, 20.0, 25.0, 35.0])
def test_yaw_deferral_closed_form(tilt_deg):
    """With a roll/pitch error e_t and a yaw error e_psi, the attitude constraint's chi is
    k1 e_phi^2 + k2 e_theta^2 + k3 w e_psi^2 with w = 1 up to e_t = yaw_defer_deg, falling
    linearly to 0 at twice it: the deferral only moves the yaw term."""
    ref = np.zeros((1, 12))
    ref[0, 2] = 5.0
    meas = _at_ref(ref, att=(math.radians(tilt_deg) * 0.6, math.radians(tilt_deg) * 0.8, 1.2))
    chi = {}
    for d in (0.0, 15.0):
        c = AGDI(num_envs=1, gains=AGDIGains(yaw_defer_deg=d))
        c.compute(meas, ref)
        chi[d], e = c.diag[0, D.CHI], c.diag[0, D.E_A]
    e_t = math.degrees(math.hypot(e[0], e[1]))
    w = min(1.0, max(0.0, 2.0 - e_t / 15.0))
    assert chi[0.0] - chi[15.0] == pytest.approx((1.0 - w) * AGDIGains().kappa3 * e[2] ** 2, rel=1e-9, abs=1e-15)
    if e_t <= 15.0:
        assert chi[15.0] == chi[0.0]
    with pytest.raises(ValueError, match="yaw_defer_deg"):
        AGDIGains(yaw_defer_deg=-1.0)


def test_yaw_deferral_recovers_a_flip_with_a_large_yaw_error():
    """Rolled 150 deg with a 155 deg yaw error, the printed yaw weight spends the torque that
    should brake the roll and the vehicle rolls on into the ground; deferring the yaw while the
    tilt error exceeds 15 deg recovers it (benchmarks/agdi_claims.py, section 7: 4 of 8 such
    starts crashed, none with it)."""
    from quad_gym.baselines.probes import probe, recovery_metrics

    crashed = {}
    for d in (0.0, 15.0):
        r = probe(lambda _d=d, **k: AGDI(gains=AGDIGains().replace(yaw_defer_deg=_d), **k), duration=8.0,
                  task_options={"position": (0.0, 0.0, 10.0)}, euler0=(math.radians(150), 0.0, math.radians(155)))
        crashed[d] = bool(recovery_metrics(r)["crashed"][0])
    assert crashed == {0.0: True, 15.0: False}


def test_model_error_gains_validated_and_the_registered_variant():
    for bad in (dict(ki_z=-1.0), dict(mass_est_max=1.0), dict(mass_est_max=0.0), dict(tilt_thrust_taper=-0.1),
                dict(tilt_thrust_taper=1.5), dict(ki_z=float("nan"))):
        with pytest.raises(ValueError, match=next(iter(bad))):
            AGDIGains(**bad)
    from quad_gym.baselines.agdi import MODEL_ERROR_OFF, AGDINominal
    from quad_gym.baselines.rollout import controller_class

    # agdi flies the three terms by default (docs/agdi.md "Model error"); agdi_nominal, agdi_paper and gdi do not
    g = AGDI(num_envs=1).gains
    assert (g.ki_z, g.mass_est_max, g.tilt_thrust_taper, g.yaw_defer_deg) == (20.0, 0.5, 1.0, 15.0)
    assert controller_class("agdi_nominal") is AGDINominal
    assert AGDINominal(num_envs=1).gains == g.replace(**MODEL_ERROR_OFF)
    for off in (AGDINominal(num_envs=1).gains, paper_gains(), GDI(num_envs=1).gains):
        assert (off.ki_z, off.tilt_thrust_taper, off.yaw_defer_deg) == (0.0, 0.0, 0.0)
    # the law without the terms keeps the gain lists (and so the gain-error draws) agdi had before them
    assert AGDINominal.feedback_gains == AGDI.feedback_gains[:-1] and AGDI.feedback_gains[-1] == "ki_z"
    from quad_gym.train.export.controllers import EXPORTERS

    law = EXPORTERS[AGDI](AGDI(num_envs=1))[0]  # agdi.c flies its terms (tests/test_export.py)
    assert any("mass estimate ki_z = 20" in line and "yaw deferral from 15 deg" in line for line in law)
