"""``random``: random smooth sum-of-sinusoids trajectories with bounded speed and acceleration.

Random smooth trajectories for training policies that generalise. Per axis (and for
yaw): ``centre + sum_k A_k sin(w_k tau + phi_k)``, 3 sinusoids, frequencies uniform in
``[freq_min, freq_max] = [0.02, 0.2]`` Hz, phases uniform, amplitudes uniform in
``[0, amplitude] = [0, (5, 5, 2)]`` m, centre ``(0, 0, 10) +- (5, 5, 2)`` m.
Altitude: z's amplitudes are scaled so that ``sum_k A_zk <= centre_z - min_altitude``,
hence ``z >= min_altitude = 3`` m at all times, by construction. Speed and
acceleration: an episode intensity ``rho`` is drawn uniform in ``intensity =
(0.3, 1.0)``, and the x, y, z amplitudes are scaled by one common factor (never above 1)
so that ``max(bound |v| / max_speed, bound |a| / max_acc) = 0.995 rho`` (``max_speed =
3`` m/s, ``max_acc = 2`` m/s^2), where the bounds hold for all time: ``|v| <= |B1|`` with
``B1_c = sum_k A_ck w_ck`` per axis (times the warp's ``tau'`` during the ramp), and
``|a|`` likewise from ``B2_c = sum_k A_ck w_ck^2`` and the warp's ``tau'``, ``tau''``.
So both limits hold at every time, for any ``duration`` (the cost of a reset does not
depend on it). For sums of sinusoids with unrelated frequencies these bounds are the
true suprema over unbounded time; over a short episode the peaks reached are lower
(about half the bound over 20 s), so a 20 s episode of intensity ``rho`` reaches about
``rho / 2`` of the limits. Yaw is 0 by default (``yaw_amplitude = 0``); with
``yaw_amplitude > 0`` (rad per sinusoid, <= pi/3 so that ``|yaw| <= pi``) it is scaled
the same way against ``max_yaw_rate = 0.5`` rad/s and ``max_yaw_acc = 0.5`` rad/s^2. To
start at rest, time is warped: ``tau(t) = ramp H(t/ramp)`` for ``t < ramp``, where
``tau' = s(t/ramp)`` (the quintic ``s(u) = 10u^3 - 15u^4 + 6u^5``) and ``H`` its
integral, and ``tau = t - ramp/2`` after; ``ramp = 3`` s. So velocity and acceleration
are 0 at t = 0 and the curve is C3.

Parameter vector (after ``tp[TASK_TYPE]``): ``RAMP``, ``CENTER_AT`` (x, y, z), then
``CHANNELS`` (x, y, z, yaw) x ``SINES`` x (amplitude, angular frequency, phase) from
``SINES_AT``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from numba import njit

from ..envs.layout import REF_ACC_AT, REF_POS_AT, REF_VEL_AT, REF_YAW, REF_YAW_ACC, REF_YAW_RATE
from ._common import TASK_BODY_AT, TASK_PARAM_SIZE, TaskSpec, as_generator, check, time_warp, vec3, wrap

NAME = "random"
RAMP = TASK_BODY_AT  # s
CENTER_AT = TASK_BODY_AT + 1  # x, y, z (m)
SINES_AT = TASK_BODY_AT + 7
CHANNELS = 4  # x, y, z, yaw
SINES = 3  # per channel
assert SINES_AT + CHANNELS * SINES * 3 <= TASK_PARAM_SIZE

# Margin kept below the limits (the bounds are exact; this only absorbs rounding).
_BOUND_SAFETY = 0.995


def _warp_profile(points: int = 2001):
    """tau'(u) and ramp * tau''(u) of the start-from-rest warp on a fine grid of u in [0, 1]."""
    u = np.linspace(0.0, 1.0, points)
    s = u * u * u * (10.0 + u * (-15.0 + 6.0 * u))
    ds = 30.0 * u * u * (1.0 + u * (-2.0 + u))
    return s, ds


# The largest |s^2 B2 + s' B1 / ramp| on this grid misses the true one by at most
# (grid step)^2 / 8 times its curvature, ~3e-7 relative: well inside _BOUND_SAFETY.
_WARP_PROFILE = _warp_profile()


