"""Rigid-body quadrotor dynamics: the one copy of the equations of motion.

Everything is a pure function of arrays, batched over vehicles (leading axis N) and
compiled with numba. The single env is a batch of one; the vector env is a batch of N;
the controllers' tests and the benchmark call the same functions. Frames and layouts are
in ``docs/conventions.md``.

Equations (paper section II, written z-up, see the conventions for why):

* rotor thrust ``T_i = b w_i^2`` (eq 1), total ``T`` (eq 2), torques from the vehicle's
  rotor geometry (``quad_gym.vehicle``: eqs (3)-(5) for the plus layout, the same code for
  X and any four-rotor layout);
* translation, eq (7) in z-up form plus airframe drag on the air-relative velocity::

      m v' = R(q) [0, 0, T] - m g e_z - (c_lin + c_quad |v - w|) (v - w)

* attitude kinematics as a unit quaternion, ``q' = 0.5 q (x) (0, Omega)``, renormalised
  after every substep (replaces eq 9, which is singular at 90 deg pitch);
* Euler's equations, eq (13): ``Omega' = J^-1 (tau - Omega x J Omega)``;
* motors: first-order lag ``w_i' = (w_cmd,i - w_i) / tau_m``, solved exactly
  (``w(s) = w_cmd + (w_0 - w_cmd) exp(-s / tau_m)``) inside each RK4 stage, so any
  ``tau_m >= 0`` is stable at any physics step (``tau_m = 0``: ideal motors). Rotor
  commands are saturated to ``[omega_min, omega_max]``: that is the physical limit of
  the motor, not a clip of the user's action. Rotor gyroscopic and blade-flapping
  effects are neglected, as in the paper.

Optional rotor extras (off unless the vehicle sets them; see ``quad_gym.vehicle.Vehicle``):

* per-rotor scales ``s_i``: ``T_i = b s_i w_i^2`` and reaction torque ``k s_i w_i^2``;
* centre-of-mass offset ``c``: thrust moments ``sum_i (r_i - c) x (0, 0, T_i)``, i.e.
  ``tau_x -= c_y T``, ``tau_y += c_x T`` (``c_z`` has no moment arm for thrusts along body z);
* rotor-acceleration limit ``a``: ``w' = clip((w_cmd - w) / tau_m, -a, a)``, solved exactly
  like the lag: a ramp ``w_0 +- a s`` until ``|w_cmd - w| = tau_m a`` (at
  ``s_1 = |w_cmd - w_0| / a - tau_m``), then ``w_cmd -+ tau_m a exp(-(s - s_1) / tau_m)``.

They run in the same compiled variant as the optional aerodynamics (the block-level
``aero`` flag), so the default path's arithmetic is the code that never had either.

Optional aerodynamics (off unless the vehicle's coefficients are non-zero): ground effect,
rotor drag, blade flapping and rotational damping, added to the forces and torques above; the
models are in :mod:`quad_gym.aero`, their sources in :mod:`quad_gym.vehicle`.

Integration: classic fixed-step RK4, ``substeps`` steps of ``dt`` per call, with the
wind and rotor command held over the call (zero-order hold at the control rate).

Ground: the plane ``z = 0``. A vehicle that would go below it is put back on it with
its downward velocity removed and the ``contact`` flag set; the env decides whether
contact is a crash (it is, once the vehicle has been airborne).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ._jit import inlined
from .aero import _aero_terms
from .envs.layout import STATE_POS, STATE_QUAT, STATE_RATES, STATE_ROTORS, STATE_SIZE, STATE_VEL
from .vehicle import (NUM_PARAMS, P_ARM, P_B, P_COM, P_DRAG_LIN, P_DRAG_MODEL, P_DRAG_QUAD, P_FLAPPING, P_G, P_GE_BODY,
                      P_GE_MODEL, P_GROUND_EFFECT, P_JX, P_JY, P_JZ, P_K, P_MASS, P_MOTOR_ACCEL_MAX, P_MOTOR_TAU,
                      P_MOTOR_TAU_DOWN, P_OMEGA_MAX, P_OMEGA_MIN, P_ROT_DAMPING, P_ROTOR_B_SCALE, P_ROTOR_DRAG_XY,
                      P_ROTOR_DRAG_Z, P_ROTOR_RADIUS, P_ROTOR_X, P_ROTOR_Y, P_SPIN)

__all__ = [
    "S",
    "STATE_SIZE",
    "simulate",
    "quat_to_euler",
    "euler_to_quat",
    "quat_to_rotmat",
    "states_to_measured",
    "make_state",
    "derivative",
]

#: The physics helpers: inlined, with numpy's error model stated (a zero divisor, impossible for a
#: valid vehicle and a unit quaternion, gives inf or NaN rather than raising), as the block
#: kernels have it, whichever kernel compiles them first (see :mod:`quad_gym._jit`).
_inlined = inlined(error_model="numpy")


class S:
    """Column slices of the state array, for Python code (layout: ``quad_gym.envs.layout``)."""

    POS = STATE_POS
    VEL = STATE_VEL
    QUAT = STATE_QUAT
    RATES = STATE_RATES
    ROTORS = STATE_ROTORS


def _cases(make):
    """``{False: make(False), True: make(True)}``: a helper built for both values of its flag (with or
    without the optional physics), each a compile-time constant of its copy, so that numba compiles
    only the code of the case a kernel flies (``TABLE[flag]`` picks it, in Python)."""
    return {flag: make(flag) for flag in (False, True)}


@_cases
def _RB_DERIVATIVE(aero):
    @_inlined
    def _rb_derivative(z, vx, vy, vz, qw, qx, qy, qz, pr, qr, rr, f, w, wind, v, va, vr):
        """Time derivative of the 13 rigid-body states (a tuple) for rotor forces ``f``.

        Scalar in, tuple out, so that the same code serves one vehicle (:func:`_advance_one`)
        and a SIMD block of vehicles (:func:`advance_block`). ``z``: height (ground effect
        only); ``f``: (sum s_i w_i^2, tau_x, tau_y, tau_z, sum w) from :func:`_rotor_forces`; ``w``:
        the four rotor speeds behind ``f`` (per-rotor aerodynamics only); ``wind``: (3,) tuple;
        ``v``: the vehicle tuple of :func:`_vehicle`; ``va``: the aerodynamics tuple of
        :func:`_aero`; ``vr``: the rotor-extras tuple of :func:`_rotor_extras`. ``aero`` (this copy's
        flag, :func:`_cases`): False leaves out the optional physics, so the compiled code without
        it is the code that never had it.
        """
        m, b, c_lin, c_quad, g, jx, jy, jz = v[0], v[1], v[2], v[3], v[4], v[5], v[6], v[7]
        thrust = b * f[0]
        tx, ty, tz = f[1], f[2], f[3]
        # Third column of R(q): body z axis in the world.
        r13 = 2.0 * (qx * qz + qw * qy)
        r23 = 2.0 * (qy * qz - qw * qx)
        r33 = 1.0 - 2.0 * (qx * qx + qy * qy)
        vrx = vx - wind[0]
        vry = vy - wind[1]
        vrz = vz - wind[2]
        vrel = math.sqrt(vrx * vrx + vry * vry + vrz * vrz)
        cd = c_lin + c_quad * vrel
        fx = -cd * vrx
        fy = -cd * vry
        fz = -cd * vrz
        if aero:
            thrust, tx, ty, tz, dfx, dfy, dfz = _aero_terms(z, vrx, vry, vrz, qw, qx, qy, qz, r13, r23, r33, pr, qr, rr,
                                                            thrust, tx, ty, tz, f, w, v, va, vr)
            fx += dfx
            fy += dfy
            fz += dfz
        return (
            vx,
            vy,
            vz,
            (r13 * thrust + fx) / m,
            (r23 * thrust + fy) / m,
            (r33 * thrust + fz) / m - g,
            0.5 * (-qx * pr - qy * qr - qz * rr),
            0.5 * (qw * pr + qy * rr - qz * qr),
            0.5 * (qw * qr + qz * pr - qx * rr),
            0.5 * (qw * rr + qx * qr - qy * pr),
            (tx - (jz - jy) * qr * rr) / jx,
            (ty - (jx - jz) * rr * pr) / jy,
            (tz - (jy - jx) * pr * qr) / jz,
        )
    return _rb_derivative


@_cases
def _STAGE(aero):
    _rb_derivative = _RB_DERIVATIVE[aero]
    @_inlined
    def _stage(x, k, s, f, w, wind, v, va, vr):
        """RK4 stage: the derivative at ``x + s k`` (rigid-body part; x, y do not enter)."""
        return _rb_derivative(x[2] + s * k[2], x[3] + s * k[3], x[4] + s * k[4], x[5] + s * k[5], x[6] + s * k[6],
                              x[7] + s * k[7], x[8] + s * k[8], x[9] + s * k[9], x[10] + s * k[10], x[11] + s * k[11],
                              x[12] + s * k[12], f, w, wind, v, va, vr)
    return _stage


@_inlined
def _motor_decay(s, tau_m):
    """exp(-s / tau_m): what is left of the motor lag's initial error s into the step."""
    return math.exp(-s / tau_m) if tau_m > 0.0 else 0.0


