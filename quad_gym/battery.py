"""The battery: a LiPo pack whose voltage sags under load and falls as it drains, behind the
firmware's thrust compensation (on when ``Vehicle.battery_capacity > 0``; off, the supply is ideal).

Once per control period, for each env with a battery (:func:`battery_period`, in the step kernel):

1. **Load.** The electrical power the rotors draw, from the rotor speeds at the period's start:
   ``P = P_idle + k_P sum_i b w_i^2`` (``Vehicle.motor_power = (P_idle, k_P)``). For the Crazyflie,
   a least-squares line through Bitcraze's 2015 thrust-stand table (volts times amps against thrust:
   :data:`quad_gym.vehicle_data.CF_MOTOR_POWER`), which they found linear in thrust.
2. **Terminal voltage.** Open-circuit voltage ``E(charge)`` (:data:`LIPO_OCV`, per cell, times
   ``battery_cells``) behind the internal resistance ``R``: ``V = E - R I`` with ``I = P / V``, i.e.
   ``V = (E + sqrt(E^2 - 4 R P)) / 2``. A load beyond the pack's ``E^2 / 4R`` (its maximum power)
   leaves it at ``E / 2``.
3. **Compensation.** The firmware (``motorsCompensateBatteryVoltage``, ``src/drivers/src/motors.c`` of
   bitcraze/crazyflie-firmware) asks each motor for the voltage ``v`` that gives the commanded thrust
   by the motor's cubic fit ``T(v) = c0 + c1 v + c2 v^2 + c3 v^3`` (``Vehicle.thrust_of_voltage``;
   the Crazyflie's: ``platform_defaults_cf2.h``), as the duty ``v / V_f`` of its low-passed supply
   voltage ``V_f``, capped at 1; a thrust command above ``battery_thrust_cap`` is capped first (the
   firmware's ``THRUST_MAX``, 0.12 N per motor, which the cubic reaches down to 2.98 V). The motor
   then gets ``min(v / V_f, 1) V``: the thrust ceiling ``T(V)`` as the pack sags and drains, and,
   for ``battery_filter_tau`` after a sudden sag, less than commanded (the filter: ``stabilizer.c``'s ``b = 0.01`` per 1 kHz tick, a 99.5 ms constant).
   Each rotor's command becomes the speed at which the nominal rotor gives the motor's thrust,
   ``w = sqrt(T(v) / b)`` (its thrust-coefficient spread, ``rotor_b_scale``, stays in the physics).
4. **Drain.** ``charge -= I dt / (3600 capacity)`` (capacity in Ah), never below 0.

Not modelled: the cell's own dynamics beyond ``R`` (relaxation, temperature); the firmware's
low-battery landing (3.2 V for 5 s, ``DEFAULT_BAT_LOW_VOLTAGE``): a vehicle flies on to 0 %; and
its stop of a motor asked for less than ``THRUST_MIN`` (12.8 mN, a fifth of hover's): here such a
motor gives what it is asked.
"""

from __future__ import annotations

import math

from numba import njit

from ._jit import inlined
from .envs.layout import INFO_BATTERY_CHARGE, INFO_BATTERY_VOLTAGE, STATE_ROTORS_AT
from .params import (P_B, P_BATTERY_CAPACITY, P_BATTERY_CELLS, P_BATTERY_CHARGE, P_BATTERY_FILTER_TAU,
                     P_BATTERY_RESISTANCE, P_BATTERY_THRUST_CAP, P_MOTOR_POWER, P_OMEGA_MAX, P_OMEGA_MIN,
                     P_THRUST_OF_VOLTAGE)

__all__ = ["LIPO_OCV", "BATTERY_STATE_SIZE", "open_circuit_voltage", "terminal_voltage", "motor_voltage_for",
           "battery_period", "start_batteries", "check_battery"]

#: Open-circuit voltage of one LiPo cell at 0 %, 10 %, ..., 100 % charge: the Bitcraze firmware's
#: ``LiPoTypicalChargeCurve`` (``src/hal/src/pm_stm32f4.c``) for 0-90 %, and 4.20 V at 100 % (a LiPo
#: "is supposed to be 4.2V charged", ``motors.c``). Linear between the points.
LIPO_OCV = (3.00, 3.78, 3.83, 3.87, 3.89, 3.92, 3.96, 4.00, 4.04, 4.10, 4.20)

