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

Rotor layout (docs/conventions.md): roll uses rotors 2 and 4, pitch 1 and 3, yaw the
difference between the (1, 3) and (2, 4) pairs.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .vehicle import P_ARM, P_B, P_K, P_OMEGA_MAX, P_OMEGA_MIN

__all__ = ["mix", "mix_one"]


@njit(cache=True)
def mix_one(thrust, tx, ty, tz, p, out):
    """Rotor speeds (rad/s) into ``out[0:4]`` for one vehicle with parameters ``p``.

    Returns the saturation flag: True when any of the three stages had to cut.
    """
    b, d, k = p[P_B], p[P_ARM], p[P_K]
    lo = p[P_OMEGA_MIN] ** 2
    hi = p[P_OMEGA_MAX] ** 2
    saturated = False
    base = thrust / (4.0 * b)
    if base < lo:
        base, saturated = lo, True
    elif base > hi:
        base, saturated = hi, True
    # Roll (rotors 4 +, 2 -) and pitch (rotors 3 +, 1 -) as squared-speed offsets.
    dx = tx / (2.0 * d * b)
    dy = ty / (2.0 * d * b)
    margin = min(base - lo, hi - base)
    big = max(abs(dx), abs(dy))
    if big > margin:
        s = margin / big if big > 0.0 else 0.0
        dx *= s
        dy *= s
        saturated = True
    w1 = base - dy
    w3 = base + dy
    w2 = base - dx
    w4 = base + dx
    # Yaw: +dz on rotors 1 and 3, -dz on 2 and 4, within what is left.
    dz = tz / (4.0 * k)
    dz_max = min(hi - max(w1, w3), min(w2, w4) - lo)
    dz_min = -min(min(w1, w3) - lo, hi - max(w2, w4))
    if dz > dz_max:
        dz, saturated = dz_max, True
    elif dz < dz_min:
        dz, saturated = dz_min, True
    out[0] = math.sqrt(max(w1 + dz, 0.0))
    out[1] = math.sqrt(max(w2 - dz, 0.0))
    out[2] = math.sqrt(max(w3 + dz, 0.0))
    out[3] = math.sqrt(max(w4 - dz, 0.0))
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