@_inlined
def _lag_speeds(w0, wc, e):
    """Rotor speeds ``wc + (w0 - wc) e_i`` of the exact motor lag (``e``: the 4-tuple of
    per-rotor decays from :func:`_motor_decay`)."""
    return (wc[0] + (w0[0] - wc[0]) * e[0], wc[1] + (w0[1] - wc[1]) * e[1], wc[2] + (w0[2] - wc[2]) * e[2],
            wc[3] + (w0[3] - wc[3]) * e[3])


@njit(cache=True)
def _limited_speed(w0, wc, e, s, up, vr):
    """One rotor's speed ``s`` into the substep under the lag with ``|w'| <= a`` (exact).
    A plain function, not inlined by numba: its twelve IR inlines per substep tripled the
    block kernel's compile time; the call costs only the optional path.

    ``e``: the lag's decay at ``s``; ``up``: the rotor spins up; ``vr``: the rotor-extras tuple
    (:func:`_rotor_extras`). The ramp lasts ``s1 = |wc - w0| / a - tau``; with ``s1 <= 0``
    (no limit: ``1/a`` stored as 0, or a step the lag takes below the limit) it is the lag
    itself, bit for bit."""
    lag = wc + (w0 - wc) * e
    tau, inv_tau = (vr[8], vr[9]) if up else (vr[10], vr[11])
    d = wc - w0
    s1 = abs(d) * vr[7] - tau
    rate = vr[6] if d >= 0.0 else -vr[6]
    ramp = w0 + rate * s
    # min(): the tail is also computed (not used) on the ramp, where its exponent is > 0.
    tail = wc - rate * tau * math.exp(min(s1 - s, 0.0) * inv_tau)
    return lag if s1 <= 0.0 else (ramp if s <= s1 else tail)


