"""Inverse mixer: thrust and body torques to rotor speeds, with prioritised saturation.

Inverting eq (6) of the paper, ``w^2 = W^-1 [T, tau_x, tau_y, tau_z]``, and clipping each
rotor on its own is the weak link of a quadrotor controller (see shared NOTES): at an
aggressive tilt a yaw request saturates the rotors into [max, min, max, min], which
leaves no roll/pitch authority, and the vehicle is lost. This mixer allocates in order
of importance, as flight stacks do:

1. **thrust** (collective), clipped to what four rotors can give;
2. **roll and pitch** torques, scaled down *together* (the torque direction is kept)
   until every rotor stays inside ``[omega_min^2, omega_max^2]``;
3. **yaw** torque, clipped to the margin the first two left.

The allocation comes from the vehicle's rotor geometry (:func:`quad_gym.vehicle.allocation`,
the exact inverse of the normalised mixer, stored in the parameter row): squared rotor
speeds ``w^2 = t T/(4b) + cx tau_x/(2 d b) + cy tau_y/(2 d b) + cz tau_z/(4k)``. Every
stage bounds each rotor separately, so one code serves the plus layout (where it is bit
for bit the paper's inverse: roll on rotors 2 and 4, pitch on 1 and 3, yaw on the
difference of the pairs), the X layout and any four-rotor geometry.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ._jit import inlined
from .vehicle import P_ALLOC_T, P_ALLOC_X, P_ALLOC_Y, P_ALLOC_Z, P_ARM, P_B, P_K, P_OMEGA_MAX, P_OMEGA_MIN

__all__ = ["mix", "mix_one"]


@inlined
def _room(base, offset, lo, hi, s):
    """Largest ``s' <= s`` with ``lo <= base + s' offset <= hi`` (``base`` inside the range)."""
    if offset > 0.0:
        r = (hi - base) / offset
    elif offset < 0.0:
        r = (lo - base) / offset
    else:
        return s
    return r if r < s else s


@njit(cache=True)
def mix_one(thrust, tx, ty, tz, p, out):
    """Rotor speeds (rad/s) into ``out[0:4]`` for one vehicle with parameters ``p``.

    Returns the saturation flag: True when any of the three stages had to cut.
    """
    b, d, k = p[P_B], p[P_ARM], p[P_K]
    lo = p[P_OMEGA_MIN] ** 2
    hi = p[P_OMEGA_MAX] ** 2
    t1, t2, t3, t4 = p[P_ALLOC_T], p[P_ALLOC_T + 1], p[P_ALLOC_T + 2], p[P_ALLOC_T + 3]
    saturated = False
    # 1. Thrust: the largest collective inside every rotor's range.
    base = thrust / (4.0 * b)
    b_lo = max(max(lo / t1, lo / t2), max(lo / t3, lo / t4))
    b_hi = min(min(hi / t1, hi / t2), min(hi / t3, hi / t4))
    if base < b_lo:
        base, saturated = b_lo, True
    elif base > b_hi:
        base, saturated = b_hi, True
    c1, c2, c3, c4 = base * t1, base * t2, base * t3, base * t4
    # 2. Roll and pitch as squared-speed offsets, scaled together into what is left.
    dx = tx / (2.0 * d * b)
    dy = ty / (2.0 * d * b)
    o1 = dx * p[P_ALLOC_X] + dy * p[P_ALLOC_Y]
    o2 = dx * p[P_ALLOC_X + 1] + dy * p[P_ALLOC_Y + 1]
    o3 = dx * p[P_ALLOC_X + 2] + dy * p[P_ALLOC_Y + 2]
    o4 = dx * p[P_ALLOC_X + 3] + dy * p[P_ALLOC_Y + 3]
    s = _room(c4, o4, lo, hi, _room(c3, o3, lo, hi, _room(c2, o2, lo, hi, _room(c1, o1, lo, hi, 1.0))))
    if s < 1.0:
        s = s if s > 0.0 else 0.0
        dx *= s
        dy *= s
        saturated = True
        o1 = dx * p[P_ALLOC_X] + dy * p[P_ALLOC_Y]
        o2 = dx * p[P_ALLOC_X + 1] + dy * p[P_ALLOC_Y + 1]
        o3 = dx * p[P_ALLOC_X + 2] + dy * p[P_ALLOC_Y + 2]
        o4 = dx * p[P_ALLOC_X + 3] + dy * p[P_ALLOC_Y + 3]
    w1 = c1 + o1
    w2 = c2 + o2
    w3 = c3 + o3
    w4 = c4 + o4
    # 3. Yaw, within what is left: dz in [dz_min, dz_max] keeps every rotor in range.
    dz = tz / (4.0 * k)
    z1, z2, z3, z4 = p[P_ALLOC_Z], p[P_ALLOC_Z + 1], p[P_ALLOC_Z + 2], p[P_ALLOC_Z + 3]
    dz_max = math.inf
    dz_min = -math.inf
    for w, z in ((w1, z1), (w2, z2), (w3, z3), (w4, z4)):
        if z > 0.0:
            dz_max = min(dz_max, (hi - w) / z)
            dz_min = max(dz_min, (lo - w) / z)
        elif z < 0.0:
            dz_max = min(dz_max, (lo - w) / z)
            dz_min = max(dz_min, (hi - w) / z)
    if dz > dz_max:
        dz, saturated = dz_max, True
    elif dz < dz_min:
        dz, saturated = dz_min, True
    out[0] = math.sqrt(max(w1 + dz * z1, 0.0))
    out[1] = math.sqrt(max(w2 + dz * z2, 0.0))
    out[2] = math.sqrt(max(w3 + dz * z3, 0.0))
    out[3] = math.sqrt(max(w4 + dz * z4, 0.0))
    return saturated


@njit(cache=True)
def mix(wrench, params, out, saturated):
    """Batched :func:`mix_one`: wrench (N, 4) = [T, tau_x, tau_y, tau_z] -> out (N, 4)."""
    for n in range(wrench.shape[0]):
        saturated[n] = mix_one(wrench[n, 0], wrench[n, 1], wrench[n, 2], wrench[n, 3], params[n], out[n])


def mix_numpy(wrench, params) -> np.ndarray:
    """Convenience wrapper allocating the outputs (not for hot loops)."""
    wrench = np.atleast_2d(np.asarray(wrench, dtype=np.float64))
    params = np.broadcast_to(np.atleast_2d(params), (wrench.shape[0], params.shape[-1]))
    out = np.empty((wrench.shape[0], 4))
    sat = np.empty(wrench.shape[0], dtype=np.bool_)
    mix(wrench, np.ascontiguousarray(params), out, sat)
    return out
