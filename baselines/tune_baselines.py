"""Tune the PID and SE(3) baselines; writes ``baselines/tuned/{pid,se3}.json``.

Rerunnable: ``python -m baselines.tune_baselines --help``. The default run (both
controllers) takes about 2-4 minutes on two CPU cores and is deterministic for a given
``--seed`` (unless ``--time-budget`` cuts the search short on a slow machine; the number of
generations run is recorded).

Protocol
--------
* **Task**: the helix of the AGDI comparison, ``x = 10 sin(2 pi f t)``,
  ``y = 10 cos(2 pi f t)``, ``z = 2 + 2 t``, yaw 0, ``f = 0.05 Hz`` (3.1 m/s around,
  1 m/s^2 centripetal, 2 m/s climb), ``--duration`` s (20 by default), starting *at rest*
  at (0, 10, 2) (the reference starts moving at 3.7 m/s, so the first seconds are a
  transient). Control period 0.01 s, physics 500 Hz (5 RK4 substeps), no wind.
* **Plants**: ``--seeds`` vehicles whose mass, arm, Jx, Jy, Jz, b, k, drag_lin and drag_quad
  are each scaled by an independent uniform factor in ``[1 - e, 1 + e]``, ``e = 0.15``
  (``--param-error``), resampled until physically valid; plus ``--lag-seeds`` plants with
  a first-order rotor lag ``motor_tau = 0.05 s`` (``--lag``; the first of them nominal,
  the rest perturbed like the others). The controllers always get the *nominal* X-4 Flyer.
* **Objective** (lower is better), per gain set::

      J = mean over all plants of [ pos_RMSE(t >= 5 s)  +  w_att * att_RMSE_deg ]
          + crash_penalty * (number of crashed plants)
          + crash_penalty * (number of lag plants that "failed" the helix)
          + crash_penalty * (number of lag plants that failed the hover recovery)
          + crash_penalty * (1 if the lag-margin plant failed the helix)

  ``pos_RMSE`` is the RMS of ``|p - p_ref|`` (m) after ``--t-skip`` = 5 s; ``att_RMSE_deg`` is
  the RMS over the same window of the geodesic angle between the controller's desired
  attitude and the true attitude, in degrees (the inner loop's tracking error; it also
  grows with any lag-induced oscillation); ``w_att = 0.1`` m/deg (``--w-att``). A crashed
  plant scores ``crash_penalty = 10`` in the mean. A plant *crashes* on ground contact, a
  non-finite state or a position error above 20 m; a lag plant *fails* the helix when it
  crashes or its pos_RMSE exceeds 1 m or att_RMSE exceeds 10 deg, and fails the *hover
  recovery* (10 s, start at rest 1 m from the target (0, 0, 5) and rolled 20 deg) when it
  crashes, ends more than 0.2 m from the target or overshoots it by more than 15 % of the
  offset (the helix score alone does not penalise an underdamped outer loop). The
  *lag-margin* plant, the nominal vehicle with ``motor_tau = 1.5 x 50 = 75 ms``
  (``--lag-margin``), flies the helix as a constraint only (it fails like a lag plant):
  without it the tuned PID survived 50 ms but crashed at 70 ms. So rotor lag enters as a
  survival constraint with a 1.5x margin, and through its plants' share of the mean.
* **Search**: a (mu, lambda) evolution strategy on the logarithm of the tuned gains (the
  limits -- 30 deg tilt, acceleration caps, rate caps, thrust floor -- stay at their
  documented defaults) within the bounds ``TUNE_BOUNDS`` (cascade bandwidth-separation
  rules, explained there), starting from ``START_GAINS``, population ``--population``,
  ``--generations`` generations, step size shrinking geometrically. All candidates x plants
  are simulated as one batch (per-env gain rows); the incumbent best is carried into every
  generation (elitism). The best gains, rounded to 3 significant digits and re-scored,
  are written out together with their metrics, the protocol settings and the search trace. Finally the best gains are re-evaluated on
  ``--check-seeds`` *fresh* plants (a different random stream) to report out-of-sample
  numbers.

The dataclass defaults of :class:`baselines.pid.PIDGains` and
:class:`baselines.se3.SE3Gains` are copies of the written files (a test checks it).

The module also provides the minimal closed-loop harness used by the tests
(:func:`rollout`, :func:`helix_reference`, :func:`hover_reference`).
"""