@_inlined
def _limited_speeds(w0, wc, e, s, up, vr):
    """:func:`_limited_speed` for the four rotors (``up``: 4-tuple of directions)."""
    return (_limited_speed(w0[0], wc[0], e[0], s, up[0], vr), _limited_speed(w0[1], wc[1], e[1], s, up[1], vr),
            _limited_speed(w0[2], wc[2], e[2], s, up[2], vr), _limited_speed(w0[3], wc[3], e[3], s, up[3], vr))


@_cases
def _ROTOR_FORCES(extras):
    @_inlined
    def _rotor_forces(w, v, vr):
        """(sum s_i w_i^2, tau_x, tau_y, tau_z, sum w) for rotor speeds ``w`` (4-tuple).

        The torques use the vehicle's normalised geometry (rotor y, -x and spin per rotor), so
        any four-rotor layout is this one code; for the plus layout the coefficients are 0 and
        +-1 and the sums are bit for bit the paper's ``d b (w4^2 - w2^2)`` etc. ``extras``
        (this copy's flag, :func:`_cases`) adds the rotor scales ``s_i`` and the
        centre-of-mass offset of ``vr`` (:func:`_rotor_extras`); without it ``s_i = 1``."""
        w1, w2, w3, w4 = w
        a1, a2, a3, a4 = w1 * w1, w2 * w2, w3 * w3, w4 * w4
        if extras:
            a1, a2, a3, a4 = a1 * vr[0], a2 * vr[1], a3 * vr[2], a4 * vr[3]
        db, k = v[8], v[9]
        tx = db * (((v[10] * a1 + v[11] * a2) + v[12] * a3) + v[13] * a4)
        ty = db * (((v[14] * a1 + v[15] * a2) + v[16] * a3) + v[17] * a4)
        tz = k * (((v[18] * a1 + v[19] * a2) + v[20] * a3) + v[21] * a4)
        total = a1 + a2 + a3 + a4
        if extras:
            # Thrust moment of the offset: (r_i - c) x T_i e_z = r_i x T_i e_z - (c_y T, -c_x T, 0).
            tx -= vr[4] * total
            ty -= vr[5] * total
        return total, tx, ty, tz, w1 + w2 + w3 + w4
    return _rotor_forces


