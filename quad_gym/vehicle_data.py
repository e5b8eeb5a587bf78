"""The published numbers behind the vehicle presets, each with its source beside it.

:mod:`quad_gym.vehicle` builds the presets (``CRAZYFLIE2``, ``HUMMINGBIRD``) from these; the
sources are printed by :func:`vehicle_sources`; ``tests/test_vehicles.py`` checks each preset
against the cited numbers.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["vehicle_sources", "rotorpy_rotor_drag"]

# -- Crazyflie 2.0: Förster, "System Identification of the Crazyflie 2.0 Nano Quadrocopter",
# BSc thesis, ETH Zurich 2015 (doi:10.3929/ethz-b-000214143), summary table p. 57, and the
# Bitcraze firmware (bitcraze/crazyflie-firmware, platform_defaults_cf2.h, power_distribution_quadrotor.c).
CF_THRUST_OF_CMD = (5.484560e-4, 1.032633e-6, 2.130295e-11)  # N per rotor vs PWM cmd in [0, 65535], eq 3.3
CF_OMEGA_OF_CMD = (380.8359, 0.04076521)  # rad/s vs cmd (valid above cmd 1000), eq 3.4
CF_TORQUE_PER_THRUST = 0.005964552  # m: yaw torque / thrust, eq 3.5; the firmware's THRUST2TORQUE
CF_POLE, CF_POLE_TS = 0.9695404, 0.002  # cmd-to-thrust pole H2(z) at 500 Hz, eq 3.16
CF_MASS = 0.028  # kg, Förster (the firmware's CF_MASS is 0.027 for a bare 2.1)
CF_CMD_MAX = 65535.0


def cf_thrust(cmd: float) -> float:
    a0, a1, a2 = CF_THRUST_OF_CMD
    return a0 + a1 * cmd + a2 * cmd * cmd


def cf_hover_cmd(mass: float, g: float = 9.81) -> float:
    """The PWM command at which Förster's thrust map carries a quarter of the weight."""
    a0, a1, a2 = CF_THRUST_OF_CMD
    c = a0 - mass * g / 4.0
    return (-a1 + math.sqrt(a1 * a1 - 4.0 * a2 * c)) / (2.0 * a2)


# quad_gym's rotor model is T = b w^2: b matches Förster's two maps at hover (the trim every
# controller flies), omega_max is where b w^2 reaches the map's full-command thrust (the
# saturation a controller meets), so trim and thrust ceiling are both Förster's.
CF_OMEGA_HOVER = CF_OMEGA_OF_CMD[0] + CF_OMEGA_OF_CMD[1] * cf_hover_cmd(CF_MASS)
CF_B = CF_MASS * 9.81 / 4.0 / CF_OMEGA_HOVER**2
CF_ROTOR_DRAG_XY, CF_ROTOR_DRAG_Z = 9.1785e-7, 10.311e-7  # kg/rad, Förster Kaero (ch. 4)

# The battery (quad_gym.battery). Motor thrust per motor (N) against motor voltage, the firmware's
# cubic for the stock ("legacy") propellers of Förster's Crazyflie 2.0: platform_defaults_cf2.h
# (CONFIG_CRAZYFLIE_LEGACY_PROPELLERS: VMOTOR2THRUST0..3), fitted on Bitcraze's thrust stand in 2025.
CF_THRUST_OF_VOLTAGE = (-0.014830744918356092, 0.04724465241828281, -0.01847364358025878, 0.005960923942142)
#: Bitcraze's 2015 thrust-stand table, (amps, thrust g, volts) per row, 0 to 93.75 % PWM
#: (docs/functional-areas/pwm-to-thrust.md of bitcraze/crazyflie-firmware).
CF_THRUST_STAND_2015 = (
    (0.24, 0.0, 4.01), (0.37, 1.6, 3.98), (0.56, 4.8, 3.95), (0.75, 7.9, 3.92), (0.94, 10.9, 3.88),
    (1.15, 13.9, 3.84), (1.37, 17.3, 3.80), (1.59, 21.0, 3.76), (1.83, 24.4, 3.71), (2.11, 28.6, 3.67),
    (2.39, 32.8, 3.65), (2.71, 37.3, 3.62), (3.06, 41.7, 3.56), (3.46, 46.0, 3.48), (3.88, 51.9, 3.40),
    (4.44, 57.9, 3.30))
