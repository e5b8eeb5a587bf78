"""Gain search for :class:`baselines.agdi.AGDI` (and :class:`GDI`): a rerunnable script.

    python -m baselines.tune_agdi --help
    python -m baselines.tune_agdi                      # default search, ~2-3 min, 1 core
    python -m baselines.tune_agdi --evaluate baselines/tuned/agdi.json   # metrics only
    python -m baselines.tune_agdi --report default     # held-out seeds, lag sweep, ablations
    python -m baselines.tune_agdi --bench              # compute() timing at N = 1, 64, 4096

Objective (lower is better), evaluated over a batch of closed-loop runs that fly all in
one batched simulation (each env its own plant, wind, reference and gains; all runs start
at rest at the reference's start, so the helix begins with its 3.1 m/s catch-up):

* **scenarios** (``SCENARIOS``; 30 s of helix, 31.75 s of waypoints, 10 s of hover):
  ``helix_B`` = scenario B (``paper`` wind preset: 3 m/s mean, 1 m/s gust, Dryden
  W20 = 3 m/s; ``paper`` randomization: -10 % on mass, inertia, b, k, arm), weight 2;
  ``helix_u15`` (+-15 % parameters, moderate turbulence); ``helix_heavy`` (the
  non-cancelling ``heavy`` plant, paper wind); ``waypoints_u15`` and ``hover_u15``
  (+-15 %, moderate turbulence; hover weight 0.5); ``helix_lag50`` and
  ``waypoints_lag50`` (+-15 % and an unmodelled 50 ms first-order rotor lag,
  ``motor_tau = 0.05`` on the plant only), ``helix_B_noise`` (scenario B with 0.2 mrad
  white noise on the Euler angles the controller sees). ``--seeds`` seeds each (default
  3: seeds 0, 1, 2; the report uses held-out seeds 100+). ``EXTRA_SCENARIOS`` are
  available by name only (``hover_torque``: an exact body torque step);
* **per run**: position RMSE after the first ``t0`` = 5 s (m) plus ``w_att`` (default
  0.2 per degree) times the attitude RMSE after t0 (deg, norm of the wrapped Euler error
  against the filtered desired attitude) plus ``w_chatter`` (default 0.03 per rad/s)
  times the mean |delta omega| per control step (rotor-command chatter, averaged over
  the four rotors and the whole run) plus ``w_chatter_ss`` (default 0.1 per rad/s) times
  the same chatter after t0 only: the whole-run term is dominated by the start transient
  from rest, the steady-state term sees a limit cycle (docs/agdi.md, "The nu floor");
* **crash** (non-finite state, tilt beyond 80 deg, position error beyond 10 m, or ground
  contact after the first second): the run scores ``crash_penalty`` (default 100);
* **objective** = weighted mean of the run scores (each capped at the crash penalty).

Search: a (1+lambda) random search in log space around the incumbent over the gains in
``SEARCH`` (x and y outer-loop gains tied), ``--iters`` rounds of ``--pop`` candidates,
each round one vectorised simulation; the step grows 1.2x on success, shrinks 0.7x on
failure and is reset when it falls below 0.03. The initial incumbent is the hand-set
``START`` below (or ``--init``, with single fields overridden by ``--set NAME=VALUE``).
A candidate's ``nu_min`` is lifted to ``NU_MIN_MARGIN`` (5) times
``agdi.nu_floor_for_stability`` of its gains. Deterministic for a given ``--rng``.
The result is written to ``baselines/tuned/<controller>.json`` (``--out``), with the
gains, the objective, the per-scenario metrics and the command line. The dataclass
defaults of :class:`AGDIGains` are a copy of that file's gains.

The simulation here (:func:`rollout`) is a small closed loop over
``quad_gym.dynamics.simulate`` with the tasks and wind models of ``quad_gym``; it stays
until the project's rollout harness can replace it.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numba import njit

from quad_gym.dynamics import make_state, simulate, states_to_measured
from quad_gym.randomization import make_randomization
from quad_gym.tasks import make_task, reference_batch
from quad_gym.vehicle import X4_FLYER, Vehicle
from quad_gym.wind import WIND_STATE_SIZE, make_wind, wind_reset, wind_step

from .agdi import AGDI, GDI, AGDIGains, D, nu_floor_for_stability
from .base import TUNED_DIR

__all__ = ["Scenario", "SCENARIOS", "EXTRA_SCENARIOS", "rollout", "evaluate", "main"]


@dataclass(frozen=True)
class Scenario:
    name: str
    task: str = "helix"
    wind: str = "paper"
    randomize: str = "paper"
    motor_tau: float = 0.0
    duration: float = 30.0
    weight: float = 1.0
    att_noise: float = 0.0  # rad, white noise on the Euler angles the controller sees
    torque: tuple = (0.0, 0.0, 0.0)  # N m, body torque disturbance step (exact, see rollout)
    torque_time: float = 10.0  # s, when the torque step starts


SCENARIOS = {
    "helix_B": Scenario("helix_B", "helix", "paper", "paper", 0.0, 30.0, 2.0),
    "helix_u15": Scenario("helix_u15", "helix", "moderate_turbulence", "uniform15", 0.0, 30.0, 1.0),
    "helix_heavy": Scenario("helix_heavy", "helix", "paper", "heavy", 0.0, 30.0, 1.0),
    "waypoints_u15": Scenario("waypoints_u15", "waypoints", "moderate_turbulence", "uniform15", 0.0, 31.75, 1.0),
    "hover_u15": Scenario("hover_u15", "hover", "moderate_turbulence", "uniform15", 0.0, 10.0, 0.5),
    "helix_lag50": Scenario("helix_lag50", "helix", "paper", "uniform15", 0.05, 30.0, 1.0),
    "waypoints_lag50": Scenario("waypoints_lag50", "waypoints", "moderate_turbulence", "uniform15", 0.05, 31.75, 1.0),
    "helix_B_noise": Scenario("helix_B_noise", "helix", "paper", "paper", 0.0, 30.0, 1.0, 2e-4),
}
# Available by name (--scenarios), not in the default objective: with it the search trades the
# floored AGDI's noise rejection for torque stiffness (docs/agdi.md, "The nu floor").
EXTRA_SCENARIOS = {
    "hover_torque": Scenario("hover_torque", "hover", "moderate_turbulence", "uniform15", 0.0, 20.0, 1.0,
                             torque=(0.1, 0.1, 0.02)),
}


# --------------------------------------------------------------------------------------
# Closed-loop rollout
# --------------------------------------------------------------------------------------


# Diagnostic columns read by the metric kernel (compile-time constants for numba).
_EA0 = D.E_A.start
_CMD0 = D.ATT_CMD.start
_NU = D.NU
_CHAT = D.CHAT


@njit(cache=True)
def _wind_batch(wps, wss, keys, step, t, dt, state, out):
    for n in range(wps.shape[0]):
        wind_step(wps[n], wss[n], keys[n], step, t, dt, state[n, 2], out[n])


@njit(cache=True)
def _wind_reset_batch(wps, wss, keys):
    for n in range(wps.shape[0]):
        wind_reset(wps[n], wss[n], keys[n])


@njit(cache=True)
def _accumulate(meas, ref, omega, prev_omega, diag, contact, t, t0, acc, crashed, active, first):
    """Per-env metric sums: [n, sum |e_p|^2, sum |e_att|^2, sum |d omega|, n_domega,
    max |e_p|, sum |e_att_cmd|^2, max nu, max C_hat, min nu, sum |d omega| after t0]."""
    for n in range(meas.shape[0]):
        if crashed[n] or not active[n]:
            continue
        ex = meas[n, 0] - ref[n, 0]
        ey = meas[n, 1] - ref[n, 1]
        ez = meas[n, 2] - ref[n, 2]
        ep2 = ex * ex + ey * ey + ez * ez
        phi, theta = meas[n, 6], meas[n, 7]
        ok = True
        for j in range(12):
            if not math.isfinite(meas[n, j]):
                ok = False
        if not ok or math.cos(phi) * math.cos(theta) < 0.17364817766693041 or ep2 > 100.0:
            ok = False
        if contact[n] and t > 1.0:
            ok = False
        if not ok:
            crashed[n] = True
            continue
        if not first:
            dw = 0.0
            for j in range(4):
                dw += abs(omega[n, j] - prev_omega[n, j])
            acc[n, 3] += 0.25 * dw
            acc[n, 4] += 1.0
            if t >= t0:
                acc[n, 10] += 0.25 * dw
        if t >= t0:
            e0, e1, e2 = diag[n, _EA0], diag[n, _EA0 + 1], diag[n, _EA0 + 2]
            c0 = phi - diag[n, _CMD0]
            c1 = theta - diag[n, _CMD0 + 1]
            acc[n, 0] += 1.0
            acc[n, 1] += ep2
            acc[n, 2] += e0 * e0 + e1 * e1 + e2 * e2
            acc[n, 6] += c0 * c0 + c1 * c1 + e2 * e2
            if ep2 > acc[n, 5]:
                acc[n, 5] = ep2
        nu = diag[n, _NU]
        if nu > acc[n, 7]:
            acc[n, 7] = nu
        if diag[n, _CHAT] > acc[n, 8]:
            acc[n, 8] = diag[n, _CHAT]
        if nu < acc[n, 9]:
            acc[n, 9] = nu


def build_batch(scenarios, seeds, nominal: Vehicle = X4_FLYER):
    """Plants, task params, wind params/keys and labels for every (scenario, seed)."""
    plants, tps, wps, keys, labels, durations = [], [], [], [], [], []
    for sc in scenarios:
        task = make_task(sc.task)
        wind = make_wind(sc.wind)
        rnd = make_randomization(sc.randomize)
        for seed in seeds:
            rng = np.random.default_rng([seed, zlib.crc32(sc.name.encode())])
            plant = rnd.sample(nominal, rng).replace(motor_tau=sc.motor_tau)
            plants.append(plant.to_array())
            tps.append(task.sample_params(rng))
            wps.append(wind.sample_params(rng))
            keys.append(int(rng.integers(0, 2**63)))
            labels.append((sc.name, seed))
            durations.append(sc.duration)
    return (np.array(plants), np.array(tps), np.array(wps), np.array(keys, dtype=np.uint64),
            labels, np.array(durations))


def rollout(ctrl, plants, tps, wps, keys, duration, t0=5.0, dt=0.01, substeps=5, record=False, att_noise=0.0,
            torque=None, torque_time=None):
    """Fly ``ctrl`` (batched, ``ctrl.num_envs == len(plants)``) from rest at the
    reference's start. Returns a dict of per-env metrics (and the history if ``record``).

    ``duration`` is a float or a per-env array (envs stop counting after their own end).
    The plant starts at rest at the reference's position and yaw, rotors at the plant's
    hover speed. Metrics (per env): ``crashed``, ``pos_rmse`` and ``att_rmse_deg`` /
    ``att_cmd_rmse_deg`` after ``t0``, ``pos_max``, ``chatter`` (mean |delta omega| per
    step), ``nu_min``, ``nu_max``, ``chat_max``. With ``record=True`` also ``history``: a
    list of ``(t, measured, reference, omega, ctrl.diag, ctrl.wrench)`` copies per step.
    ``att_noise`` (rad, scalar or per env): white noise added to the Euler angles the
    controller sees; envs with the same wind key (the same scenario and seed, e.g. one per
    candidate gain set) get the same noise sequence, so candidates are compared on it.
    ``chatter_ss`` is the chatter after ``t0`` only (the steady state, without the start).
    ``torque`` (N, 3) N m with ``torque_time`` (N,) s: a body torque disturbance step, applied
    exactly by replacing the rotor command w with sqrt(w^2 + delta), delta = the *plant's*
    inverse mixer applied to [0, torque] (rotor forces are b w^2, torques linear in w^2);
    exact while no rotor leaves its range and the motors are ideal.
    """
    n = plants.shape[0]
    assert ctrl.num_envs == n
    durations = np.broadcast_to(np.asarray(duration, dtype=np.float64), (n,))
    steps = int(round(durations.max() / dt))
    ref = np.zeros((n, 12))
    reference_batch(tps, np.zeros(n), ref)
    state = np.zeros((n, 17))
    for i in range(n):
        hover = math.sqrt(plants[i, 0] * plants[i, 12] / (4.0 * plants[i, 5]))
        state[i] = make_state(position=ref[i, :3], euler=(0.0, 0.0, ref[i, 9]), rotors=(hover,) * 4)
    wss = np.zeros((n, WIND_STATE_SIZE))
    _wind_reset_batch(wps, wss, keys)
    wind = np.zeros((n, 3))
    meas = np.zeros((n, 12))
    contact = np.zeros(n, dtype=np.bool_)
    acc = np.zeros((n, 11))
    acc[:, 9] = np.inf
    crashed = np.zeros(n, dtype=np.bool_)
    prev = np.zeros((n, 4))
    ctrl.reset()
    hist = [] if record else None
    tvec = np.zeros(n)
    noise = np.broadcast_to(np.asarray(att_noise, dtype=np.float64), (n,))[:, None]
    noisy = bool(np.any(noise > 0.0))
    uniq, inv = np.unique(keys, return_inverse=True)
    noise_rng = np.random.default_rng(int(uniq[0]))
    seen = np.zeros((n, 12))
    delta = None
    if torque is not None and np.any(np.asarray(torque) != 0.0):
        delta = np.zeros((n, 4))
        for i in range(n):  # the plant's own mixer (eq 6), whatever its layout
            delta[i] = np.linalg.solve(Vehicle.from_array(plants[i]).mixer, [0.0, *torque[i]])
        torque_time = np.broadcast_to(np.asarray(torque_time, dtype=np.float64), (n,))
    for k in range(steps):
        t = k * dt
        tvec[:] = t
        states_to_measured(state, meas)
        reference_batch(tps, tvec, ref)
        if noisy:
            seen[:] = meas
            seen[:, 6:9] += noise * noise_rng.standard_normal((uniq.size, 3))[inv]
            omega = ctrl.compute(seen, ref)
        else:
            omega = ctrl.compute(meas, ref)
        active = durations > t
        _accumulate(meas, ref, omega, prev, ctrl.diag, contact, t, t0, acc, crashed, active, k == 0)
        if record:
            hist.append((t, meas.copy(), ref.copy(), omega.copy(), ctrl.diag.copy(), ctrl.wrench.copy()))
        prev[:] = omega
        _wind_batch(wps, wss, keys, k, t, dt, state, wind)
        if delta is not None:
            on = (t >= torque_time)[:, None]
            omega = np.sqrt(np.maximum(omega * omega + np.where(on, delta, 0.0), 0.0))
        simulate(state, omega, wind, plants, dt / substeps, substeps, contact)
        if crashed.all():
            break
    cnt = np.maximum(acc[:, 0], 1.0)
    out = {
        "crashed": crashed.copy(),
        "pos_rmse": np.sqrt(acc[:, 1] / cnt),
        "att_rmse_deg": np.degrees(np.sqrt(acc[:, 2] / cnt)),
        "att_cmd_rmse_deg": np.degrees(np.sqrt(acc[:, 6] / cnt)),
        "chatter": acc[:, 3] / np.maximum(acc[:, 4], 1.0),
        "chatter_ss": acc[:, 10] / cnt,
        "pos_max": np.sqrt(acc[:, 5]),
        "nu_max": acc[:, 7],
        "nu_min": acc[:, 9],
        "chat_max": acc[:, 8],
    }
    if record:
        out["history"] = hist
    return out


# --------------------------------------------------------------------------------------
# Objective and search
# --------------------------------------------------------------------------------------


def run_score(m, i, w_att, w_chatter, penalty, w_chatter_ss=0.0):
    if m["crashed"][i] or not np.isfinite(m["pos_rmse"][i]):
        return penalty
    return min(penalty, m["pos_rmse"][i] + w_att * m["att_rmse_deg"][i] + w_chatter * m["chatter"][i]
               + w_chatter_ss * m["chatter_ss"][i])


def evaluate(gains_list, scenarios, seeds, controller="agdi", projector="scaled", w_att=0.2,
             w_chatter=0.03, penalty=100.0, t0=5.0, null_space=True, w_chatter_ss=0.0):
    """Score every gain set on every (scenario, seed) in one batched rollout.

    Returns (objective per gain set (G,), metrics dict, labels)."""
    plants, tps, wps, keys, labels, durs = build_batch(scenarios, seeds)
    r = len(labels)
    G = len(gains_list)
    cls = AGDI if controller == "agdi" else GDI
    ctrl = cls(X4_FLYER, 0.01, G * r, gains=gains_list[0], projector=projector, null_space=null_space)
    for gi, g in enumerate(gains_list):
        if gi:
            ctrl.set_env_gains(g, np.arange(gi * r, (gi + 1) * r))
    by_name = {sc.name: sc for sc in scenarios}
    m = rollout(ctrl, np.tile(plants, (G, 1)), np.tile(tps, (G, 1)), np.tile(wps, (G, 1)),
                np.tile(keys, G), np.tile(durs, G), t0=t0,
                att_noise=np.tile([by_name[lab[0]].att_noise for lab in labels], G),
                torque=np.tile([by_name[lab[0]].torque for lab in labels], (G, 1)),
                torque_time=np.tile([by_name[lab[0]].torque_time for lab in labels], G))
    weights = {sc.name: sc.weight for sc in scenarios}
    w = np.array([weights[lab[0]] for lab in labels])
    obj = np.zeros(G)
    for gi in range(G):
        sc = np.array([run_score(m, gi * r + j, w_att, w_chatter, penalty, w_chatter_ss) for j in range(r)])
        obj[gi] = float((w * sc).sum() / w.sum())
    return obj, m, labels


def summarize(m, labels, gi=0):
    r = len(labels)
    rows = {}
    for j, (name, seed) in enumerate(labels):
        i = gi * r + j
        rows.setdefault(name, []).append(i)
    out = {}
    for name, idx in rows.items():
        idx = np.array(idx)
        ok = ~m["crashed"][idx]
        out[name] = {
            "runs": int(idx.size),
            "crashes": int((~ok).sum()),
            "pos_rmse_m": float(np.mean(m["pos_rmse"][idx][ok])) if ok.any() else float("nan"),
            "pos_max_m": float(np.max(m["pos_max"][idx][ok])) if ok.any() else float("nan"),
            "att_rmse_deg": float(np.mean(m["att_rmse_deg"][idx][ok])) if ok.any() else float("nan"),
            "att_cmd_rmse_deg": float(np.mean(m["att_cmd_rmse_deg"][idx][ok])) if ok.any() else float("nan"),
            "chatter_rad_s": float(np.mean(m["chatter"][idx][ok])) if ok.any() else float("nan"),
            "chatter_ss_rad_s": float(np.mean(m["chatter_ss"][idx][ok])) if ok.any() else float("nan"),
            "nu_min": float(np.min(m["nu_min"][idx][ok])) if ok.any() else float("nan"),
            "nu_max": float(np.max(m["nu_max"][idx][ok])) if ok.any() else float("nan"),
            "chat_max": float(np.max(m["chat_max"][idx][ok])) if ok.any() else float("nan"),
        }
    return out


# Hand-set starting point of the search (fixed here so that a rerun reproduces the
# result whatever the current AGDIGains defaults are; ``--init`` overrides it).
START = {
    "c1": 5.0,
    "c2": 9.0,
    "c3": 5.0,
    "c4": 9.0,
    "c5": 6.0,
    "c6": 9.0,
    "acc_xy_max": 6.0,
    "tilt_max_deg": 30.0,
    "thrust_min_ratio": 0.2,
    "thrust_max_ratio": 0.85,
    "filt_wn": 25.0,
    "filt_zeta": 1.0,
    "kappa1": 1.0,
    "kappa2": 1.0,
    "kappa3": 1.0,
    "a1": 20.0,
    "a2": 100.0,
    "gamma": 0.001,
    "nu0": 1.0,
    "ea_guard": 1e-06,
    "q_rp": 40.0,
    "q_yaw": 10.0,
    "eps": 0.1,
    "pdot_weight": 0.0,
    "pdot_tau": 0.05,
    "eta": 0.05,
    "g1": 1.0,
    "g2": 0.05,
    "eps0": 1.0,
    "phi_bl": 0.1,
    "chat0": 0.0,
    "chat_max": 0.1,
}

# Gains searched (log-space multiplicative steps) and their bounds.
SEARCH = {
    "c1": (1.0, 15.0), "c2": (1.0, 40.0), "c5": (1.0, 15.0), "c6": (1.0, 40.0),
    "filt_wn": (5.0, 60.0), "a1": (2.0, 80.0), "a2": (1.0, 2000.0),
    "gamma": (1e-7, 10.0), "nu0": (1e-3, 100.0), "q_rp": (2.0, 200.0), "q_yaw": (1.0, 100.0),
    "eta": (1e-4, 10.0), "phi_bl": (1e-4, 10.0), "kappa3": (0.05, 10.0), "g2": (1e-4, 10.0),
    "chat_max": (1e-3, 10.0), "g1": (0.05, 20.0), "eps": (1e-3, 10.0), "ea_guard": (1e-10, 1e-4),
    "nu_min": (1e-3, 1.0),
}
# nu_min is kept at or above this multiple of the sampled loop's limit (agdi.nu_floor_for_stability):
# at most a fifth of the stiffness at which eq (40)'s nu settles on the limit cycle.
NU_MIN_MARGIN = 5.0
TIED = {"c3": "c1", "c4": "c2"}  # x and y share gains (the vehicle is symmetric)


def perturb(g: AGDIGains, rng, step, names):
    d = g.as_dict()
    for k in names:
        lo, hi = SEARCH[k]
        v = d[k] * math.exp(step * rng.standard_normal())
        d[k] = float(min(hi, max(lo, v)))
    for k, src in TIED.items():
        d[k] = d[src]
    if "nu_min" in names:
        d["nu_min"] = max(d["nu_min"], nu_floor_for_stability(AGDIGains.from_dict(d), X4_FLYER, 0.01, NU_MIN_MARGIN))
    return AGDIGains.from_dict(d)


def search(init: AGDIGains, scenarios, seeds, iters, pop, step, rng, controller, projector, log, names,
           **weights):
    best = init
    step0 = step
    best_obj, m, labels = evaluate([best], scenarios, seeds, controller, projector, **weights)
    best_obj = float(best_obj[0])
    log(f"init objective {best_obj:.4f}")
    for it in range(iters):
        t = time.time()
        cands = [perturb(best, rng, step, names) for _ in range(pop)]
        obj, _, _ = evaluate(cands, scenarios, seeds, controller, projector, **weights)
        j = int(np.argmin(obj))
        if obj[j] < best_obj:
            best, best_obj = cands[j], float(obj[j])
            step = min(step * 1.2, 1.0)
            tag = "improved"
        else:
            step *= 0.7
            tag = "kept"
            if step < 0.03:  # stalled: restart the exploration around the incumbent
                step = step0
                tag = "kept, step reset"
        log(f"iter {it + 1}/{iters}: best cand {obj[j]:.4f}, incumbent {best_obj:.4f} ({tag}), "
            f"step {step:.3f}, {time.time() - t:.1f} s")
    return best, best_obj


# --------------------------------------------------------------------------------------
# Validation report (held-out seeds, lag sweep, ablations)
# --------------------------------------------------------------------------------------


def validation_scenarios():
    scs = [
        Scenario("helix_B_100s", "helix", "paper", "paper", 0.0, 100.0),
        Scenario("helix_u15", "helix", "moderate_turbulence", "uniform15", 0.0, 100.0),
        Scenario("waypoints_u15", "waypoints", "moderate_turbulence", "uniform15", 0.0, 31.75),
        Scenario("hover_u15", "hover", "moderate_turbulence", "uniform15", 0.0, 10.0),
        Scenario("helix_heavy", "helix", "paper", "heavy", 0.0, 30.0),
        Scenario("helix_u30", "helix", "moderate_turbulence", "uniform30", 0.0, 30.0),
        Scenario("waypoints_severe", "waypoints", "severe_turbulence", "uniform15", 0.0, 31.75),
    ]
    for tau in (0.02, 0.035, 0.05, 0.065, 0.08, 0.1):
        for task, wind, dur in (("helix", "paper", 30.0), ("waypoints", "moderate_turbulence", 31.75),
                                ("hover", "moderate_turbulence", 10.0)):
            scs.append(Scenario(f"{task}_u15_lag{round(tau * 1000)}ms", task, wind, "uniform15", tau, dur))
    return scs


ABLATIONS = (
    ("tuned (scaled P, P' dropped)", "scaled", {}),
    ("no null-space control", "no_null", {}),
    ("scaled P, raw P' term", "scaled", {"pdot_weight": 1.0, "pdot_tau": 0.0}),
    ("exact P, P' dropped", "exact", {}),
    ("exact P, raw P' term", "exact", {"pdot_weight": 1.0, "pdot_tau": 0.0}),
    ("exact P, P' low-passed 50 ms", "exact", {"pdot_weight": 1.0, "pdot_tau": 0.05}),
    ("plain Moore-Penrose (nu ~ 0)", "scaled", {"gamma": 0.0, "nu0": 1e-9}),
    ("ea_guard 1e-3 rad^2", "scaled", {"ea_guard": 1e-3}),
    ("ea_guard 1e-4 rad^2", "scaled", {"ea_guard": 1e-4}),
    ("ea_guard 1e-8 rad^2", "scaled", {"ea_guard": 1e-8}),
    ("C_hat unbounded (chat_max 1e3)", "scaled", {"chat_max": 1e3}),
    ("C_hat g1 = g2 = 1, unbounded", "scaled", {"g1": 1.0, "g2": 1.0, "chat_max": 1e3}),
    ("C_hat g1 = g2 = 1, bounded", "scaled", {"g1": 1.0, "g2": 1.0}),
    ("C_hat adaptation off (g2 0)", "scaled", {"g2": 0.0}),
)


def _fmt_row(name, x):
    return (f"| {name} | {x['crashes']}/{x['runs']} | {x['pos_rmse_m']:.3f} | {x['pos_max_m']:.3f} | "
            f"{x['att_rmse_deg']:.3f} | {x['att_cmd_rmse_deg']:.3f} | {x['chatter_rad_s']:.2f} | "
            f"{x['nu_min']:.2g} .. {x['nu_max']:.3g} | {x['chat_max']:.3g} |")


_HEAD = ("| scenario | crashes | pos RMSE m | pos max m | att RMSE deg | att vs cmd deg | chatter rad/s | "
         "nu min .. max | C_hat max |\n|---|---|---|---|---|---|---|---|---|")


def report(gains: AGDIGains, seeds=8, ablation_seeds=3, log=print):
    """Markdown tables: AGDI and GDI on held-out seeds and a rotor-lag sweep, then
    ablations of the paper's ambiguities on helix B, hover and helix with 50 ms lag."""
    out = {}
    scs = validation_scenarios()
    for ctl in ("agdi", "gdi"):
        _, m, labels = evaluate([gains], scs, list(range(100, 100 + seeds)), ctl, "scaled")
        summ = summarize(m, labels)
        out[ctl] = summ
        log(f"\n### {ctl.upper()} ({seeds} held-out seeds per scenario; metrics after t = 5 s)\n")
        log(_HEAD)
        for name, x in summ.items():
            log(_fmt_row(name, x))
    abl_sc = [SCENARIOS["helix_B"], SCENARIOS["hover_u15"], SCENARIOS["helix_lag50"]]
    log(f"\n### AGDI ablations ({ablation_seeds} seeds; helix B / hover u15 / helix u15 + 50 ms lag)\n")
    log(_HEAD)
    out["ablations"] = {}
    for label, proj, change in ABLATIONS:
        _, m, labels = evaluate([gains.replace(**change)], abl_sc, list(range(100, 100 + ablation_seeds)),
                                "agdi", "scaled" if proj == "no_null" else proj, null_space=proj != "no_null")
        summ = summarize(m, labels)
        out["ablations"][label] = summ
        for name, x in summ.items():
            log(_fmt_row(f"{label}: {name}", x))
    # Robustness to gain error: every searched gain multiplied by exp(0.5 N(0, 1)).
    rng = np.random.default_rng(1234)
    sets = [perturb(gains, rng, 0.5, list(SEARCH)) for _ in range(64)]
    rob_sc = [SCENARIOS["helix_B"], SCENARIOS["hover_u15"]]
    log("\n### Robustness to gain error (64 random gain sets, each searched gain x exp(0.5 N(0,1)); "
        "helix B and hover u15, 1 seed each)\n")
    out["gain_error"] = {}
    for ctl in ("agdi", "gdi"):
        _, m, labels = evaluate(sets, rob_sc, [100], ctl, "scaled")
        crashed = m["crashed"].reshape(len(sets), len(labels))
        n_bad = int(crashed.any(axis=1).sum())
        out["gain_error"][ctl] = n_bad
        log(f"- {ctl.upper()}: {n_bad}/64 gain sets crash at least one of the two runs")
    # Steady wind: the PD outer loop leaves an offset ~ F / (m c2).
    sc = Scenario("hover_steady5", "hover", "steady", "none", 0.0, 10.0)
    plants, tps, wps, keys, labels, durs = build_batch([sc], [0])
    ctrl = AGDI(X4_FLYER, 0.01, 1, gains=gains)
    h = rollout(ctrl, plants, tps, wps, keys, durs, record=True)["history"]
    t_end, meas, ref = h[-1][0], h[-1][1], h[-1][2]
    v = 5.0
    drag = (X4_FLYER.drag_lin + X4_FLYER.drag_quad * v) * v
    off = meas[0, 0] - ref[0, 0]
    pred = drag / (X4_FLYER.mass * gains.c2)
    out["steady_wind_offset_m"] = {"measured": float(off), "predicted_F_over_m_c2": float(pred)}
    log(f"\n### Steady 5 m/s wind, hover, nominal plant\n\n- x offset at t = {t_end:.2f} s: "
        f"{off:.4f} m; F/(m c2) with F = drag at 5 m/s = {drag:.2f} N: {pred:.4f} m")
    return out


