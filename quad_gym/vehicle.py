"""Vehicle parameters as data: a validated, immutable parameter set and its array form.

A :class:`Vehicle` holds everything the physics, the mixer and the controllers know about
an airframe: mass and inertia, the rotor thrust and drag (yaw) coefficients ``b`` and
``k``, the rotor geometry (``rotor_xy``, ``rotor_spin``), the rotor speed range, the
airframe drag and the optional aerodynamic effects. The body frame is that of
``docs/conventions.md`` (x forward, y left, z up). Rotor ``i`` sits at
``arm * rotor_xy[i]`` (so randomizing ``arm`` scales the whole frame) and gives

    T_i   = b w_i^2                                   thrust along body z (eq 1)
    tau   = sum_i  arm * (y_i, -x_i, 0) T_i           moment of the thrusts
          + (0, 0, k sum_i rotor_spin[i] w_i^2)        rotor drag (reaction) torques

``rotor_spin[i] = +1`` for a rotor turning clockwise seen from above (its reaction
torque on the body is +z), ``-1`` for counter-clockwise. With the plus layout
(``PLUS_LAYOUT``: rotor 1 on +x, 2 on -y, 3 on -x, 4 on +y, spins +-+-) this is the
paper's eqs (3)-(5) as printed; the X layout (``X_LAYOUT``: rotor 1 front-right, 2
back-right, 3 back-left, 4 front-left, the same clockwise order turned by 45 deg) is the
Crazyflie's. Any four-rotor geometry that can hover goes through the same code path
(:mod:`quad_gym.dynamics`, :mod:`quad_gym.mixer`, the ``wrench`` action mode and every
controller's allocation). Other rotor counts raise ``ValueError``.

The kernels get the parameters as one float64 row per vehicle: the columns of
``PARAM_NAMES`` (the fields, geometry flattened) followed by the control allocation
(``ALLOC_NAMES``), the exact inverse of the normalised mixer matrix, derived from the
geometry (see :func:`allocation`).

Presets (``VEHICLE_PRESETS``, ``vehicle="name"`` in the env):

* ``"x4_flyer"`` (:data:`X4_FLYER`, the default): the AGDI paper's Table I, plus layout.
* ``"crazyflie2"`` (:data:`CRAZYFLIE2`): Bitcraze Crazyflie 2.0, X layout, 28 g, per Förster
  2015 (mass, inertia, thrust, torque and motor constants) and the Bitcraze firmware (arm,
  motor order and spin directions), its motors lagging Förster's 64.7 ms.
* ``"hummingbird"`` (:data:`HUMMINGBIRD`): AscTec Hummingbird, plus layout, 0.68 kg, all from
  RotorS; 12.5 ms up / 25 ms down motor lag on.

Each preset's sources are in :mod:`quad_gym.vehicle_data` (``PRESET_SOURCES``, printed by
``vehicle_sources()``). :func:`with_aero` returns a preset with its published aerodynamic
coefficients switched on, :func:`with_battery` the Crazyflie with its battery (the ``battery_*``
fields, ``thrust_of_voltage``, ``motor_power``; the model: :mod:`quad_gym.battery`).

X-4 Flyer choices the paper does not give, documented:

* Rotor speed range. Hover is ``sqrt(m g / 4 b)`` = 861.1 rad/s for the X-4 Flyer.
  The upper limit 1200 rad/s gives a thrust-to-weight ratio of ``(1200/861)^2`` = 1.94,
  the usual 2:1 design margin of a hobby-class vehicle. The lower limit 100 rad/s models
  an ESC idle speed (props never stop in flight); it is 1.3 % of hover thrust.
* Airframe drag (the paper has none). Drag acts on the velocity *relative to the air*,
  ``F = -(c_lin + c_quad |v_rel|) v_rel``, so wind acts through the physics. The defaults
  ``c_lin = 0.10 kg/s`` and ``c_quad = 0.06 kg/m`` (``0.5 rho C_d A`` with
  ``C_d A ~ 0.1 m^2``) give 6.6 N at 10 m/s air speed, 17 % of the weight: typical of a
  4 kg frame.
* Motor lag: first-order, ``d w / dt = (w_cmd - w) / tau`` with ``tau = motor_tau`` while
  the rotor spins up (``w_cmd > w``) and ``tau = motor_tau_down`` while it spins down
  (``None``: the same as ``motor_tau``). The kernel integrates it exactly: over a substep the
  command is constant, so the rotor approaches it monotonically and never changes direction.
  0 = ideal motors: the paper's assumption, and the X-4 Flyer's default.
  ``motor_accel_max`` (rad/s^2, 0 = none) bounds ``|dw/dt|`` on top of the lag (exact too).

Rotor extras (all off by default; see :class:`Vehicle`): ``rotor_b_scale`` (per-rotor thrust and
drag-torque scale), ``com_offset`` (centre of mass off the rotors' centre, m), ``motor_accel_max``;
the controllers keep the nominal allocation (:attr:`Vehicle.trim_omegas`: the plant's own hover).

Optional aerodynamics (all off, i.e. 0, by default; models in :mod:`quad_gym.dynamics`):

* ``ground_effect``: the factor ``c`` of the Cheeseman-Bennett ground effect
  ``T_IGE / T_OGE = 1 / (1 - c (R / 4 z)^2)`` (Cheeseman & Bennett, "The effect of the
  ground on a helicopter rotor in forward flight", ARC R&M 3021, 1955; ``c = 1`` is their
  formula), ``R = rotor_radius``.
* ``rotor_drag_xy``, ``rotor_drag_z`` (kg/rad): rotor (induced + blade-profile) drag
  ``F_B = -(sum_i w_i) diag(k_xy, k_xy, k_z) R^T (v - wind)``, linear in rotor speed and
  air-relative velocity: the model identified for the Crazyflie 2.0 by Förster ("System
  Identification of the Crazyflie 2.0 Nano Quadrocopter", BSc thesis, ETH Zurich 2015)
  and used by Faessler, Franchi & Scaramuzza ("Differential flatness of quadrotor
  dynamics subject to rotor drag", IEEE RA-L 3(2), 2018).
* ``rot_damping`` (N m s/rad): rotational air damping ``tau = -c_rot Omega`` (the
  aerodynamic friction torque of Bouabdallah, "Design and control of quadrotors with
  application to autonomous flying", EPFL thesis 3727, 2007).
* ``ground_effect_model``: ``"single"`` (default) is the Cheeseman-Bennett ratio above, one
  ratio at the centre-of-mass height; ``"multirotor"`` is the quadrotor ground effect of
  Sanchez-Cuevas, Heredia & Ollero ("Characterization of the aerodynamic ground effect and its
  influence in multirotor control", Int. J. Aerospace Eng. 2017, 1823056, eqs 3-4)::

      T_IGE / T_OGE = 1 / (1 - c S),   S = (R/4z)^2 + R^2 z / (d^2 + 4 z^2)^(3/2)
                      + (R^2/2) z / (2 d^2 + 4 z^2)^(3/2) + 2 R^2 K_b z / (b^2 + 4 z^2)^(3/2)

  the rotor's own image, its two neighbours' (spacing ``d``), the diagonal one's and the
  body's (diagonal ``b``, ``K_b = ground_effect_body``; the default 2 is the fit reported for
  the authors' quadrotor in the public reimplementations of their model, not yet checked
  against the paper's text). The paper evaluates it at one height for a level vehicle; here
  each rotor gets it at its own hub height, so a tilted vehicle near the ground feels a
  levelling moment. ``d``, ``b``: :attr:`Vehicle.rotor_spacings`. ``c`` is
  ``ground_effect`` as above; ``d, b -> infinity`` is Cheeseman-Bennett.
* ``rotor_drag_model``: ``"com"`` (default) is the rotor drag above, at the centre of mass;
  ``"rotorpy"`` is RotorPy's (Folk et al., "RotorPy: a Python-based multirotor simulator with
  aerodynamics for education and research", 2023; ``rotorpy/vehicles/multirotor.py``): each
  rotor's drag ``H_i = -w_i diag(k_xy, k_xy, k_z) v_i`` acts at its hub, with the local airspeed
  ``v_i = R^T (v - wind) + Omega x r_i``, so it has the moment ``r_i x H_i`` (yaw and roll/pitch
  damping, and moments from unequal rotor speeds). The same ``k_xy``, ``k_z``; with no
  rotation and equal rotor speeds both models give the same force (RotorPy's own coefficients:
  ``rotorpy_rotor_drag(name)``).
* ``rotor_flapping`` (kg m/rad): RotorPy's blade-flapping moment ``-k_flap w_i (v_i x e_z)`` per
  rotor (``k_flap``; RotorPy has 0 for both its vehicles), with either drag model.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from .params import (ALLOC_NAMES, COLUMN_GROUPS, GROUND_EFFECT_MODELS, NUM_FIELDS, NUM_PARAMS, NUM_ROTORS, P,  # noqa: F401
                     P_ALLOC_T, P_ALLOC_X, P_ALLOC_Y, P_ALLOC_Z, P_ARM, P_B, P_COM, P_DRAG_LIN, P_DRAG_MODEL,
                     P_DRAG_QUAD, P_FLAPPING, P_G, P_GE_BODY, P_GE_MODEL, P_GROUND_EFFECT, P_JX, P_JY, P_JZ, P_K,
                     P_MASS, P_MOTOR_ACCEL_MAX, P_MOTOR_TAU, P_MOTOR_TAU_DOWN, P_OMEGA_MAX, P_OMEGA_MIN,
                     P_ROT_DAMPING, P_ROTOR_B_SCALE, P_ROTOR_DRAG_XY, P_ROTOR_DRAG_Z, P_ROTOR_RADIUS, P_ROTOR_X,
                     P_ROTOR_Y, P_SPIN, PARAM_NAMES, PLUS_LAYOUT, PLUS_SPIN, ROTOR_DRAG_MODELS, X_LAYOUT,
                     allocation)
from .params import _AERO, _BATTERY, _GEOMETRY, _ROTOR_EXTRAS, _SCALARS
from .battery import check_battery
from .presets import resolve_preset
from .vehicle_data import (CF_B, CF_BATTERY_RESISTANCE, CF_CMD_MAX, CF_COMPENSATION_TAU, CF_MASS, CF_MOTOR_POWER,
                           CF_OMEGA_HOVER, CF_POLE, CF_POLE_TS, CF_ROTOR_DRAG_XY, CF_THRUST_OF_VOLTAGE,
                           CF_TORQUE_PER_THRUST, HB_B, HB_MASS, HB_ROTOR_DRAG, PRESET_AERO, PRESET_BATTERY,
                           PRESET_MOTOR_LAG, cf_thrust, rotorpy_rotor_drag, vehicle_sources)  # noqa: F401 (the last two: re-exported)

__all__ = ["Vehicle", "X4_FLYER", "CRAZYFLIE2", "HUMMINGBIRD", "VEHICLE_PRESETS", "PLUS_LAYOUT", "X_LAYOUT", "PLUS_SPIN",
           "PARAM_NAMES", "ALLOC_NAMES", "NUM_PARAMS", "NUM_FIELDS", "P", "pack_params", "make_vehicle", "vehicle_to_json",
           "replace_columns", "COLUMN_GROUPS", "with_aero", "with_motor_lag", "with_battery", "allocation",
           "vehicle_sources", "rotorpy_rotor_drag", "multirotor_ground_terms", "GROUND_EFFECT_MODELS", "ROTOR_DRAG_MODELS"]

def _number(name, value):
    if type(value) is float and value - value == 0.0:  # the common case first (a finite float; inf - inf is NaN)
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)) \
            or not math.isfinite(value):
        raise ValueError(f"Vehicle.{name} must be a finite number, got {value!r}")
    return float(value)


def _model_name(name, names, code):
    if code not in range(len(names)):
        raise ValueError(f"parameter vector: column {name} must be one of the codes {list(range(len(names)))} "
                         f"({', '.join(names)}), got {code!r}")
    return names[int(code)]


def _rotor_spacings(arm, rotor_xy):
    xy = [(arm * x, arm * y) for x, y in rotor_xy]
    gap = [math.hypot(xy[i][0] - xy[j][0], xy[i][1] - xy[j][1]) for i, j in ((0, 1), (1, 2), (2, 3), (3, 0), (0, 2), (1, 3))]
    return ((gap[0] + gap[1]) + (gap[2] + gap[3])) / 4.0, (gap[4] + gap[5]) / 2.0


def multirotor_ground_terms(z, radius, d, b, k_body):
    """The sum S in Sanchez-Cuevas et al.'s thrust ratio T_IGE / T_OGE = 1 / (1 - S) at rotor height
    ``z`` (held at >= R/2 as the single-rotor model): the rotor's own image (Cheeseman-Bennett),
    the images of its two neighbours (spacing ``d``), of the diagonal one (``sqrt(2) d``) and the
    body term (diagonal ``b``, empirical ``k_body`` = K_b); see :mod:`quad_gym.dynamics`."""
    z = max(z, 0.5 * radius)
    r2, z2 = radius * radius, 4.0 * z * z
    q = radius / (4.0 * z)
    return (q * q + r2 * z / (d * d + z2) ** 1.5 + 0.5 * r2 * z / (2.0 * d * d + z2) ** 1.5
            + 2.0 * r2 * k_body * z / (b * b + z2) ** 1.5)


@dataclass(frozen=True)
class Vehicle:
    """Physical parameters of a four-rotor vehicle (SI units); defaults: the X-4 Flyer.

    Construct with keyword arguments to change any parameter, e.g.
    ``Vehicle(mass=4.4)`` or ``X4_FLYER.replace(motor_tau=0.03)``. Every value is
    checked; an out-of-range value raises ``ValueError`` naming the parameter.

    What a real vehicle has that the nominal model lacks (each off by default, and off is
    bit for bit the model without it; the controllers keep the nominal allocation, so each
    leaves the trim torque a real airframe has):

    * ``rotor_b_scale`` (4 numbers > 0, 1 = nominal): per-rotor thrust-coefficient scale
      ``s_i``, rotor ``i`` gives ``T_i = b s_i w_i^2`` (prop and motor spread, wear). Its
      reaction torque scales alike, ``k s_i w_i^2``: the torque-to-thrust ratio ``k / b``
      is a property of the blade shape, and a rotor whose speed-to-thrust map is off (a
      weaker motor or ESC calibration, a slightly different prop) moves thrust and drag
      torque together.
    * ``com_offset`` (m, body frame, ``(cx, cy, cz)``, ``|c| < arm``): the centre of mass
      relative to the geometric centre of the rotors. The thrust moments are
      ``sum_i (r_i - c) x (0, 0, T_i)``, i.e. ``tau_x -= cy T``, ``tau_y += cx T``. ``cz``
      changes nothing in this model: every thrust is along body z, parallel to the
      offset's z component, so ``(0, 0, cz) x (0, 0, T_i) = 0`` (only in-plane forces at
      the rotors would act through it). The state is the centre of mass's, and ``Jx, Jy,
      Jz`` are about it.
    * ``motor_accel_max`` (rad/s^2, 0 = no limit): the rotors follow the first-order lag
      but ``|dw/dt|`` never exceeds it (a current-limited ESC). Integrated exactly: with
      the command constant over a substep the rotor ramps at the limit until
      ``|w_cmd - w| = tau a_max``, then follows the exponential; ``tau = 0`` with a limit
      is a pure ramp. None of the presets' sources (Förster 2015, RotorS) gives one, so
      it is 0 in every preset.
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
    motor_tau: float = 0.0  # s, first-order motor lag, spin-up (and spin-down unless given) (0 = ideal)
    g: float = 9.81  # m/s^2
    rotor_xy: tuple = PLUS_LAYOUT  # rotor positions / arm, body frame (x forward, y left)
    rotor_spin: tuple = PLUS_SPIN  # +1: clockwise seen from above (reaction torque +z)
    rotor_radius: float = 0.165  # m (only used by the ground effect)
    ground_effect: float = 0.0  # Cheeseman-Bennett factor c (0 = off, 1 = their formula)
    rotor_drag_xy: float = 0.0  # kg/rad, rotor drag in the rotor plane (0 = off)
    rotor_drag_z: float = 0.0  # kg/rad, rotor drag along the rotor axis (0 = off)
    rot_damping: float = 0.0  # N m s/rad, rotational air damping (0 = off)
    motor_tau_down: float | None = None  # s, spin-down time constant (None: motor_tau)
    rotor_b_scale: tuple = (1.0, 1.0, 1.0, 1.0)  # per-rotor thrust (and drag torque) scale s_i
    com_offset: tuple = (0.0, 0.0, 0.0)  # m, body frame: centre of mass - centre of the rotors
    motor_accel_max: float = 0.0  # rad/s^2, rotor acceleration limit (0 = none)
    ground_effect_model: str = "single"  # "single": Cheeseman-Bennett at the CoM; "multirotor": Sanchez-Cuevas per rotor
    ground_effect_body: float = 2.0  # K_b, the body term of the "multirotor" ground effect (Sanchez-Cuevas et al. fit)
    rotor_drag_model: str = "com"  # "com": Förster's drag at the CoM; "rotorpy": per rotor at its hub (RotorPy)
    rotor_flapping: float = 0.0  # kg m/rad, RotorPy's blade-flapping moment coefficient k_flap (0 = off)
    battery_capacity: float = 0.0  # Ah (0 = no battery: an ideal supply; quad_gym.battery)
    battery_charge: float = 1.0  # state of charge at an episode's start, 0-1
    battery_resistance: float = 0.0  # Ohm, the pack and supply path
    battery_cells: int = 1  # LiPo cells in series
    battery_filter_tau: float = 0.0  # s, the thrust compensation's voltage low-pass (0 = exact compensation)
    battery_thrust_cap: float = 0.0  # N per rotor, the compensation's largest thrust command (0 = none)
    thrust_of_voltage: tuple = ()  # (c0, c1, c2, c3): N per motor against motor volts (the battery needs it)
    motor_power: tuple = ()  # (P_idle W, W per N of total thrust) (the battery needs it)

    def __post_init__(self) -> None:
        for name in ("mass", "arm", "Jx", "Jy", "Jz", "b", "k", "g", "rotor_radius"):
            if _number(name, getattr(self, name)) <= 0:
                raise ValueError(f"Vehicle.{name} must be a finite number > 0, got {getattr(self, name)!r}")
        for name in ("drag_lin", "drag_quad", "motor_tau", "omega_min", "rotor_drag_xy", "rotor_drag_z",
                     "rot_damping", "ground_effect", "motor_accel_max"):
            if _number(name, getattr(self, name)) < 0:
                raise ValueError(f"Vehicle.{name} must be a finite number >= 0, got {getattr(self, name)!r}")
        if self.motor_tau_down is not None and _number("motor_tau_down", self.motor_tau_down) < 0:
            raise ValueError(f"Vehicle.motor_tau_down must be None (= motor_tau) or a finite number >= 0 s, "
                             f"got {self.motor_tau_down!r}")
        if self.ground_effect > 2.0:
            raise ValueError(f"Vehicle.ground_effect must be in [0, 2] (1 = Cheeseman-Bennett), got {self.ground_effect!r}")
        if self.ground_effect_model not in GROUND_EFFECT_MODELS:
            raise ValueError(f"Vehicle.ground_effect_model must be one of {list(GROUND_EFFECT_MODELS)}, "
                             f"got {self.ground_effect_model!r}")
        if self.rotor_drag_model not in ROTOR_DRAG_MODELS:
            raise ValueError(f"Vehicle.rotor_drag_model must be one of {list(ROTOR_DRAG_MODELS)}, got {self.rotor_drag_model!r}")
        for name in ("ground_effect_body", "rotor_flapping"):
            if _number(name, getattr(self, name)) < 0:
                raise ValueError(f"Vehicle.{name} must be a finite number >= 0, got {getattr(self, name)!r}")
        if _number("omega_max", self.omega_max) <= self.omega_min:
            raise ValueError(
                f"Vehicle.omega_max must be finite and > omega_min={self.omega_min}, got {self.omega_max!r}"
            )
        object.__setattr__(self, "rotor_xy", self._geometry("rotor_xy", self.rotor_xy, 2))
        object.__setattr__(self, "rotor_spin", self._geometry("rotor_spin", self.rotor_spin, 0))
        if any(s not in (-1.0, 1.0) for s in self.rotor_spin):
            raise ValueError(f"Vehicle.rotor_spin entries must be +1 or -1, got {self.rotor_spin!r}")
        alloc = allocation(self.rotor_xy, self.rotor_spin)
        if alloc is None:
            raise ValueError(
                f"Vehicle.rotor_xy / rotor_spin: this rotor geometry cannot produce independent thrust, roll, "
                f"pitch and yaw (singular mixer), got rotor_xy={self.rotor_xy!r}, rotor_spin={self.rotor_spin!r}"
            )
        if min(alloc[0]) <= 0.0:
            raise ValueError(f"Vehicle cannot hover: with rotor_xy={self.rotor_xy!r} some rotor would need a "
                             f"non-positive thrust to hold the weight without torque")
        if self.ground_effect_model == "multirotor" and self.ground_effect > 0.0:
            worst = self.ground_effect * max(multirotor_ground_terms(z, self.rotor_radius, *self.rotor_spacings,
                                                                     self.ground_effect_body)
                                             for z in self.rotor_radius * np.geomspace(0.5, 50.0, 400))
            if worst >= 0.95:
                raise ValueError(f"Vehicle.ground_effect_body={self.ground_effect_body!r} (with ground_effect="
                                 f"{self.ground_effect!r}) makes the multirotor ground effect diverge near the ground "
                                 f"(c * sum of terms reaches {worst:.3f}, must stay below 0.95): lower either")
        if max(self.hover_omegas) >= self.omega_max:
            raise ValueError(
                f"Vehicle cannot hover: hover rotor speed {max(self.hover_omegas):.1f} rad/s is not below "
                f"omega_max={self.omega_max} rad/s (raise omega_max or b, or lower mass)"
            )
        if min(self.hover_omegas) <= self.omega_min:
            raise ValueError(
                f"Vehicle cannot hover: hover rotor speed {min(self.hover_omegas):.1f} rad/s is not above "
                f"omega_min={self.omega_min} rad/s"
            )
        self._check_rotor_extras()
        check_battery(self, _number)
        # The triangle inequality J_i + J_j >= J_k of a rigid body is deliberately not enforced: the X-4 Flyer is
        # nearly flat (Jx + Jy = 1.10 Jz), so independent +-15 % inertia errors cross it; Euler's equations do not care.

    def _check_rotor_extras(self) -> None:
        scales = self._geometry("rotor_b_scale", self.rotor_b_scale, 0)
        object.__setattr__(self, "rotor_b_scale", scales)
        if any(s <= 0.0 for s in scales):
            raise ValueError(f"Vehicle.rotor_b_scale entries must be finite numbers > 0 (1 = nominal thrust), "
                             f"got {scales!r}")
        try:
            com = tuple(_number("com_offset", c) for c in self.com_offset)
        except TypeError:
            com = ()
        if len(com) != 3:
            raise ValueError(f"Vehicle.com_offset must be 3 finite numbers (cx, cy, cz) in m, got {self.com_offset!r}")
        object.__setattr__(self, "com_offset", com)
        if math.sqrt(com[0] ** 2 + com[1] ** 2 + com[2] ** 2) >= self.arm:
            raise ValueError(f"Vehicle.com_offset must lie within the arm (|com_offset| < arm = {self.arm} m), "
                             f"got {com!r}")
        if scales == (1.0, 1.0, 1.0, 1.0) and com[:2] == (0.0, 0.0):
            return  # the nominal trim, checked above
        trim = self.trim_thrusts
        if min(trim) <= 0.0:
            raise ValueError(f"Vehicle cannot hover: with com_offset={com!r} rotor {trim.index(min(trim)) + 1} would "
                             f"need a non-positive thrust to hold the weight without torque")
        for i, w in enumerate(self.trim_omegas):
            if not self.omega_min < w < self.omega_max:
                raise ValueError(
                    f"Vehicle cannot hover: with rotor_b_scale={scales!r}, com_offset={com!r} rotor {i + 1} needs "
                    f"{w:.1f} rad/s to trim, outside ({self.omega_min}, {self.omega_max}) rad/s")

    @staticmethod
    def _geometry(name, value, width):
        try:
            rows = tuple(value)
        except TypeError:
            raise ValueError(f"Vehicle.{name} must be a sequence of {NUM_ROTORS} entries, got {value!r}") from None
        if len(rows) != NUM_ROTORS:
            raise ValueError(f"Vehicle.{name} must have exactly {NUM_ROTORS} entries (only four-rotor vehicles "
                             f"are supported), got {len(rows)}")
        if width == 0:
            return tuple(_number(name, v) for v in rows)
        out = []
        for r in rows:
            try:
                r = tuple(r)
            except TypeError:
                r = ()
            if len(r) != width:
                raise ValueError(f"Vehicle.{name} entries must be (x, y) pairs, got {value!r}")
            out.append(tuple(_number(name, v) for v in r))
        return tuple(out)

    def __getattr__(self, name):
        # The flattened columns of PARAM_NAMES read like fields (rotor_x1, spin3, rotor_b_scale2, com_x...).
        if name in _GEOMETRY:
            i = int(name[-1]) - 1
            if name.startswith("spin"):
                return self.rotor_spin[i]
            return self.rotor_xy[i][0 if name.startswith("rotor_x") else 1]
        if name in _BATTERY[6:]:  # the maps' columns, thrust_of_voltage0..3 and motor_power0..1 (0 without a map)
            values = self.__dict__[name[:-1]]
            return values[int(name[-1])] if values else 0.0
        if name in _ROTOR_EXTRAS and name != "motor_accel_max":
            if name.startswith("com_"):
                return self.com_offset["xyz".index(name[-1])]
            return self.rotor_b_scale[int(name[-1]) - 1]
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    # Derived quantities -------------------------------------------------
    @property
    def hover_omega(self) -> float:
        """Rotor speed at which four equal rotors carry the weight: sqrt(m g / 4 b)."""
        return math.sqrt(self.mass * self.g / (4.0 * self.b))

    @property
    def hover_omegas(self) -> tuple:
        """Per-rotor hover speeds (equal for a symmetric layout): the weight, no torque."""
        base = self.mass * self.g / (4.0 * self.b)
        return tuple(math.sqrt(base * t) for t in allocation(self.rotor_xy, self.rotor_spin)[0])

    @property
    def trim_thrusts(self) -> tuple:
        """Per-rotor thrusts (N) that hold the weight with no torque about the centre of mass:
        ``T_i = m g (t_i / 4 + (ax_i cy - ay_i cx) / (2 arm))`` with the allocation columns
        ``t, ax, ay`` (:func:`allocation`); the yaw row needs none, as every rotor's drag
        torque is ``k / b`` times its thrust whatever its scale."""
        t, ax, ay, _ = allocation(self.rotor_xy, self.rotor_spin)
        cx, cy = self.com_offset[0], self.com_offset[1]
        w = self.mass * self.g
        return tuple(w * (t[i] / 4.0 + (ax[i] * cy - ay[i] * cx) / (2.0 * self.arm)) for i in range(4))

    @property
    def trim_omegas(self) -> tuple:
        """Per-rotor speeds (rad/s) giving :attr:`trim_thrusts` with the rotor scales: the
        plant's own hover, which the controllers' nominal allocation does not know."""
        return tuple(math.sqrt(f / (self.b * s)) for f, s in zip(self.trim_thrusts, self.rotor_b_scale))

    @property
    def has_rotor_extras(self) -> bool:
        """Whether the physics has a rotor spread, an offset that moves the thrust moments,
        or an acceleration limit (``cz`` alone changes nothing)."""
        return (self.rotor_b_scale != (1.0, 1.0, 1.0, 1.0) or self.com_offset[:2] != (0.0, 0.0)
                or self.motor_accel_max != 0.0)

    @property
    def spin_down_tau(self) -> float:
        """The motor time constant while a rotor spins down (``motor_tau_down``, else ``motor_tau``)."""
        return self.motor_tau if self.motor_tau_down is None else float(self.motor_tau_down)

    @property
    def rotor_spacings(self) -> tuple:
        """(d, b) m: the mean distance between neighbouring rotors (1-2, 2-3, 3-4, 4-1) and the mean
        diagonal (1-3, 2-4), the spacings of the multirotor ground effect (sqrt(2) arm and 2 arm
        for the plus and X layouts)."""
        return _rotor_spacings(self.arm, self.rotor_xy)

    @property
    def inertia(self) -> np.ndarray:
        return np.diag([self.Jx, self.Jy, self.Jz])

    @property
    def rotor_positions(self) -> np.ndarray:
        """(4, 2) rotor positions in the body frame, m."""
        return self.arm * np.asarray(self.rotor_xy)

    @property
    def mixer(self) -> np.ndarray:
        """W of eq (6): ``[T, tau_x, tau_y, tau_z] = W @ omega**2``."""
        b, d, k = self.b, self.arm, self.k
        xy = np.asarray(self.rotor_xy)
        return np.array([np.full(4, b), d * b * xy[:, 1], -d * b * xy[:, 0], k * np.asarray(self.rotor_spin)])

    @property
    def max_thrust(self) -> float:
        return 4.0 * self.b * self.omega_max**2

    @property
    def has_aero(self) -> bool:
        return bool(self.ground_effect or self.rotor_drag_xy or self.rotor_drag_z or self.rot_damping
                    or self.rotor_flapping)

    def replace(self, **changes) -> "Vehicle":
        """A copy with some parameters changed (validated like the constructor)."""
        unknown = set(changes) - _FIELD_NAMES
        if unknown:
            raise ValueError(f"unknown Vehicle parameter(s) {sorted(unknown)}; allowed: {sorted(_FIELD_NAMES)}")
        return dataclasses.replace(self, **changes)

    def to_array(self) -> np.ndarray:
        """The parameter row: ``PARAM_NAMES`` then ``ALLOC_NAMES`` (float64)."""
        xy = self.rotor_xy
        values = [float(getattr(self, n)) for n in _SCALARS]
        values += [p[0] for p in xy] + [p[1] for p in xy] + list(self.rotor_spin)
        values += [float(getattr(self, n)) for n in _AERO]
        values.append(self.spin_down_tau)
        values += list(self.rotor_b_scale) + list(self.com_offset) + [float(self.motor_accel_max)]
        values += [float(GROUND_EFFECT_MODELS.index(self.ground_effect_model)), float(self.ground_effect_body),
                   float(ROTOR_DRAG_MODELS.index(self.rotor_drag_model)), float(self.rotor_flapping)]
        values += [float(getattr(self, n)) for n in _BATTERY]
        for col in allocation(self.rotor_xy, self.rotor_spin):
            values += list(col)
        return np.array(values, dtype=np.float64)

    @classmethod
    def from_array(cls, values) -> "Vehicle":
        values = np.asarray(values, dtype=np.float64)
        if values.shape not in ((NUM_PARAMS,), (NUM_FIELDS,)):
            raise ValueError(f"parameter vector must have shape ({NUM_PARAMS},), got {values.shape}")
        d = {n: float(values[i]) for i, n in enumerate(PARAM_NAMES) if n in _SCALARS or n in _AERO}
        rx, ry = values[P_ROTOR_X:P_ROTOR_X + 4], values[P_ROTOR_Y:P_ROTOR_Y + 4]
        d["rotor_xy"] = tuple((float(a), float(b)) for a, b in zip(rx, ry))
        d["rotor_spin"] = tuple(float(s) for s in values[P_SPIN:P_SPIN + 4])
        down = float(values[P_MOTOR_TAU_DOWN])
        d["motor_tau_down"] = None if down == d["motor_tau"] else down
        d["rotor_b_scale"] = tuple(float(s) for s in values[P_ROTOR_B_SCALE:P_ROTOR_B_SCALE + 4])
        d["com_offset"] = tuple(float(c) for c in values[P_COM:P_COM + 3])
        d["motor_accel_max"] = float(values[P_MOTOR_ACCEL_MAX])
        d["ground_effect_model"] = _model_name("ground_effect_model", GROUND_EFFECT_MODELS, values[P_GE_MODEL])
        d["ground_effect_body"] = float(values[P_GE_BODY])
        d["rotor_drag_model"] = _model_name("rotor_drag_model", ROTOR_DRAG_MODELS, values[P_DRAG_MODEL])
        d["rotor_flapping"] = float(values[P_FLAPPING])
        d.update({n: float(values[PARAM_NAMES.index(n)]) for n in _BATTERY[:6]}, battery_cells=int(values[P.BATTERY_CELLS]))
        for name, cols in (("thrust_of_voltage", P.THRUST_OF_VOLTAGE), ("motor_power", P.MOTOR_POWER)):
            d[name] = tuple(float(c) for c in values[cols]) if values[cols].any() else ()
        return cls(**d)

    def as_dict(self) -> dict:
        """``{name: value}`` for every column of ``PARAM_NAMES`` (geometry flattened)."""
        return {n: float(v) for n, v in zip(PARAM_NAMES, self.to_array())}