_AMPS, _GRAMS, _VOLTS = (np.array(c) for c in zip(*CF_THRUST_STAND_2015))
_GRAM = 9.80665e-3  # N
#: (P_idle W, W per N of total thrust): the least-squares line of volts x amps against thrust over
#: the table (Bitcraze: "the power vs. thrust is linear"); 1.07 W idle (electronics), 24.0 W per N.
CF_MOTOR_POWER = tuple(float(c) for c in np.polyfit(_GRAMS * _GRAM, _VOLTS * _AMPS, 1)[::-1])
#: Ohm: the table's voltage falls 0.163 V per A, the resistance of the Crazyflie's supply path (the
#: bench supply's cables, the connector, the board; Bitcraze: "the 'internal resistance' of the
#: battery is not really there but instead the resistance of the cables"). A cell adds its own: the
#: firmware's battery test passes a sag below 0.70 V at its test duty (BAT_LOADING_SAG_THRESHOLD,
#: src/config/config.h), about 0.28 Ohm at the table's 2.5 A there; randomize between the two.
CF_BATTERY_RESISTANCE = float(-np.polyfit(_AMPS, _VOLTS, 1)[0])
CF_BATTERY_CAPACITY = 0.250  # Ah: Bitcraze's "250mAh LiPo battery" datasheet, the one the Crazyflie 2.1 ships with
#: N per motor: the compensated firmware's largest thrust command (THRUST_MAX, platform_defaults_cf2.h, legacy
#: propellers; "a trade-off between consistency of thrust over all battery levels and maximum performance with a
#: full battery"): the cubic gives it down to 2.98 V. Förster's full-command thrust (omega_max) is 0.160 N.
CF_THRUST_CAP = 0.12
#: s: the compensation's low-pass of the battery voltage, b = 0.01 per 1 kHz stabilizer tick
#: (stabilizer.c, batteryCompensation): -1 ms / ln(0.99).
CF_COMPENSATION_TAU = -0.001 / math.log(0.99)


# -- AscTec Hummingbird: RotorS (ethz-asl/rotors_simulator, rotors_description/urdf/hummingbird.xacro;
# Furrer et al., "RotorS - a modular Gazebo MAV simulator framework", 2016), one source for all.
HB_B = 8.54858e-06  # N s^2, motor_constant
HB_ROTOR_DRAG = 8.06428e-05  # kg/rad, rotor_drag_coefficient (in-plane, |w| v_perp, as rotor_drag_xy)
HB_MASS = 0.68  # kg, the body link (the four 9 g rotor links are left out, as the T/W of 3.6 assumes)


#: Published motor time constants per preset (``with_motor_lag``; the Crazyflie's and the
#: Hummingbird's are their defaults already, the X-4 Flyer's paper gives none).
PRESET_MOTOR_LAG = {
    "x4_flyer": {},  # the paper gives none: ideal motors
    "crazyflie2": {"motor_tau": -CF_POLE_TS / math.log(CF_POLE)},  # 64.7 ms, Förster eq 3.16
    "hummingbird": {"motor_tau": 0.0125, "motor_tau_down": 0.025},  # RotorS
}

#: Published aerodynamic coefficients per preset (switched on by ``with_aero``).
PRESET_AERO = {
    "x4_flyer": {"ground_effect": 1.0},
    "crazyflie2": {"ground_effect": 1.0, "rotor_drag_xy": CF_ROTOR_DRAG_XY, "rotor_drag_z": CF_ROTOR_DRAG_Z,
                   "drag_lin": 0.0},
    "hummingbird": {"ground_effect": 1.0, "rotor_drag_xy": HB_ROTOR_DRAG, "drag_lin": 0.0},
}

#: The battery per preset (switched on by ``with_battery``): only the Crazyflie's motors have a
#: published voltage-to-thrust map (the maps themselves are on the preset: CRAZYFLIE2).
PRESET_BATTERY = {"crazyflie2": {"battery_capacity": CF_BATTERY_CAPACITY, "battery_thrust_cap": CF_THRUST_CAP}}