def bench(log=print, repeats=5):
    """Time ``compute()`` end to end from Python (best of ``repeats``) at N = 1, 64, 4096."""
    res = {}
    for cls in (AGDI, GDI):
        for n in (1, 64, 4096):
            c = cls(X4_FLYER, 0.01, n)
            rng = np.random.default_rng(0)
            meas = rng.normal(size=(n, 12)) * 0.1
            meas[:, 2] += 5.0
            ref = np.zeros((n, 12))
            ref[:, 2] = 5.0
            c.compute(meas, ref)
            reps = {1: 20000, 64: 2000, 4096: 100}[n]
            best = math.inf
            for _ in range(repeats):
                t = time.perf_counter()
                for _ in range(reps):
                    c.compute(meas, ref)
                best = min(best, (time.perf_counter() - t) / reps)
            res[f"{cls.name}_N{n}"] = best
            log(f"{cls.__name__:4s} N={n:5d}: {best * 1e6:9.2f} us/call  {n / best / 1e6:6.2f} M env-calls/s")
    return res


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    ap.add_argument("--controller", choices=("agdi", "gdi"), default="agdi")
    ap.add_argument("--projector", choices=("scaled", "exact"), default="scaled")
    ap.add_argument("--iters", type=int, default=100, help="search rounds (default 100)")
    ap.add_argument("--pop", type=int, default=8, help="candidates per round (default 8)")
    ap.add_argument("--step", type=float, default=0.3, help="initial log-space step (default 0.3)")
    ap.add_argument("--seeds", type=int, default=3, help="seeds per scenario (default 3)")
    ap.add_argument("--scenarios", default=",".join(SCENARIOS), help="comma-separated subset of " + ",".join(SCENARIOS))
    ap.add_argument("--params", default=",".join(SEARCH), help="comma-separated gains to search")
    ap.add_argument("--init", type=Path, default=None,
                    help="JSON with initial gains, or 'default' for AGDIGains() (default: the fixed START)")
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                    help="override one field of the initial gains (repeatable), e.g. --set nu_min=0.3")
    ap.add_argument("--out", type=Path, default=None, help="output JSON (default baselines/tuned/<controller>.json)")
    ap.add_argument("--evaluate", type=Path, default=None, metavar="JSON",
                    help="only evaluate the gains in JSON (or 'default') and print the metrics")
    ap.add_argument("--report", type=Path, default=None, metavar="JSON",
                    help="validation report (held-out seeds, lag sweep, ablations) of the gains in JSON "
                         "(or 'default'); markdown to stdout")
    ap.add_argument("--bench", action="store_true", help="time compute() at N = 1, 64, 4096 and exit")
    ap.add_argument("--rng", type=int, default=0, help="search RNG seed")
    ap.add_argument("--w-att", type=float, default=0.2, help="objective weight per degree of attitude RMSE (0.2)")
    ap.add_argument("--w-chatter", type=float, default=0.03,
                    help="objective weight per rad/s of mean |delta omega| per step (0.03)")
    ap.add_argument("--w-chatter-ss", type=float, default=0.1,
                    help="objective weight per rad/s of mean |delta omega| per step after t0 (0.1; the steady state, "
                         "where a limit cycle shows; the whole-run term is dominated by the start transient)")
    ap.add_argument("--crash-penalty", type=float, default=100.0, help="score of a crashed run (100)")
    args = ap.parse_args(argv)

    known = {**SCENARIOS, **EXTRA_SCENARIOS}
    for s in args.scenarios.split(","):
        if s and s not in known:
            ap.error(f"unknown scenario {s!r}; allowed {list(known)}")
    scenarios = [known[s] for s in args.scenarios.split(",") if s]
    seeds = list(range(args.seeds))
    log = lambda s: print(s, flush=True)  # noqa: E731
    weights = dict(w_att=args.w_att, w_chatter=args.w_chatter, penalty=args.crash_penalty,
                   w_chatter_ss=args.w_chatter_ss)
    if args.bench:
        bench()
        return 0
    if args.report is not None:
        g = AGDIGains() if str(args.report) == "default" else AGDIGains.from_json(args.report)
        report(g, seeds=max(args.seeds, 8))
        return 0
    if args.evaluate is not None:
        g = AGDIGains() if str(args.evaluate) == "default" else AGDIGains.from_json(args.evaluate)
        obj, m, labels = evaluate([g], scenarios, seeds, args.controller, args.projector, **weights)
        print(json.dumps({"objective": float(obj[0]), "scenarios": summarize(m, labels)}, indent=2))
        return 0
    if args.init is None:
        init = AGDIGains.from_dict(START)
    elif str(args.init) == "default":
        init = AGDIGains()
    else:
        init = AGDIGains.from_json(args.init)
    for item in args.set:
        key, sep, value = item.partition("=")
        if not sep:
            ap.error(f"--set needs NAME=VALUE, got {item!r}")
        try:
            init = init.replace(**{key: float(value)})
        except (TypeError, ValueError) as e:
            ap.error(f"--set {item}: {e}")
    names = [s for s in args.params.split(",") if s]
    for k in names:
        if k not in SEARCH:
            ap.error(f"unknown search parameter {k!r}; allowed {list(SEARCH)}")
    t = time.time()
    best, best_obj = search(init, scenarios, seeds, args.iters, args.pop, args.step,
                            np.random.default_rng(args.rng), args.controller, args.projector, log, names,
                            **weights)
    obj, m, labels = evaluate([best], scenarios, seeds, args.controller, args.projector, **weights)
    out = args.out or (TUNED_DIR / f"{args.controller}.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    result = {
        "controller": args.controller,
        "projector": args.projector,
        "objective": float(obj[0]),
        "gains": best.as_dict(),
        "scenarios": summarize(m, labels),
        "weights": weights,
        "command": "python -m baselines.tune_agdi " + " ".join(argv if argv is not None else sys.argv[1:]),
        "seconds": round(time.time() - t, 1),
    }
    out.write_text(json.dumps(result, indent=2) + "\n")
    log(json.dumps(result["scenarios"], indent=2))
    log(f"wrote {out} (objective {obj[0]:.4f}, {time.time() - t:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