_FIELD_NAMES = frozenset(f.name for f in dataclasses.fields(Vehicle))

X4_FLYER = Vehicle()

# -- Crazyflie 2.0: Förster 2015 and the Bitcraze firmware (the maps and their sources: vehicle_data).
CRAZYFLIE2 = Vehicle(
    mass=CF_MASS, arm=0.046,  # arm: firmware ARM_LENGTH (centre to motor)
    Jx=16.571710e-6, Jy=16.655602e-6, Jz=29.261652e-6,  # kg m^2, Förster ch. 2 (diagonal)
    b=CF_B, k=CF_TORQUE_PER_THRUST * CF_B,
    drag_lin=4.0 * CF_OMEGA_HOVER * CF_ROTOR_DRAG_XY, drag_quad=0.0,  # rotor drag linearised at hover
    omega_min=0.0, omega_max=math.sqrt(cf_thrust(CF_CMD_MAX) / CF_B),
    motor_tau=-CF_POLE_TS / math.log(CF_POLE),  # s, 64.7 ms: the cmd-to-thrust pole, Förster eq 3.16
    # Firmware motor order M1 front-right, M2 back-right, M3 back-left, M4 front-left; its mixer
    # (m1 = T - r - p - y, m2 = T - r + p + y, ...) makes M1 and M3 counter-clockwise.
    rotor_xy=X_LAYOUT, rotor_spin=(-1.0, 1.0, -1.0, 1.0), rotor_radius=0.0231348,
    # The battery's maps (off: battery_capacity 0; with_battery("crazyflie2") switches it on).
    thrust_of_voltage=CF_THRUST_OF_VOLTAGE, motor_power=CF_MOTOR_POWER, battery_resistance=CF_BATTERY_RESISTANCE,
    battery_filter_tau=CF_COMPENSATION_TAU,
)