from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import fields
from pathlib import Path

import numpy as np
from numba import njit

from quad_gym.dynamics import make_state, simulate, states_to_measured
from quad_gym.vehicle import X4_FLYER, Vehicle

from .pid import PID, PIDGains
from .se3 import SE3, SE3Gains

__all__ = ["helix_reference", "hover_reference", "rollout", "perturbed_vehicles", "evaluate",
           "helix_start_state", "main"]

DT = 0.01
SUBSTEPS = 5
HELIX_F = 0.05
HELIX_R = 10.0
HELIX_CLIMB = 2.0
HELIX_Z0 = 2.0
OUT_DIR = Path(__file__).resolve().parent / "tuned"

CONTROLLERS = {"pid": (PID, PIDGains), "se3": (SE3, SE3Gains)}
# Gains the search changes (log-scale) and their bounds; the rest stay at their defaults.
# The helix objective alone rewards stiffness without limit (on a smooth reference with no
# noise, higher gains always track better), and unbounded searches ended at gains that
# failed the 50 ms lag check out of sample. The bounds encode the usual cascade design
# rules at a 100 Hz control rate: rate loop <= 30 rad/s (PID kp_rate; SE(3) kW),
# attitude loop <= ~12 rad/s (PID k_att; SE(3) sqrt(kR)), position loop natural frequency
# <= 3 rad/s horizontally (kp, kx <= 9 1/s^2) and ~3.5 rad/s vertically (<= 12), i.e. each
# loop at least ~3x slower than the one inside it.
TUNE_BOUNDS = {
    "pid": {
        "kp_xy": (0.5, 9.0), "ki_xy": (1e-3, 2.0), "kd_xy": (0.5, 6.0),
        "kp_z": (0.5, 12.0), "ki_z": (1e-3, 4.0), "kd_z": (0.5, 8.0),
        "k_att_xy": (2.0, 12.0), "k_att_z": (0.5, 5.0), "att_ff": (1e-3, 1.0),
        "kp_rate_xy": (5.0, 30.0), "ki_rate_xy": (1e-2, 20.0), "kd_rate_xy": (1e-3, 0.3),
        "kp_rate_z": (1.0, 15.0),
    },
    "se3": {
        "kx_xy": (0.5, 9.0), "kv_xy": (0.5, 6.0), "ki_xy": (1e-3, 2.0),
        "kx_z": (0.5, 12.0), "kv_z": (0.5, 8.0), "ki_z": (1e-3, 4.0),
        "kR_xy": (10.0, 150.0), "kW_xy": (3.0, 30.0), "kR_z": (1.0, 30.0), "kW_z": (1.0, 15.0),
        "ff": (1e-3, 1.0),
    },
}
TUNED_FIELDS = {kind: tuple(b) for kind, b in TUNE_BOUNDS.items()}


# Hand-picked starting point of the search (fixed here, not the dataclass defaults, so that
# a rerun reproduces the written files): a moderate cascade for PID, and for SE(3) gains
# near Lee et al.'s example (kR/J ~ 60, kW/J ~ 14, kx/m ~ 6, kv/m ~ 4) scaled down.
START_GAINS = {
    "pid": dict(kp_xy=1.6, ki_xy=0.25, kd_xy=2.2, kp_z=3.0, ki_z=0.8, kd_z=3.2, k_att_xy=6.0,
                k_att_z=3.0, att_ff=0.0, kp_rate_xy=16.0, ki_rate_xy=4.0, kd_rate_xy=0.05,
                kp_rate_z=6.0),
    "se3": dict(kx_xy=6.0, kx_z=8.0, kv_xy=4.0, kv_z=5.0, ki_xy=0.5, ki_z=1.0, kR_xy=60.0,
                kR_z=10.0, kW_xy=14.0, kW_z=5.0, ff=1.0),
}


# --- references -------------------------------------------------------------------


def helix_reference(t: float, out: np.ndarray) -> np.ndarray:
    """Fill every row of ``out`` (N, 12) with the helix reference at time ``t``."""
    w = 2.0 * math.pi * HELIX_F
    s, c = math.sin(w * t), math.cos(w * t)
    out[:, 0] = HELIX_R * s
    out[:, 1] = HELIX_R * c
    out[:, 2] = HELIX_Z0 + HELIX_CLIMB * t
    out[:, 3] = HELIX_R * w * c
    out[:, 4] = -HELIX_R * w * s
    out[:, 5] = HELIX_CLIMB
    out[:, 6] = -HELIX_R * w * w * s
    out[:, 7] = -HELIX_R * w * w * c
    out[:, 8] = 0.0
    out[:, 9:12] = 0.0
    return out


