"""The residual modes' reference controller: built from its spec, and computed without disturbing it.

:func:`load_controller` builds it from a registered name (:mod:`quad_gym.plugins`), a
``"module:Class"`` path or a factory, and checks it; :func:`compute_peek` computes a command
without advancing the controller's state, :func:`compute_masked` advances only some envs.
"""

from __future__ import annotations

import importlib

import numpy as np

__all__ = ["load_controller", "compute_peek", "compute_masked"]


def load_controller(spec, vehicle, dt, num_envs):
    """Build the residual mode's reference controller from a registered name (``"agdi"``,
    :mod:`quad_gym.plugins`), a ``"module:Class"`` path (given in code: files name registered
    controllers only, :func:`quad_gym.plugins.name_from_file`), or a factory. A path that is a
    registered entry point's target, legacy layer paths (written before the layers moved under ``quad_gym.``) included,
    loads through that entry point."""
    if isinstance(spec, str):
        from .. import plugins

        try:
            name = plugins.registered_name(plugins.CONTROLLERS, spec)
            if name is not None:
                factory = plugins.controller_class(name)
            elif ":" in spec:
                mod, _, attr = plugins.import_target(spec).partition(":")
                factory = getattr(importlib.import_module(mod), attr)
            else:
                factory = plugins.controller_class(spec)
        except (ImportError, AttributeError, ValueError) as e:
            raise ValueError(f"reference_controller {spec!r} could not be loaded ({e})") from None
    else:
        factory = spec
    try:
        controller = factory(vehicle=vehicle, dt=dt, num_envs=num_envs)
    except TypeError as e:
        raise ValueError(f"reference_controller {spec!r}: factory(vehicle=, dt=, num_envs=) failed ({e})") from None
    _check_controller(spec, controller, vehicle, num_envs)
    return controller


def _check_controller(spec, controller, vehicle, num_envs) -> None:
    """A residual mode's base command must exist and be (N, 4) finite rotor speeds: probed
    once at construction on hover states (the env resets the controller at every reset)."""
    if not (callable(getattr(controller, "compute", None)) and callable(getattr(controller, "reset", None))):
        raise ValueError(f"reference_controller {spec!r} must build an object with reset(mask) and "
                         f"compute(measured, reference), got {controller!r}")
    hover = np.zeros((num_envs, 12))
    hover[:, 2] = 1.0
    mask = np.ones(num_envs, dtype=np.bool_)
    controller.reset(mask)
    out = controller.compute(hover.copy(), hover.copy())
    controller.reset(mask)
    shape = np.shape(out)
    if shape != (num_envs, 4) or not np.all(np.isfinite(np.asarray(out, dtype=np.float64))):
        raise ValueError(f"reference_controller {spec!r}: compute() must return finite rotor speeds of shape "
                         f"({num_envs}, 4), got {'shape ' + str(shape) if shape != (num_envs, 4) else out!r}")


def _per_env_arrays(controller, n) -> dict:
    return {k: v for k, v in vars(controller).items() if isinstance(v, np.ndarray) and v.shape[:1] == (n,)}


def compute_peek(controller, measured, reference) -> np.ndarray:
    """``controller.compute`` without side effects: a copy of the command, with every
    per-env array attribute of the controller (states, diagnostics, outputs) restored."""
    saved = {k: v.copy() for k, v in _per_env_arrays(controller, measured.shape[0]).items()}
    out = np.array(controller.compute(measured, reference), dtype=np.float64)
    for k, v in saved.items():
        getattr(controller, k)[...] = v
    return out


def compute_masked(controller, measured, reference, mask):
    """``controller.compute`` for the envs where ``mask`` is True only.

    Every per-env array attribute of the controller (leading axis N: internal states,
    diagnostics, outputs) keeps its old rows where ``mask`` is False, so envs that start
    a new episode mid-batch get their first command without advancing the others'
    controllers twice. A controller may provide its own ``compute_masked`` instead.
    """
    own = getattr(controller, "compute_masked", None)
    if own is not None:
        return own(measured, reference, mask)
    n = mask.shape[0]
    keep = ~mask
    saved = {k: v[keep].copy() for k, v in _per_env_arrays(controller, n).items()}
    out = controller.compute(measured, reference)
    for k, v in saved.items():
        getattr(controller, k)[keep] = v
    return out
