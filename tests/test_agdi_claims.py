"""What the AGDI paper claims and the benchmark never flew, each with a pass/fail bound.

Every bound below was fixed *before* the run it judges, from the claim itself, a closed-form
prediction or the project's targets (the reason is given next to each), not fitted to the
result; the measured values, for the README and docs/agdi.md, are in the comments and come
from ``python benchmarks/agdi_claims.py`` (the same probes). The probes (:mod:`baselines.probes`)
fly ``QuadAGDI-v0`` through the project's one runner (RK4 physics at 500 Hz, control at 100 Hz);
disturbances are injected exactly through its per-step hooks (see that module).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from quad_gym.baselines.agdi import AGDI, D, AGDIGains, AGDIPaper, nu_floor_for_stability, paper_gains
from quad_gym.baselines.probes import probe, recovery_metrics, step_metrics
from quad_gym.baselines.rollout import rollout
from quad_gym.metrics import episode_metrics
from quad_gym.tasks import make_task, reference_trajectory
from quad_gym.vehicle import X4_FLYER
from quad_gym.envs import layout as L

HIGH_HOVER = {"position": (0.0, 0.0, 10.0)}  # room below for the recoveries
SCENARIO_B = dict(task="helix", wind="paper", randomize="paper")


def _chatter(r, n):
    ep = r.episode(n)
    return episode_metrics(ep["t"], ep["measured"][:, :3], ep["reference"][:, :3], omega=ep["omega_cmd"])["chatter"]


# ---------------------------------------------------------------- the nu floor (review §3.1)


def test_paper_nu_settles_on_the_sampled_stability_limit():
    """eq (40) as printed: on scenario B nu sinks until the sliding term's stiffness
    2 kappa eta / (J^2 nu) reaches the 100 Hz ZOH loop's limit q / ((1 + eps) dt)
    (agdi.nu_floor_for_stability). Bound: the median nu after 10 s within 10 % of the
    prediction (measured: 2.094e-3 against 2.081e-3, 0.6 %)."""
    r = rollout("agdi_paper", num_envs=2, seed=0, episode_length=20.0, **SCENARIO_B)
    nu = np.median(r.extras["diag"][1000:1900, :, D.NU])
    predicted = nu_floor_for_stability(paper_gains(), X4_FLYER, 0.01)
    assert abs(nu / predicted - 1.0) < 0.10, (nu, predicted)


def test_nu_floor_meets_the_design_rule_and_removes_the_limit_cycle():
    """The shipped AGDI keeps nu_min at least 5x the limit (stiffness at most a fifth of
    the sampled loop's limit), nu never goes below it, and the rotor chatter on scenario B
    drops to at most half of the paper variant's (bound: half; measured 0.063 and 0.056 against
    0.400 and 0.360 rad/s per step, 40 s, seeds 0 and 1)."""
    g = AGDIGains()
    assert g.nu_min >= 5.0 * nu_floor_for_stability(g, X4_FLYER, 0.01)
    paper = rollout("agdi_paper", num_envs=2, seed=0, episode_length=40.0, **SCENARIO_B)
    floored = rollout("agdi", num_envs=2, seed=0, episode_length=40.0, **SCENARIO_B)
    nu = floored.extras["diag"][..., D.NU][floored.alive]
    nu = nu[np.isfinite(nu)]  # the row where an episode ends carries no command of it
    assert nu.size > 7000 and nu.min() >= g.nu_min
    for n in range(2):
        assert _chatter(floored, n) <= 0.5 * _chatter(paper, n)


def test_floored_sliding_term_is_the_predicted_linear_stiffness():
    """Near zero error with nu at its floor the sliding term of eq (53) is the proportional
    attitude torque -2 C kappa_j e_j / (J_j nu_min) (C = eta with C_hat = 0): the stiffness
    the floor sets (docs/agdi.md). Bound: 1 % (the neglected A A^T is ~1e-6 of nu)."""
    g = AGDIGains()
    c = AGDI(num_envs=1, gains=g)
    ref = np.zeros((1, 12))
    ref[0, 2] = 5.0
    meas = np.zeros((1, 12))
    meas[0, L.MEAS_POS] = ref[0, L.REF_POS]
    e = np.array([1e-4, -2e-4, 1.5e-4])
    meas[0, L.MEAS_EULER] = e
    c.compute(meas, ref)  # first step: the filter starts at the command; nu = max(nu0, nu_min)
    c._state[0, 5] = g.nu_min  # nu at its floor, as in steady flight
    c._state[0, 0] = 0.0  # restart the filter on the same command
    c.compute(meas, ref)
    assert c.nu[0] == pytest.approx(g.nu_min)
    ea = c.diag[0, D.E_A]
    J = np.array([X4_FLYER.Jx, X4_FLYER.Jy, X4_FLYER.Jz])
    kappa = np.array([g.kappa1, g.kappa2, g.kappa3])
    sat = min(1.0, c.s[0] / g.phi_bl)
    predicted = -2.0 * c.diag[0, D.C] * kappa * ea / (J * g.nu_min) * sat
    np.testing.assert_allclose(c.diag[0, D.TAU_SM], predicted, rtol=0.01)


# ---------------------------------------------------------------- recovery (semi-global stability)


@pytest.mark.parametrize("euler0,rates0", [
    ((math.radians(60), 0.0, 0.0), (0.0, 0.0, 0.0)),
    ((math.radians(85), 0.0, 0.0), (0.0, 0.0, 0.0)),
    ((math.radians(120), 0.0, 0.0), (0.0, 0.0, 0.0)),
    ((0.0, math.radians(89.97), 0.0), (0.0, 0.0, 0.0)),  # c(theta) < 1e-3: the Gamma floor acts
    ((0.0, 0.0, 0.0), (5.0, 0.0, 0.0)),
    ((0.0, 0.0, 0.0), (5.0, 5.0, 5.0)),
], ids=["roll60", "roll85", "roll120", "pitch89.97", "p5", "pqr5"])
@pytest.mark.parametrize("ctrl", ["agdi", "agdi_paper"])
def test_recovery_from_large_attitude_and_rates(ctrl, euler0, rates0):
    """Semi-global practical stability (Theorem 6.1) and body-rate stability (Theorem 5.1):
    from hover at 10 m with a large initial attitude or rate the vehicle must be upright
    (tilt < 10 deg) within 1 s, lose less than 3 m of height and be back within 0.1 m of the
    hover point within 8 s (bounds: a generous multiple of the rate loop's time scale;
    below the 5 m at which the benchmark's hover flies). Measured (AGDI): upright in
    0.31-0.47 s, height loss 0.02-2.14 m (120 deg roll), back within 0.1 m in 2.9-6.6 s
    (benchmarks/results/agdi_claims.json)."""
    r = probe(ctrl, duration=10.0, task_options=HIGH_HOVER, euler0=euler0, rates0=rates0)
    m = recovery_metrics(r)
    assert not m["crashed"][0]
    assert m["upright_time"][0] <= 1.0, m
    assert m["altitude_loss"][0] < 3.0, m
    assert m["settle_time"][0] <= 8.0, m


def test_reference_never_asks_for_large_tilt():
    """Why there is no tracking test near 90 deg pitch: the flatness attitude of every
    task's reference (thrust along a_ref + g e_z) stays below the controllers' 30 deg tilt
    limit, so no reference asks for it; the Euler singularity is met only in recoveries
    (the 89.97 deg pitch case above). Bound: 30 deg (the tilt limit); measured max 6.4 deg
    (helix), 7.6 deg (waypoints), 6.9 deg (random), 3 seeds each."""
    times = np.arange(0.0, 100.0, 0.05)
    for name in ("hover", "waypoints", "helix", "random"):
        for seed in range(3):
            tp = make_task(name).sample_params(np.random.default_rng(seed))
            ref = reference_trajectory(tp, times)
            a = ref[:, L.REF_ACC] + np.array([0.0, 0.0, X4_FLYER.g])
            tilt = np.degrees(np.arctan2(np.linalg.norm(a[:, :2], axis=1), a[:, 2]))
            assert tilt.max() < 30.0, (name, seed, tilt.max())


# ---------------------------------------------------------------- disturbance rejection


@pytest.mark.parametrize("ctrl", ["agdi", "agdi_paper", "gdi", "pid", "se3"])
def test_torque_step_rejection(ctrl):
    """Body torque steps (a matched disturbance: CG offset, weak rotor), injected exactly
    through the plant's rotor map from t = 1 s, hover: 0.1 N m roll (a 2.6 mm CG offset)
    and 0.05 N m yaw (a sixth of the yaw authority). Bounds (from the 0.5 deg attitude and
    0.15 m position targets): roll peak below 1 deg and position error below 5 cm; settled
    yaw error (4-7 s after the step) below 5 deg; injection exact in every step. Measured
    (AGDI): roll peak 0.69 deg, settled position error 0.8 cm; yaw 4.0 deg (SE(3) 1.1,
    PID 0.43, GDI 0.52, paper variant 0.03: the nu floor trades torque stiffness for
    noise rejection, docs/agdi.md)."""
    r = probe(ctrl, duration=8.0, step_time=1.0, torque_step=(0.1, 0.0, 0.0))
    assert r["exact_fraction"] == 1.0
    m = step_metrics(r, 1.0, settle=(4.0, None))
    assert not r["crashed"][0]
    assert m["att_peak_deg"][0] < 1.0 and m["pos_peak"][0] < 0.05, m
    r = probe(ctrl, duration=8.0, step_time=1.0, torque_step=(0.0, 0.0, 0.05))
    assert r["exact_fraction"] == 1.0
    m = step_metrics(r, 1.0, settle=(4.0, None))
    assert m["yaw_settled_deg"][0] < 5.0, m


def test_force_steps_leave_the_pd_offset():
    """A thrust step of 4 N (10 % of the weight, along body z: a payload released) and a
    5 m/s wind step (a lateral drag step) from t = 1 s: the PD outer loop of ``agdi_nominal``
    has no integral action, so the settled offset is F / (m c) (c6 vertical, c2 lateral; NOTES).
    Bound: within 10 % of that prediction (measured: 0.0250 m against 0.0250, 0.0350 against
    0.0347). ``agdi``'s mass estimate takes the vertical one out (measured 0.07 cm settled,
    4-7 s after the step; its pole is near 0.5 1/s), not the lateral one (the same 3.50 cm)."""
    g = AGDIGains()
    r = probe("agdi_nominal", duration=8.0, step_time=1.0, thrust_step=4.0)
    assert r["exact_fraction"] == 1.0
    z_off = r["measured"][-100:, 0, 2].mean() - r["reference"][-1, 0, 2]
    assert z_off == pytest.approx(4.0 / (X4_FLYER.mass * g.c6), rel=0.10)
    r = probe("agdi", duration=8.0, step_time=1.0, thrust_step=4.0)
    assert abs(r["measured"][-100:, 0, 2].mean() - r["reference"][-1, 0, 2]) < 0.1 * z_off
    drag = (X4_FLYER.drag_lin + X4_FLYER.drag_quad * 5.0) * 5.0
    for name in ("agdi_nominal", "agdi"):
        r = probe(name, duration=8.0, step_time=1.0, wind_step=(5.0, 0.0, 0.0))
        x_off = r["measured"][-100:, 0, 0].mean() - r["reference"][-1, 0, 0]
        assert x_off == pytest.approx(drag / (X4_FLYER.mass * g.c2), rel=0.10), name


# ---------------------------------------------------------------- yaw tracking


def test_yaw_tracking_helix_nose_along_the_path():
    """The helix flown with the nose along the path (yaw rate -0.314 rad/s throughout).
    Bounds: the project's targets, yaw RMSE against the reference below 0.5 deg and
    position RMSE below 0.15 m, after 5 s. Measured: yaw 0.0003 deg, position 0.018 m."""
    r = probe("agdi", task="helix", duration=30.0, yaw=("along_path",))
    assert not r["crashed"][0]
    t, m, ref = r["t"], r["measured"][:, 0], r["reference"][:, 0]
    assert np.all(np.abs(ref[:, 10] + 2 * math.pi * 0.05) < 1e-6)  # the yaw rate asked for
    w = t >= 5.0
    yaw = np.degrees((m[w, 8] - ref[w, 9] + math.pi) % (2 * math.pi) - math.pi)
    assert np.sqrt(np.mean(yaw**2)) < 0.5
    assert np.sqrt(np.mean(np.sum((m[w, :3] - ref[w, :3]) ** 2, axis=1))) < 0.15


def test_yaw_step_90deg_raw():
    """A raw 90 deg step of the reference yaw at t = 1 s, hover. Bounds: within 9 deg (10 %)
    of the new heading within 3 s, no crash, position within 0.1 m throughout (yaw must not
    upset the position loop: the prioritised mixer gives yaw last). Measured: 1.22 s
    (PID 1.37, SE(3) 1.87 s), position error < 1 mm. Not bounded, reported: the overshoot
    (AGDI and the paper variant 32 deg, PID 5, SE(3) 0; docs/agdi.md): the yaw torque
    saturates and nothing in the paper's law knows it."""
    r = probe("agdi", duration=6.0, yaw=("step", math.pi / 2, 1.0))
    assert not r["crashed"][0]
    t, m, ref = r["t"], r["measured"][:, 0], r["reference"][:, 0]
    err = np.degrees(np.abs((m[:, 8] - ref[:, 9] + math.pi) % (2 * math.pi) - math.pi))
    reached = t[(t >= 1.0) & (err < 9.0)]
    assert reached.size and reached[0] - 1.0 < 3.0
    assert np.linalg.norm(m[:, :3] - ref[:, :3], axis=1).max() < 0.1