def hover_reference(position=(0.0, 0.0, 5.0), yaw=0.0):
    """A reference function holding ``position`` and ``yaw``."""
    position = np.asarray(position, dtype=np.float64)

    def ref(t, out):
        out[:] = 0.0
        out[:, 0:3] = position
        out[:, 9] = yaw
        return out

    return ref


def helix_start_state(vehicle: Vehicle = X4_FLYER) -> np.ndarray:
    """At rest at (0, 10, 2), level, rotors at the plant's hover speed."""
    return make_state((0.0, HELIX_R, HELIX_Z0), rotors=(vehicle.hover_omega,) * 4)


# --- closed loop --------------------------------------------------------------------


@njit(cache=True)
def _metrics(state, ref, att_des, omega, prev_omega, use, crashed, contact, pos_fail,
             acc_pos, acc_att, acc_chat, max_err):
    for n in range(state.shape[0]):
        x = state[n]
        ex = x[0] - ref[n, 0]
        ey = x[1] - ref[n, 1]
        ez = x[2] - ref[n, 2]
        e2 = ex * ex + ey * ey + ez * ez
        ok = e2 == e2 and e2 < pos_fail * pos_fail
        for j in range(17):
            if not math.isfinite(x[j]):
                ok = False
        if contact[n] or not ok:
            crashed[n] = True
        if crashed[n]:
            continue
        e = math.sqrt(e2)
        if e > max_err[n]:
            max_err[n] = e
        if not use:
            continue
        # Geodesic angle between R(q) and R_d(phi_d, theta_d, psi_d): via quaternions.
        qw, qx, qy, qz = x[6], x[7], x[8], x[9]
        cr, sr = math.cos(0.5 * att_des[n, 0]), math.sin(0.5 * att_des[n, 0])
        cp, sp = math.cos(0.5 * att_des[n, 1]), math.sin(0.5 * att_des[n, 1])
        cy, sy = math.cos(0.5 * att_des[n, 2]), math.sin(0.5 * att_des[n, 2])
        dw = cr * cp * cy + sr * sp * sy
        dx = sr * cp * cy - cr * sp * sy
        dy = cr * sp * cy + sr * cp * sy
        dz = cr * cp * sy - sr * sp * cy
        dot = abs(qw * dw + qx * dx + qy * dy + qz * dz)
        dot = 1.0 if dot > 1.0 else dot
        ang = 2.0 * math.acos(dot)
        acc_pos[n] += e2
        acc_att[n] += ang * ang
        c = 0.0
        for i in range(4):
            c += abs(omega[n, i] - prev_omega[n, i])
        acc_chat[n] += 0.25 * c


