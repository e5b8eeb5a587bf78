"""Closed-loop probes of what the AGDI paper claims and the project's benchmark never flies.

One small loop over the project's physics (:func:`quad_gym.dynamics.simulate`, RK4 at
500 Hz, control at 100 Hz, calm air unless a wind step is asked for), with what the env
cannot do today:

* **initial attitude and body rates** far from the reference (recovery / domain of
  attraction, Theorem 5.1's body-rate stability);
* a **body torque step** ``torque_step`` (N m, body frame) and a **collective thrust step**
  ``thrust_step`` (N, along the body z axis) from ``step_time`` on. Both are injected
  *exactly*: the plant's rotor forces are ``b w_i^2`` and its torques are linear in
  ``w_i^2`` (docs/conventions.md), so the command each controller sends is replaced by
  ``w'_i = sqrt(w_i^2 + delta_i)`` with ``delta = W_plant^-1 [thrust_step, torque_step]``
  (the plant's own mixer, not the controller's nominal one). That is the same wrench as an
  external one as long as no rotor leaves ``[omega_min, omega_max]`` and the motors are
  ideal (``motor_tau = 0``); ``exact_fraction`` reports the share of steps where that held.
  Physically this is a matched disturbance: a CG offset or a weak rotor (torque), a
  payload released or picked up (thrust);
* a **wind step** ``wind_step`` (m/s, world) from ``step_time`` on: a lateral force step,
  of the drag ``(c_lin + c_quad |w|) |w|`` at hover, computed by the plant's drag model;
* **sensor noise**: white Gaussian noise of ``att_noise`` (rad) on the Euler angles and
  ``rate_noise`` (rad/s) on the body rates of what the controller sees (the physics uses
  the true state), one stream per env from ``seed``;
* **yaw references**: ``yaw`` replaces the task's yaw with ``("rate", psi_dot)`` (yaw
  ``psi_dot t``, constant rate), ``("along_path",)`` (nose along the horizontal velocity of
  the reference) or ``("step", angle, t_step)`` (a raw step of the reference yaw).

Every env of a batch flies the same scenario (only the noise differs); the controller is
built here with the nominal vehicle. :func:`probe` returns the time series and
:func:`recovery_metrics` / :func:`step_metrics` the numbers the tests and the benchmark
report.
"""

from __future__ import annotations

import math

import numpy as np

from quad_gym.envs import layout as L
from quad_gym.dynamics import make_state, simulate, states_to_measured
from quad_gym.tasks import make_task, reference_trajectory
from quad_gym.vehicle import X4_FLYER, Vehicle

from .rollout import make_controller

__all__ = ["probe", "recovery_metrics", "step_metrics", "tilt_deg"]


def _plant_inverse_mixer(plant: Vehicle) -> np.ndarray:
    """(4, 4) map from [T, tau_x, tau_y, tau_z] to rotor w^2 of the *plant* (the inverse of
    its eq (6) mixer ``Vehicle.mixer``, whatever its rotor layout)."""
    return np.linalg.inv(plant.mixer)


def _reference(task, task_options, duration, dt, yaw):
    spec = make_task(task, **(task_options or {}))
    tp = spec.sample_params(np.random.default_rng(0))
    times = np.arange(int(round(duration / dt)) + 1) * dt
    ref = reference_trajectory(tp, times)
    if yaw is not None:
        kind = yaw[0]
        if kind == "rate":
            psi = yaw[1] * times
            ref[:, 10], ref[:, 11] = yaw[1], 0.0
        elif kind == "along_path":
            psi = np.unwrap(np.arctan2(ref[:, 4], ref[:, 3]))
            ref[:, 10] = np.gradient(psi, dt)
            ref[:, 11] = np.gradient(ref[:, 10], dt)
        elif kind == "step":
            psi = np.where(times >= yaw[2], yaw[1], 0.0)
            ref[:, 10], ref[:, 11] = 0.0, 0.0
        else:
            raise ValueError(f"yaw must be ('rate', r), ('along_path',) or ('step', angle, t), got {yaw!r}")
        ref[:, 9] = (psi + math.pi) % (2.0 * math.pi) - math.pi
    return times, ref


