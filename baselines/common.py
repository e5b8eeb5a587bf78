"""Controller math shared by the kernels of PID, SE(3) and AGDI (numba, inlined into each kernel).

Angle wrapping, the euler-to-rotation map, the acceleration and tilt limits, the anti-windup
integrals and the per-env vehicle terms: one definition each, so the controllers cannot drift apart
in what they mean by them. Each is ``@inlined`` (:mod:`quad_gym._jit`): the kernels compile to what they did when
the lines stood in them (the same IEEE operations in the same order).
"""

from __future__ import annotations

import math


from quad_gym._jit import inlined
from quad_gym.vehicle import P_G, P_JX, P_JY, P_JZ, P_MASS

from .mixer import command_wrench

__all__ = ["wrap_pi", "euler_to_rotmat", "limit_accel", "integrate_position_error", "clamp_integral", "vehicle_terms",
           "finish_step"]


@inlined
def wrap_pi(a):
    """Angle wrapped to (-pi, pi]."""
    return a - 2.0 * math.pi * math.floor((a + math.pi) / (2.0 * math.pi))


@inlined
def euler_to_rotmat(phi, theta, psi):
    """R = Rz(psi) Ry(theta) Rx(phi), row-major as a 9-tuple (body to world)."""
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    return (cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf,
            sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf,
            -st, ct * sf, ct * cf)


@inlined
def limit_accel(ax, ay, az, acc_xy_max, acc_z_max, tan_tilt, g):
    """Acceleration and tilt limits (see the module docstring, step 2).

    Returns the limited (ax, ay, az) and a flag, True when any limit was active.
    """
    limited = False
    if az > acc_z_max:
        az, limited = acc_z_max, True
    elif az < -acc_z_max:
        az, limited = -acc_z_max, True
    h = math.sqrt(ax * ax + ay * ay)
    hmax = acc_xy_max
    tilt_cap = (az + g) * tan_tilt
    if tilt_cap < hmax:
        hmax = tilt_cap
    if h > hmax:
        s = hmax / h
        ax *= s
        ay *= s
        limited = True
    return ax, ay, az, limited


@inlined
def integrate_position_error(s_, i0, ex, ey, ez, dt, freeze, ki_xy, ki_z, imax):
    """Position-error integral in ``s_[i0:i0+3]`` with anti-windup: frozen while ``freeze``
    (a limit or the mixer saturated), and clamped so that ``|ki * integral| <= imax``
    (zeroed where ``ki = 0``). Shared by PID and SE(3)."""
    if not freeze:
        s_[i0 + 0] += ex * dt
        s_[i0 + 1] += ey * dt
        s_[i0 + 2] += ez * dt
    clamp_integral(s_, i0, ki_xy, ki_z, imax)


@inlined
def clamp_integral(s_, i0, ki_xy, ki_z, imax):
    """Clamp the three integrals ``s_[i0:i0+3]`` (x, y and z gains ``ki_xy``, ``ki_xy``, ``ki_z``) so
    that ``|ki * integral| <= imax``; an integral whose gain is 0 is zeroed."""
    for j in range(3):
        kij = ki_z if j == 2 else ki_xy
        if kij > 0.0:
            lim = imax / kij
            v = s_[i0 + j]
            s_[i0 + j] = lim if v > lim else (-lim if v < -lim else v)
        else:
            s_[i0 + j] = 0.0


@inlined
def vehicle_terms(p_):
    """``(mass, g, Jx, Jy, Jz)`` of one env's vehicle parameter row (``quad_gym.vehicle.P_*``)."""
    return p_[P_MASS], p_[P_G], p_[P_JX], p_[P_JY], p_[P_JZ]


@inlined
def finish_step(n, thrust, tx, ty, tz, p_, s_, i_sat, i_init, wrench, omega, saturated):
    """The end of a cascaded controller's step for env ``n``: the wrench through the mixer
    (:func:`baselines.mixer.command_wrench`) into ``omega[n]``; the saturation flag in ``saturated[n]``
    and in the state's ``s_[i_sat]`` (the next step's anti-windup reads it), ``s_[i_init]`` set."""
    sat = command_wrench(n, thrust, tx, ty, tz, p_, wrench, omega)
    saturated[n] = sat
    s_[i_sat] = 1.0 if sat else 0.0
    s_[i_init] = 1.0