#: Length of the vehicle tuple of :func:`_vehicle`, the aero tuple of :func:`_aero` and the
#: rotor-extras tuple of :func:`_rotor_extras`.
_VEH = 22
_AER = 19
_ROT = 12


@_inlined
def _vehicle(p):
    """The constants the derivative needs, as a tuple: m, b, c_lin, c_quad, g, Jx, Jy, Jz,
    d b, k, then per rotor y_i (roll arm), -x_i (pitch arm), spin_i (see :func:`_rb_derivative`)."""
    return (p[P_MASS], p[P_B], p[P_DRAG_LIN], p[P_DRAG_QUAD], p[P_G], p[P_JX], p[P_JY], p[P_JZ],
            p[P_ARM] * p[P_B], p[P_K],
            p[P_ROTOR_Y], p[P_ROTOR_Y + 1], p[P_ROTOR_Y + 2], p[P_ROTOR_Y + 3],
            -p[P_ROTOR_X], -p[P_ROTOR_X + 1], -p[P_ROTOR_X + 2], -p[P_ROTOR_X + 3],
            p[P_SPIN], p[P_SPIN + 1], p[P_SPIN + 2], p[P_SPIN + 3])


@_inlined
def _has_aero(p):
    return p[P_GROUND_EFFECT] != 0.0 or p[P_ROTOR_DRAG_XY] != 0.0 or p[P_ROTOR_DRAG_Z] != 0.0 \
        or p[P_ROT_DAMPING] != 0.0 or p[P_FLAPPING] != 0.0


@_inlined
def _aero(p):
    """(rotor radius, ground effect, rotor drag xy, rotor drag z, rotational damping, ground-effect
    model, K_b, rotor-drag model, k_flap, neighbour spacing d, diagonal, rotor x 1-4, rotor y 1-4),
    the rotor hubs in m in the body frame about the centre of mass (spacings as ``Vehicle.rotor_spacings``; zeros,
    not computed, for a vehicle without optional aerodynamics: it never reads them)."""
    if not _has_aero(p):
        z = 0.0
        return (p[P_ROTOR_RADIUS], p[P_GROUND_EFFECT], p[P_ROTOR_DRAG_XY], p[P_ROTOR_DRAG_Z], p[P_ROT_DAMPING],
                p[P_GE_MODEL], p[P_GE_BODY], p[P_DRAG_MODEL], p[P_FLAPPING], z, z, z, z, z, z, z, z, z, z)
    a = p[P_ARM]
    x1, x2, x3, x4 = a * p[P_ROTOR_X], a * p[P_ROTOR_X + 1], a * p[P_ROTOR_X + 2], a * p[P_ROTOR_X + 3]
    y1, y2, y3, y4 = a * p[P_ROTOR_Y], a * p[P_ROTOR_Y + 1], a * p[P_ROTOR_Y + 2], a * p[P_ROTOR_Y + 3]
    d = ((math.hypot(x1 - x2, y1 - y2) + math.hypot(x2 - x3, y2 - y3))
         + (math.hypot(x3 - x4, y3 - y4) + math.hypot(x4 - x1, y4 - y1))) / 4.0
    diag = (math.hypot(x1 - x3, y1 - y3) + math.hypot(x2 - x4, y2 - y4)) / 2.0
    # The hubs about the centre of mass (its offset's x and y; its z, along the thrusts, is left out
    # of these models): where the per-rotor ground effect and rotor drag act.
    cx, cy = p[P_COM], p[P_COM + 1]
    return (p[P_ROTOR_RADIUS], p[P_GROUND_EFFECT], p[P_ROTOR_DRAG_XY], p[P_ROTOR_DRAG_Z], p[P_ROT_DAMPING],
            p[P_GE_MODEL], p[P_GE_BODY], p[P_DRAG_MODEL], p[P_FLAPPING], d, diag, x1 - cx, x2 - cx, x3 - cx, x4 - cx,
            y1 - cy, y2 - cy, y3 - cy, y4 - cy)