def probe(controller, *, duration=5.0, task="hover", task_options=None, euler0=(0.0, 0.0, 0.0),
          rates0=(0.0, 0.0, 0.0), plant: Vehicle | None = None, torque_step=(0.0, 0.0, 0.0), thrust_step=0.0,
          wind_step=(0.0, 0.0, 0.0), step_time=math.inf, att_noise=0.0, rate_noise=0.0, yaw=None,
          num_envs=1, seed=0, dt=0.01, substeps=5, controller_kwargs=None, nominal: Vehicle = X4_FLYER):
    """Fly ``controller`` (a name of ``baselines.rollout.CONTROLLERS`` or a factory) on one
    scenario, ``num_envs`` copies (differing only in their sensor-noise streams).

    The vehicle starts at the reference's position and velocity with Euler angles ``euler0``
    (rad), body rates ``rates0`` (rad/s) and rotors at the plant's hover speed. ``plant``
    is the true vehicle (default: the nominal one). Returns a dict of arrays (T, N, ...):
    ``t`` (T,), ``state`` (true, 17 columns of quad_gym.dynamics.S), ``measured`` (true,
    12 columns), ``reference``, ``omega`` (the controller's command), ``crashed`` (N,)
    (non-finite state or ground contact after the start) and ``exact_fraction`` (share of
    steps where the injected wrench was exact, 1.0 without injection).
    """
    plant = nominal if plant is None else plant
    for name, v in (("att_noise", att_noise), ("rate_noise", rate_noise), ("thrust_step", abs(thrust_step))):
        if not (math.isfinite(v) and v >= 0):
            raise ValueError(f"{name} must be a finite number >= 0, got {v!r}")
    n = int(num_envs)
    times, ref1 = _reference(task, task_options, duration, dt, yaw)
    steps = times.size - 1
    ctrl = make_controller(controller, nominal, dt, n, **(controller_kwargs or {}))
    params = np.repeat(plant.to_array()[None], n, axis=0)
    state = np.repeat(make_state(position=ref1[0, L.REF_POS], velocity=ref1[0, L.REF_VEL], euler=euler0, rates=rates0,
                                 rotors=(plant.hover_omega,) * 4)[None], n, axis=0)
    delta = _plant_inverse_mixer(plant) @ np.array([thrust_step, *torque_step], dtype=np.float64)
    inject = bool(np.any(delta != 0.0))
    wind_on = np.asarray(wind_step, dtype=np.float64)
    rng = np.random.default_rng(seed)
    T = steps + 1
    out = {"t": times, "state": np.zeros((T, n, 17)), "measured": np.zeros((T, n, 12)),
           "reference": np.repeat(ref1[:, None], n, axis=1), "omega": np.full((T, n, 4), np.nan)}
    meas, seen, wind = np.zeros((n, 12)), np.zeros((n, 12)), np.zeros((n, 3))
    contact = np.zeros(n, dtype=np.bool_)
    crashed = np.zeros(n, dtype=np.bool_)
    exact, counted = 0, 0
    ctrl.reset()
    for k in range(T):
        states_to_measured(state, meas)
        out["state"][k] = state
        out["measured"][k] = meas
        crashed |= ~np.all(np.isfinite(state), axis=1)
        if k == steps:
            break
        seen[:] = meas
        if att_noise > 0.0:
            seen[:, L.MEAS_EULER] += att_noise * rng.standard_normal((n, 3))
        if rate_noise > 0.0:
            seen[:, L.MEAS_RATES] += rate_noise * rng.standard_normal((n, 3))
        ref = np.ascontiguousarray(out["reference"][k])
        omega = ctrl.compute(seen, ref)
        out["omega"][k] = omega
        cmd = omega
        if times[k] >= step_time:
            wind[:] = wind_on
            if inject:
                w2 = omega * omega + delta
                ok = np.all((w2 >= plant.omega_min**2) & (w2 <= plant.omega_max**2), axis=1)
                exact, counted = exact + int(ok.sum()), counted + n
                cmd = np.sqrt(np.maximum(w2, 0.0))
        simulate(state, np.ascontiguousarray(cmd), wind, params, dt / substeps, substeps, contact)
        crashed |= contact & (times[k] > 0.5)
    out["crashed"] = crashed
    out["exact_fraction"] = exact / counted if counted else 1.0
    return out


