"""The env classes of the per-task IDs (``QuadAGDI-Hover-v0``, ...; :mod:`quad_gym.envs`).

Each is ``QuadAGDIEnv`` / ``QuadAGDIVectorEnv`` with its task fixed: ``task=`` may only
repeat it (a name or a ``TaskSpec`` of that task; options go in ``task_options``).
"""

from __future__ import annotations

from .quad_env import QuadAGDIEnv
from .vector_env import QuadAGDIVectorEnv

__all__ = ["QuadAGDIHoverEnv", "QuadAGDIWaypointsEnv", "QuadAGDIHelixEnv", "QuadAGDIRandomEnv",
           "QuadAGDIHoverVectorEnv", "QuadAGDIWaypointsVectorEnv", "QuadAGDIHelixVectorEnv",
           "QuadAGDIRandomVectorEnv", "checked_task"]


def checked_task(env_id: str, task_name: str, task):
    """``task`` if it is ``task_name`` (or None: then ``task_name``); else a ValueError naming the ID."""
    if task is None:
        return task_name
    given = task if isinstance(task, str) else getattr(task, "name", None)
    if given != task_name:
        raise ValueError(f"{env_id} flies task {task_name!r}, got task={task!r}: use QuadAGDI-v0 with task=... "
                         f"or that task's own ID")
    return task


def _single(task_name: str):
    env_id = f"QuadAGDI-{task_name.capitalize()}-v0"

    class Env(QuadAGDIEnv):
        __doc__ = f"``{env_id}``: :class:`QuadAGDIEnv` with ``task={task_name!r}`` (see its docstring)."

        def __init__(self, render_mode=None, task=None, **kwargs):
            super().__init__(render_mode=render_mode, task=checked_task(env_id, task_name, task), **kwargs)

    Env.__name__ = Env.__qualname__ = f"QuadAGDI{task_name.capitalize()}Env"
    return Env


def _vector(task_name: str):
    env_id = f"QuadAGDI-{task_name.capitalize()}-v0"

    class VectorEnv(QuadAGDIVectorEnv):
        __doc__ = f"``{env_id}``'s vector env: :class:`QuadAGDIVectorEnv` with ``task={task_name!r}``."

        def __init__(self, num_envs=1, *args, task=None, **kwargs):
            super().__init__(num_envs, *args, task=checked_task(env_id, task_name, task), **kwargs)

    VectorEnv.__name__ = VectorEnv.__qualname__ = f"QuadAGDI{task_name.capitalize()}VectorEnv"
    return VectorEnv


QuadAGDIHoverEnv, QuadAGDIHoverVectorEnv = _single("hover"), _vector("hover")
QuadAGDIWaypointsEnv, QuadAGDIWaypointsVectorEnv = _single("waypoints"), _vector("waypoints")
QuadAGDIHelixEnv, QuadAGDIHelixVectorEnv = _single("helix"), _vector("helix")
QuadAGDIRandomEnv, QuadAGDIRandomVectorEnv = _single("random"), _vector("random")
