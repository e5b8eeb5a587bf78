"""Vehicle parameters: a validated, immutable parameter set and its array form.

The default vehicle is the X-4 Flyer of the AGDI paper (Table I). Rotor layout and
mixer follow the paper's eqs (1)-(6), written in the body frame of
``docs/conventions.md`` (x forward, y left, z up; rotor 1 on +x, 2 on -y, 3 on -x,
4 on +y, seen from above in that order they go clockwise):

    T    = b (w1^2 + w2^2 + w3^2 + w4^2)        eqs (1)-(2)
    tau_x = d b (w4^2 - w2^2)                   eq (3)
    tau_y = d b (w3^2 - w1^2)                   eq (4)
    tau_z = k (w1^2 - w2^2 + w3^2 - w4^2)       eq (5)

so ``u = W w^2`` with ``u = [T, tau_x, tau_y, tau_z]`` (eq 6).

Things the paper does not give, chosen here and documented:

* Rotor speed range. Hover is ``sqrt(m g / 4 b)`` = 861.1 rad/s for the X-4 Flyer.
  The upper limit 1200 rad/s gives a thrust-to-weight ratio of ``(1200/861)^2`` = 1.94,
  the usual 2:1 design margin of a hobby-class vehicle. The lower limit 100 rad/s models
  an ESC idle speed (props never stop in flight); it is 1.3 % of hover thrust.
* Airframe drag (the paper has none). Drag acts on the velocity *relative to the air*,
  ``F = -(c_lin + c_quad |v_rel|) v_rel``, so wind acts through the physics. The defaults
  ``c_lin = 0.10 kg/s`` and ``c_quad = 0.06 kg/m`` (``0.5 rho C_d A`` with
  ``C_d A ~ 0.1 m^2``) give 6.6 N at 10 m/s air speed, 17 % of the weight: typical of a
  4 kg frame.
* Motor lag: first-order, time constant ``motor_tau`` (0 = ideal motors, the paper's
  assumption and the default).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

__all__ = ["Vehicle", "X4_FLYER", "PARAM_NAMES", "NUM_PARAMS", "P", "pack_params"]


# Column layout of the per-vehicle parameter array used by the kernels.
PARAM_NAMES = (
    "mass",
    "arm",
    "Jx",
    "Jy",
    "Jz",
    "b",
    "k",
    "drag_lin",
    "drag_quad",
    "omega_min",
    "omega_max",
    "motor_tau",
    "g",
)
NUM_PARAMS = len(PARAM_NAMES)


# Column indices as module constants (numba compiles them in as literals).
(P_MASS, P_ARM, P_JX, P_JY, P_JZ, P_B, P_K, P_DRAG_LIN, P_DRAG_QUAD, P_OMEGA_MIN, P_OMEGA_MAX,
 P_MOTOR_TAU, P_G) = range(NUM_PARAMS)


class P:
    """Column indices into a parameter array for Python code (``params[:, P.MASS]``)."""

    (MASS, ARM, JX, JY, JZ, B, K, DRAG_LIN, DRAG_QUAD, OMEGA_MIN, OMEGA_MAX, MOTOR_TAU,
     G) = range(NUM_PARAMS)


@dataclass(frozen=True)
class Vehicle:
    """Physical parameters of a plus-configuration quadrotor (SI units).

    Construct with keyword arguments to change any parameter, e.g.
    ``Vehicle(mass=4.4)`` or ``X4_FLYER.replace(motor_tau=0.03)``. Every value is
    checked; an out-of-range value raises ``ValueError`` naming the parameter.
    """

    mass: float = 4.0  # kg, Table I
    arm: float = 0.315  # m, rotor-to-centre distance d, Table I
    Jx: float = 0.082  # kg m^2, Table I
    Jy: float = 0.082  # kg m^2, Table I
    Jz: float = 0.149  # kg m^2, Table I
    b: float = 1.323e-5  # N s^2, thrust factor, Table I
    k: float = 1.069e-7  # N m s^2, rotor drag (yaw) factor, Table I
    drag_lin: float = 0.10  # kg/s, airframe linear drag (not in the paper)
    drag_quad: float = 0.06  # kg/m, airframe quadratic drag (not in the paper)
    omega_min: float = 100.0  # rad/s, idle rotor speed
    omega_max: float = 1200.0  # rad/s, ~2:1 thrust-to-weight
    motor_tau: float = 0.0  # s, first-order motor lag (0 = ideal)
    g: float = 9.81  # m/s^2

    def __post_init__(self) -> None:
        def number(name):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)) \
                    or not math.isfinite(value):
                raise ValueError(f"Vehicle.{name} must be a finite number, got {value!r}")
            return float(value)

        for name in ("mass", "arm", "Jx", "Jy", "Jz", "b", "k", "g"):
            if number(name) <= 0:
                raise ValueError(f"Vehicle.{name} must be a finite number > 0, got {getattr(self, name)!r}")
        for name in ("drag_lin", "drag_quad", "motor_tau", "omega_min"):
            if number(name) < 0:
                raise ValueError(f"Vehicle.{name} must be a finite number >= 0, got {getattr(self, name)!r}")
        if number("omega_max") <= self.omega_min:
            raise ValueError(
                f"Vehicle.omega_max must be finite and > omega_min={self.omega_min}, got {self.omega_max!r}"
            )
        if self.hover_omega >= self.omega_max:
            raise ValueError(
                f"Vehicle cannot hover: hover rotor speed {self.hover_omega:.1f} rad/s is not below "
                f"omega_max={self.omega_max} rad/s (raise omega_max or b, or lower mass)"
            )
        # The triangle inequality J_i + J_j >= J_k of a rigid body is deliberately not
        # enforced: the X-4 Flyer is nearly flat (Jx + Jy = 1.10 Jz), so independent
        # +-15 % inertia errors can cross it, and Euler's equations do not need it.

    # Derived quantities -------------------------------------------------
    @property
    def hover_omega(self) -> float:
        """Rotor speed at which four rotors carry the weight: sqrt(m g / 4 b)."""
        return math.sqrt(self.mass * self.g / (4.0 * self.b))

    @property
    def inertia(self) -> np.ndarray:
        return np.diag([self.Jx, self.Jy, self.Jz])

    @property
    def mixer(self) -> np.ndarray:
        """W of eq (6): ``[T, tau_x, tau_y, tau_z] = W @ omega**2``."""
        b, d, k = self.b, self.arm, self.k
        return np.array(
            [
                [b, b, b, b],
                [0.0, -d * b, 0.0, d * b],
                [-d * b, 0.0, d * b, 0.0],
                [k, -k, k, -k],
            ]
        )

    @property
    def max_thrust(self) -> float:
        return 4.0 * self.b * self.omega_max**2

    def replace(self, **changes) -> "Vehicle":
        """A copy with some parameters changed (validated like the constructor)."""
        unknown = set(changes) - set(PARAM_NAMES)
        if unknown:
            raise ValueError(f"unknown Vehicle parameter(s) {sorted(unknown)}; allowed: {list(PARAM_NAMES)}")
        return dataclasses.replace(self, **changes)

    def to_array(self) -> np.ndarray:
        """The parameter vector in ``PARAM_NAMES`` order (float64)."""
        return np.array([float(getattr(self, n)) for n in PARAM_NAMES], dtype=np.float64)

    @classmethod
    def from_array(cls, values) -> "Vehicle":
        values = np.asarray(values, dtype=np.float64)
        if values.shape != (NUM_PARAMS,):
            raise ValueError(f"parameter vector must have shape ({NUM_PARAMS},), got {values.shape}")
        return cls(**{n: float(v) for n, v in zip(PARAM_NAMES, values)})

    def as_dict(self) -> dict:
        return {n: float(getattr(self, n)) for n in PARAM_NAMES}


X4_FLYER = Vehicle()


def pack_params(vehicles) -> np.ndarray:
    """Stack vehicles into an ``(N, NUM_PARAMS)`` float64 array for the kernels."""
    return np.stack([v.to_array() for v in vehicles]).astype(np.float64)