def rollout(controller, plant_params: np.ndarray, x0: np.ndarray, ref_fn, duration: float,
            t_skip: float = 5.0, pos_fail: float = 20.0, wind=None, substeps: int = SUBSTEPS,
            record: bool = False) -> dict:
    """Closed loop of ``controller`` on plants ``plant_params`` (N, NUM_PARAMS) from states ``x0``.

    ``ref_fn(t, out)`` fills the (N, 12) reference at time ``t``. Returns per-env arrays:
    ``pos_rmse`` (m) and ``att_rmse_deg`` (deg, desired vs true attitude) over
    ``t >= t_skip``, ``chatter`` (mean |d omega_cmd| per step, rad/s), ``crashed``
    (ground contact, non-finite state or position error > ``pos_fail``), ``max_err`` and,
    with ``record``, the trajectories ``t``, ``states`` (steps+1, N, 17), ``refs``,
    ``omegas``.
    """
    n = controller.num_envs
    dt = controller.dt
    state = np.array(np.broadcast_to(x0, (n, 17)), dtype=np.float64)
    params = np.ascontiguousarray(np.broadcast_to(plant_params, (n, plant_params.shape[-1])), dtype=np.float64)
    wind = np.zeros((n, 3)) if wind is None else np.ascontiguousarray(np.broadcast_to(wind, (n, 3)), dtype=np.float64)
    meas = np.empty((n, 12))
    ref = np.zeros((n, 12))
    contact = np.zeros(n, dtype=np.bool_)
    crashed = np.zeros(n, dtype=np.bool_)
    acc_pos = np.zeros(n)
    acc_att = np.zeros(n)
    acc_chat = np.zeros(n)
    max_err = np.zeros(n)
    prev_omega = np.zeros((n, 4))
    steps = int(round(duration / dt))
    h = dt / substeps
    count = 0
    traj = None
    if record:
        traj = {"t": np.arange(steps + 1) * dt, "states": np.empty((steps + 1, n, 17)),
                "refs": np.empty((steps + 1, n, 12)), "omegas": np.empty((steps, n, 4))}
        traj["states"][0] = state
    for k in range(steps):
        t = k * dt
        ref_fn(t, ref)
        states_to_measured(state, meas)
        omega = controller.compute(meas, ref)
        use = t >= t_skip - 1e-9
        if k == 0:
            prev_omega[:] = omega
        _metrics(state, ref, controller.attitude_desired, omega, prev_omega, use, crashed, contact,
                 pos_fail, acc_pos, acc_att, acc_chat, max_err)
        count += use
        prev_omega[:] = omega
        simulate(state, omega, wind, params, h, substeps, contact)
        if record:
            traj["states"][k + 1] = state
            traj["refs"][k] = ref
            traj["omegas"][k] = omega
    ref_fn(steps * dt, ref)
    if record:
        traj["refs"][steps] = ref
    c = max(count, 1)
    out = {
        "pos_rmse": np.sqrt(acc_pos / c),
        "att_rmse_deg": np.degrees(np.sqrt(acc_att / c)),
        "chatter": acc_chat / c,
        "crashed": crashed | contact,
        "max_err": max_err,
        "final_state": state,
    }
    if record:
        out.update(traj)
    return out


def perturbed_vehicles(rng: np.random.Generator, count: int, error: float = 0.15,
                       motor_tau: float = 0.0, base: Vehicle = X4_FLYER):
    """``count`` vehicles with mass, arm, inertia, b, k and drag each scaled by U[1-e, 1+e]
    (the ``uniform15`` set of :mod:`quad_gym.randomization` for e = 0.15)."""
    names = ("mass", "arm", "Jx", "Jy", "Jz", "b", "k", "drag_lin", "drag_quad")
    out = []
    while len(out) < count:
        f = rng.uniform(1.0 - error, 1.0 + error, len(names))
        try:
            out.append(base.replace(motor_tau=motor_tau,
                                    **{nm: getattr(base, nm) * fi for nm, fi in zip(names, f)}))
        except ValueError:
            continue
    return out


def make_plants(seed: int, seeds: int, lag_seeds: int, error: float, lag: float):
    """The scored plants: ``seeds`` perturbed ones, then ``lag_seeds`` with rotor lag."""
    rng = np.random.default_rng(seed)
    plants = perturbed_vehicles(rng, seeds, error)
    if lag_seeds > 0:
        plants.append(X4_FLYER.replace(motor_tau=lag))
        plants += perturbed_vehicles(rng, lag_seeds - 1, error, motor_tau=lag)
    is_lag = np.array([v.motor_tau > 0 for v in plants])
    return plants, is_lag


RECOVERY_START = ((1.0, 0.0, 5.0), (math.radians(20.0), 0.0, 0.0))  # 1 m offset, 20 deg roll
RECOVERY_TARGET = (0.0, 0.0, 5.0)


def recovery_start_state(vehicle: Vehicle = X4_FLYER) -> np.ndarray:
    """At rest 1 m from the hover target (0, 0, 5), rolled 20 deg, rotors at hover speed."""
    return make_state(RECOVERY_START[0], euler=RECOVERY_START[1], rotors=(vehicle.hover_omega,) * 4)