def test_yaw_turn_90deg_within_the_yaw_limits():
    """A 90 deg turn on the spot as the waypoints task plans it (yaw rate <= 0.5 rad/s and
    acceleration <= 0.5 rad/s^2, well inside the yaw authority). Bounds: the largest yaw
    error during the turn below 3 deg, and below 0.5 deg (the attitude target) from 1 s
    after the turn ends. Measured: 0.02 deg (PID 0.60, SE(3) 0.27)."""
    opts = {"waypoints": ((0.0, 0.0, 5.0, 0.0), (0.0, 0.0, 5.0, math.pi / 2)), "hold": 3.0}
    r = probe("agdi", task="waypoints", task_options=opts, duration=8.0)
    assert not r["crashed"][0]
    t, m, ref = r["t"], r["measured"][:, 0], r["reference"][:, 0]
    err = np.degrees(np.abs((m[:, 8] - ref[:, 9] + math.pi) % (2 * math.pi) - math.pi))
    moving = np.abs(ref[:, 10]) > 1e-9
    assert moving.any() and abs(ref[-1, 9] - math.pi / 2) < 1e-9
    assert err.max() < 3.0, err.max()
    end = t[moving].max()
    assert np.all(err[t >= end + 1.0] < 0.5), err[t >= end + 1.0].max()


