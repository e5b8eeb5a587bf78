"""The inverse mixer lives in :mod:`quad_gym.mixer` (the env's ``wrench`` action mode uses it
too); this module re-exports it for controller code, with the controllers' shared last step."""


from quad_gym._jit import inlined
from quad_gym.mixer import mix, mix_numpy, mix_one  # noqa: F401


@inlined
def command_wrench(n, thrust, tx, ty, tz, p, wrench, omega):
    """Env ``n``'s commanded wrench [T, tau_x, tau_y, tau_z] into ``wrench[n]`` (before the
    mixer's saturation) and mixed into rotor speeds ``omega[n]`` (nominal vehicle ``p``);
    returns the mixer's saturation flag. The last step of every controller kernel."""
    wrench[n, 0] = thrust
    wrench[n, 1] = tx
    wrench[n, 2] = ty
    wrench[n, 3] = tz
    return mix_one(thrust, tx, ty, tz, p, omega[n])