# -- AscTec Hummingbird: RotorS, one source for all (vehicle_data).
HUMMINGBIRD = Vehicle(
    mass=HB_MASS, arm=0.17, Jx=0.007, Jy=0.007, Jz=0.012, b=HB_B, k=0.016 * HB_B,  # moment_constant 0.016 m
    drag_lin=4.0 * math.sqrt(HB_MASS * 9.81 / (4.0 * HB_B)) * HB_ROTOR_DRAG, drag_quad=0.0,
    omega_min=0.0, omega_max=838.0, motor_tau=0.0125, motor_tau_down=0.025,
    # Rotors front (cw), left (ccw), back (cw), right (ccw): in PLUS_LAYOUT's order front, right,
    # back, left that is PLUS_SPIN.
    rotor_xy=PLUS_LAYOUT, rotor_spin=PLUS_SPIN, rotor_radius=0.1,
)

VEHICLE_PRESETS = {"x4_flyer": X4_FLYER, "crazyflie2": CRAZYFLIE2, "hummingbird": HUMMINGBIRD}

def make_vehicle(vehicle) -> Vehicle:
    """Resolve the env's ``vehicle=`` argument: a :class:`Vehicle`, a preset name, or a dict
    ``{"preset": name, field: value, ...}`` (a preset with some fields changed; without
    ``"preset"`` the fields change ``x4_flyer``), the JSON form :func:`vehicle_to_json` gives."""
    return resolve_preset("vehicle", vehicle, Vehicle, VEHICLE_PRESETS, from_dict=_vehicle_from_dict)


