"""Geometric tracking controller on SE(3) (Lee, Leok & McClamroch, CDC 2010).

T. Lee, M. Leok, N. H. McClamroch, "Geometric tracking control of a quadrotor UAV on
SE(3)", 49th IEEE CDC, 2010, eqs (15)-(16) and the desired-attitude construction of
section III.

**Frame conversion.** The paper is written z-down (``e3`` points down, gravity ``+g e3``,
thrust ``-f R e3``). This project is z-up (``docs/conventions.md``): gravity ``-g e3``,
thrust ``+f R e3``, so ``m x'' = f R e3 - m g e3``. Flipping the sign of ``e3`` in the
paper's laws gives, with ``e_x = x - x_d``, ``e_v = v - v_d``:

    F_d = -kx e_x - kv e_v - ki int(e_x) + m g e3 + m x_d''      (desired force, world)
    f   = F_d . R e3                                            (collective thrust)
    b3d = F_d / |F_d|
    M   = -kR e_R - kW e_W + W x JW - J (W^ R^T R_d W_d - R^T R_d W_d')

    e_R = 1/2 vee(R_d^T R - R^T R_d),   e_W = W - R^T R_d W_d

The moment law and the attitude errors are frame-independent and are used as printed.

Choices and extensions, all documented:

* **Gains** are per unit mass / inertia: the position gains multiply ``m`` and the attitude
  gains multiply the nominal ``J`` (``-J (kR e_R)``, ``-J (kW e_W)``), with separate
  horizontal/vertical and roll-pitch/yaw values; Lee's scalar gains are the special case of
  equal values and an isotropic ``J``. (Lee's own example, a 4.34 kg vehicle with
  ``J ~ 0.082``, uses kx/m = 16, kv/m = 5.6, kR/J ~ 107, kW/J ~ 31.)
* **Integral action** (``ki_xy``, ``ki_z``, default from the tuner; 0 gives the paper's law
  exactly) as in Goodarzi, Lee & Lee, "Geometric nonlinear PID control of a quadrotor UAV on
  SE(3)", ECC 2013. The integral contribution is clamped to ``i_acc_max`` per axis and frozen
  while a limit below or the mixer saturated at the previous step (anti-windup).
* **Tilt / acceleration limit on the desired force direction**: the desired acceleration
  ``F_d/m - g e3`` goes through :func:`baselines.pid.limit_accel` (``|a_z| <= acc_z_max``,
  ``|a_xy| <= acc_xy_max``, ``b3d`` at most ``tilt_max_deg`` from vertical) before ``b3d``
  and ``f`` are formed. The paper has no limit.
* **Thrust floor**: ``f >= thrust_min_ratio m g``. At a large attitude error ``F_d . R e3``
  goes to zero or negative; the prioritised mixer allocates thrust first and has no
  roll/pitch margin at zero thrust, so without the floor the vehicle could not right itself
  (this is what lets it recover from a 90 deg roll).
* **b1d from yaw**: the paper sets ``b2d = b3d x b1d / |.|`` with ``b1d = (cos psi_d,
  sin psi_d, 0)``. Here the heading constraint is applied in Z-Y-X form,
  ``b1 = y_c x b3d / |.|`` with ``y_c = (-sin psi_d, cos psi_d, 0)``, ``b2 = b3d x b1``:
  ``R_d = [b1, b2, b3d]`` then has Z-Y-X yaw exactly ``psi_d`` (the project's Euler
  convention), and differs from the paper's construction only at second order in tilt.
* **W_d, W_d'**: a filtered numerical derivative of ``R_d``:
  ``W_d,raw = vee(1/2 (A - A^T)) / dt`` with ``A = R_d,prev^T R_d`` (the small-angle log
  map, exact to O(dt^2)), low-passed with time constant ``ff_tau``; ``W_d'`` is the
  backward difference of the filtered ``W_d``, low-passed the same way. Both are scaled by
  ``ff`` (0 gives the common simplification ``W_d = W_d' = 0``). The first step after
  reset uses ``W_d = W_d' = 0``.
* **R from the measurement**: the controller sees Z-Y-X Euler angles; ``R = Rz Ry Rx``
  is rebuilt from them (:func:`baselines.pid.euler_to_rotmat`).

Only nominal parameters (``self.params``) are used; the batch is evaluated by one
``@njit`` kernel (loop over envs, scalar arithmetic, no per-env allocation); per-env state
(integrator, previous ``R_d``, filters) lives in ``self._state`` (N, ``SE3_STATE_SIZE`` = 21).

The default gains were produced by the tuner (then ``baselines/tune_baselines.py``, now ``python -m baselines.tuning.pid_se3``) and are stored
in ``baselines/tuned/se3.json``; the dataclass defaults are a copy of that file.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from numba import njit

from .base import Gains, KernelController, validate_gains
from .common import euler_to_rotmat, finish_step, integrate_position_error, limit_accel, vehicle_terms

__all__ = ["SE3", "SE3Gains"]


@dataclass(frozen=True)
class SE3Gains(Gains):
    """Gains of :class:`SE3` (SI units, per unit mass / nominal inertia).

    Every field must be finite; fields listed in ``_nonneg`` may be 0, all others > 0.
    An invalid value raises ``ValueError`` naming the field.
    """

    kx_xy: float = 9.0  # 1/s^2  (kx / m)
    kx_z: float = 6.36  # 1/s^2
    kv_xy: float = 2.72  # 1/s    (kv / m)
    kv_z: float = 4.02  # 1/s
    ki_xy: float = 2.0  # 1/s^3  (integral extension, 0 = paper)
    ki_z: float = 3.73  # 1/s^3
    i_acc_max: float = 4.0  # m/s^2, clamp of the integral contribution per axis
    acc_xy_max: float = 6.0  # m/s^2
    acc_z_max: float = 5.0  # m/s^2 (must be < g)
    tilt_max_deg: float = 30.0  # deg, tilt of b3d from vertical
    thrust_min_ratio: float = 0.2  # floor of f, fraction of m g
    kR_xy: float = 52.3  # 1/s^2  (kR / J), roll and pitch
    kR_z: float = 17.1  # 1/s^2, yaw
    kW_xy: float = 22.9  # 1/s    (kW / J)
    kW_z: float = 9.11  # 1/s
    ff: float = 1.0  # weight of the W_d, W_d' feed-forward (0 = W_d = W_d' = 0)
    ff_tau: float = 0.03  # s, low-pass of the R_d derivative

    _tuned_file = "se3.json"
    _nonneg = ("ki_xy", "ki_z", "ff")
    _below = {"tilt_max_deg": 90.0, "thrust_min_ratio": 1.0}

    def __post_init__(self) -> None:
        validate_gains(self)


_SE3_NAMES = tuple(f.name for f in fields(SE3Gains))
(KX_XY, KX_Z, KV_XY, KV_Z, KI_XY, KI_Z, I_ACC_MAX, ACC_XY_MAX, ACC_Z_MAX, TILT_MAX_DEG,
 THRUST_MIN_RATIO, KR_XY, KR_Z, KW_XY, KW_Z, FF, FF_TAU) = range(len(_SE3_NAMES))
assert _SE3_NAMES[FF_TAU] == "ff_tau" and _SE3_NAMES[KR_XY] == "kR_xy"

_ST_IPOS = 0  # 0-2 integral of the position error x - x_d (m s)
_ST_PREV_RD = 3  # 3-11 previous R_d, row-major
_ST_WD = 12  # 12-14 filtered W_d
_ST_DWD = 15  # 15-17 filtered W_d'
_ST_INIT = 18  # 1 once the env has run a step since reset
_ST_LIMITED = 19  # 1 if a limit was active at the previous step
_ST_SAT = 20  # 1 if the mixer saturated at the previous step
SE3_STATE_SIZE = 21


@njit(cache=True)
def _se3_kernel(meas, ref, params, gains, st, dt, wrench, omega, saturated, att_des):
    for n in range(meas.shape[0]):
        m_, r_, g_, p_, s_ = meas[n], ref[n], gains[n], params[n], st[n]
        mass, grav, jx, jy, jz = vehicle_terms(p_)
        wx, wy, wz = m_[9], m_[10], m_[11]
        first = s_[_ST_INIT] == 0.0

        # ---- translational errors (paper sign: e = x - x_d)
        ex = m_[0] - r_[0]
        ey = m_[1] - r_[1]
        ez = m_[2] - r_[2]
        evx = m_[3] - r_[3]
        evy = m_[4] - r_[4]
        evz = m_[5] - r_[5]
        freeze = s_[_ST_LIMITED] != 0.0 or s_[_ST_SAT] != 0.0
        ki_xy, ki_z = g_[KI_XY], g_[KI_Z]
        integrate_position_error(s_, _ST_IPOS, ex, ey, ez, dt, freeze, ki_xy, ki_z, g_[I_ACC_MAX])
        # Desired acceleration F_d/m - g e3, then the limits.
        ax = -g_[KX_XY] * ex - g_[KV_XY] * evx - ki_xy * s_[_ST_IPOS + 0] + r_[6]
        ay = -g_[KX_XY] * ey - g_[KV_XY] * evy - ki_xy * s_[_ST_IPOS + 1] + r_[7]
        az = -g_[KX_Z] * ez - g_[KV_Z] * evz - ki_z * s_[_ST_IPOS + 2] + r_[8]
        tan_tilt = math.tan(g_[TILT_MAX_DEG] * (math.pi / 180.0))
        ax, ay, az, limited = limit_accel(ax, ay, az, g_[ACC_XY_MAX], g_[ACC_Z_MAX], tan_tilt, grav)
        s_[_ST_LIMITED] = 1.0 if limited else 0.0
        fx, fy, fz = mass * ax, mass * ay, mass * (az + grav)
        fn = math.sqrt(fx * fx + fy * fy + fz * fz)

        # ---- measured R and the collective thrust f = F_d . R e3
        R = euler_to_rotmat(m_[6], m_[7], m_[8])
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = R
        thrust = fx * r02 + fy * r12 + fz * r22
        tmin = g_[THRUST_MIN_RATIO] * mass * grav
        if thrust < tmin:
            thrust = tmin

        # ---- desired attitude R_d = [b1, b2, b3]
        b3x, b3y, b3z = fx / fn, fy / fn, fz / fn
        psi_d = r_[9]
        ycx, ycy = -math.sin(psi_d), math.cos(psi_d)
        # b1 = y_c x b3 (y_c has zero z component)
        b1x = ycy * b3z
        b1y = -ycx * b3z
        b1z = ycx * b3y - ycy * b3x
        nb1 = math.sqrt(b1x * b1x + b1y * b1y + b1z * b1z)
        b1x /= nb1
        b1y /= nb1
        b1z /= nb1
        # b2 = b3 x b1
        b2x = b3y * b1z - b3z * b1y
        b2y = b3z * b1x - b3x * b1z
        b2z = b3x * b1y - b3y * b1x
        # Row-major R_d: columns b1, b2, b3.
        d00, d01, d02 = b1x, b2x, b3x
        d10, d11, d12 = b1y, b2y, b3y
        d20, d21, d22 = b1z, b2z, b3z
        # Desired Euler angles (Z-Y-X) for logging.
        sth = -d20
        sth = 1.0 if sth > 1.0 else (-1.0 if sth < -1.0 else sth)
        att_des[n, 0] = math.atan2(d21, d22)
        att_des[n, 1] = math.asin(sth)
        att_des[n, 2] = math.atan2(d10, d00)

        # ---- W_d, W_d' from a filtered numerical derivative of R_d
        a_f = dt / (g_[FF_TAU] + dt)
        if first:
            for j in range(6):
                s_[_ST_WD + j] = 0.0
        else:
            q00, q01, q02 = s_[3], s_[4], s_[5]
            q10, q11, q12 = s_[6], s_[7], s_[8]
            q20, q21, q22 = s_[9], s_[10], s_[11]
            # A = Rprev^T R_d; vee(1/2 (A - A^T)) = 1/2 (A21 - A12, A02 - A20, A10 - A01)
            A01 = q00 * d01 + q10 * d11 + q20 * d21
            A02 = q00 * d02 + q10 * d12 + q20 * d22
            A10 = q01 * d00 + q11 * d10 + q21 * d20
            A12 = q01 * d02 + q11 * d12 + q21 * d22
            A20 = q02 * d00 + q12 * d10 + q22 * d20
            A21 = q02 * d01 + q12 * d11 + q22 * d21
            rwx = 0.5 * (A21 - A12) / dt
            rwy = 0.5 * (A02 - A20) / dt
            rwz = 0.5 * (A10 - A01) / dt
            owx, owy, owz = s_[_ST_WD + 0], s_[_ST_WD + 1], s_[_ST_WD + 2]
            nwx = owx + a_f * (rwx - owx)
            nwy = owy + a_f * (rwy - owy)
            nwz = owz + a_f * (rwz - owz)
            s_[_ST_WD + 0] = nwx
            s_[_ST_WD + 1] = nwy
            s_[_ST_WD + 2] = nwz
            s_[_ST_DWD + 0] += a_f * ((nwx - owx) / dt - s_[_ST_DWD + 0])
            s_[_ST_DWD + 1] += a_f * ((nwy - owy) / dt - s_[_ST_DWD + 1])
            s_[_ST_DWD + 2] += a_f * ((nwz - owz) / dt - s_[_ST_DWD + 2])
        s_[3], s_[4], s_[5] = d00, d01, d02
        s_[6], s_[7], s_[8] = d10, d11, d12
        s_[9], s_[10], s_[11] = d20, d21, d22
        ff = g_[FF]
        wdx, wdy, wdz = ff * s_[_ST_WD + 0], ff * s_[_ST_WD + 1], ff * s_[_ST_WD + 2]
        dwx, dwy, dwz = ff * s_[_ST_DWD + 0], ff * s_[_ST_DWD + 1], ff * s_[_ST_DWD + 2]

        # ---- attitude errors
        # E = R_d^T R
        e00 = d00 * r00 + d10 * r10 + d20 * r20
        e01 = d00 * r01 + d10 * r11 + d20 * r21
        e02 = d00 * r02 + d10 * r12 + d20 * r22
        e10 = d01 * r00 + d11 * r10 + d21 * r20
        e12 = d01 * r02 + d11 * r12 + d21 * r22
        e20 = d02 * r00 + d12 * r10 + d22 * r20
        e21 = d02 * r01 + d12 * r11 + d22 * r21
        # e_R = 1/2 vee(E - E^T)
        eRx = 0.5 * (e21 - e12)
        eRy = 0.5 * (e02 - e20)
        eRz = 0.5 * (e10 - e01)
        # R^T R_d = E^T; W_c = E^T W_d, W_c' = E^T W_d'
        e11 = d01 * r01 + d11 * r11 + d21 * r21
        e22 = d02 * r02 + d12 * r12 + d22 * r22
        wcx = e00 * wdx + e10 * wdy + e20 * wdz
        wcy = e01 * wdx + e11 * wdy + e21 * wdz
        wcz = e02 * wdx + e12 * wdy + e22 * wdz
        dcx = e00 * dwx + e10 * dwy + e20 * dwz
        dcy = e01 * dwx + e11 * dwy + e21 * dwz
        dcz = e02 * dwx + e12 * dwy + e22 * dwz
        eWx, eWy, eWz = wx - wcx, wy - wcy, wz - wcz

        # ---- moment: -J kR e_R - J kW e_W + W x JW - J (W x W_c - W_c')
        hx, hy, hz = jx * wx, jy * wy, jz * wz
        cx = wy * hz - wz * hy
        cy = wz * hx - wx * hz
        cz = wx * hy - wy * hx
        # W^ W_c = W x W_c
        kx_ = wy * wcz - wz * wcy
        ky_ = wz * wcx - wx * wcz
        kz_ = wx * wcy - wy * wcx
        tx = -jx * g_[KR_XY] * eRx - jx * g_[KW_XY] * eWx + cx - jx * (kx_ - dcx)
        ty = -jy * g_[KR_XY] * eRy - jy * g_[KW_XY] * eWy + cy - jy * (ky_ - dcy)
        tz = -jz * g_[KR_Z] * eRz - jz * g_[KW_Z] * eWz + cz - jz * (kz_ - dcz)

        finish_step(n, thrust, tx, ty, tz, p_, s_, _ST_SAT, _ST_INIT, wrench, omega, saturated)


class SE3(KernelController):
    """Lee-Leok-McClamroch geometric controller, batched over ``num_envs``.

    ``compute(measured (N, 12), reference (N, 12)) -> omega (N, 4)`` (rad/s). The returned
    array is ``self.omega``, overwritten by the next call; copy it to keep it. After each
    call ``self.wrench`` holds [f, M_x, M_y, M_z] as commanded (before the mixer's
    saturation), ``self.saturated`` the mixer's flag and ``self.attitude_desired`` the
    Z-Y-X Euler angles of ``R_d`` (rad).
    """

    name = "se3"
    detail = "geometric SE(3) tracking controller"
    feedback_gains = ("kx_xy", "kx_z", "kv_xy", "kv_z", "ki_xy", "ki_z", "kR_xy", "kR_z", "kW_xy", "kW_z")
    filter_constants = ("ff_tau", "i_acc_max")
    Gains = SE3Gains

    state_size = SE3_STATE_SIZE
    _kernel = staticmethod(_se3_kernel)
