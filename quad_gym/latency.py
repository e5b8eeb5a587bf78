"""Latency: measurement delay and actuation delay, in seconds, applied at physics substeps.

``latency=LatencySpec(measurement=0.02, actuation=0.01)`` (or the dict of those fields, or
one number for a measurement delay alone) delays

* **measurements**: the controllers and policies see, after each control step at time
  ``t``, the state of time ``t - measurement`` (a motion-capture pipeline, a radio link,
  an estimator's lag). Before the episode started the vehicle is taken to have been in
  its initial state.
* **actuation**: a rotor command issued at ``t`` reaches the motors at ``t + actuation``
  (the ESC and radio path); before the episode the motors held their initial speeds.

Each delay is rounded to the nearest whole number of physics substeps (``1 / physics_rate``,
2 ms by default; halves round up, so 5 ms is 6 ms and 1 ms is 2 ms at 2 ms substeps, and a
fixed delay off that grid warns once, saying what it acts as), so a delay that is not a multiple of the control period takes effect inside
the control step: the command switches, and the measurement is sampled, at the right
substep. The kernel keeps per-env ring buffers of past commands and past measured states.

Per-episode randomization: a field given as a pair ``(lo, hi)`` is drawn uniformly per
episode from the env's generator (after every other reset draw, so envs without random
latency replay their old draws). Both delays are bounded by ``MAX_LATENCY`` (0.5 s: the
ring buffers grow with it, and beyond it a quadrotor loop is not flyable anyway).

The sensor noise (:mod:`quad_gym.sensors`) is applied to the delayed sample.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np

__all__ = ["LatencySpec", "make_latency", "MAX_LATENCY"]

#: Largest accepted delay, s.
MAX_LATENCY = 0.5


def _range(name, value):
    if isinstance(value, (tuple, list)):
        if len(value) != 2:
            raise ValueError(f"LatencySpec.{name} must be a number or a pair (lo, hi) in s, got {value!r}")
        lo, hi = value
    else:
        lo = hi = value
    for v in (lo, hi):
        if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) or not math.isfinite(v):
            raise ValueError(f"LatencySpec.{name} must be finite seconds, got {value!r}")
    lo, hi = float(lo), float(hi)
    if not 0.0 <= lo <= hi <= MAX_LATENCY:
        raise ValueError(f"LatencySpec.{name} must satisfy 0 <= lo <= hi <= {MAX_LATENCY} s, got {value!r}")
    return (lo, hi)


@dataclass(frozen=True)
class LatencySpec:
    """Measurement and actuation delays in s: a number, or ``(lo, hi)`` drawn per episode."""

    measurement: float | tuple = 0.0
    actuation: float | tuple = 0.0

    def __post_init__(self):
        object.__setattr__(self, "measurement", _range("measurement", self.measurement))
        object.__setattr__(self, "actuation", _range("actuation", self.actuation))

    @property
    def enabled(self) -> bool:
        return self.measurement[1] > 0.0 or self.actuation[1] > 0.0

    @property
    def is_random(self) -> bool:
        return self.measurement[0] != self.measurement[1] or self.actuation[0] != self.actuation[1]

    def substeps(self, value: float, dt_phys: float) -> int:
        """``value`` s in whole substeps of ``dt_phys``, halves rounded up (Python's ``round``
        rounds halves to even: 5 ms would act as 4 ms at 2 ms substeps, and 1 ms as none)."""
        return int(math.floor(value / dt_phys + 0.5 + 1e-9))

    def warn_off_grid(self, dt_phys: float) -> None:
        """One warning per fixed delay that is not a whole number of substeps, naming what it
        acts as (called when an env is built; random delays are rounded per draw)."""
        for name, (lo, hi) in (("measurement", self.measurement), ("actuation", self.actuation)):
            if lo != hi or lo == 0.0:
                continue
            steps = self.substeps(lo, dt_phys)
            if abs(lo / dt_phys - steps) > 1e-6:
                warnings.warn(f"latency.{name} = {lo:g} s is not a whole number of {dt_phys:g} s physics substeps; "
                              f"it acts as {steps * dt_phys:g} s (raise physics_rate for a finer grid)", stacklevel=3)

    def max_steps(self, dt_phys: float, substeps: int) -> int:
        """Control steps of history the ring buffers must hold."""
        most = max(self.substeps(self.measurement[1], dt_phys), self.substeps(self.actuation[1], dt_phys))
        return most // substeps + 2

    def sample(self, rng: np.random.Generator, dt_phys: float, substeps: int) -> np.ndarray:
        """One episode's delays as ``[q_act, r_act, q_meas, r_meas]``: whole control steps
        and remaining substeps. Draws from ``rng`` only for a random field."""
        out = np.zeros(4, dtype=np.int64)
        for k, (lo, hi) in enumerate((self.actuation, self.measurement)):
            d = lo if lo == hi else float(rng.uniform(lo, hi))
            s = self.substeps(d, dt_phys)
            out[2 * k], out[2 * k + 1] = divmod(s, substeps)
        return out


def make_latency(latency=None) -> LatencySpec:
    """Resolve the env's ``latency=`` argument: None, a number (measurement delay, s), a
    dict of ``LatencySpec`` fields, or a ``LatencySpec``."""
    if latency is None:
        return LatencySpec()
    if isinstance(latency, LatencySpec):
        return latency
    if isinstance(latency, dict):
        unknown = set(latency) - {"measurement", "actuation"}
        if unknown:
            raise ValueError(f"latency: unknown field(s) {sorted(unknown)}; allowed: ['actuation', 'measurement']")
        return LatencySpec(**latency)
    if isinstance(latency, (int, float, tuple, list)) and not isinstance(latency, bool):
        return LatencySpec(measurement=latency)
    raise ValueError(f"latency must be None, seconds, a dict or a LatencySpec, got {type(latency).__name__}")
