"""The batched physics kernels: :func:`advance_block` and its variants, 16 vehicles at a time.

A block of vehicles is transposed into a buffer of constant shape, so that the loop over its
vehicles compiles to SIMD code; each vehicle's arithmetic is :func:`quad_gym.dynamics._advance_one`'s,
bit for bit (the equations and their sources: :mod:`quad_gym.dynamics`). The ``_plain`` variants are
compiled without the optional physics (:data:`OPTIONAL_PHYSICS`), for envs whose plants cannot
have it; the ``_delayed`` ones switch commands and take samples between substeps (latency).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .dynamics import (_AER, _MOTOR_STAGES, _RK4_SUBSTEP, _ROT, _VEH, STATE_SIZE, _aero, _cases, _has_options,
                       _inlined, _motor_decay, _rotor_extras, _vehicle)
from .vehicle import (PARAM_NAMES, P_COM, P_FLAPPING, P_GROUND_EFFECT, P_MOTOR_ACCEL_MAX, P_MOTOR_TAU, P_MOTOR_TAU_DOWN,
                      P_OMEGA_MAX, P_OMEGA_MIN, P_ROT_DAMPING, P_ROTOR_B_SCALE, P_ROTOR_DRAG_XY, P_ROTOR_DRAG_Z)

__all__ = ["BLOCK", "advance_block", "advance_block_plain", "advance_block_delayed", "advance_block_delayed_plain",
           "OPTIONAL_PHYSICS", "needs_optional_physics"]

#: Vehicles per SIMD block of :func:`advance_block`, and the rows of its buffer (state,
#: saturated commands, wind, vehicle tuple, aero tuple, motor decays, rotor extras, the rotor
#: speeds at the RK4 stages of a substep with the optional physics), one column per vehicle.
BLOCK = 16
_B_WC = 17
_B_WIND = 21
_B_VEH = 24
_B_AERO = _B_VEH + _VEH
_B_DECAY = _B_AERO + _AER
_B_ROT = _B_DECAY + 6
_B_STAGES = _B_ROT + _ROT
_B_AIRBORNE = _B_STAGES + 12  # 1.0 once the vehicle has been above the airborne height
_B_CRASH = _B_AIRBORNE + 1  # 1.0 once it touched the ground after that, in any substep
_BLOCK_ROWS = _B_CRASH + 1


@_cases
def _BLOCK_SUBSTEPS(aero):
    _motor_stages = _MOTOR_STAGES[aero]
    _rk4_substep = _RK4_SUBSTEP[aero]
    @_inlined
    def _block_substeps(buf, count, dt, substeps, airborne_height):
        """``substeps`` RK4 steps of the block in ``buf`` (the SIMD loop over its vehicles),
        tracking take-off and touchdown at every substep (rows ``_B_AIRBORNE``, ``_B_CRASH``).
        With ``aero`` the motors' stage speeds are computed in a loop of their own first (rows
        ``_B_STAGES``): the acceleration limit's branches and exponentials stay out of the big loop,
        which keeps its compile time near that of the code without them."""
        for _ in range(substeps):
            if aero:
                for i in range(count):
                    w0 = (buf[13, i], buf[14, i], buf[15, i], buf[16, i])
                    wc = (buf[_B_WC, i], buf[_B_WC + 1, i], buf[_B_WC + 2, i], buf[_B_WC + 3, i])
                    o = _B_DECAY
                    e = (buf[o, i], buf[o + 1, i], buf[o + 2, i], buf[o + 3, i], buf[o + 4, i], buf[o + 5, i])
                    o = _B_ROT
                    vr = (buf[o, i], buf[o + 1, i], buf[o + 2, i], buf[o + 3, i], buf[o + 4, i], buf[o + 5, i],
                          buf[o + 6, i], buf[o + 7, i], buf[o + 8, i], buf[o + 9, i], buf[o + 10, i], buf[o + 11, i])
                    wa, wb, wd = _motor_stages(w0, wc, e, vr, dt)
                    o = _B_STAGES
                    buf[o, i], buf[o + 1, i], buf[o + 2, i], buf[o + 3, i] = wa
                    buf[o + 4, i], buf[o + 5, i], buf[o + 6, i], buf[o + 7, i] = wb
                    buf[o + 8, i], buf[o + 9, i], buf[o + 10, i], buf[o + 11, i] = wd
            for i in range(count):
                x = (buf[0, i], buf[1, i], buf[2, i], buf[3, i], buf[4, i], buf[5, i], buf[6, i], buf[7, i], buf[8, i],
                     buf[9, i], buf[10, i], buf[11, i], buf[12, i], buf[13, i], buf[14, i], buf[15, i], buf[16, i])
                wc = (buf[_B_WC, i], buf[_B_WC + 1, i], buf[_B_WC + 2, i], buf[_B_WC + 3, i])
                w = (buf[_B_WIND, i], buf[_B_WIND + 1, i], buf[_B_WIND + 2, i])
                o = _B_VEH
                v = (buf[o, i], buf[o + 1, i], buf[o + 2, i], buf[o + 3, i], buf[o + 4, i], buf[o + 5, i], buf[o + 6, i],
                     buf[o + 7, i], buf[o + 8, i], buf[o + 9, i], buf[o + 10, i], buf[o + 11, i], buf[o + 12, i],
                     buf[o + 13, i], buf[o + 14, i], buf[o + 15, i], buf[o + 16, i], buf[o + 17, i], buf[o + 18, i],
                     buf[o + 19, i], buf[o + 20, i], buf[o + 21, i])
                o = _B_AERO
                va = (buf[o, i], buf[o + 1, i], buf[o + 2, i], buf[o + 3, i], buf[o + 4, i], buf[o + 5, i], buf[o + 6, i],
                      buf[o + 7, i], buf[o + 8, i], buf[o + 9, i], buf[o + 10, i], buf[o + 11, i], buf[o + 12, i],
                      buf[o + 13, i], buf[o + 14, i], buf[o + 15, i], buf[o + 16, i], buf[o + 17, i], buf[o + 18, i])
                o = _B_DECAY
                e = (buf[o, i], buf[o + 1, i], buf[o + 2, i], buf[o + 3, i], buf[o + 4, i], buf[o + 5, i])
                o = _B_ROT
                vr = (buf[o, i], buf[o + 1, i], buf[o + 2, i], buf[o + 3, i], buf[o + 4, i], buf[o + 5, i],
                      buf[o + 6, i], buf[o + 7, i], buf[o + 8, i], buf[o + 9, i], buf[o + 10, i], buf[o + 11, i])
                if aero:
                    o = _B_STAGES
                    wa = (buf[o, i], buf[o + 1, i], buf[o + 2, i], buf[o + 3, i])
                    wb = (buf[o + 4, i], buf[o + 5, i], buf[o + 6, i], buf[o + 7, i])
                    wd = (buf[o + 8, i], buf[o + 9, i], buf[o + 10, i], buf[o + 11, i])
                else:
                    wa, wb, wd = _motor_stages((x[13], x[14], x[15], x[16]), wc, e, vr, dt)
                y, contact = _rk4_substep(x, wa, wb, wd, w, v, va, vr, dt)
                up = buf[_B_AIRBORNE, i]
                buf[_B_CRASH, i] = 1.0 if (contact and up > 0.0) else buf[_B_CRASH, i]
                buf[_B_AIRBORNE, i] = 1.0 if y[2] > airborne_height else up
                buf[0, i], buf[1, i], buf[2, i], buf[3, i], buf[4, i], buf[5, i] = y[0], y[1], y[2], y[3], y[4], y[5]
                buf[6, i], buf[7, i], buf[8, i], buf[9, i], buf[10, i], buf[11, i] = y[6], y[7], y[8], y[9], y[10], y[11]
                buf[12, i], buf[13, i], buf[14, i], buf[15, i], buf[16, i] = y[12], y[13], y[14], y[15], y[16]
    return _block_substeps


# The two cases by name, for the kernels (numba resolves globals, not dictionary lookups).
_block_substeps_plain, _block_substeps_options = _BLOCK_SUBSTEPS[False], _BLOCK_SUBSTEPS[True]


@_inlined
def _load_block(buf, state, params, start, count, wind, dt, airborne):
    """Transpose vehicles ``start .. start + count - 1`` (state, wind, vehicle, aero and
    rotor-extras tuples, motor decays, take-off flag) into the block buffer; True if any of
    them has optional aerodynamics or rotor extras (only then are the aero and rotor-extras
    tuples loaded: the code without them never reads them). The rotor commands are loaded by
    :func:`_saturate_command`."""
    aero = False
    for i in range(count):
        n = start + i
        p = params[n]
        for j in range(STATE_SIZE):
            buf[j, i] = state[n, j]
        for j in range(3):
            buf[_B_WIND + j, i] = wind[i, j]
        v = _vehicle(p)
        for j in range(_VEH):
            buf[_B_VEH + j, i] = v[j]
        aero |= _has_options(p)
        tau_m, tau_d = p[P_MOTOR_TAU], p[P_MOTOR_TAU_DOWN]
        buf[_B_DECAY, i] = _motor_decay(0.0, tau_m)
        buf[_B_DECAY + 1, i] = _motor_decay(0.5 * dt, tau_m)
        buf[_B_DECAY + 2, i] = _motor_decay(dt, tau_m)
        buf[_B_DECAY + 3, i] = _motor_decay(0.0, tau_d)
        buf[_B_DECAY + 4, i] = _motor_decay(0.5 * dt, tau_d)
        buf[_B_DECAY + 5, i] = _motor_decay(dt, tau_d)
        buf[_B_AIRBORNE, i] = 1.0 if airborne[n] else 0.0
        buf[_B_CRASH, i] = 0.0
    if aero:  # only a block that flies the optional physics reads these, its default vehicles' too
        for i in range(count):
            va = _aero(params[start + i])
            for j in range(_AER):
                buf[_B_AERO + j, i] = va[j]
            vr = _rotor_extras(params[start + i])
            for j in range(_ROT):
                buf[_B_ROT + j, i] = vr[j]
    return aero


@_inlined
def _saturate_command(buf, i, p, wcmd):
    """Block vehicle ``i``'s rotor command ``wcmd`` (4,), saturated to its motors' range."""
    lo, hi = p[P_OMEGA_MIN], p[P_OMEGA_MAX]
    for j in range(4):
        c = wcmd[j]
        buf[_B_WC + j, i] = lo if c < lo else (hi if c > hi else c)


@_inlined
def _store_block(buf, state, start, count, airborne, crashed):
    """The block buffer's states and flags back into the batch."""
    for i in range(count):
        for j in range(STATE_SIZE):
            state[start + i, j] = buf[j, i]
        airborne[start + i] = buf[_B_AIRBORNE, i] > 0.0
        crashed[i] = buf[_B_CRASH, i] > 0.0


