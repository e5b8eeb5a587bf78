"""The residual guard (``residual_guard=``): hands control back to the reference controller
when the vehicle or the residual leaves an envelope.

Before each step the guard reads each env's *measured* state (``info["measured"]``, what the
reference controller also gets) and the residual the step would apply (the clipped action
after the low-pass and rate limit, :meth:`QuadBatch.applied_actions`). An env triggers when
its tilt exceeds ``max_tilt_deg``, the norm of its body rates exceeds ``max_rate`` (rad/s) or
the largest entry of that residual exceeds ``max_residual`` (action units: 1 is the full
``residual_scale`` / ``residual_accel_scale`` authority). From the triggering step on, for
``hold_s`` seconds (restarted while the envelope is still left), the applied residual is
zero at once: its low-pass and rate-limit states are zeroed too, so the reference
controller alone flies; afterwards the residual returns through the low-pass and rate limit.
A trigger is counted when the guard engages, not at each held step. The reward's smoothness
term of a held step sees the zeroed state: the hand-back itself is not the policy's and is not
penalised (the penalty wrappers, which compare applied commands across steps, do see it).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from . import layout as L

__all__ = ["ResidualGuard", "make_residual_guard", "GUARD_KEYS"]

#: The keys of ``residual_guard`` (each a positive bound; a missing bound is not checked).
GUARD_KEYS = ("max_tilt_deg", "max_rate", "max_residual", "hold_s")
DEFAULT_HOLD_S = 0.5


@dataclass(frozen=True)
class ResidualGuard:
    max_tilt_deg: float = math.inf
    max_rate: float = math.inf  # rad/s, norm of the body rates
    max_residual: float = math.inf  # action units, largest |entry| of the applied residual
    hold_s: float = DEFAULT_HOLD_S

    def as_dict(self) -> dict:
        return {k: getattr(self, k) for k in GUARD_KEYS if math.isfinite(getattr(self, k))}

    def violated(self, measured: np.ndarray, residual: np.ndarray) -> np.ndarray:
        """(N,) bool: the envs outside the envelope, from their measured 12-vectors
        (pos, vel, euler, rates) and the residuals (N, 4) the step would apply."""
        out = np.max(np.abs(residual), axis=1) > self.max_residual
        if self.max_tilt_deg < 180.0:  # cos(tilt) = cos(phi) cos(theta) (Z-Y-X Euler angles)
            euler = measured[:, L.MEAS_EULER]
            cos_tilt = np.cos(euler[:, 0]) * np.cos(euler[:, 1])
            out |= cos_tilt < math.cos(math.radians(self.max_tilt_deg))
        if math.isfinite(self.max_rate):
            rates = measured[:, L.MEAS_RATES]
            out |= np.sqrt(np.sum(rates * rates, axis=1)) > self.max_rate
        return out


def make_residual_guard(value) -> ResidualGuard | None:
    """``residual_guard``: None (off), a :class:`ResidualGuard` or a dict of its fields (at
    least one bound; ``hold_s`` defaults to 0.5 s); anything else a one-line ``ValueError``
    naming the key."""
    if value is None or isinstance(value, ResidualGuard):
        return value
    if not isinstance(value, Mapping):
        raise ValueError(f"residual_guard must be None or a dict with keys {list(GUARD_KEYS)}, got {value!r}")
    unknown = sorted(set(value) - set(GUARD_KEYS))
    if unknown:
        raise ValueError(f"residual_guard: unknown keys {unknown}; allowed: {list(GUARD_KEYS)}")
    if not set(value) - {"hold_s"}:
        raise ValueError("residual_guard needs at least one bound (max_tilt_deg, max_rate, max_residual), "
                         f"got {dict(value)!r}")
    kw = {}
    for key, v in value.items():
        ok = isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool) and math.isfinite(v)
        if not ok or v <= 0 or (key == "max_tilt_deg" and v > 180):
            rng = "in (0, 180]" if key == "max_tilt_deg" else "> 0"
            raise ValueError(f"residual_guard[{key!r}] must be a finite number {rng}, got {v!r}")
        kw[key] = float(v)
    return ResidualGuard(**kw)
