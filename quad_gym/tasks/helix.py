"""``helix``: scenario B of the paper, a climbing helix.

``x = R sin(2 pi f t)``, ``y = R cos(2 pi f t)`` as printed, ``R = 10`` m, climbing
at a constant ``climb_rate`` up to ``z_max = 200`` m. The paper gives neither f nor
the climb. Chosen: ``f = 0.05`` Hz (20 s period, 3.14 m/s, 0.99 m/s^2 centripetal:
a moderate bank of ~5.8 deg) and ``climb_rate = 2`` m/s from ``z0 = 2`` m, so the
linear climb would reach 200 m at t = 99 s; the climb blends into the cap with a
quintic velocity ramp (position C3) of deceleration at most ``cap_acc = 1`` m/s^2,
centred on t = 99 s (97.1 s to 100.9 s), so ``z <= z_max`` always and z = 200 m,
vz = 0 from 100.9 s on. Yaw 0. Note that the printed helix starts at (0, R, z0)
with velocity (2 pi f R, 0, climb) = (3.14, 0, 2) m/s while the vehicle starts at
rest; option ``ramp`` (s, default 0 = exactly the paper's curve) instead starts
from rest through the time warp described below (phase lag ``ramp/2``).

Parameter vector (after ``tp[TASK_TYPE]``): ``RADIUS`` R, ``FREQUENCY`` f, ``CLIMB_RATE``,
``Z0``, ``Z_MAX``, ``BLEND_START`` (warped time), ``BLEND_LENGTH``, ``RAMP``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

from numba import njit

from ..envs.layout import REF_ACC_AT, REF_POS_AT, REF_VEL_AT, REF_YAW, REF_YAW_ACC, REF_YAW_RATE
from ._common import QUINTIC_PEAK_VEL, TASK_BODY_AT, TaskSpec, check, quintic, time_warp

NAME = "helix"
(RADIUS, FREQUENCY, CLIMB_RATE, Z0, Z_MAX, BLEND_START, BLEND_LENGTH, RAMP) = range(TASK_BODY_AT, TASK_BODY_AT + 8)
_TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class HelixTask(TaskSpec):
    """Scenario B: x = R sin 2 pi f t, y = R cos 2 pi f t, climbing to z_max."""

    name: ClassVar[str] = "helix"
    type_id: ClassVar[int] = 2

    radius: float = 10.0  # m
    frequency: float = 0.05  # Hz
    climb_rate: float = 2.0  # m/s
    z0: float = 2.0  # m, altitude at t = 0
    z_max: float = 200.0  # m, cap
    cap_acc: float = 1.0  # m/s^2, peak deceleration of the blend into the cap
    ramp: float = 0.0  # s, start-from-rest time warp (0 = the paper's curve exactly)

    def _default_duration(self) -> float:
        return 100.0

    def __post_init__(self) -> None:
        own = type(self).__name__
        for opt in ("radius", "frequency", "z0", "cap_acc"):
            object.__setattr__(self, opt, check(own, opt, getattr(self, opt), low=0.0, low_open=True))
        for opt in ("climb_rate", "ramp"):
            object.__setattr__(self, opt, check(own, opt, getattr(self, opt), low=0.0))
        object.__setattr__(self, "z_max", check(own, "z_max", self.z_max, low=self.z0))
        if self.climb_rate > 0.0 and self.z_max - self.z0 < 0.5 * self.climb_rate * self.blend_time:
            raise ValueError(
                f"{own}: z_max - z0 = {self.z_max - self.z0:g} m is shorter than the blend into the cap "
                f"({0.5 * self.climb_rate * self.blend_time:g} m); raise z_max or cap_acc, or lower climb_rate"
            )
        super().__post_init__()

    @property
    def blend_time(self) -> float:
        """Length (s) of the quintic velocity ramp from climb_rate to 0 at the cap."""
        return QUINTIC_PEAK_VEL * self.climb_rate / self.cap_acc

    @property
    def cap_time(self) -> float:
        """Warped time at which the linear climb would reach z_max (inf without climb)."""
        return (self.z_max - self.z0) / self.climb_rate if self.climb_rate > 0.0 else math.inf

    def _fill(self, tp, rng) -> None:
        tb = self.blend_time
        tp[RADIUS] = self.radius
        tp[FREQUENCY] = self.frequency
        tp[CLIMB_RATE] = self.climb_rate
        tp[Z0] = self.z0
        tp[Z_MAX] = self.z_max
        tp[BLEND_START] = self.cap_time - 0.5 * tb if self.climb_rate > 0.0 else 1e300
        tp[BLEND_LENGTH] = tb
        tp[RAMP] = self.ramp


@njit(cache=True)
def reference_kernel(tp, t, out):
    """The helix reference at ``t``."""
    radius, freq, climb, z0, zmax = tp[RADIUS], tp[FREQUENCY], tp[CLIMB_RATE], tp[Z0], tp[Z_MAX]
    t1, tb, ramp = tp[BLEND_START], tp[BLEND_LENGTH], tp[RAMP]
    tau, dtau, ddtau = time_warp(t, ramp)
    w = _TWO_PI * freq
    sn = math.sin(w * tau)
    cs = math.cos(w * tau)
    # horizontal, in warped time, then chain rule: d/dt = tau' d/dtau
    x, dx, ddx = radius * sn, radius * w * cs, -radius * w * w * sn
    y, dy, ddy = radius * cs, -radius * w * sn, -radius * w * w * cs
    # vertical, in warped time
    if tau < t1:
        z, dz, ddz = z0 + climb * tau, climb, 0.0
    elif tau < t1 + tb:
        u = (tau - t1) / tb
        u2 = u * u
        big_h = u2 * u2 * (2.5 + u * (-3.0 + u))
        s, ds, _ = quintic(u)
        z = z0 + climb * t1 + climb * tb * (u - big_h)
        dz = climb * (1.0 - s)
        ddz = -climb * ds / tb
    else:
        z, dz, ddz = zmax, 0.0, 0.0
    d2 = dtau * dtau
    out[REF_POS_AT] = x
    out[REF_POS_AT + 1] = y
    out[REF_POS_AT + 2] = z
    out[REF_VEL_AT] = dx * dtau
    out[REF_VEL_AT + 1] = dy * dtau
    out[REF_VEL_AT + 2] = dz * dtau
    out[REF_ACC_AT] = ddx * d2 + dx * ddtau
    out[REF_ACC_AT + 1] = ddy * d2 + dy * ddtau
    out[REF_ACC_AT + 2] = ddz * d2 + dz * ddtau
    out[REF_YAW] = 0.0
    out[REF_YAW_RATE] = 0.0
    out[REF_YAW_ACC] = 0.0


