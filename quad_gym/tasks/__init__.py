"""Named tasks: a reference that gives position, velocity, acceleration and yaw at any time.

A task is described by a validated, immutable :class:`TaskSpec` (``make_task("helix")``).
Per episode, :meth:`TaskSpec.sample_params` packs it into a fixed-length float64 vector
``tp`` of ``TASK_PARAM_SIZE`` entries (``tp[TASK_TYPE]`` = task type id). The ``@njit`` kernel
:func:`reference` evaluates the reference at any time ``t >= 0`` from ``tp`` alone, with
no allocation, so an environment can hold one row of ``tp`` per sub-environment and call
:func:`reference_batch`.

Reference layout (``docs/conventions.md``, columns in :class:`R`), world frame, z up::

    0-2  position      m        3-5  velocity   m/s      6-8  acceleration  m/s^2
    9    yaw  rad, in (-pi, pi]  10  yaw rate rad/s       11   yaw acceleration rad/s^2

Velocity and acceleration are the exact time derivatives of position (closed form), and
position is at least C2 everywhere (no step, no kink, no acceleration jump), so a
controller's feed-forward terms are consistent. Yaw rate and yaw acceleration are the
derivatives of the *unwrapped* yaw; the yaw itself is reported wrapped to (-pi, pi] like
the Euler angles of the measured state, so a controller must wrap its yaw error.

The tasks, one module each (its spec, its parameter layout, its ``reference_kernel``):
``hover`` (:mod:`.hover`, 10 s), ``waypoints`` (:mod:`.waypoints`, scenario A of the
paper, 31.75 s), ``helix`` (:mod:`.helix`, scenario B, 100 s) and ``random``
(:mod:`.random`, 20 s); each module's docstring describes its task and every option.

Adding a task: a module here with a frozen ``TaskSpec`` subclass (``name``, ``type_id``
= the next id, its options validated in ``__post_init__``, ``_default_duration``,
``_fill`` writing its parameters after ``TASK_BODY_AT``) and an ``@njit``
``reference_kernel(tp, t, out)``; then register it below: its module in ``_MODULES`` and
its branch in :func:`reference` (numba needs the switch spelled out to inline each
kernel). ``tests/test_tasks.py`` has the checks to copy (exact derivatives, bounds).
"""

from __future__ import annotations

import dataclasses

import numpy as np
from numba import njit

from ..envs.layout import REF_ACC, REF_POS, REF_SIZE, REF_VEL, REF_YAW, REF_YAW_ACC, REF_YAW_RATE, TASK_PARAM_SIZE, TASK_TYPE
from . import helix, hover, random, waypoints
from ._common import TaskSpec
from .helix import HelixTask
from .hover import HoverTask
from .random import RandomTask
from .waypoints import MAX_WAYPOINTS, WaypointsTask

__all__ = [
    "TASK_NAMES",
    "TASK_PARAM_SIZE",
    "MAX_WAYPOINTS",
    "R",
    "TaskSpec",
    "HoverTask",
    "WaypointsTask",
    "HelixTask",
    "RandomTask",
    "make_task",
    "waypoint_schedule",
    "reference",
    "reference_batch",
    "reference_trajectory",
]

# -- the registry: one entry per task module, in type-id order ----------------------------
_MODULES = (hover, waypoints, helix, random)

_TASK_CLASSES = {}
for _module in _MODULES:
    _cls = next(v for v in vars(_module).values()
                if isinstance(v, type) and issubclass(v, TaskSpec) and v is not TaskSpec and v.name == _module.NAME)
    if _cls.type_id != len(_TASK_CLASSES):
        raise RuntimeError(f"task {_cls.name!r}: type_id {_cls.type_id} must be its position {len(_TASK_CLASSES)}")
    _TASK_CLASSES[_cls.name] = _cls

TASK_NAMES = tuple(_TASK_CLASSES)
HOVER_ID, WAYPOINTS_ID, HELIX_ID, RANDOM_ID = (HoverTask.type_id, WaypointsTask.type_id, HelixTask.type_id,
                                               RandomTask.type_id)


class R:
    """Column indices of the 12-vector reference (``ref[:, R.POS]``...), for Python code;
    the layout is ``REF_*`` of :mod:`quad_gym.envs.layout`."""

    POS = REF_POS
    VEL = REF_VEL
    ACC = REF_ACC
    YAW = REF_YAW
    YAW_RATE = REF_YAW_RATE
    YAW_ACC = REF_YAW_ACC


def make_task(task, **options) -> TaskSpec:
    """A validated :class:`TaskSpec` from a name in ``TASK_NAMES`` (or a spec) and options.

    ``make_task("waypoints", max_speed=1.5)``; ``make_task(spec, hold=5.0)`` returns a
    modified copy. Unknown names or options and out-of-range values raise ``ValueError``.
    """
    if isinstance(task, TaskSpec):
        return task.replace(**options) if options else task
    if not isinstance(task, str) or task not in _TASK_CLASSES:
        raise ValueError(f"unknown task {task!r}; known tasks: {list(TASK_NAMES)}")
    cls = _TASK_CLASSES[task]
    allowed = [f.name for f in dataclasses.fields(cls)]
    unknown = sorted(set(options) - set(allowed))
    if unknown:
        raise ValueError(f"unknown option(s) {unknown} for task {task!r}; allowed: {allowed}")
    return cls(**options)


def waypoint_schedule(spec) -> list:
    """``[(xyz, t_arrive, t_leave), ...]`` for a waypoints task (name or spec).

    ``xyz`` is a tuple of floats; the reference equals the waypoint (at rest) for
    ``t_arrive <= t <= t_leave``. The first entry is the start (``t_arrive = 0``).
    """
    spec = make_task(spec)
    if not isinstance(spec, WaypointsTask):
        raise ValueError(f"waypoint_schedule needs a 'waypoints' task, got {spec.name!r}")
    return waypoints.schedule(spec)


# ---------------------------------------------------------------------------
# Kernels
# ---------------------------------------------------------------------------
@njit(cache=True)
def reference(tp, t, out):
    """Write the 12-vector reference (``REF_*`` layout) at time ``t >= 0`` s into ``out``.

    ``tp`` is a parameter vector from :meth:`TaskSpec.sample_params`. No allocation.
    An unknown type id writes NaN.
    """
    kind = int(tp[TASK_TYPE])
    if kind == HOVER_ID:
        hover.reference_kernel(tp, t, out)
    elif kind == WAYPOINTS_ID:
        waypoints.reference_kernel(tp, t, out)
    elif kind == HELIX_ID:
        helix.reference_kernel(tp, t, out)
    elif kind == RANDOM_ID:
        random.reference_kernel(tp, t, out)
    else:
        for i in range(REF_SIZE):
            out[i] = np.nan


@njit(cache=True)
def reference_batch(tps, t, out):
    """``out[i] = reference(tps[i], t[i])`` for ``tps (N, TASK_PARAM_SIZE)``, ``t (N,)``."""
    for i in range(tps.shape[0]):
        reference(tps[i], t[i], out[i])


@njit(cache=True)
def _reference_times(tp, times, out):
    for i in range(times.shape[0]):
        reference(tp, times[i], out[i])


def reference_trajectory(tp, times) -> np.ndarray:
    """Convenience (allocating): the reference of one episode at many times, ``(len(times), 12)``."""
    tp = np.ascontiguousarray(tp, dtype=np.float64)
    times = np.ascontiguousarray(np.atleast_1d(times), dtype=np.float64)
    out = np.empty((times.shape[0], REF_SIZE), dtype=np.float64)
    _reference_times(tp, times, out)
    return out