@_inlined
def _rotor_extras(p):
    """(s_1..s_4, b c_y, -b c_x, a_max, 1/a_max, tau_up, 1/tau_up, tau_down, 1/tau_down),
    each inverse 0 where its value is 0 (no limit; ideal motors). ``+ 0.0`` and ``0.0 -``
    make a zero offset +0.0, so that subtracting its moment is exact, even of a -0.0."""
    b, a = p[P_B], p[P_MOTOR_ACCEL_MAX]
    tau_u, tau_d = p[P_MOTOR_TAU], p[P_MOTOR_TAU_DOWN]
    return (p[P_ROTOR_B_SCALE], p[P_ROTOR_B_SCALE + 1], p[P_ROTOR_B_SCALE + 2], p[P_ROTOR_B_SCALE + 3],
            b * p[P_COM + 1] + 0.0, 0.0 - b * p[P_COM], a, 1.0 / a if a > 0.0 else 0.0,
            tau_u, 1.0 / tau_u if tau_u > 0.0 else 0.0, tau_d, 1.0 / tau_d if tau_d > 0.0 else 0.0)


@_inlined
def _has_rotor_extras(p):
    # Bitwise, not short-circuit: no branches in the block loader's loop (every default
    # vehicle evaluates all seven anyway).
    return (p[P_ROTOR_B_SCALE] != 1.0) | (p[P_ROTOR_B_SCALE + 1] != 1.0) | (p[P_ROTOR_B_SCALE + 2] != 1.0) \
        | (p[P_ROTOR_B_SCALE + 3] != 1.0) | (p[P_COM] != 0.0) | (p[P_COM + 1] != 0.0) | (p[P_MOTOR_ACCEL_MAX] != 0.0)


@_inlined
def _has_options(p):
    """Whether vehicle ``p`` needs the compiled variant with the optional physics."""
    return _has_aero(p) or _has_rotor_extras(p)


@_cases
def _MOTOR_STAGES(limited):
    @_inlined
    def _motor_stages(w0, wc, e, vr, h):
        """The rotor speeds (three 4-tuples) at 0, h/2 and h into a substep from ``w0`` (4-tuple)
        under the saturated commands ``wc``: the exact lag, and with ``limited`` (this copy's flag) its
        acceleration limit (``vr``: :func:`_rotor_extras`). ``e``: the motor decays at 0, h/2 and h
        (:func:`_motor_decay`) of spin-up, then the same three of spin-down. Each rotor takes the
        decays of its direction: with the command constant over the substep it approaches it
        without crossing, so the direction at the start holds throughout and the solution stays
        exact. The motors do not depend on the rigid body, so they can run ahead of it."""
        u1, u2, u3, u4 = wc[0] >= w0[0], wc[1] >= w0[1], wc[2] >= w0[2], wc[3] >= w0[3]
        ea = (e[0] if u1 else e[3], e[0] if u2 else e[3], e[0] if u3 else e[3], e[0] if u4 else e[3])
        eb = (e[1] if u1 else e[4], e[1] if u2 else e[4], e[1] if u3 else e[4], e[1] if u4 else e[4])
        ec = (e[2] if u1 else e[5], e[2] if u2 else e[5], e[2] if u3 else e[5], e[2] if u4 else e[5])
        if limited:
            up = (u1, u2, u3, u4)
            return (_limited_speeds(w0, wc, ea, 0.0, up, vr), _limited_speeds(w0, wc, eb, 0.5 * h, up, vr),
                    _limited_speeds(w0, wc, ec, h, up, vr))
        return _lag_speeds(w0, wc, ea), _lag_speeds(w0, wc, eb), _lag_speeds(w0, wc, ec)
    return _motor_stages


