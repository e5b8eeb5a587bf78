"""The env's keyword arguments in a JSON form it accepts back, for ``env.spec``.

Gymnasium recreates an env from its spec (``gym.make(env.spec)``) and serialises the spec
(``spec.to_json()``, which runs ``dataclasses.asdict`` and ``json.dumps`` over the kwargs).
Spec objects do not survive that (a ``TaskSpec`` loses its task type, a ``Randomization``
cannot be deep-copied, a ``Vehicle`` comes back a dict, an ``AutoresetMode`` is not JSON),
so both envs keep in ``spec.kwargs`` the equivalent plain form of each argument:

* ``vehicle``: a preset name or ``{"preset": name, field: value, ...}``;
* ``task`` (a ``TaskSpec``): its name, with its options in ``task_options``;
* ``wind`` (a ``WindSpec``): the dict of its fields; ``randomize`` (a ``Randomization``):
  ``{param: [lo, hi]}``;
* ``reference_controller`` (a class or function): ``"module:qualname"`` when importable;
* ``autoreset_mode``: its value string; numpy scalars: Python numbers; tuples: lists.

Values already in plain form are kept as given.
"""

from __future__ import annotations

import dataclasses
import importlib

import numpy as np

from ..randomization import Randomization
from ..tasks import TaskSpec, make_task
from ..vehicle import Vehicle, vehicle_to_json
from ..wind import WindSpec

__all__ = ["json_kwargs", "JsonSpec"]


def _plain(v):
    if isinstance(v, (np.floating, np.integer, np.bool_)):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, (tuple, list)):
        return [_plain(x) for x in v]
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    return v


def _importable_name(obj):
    """``"module:qualname"`` if that path imports back to ``obj``, else None."""
    mod, qual = getattr(obj, "__module__", None), getattr(obj, "__qualname__", "")
    if not mod or "<" in qual:
        return None
    try:
        found = importlib.import_module(mod)
        for part in qual.split("."):
            found = getattr(found, part)
    except (ImportError, AttributeError):
        return None
    return f"{mod}:{qual}" if found is obj else None


def json_kwargs(kwargs: dict) -> dict:
    """``kwargs`` with every spec object replaced by its plain, JSON-able equivalent."""
    out = dict(kwargs)
    task = out.get("task")
    if isinstance(task, TaskSpec):
        task = make_task(task, **dict(out.get("task_options") or {}))  # the task the env flies
        options = task.options()
        # A duration the task derives from its other options (waypoints) is left out, so
        # that it is derived again, as in the original.
        rest = {k: v for k, v in options.items() if k != "duration"}
        if make_task(task.name, **rest).duration == task.duration:
            options = rest
        out["task"] = task.name
        out["task_options"] = _plain(options)
    if isinstance(out.get("vehicle"), Vehicle):
        out["vehicle"] = vehicle_to_json(out["vehicle"])
    if isinstance(out.get("wind"), WindSpec):
        out["wind"] = _plain(dataclasses.asdict(out["wind"]))
    if isinstance(out.get("randomize"), Randomization):
        out["randomize"] = out["randomize"].as_dict()
    rc = out.get("reference_controller")
    if rc is not None and not isinstance(rc, str):
        out["reference_controller"] = _importable_name(rc) or rc
    mode = out.get("autoreset_mode")
    if mode is not None and hasattr(mode, "value"):
        out["autoreset_mode"] = mode.value
    return {k: (v if k in ("reference_controller",) else _plain(v)) for k, v in out.items()}


class JsonSpec:
    """Mixin of both envs: the spec Gymnasium sets after construction keeps its kwargs in
    plain JSON form, so ``gym.make(env.spec)`` and ``spec.to_json()`` round-trip every argument."""

    _spec = None

    @property
    def spec(self):
        return self._spec

    @spec.setter
    def spec(self, value):
        self._spec = value if value is None else dataclasses.replace(value, kwargs=json_kwargs(value.kwargs))