def _make_advance_block(options):
    """:func:`advance_block` (``options``: any vehicle) or :func:`advance_block_plain` (vehicles
    without optional physics only; ``options`` is a compile-time constant, so numba compiles
    only the physics the case flies)."""

    @njit(cache=True, error_model="numpy")
    def advance_block(state, params, start, count, wcmd, wind, dt, substeps, airborne, airborne_height, crashed):
        """:func:`_advance_one` for vehicles ``start .. start + count - 1`` (``count <= BLOCK``),
        bit for bit, a block at a time: the block is transposed into a buffer of constant
        shape so that the loop over its vehicles compiles to SIMD code (several times faster).
        A block without optional aerodynamics or rotor extras runs the code compiled without them.
        ``wcmd`` (>= count, 4) and ``wind`` (>= count, 3) are indexed from 0 for the block.
        Ground contact is checked at every substep: ``airborne`` (N,) bool becomes True once a
        vehicle is above ``airborne_height`` (m) and ``crashed[i]`` (>= count,) says whether
        block vehicle ``i`` touched the ground after that in any substep of this call (an
        impact and lift-off inside one control period is still a crash).
        ``error_model="numpy"``: a zero divisor (impossible for a valid vehicle and a unit
        quaternion) would give inf/NaN here instead of raising ``ZeroDivisionError``.
        """
        buf = np.empty((_BLOCK_ROWS, BLOCK))
        aero = _load_block(buf, state, params, start, count, wind, dt, airborne)
        if aero and not options:
            raise ValueError(_PLAIN_ERROR)
        for i in range(count):
            _saturate_command(buf, i, params[start + i], wcmd[i])
        if options:  # (a compile-time constant: the plain kernel has no code for the optional physics)
            if aero:
                _block_substeps_options(buf, count, dt, substeps, airborne_height)
            else:
                _block_substeps_plain(buf, count, dt, substeps, airborne_height)
        else:
            _block_substeps_plain(buf, count, dt, substeps, airborne_height)
        _store_block(buf, state, start, count, airborne, crashed)

    return advance_block