@_cases
def _RK4_SUBSTEP(aero):
    _rotor_forces = _ROTOR_FORCES[aero]
    _rb_derivative = _RB_DERIVATIVE[aero]
    _stage = _STAGE[aero]
    @_inlined
    def _rk4_substep(x, wa, wb, wd, wind, v, va, vr, h):
        """One RK4 step of ``h`` s of the 17-state tuple ``x``: returns (new state tuple, contact).

        ``wa``, ``wb``, ``wd``: the rotor speeds at 0, h/2 and h (:func:`_motor_stages`; the
        rotors end the step at ``wd``); ``wind``, ``v``, ``va``: see :func:`_rb_derivative` (this
        copy's ``aero`` also switches on the rotor extras ``vr`` of :func:`_rotor_extras`).
        Straight-line code on scalars (the ground plane as selects), so a loop over vehicles
        vectorises.
        """
        hh = 0.5 * h
        f = _rotor_forces(wa, v, vr)
        k1 = _rb_derivative(x[2], x[3], x[4], x[5], x[6], x[7], x[8], x[9], x[10], x[11], x[12], f, wa, wind, v, va,
                            vr)
        f = _rotor_forces(wb, v, vr)
        k2 = _stage(x, k1, hh, f, wb, wind, v, va, vr)
        k3 = _stage(x, k2, hh, f, wb, wind, v, va, vr)
        f = _rotor_forces(wd, v, vr)
        k4 = _stage(x, k3, h, f, wd, wind, v, va, vr)
        h6 = h / 6.0
        y0 = x[0] + h6 * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0])
        y1 = x[1] + h6 * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1])
        y2 = x[2] + h6 * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2])
        y3 = x[3] + h6 * (k1[3] + 2.0 * k2[3] + 2.0 * k3[3] + k4[3])
        y4 = x[4] + h6 * (k1[4] + 2.0 * k2[4] + 2.0 * k3[4] + k4[4])
        y5 = x[5] + h6 * (k1[5] + 2.0 * k2[5] + 2.0 * k3[5] + k4[5])
        y6 = x[6] + h6 * (k1[6] + 2.0 * k2[6] + 2.0 * k3[6] + k4[6])
        y7 = x[7] + h6 * (k1[7] + 2.0 * k2[7] + 2.0 * k3[7] + k4[7])
        y8 = x[8] + h6 * (k1[8] + 2.0 * k2[8] + 2.0 * k3[8] + k4[8])
        y9 = x[9] + h6 * (k1[9] + 2.0 * k2[9] + 2.0 * k3[9] + k4[9])
        y10 = x[10] + h6 * (k1[10] + 2.0 * k2[10] + 2.0 * k3[10] + k4[10])
        y11 = x[11] + h6 * (k1[11] + 2.0 * k2[11] + 2.0 * k3[11] + k4[11])
        y12 = x[12] + h6 * (k1[12] + 2.0 * k2[12] + 2.0 * k3[12] + k4[12])
        # Motors: exact solution of the first-order lag (and the acceleration limit).
        m1, m2, m3, m4 = wd
        # Keep the quaternion on the unit sphere.
        n = math.sqrt(y6 * y6 + y7 * y7 + y8 * y8 + y9 * y9)
        y6 /= n
        y7 /= n
        y8 /= n
        y9 /= n
        # Ground plane: no penetration, downward and sliding motion stopped.
        contact = y2 < 0.0
        stop = contact & (y5 < 0.0)
        y2 = 0.0 if contact else y2
        y3 = 0.0 if stop else y3
        y4 = 0.0 if stop else y4
        y5 = 0.0 if stop else y5
        y10 = 0.0 if stop else y10
        y11 = 0.0 if stop else y11
        y12 = 0.0 if stop else y12
        return (y0, y1, y2, y3, y4, y5, y6, y7, y8, y9, y10, y11, y12, m1, m2, m3, m4), contact
    return _rk4_substep