def evaluate(kind: str, gain_rows: np.ndarray, plants, is_lag, duration: float = 20.0,
             t_skip: float = 5.0, w_att: float = 0.1, crash_penalty: float = 10.0,
             recovery: bool = True, max_overshoot: float = 0.15, margin_plants=()) -> dict:
    """Score every gain row (C, G) on every plant; returns objectives (C,) and metrics (C, S).

    ``margin_plants`` fly the helix too but only as a constraint (failure criterion of the
    lag plants), not in the score: the lag-margin check.

    With ``recovery``, every candidate also flies the hover recovery (1 m offset, 20 deg
    roll, 10 s) on the lag plants; it fails if it crashes, ends more than 0.2 m off or
    overshoots the target by more than ``max_overshoot`` of the offset.
    """
    cls, _ = CONTROLLERS[kind]
    everything = list(plants) + list(margin_plants)
    c, s, sa = gain_rows.shape[0], len(plants), len(everything)
    ctrl = cls(X4_FLYER, DT, c * sa)
    ctrl.gain_array[:] = np.repeat(gain_rows, sa, axis=0)
    params = np.tile(np.stack([v.to_array() for v in everything]), (c, 1))
    x0 = np.tile(np.stack([helix_start_state(v) for v in everything]), (c, 1))
    res = rollout(ctrl, params, x0, helix_reference, duration, t_skip=t_skip)
    pos_all = res["pos_rmse"].reshape(c, sa)
    att_all = res["att_rmse_deg"].reshape(c, sa)
    crashed_all = res["crashed"].reshape(c, sa)
    pos, att, crashed = pos_all[:, :s], att_all[:, :s], crashed_all[:, :s]
    chat = res["chatter"].reshape(c, sa)[:, :s]

    def failed(cols):
        return crashed_all[:, cols] | (pos_all[:, cols] > 1.0) | (att_all[:, cols] > 10.0)

    lag_fail = failed(np.flatnonzero(is_lag))
    margin_fail = failed(np.arange(s, sa))
    rec_fail = np.zeros((c, int(is_lag.sum())), dtype=bool)
    if recovery and is_lag.any():
        lag_plants = [v for v, l in zip(plants, is_lag) if l]
        sl = len(lag_plants)
        rc = cls(X4_FLYER, DT, c * sl)
        rc.gain_array[:] = np.repeat(gain_rows, sl, axis=0)
        rp = np.tile(np.stack([v.to_array() for v in lag_plants]), (c, 1))
        rx = np.tile(np.stack([recovery_start_state(v) for v in lag_plants]), (c, 1))
        rr = rollout(rc, rp, rx, hover_reference(RECOVERY_TARGET), 10.0, t_skip=5.0, record=True)
        final_err = np.linalg.norm(rr["final_state"][:, :3] - np.asarray(RECOVERY_TARGET), axis=1)
        # Overshoot past the target along the 1 m offset (x), as a fraction of the offset.
        overshoot = -(rr["states"][:, :, 0].min(axis=0) - RECOVERY_TARGET[0]) / (RECOVERY_START[0][0] - RECOVERY_TARGET[0])
        rec_fail = (rr["crashed"] | ~(final_err < 0.2) | ~(overshoot <= max_overshoot)).reshape(c, sl)
    score = np.where(crashed, crash_penalty, pos + w_att * att)
    obj = (score.mean(axis=1) + crash_penalty * crashed.sum(axis=1) + crash_penalty * lag_fail.sum(axis=1)
           + crash_penalty * rec_fail.sum(axis=1) + crash_penalty * margin_fail.sum(axis=1))
    obj = np.where(np.isfinite(obj), obj, 1e6)
    return {"objective": obj, "pos_rmse": pos, "att_rmse_deg": att, "crashed": crashed,
            "chatter": chat, "lag_fail": lag_fail, "recovery_fail": rec_fail, "margin_fail": margin_fail,
            "margin_pos_rmse": pos_all[:, s:], "margin_att_rmse_deg": att_all[:, s:]}


def _summary(ev, i, is_lag):
    nominal = ~is_lag  # the lag-free plants
    return {
        "objective": float(ev["objective"][i]),
        "pos_rmse_mean": float(ev["pos_rmse"][i, nominal].mean()),
        "pos_rmse_max": float(ev["pos_rmse"][i, nominal].max()),
        "att_rmse_deg_mean": float(ev["att_rmse_deg"][i, nominal].mean()),
        "att_rmse_deg_max": float(ev["att_rmse_deg"][i, nominal].max()),
        "chatter_rad_s_per_step_mean": float(ev["chatter"][i, nominal].mean()),
        "crashed": int(ev["crashed"][i].sum()),
        "lag_pos_rmse": [float(v) for v in ev["pos_rmse"][i, is_lag]],
        "lag_att_rmse_deg": [float(v) for v in ev["att_rmse_deg"][i, is_lag]],
        "lag_failed": int(ev["lag_fail"][i].sum()),
        "lag_recovery_failed": int(ev["recovery_fail"][i].sum()),
        "lag_margin_failed": int(ev["margin_fail"][i].sum()),
        "lag_margin_pos_rmse": [float(v) for v in ev["margin_pos_rmse"][i]],
        "lag_margin_att_rmse_deg": [float(v) for v in ev["margin_att_rmse_deg"][i]],
    }


