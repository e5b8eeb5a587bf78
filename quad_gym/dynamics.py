"""Rigid-body quadrotor dynamics: the one copy of the equations of motion.

Everything is a pure function of arrays, batched over vehicles (leading axis N) and
compiled with numba. The single env is a batch of one; the vector env is a batch of N;
the controllers' tests and the benchmark call the same functions. Frames and layouts are
in ``docs/conventions.md``.

Equations (paper section II, written z-up, see the conventions for why):

* rotor thrust ``T_i = b w_i^2`` (eq 1), total ``T`` (eq 2), torques eqs (3)-(5);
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

from .vehicle import NUM_PARAMS, P_ARM, P_B, P_DRAG_LIN, P_DRAG_QUAD, P_G, P_JX, P_JY, P_JZ, P_K, P_MASS, P_MOTOR_TAU, P_OMEGA_MAX, P_OMEGA_MIN

__all__ = [
    "S",
    "STATE_SIZE",
    "simulate",
    "quat_to_euler",
    "euler_to_quat",
    "quat_to_rotmat",
    "states_to_measured",
    "make_state",
]


class S:
    """Column indices of the state array (see docs/conventions.md)."""

    POS = slice(0, 3)
    VEL = slice(3, 6)
    QUAT = slice(6, 10)
    RATES = slice(10, 13)
    ROTORS = slice(13, 17)


STATE_SIZE = 17
_RB = 13  # size of the rigid-body part integrated by RK4 (pos, vel, quat, rates)


@njit(cache=True, inline="always")
def _rb_derivative(x, w2sum, tx, ty, tz, wind, p, dx):
    """Time derivative of the 13 rigid-body states for given rotor forces."""
    m = p[P_MASS]
    qw, qx, qy, qz = x[6], x[7], x[8], x[9]
    pr, qr, rr = x[10], x[11], x[12]
    thrust = p[P_B] * w2sum
    # Third column of R(q): body z axis in the world.
    r13 = 2.0 * (qx * qz + qw * qy)
    r23 = 2.0 * (qy * qz - qw * qx)
    r33 = 1.0 - 2.0 * (qx * qx + qy * qy)
    vrx = x[3] - wind[0]
    vry = x[4] - wind[1]
    vrz = x[5] - wind[2]
    vrel = math.sqrt(vrx * vrx + vry * vry + vrz * vrz)
    cd = p[P_DRAG_LIN] + p[P_DRAG_QUAD] * vrel
    dx[0] = x[3]
    dx[1] = x[4]
    dx[2] = x[5]
    dx[3] = (r13 * thrust - cd * vrx) / m
    dx[4] = (r23 * thrust - cd * vry) / m
    dx[5] = (r33 * thrust - cd * vrz) / m - p[P_G]
    dx[6] = 0.5 * (-qx * pr - qy * qr - qz * rr)
    dx[7] = 0.5 * (qw * pr + qy * rr - qz * qr)
    dx[8] = 0.5 * (qw * qr + qz * pr - qx * rr)
    dx[9] = 0.5 * (qw * rr + qx * qr - qy * pr)
    jx, jy, jz = p[P_JX], p[P_JY], p[P_JZ]
    dx[10] = (tx - (jz - jy) * qr * rr) / jx
    dx[11] = (ty - (jx - jz) * rr * pr) / jy
    dx[12] = (tz - (jy - jx) * pr * qr) / jz


@njit(cache=True, inline="always")
def _rotor_forces(w0, wc, s, tau_m, p):
    """(sum w^2, tau_x, tau_y, tau_z) at time s into the step (exact motor lag)."""
    if tau_m > 0.0:
        e = math.exp(-s / tau_m)
    else:
        e = 0.0
    w1 = wc[0] + (w0[0] - wc[0]) * e
    w2 = wc[1] + (w0[1] - wc[1]) * e
    w3 = wc[2] + (w0[2] - wc[2]) * e
    w4 = wc[3] + (w0[3] - wc[3]) * e
    a1, a2, a3, a4 = w1 * w1, w2 * w2, w3 * w3, w4 * w4
    db = p[P_ARM] * p[P_B]
    return a1 + a2 + a3 + a4, db * (a4 - a2), db * (a3 - a1), p[P_K] * (a1 - a2 + a3 - a4)


@njit(cache=True)
def _advance_one(x, wcmd, wind, p, dt, substeps, work):
    """Advance one vehicle's 17-state ``x`` in place; returns True on ground contact."""
    k1 = work[0]
    k2 = work[1]
    k3 = work[2]
    k4 = work[3]
    xt = work[4]
    w0 = work[5, :4]
    wc = work[5, 4:8]
    lo, hi = p[P_OMEGA_MIN], p[P_OMEGA_MAX]
    for i in range(4):
        c = wcmd[i]
        wc[i] = lo if c < lo else (hi if c > hi else c)
    tau_m = p[P_MOTOR_TAU]
    contact = False
    h = dt
    for _ in range(substeps):
        for i in range(4):
            w0[i] = x[13 + i]
        f = _rotor_forces(w0, wc, 0.0, tau_m, p)
        _rb_derivative(x, f[0], f[1], f[2], f[3], wind, p, k1)
        f = _rotor_forces(w0, wc, 0.5 * h, tau_m, p)
        for j in range(_RB):
            xt[j] = x[j] + 0.5 * h * k1[j]
        _rb_derivative(xt, f[0], f[1], f[2], f[3], wind, p, k2)
        for j in range(_RB):
            xt[j] = x[j] + 0.5 * h * k2[j]
        _rb_derivative(xt, f[0], f[1], f[2], f[3], wind, p, k3)
        f = _rotor_forces(w0, wc, h, tau_m, p)
        for j in range(_RB):
            xt[j] = x[j] + h * k3[j]
        _rb_derivative(xt, f[0], f[1], f[2], f[3], wind, p, k4)
        for j in range(_RB):
            x[j] += h / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
        # Motors: exact solution of the first-order lag.
        e = math.exp(-h / tau_m) if tau_m > 0.0 else 0.0
        for i in range(4):
            x[13 + i] = wc[i] + (w0[i] - wc[i]) * e
        # Keep the quaternion on the unit sphere.
        n = math.sqrt(x[6] * x[6] + x[7] * x[7] + x[8] * x[8] + x[9] * x[9])
        for j in range(6, 10):
            x[j] /= n
        # Ground plane: no penetration, downward and sliding motion stopped.
        if x[2] < 0.0:
            x[2] = 0.0
            if x[5] < 0.0:
                x[3] = 0.0
                x[4] = 0.0
                x[5] = 0.0
                x[10] = 0.0
                x[11] = 0.0
                x[12] = 0.0
            contact = True
    return contact