#: Per-env battery state (``QuadBatch.battery``): charge (0-1), terminal voltage (V), the
#: compensation's filtered voltage (V), that filter's gain per control period (set at the start).
BATTERY_STATE_SIZE = 4


@inlined
def open_circuit_voltage(charge, cells):
    """``E`` (V) of ``cells`` LiPo cells in series at ``charge`` (0-1, clipped): :data:`LIPO_OCV`."""
    c = 0.0 if charge < 0.0 else (1.0 if charge > 1.0 else charge)
    k = min(int(c * 10.0), 9)
    lo, hi = LIPO_OCV[k], LIPO_OCV[k + 1]
    return cells * (lo + (hi - lo) * (c * 10.0 - k))


@inlined
def terminal_voltage(emf, resistance, power):
    """``V`` with ``V I = power`` and ``V = emf - resistance I``; ``emf / 2`` past the pack's maximum power."""
    disc = emf * emf - 4.0 * resistance * power
    return 0.5 * (emf + math.sqrt(disc)) if disc > 0.0 else 0.5 * emf


@inlined
def _thrust_at(v, c0, c1, c2, c3):
    return c0 + v * (c1 + v * (c2 + v * c3))


@inlined
def motor_voltage_for(thrust, c0, c1, c2, c3):
    """The motor voltage at which ``T(v) = thrust`` (the cubic's one real root, Cardano's formula as
    the firmware writes it; :func:`check_battery` makes the cubic increasing, so the root is unique)."""
    p = -c2 / (3.0 * c3)
    q = p * p * p + (c2 * c1 - 3.0 * c3 * (c0 - thrust)) / (6.0 * c3 * c3)
    r = c1 / (3.0 * c3)
    s = r - p * p
    root = math.sqrt(q * q + s * s * s)
    a, b = q + root, q - root
    return math.copysign(abs(a) ** (1.0 / 3.0), a) + math.copysign(abs(b) ** (1.0 / 3.0), b) + p


@inlined
def _power(p, x):
    """The electrical power (W) the rotors of vehicle ``p`` in state ``x`` draw (the module's step 1)."""
    load = 0.0
    for j in range(4):
        w = x[STATE_ROTORS_AT + j]
        load += p[P_B] * w * w
    return p[P_MOTOR_POWER] + p[P_MOTOR_POWER + 1] * load


@inlined
def battery_period(p, x, bat, dt, w_now, w_prev, both, info):
    """One control period of the battery of vehicle ``p`` (capacity > 0) in state ``x``, its state
    ``bat`` (:data:`BATTERY_STATE_SIZE`) updated in place: the rotor commands ``w_now`` (4,) (and
    ``w_prev``, if ``both``: the actuation delay's previous command) become what the compensated
    motors deliver (the module's steps 1-4); ``info`` gets the charge and the voltage."""
    b = p[P_B]
    c0, c1, c2, c3 = p[P_THRUST_OF_VOLTAGE], p[P_THRUST_OF_VOLTAGE + 1], p[P_THRUST_OF_VOLTAGE + 2], \
        p[P_THRUST_OF_VOLTAGE + 3]
    power = _power(p, x)
    volts = terminal_voltage(open_circuit_voltage(bat[0], p[P_BATTERY_CELLS]), p[P_BATTERY_RESISTANCE], power)
    gain = bat[3]
    bat[2] = volts if gain >= 1.0 else bat[2] + gain * (volts - bat[2])
    lo, hi, cap = p[P_OMEGA_MIN], p[P_OMEGA_MAX], p[P_BATTERY_THRUST_CAP]
    for k in range(2 if both else 1):
        w_row = w_now if k == 0 else w_prev
        for j in range(4):
            wc = w_row[j]
            wc = lo if wc < lo else (hi if wc > hi else wc)
            ask = b * wc * wc
            ask = cap if 0.0 < cap < ask else ask
            duty = motor_voltage_for(ask, c0, c1, c2, c3) / bat[2]
            thrust = _thrust_at((duty if duty < 1.0 else 1.0) * volts, c0, c1, c2, c3)
            w_row[j] = math.sqrt(thrust / b) if thrust > 0.0 else 0.0
    charge = bat[0] - power / volts * dt / (3600.0 * p[P_BATTERY_CAPACITY])
    bat[0] = charge if charge > 0.0 else 0.0
    bat[1] = volts
    info[INFO_BATTERY_CHARGE] = bat[0]
    info[INFO_BATTERY_VOLTAGE] = volts


