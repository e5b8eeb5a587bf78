"""Cascaded PID baseline: position PID -> acceleration -> attitude P -> body-rate PID -> mixer.

The structure is the textbook multirotor cascade (PX4 / ArduPilot style), written in the
frames of ``docs/conventions.md`` (world z up, body FLU, Z-Y-X Euler angles):

1. **Position loop (PID, per axis, separate horizontal and vertical gains).**
   ``a_cmd = a_ref + kp e_p + kd e_v + ki int(e_p)`` with ``e_p = p_ref - p`` and
   ``e_v = v_ref - v``. The integral contribution ``ki int(e_p)`` is clamped per axis to
   ``i_acc_max`` and is *frozen* (conditional integration, anti-windup) while any of the
   limits below or the mixer saturated at the previous step.

2. **Acceleration and tilt limits** (:func:`limit_accel`, shared with :mod:`baselines.se3`).
   In order: the vertical command is clamped to ``|a_z| <= acc_z_max`` (``acc_z_max < g``
   keeps the thrust vector pointing up); the horizontal command is scaled to
   ``|a_xy| <= acc_xy_max``; then the thrust direction ``F = a_cmd + g e_z`` is tilted at
   most ``tilt_max_deg`` (30 deg default) from the vertical by scaling its horizontal
   part, ``|F_xy| <= F_z tan(tilt_max)``. Scaling (not per-axis clipping) keeps the
   direction of the horizontal command.

3. **Thrust and desired roll/pitch (exact inversion).** The desired body z axis is
   ``f = F / |F|``. With the Z-Y-X convention ``R e_z = Rz(psi) [s(theta)c(phi), -s(phi),
   c(theta)c(phi)]``, so rotating ``f`` by ``-psi`` (measured heading) gives exactly
   ``phi_d = asin(-f'_y)`` and ``theta_d = atan2(f'_x, f'_z)``. The collective thrust is the
   standard projection of the desired force on the *current* body z axis,
   ``T = m F . (R e_z)`` (the component that actually accelerates the vehicle along
   ``F``; it drops when the vehicle is far from the desired tilt), floored at
   ``thrust_min_ratio m g`` because the mixer allocates thrust first and has no
   roll/pitch margin at zero thrust.

4. **Attitude loop (P).** Desired Euler rates ``k_att (eta_d - eta)`` (yaw error wrapped
   to (-pi, pi]) plus feed-forward: the reference yaw rate, and ``att_ff`` times a
   filtered (time constant ``att_ff_tau``) backward difference of ``phi_d, theta_d``.
   They are mapped to body rates with the inverse of eq (9),
   ``p = phi' - s(theta) psi'``, ``q = c(phi) theta' + s(phi) c(theta) psi'``,
   ``r = -s(phi) theta' + c(phi) c(theta) psi'``, and clamped to ``rate_max_xy`` /
   ``rate_max_z``.

5. **Body-rate loop (PID, D on measurement, filtered).**
   ``alpha = kp e_w + ki int(e_w) - kd LPF(dOmega/dt)`` (first-order low-pass, time constant
   ``d_filter_tau``; the derivative acts on the measured rates, not on the error, so a
   rate set-point step gives no derivative kick). The integral contribution is clamped to
   ``rate_i_max`` and frozen while the mixer saturated at the previous step. Torques
   ``tau = J alpha + Omega x J Omega`` with the *nominal* inertia (the gains are thereby
   in units of angular acceleration and carry over between vehicles).

6. **Mixer**: :func:`baselines.mixer.mix_one` (thrust first, roll/pitch together, yaw last).

Everything uses the nominal parameters ``self.params``; the controller never sees the wind
or the plant's true parameters. The whole batch is evaluated in one ``@njit`` call: a loop
over envs with scalar arithmetic, no allocation per env; the per-env controller state
(integrators, filters, previous values) lives in ``self._state`` (N, 19).

The default gains were produced by the tuner (then ``baselines/tune_baselines.py``, now
``python -m baselines.tuning.pid_se3``; objective and protocol documented there) and are stored in ``baselines/tuned/pid.json``; the dataclass
defaults below are a copy of that file.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from numba import njit

from quad_gym._jit import inlined
from .base import Gains, KernelController, validate_gains
from .common import (clamp_integral, euler_to_rotmat, finish_step, integrate_position_error, limit_accel, vehicle_terms,
                     wrap_pi)

__all__ = ["PID", "PIDGains", "limit_accel", "euler_to_rotmat"]



@dataclass(frozen=True)
class PIDGains(Gains):
    """Gains of :class:`PID` (SI units; see the module docstring for where each acts).

    Every field must be finite; fields listed in ``_nonneg`` may be 0, all others > 0.
    An invalid value raises ``ValueError`` naming the field.
    """

    # Position loop: acceleration per unit error.
    kp_xy: float = 9.0  # 1/s^2
    ki_xy: float = 0.16  # 1/s^3
    kd_xy: float = 3.85  # 1/s
    kp_z: float = 3.45  # 1/s^2
    ki_z: float = 1.69  # 1/s^3
    kd_z: float = 2.5  # 1/s
    i_acc_max: float = 4.0  # m/s^2, clamp of the integral contribution per axis
    # Limits.
    acc_xy_max: float = 6.0  # m/s^2
    acc_z_max: float = 5.0  # m/s^2 (must be < g)
    tilt_max_deg: float = 30.0  # deg, tilt of the desired thrust vector
    thrust_min_ratio: float = 0.2  # floor of the collective thrust, fraction of m g
    # Attitude loop (P) with optional desired-rate feed-forward.
    k_att_xy: float = 10.1  # 1/s
    k_att_z: float = 2.81  # 1/s
    att_ff: float = 0.0  # weight of the d(phi_d, theta_d)/dt feed-forward (0..1)
    att_ff_tau: float = 0.03  # s, low-pass of that derivative
    rate_max_xy: float = 4.0  # rad/s
    rate_max_z: float = 1.5  # rad/s
    # Body-rate loop (PID, D on measurement), in angular acceleration per unit error.
    kp_rate_xy: float = 28.1  # 1/s
    ki_rate_xy: float = 2.4  # 1/s^2
    kd_rate_xy: float = 0.0308  # dimensionless (s * 1/s)
    kp_rate_z: float = 9.01  # 1/s
    ki_rate_z: float = 1.0  # 1/s^2
    kd_rate_z: float = 0.0  # dimensionless
    rate_i_max: float = 5.0  # rad/s^2, clamp of the rate integral contribution
    d_filter_tau: float = 0.02  # s, low-pass of the measured angular acceleration

    _tuned_file = "pid.json"
    _nonneg = ("ki_xy", "ki_z", "att_ff", "ki_rate_xy", "kd_rate_xy", "ki_rate_z", "kd_rate_z")
    _below = {"tilt_max_deg": 90.0, "thrust_min_ratio": 1.0}

    def __post_init__(self) -> None:
        validate_gains(self)


_PID_NAMES = tuple(f.name for f in fields(PIDGains))
(KP_XY, KI_XY, KD_XY, KP_Z, KI_Z, KD_Z, I_ACC_MAX, ACC_XY_MAX, ACC_Z_MAX, TILT_MAX_DEG,
 THRUST_MIN_RATIO, K_ATT_XY, K_ATT_Z, ATT_FF, ATT_FF_TAU, RATE_MAX_XY, RATE_MAX_Z, KP_RATE_XY,
 KI_RATE_XY, KD_RATE_XY, KP_RATE_Z, KI_RATE_Z, KD_RATE_Z, RATE_I_MAX, D_FILTER_TAU) = range(len(_PID_NAMES))
assert _PID_NAMES[D_FILTER_TAU] == "d_filter_tau" and _PID_NAMES[KP_RATE_XY] == "kp_rate_xy"

# Per-env controller state columns.
_ST_IPOS = 0  # 0-2 integral of the position error (m s)
_ST_IRATE = 3  # 3-5 integral of the body-rate error (rad)
_ST_PREV_RATE = 6  # 6-8 previous measured body rates
_ST_DRATE = 9  # 9-11 filtered measured angular acceleration
_ST_PREV_ATT = 12  # 12-13 previous phi_d, theta_d
_ST_DATT = 14  # 14-15 filtered d(phi_d, theta_d)/dt
_ST_INIT = 16  # 1 once the env has run a step since reset
_ST_LIMITED = 17  # 1 if an acceleration/tilt limit was active at the previous step
_ST_SAT = 18  # 1 if the mixer saturated at the previous step
PID_STATE_SIZE = 19


@inlined
def _lpf_alpha(dt, tau):
    return dt / (tau + dt)


@njit(cache=True)
def _pid_kernel(meas, ref, params, gains, st, dt, wrench, omega, saturated, att_des):
    for n in range(meas.shape[0]):
        m_, r_, g_, p_, s_ = meas[n], ref[n], gains[n], params[n], st[n]
        mass, grav, jx, jy, jz = vehicle_terms(p_)
        phi, theta, psi = m_[6], m_[7], m_[8]
        pr, qr, rr = m_[9], m_[10], m_[11]
        first = s_[_ST_INIT] == 0.0

        # ---- position PID -> acceleration command
        ex = r_[0] - m_[0]
        ey = r_[1] - m_[1]
        ez = r_[2] - m_[2]
        freeze = s_[_ST_LIMITED] != 0.0 or s_[_ST_SAT] != 0.0
        ki_xy, ki_z = g_[KI_XY], g_[KI_Z]
        integrate_position_error(s_, _ST_IPOS, ex, ey, ez, dt, freeze, ki_xy, ki_z, g_[I_ACC_MAX])
        ax = r_[6] + g_[KP_XY] * ex + g_[KD_XY] * (r_[3] - m_[3]) + ki_xy * s_[_ST_IPOS + 0]
        ay = r_[7] + g_[KP_XY] * ey + g_[KD_XY] * (r_[4] - m_[4]) + ki_xy * s_[_ST_IPOS + 1]
        az = r_[8] + g_[KP_Z] * ez + g_[KD_Z] * (r_[5] - m_[5]) + ki_z * s_[_ST_IPOS + 2]
        tan_tilt = math.tan(g_[TILT_MAX_DEG] * (math.pi / 180.0))
        ax, ay, az, limited = limit_accel(ax, ay, az, g_[ACC_XY_MAX], g_[ACC_Z_MAX], tan_tilt, grav)
        s_[_ST_LIMITED] = 1.0 if limited else 0.0

        # ---- thrust direction -> desired roll/pitch (exact inversion), thrust
        fx, fy, fz = ax, ay, az + grav
        fn = math.sqrt(fx * fx + fy * fy + fz * fz)
        fx /= fn
        fy /= fn
        fz /= fn
        cps, sps = math.cos(psi), math.sin(psi)
        fxp = cps * fx + sps * fy
        fyp = -sps * fx + cps * fy
        s = -fyp
        s = 1.0 if s > 1.0 else (-1.0 if s < -1.0 else s)
        phi_d = math.asin(s)
        theta_d = math.atan2(fxp, fz)
        psi_d = r_[9]
        att_des[n, 0] = phi_d
        att_des[n, 1] = theta_d
        att_des[n, 2] = psi_d
        R = euler_to_rotmat(phi, theta, psi)
        thrust = mass * fn * (fx * R[2] + fy * R[5] + fz * R[8])
        tmin = g_[THRUST_MIN_RATIO] * mass * grav
        if thrust < tmin:
            thrust = tmin

        # ---- attitude P (+ feed-forward) -> desired body rates
        if first:
            s_[_ST_PREV_ATT + 0] = phi_d
            s_[_ST_PREV_ATT + 1] = theta_d
            s_[_ST_DATT + 0] = 0.0
            s_[_ST_DATT + 1] = 0.0
        a_ff = _lpf_alpha(dt, g_[ATT_FF_TAU])
        s_[_ST_DATT + 0] += a_ff * ((phi_d - s_[_ST_PREV_ATT + 0]) / dt - s_[_ST_DATT + 0])
        s_[_ST_DATT + 1] += a_ff * ((theta_d - s_[_ST_PREV_ATT + 1]) / dt - s_[_ST_DATT + 1])
        s_[_ST_PREV_ATT + 0] = phi_d
        s_[_ST_PREV_ATT + 1] = theta_d
        ff = g_[ATT_FF]
        dphi = g_[K_ATT_XY] * (phi_d - phi) + ff * s_[_ST_DATT + 0]
        dtheta = g_[K_ATT_XY] * (theta_d - theta) + ff * s_[_ST_DATT + 1]
        dpsi = g_[K_ATT_Z] * wrap_pi(psi_d - psi) + r_[10]
        cf, sf = math.cos(phi), math.sin(phi)
        ct, st_ = math.cos(theta), math.sin(theta)
        p_d = dphi - st_ * dpsi
        q_d = cf * dtheta + sf * ct * dpsi
        r_d = -sf * dtheta + cf * ct * dpsi
        rmx, rmz = g_[RATE_MAX_XY], g_[RATE_MAX_Z]
        p_d = rmx if p_d > rmx else (-rmx if p_d < -rmx else p_d)
        q_d = rmx if q_d > rmx else (-rmx if q_d < -rmx else q_d)
        r_d = rmz if r_d > rmz else (-rmz if r_d < -rmz else r_d)

        # ---- body-rate PID (D on filtered measurement)
        if first:
            s_[_ST_PREV_RATE + 0] = pr
            s_[_ST_PREV_RATE + 1] = qr
            s_[_ST_PREV_RATE + 2] = rr
            s_[_ST_DRATE + 0] = 0.0
            s_[_ST_DRATE + 1] = 0.0
            s_[_ST_DRATE + 2] = 0.0
        a_d = _lpf_alpha(dt, g_[D_FILTER_TAU])
        s_[_ST_DRATE + 0] += a_d * ((pr - s_[_ST_PREV_RATE + 0]) / dt - s_[_ST_DRATE + 0])
        s_[_ST_DRATE + 1] += a_d * ((qr - s_[_ST_PREV_RATE + 1]) / dt - s_[_ST_DRATE + 1])
        s_[_ST_DRATE + 2] += a_d * ((rr - s_[_ST_PREV_RATE + 2]) / dt - s_[_ST_DRATE + 2])
        s_[_ST_PREV_RATE + 0] = pr
        s_[_ST_PREV_RATE + 1] = qr
        s_[_ST_PREV_RATE + 2] = rr
        ep, eq, er = p_d - pr, q_d - qr, r_d - rr
        if s_[_ST_SAT] == 0.0:
            s_[_ST_IRATE + 0] += ep * dt
            s_[_ST_IRATE + 1] += eq * dt
            s_[_ST_IRATE + 2] += er * dt
        clamp_integral(s_, _ST_IRATE, g_[KI_RATE_XY], g_[KI_RATE_Z], g_[RATE_I_MAX])
        alx = g_[KP_RATE_XY] * ep + g_[KI_RATE_XY] * s_[_ST_IRATE + 0] - g_[KD_RATE_XY] * s_[_ST_DRATE + 0]
        aly = g_[KP_RATE_XY] * eq + g_[KI_RATE_XY] * s_[_ST_IRATE + 1] - g_[KD_RATE_XY] * s_[_ST_DRATE + 1]
        alz = g_[KP_RATE_Z] * er + g_[KI_RATE_Z] * s_[_ST_IRATE + 2] - g_[KD_RATE_Z] * s_[_ST_DRATE + 2]
        # tau = J alpha + Omega x J Omega (nominal inertia).
        tx = jx * alx + (jz - jy) * qr * rr
        ty = jy * aly + (jx - jz) * rr * pr
        tz = jz * alz + (jy - jx) * pr * qr

        finish_step(n, thrust, tx, ty, tz, p_, s_, _ST_SAT, _ST_INIT, wrench, omega, saturated)


class PID(KernelController):
    """Cascaded PID controller, batched over ``num_envs`` (see the module docstring).

    ``compute(measured (N, 12), reference (N, 12)) -> omega (N, 4)`` (rad/s). The returned
    array is ``self.omega``, overwritten by the next call; copy it to keep it. After each
    call ``self.wrench`` holds the commanded [T, tau_x, tau_y, tau_z] (before the mixer's
    saturation), ``self.saturated`` the mixer's flag and ``self.attitude_desired`` the
    desired (phi, theta, psi) in rad.
    """

    name = "pid"
    detail = "cascaded PID"
    feedback_gains = ("kp_xy", "ki_xy", "kd_xy", "kp_z", "ki_z", "kd_z", "k_att_xy", "k_att_z", "kp_rate_xy",
                      "ki_rate_xy", "kd_rate_xy", "kp_rate_z", "ki_rate_z")
    filter_constants = ("att_ff_tau", "d_filter_tau", "i_acc_max", "rate_i_max")
    Gains = PIDGains

    state_size = PID_STATE_SIZE
    _kernel = staticmethod(_pid_kernel)