# The two cases by name, for the kernels (numba resolves globals, not dictionary lookups).
_motor_stages_plain, _motor_stages_options = _MOTOR_STAGES[False], _MOTOR_STAGES[True]
_rk4_substep_plain, _rk4_substep_options = _RK4_SUBSTEP[False], _RK4_SUBSTEP[True]
_rotor_forces_plain, _rotor_forces_options = _ROTOR_FORCES[False], _ROTOR_FORCES[True]
_rb_derivative_plain, _rb_derivative_options = _RB_DERIVATIVE[False], _RB_DERIVATIVE[True]


@_inlined
def _advance_one(x, wcmd, wind, p, dt, substeps, work):
    """Advance one vehicle's 17-state ``x`` in place; returns True on ground contact.

    ``work`` is unused (kept for the callers' signature)."""
    lo, hi = p[P_OMEGA_MIN], p[P_OMEGA_MAX]
    c0, c1, c2, c3 = wcmd[0], wcmd[1], wcmd[2], wcmd[3]
    wc = (lo if c0 < lo else (hi if c0 > hi else c0), lo if c1 < lo else (hi if c1 > hi else c1),
          lo if c2 < lo else (hi if c2 > hi else c2), lo if c3 < lo else (hi if c3 > hi else c3))
    tau_m, tau_d = p[P_MOTOR_TAU], p[P_MOTOR_TAU_DOWN]
    e = (_motor_decay(0.0, tau_m), _motor_decay(0.5 * dt, tau_m), _motor_decay(dt, tau_m),
         _motor_decay(0.0, tau_d), _motor_decay(0.5 * dt, tau_d), _motor_decay(dt, tau_d))
    w = (wind[0], wind[1], wind[2])
    v = _vehicle(p)
    va = _aero(p)
    vr = _rotor_extras(p)
    s = (x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7], x[8], x[9], x[10], x[11], x[12], x[13], x[14], x[15], x[16])
    contact = False
    if _has_options(p):
        for _ in range(substeps):
            wa, wb, wd = _motor_stages_options((s[13], s[14], s[15], s[16]), wc, e, vr, dt)
            s, c = _rk4_substep_options(s, wa, wb, wd, w, v, va, vr, dt)
            contact |= c
    else:
        for _ in range(substeps):
            wa, wb, wd = _motor_stages_plain((s[13], s[14], s[15], s[16]), wc, e, vr, dt)
            s, c = _rk4_substep_plain(s, wa, wb, wd, w, v, va, vr, dt)
            contact |= c
    for j in range(STATE_SIZE):
        x[j] = s[j]
    return contact


@njit(cache=True)
def simulate(state, omega_cmd, wind, params, dt, substeps, contact):
    """Advance every vehicle of the batch by ``substeps`` RK4 steps of ``dt`` seconds.

    state (N, 17) is updated in place; omega_cmd (N, 4) rotor-speed commands in rad/s
    (saturated to each vehicle's range); wind (N, 3) air velocity in the world frame;
    params (N, NUM_PARAMS); contact (N,) bool output, True where the vehicle touched the ground.
    """
    work = np.empty((6, 17))
    for n in range(state.shape[0]):
        contact[n] = _advance_one(state[n], omega_cmd[n], wind[n], params[n], dt, substeps, work)


@njit(cache=True)
def _derivative_kernel(x, omega, wind, p, out):
    v = _vehicle(p)
    opt = _has_options(p)
    w = (omega[0], omega[1], omega[2], omega[3])
    vr = _rotor_extras(p)
    wd = (wind[0], wind[1], wind[2])
    if opt:
        f = _rotor_forces_options(w, v, vr)
        d = _rb_derivative_options(x[2], x[3], x[4], x[5], x[6], x[7], x[8], x[9], x[10], x[11], x[12], f, w, wd, v,
                                   _aero(p), vr)
    else:
        f = _rotor_forces_plain(w, v, vr)
        d = _rb_derivative_plain(x[2], x[3], x[4], x[5], x[6], x[7], x[8], x[9], x[10], x[11], x[12], f, w, wd, v,
                                 _aero(p), vr)
    for j in range(13):
        out[j] = d[j]