def tune(kind: str, args, log=print) -> dict:
    cls, gcls = CONTROLLERS[kind]
    names = [f.name for f in fields(gcls)]
    base = gcls(**START_GAINS[kind])
    base_row = base.to_array()
    tuned = TUNED_FIELDS[kind]
    idx = np.array([names.index(nm) for nm in tuned])
    plants, is_lag = make_plants(args.seed, args.seeds, args.lag_seeds, args.param_error, args.lag)
    rng = np.random.default_rng(args.seed + 1000)
    margin = [X4_FLYER.replace(motor_tau=args.lag * args.lag_margin)] if args.lag_margin > 0 else []
    kw = dict(duration=args.duration, t_skip=args.t_skip, w_att=args.w_att, margin_plants=margin)

    lo = np.log([TUNE_BOUNDS[kind][nm][0] for nm in tuned])
    hi = np.log([TUNE_BOUNDS[kind][nm][1] for nm in tuned])

    def rows_from(logv):
        rows = np.repeat(base_row[None], logv.shape[0], axis=0)
        rows[:, idx] = np.exp(logv)
        return rows

    # Zero-valued defaults (e.g. att_ff = 0) get a small seed value to be searchable.
    start = np.array([base_row[i] if base_row[i] > 0 else 1e-3 for i in idx])
    mean = np.clip(np.log(start), lo, hi)
    sigma = args.sigma
    best_obj, best_log = math.inf, mean.copy()
    ev0 = evaluate(kind, base_row[None], plants, is_lag, **kw)
    trace = [{"generation": -1, "best": float(ev0["objective"][0]), "sigma": sigma}]
    log(f"[{kind}] defaults: objective {ev0['objective'][0]:.4f}")
    if ev0["objective"][0] < best_obj:
        best_obj, best_log = float(ev0["objective"][0]), mean.copy()
    mu = max(2, args.population // 4)
    wts = np.log(mu + 0.5) - np.log(np.arange(1, mu + 1))
    wts /= wts.sum()
    t0 = time.perf_counter()
    for gen in range(args.generations):
        pop = mean[None] + sigma * rng.standard_normal((args.population, len(idx)))
        pop = np.clip(pop, lo, hi)
        pop[0] = best_log  # elitism: keep the incumbent in the batch
        ev = evaluate(kind, rows_from(pop), plants, is_lag, **kw)
        order = np.argsort(ev["objective"])
        if ev["objective"][order[0]] < best_obj:
            best_obj, best_log = float(ev["objective"][order[0]]), pop[order[0]].copy()
        mean = (wts[:, None] * pop[order[:mu]]).sum(axis=0)
        sigma *= args.sigma_decay
        trace.append({"generation": gen, "best": best_obj, "gen_best": float(ev["objective"][order[0]]),
                      "gen_median": float(np.median(ev["objective"])), "sigma": sigma})
        log(f"[{kind}] gen {gen:3d}: best {best_obj:.4f} gen-median {np.median(ev['objective']):.3f} "
            f"sigma {sigma:.3f} ({time.perf_counter() - t0:.0f} s)")
        if args.time_budget and time.perf_counter() - t0 > args.time_budget:
            log(f"[{kind}] time budget reached")
            break
    best_row = rows_from(best_log[None])[0]
    # Round to 3 significant digits (readable defaults); a may-be-zero gain that ended
    # within 1.5x of its lower search bound is set to 0. Then re-score what is written.
    nonneg = set(getattr(gcls, "_nonneg", ()))
    for j, nm in zip(idx, tuned):
        v = float(f"{best_row[j]:.3g}")
        if nm in nonneg and v <= 1.5 * TUNE_BOUNDS[kind][nm][0]:
            v = 0.0
        best_row[j] = v
    gains = gcls(**{nm: float(v) for nm, v in zip(names, best_row)})
    ev_in = evaluate(kind, np.stack([base_row, gains.to_array()]), plants, is_lag, **kw)
    check_plants, check_lag = make_plants(args.seed + 7919, args.check_seeds, args.lag_seeds,
                                          args.param_error, args.lag)
    ev_out = evaluate(kind, np.stack([base_row, gains.to_array()]), check_plants, check_lag, **kw)
    result = {
        "controller": kind,
        "gains": gains.as_dict(),
        "tuned_fields": list(tuned),
        "metrics_tuning_plants": _summary(ev_in, 1, is_lag),
        "metrics_check_plants": _summary(ev_out, 1, check_lag),
        "start_gains_metrics_tuning_plants": _summary(ev_in, 0, is_lag),
        "start_gains_metrics_check_plants": _summary(ev_out, 0, check_lag),
        "protocol": {
            "task": f"helix f={HELIX_F} Hz r={HELIX_R} m climb={HELIX_CLIMB} m/s from rest at (0, 10, 2), yaw 0",
            "duration_s": args.duration, "t_skip_s": args.t_skip, "dt": DT, "substeps": SUBSTEPS,
            "param_error": args.param_error, "seeds": args.seeds, "lag_seeds": args.lag_seeds,
            "lag_motor_tau_s": args.lag, "lag_margin": args.lag_margin, "check_seeds": args.check_seeds, "seed": args.seed,
            "objective": "mean_all_plants(pos_rmse + w_att*att_rmse_deg) + 10*crashes + 10*lag_helix_failures + 10*lag_recovery_failures + 10*lag_margin_failures",
            "w_att_m_per_deg": args.w_att, "population": args.population,
            "generations_run": len(trace) - 1, "sigma0": args.sigma, "sigma_decay": args.sigma_decay,
        },
        "trace": trace,
    }
    return result


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog="Protocol and objective: see the module docstring of baselines/tune_baselines.py.")
    ap.add_argument("--controller", choices=["pid", "se3", "both"], default="both")
    ap.add_argument("--generations", type=int, default=60)
    ap.add_argument("--population", type=int, default=32)
    ap.add_argument("--seeds", type=int, default=6, help="perturbed plants without lag")
    ap.add_argument("--lag-seeds", type=int, default=3, help="plants with rotor lag --lag")
    ap.add_argument("--check-seeds", type=int, default=8, help="fresh plants for the out-of-sample check")
    ap.add_argument("--param-error", type=float, default=0.15)
    ap.add_argument("--lag", type=float, default=0.05, help="motor_tau of the lag plants (s)")
    ap.add_argument("--lag-margin", type=float, default=1.5,
                    help="the nominal plant with motor_tau = lag * this must not fail the helix (0 = no check)")
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--t-skip", type=float, default=5.0)
    ap.add_argument("--w-att", type=float, default=0.1, help="objective weight, m per deg of attitude RMSE")
    ap.add_argument("--sigma", type=float, default=0.25, help="initial ES step on log-gains")
    ap.add_argument("--sigma-decay", type=float, default=0.96)
    ap.add_argument("--time-budget", type=float, default=140.0, help="seconds per controller (0 = none)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out-dir", type=Path, default=OUT_DIR)
    ap.add_argument("--dry-run", action="store_true", help="do not write the JSON files")
    args = ap.parse_args(argv)
    kinds = ["pid", "se3"] if args.controller == "both" else [args.controller]
    for kind in kinds:
        t0 = time.perf_counter()
        res = tune(kind, args)
        res["protocol"]["wall_s"] = round(time.perf_counter() - t0, 1)
        m, mc = res["metrics_tuning_plants"], res["metrics_check_plants"]
        print(f"[{kind}] tuned: objective {m['objective']:.4f} pos {m['pos_rmse_mean']:.4f} m "
              f"att {m['att_rmse_deg_mean']:.3f} deg crashed {m['crashed']} lag-failed {m['lag_failed']}+{m['lag_recovery_failed']} | "
              f"check plants: pos {mc['pos_rmse_mean']:.4f} (max {mc['pos_rmse_max']:.4f}) m "
              f"att {mc['att_rmse_deg_mean']:.3f} deg crashed {mc['crashed']} lag-failed {mc['lag_failed']}+{mc['lag_recovery_failed']}")
        print(f"[{kind}] gains: {json.dumps({k: res['gains'][k] for k in res['tuned_fields']})}")
        if not args.dry_run:
            args.out_dir.mkdir(parents=True, exist_ok=True)
            path = args.out_dir / f"{kind}.json"
            path.write_text(json.dumps(res, indent=2) + "\n")
            print(f"[{kind}] wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
