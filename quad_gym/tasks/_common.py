"""What every task shares: the spec base class, option validation, and the smooth-profile
kernels (quintic, start-from-rest time warp, angle wrap)."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from .._jit import inlined
from ..envs.layout import TASK_BODY_AT, TASK_PARAM_SIZE, TASK_TYPE

__all__ = ["TaskSpec", "TASK_BODY_AT", "TASK_PARAM_SIZE", "TASK_TYPE"]

# Quintic profile s(u) = 10u^3 - 15u^4 + 6u^5: peak s' and |s''|.
QUINTIC_PEAK_VEL = 15.0 / 8.0
QUINTIC_PEAK_ACC = 10.0 / math.sqrt(3.0)


# ---------------------------------------------------------------------------
# Validation helpers
# ---------------------------------------------------------------------------
def is_real(value) -> bool:
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)


def check(owner: str, name: str, value, *, low=None, low_open=False, high=None) -> float:
    """Return ``float(value)`` or raise ValueError naming ``owner.name`` and its range."""
    rng = []
    if low is not None:
        rng.append(f"{'>' if low_open else '>='} {low:g}")
    if high is not None:
        rng.append(f"<= {high:g}")
    expect = "a finite number" + (" " + " and ".join(rng) if rng else "")
    ok = is_real(value) and math.isfinite(float(value))
    if ok and low is not None:
        ok = float(value) > low if low_open else float(value) >= low
    if ok and high is not None:
        ok = float(value) <= high
    if not ok:
        raise ValueError(f"{owner}.{name} must be {expect}, got {value!r}")
    return float(value)


def vec3(owner: str, name: str, value) -> tuple:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        arr = None
    if arr is None or arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{owner}.{name} must be 3 finite numbers, got {value!r}")
    return tuple(float(v) for v in arr)


def wrap_angle(a: float) -> float:
    """Wrap to (-pi, pi]."""
    return math.pi - (math.pi - a) % (2.0 * math.pi)


def as_generator(rng) -> np.random.Generator:
    return rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)


# ---------------------------------------------------------------------------
# Task specifications
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class TaskSpec:
    """Base of the task specifications. Use :func:`make_task` or a subclass.

    Every subclass is a frozen dataclass whose fields are the task's options (validated in
    ``__post_init__``; a bad value raises ``ValueError`` naming the option and its range).
    ``duration`` is the default episode length in seconds (``None`` -> the task's default).
    """

    name: ClassVar[str] = ""
    type_id: ClassVar[int] = -1

    duration: float | None = None

    def _default_duration(self) -> float:  # pragma: no cover - overridden
        raise NotImplementedError

    def __post_init__(self) -> None:
        if self.duration is None:
            object.__setattr__(self, "duration", float(self._default_duration()))
        else:
            object.__setattr__(
                self, "duration", check(type(self).__name__, "duration", self.duration, low=0.0, low_open=True)
            )

    def sample_params(self, rng=None, out=None) -> np.ndarray:
        """The per-episode task parameter vector, shape ``(TASK_PARAM_SIZE,)``.

        ``rng`` is a ``np.random.Generator`` (or a seed for ``np.random.default_rng``);
        the result is a deterministic function of the generator state. Tasks without
        randomness draw nothing from it. ``out``: a float64 array of that shape to write
        into (and return) instead of a new one.
        """
        if out is None:
            tp = np.zeros(TASK_PARAM_SIZE, dtype=np.float64)
        else:
            tp = out
            tp.fill(0.0)
        tp[TASK_TYPE] = float(self.type_id)
        self._fill(tp, rng)
        return tp

    def _fill(self, tp: np.ndarray, rng) -> None:  # pragma: no cover - overridden
        raise NotImplementedError

    def options(self) -> dict:
        """The task's options (field values) as a plain dict."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}

    def replace(self, **changes) -> "TaskSpec":
        """A copy with some options changed (validated like the constructor)."""
        allowed = [f.name for f in dataclasses.fields(self)]
        unknown = sorted(set(changes) - set(allowed))
        if unknown:
            raise ValueError(f"unknown option(s) {unknown} for task {self.name!r}; allowed: {allowed}")
        if "duration" not in changes and type(self)._duration_is_derived():
            changes["duration"] = None
        return dataclasses.replace(self, **changes)

    @classmethod
    def _duration_is_derived(cls) -> bool:
        return False



# ---------------------------------------------------------------------------
# Kernels
# ---------------------------------------------------------------------------
_TWO_PI = 2.0 * math.pi


@inlined
def wrap(a):
    return math.pi - (math.pi - a) % _TWO_PI


@inlined
def quintic(u):
    """s, s', s'' of s(u) = 10u^3 - 15u^4 + 6u^5 (u in [0, 1])."""
    u2 = u * u
    s = u2 * u * (10.0 + u * (-15.0 + 6.0 * u))
    ds = 30.0 * u2 * (1.0 + u * (-2.0 + u))
    dds = 60.0 * u * (1.0 + u * (-3.0 + 2.0 * u))
    return s, ds, dds


@inlined
def time_warp(t, ramp):
    """tau, tau', tau'' of the start-from-rest warp (tau' = quintic(t / ramp))."""
    if ramp <= 0.0 or t >= ramp:
        return t - 0.5 * ramp, 1.0, 0.0
    u = t / ramp
    u2 = u * u
    big_h = u2 * u2 * (2.5 + u * (-3.0 + u))  # integral of the quintic
    s, ds, _ = quintic(u)
    return ramp * big_h, s, ds / ramp