def derivative(state, omega, wind, vehicle_params) -> np.ndarray:
    """d/dt of the 13 rigid-body states of one vehicle at rotor speeds ``omega`` (4,) and
    air velocity ``wind`` (3,): the exact right-hand side the integrator uses (for tests
    and model-based tools)."""
    out = np.empty(13)
    _derivative_kernel(np.asarray(state, dtype=np.float64), np.asarray(omega, dtype=np.float64),
                       np.asarray(wind, dtype=np.float64), np.asarray(vehicle_params, dtype=np.float64), out)
    return out


# --- attitude helpers -------------------------------------------------------------


@_inlined
def quat_to_euler(qw, qx, qy, qz):
    """Z-Y-X Euler angles (phi, theta, psi) of a unit quaternion; finite everywhere."""
    phi = math.atan2(2.0 * (qw * qx + qy * qz), 1.0 - 2.0 * (qx * qx + qy * qy))
    s = 2.0 * (qw * qy - qz * qx)
    s = 1.0 if s > 1.0 else (-1.0 if s < -1.0 else s)
    theta = math.asin(s)
    psi = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
    return phi, theta, psi


# numba's IR inlining, not @inlined: the EKF's attitude update (quad_gym.estimator) computes
# different last bits of the estimate through an LLVM-inlined copy (its sines and cosines),
# which would move the estimator scenarios' bench rows.
@njit(cache=True, inline="always")
def euler_to_quat(phi, theta, psi):
    """Unit quaternion (w, x, y, z) of Z-Y-X Euler angles."""
    cr, sr = math.cos(0.5 * phi), math.sin(0.5 * phi)
    cp, sp = math.cos(0.5 * theta), math.sin(0.5 * theta)
    cy, sy = math.cos(0.5 * psi), math.sin(0.5 * psi)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def quat_to_rotmat(q) -> np.ndarray:
    """Rotation matrix (body to world) of quaternion(s) ``q`` (..., 4)."""
    q = np.asarray(q, dtype=np.float64)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    r = np.empty(q.shape[:-1] + (3, 3))
    r[..., 0, 0] = 1 - 2 * (y * y + z * z)
    r[..., 0, 1] = 2 * (x * y - w * z)
    r[..., 0, 2] = 2 * (x * z + w * y)
    r[..., 1, 0] = 2 * (x * y + w * z)
    r[..., 1, 1] = 1 - 2 * (x * x + z * z)
    r[..., 1, 2] = 2 * (y * z - w * x)
    r[..., 2, 0] = 2 * (x * z - w * y)
    r[..., 2, 1] = 2 * (y * z + w * x)
    r[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return r


@njit(cache=True)
def states_to_measured(state, out):
    """Controller view (N, 12): position, velocity, Euler angles, body rates."""
    for n in range(state.shape[0]):
        x = state[n]
        for j in range(6):
            out[n, j] = x[j]
        phi, theta, psi = quat_to_euler(x[6], x[7], x[8], x[9])
        out[n, 6] = phi
        out[n, 7] = theta
        out[n, 8] = psi
        out[n, 9] = x[10]
        out[n, 10] = x[11]
        out[n, 11] = x[12]


def make_state(position=(0.0, 0.0, 0.0), velocity=(0.0, 0.0, 0.0), euler=(0.0, 0.0, 0.0),
               rates=(0.0, 0.0, 0.0), rotors=(0.0, 0.0, 0.0, 0.0)) -> np.ndarray:
    """One 17-element state vector from physical quantities (Euler angles in rad)."""
    x = np.zeros(STATE_SIZE)
    x[S.POS] = position
    x[S.VEL] = velocity
    x[S.QUAT] = euler_to_quat(*[float(a) for a in euler])
    x[S.RATES] = rates
    x[S.ROTORS] = rotors
    return x


assert NUM_PARAMS == 71