@njit(cache=True)
def simulate(state, omega_cmd, wind, params, dt, substeps, contact):
    """Advance every vehicle of the batch by ``substeps`` RK4 steps of ``dt`` seconds.

    state (N, 17) is updated in place; omega_cmd (N, 4) rotor-speed commands in rad/s
    (saturated to each vehicle's range); wind (N, 3) air velocity in the world frame;
    params (N, 13); contact (N,) bool output, True where the vehicle touched the ground.
    """
    work = np.empty((6, 17))
    for n in range(state.shape[0]):
        contact[n] = _advance_one(state[n], omega_cmd[n], wind[n], params[n], dt, substeps, work)


# --- attitude helpers -------------------------------------------------------------


@njit(cache=True, inline="always")
def quat_to_euler(qw, qx, qy, qz):
    """Z-Y-X Euler angles (phi, theta, psi) of a unit quaternion; finite everywhere."""
    phi = math.atan2(2.0 * (qw * qx + qy * qz), 1.0 - 2.0 * (qx * qx + qy * qy))
    s = 2.0 * (qw * qy - qz * qx)
    s = 1.0 if s > 1.0 else (-1.0 if s < -1.0 else s)
    theta = math.asin(s)
    psi = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
    return phi, theta, psi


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


assert NUM_PARAMS == 13