@dataclass(frozen=True)
class RandomTask(TaskSpec):
    """Random smooth sum-of-sinusoids trajectories with bounded speed and acceleration."""

    name: ClassVar[str] = "random"
    type_id: ClassVar[int] = 3

    center: tuple = (0.0, 0.0, 10.0)  # m
    center_spread: tuple = (5.0, 5.0, 2.0)  # m, uniform random centre offset per axis
    amplitude: tuple = (5.0, 5.0, 2.0)  # m, max amplitude of each sinusoid per axis
    freq_min: float = 0.02  # Hz
    freq_max: float = 0.2  # Hz
    max_speed: float = 3.0  # m/s
    max_acc: float = 2.0  # m/s^2
    min_altitude: float = 3.0  # m
    yaw_amplitude: float = 0.0  # rad, max amplitude of each yaw sinusoid (<= pi/3)
    max_yaw_rate: float = 0.5  # rad/s
    max_yaw_acc: float = 0.5  # rad/s^2
    ramp: float = 3.0  # s, start-from-rest time warp
    intensity: tuple = (0.3, 1.0)  # per-episode peak / limit ratio, uniform in this range

    def _default_duration(self) -> float:
        return 20.0

    def __post_init__(self) -> None:
        own = type(self).__name__
        for opt in ("center", "center_spread", "amplitude"):
            object.__setattr__(self, opt, vec3(own, opt, getattr(self, opt)))
        for opt in ("center_spread", "amplitude"):
            if min(getattr(self, opt)) < 0.0:
                raise ValueError(f"{own}.{opt} must be >= 0 on every axis, got {getattr(self, opt)!r}")
        for opt in ("freq_min", "max_speed", "max_acc", "max_yaw_rate", "max_yaw_acc"):
            object.__setattr__(self, opt, check(own, opt, getattr(self, opt), low=0.0, low_open=True))
        object.__setattr__(self, "freq_max", check(own, "freq_max", self.freq_max, low=self.freq_min))
        for opt in ("min_altitude", "ramp"):
            object.__setattr__(self, opt, check(own, opt, getattr(self, opt), low=0.0))
        object.__setattr__(
            self, "yaw_amplitude", check(own, "yaw_amplitude", self.yaw_amplitude, low=0.0, high=math.pi / 3.0)
        )
        try:
            lo_hi = tuple(float(v) for v in self.intensity)
        except (TypeError, ValueError):
            lo_hi = ()
        if len(lo_hi) != 2 or not (0.0 < lo_hi[0] <= lo_hi[1] <= 1.0):
            raise ValueError(f"{own}.intensity must be (low, high) with 0 < low <= high <= 1, got {self.intensity!r}")
        object.__setattr__(self, "intensity", lo_hi)
        if self.center[2] - self.center_spread[2] <= self.min_altitude:
            raise ValueError(
                f"{own}.center z={self.center[2]} minus center_spread z={self.center_spread[2]} "
                f"must be > min_altitude={self.min_altitude}"
            )
        super().__post_init__()

    def _fill(self, tp, rng) -> None:
        g = as_generator(rng)
        k = SINES
        # Fixed draw order (deterministic given the generator state).
        centre = np.array(self.center) + g.uniform(-1.0, 1.0, 3) * np.array(self.center_spread)
        lo, hi = 2.0 * math.pi * self.freq_min, 2.0 * math.pi * self.freq_max
        amp_max = np.array(list(self.amplitude) + [self.yaw_amplitude])
        omega = g.uniform(lo, hi, (CHANNELS, k))
        phase = g.uniform(0.0, 2.0 * math.pi, (CHANNELS, k))
        amp = g.uniform(0.0, 1.0, (CHANNELS, k)) * amp_max[:, None]
        rho = g.uniform(self.intensity[0], self.intensity[1])

        # Altitude >= min_altitude by construction: |z - centre_z| <= sum_k A_zk.
        room = centre[2] - self.min_altitude
        zsum = amp[2].sum()
        if zsum > room:
            amp[2] *= room / zsum

        # Speed and acceleration bounds for all time (see the module docstring), so the
        # cost does not depend on the duration; one numba call (numpy's per-call overhead
        # would dominate at these sizes).
        _scale_and_pack(tp, amp, omega, phase, centre, self.ramp, self.max_speed, self.max_acc,
                        self.max_yaw_rate, self.max_yaw_acc, rho * _BOUND_SAFETY, _WARP_PROFILE[0],
                        _WARP_PROFILE[1])


