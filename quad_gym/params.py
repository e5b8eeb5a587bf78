"""The kernels' parameter array: one float64 row per vehicle.

Its columns are ``PARAM_NAMES`` (the :class:`~quad_gym.vehicle.Vehicle` fields, the geometry
flattened, the model names as codes) followed by the control allocation (``ALLOC_NAMES``), the exact
inverse of the normalised mixer matrix, derived from the geometry (:func:`allocation`). The column
indices are module constants (``P_MASS``, ...) that numba compiles in as literals, and the class
:class:`P` for Python code. :mod:`quad_gym.vehicle` re-exports every name here.
"""

from __future__ import annotations

import functools
import math
from fractions import Fraction

__all__ = ["NUM_ROTORS", "GROUND_EFFECT_MODELS", "ROTOR_DRAG_MODELS", "PLUS_LAYOUT", "X_LAYOUT", "PLUS_SPIN",
           "PARAM_NAMES", "COLUMN_GROUPS", "NUM_FIELDS", "ALLOC_NAMES", "NUM_PARAMS", "P", "allocation"]

NUM_ROTORS = 4

#: The ground-effect and rotor-drag models (``Vehicle.ground_effect_model``, ``rotor_drag_model``);
#: the kernels get the index as a number.
GROUND_EFFECT_MODELS = ("single", "multirotor")
ROTOR_DRAG_MODELS = ("com", "rotorpy")

#: Rotor positions in units of ``arm``: plus layout (rotor 1 on +x, then clockwise seen
#: from above: -y, -x, +y) and X layout (the same order turned 45 deg clockwise: front-right,
#: back-right, back-left, front-left).
PLUS_LAYOUT = ((1.0, 0.0), (0.0, -1.0), (-1.0, 0.0), (0.0, 1.0))
_H = math.sqrt(0.5)
X_LAYOUT = ((_H, -_H), (-_H, -_H), (-_H, _H), (_H, _H))
#: Spin pattern +1, -1, +1, -1 (diagonally opposite rotors turn the same way).
PLUS_SPIN = (1.0, -1.0, 1.0, -1.0)

# Column layout of the per-vehicle parameter array used by the kernels. The first 13 are
# the scalar parameters (unchanged order), then the geometry, then the aerodynamics.
_SCALARS = ("mass", "arm", "Jx", "Jy", "Jz", "b", "k", "drag_lin", "drag_quad", "omega_min", "omega_max",
            "motor_tau", "g")
_GEOMETRY = tuple(f"rotor_x{i + 1}" for i in range(4)) + tuple(f"rotor_y{i + 1}" for i in range(4)) \
    + tuple(f"spin{i + 1}" for i in range(4))
_AERO = ("rotor_radius", "ground_effect", "rotor_drag_xy", "rotor_drag_z", "rot_damping")
_MOTOR = ("motor_tau_down",)  # after the older columns, so that every older column keeps its index
#: What a real rotor set has that the nominal model lacks (all off by default): the per-rotor
#: thrust-coefficient scales, the centre-of-mass offset, the rotor-acceleration limit.
_ROTOR_EXTRAS = tuple(f"rotor_b_scale{i + 1}" for i in range(4)) + ("com_x", "com_y", "com_z", "motor_accel_max")
# The aerodynamic model choices and coefficients added after the rotor extras (same reason). The
# model names are columns too, as codes: _GROUND_EFFECT_MODELS / _ROTOR_DRAG_MODELS indices.
_AERO_EXTRAS = ("ground_effect_model", "ground_effect_body", "rotor_drag_model", "rotor_flapping")
# The battery (quad_gym.battery; capacity 0 = none) and the motor maps it needs, after the rest (same reason).
_BATTERY = ("battery_capacity", "battery_charge", "battery_resistance", "battery_cells", "battery_filter_tau",
            "battery_thrust_cap") + tuple(f"thrust_of_voltage{i}" for i in range(4)) + ("motor_power0", "motor_power1")
PARAM_NAMES = _SCALARS + _GEOMETRY + _AERO + _MOTOR + _ROTOR_EXTRAS + _AERO_EXTRAS + _BATTERY
#: The tuple fields and their columns (see :func:`replace_columns`).
COLUMN_GROUPS = {"rotor_b_scale": _ROTOR_EXTRAS[:4], "com_offset": _ROTOR_EXTRAS[4:7],
                 "thrust_of_voltage": _BATTERY[6:10], "motor_power": _BATTERY[10:]}
NUM_FIELDS = len(PARAM_NAMES)
#: Derived columns: the allocation (see :func:`allocation`): squared rotor speeds
#: ``w_i^2 = t_i T/(4b) + x_i tau_x/(2 arm b) + y_i tau_y/(2 arm b) + z_i tau_z/(4k)``.
ALLOC_NAMES = tuple(f"alloc_{c}{i + 1}" for c in "txyz" for i in range(4))
NUM_PARAMS = NUM_FIELDS + len(ALLOC_NAMES)


# Column indices as module constants (numba compiles them in as literals).
(P_MASS, P_ARM, P_JX, P_JY, P_JZ, P_B, P_K, P_DRAG_LIN, P_DRAG_QUAD, P_OMEGA_MIN, P_OMEGA_MAX,
 P_MOTOR_TAU, P_G) = range(13)