@njit(cache=True)
def start_batteries(params, state, battery, info, indices, dt):
    """Envs ``indices``' new episodes: the battery at its drawn charge, under the load of the initial
    rotor speeds, and the compensation settled on that voltage (as it is after any time on it),
    its filter's gain per control period ``dt`` fixed for the episode."""
    for i in indices:
        p = params[i]
        volts = terminal_voltage(open_circuit_voltage(p[P_BATTERY_CHARGE], p[P_BATTERY_CELLS]),
                                 p[P_BATTERY_RESISTANCE], _power(p, state[i]))
        tau = p[P_BATTERY_FILTER_TAU]
        battery[i, 0] = p[P_BATTERY_CHARGE]
        battery[i, 1] = volts
        battery[i, 2] = volts
        battery[i, 3] = 1.0 if tau <= 0.0 else 1.0 - math.exp(-dt / tau)
        info[i, INFO_BATTERY_CHARGE] = p[P_BATTERY_CHARGE]
        info[i, INFO_BATTERY_VOLTAGE] = volts


def check_battery(v, number) -> None:
    """The battery fields of Vehicle ``v`` (a one-line ``ValueError`` naming the field); ``number(name,
    value)`` is the Vehicle's finite-number check (its two map tuples become tuples of floats)."""
    for name in ("thrust_of_voltage", "motor_power"):
        try:
            object.__setattr__(v, name, tuple(number(name, c) for c in getattr(v, name)))
        except TypeError:
            raise ValueError(f"Vehicle.{name} must be a tuple of numbers, got {getattr(v, name)!r}") from None
    for name in ("battery_capacity", "battery_resistance", "battery_filter_tau", "battery_thrust_cap"):
        value = getattr(v, name)
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0.0):
            raise ValueError(f"Vehicle.{name} must be a finite number >= 0, got {value!r}")
    if not (isinstance(v.battery_charge, (int, float)) and 0.0 <= v.battery_charge <= 1.0):
        raise ValueError(f"Vehicle.battery_charge must be in [0, 1] (the state of charge), got {v.battery_charge!r}")
    if v.battery_cells not in (1, 2, 3, 4, 5, 6) or isinstance(v.battery_cells, bool):
        raise ValueError(f"Vehicle.battery_cells must be an integer 1-6 (LiPo cells in series), got {v.battery_cells!r}")
    if v.battery_capacity == 0.0:
        return
    if len(v.thrust_of_voltage) != 4 or len(v.motor_power) != 2:
        raise ValueError("Vehicle.battery_capacity > 0 needs the motors' thrust_of_voltage (c0, c1, c2, c3: N per "
                         "rotor against motor volts) and motor_power (P_idle W, W per N of thrust); this vehicle "
                         f"has thrust_of_voltage={v.thrust_of_voltage!r}, motor_power={v.motor_power!r} "
                         "(the Crazyflie preset has both: with_battery('crazyflie2'))")
    c0, c1, c2, c3 = v.thrust_of_voltage
    if not (c3 > 0.0 and c2 * c2 < 3.0 * c1 * c3):
        raise ValueError(f"Vehicle.thrust_of_voltage={v.thrust_of_voltage!r} must increase with the voltage "
                         f"everywhere (c3 > 0 and c2^2 < 3 c1 c3), so that the compensation's inverse is unique")
    full = _thrust_at.py_func(open_circuit_voltage.py_func(1.0, v.battery_cells), c0, c1, c2, c3)
    if full <= 0.0 or min(v.motor_power) < 0.0:
        raise ValueError(f"Vehicle battery maps give no thrust at full charge or a negative power: "
                         f"thrust_of_voltage={v.thrust_of_voltage!r}, motor_power={v.motor_power!r}")