@njit(cache=True)
def _acc_bound(b1, b2, c0, c1, ramp, s, ds):
    """Bound of the acceleration norm of channels ``c0 .. c1 - 1`` whose derivative bounds
    in warped time are ``b1`` (first) and ``b2`` (second): ``|a| <= tau'^2 B2 + tau'' B1``,
    largest over the warp's profile (``tau' = 1``, ``tau'' = 0`` after the ramp)."""
    if ramp <= 0.0:
        tot = 0.0
        for c in range(c0, c1):
            tot += b2[c] * b2[c]
        return math.sqrt(tot)
    best = 0.0
    for m in range(s.shape[0]):
        tot = 0.0
        for c in range(c0, c1):
            a = s[m] * s[m] * b2[c] + ds[m] / ramp * b1[c]
            tot += a * a
        best = max(best, tot)
    return math.sqrt(best)


@njit(cache=True)
def _scale_and_pack(tp, amp, omega, phase, centre, ramp, max_speed, max_acc, max_yaw_rate, max_yaw_acc, target,
                    s, ds):
    """Scale the amplitudes so that the bounds are ``target`` times the limits (never up),
    then write the parameter vector."""
    b1 = np.zeros(CHANNELS)
    b2 = np.zeros(CHANNELS)
    for c in range(CHANNELS):
        for k in range(SINES):
            b1[c] += amp[c, k] * omega[c, k]
            b2[c] += amp[c, k] * omega[c, k] * omega[c, k]
    v_xyz = math.sqrt(b1[0] * b1[0] + b1[1] * b1[1] + b1[2] * b1[2])
    ratio_xyz = max(v_xyz / max_speed, _acc_bound(b1, b2, 0, 3, ramp, s, ds) / max_acc)
    ratio_yaw = max(b1[3] / max_yaw_rate, _acc_bound(b1, b2, 3, 4, ramp, s, ds) / max_yaw_acc)
    f_xyz = min(1.0, target / ratio_xyz) if ratio_xyz > 0.0 else 1.0
    f_yaw = min(1.0, target / ratio_yaw) if ratio_yaw > 0.0 else 1.0
    tp[RAMP] = ramp
    for j in range(3):
        tp[CENTER_AT + j] = centre[j]
    for c in range(CHANNELS):
        f = f_yaw if c == 3 else f_xyz
        for k in range(SINES):
            b = SINES_AT + 3 * (SINES * c + k)
            tp[b] = amp[c, k] * f
            tp[b + 1] = omega[c, k]
            tp[b + 2] = phase[c, k]


@njit(cache=True)
def reference_kernel(tp, t, out):
    """The sum-of-sinusoids reference at ``t``."""
    tau, dtau, ddtau = time_warp(t, tp[RAMP])
    d2 = dtau * dtau
    for c in range(CHANNELS):
        p = 0.0
        dp = 0.0
        ddp = 0.0
        for k in range(SINES):
            b = SINES_AT + 3 * (SINES * c + k)
            a, w, ph = tp[b], tp[b + 1], tp[b + 2]
            arg = w * tau + ph
            sn = math.sin(arg)
            cs = math.cos(arg)
            p += a * sn
            dp += a * w * cs
            ddp -= a * w * w * sn
        if c < 3:
            out[REF_POS_AT + c] = tp[CENTER_AT + c] + p
            out[REF_VEL_AT + c] = dp * dtau
            out[REF_ACC_AT + c] = ddp * d2 + dp * ddtau
        else:
            out[REF_YAW] = wrap(p)
            out[REF_YAW_RATE] = dp * dtau
            out[REF_YAW_ACC] = ddp * d2 + dp * ddtau