def _vehicle_from_dict(changes: dict) -> Vehicle:
    base = make_vehicle(changes.pop("preset", "x4_flyer"))
    unknown = sorted(set(changes) - _FIELD_NAMES)
    if unknown:
        raise ValueError(f"vehicle: unknown field(s) {unknown}; allowed: ['preset', {', '.join(map(repr, sorted(_FIELD_NAMES)))}]")
    return base.replace(**{k: _tuples(v) for k, v in changes.items()})


def _tuples(v):
    """JSON lists back to the tuples a Vehicle holds (rotor_xy, rotor_spin)."""
    return tuple(_tuples(x) for x in v) if isinstance(v, list) else v


def _lists(v):
    return [_lists(x) for x in v] if isinstance(v, (tuple, list)) else (float(v) if isinstance(v, (np.floating, np.integer)) else v)


def vehicle_to_json(vehicle: Vehicle):
    """The JSON form of a vehicle that :func:`make_vehicle` turns back into an equal one: the
    preset name, or ``{"preset": name, ...}`` with the fields that differ from the nearest preset."""
    best = None
    for name, preset in VEHICLE_PRESETS.items():
        diff = {f: _lists(getattr(vehicle, f)) for f in sorted(_FIELD_NAMES) if getattr(vehicle, f) != getattr(preset, f)}
        if not diff:
            return name
        if best is None or len(diff) < len(best[1]):
            best = (name, diff)
    return {"preset": best[0], **best[1]}