P_ROTOR_X = 13  # 13-16: rotor x positions / arm
P_ROTOR_Y = 17  # 17-20: rotor y positions / arm
P_SPIN = 21  # 21-24: spin directions
P_ROTOR_RADIUS, P_GROUND_EFFECT, P_ROTOR_DRAG_XY, P_ROTOR_DRAG_Z, P_ROT_DAMPING = range(25, 30)
P_MOTOR_TAU_DOWN = 30  # the spin-down time constant (motor_tau, when the vehicle gives None)
P_ROTOR_B_SCALE = PARAM_NAMES.index("rotor_b_scale1")  # 4 columns: per-rotor thrust-coefficient scales
P_COM = PARAM_NAMES.index("com_x")  # 3 columns: centre-of-mass offset (x, y, z), m
P_MOTOR_ACCEL_MAX = PARAM_NAMES.index("motor_accel_max")
P_GE_MODEL, P_GE_BODY, P_DRAG_MODEL, P_FLAPPING = (PARAM_NAMES.index(n) for n in _AERO_EXTRAS)
(P_BATTERY_CAPACITY, P_BATTERY_CHARGE, P_BATTERY_RESISTANCE, P_BATTERY_CELLS, P_BATTERY_FILTER_TAU,
 P_BATTERY_THRUST_CAP) = (PARAM_NAMES.index(n) for n in _BATTERY[:6])
P_THRUST_OF_VOLTAGE = PARAM_NAMES.index("thrust_of_voltage0")  # 4 columns: c0..c3
P_MOTOR_POWER = PARAM_NAMES.index("motor_power0")  # 2 columns: P_idle W, W per N
P_ALLOC_T, P_ALLOC_X, P_ALLOC_Y, P_ALLOC_Z = (NUM_FIELDS + 4 * i for i in range(4))  # 4 columns each


class P:
    """Column indices into a parameter array for Python code (``params[:, P.MASS]``)."""

    (MASS, ARM, JX, JY, JZ, B, K, DRAG_LIN, DRAG_QUAD, OMEGA_MIN, OMEGA_MAX, MOTOR_TAU,
     G) = range(13)
    ROTOR_X = slice(P_ROTOR_X, P_ROTOR_X + 4)
    ROTOR_Y = slice(P_ROTOR_Y, P_ROTOR_Y + 4)
    SPIN = slice(P_SPIN, P_SPIN + 4)
    ROTOR_RADIUS, GROUND_EFFECT, ROTOR_DRAG_XY, ROTOR_DRAG_Z, ROT_DAMPING = range(25, 30)
    MOTOR_TAU_DOWN = P_MOTOR_TAU_DOWN
    ROTOR_B_SCALE = slice(P_ROTOR_B_SCALE, P_ROTOR_B_SCALE + 4)
    COM = slice(P_COM, P_COM + 3)
    MOTOR_ACCEL_MAX = P_MOTOR_ACCEL_MAX
    GROUND_EFFECT_MODEL, GROUND_EFFECT_BODY, ROTOR_DRAG_MODEL, ROTOR_FLAPPING = (P_GE_MODEL, P_GE_BODY, P_DRAG_MODEL,
                                                                                 P_FLAPPING)
    BATTERY_CAPACITY, BATTERY_CHARGE, BATTERY_RESISTANCE = P_BATTERY_CAPACITY, P_BATTERY_CHARGE, P_BATTERY_RESISTANCE
    BATTERY_CELLS, BATTERY_FILTER_TAU, BATTERY_THRUST_CAP = P_BATTERY_CELLS, P_BATTERY_FILTER_TAU, P_BATTERY_THRUST_CAP
    THRUST_OF_VOLTAGE = slice(P_THRUST_OF_VOLTAGE, P_THRUST_OF_VOLTAGE + 4)
    MOTOR_POWER = slice(P_MOTOR_POWER, P_MOTOR_POWER + 2)


def _exact_inverse(m):
    """Inverse of a small float matrix in exact rational arithmetic, rounded once to float
    (so that a layout whose inverse is dyadic, e.g. plus, gets exactly 0, +-1 entries)."""
    n = len(m)
    a = [[Fraction(float(v)) for v in row] + [Fraction(int(i == j)) for j in range(n)] for i, row in enumerate(m)]
    for c in range(n):
        piv = next((r for r in range(c, n) if a[r][c] != 0), None)
        if piv is None:
            return None
        a[c], a[piv] = a[piv], a[c]
        pv = a[c][c]
        a[c] = [v / pv for v in a[c]]
        for r in range(n):
            if r != c and a[r][c] != 0:
                f = a[r][c]
                a[r] = [v - f * w for v, w in zip(a[r], a[c])]
    return [[float(v) for v in row[n:]] for row in a]


@functools.lru_cache(maxsize=64)
def allocation(rotor_xy: tuple, rotor_spin: tuple):
    """Normalised control allocation of a four-rotor geometry (cached; depends on the
    layout only, not on ``arm``, ``b`` or ``k``).

    With ``G`` the normalised mixer (rows: ones, ``y_i``, ``-x_i``, ``spin_i``), so that
    ``[T/b, tau_x/(arm b), tau_y/(arm b), tau_z/k] = G w^2``, returns the four columns
    ``(t, cx, cy, cz)`` of ``G^-1 diag(4, 2, 2, 4)``: then
    ``w^2 = t T/(4b) + cx tau_x/(2 arm b) + cy tau_y/(2 arm b) + cz tau_z/(4k)``. For the
    plus layout they are exactly (1,1,1,1), (0,-1,0,1), (-1,0,1,0), (1,-1,1,-1), the
    paper's inverse. ``None`` if the geometry cannot produce independent torques.
    """
    g = [[1.0] * 4, [xy[1] for xy in rotor_xy], [-xy[0] for xy in rotor_xy], list(rotor_spin)]
    inv = _exact_inverse(g)
    if inv is None:
        return None
    scale = (4.0, 2.0, 2.0, 4.0)
    return tuple(tuple(inv[i][j] * scale[j] for i in range(4)) for j in range(4))