def _make_advance_block_delayed(options):
    """:func:`advance_block_delayed` or :func:`advance_block_delayed_plain` (see
    :func:`_make_advance_block`)."""

    @njit(cache=True, error_model="numpy")
    def advance_block_delayed(state, params, start, count, wcmd_prev, wcmd, switch, sample_at, sample, wind, dt,
                              substeps, airborne, airborne_height, crashed, imu_samples, imu_every):
        """:func:`advance_block` with latency: vehicle ``start + i`` flies ``wcmd_prev[i]`` for
        its first ``switch[i]`` substeps, then ``wcmd[i]``; its rigid-body state (the first 13
        entries) after ``sample_at[i]`` substeps (1..substeps) is written to ``sample[i]``, and
        with ``imu_every`` > 0 its velocity, quaternion and rates after every ``imu_every``-th
        substep to ``imu_samples[start + i]`` (the IMU's samples, :func:`quad_gym.sensors.imu_sample_rate`).

        The block runs one substep at a time through the same SIMD loop as
        :func:`advance_block` (so the same bits per substep); between substeps a short scalar
        loop switches commands and takes the samples."""
        buf = np.empty((_BLOCK_ROWS, BLOCK))
        aero = _load_block(buf, state, params, start, count, wind, dt, airborne)
        if aero and not options:
            raise ValueError(_PLAIN_ERROR)
        for j in range(substeps):
            for i in range(count):
                if j == 0 or j == switch[i]:
                    _saturate_command(buf, i, params[start + i], wcmd_prev[i] if j < switch[i] else wcmd[i])
            if options:
                if aero:
                    _block_substeps_options(buf, count, dt, 1, airborne_height)
                else:
                    _block_substeps_plain(buf, count, dt, 1, airborne_height)
            else:
                _block_substeps_plain(buf, count, dt, 1, airborne_height)
            for i in range(count):
                if j + 1 == sample_at[i]:
                    for r in range(13):
                        sample[i, r] = buf[r, i]
            if imu_every > 0 and (j + 1) % imu_every == 0:
                at = (j + 1) // imu_every - 1
                for i in range(count):
                    for r in range(10):
                        imu_samples[start + i, at, r] = buf[3 + r, i]
        _store_block(buf, state, start, count, airborne, crashed)

    return advance_block_delayed


