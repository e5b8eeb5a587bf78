"""The inverse mixer lives in :mod:`quad_gym.mixer` (the env's ``wrench`` action mode uses it
too); this module re-exports it for controller code."""

from quad_gym.mixer import mix, mix_numpy, mix_one  # noqa: F401