#: Where every preset number comes from.
PRESET_SOURCES = {
    "x4_flyer": (
        "mass, arm, Jx, Jy, Jz, b, k: the AGDI paper's Table I (X-4 Flyer). Rotor speed range, airframe "
        "drag: chosen here (see the module docstring). rotor_radius 0.165 m: the X-4 Flyer Mk II rotors "
        "(Pounds, Mahony & Corke, 'Modelling and control of a large quadrotor robot', Control Eng. "
        "Practice 18, 2010). Plus layout as in the paper's Fig. 1."
    ),
    "crazyflie2": (
        "Förster, 'System Identification of the Crazyflie 2.0 Nano Quadrocopter', BSc thesis, ETH Zurich "
        "2015: mass 0.028 kg; Jx, Jy, Jz = 16.571710e-6, 16.655602e-6, 29.261652e-6 kg m^2; thrust per rotor "
        "f = 2.130295e-11 c^2 + 1.032633e-6 c + 5.484560e-4 N and rotor speed w = 0.04076521 c + 380.8359 "
        "rad/s over the PWM command c (b = 1.90e-8 N s^2 matches both at hover; omega_max 2899 rad/s gives "
        "the map's 0.160 N at full command, thrust-to-weight 2.33); yaw torque 0.005964552 m per N of "
        "thrust (k = 0.005964552 b); motor lag 64.7 ms, the "
        "command-to-thrust pole 0.9695404 at 500 Hz (eq 3.16); rotor drag k_xy = 9.1785e-7, k_z = 10.311e-7 kg/rad (Kaero), linearised at hover in "
        "drag_lin, the full model in with_aero(). Bitcraze firmware (platform_defaults_cf2.h, "
        "power_distribution_quadrotor.c): arm 0.046 m, motors M1 front-right, M2 back-right, M3 back-left, "
        "M4 front-left, M1 and M3 counter-clockwise. Rotor radius 0.0231348 m: gym-pybullet-drones cf2x.urdf. "
        "omega_min 0: brushed motors stop. No rotor-acceleration limit in Förster's model (a first-order "
        "lag only): motor_accel_max 0. Battery (off unless with_battery('crazyflie2')): motor thrust against "
        "motor voltage, the firmware's cubic for the stock propellers (platform_defaults_cf2.h, "
        "VMOTOR2THRUST0..3); power 1.07 W + 24.0 W per N of thrust and supply resistance 0.163 Ohm, fitted "
        "to Bitcraze's 2015 thrust-stand table (pwm-to-thrust.md); 250 mAh, one cell (Bitcraze's battery "
        "datasheet); the compensation's voltage filter 99.5 ms (stabilizer.c, b = 0.01 at 1 kHz) and its thrust "
        "cap 0.12 N per motor (THRUST_MAX); the "
        "open-circuit voltage curve of pm_stm32f4.c."
    ),
    "hummingbird": (
        "RotorS (ethz-asl/rotors_simulator, hummingbird.xacro; Furrer et al., 'RotorS - a modular Gazebo "
        "MAV simulator framework', 2016): mass 0.68 kg, arm 0.17 m, Jx = Jy = 0.007, Jz = 0.012 kg m^2, "
        "motor_constant b = 8.54858e-6 N s^2, moment_constant 0.016 m (k = 0.016 b), max_rot_velocity 838 "
        "rad/s (thrust-to-weight 3.60), time_constant_up 0.0125 s and time_constant_down 0.025 s, rotor "
        "radius 0.1 m, rotor_drag_coefficient 8.06428e-5 kg/rad (in-plane rotor drag, linearised at hover "
        "in drag_lin, the full model in with_aero()). Plus frame: rotors front (cw), left (ccw), back (cw), "
        "right (ccw). RotorS's motor model is the first-order lag with no acceleration limit: motor_accel_max 0."
    ),
}


#: RotorPy's own rotor-drag coefficients for the two vehicles it models (Folk et al., "RotorPy: A
#: Python-based multirotor simulator with aerodynamics for education and research", 2023;
#: spencerfolk/rotorpy at 9b760b8, rotorpy/vehicles/crazyflie_params.py and hummingbird_params.py).
#: RotorPy's airframes are not quad_gym's (its Hummingbird: 0.5 kg, X frame; quad_gym's: RotorS,
#: 0.68 kg, plus frame), so :func:`with_aero` keeps each preset's own source and these are for
#: comparing with RotorPy: ``with_aero(name, rotor_drag_model="rotorpy").replace(**rotorpy_rotor_drag(name))``.
ROTORPY_ROTOR_DRAG = {
    "crazyflie2": {"rotor_drag_xy": 10.2506e-07,  # k_d, kg/rad (RotorPy cites Förster 2015)
                   "rotor_drag_z": 7.553e-07,  # k_z, kg/rad ("induced inflow coefficient")
                   "rotor_flapping": 0.0},  # k_flap, kg m/rad
    "hummingbird": {"rotor_drag_xy": 1.19e-04,  # k_d, kg/rad
                    "rotor_drag_z": 2.32e-04,  # k_z, kg/rad
                    "rotor_flapping": 0.0},  # k_flap, kg m/rad
}


def rotorpy_rotor_drag(name: str) -> dict:
    """RotorPy's rotor-drag coefficients ``{rotor_drag_xy, rotor_drag_z, rotor_flapping}`` for preset
    ``name`` (see ``ROTORPY_ROTOR_DRAG`` for the source)."""
    if name not in ROTORPY_ROTOR_DRAG:
        raise ValueError(f"rotorpy_rotor_drag: RotorPy has coefficients for {sorted(ROTORPY_ROTOR_DRAG)}, got {name!r}")
    return dict(ROTORPY_ROTOR_DRAG[name])


def vehicle_sources(name: str | None = None):
    """Where each preset's numbers come from (one preset, or all as a dict)."""
    return dict(PRESET_SOURCES) if name is None else PRESET_SOURCES[name]