_PLAIN_ERROR = ("advance_block_plain: a vehicle with optional physics (OPTIONAL_PHYSICS) reached the kernel "
                "compiled without it; use advance_block")
#: The block physics for any vehicle, and the ``_plain`` twins for vehicles without optional
#: physics (:func:`needs_optional_physics` False), which compile to about half the code (the
#: step kernel of an env whose plants cannot have it uses them; a vehicle with it raises there).
advance_block = _make_advance_block(True)
advance_block_plain = _make_advance_block(False)
advance_block_delayed = _make_advance_block_delayed(True)
advance_block_delayed_plain = _make_advance_block_delayed(False)

_OPTIONAL_COLUMNS = (P_GROUND_EFFECT, P_ROTOR_DRAG_XY, P_ROTOR_DRAG_Z, P_ROT_DAMPING, P_FLAPPING, P_ROTOR_B_SCALE,
                     P_ROTOR_B_SCALE + 1, P_ROTOR_B_SCALE + 2, P_ROTOR_B_SCALE + 3, P_COM, P_COM + 1, P_MOTOR_ACCEL_MAX)
#: The parameters whose values other than their neutral ones need the optional physics (the
#: columns :func:`_has_options` reads; the neutral value is 1 for the rotor scales, else 0).
OPTIONAL_PHYSICS = tuple(PARAM_NAMES[c] for c in _OPTIONAL_COLUMNS)
_NEUTRAL = np.array([0.0] * 5 + [1.0] * 4 + [0.0] * 3)


def needs_optional_physics(params) -> bool:
    """Whether any row of ``params`` (..., NUM_PARAMS) is a vehicle the ``_plain`` kernels cannot fly
    (numpy; the same test as the kernels' :func:`_has_options`)."""
    cols = np.asarray(params, dtype=np.float64)[..., list(_OPTIONAL_COLUMNS)]
    return bool(np.any(cols != _NEUTRAL))
