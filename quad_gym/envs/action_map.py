"""The env's action maps: an action in [-1, 1]^4 to rotor-speed commands per action mode, and back.

The step kernel (:mod:`quad_gym.envs.kernel`) applies :func:`action_to_omega` to the clipped, smoothed
action (the modes: :class:`quad_gym.envs.QuadAGDIEnv`'s docstring, "Action Space");
:func:`omega_to_rotor_action` inverts the ``rotors`` map for controllers that act through the env;
:func:`actions_to_omegas` is the map over a batch, for runners that call it from Python.
"""

from __future__ import annotations

from numba import njit

from .._jit import inlined
from ..mixer import mix_one
from ..vehicle import P_ARM, P_B, P_JX, P_JY, P_JZ, P_K, P_OMEGA_MAX, P_OMEGA_MIN, P_ROTOR_X, P_ROTOR_Y
from .layout import CFG_RATE_GAIN_AT, CFG_RATE_LIMIT_AT, CFG_RESIDUAL_SCALE

__all__ = ["ACTION_MODES", "MODE_ROTORS", "MODE_WRENCH", "MODE_RESIDUAL", "MODE_RESIDUAL_ACCEL", "MODE_RATES",
           "action_to_omega", "actions_to_omegas", "omega_to_rotor_action"]

MODE_ROTORS, MODE_WRENCH, MODE_RESIDUAL, MODE_RESIDUAL_ACCEL, MODE_RATES = 0, 1, 2, 3, 4
ACTION_MODES = ("rotors", "wrench", "residual", "residual_accel", "rates")


@inlined
def action_to_omega(a, mode, base, cfg, nominal, rates, out):
    """Map one clipped action to rotor-speed commands (rad/s), nominal vehicle. ``cfg`` is the
    env's settings vector (layout ``CFG_*``); ``rates`` (3,) the measured body rates, rad/s
    (read by ``"rates"`` mode only)."""
    lo = nominal[P_OMEGA_MIN]
    hi = nominal[P_OMEGA_MAX]
    if mode == MODE_ROTORS:
        for i in range(4):
            out[i] = lo + 0.5 * (a[i] + 1.0) * (hi - lo)
    elif mode == MODE_WRENCH:
        b, d, k = nominal[P_B], nominal[P_ARM], nominal[P_K]
        thrust = 0.5 * (a[0] + 1.0) * 4.0 * b * hi * hi
        txy = d * b * hi * hi
        tz = 2.0 * k * hi * hi
        # Torque scale per axis from the rotor geometry: half the summed moment arms
        # (exactly 1 for the plus layout, sqrt 2 for the X layout of the same arm).
        sx = 0.5 * (abs(nominal[P_ROTOR_Y]) + abs(nominal[P_ROTOR_Y + 1]) + abs(nominal[P_ROTOR_Y + 2])
                    + abs(nominal[P_ROTOR_Y + 3]))
        sy = 0.5 * (abs(nominal[P_ROTOR_X]) + abs(nominal[P_ROTOR_X + 1]) + abs(nominal[P_ROTOR_X + 2])
                    + abs(nominal[P_ROTOR_X + 3]))
        mix_one(thrust, a[1] * (txy * sx), a[2] * (txy * sy), a[3] * tz, nominal, out)
    elif mode == MODE_RATES:
        # Collective thrust as in "wrench"; the body-rate loop an autopilot runs innermost:
        # tau = J (K (w_cmd - w)) + w x J w with the nominal inertia, then the same mixer.
        b = nominal[P_B]
        thrust = 0.5 * (a[0] + 1.0) * 4.0 * b * hi * hi
        jx, jy, jz = nominal[P_JX], nominal[P_JY], nominal[P_JZ]
        p, q, r = rates[0], rates[1], rates[2]
        g, m = CFG_RATE_GAIN_AT, CFG_RATE_LIMIT_AT
        tx = jx * cfg[g] * (a[1] * cfg[m] - p) + (jz - jy) * q * r
        ty = jy * cfg[g + 1] * (a[2] * cfg[m + 1] - q) + (jx - jz) * r * p
        tz = jz * cfg[g + 2] * (a[3] * cfg[m + 2] - r) + (jy - jx) * p * q
        mix_one(thrust, tx, ty, tz, nominal, out)
    elif mode == MODE_RESIDUAL:
        half = 0.5 * (hi - lo) * cfg[CFG_RESIDUAL_SCALE]
        for i in range(4):
            out[i] = base[i] + half * a[i]
    else:  # MODE_RESIDUAL_ACCEL: the action went into the reference; the controller's command flies
        for i in range(4):
            out[i] = base[i]


@njit(cache=True)
def actions_to_omegas(a, mode, base, cfg, nominal, rates, out):
    """:func:`action_to_omega` for every row of ``a`` (N, 4) into ``out`` (N, 4); ``base``, ``nominal``
    and ``rates`` per row. One call per step: a Python loop over the rows paid a compiled call's
    dispatch per env (half of a wrench policy's validation step)."""
    for n in range(a.shape[0]):
        action_to_omega(a[n], mode, base[n], cfg, nominal[n], rates[n], out[n])


@njit(cache=True)
def omega_to_rotor_action(omega, nominal, out):
    """Inverse of the ``rotors`` action map (for controllers acting through the env)."""
    for n in range(omega.shape[0]):
        lo = nominal[n, P_OMEGA_MIN]
        hi = nominal[n, P_OMEGA_MAX]
        for i in range(4):
            out[n, i] = 2.0 * (omega[n, i] - lo) / (hi - lo) - 1.0