# ---------------------------------------------------------------- sensor noise


def _noise_chatter(ctrl, att_noise=0.0, rate_noise=0.0):
    r = probe(ctrl, task="helix", duration=10.0, att_noise=att_noise, rate_noise=rate_noise, num_envs=4, seed=3,
              step_time=2.0)
    assert not r["crashed"].any()
    return step_metrics(r, 2.0, settle=(0.0, None))["chatter"].mean()


def test_attitude_noise_chatter_at_most_se3s():
    """White noise of 0.1 mrad on the Euler angles the controller sees, helix, 4 noise
    streams. The review measured the paper variant at 8-20x the others' chatter (its stiff
    limit-cycle loop). Bounds: the floored AGDI chatters no more than SE(3), and the paper
    variant at least 5x more than the floored one (the ablation). Measured: AGDI 0.159,
    SE(3) 0.410, paper variant 4.28 rad/s per step (benchmark, 8 streams)."""
    agdi = _noise_chatter("agdi", att_noise=1e-4)
    assert agdi <= _noise_chatter("se3", att_noise=1e-4)
    assert _noise_chatter("agdi_paper", att_noise=1e-4) >= 5.0 * agdi


def test_rate_noise_chatter_like_the_others():
    """White noise of 1 mrad/s on the body rates: every design turns it into similar chatter
    (the review: 2.15-2.38 rad/s per step). Bound: AGDI within 1.25x the lowest of GDI, PID
    and SE(3). Measured: AGDI 0.93 (its softer rate loop), GDI 2.44, PID 2.22, SE(3) 2.24."""
    agdi = _noise_chatter("agdi", rate_noise=1e-3)
    assert agdi <= 1.25 * min(_noise_chatter(c, rate_noise=1e-3) for c in ("gdi", "pid", "se3"))