def with_motor_lag(name: str) -> Vehicle:
    """Preset ``name`` with its published motor time constants (see ``PRESET_MOTOR_LAG``)."""
    if name not in PRESET_MOTOR_LAG:
        raise ValueError(f"with_motor_lag: unknown preset {name!r}; allowed: {list(PRESET_MOTOR_LAG)}")
    return make_vehicle(name).replace(**PRESET_MOTOR_LAG[name])


def with_battery(name: str, charge: float = 1.0) -> Vehicle:
    """Preset ``name`` with its battery on, episodes starting at ``charge`` (0-1) (``PRESET_BATTERY``, :mod:`.battery`)."""
    if name not in PRESET_BATTERY:
        raise ValueError(f"with_battery: a battery needs the motors' voltage-to-thrust map, which only "
                         f"{sorted(PRESET_BATTERY)} has; got {name!r}")
    return make_vehicle(name).replace(**PRESET_BATTERY[name], battery_charge=charge)


def with_aero(vehicle: str | Vehicle, ground_effect_model: str = "single", rotor_drag_model: str = "com") -> Vehicle:
    """A vehicle with its published aerodynamics on (ground effect, rotor drag): preset
    ``vehicle`` (a name), or a :class:`Vehicle` with those of the preset it is nearest to (the
    preset :func:`vehicle_to_json` names: the one it differs from in the fewest fields).
    ``ground_effect_model`` and ``rotor_drag_model`` choose the models (see :class:`Vehicle`);
    the coefficients stay the preset's own."""
    models = {"ground_effect_model": ground_effect_model, "rotor_drag_model": rotor_drag_model}
    if isinstance(vehicle, Vehicle):
        nearest = vehicle_to_json(vehicle)
        return vehicle.replace(**PRESET_AERO[nearest if isinstance(nearest, str) else nearest["preset"]], **models)
    if not isinstance(vehicle, str) or vehicle not in PRESET_AERO:
        raise ValueError(f"with_aero: expected a preset name {sorted(PRESET_AERO)} or a quad_gym.Vehicle, "
                         f"got {vehicle!r}")
    return make_vehicle(vehicle).replace(**PRESET_AERO[vehicle], **models)


def replace_columns(vehicle: Vehicle, changes: dict) -> Vehicle:
    """``vehicle.replace`` with ``changes`` keyed by ``PARAM_NAMES`` columns: the columns of a
    tuple field (``COLUMN_GROUPS``, e.g. ``rotor_b_scale2``, ``com_x``) go into that field."""
    changes = dict(changes)
    for field_name, columns in COLUMN_GROUPS.items():
        if any(c in changes for c in columns):
            changes[field_name] = tuple(changes.pop(c, getattr(vehicle, c)) for c in columns)
    return vehicle.replace(**changes) if changes else vehicle


def pack_params(vehicles) -> np.ndarray:
    """Stack vehicles into an ``(N, NUM_PARAMS)`` float64 array for the kernels."""
    return np.stack([v.to_array() for v in vehicles]).astype(np.float64)