def tilt_deg(measured) -> np.ndarray:
    """Angle (deg) between the body z axis and the vertical, from Euler angles (..., 12)."""
    c = np.cos(measured[..., 6]) * np.cos(measured[..., 7])
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))


def _first_time(cond, t):
    """Per env, the first time ``cond`` (T, N) holds (inf if never)."""
    out = np.full(cond.shape[1], math.inf)
    for i in range(cond.shape[1]):
        idx = np.flatnonzero(cond[:, i])
        if idx.size:
            out[i] = t[idx[0]]
    return out


def _settle_time(ok, t):
    """Per env, the time after which ``ok`` (T, N) holds to the end (inf if not at the end)."""
    out = np.full(ok.shape[1], math.inf)
    for i in range(ok.shape[1]):
        idx = np.flatnonzero(~ok[:, i])
        if idx.size == 0:
            out[i] = t[0]
        elif idx[-1] < t.size - 1:
            out[i] = t[idx[-1] + 1]
    return out


def recovery_metrics(r, tilt_ok_deg=10.0, pos_ok=0.1) -> dict:
    """Per env: ``upright_time`` (s, first time the tilt is below ``tilt_ok_deg``),
    ``settle_time`` (s, after which the distance to the reference stays below ``pos_ok``
    m; inf if it is not by the end), ``altitude_loss`` (m, largest drop below the start
    altitude), ``position_max`` (m, largest distance from the reference), ``final_error``
    (m, at the end) and ``crashed``."""
    m, ref, t = r["measured"], r["reference"], r["t"]
    err = np.linalg.norm(m[..., L.MEAS_POS] - ref[..., L.REF_POS], axis=-1)
    return {"upright_time": _first_time(tilt_deg(m) < tilt_ok_deg, t), "settle_time": _settle_time(err < pos_ok, t),
            "altitude_loss": np.max(m[0, :, 2] - m[..., 2], axis=0), "position_max": err.max(axis=0),
            "final_error": err[-1], "crashed": r["crashed"]}


def step_metrics(r, step_time, settle=(1.0, None)) -> dict:
    """Per env, for a disturbance from ``step_time`` on: ``att_peak_deg`` (largest roll/pitch
    deviation from the pre-step mean), ``att_settled_deg`` (mean |roll, pitch deviation| over
    the window ``settle`` = (start after the step, end; None = the end)), ``pos_peak`` and
    ``pos_settled`` (m, distance from the reference, largest after the step / mean over the
    window), ``yaw_settled_deg`` and ``chatter`` (mean |delta omega| per step after the
    step, rad/s)."""
    t, m, ref, om = r["t"], r["measured"], r["reference"], r["omega"]
    pre = (t < step_time) & (t >= step_time - 0.5)
    post = t >= step_time
    a, b = settle
    win = (t >= step_time + a) & (t <= (t[-1] if b is None else step_time + b))
    roll_pitch = m[..., L.MEAS_EULER][..., L.EULER_ROLL_PITCH]
    att0 = roll_pitch[pre].mean(axis=0) if pre.any() else np.zeros((m.shape[1], 2))
    dev = np.degrees(np.abs(roll_pitch - att0[None]))
    err = np.linalg.norm(m[..., L.MEAS_POS] - ref[..., L.REF_POS], axis=-1)
    yaw = np.degrees(np.abs((m[..., 8] - ref[..., 9] + np.pi) % (2 * np.pi) - np.pi))
    dom = np.abs(np.diff(om[post], axis=0))[:-1].mean(axis=(0, 2))
    return {"att_peak_deg": dev[post].max(axis=(0, 2)), "att_settled_deg": dev[win].mean(axis=(0, 2)),
            "pos_peak": err[post].max(axis=0), "pos_settled": err[win].mean(axis=0),
            "yaw_settled_deg": yaw[win].mean(axis=0), "chatter": dom}