# ---------------------------------------------------------------- adaptive gain (eq 55)


def test_adaptive_gain_has_no_measurable_effect_on_a_heavier_inertia():
    """The adaptive modulation gain C_hat (eq 55) against none (g2 = 0) on a plant with
    +50 % inertia (the controller keeps the nominal J): helix, then a 0.1 N m roll torque
    step at 10 s. The review found no effect; it stays so. Bound: the two flights differ by
    less than 1 mm and 0.01 deg anywhere (measured: 4e-6 m, 2e-4 deg), because C_hat
    stays below 1e-4 and C = |u_eq| C_hat + eta is eta to far better than 0.1 %."""
    plant = X4_FLYER.replace(Jx=1.5 * X4_FLYER.Jx, Jy=1.5 * X4_FLYER.Jy, Jz=1.5 * X4_FLYER.Jz)
    runs = []
    for g2 in (AGDIGains().g2, 0.0):
        g = AGDIGains().replace(g2=g2)
        r = probe(lambda g=g, **k: AGDI(gains=g, **k), task="helix", duration=20.0, plant=plant, step_time=10.0,
                  torque_step=(0.1, 0.0, 0.0))
        assert not r["crashed"][0]
        runs.append(r["measured"][:, 0])
    assert AGDIGains().g2 > 0.0
    assert np.abs(runs[0][:, :3] - runs[1][:, :3]).max() < 1e-3
    assert np.degrees(np.abs(runs[0][:, L.MEAS_EULER] - runs[1][:, L.MEAS_EULER]).max()) < 0.01


def test_agdi_paper_is_registered_with_the_paper_law():
    c = AGDIPaper(num_envs=1)
    assert c.name == "agdi_paper" and c.gains.nu_min == 0.0
    assert c.gains == paper_gains()
