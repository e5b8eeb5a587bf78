"""Named tasks: a reference that gives position, velocity, acceleration and yaw at any time.

A task is described by a validated, immutable :class:`TaskSpec` (``make_task("helix")``).
Per episode, :meth:`TaskSpec.sample_params` packs it into a fixed-length float64 vector
``tp`` of ``TASK_PARAM_SIZE`` entries (``tp[0]`` = task type id). The ``@njit`` kernel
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

Tasks (defaults; every number below is an option of the task's spec)
--------------------------------------------------------------------

``hover`` (:class:`HoverTask`, 10 s)
    Hold ``position=(0, 0, 5)`` m with ``yaw=0``. Optional randomisation: a uniform offset
    in ``[-spread, spread]`` per axis and a uniform yaw in ``[-yaw_spread, yaw_spread]``
    (both 0 by default, i.e. deterministic).

``waypoints`` (:class:`WaypointsTask`, scenario A of the paper, 31.75 s)
    The paper's "pre-defined waypoints" are not given. Chosen: a 5 m square at 5 m
    altitude, ``(0,0,5) -> (5,0,5) -> (5,5,5) -> (0,5,5) -> (0,0,5)``, yaw 0. The first
    waypoint is the start (where the env places the vehicle). A step reference would ask
    for tilts that flip the vehicle (``shared/paper/NOTES.md``), so the reference moves
    between consecutive waypoints along a straight line with a quintic (minimum-jerk)
    profile ``s(u) = 10u^3 - 15u^4 + 6u^5`` (zero velocity and acceleration at both ends),
    whose duration ``T`` is the shortest that keeps the peak speed ``15/8 D/T`` below
    ``max_speed=2`` m/s and the peak acceleration ``10/sqrt(3) D/T^2`` below
    ``max_acc=2`` m/s^2 (``D`` = segment length; for 5 m, T = 4.6875 s, speed-limited).
    Yaw moves along the same profile by the shortest angle, bounded by
    ``max_yaw_rate=0.5`` rad/s and ``max_yaw_acc=0.5`` rad/s^2 (yaw authority is small).
    The start is held ``start_hold=1`` s (lets initial transients settle), every later
    waypoint ``hold=3`` s. Episode length = end of the last hold:
    1 + 4 (4.6875 + 3) = 31.75 s. Custom ``waypoints``: 1 to ``MAX_WAYPOINTS`` = 10
    entries ``(x, y, z)`` or ``(x, y, z, yaw)`` (yaw 0 when omitted), z > 0.
    :func:`waypoint_schedule` gives each waypoint's arrival and departure time.

``helix`` (:class:`HelixTask`, scenario B of the paper, 100 s)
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

``random`` (:class:`RandomTask`, 20 s)
    Random smooth trajectories for training policies that generalise. Per axis (and for
    yaw): ``centre + sum_k A_k sin(w_k tau + phi_k)``, 3 sinusoids, frequencies uniform in
    ``[freq_min, freq_max] = [0.02, 0.2]`` Hz, phases uniform, amplitudes uniform in
    ``[0, amplitude] = [0, (5, 5, 2)]`` m, centre ``(0, 0, 10) +- (5, 5, 2)`` m.
    Altitude: z's amplitudes are scaled so that ``sum_k A_zk <= centre_z - min_altitude``,
    hence ``z >= min_altitude = 3`` m at all times, by construction. Speed and
    acceleration: an episode intensity ``rho`` is drawn uniform in ``intensity =
    (0.3, 1.0)``; the peaks of ``|v|`` and ``|a|`` over the episode ``[0, duration]`` are
    measured on a 10 ms grid, and the x, y, z amplitudes are scaled by one common factor
    (never above 1) so that ``max(peak |v| / max_speed, peak |a| / max_acc) = 0.995 rho``
    (``max_speed = 3`` m/s, ``max_acc = 2`` m/s^2; the 0.5 % margin covers what the grid
    can miss). So episodes span gentle to limit-hugging, and both limits hold over the
    episode (beyond ``duration`` the curve goes on, smooth, but is not bounded by them).
    Measuring the peaks instead of bounding them in closed form (``sum_k A_k w_k``) is
    deliberate: the closed-form bound is about twice the real peak, which left the
    trajectories far slower than the limits (and than the helix). Yaw is 0 by default
    (``yaw_amplitude = 0``); with ``yaw_amplitude > 0`` (rad per sinusoid, <= pi/3 so
    that ``|yaw| <= pi``) it is scaled the same way against ``max_yaw_rate = 0.5`` rad/s
    and ``max_yaw_acc = 0.5`` rad/s^2. To start at rest, time is warped:
    ``tau(t) = ramp H(t/ramp)`` for ``t < ramp``, where ``tau' = s(t/ramp)`` (the quintic
    above) and ``H`` its integral, and ``tau = t - ramp/2`` after; ``ramp = 3`` s. So
    velocity and acceleration are 0 at t = 0 and the curve is C3.

Parameter vector layout (``tp``, float64, ``TASK_PARAM_SIZE`` = 64)
    ``tp[0]`` = type id (``TASK_NAMES.index(name)``), then per task:
    hover ``[1:4]`` point, ``[4]`` yaw; waypoints ``[1]`` count, ``[2]`` hold,
    ``[3]`` start_hold, then per waypoint i at ``4 + 6 i``: x, y, z, unwrapped yaw,
    t_arrive, t_leave; helix ``[1]`` R, ``[2]`` f, ``[3]`` climb rate, ``[4]`` z0,
    ``[5]`` z_max, ``[6]`` blend start (warped time), ``[7]`` blend length, ``[8]`` ramp;
    random ``[1]`` ramp, ``[2:5]`` centre, then 4 channels (x, y, z, yaw) x 3 sinusoids
    x (amplitude, angular frequency, phase) from index 8. Unused entries are 0.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from numba import njit

from .envs.layout import REF_ACC, REF_POS, REF_SIZE, REF_VEL, REF_YAW, REF_YAW_ACC, REF_YAW_RATE, TASK_PARAM_SIZE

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

TASK_NAMES = ("hover", "waypoints", "helix", "random")
MAX_WAYPOINTS = 10  # 4 header entries + 6 per waypoint = 64

HOVER_ID, WAYPOINTS_ID, HELIX_ID, RANDOM_ID = range(len(TASK_NAMES))

_WP_BASE, _WP_STRIDE = 4, 6
_RND_BASE, _RND_SINES = 8, 3  # 4 channels x 3 sines x 3 values = 36 entries -> 8..43

# Quintic profile s(u) = 10u^3 - 15u^4 + 6u^5: peak s' and |s''|.
_QUINTIC_PEAK_VEL = 15.0 / 8.0
_QUINTIC_PEAK_ACC = 10.0 / math.sqrt(3.0)

# Random task: grid step (s) on which episode peaks are measured, and the margin kept
# below the limits for what the grid may miss between samples (relative error of a
# sampled peak ~ (w dt)^2 / 8 ~ 2e-5 at 0.2 Hz).
_BOUND_DT = 0.01
_BOUND_SAFETY = 0.995

assert _WP_BASE + _WP_STRIDE * MAX_WAYPOINTS <= TASK_PARAM_SIZE
assert _RND_BASE + 4 * _RND_SINES * 3 <= TASK_PARAM_SIZE


class R:
    """Column indices of the 12-vector reference (``ref[:, R.POS]``...)."""

    POS = REF_POS
    VEL = REF_VEL
    ACC = REF_ACC
    YAW = REF_YAW
    YAW_RATE = REF_YAW_RATE
    YAW_ACC = REF_YAW_ACC


# ---------------------------------------------------------------------------
# Validation helpers
# ---------------------------------------------------------------------------
def _is_real(value) -> bool:
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)


def _check(owner: str, name: str, value, *, low=None, low_open=False, high=None) -> float:
    """Return ``float(value)`` or raise ValueError naming ``owner.name`` and its range."""
    rng = []
    if low is not None:
        rng.append(f"{'>' if low_open else '>='} {low:g}")
    if high is not None:
        rng.append(f"<= {high:g}")
    expect = "a finite number" + (" " + " and ".join(rng) if rng else "")
    ok = _is_real(value) and math.isfinite(float(value))
    if ok and low is not None:
        ok = float(value) > low if low_open else float(value) >= low
    if ok and high is not None:
        ok = float(value) <= high
    if not ok:
        raise ValueError(f"{owner}.{name} must be {expect}, got {value!r}")
    return float(value)


def _vec3(owner: str, name: str, value) -> tuple:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        arr = None
    if arr is None or arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{owner}.{name} must be 3 finite numbers, got {value!r}")
    return tuple(float(v) for v in arr)


def _wrap_angle(a: float) -> float:
    """Wrap to (-pi, pi]."""
    return math.pi - (math.pi - a) % (2.0 * math.pi)


def _as_generator(rng) -> np.random.Generator:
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
                self, "duration", _check(type(self).__name__, "duration", self.duration, low=0.0, low_open=True)
            )

    def sample_params(self, rng=None) -> np.ndarray:
        """The per-episode task parameter vector, shape ``(TASK_PARAM_SIZE,)``.

        ``rng`` is a ``np.random.Generator`` (or a seed for ``np.random.default_rng``);
        the result is a deterministic function of the generator state. Tasks without
        randomness draw nothing from it.
        """
        tp = np.zeros(TASK_PARAM_SIZE, dtype=np.float64)
        tp[0] = float(self.type_id)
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


@dataclass(frozen=True)
class HoverTask(TaskSpec):
    """Hold a point (optionally a random one)."""

    name: ClassVar[str] = "hover"
    type_id: ClassVar[int] = HOVER_ID

    position: tuple = (0.0, 0.0, 5.0)  # m
    yaw: float = 0.0  # rad
    spread: float = 0.0  # m, uniform random offset per axis in [-spread, spread]
    yaw_spread: float = 0.0  # rad, uniform random yaw offset in [-yaw_spread, yaw_spread]

    def _default_duration(self) -> float:
        return 10.0

    def __post_init__(self) -> None:
        own = type(self).__name__
        pos = _vec3(own, "position", self.position)
        object.__setattr__(self, "position", pos)
        object.__setattr__(self, "yaw", _check(own, "yaw", self.yaw, low=-math.pi, high=math.pi))
        object.__setattr__(self, "spread", _check(own, "spread", self.spread, low=0.0))
        object.__setattr__(self, "yaw_spread", _check(own, "yaw_spread", self.yaw_spread, low=0.0, high=math.pi))
        if pos[2] - self.spread <= 0.0:
            raise ValueError(
                f"{own}.position z={pos[2]} minus spread={self.spread} must be > 0 (above ground)"
            )
        super().__post_init__()

    def _fill(self, tp, rng) -> None:
        pos = np.array(self.position)
        yaw = self.yaw
        if self.spread > 0.0 or self.yaw_spread > 0.0:
            g = _as_generator(rng)
            pos = pos + g.uniform(-1.0, 1.0, 3) * self.spread
            yaw = _wrap_angle(yaw + g.uniform(-1.0, 1.0) * self.yaw_spread)
        tp[1:4] = pos
        tp[4] = yaw


DEFAULT_WAYPOINTS = (
    (0.0, 0.0, 5.0, 0.0),
    (5.0, 0.0, 5.0, 0.0),
    (5.0, 5.0, 5.0, 0.0),
    (0.0, 5.0, 5.0, 0.0),
    (0.0, 0.0, 5.0, 0.0),
)


@dataclass(frozen=True)
class WaypointsTask(TaskSpec):
    """Scenario A: visit waypoints along bounded-speed, bounded-acceleration segments."""

    name: ClassVar[str] = "waypoints"
    type_id: ClassVar[int] = WAYPOINTS_ID

    waypoints: tuple = DEFAULT_WAYPOINTS  # (x, y, z[, yaw]); the first is the start
    max_speed: float = 2.0  # m/s
    max_acc: float = 2.0  # m/s^2
    max_yaw_rate: float = 0.5  # rad/s
    max_yaw_acc: float = 0.5  # rad/s^2
    hold: float = 3.0  # s, hold at every waypoint after the start
    start_hold: float = 1.0  # s, hold at the start

    @classmethod
    def _duration_is_derived(cls) -> bool:
        return True

    def __post_init__(self) -> None:
        own = type(self).__name__
        try:
            rows = list(self.waypoints)
        except TypeError:
            raise ValueError(f"{own}.waypoints must be a sequence of (x, y, z[, yaw]), got {self.waypoints!r}")
        if not 1 <= len(rows) <= MAX_WAYPOINTS:
            raise ValueError(
                f"{own}.waypoints must hold 1 to MAX_WAYPOINTS={MAX_WAYPOINTS} entries, got {len(rows)}"
            )
        clean = []
        for i, row in enumerate(rows):
            try:
                vals = [float(v) for v in row]
            except (TypeError, ValueError):
                vals = []
            if len(vals) not in (3, 4) or not all(math.isfinite(v) for v in vals):
                raise ValueError(f"{own}.waypoints[{i}] must be (x, y, z) or (x, y, z, yaw) finite, got {row!r}")
            if vals[2] <= 0.0:
                raise ValueError(f"{own}.waypoints[{i}] altitude z must be > 0 (above ground), got {vals[2]}")
            if len(vals) == 3:
                vals.append(0.0)
            clean.append(tuple(vals))
        object.__setattr__(self, "waypoints", tuple(clean))
        for opt in ("max_speed", "max_acc", "max_yaw_rate", "max_yaw_acc"):
            object.__setattr__(self, opt, _check(own, opt, getattr(self, opt), low=0.0, low_open=True))
        for opt in ("hold", "start_hold"):
            object.__setattr__(self, opt, _check(own, opt, getattr(self, opt), low=0.0))
        super().__post_init__()

    def _segment_time(self, dist: float, dyaw: float) -> float:
        return max(
            _QUINTIC_PEAK_VEL * dist / self.max_speed,
            math.sqrt(_QUINTIC_PEAK_ACC * dist / self.max_acc),
            _QUINTIC_PEAK_VEL * abs(dyaw) / self.max_yaw_rate,
            math.sqrt(_QUINTIC_PEAK_ACC * abs(dyaw) / self.max_yaw_acc),
        )

    def _table(self) -> list:
        """Rows (x, y, z, unwrapped yaw, t_arrive, t_leave)."""
        out = []
        prev = None
        for i, (x, y, z, yaw) in enumerate(self.waypoints):
            if prev is None:
                yaw_u = _wrap_angle(yaw)
                t_arr, t_leave = 0.0, self.start_hold
            else:
                px, py, pz, pyaw, _, pleave = prev
                yaw_u = pyaw + _wrap_angle(yaw - pyaw)
                seg = self._segment_time(math.sqrt((x - px) ** 2 + (y - py) ** 2 + (z - pz) ** 2), yaw_u - pyaw)
                t_arr = pleave + seg
                t_leave = t_arr + self.hold
            prev = (x, y, z, yaw_u, t_arr, t_leave)
            out.append(prev)
        return out

    def _default_duration(self) -> float:
        return self._table()[-1][5]

    def _fill(self, tp, rng) -> None:
        table = self._table()
        tp[1] = float(len(table))
        tp[2] = self.hold
        tp[3] = self.start_hold
        for i, row in enumerate(table):
            b = _WP_BASE + _WP_STRIDE * i
            tp[b : b + _WP_STRIDE] = row


@dataclass(frozen=True)
class HelixTask(TaskSpec):
    """Scenario B: x = R sin 2 pi f t, y = R cos 2 pi f t, climbing to z_max."""

    name: ClassVar[str] = "helix"
    type_id: ClassVar[int] = HELIX_ID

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
            object.__setattr__(self, opt, _check(own, opt, getattr(self, opt), low=0.0, low_open=True))
        for opt in ("climb_rate", "ramp"):
            object.__setattr__(self, opt, _check(own, opt, getattr(self, opt), low=0.0))
        object.__setattr__(self, "z_max", _check(own, "z_max", self.z_max, low=self.z0))
        if self.climb_rate > 0.0 and self.z_max - self.z0 < 0.5 * self.climb_rate * self.blend_time:
            raise ValueError(
                f"{own}: z_max - z0 = {self.z_max - self.z0:g} m is shorter than the blend into the cap "
                f"({0.5 * self.climb_rate * self.blend_time:g} m); raise z_max or cap_acc, or lower climb_rate"
            )
        super().__post_init__()

    @property
    def blend_time(self) -> float:
        """Length (s) of the quintic velocity ramp from climb_rate to 0 at the cap."""
        return _QUINTIC_PEAK_VEL * self.climb_rate / self.cap_acc

    @property
    def cap_time(self) -> float:
        """Warped time at which the linear climb would reach z_max (inf without climb)."""
        return (self.z_max - self.z0) / self.climb_rate if self.climb_rate > 0.0 else math.inf

    def _fill(self, tp, rng) -> None:
        tb = self.blend_time
        tp[1] = self.radius
        tp[2] = self.frequency
        tp[3] = self.climb_rate
        tp[4] = self.z0
        tp[5] = self.z_max
        tp[6] = self.cap_time - 0.5 * tb if self.climb_rate > 0.0 else 1e300
        tp[7] = tb
        tp[8] = self.ramp


@dataclass(frozen=True)
class RandomTask(TaskSpec):
    """Random smooth sum-of-sinusoids trajectories with bounded speed and acceleration."""

    name: ClassVar[str] = "random"
    type_id: ClassVar[int] = RANDOM_ID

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
            object.__setattr__(self, opt, _vec3(own, opt, getattr(self, opt)))
        for opt in ("center_spread", "amplitude"):
            if min(getattr(self, opt)) < 0.0:
                raise ValueError(f"{own}.{opt} must be >= 0 on every axis, got {getattr(self, opt)!r}")
        for opt in ("freq_min", "max_speed", "max_acc", "max_yaw_rate", "max_yaw_acc"):
            object.__setattr__(self, opt, _check(own, opt, getattr(self, opt), low=0.0, low_open=True))
        object.__setattr__(self, "freq_max", _check(own, "freq_max", self.freq_max, low=self.freq_min))
        for opt in ("min_altitude", "ramp"):
            object.__setattr__(self, opt, _check(own, opt, getattr(self, opt), low=0.0))
        object.__setattr__(
            self, "yaw_amplitude", _check(own, "yaw_amplitude", self.yaw_amplitude, low=0.0, high=math.pi / 3.0)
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
        g = _as_generator(rng)
        k = _RND_SINES
        # Fixed draw order (deterministic given the generator state).
        centre = np.array(self.center) + g.uniform(-1.0, 1.0, 3) * np.array(self.center_spread)
        lo, hi = 2.0 * math.pi * self.freq_min, 2.0 * math.pi * self.freq_max
        amp_max = np.array(list(self.amplitude) + [self.yaw_amplitude])
        omega = g.uniform(lo, hi, (4, k))
        phase = g.uniform(0.0, 2.0 * math.pi, (4, k))
        amp = g.uniform(0.0, 1.0, (4, k)) * amp_max[:, None]
        rho = g.uniform(self.intensity[0], self.intensity[1])

        # Altitude >= min_altitude by construction: |z - centre_z| <= sum_k A_zk.
        room = centre[2] - self.min_altitude
        zsum = amp[2].sum()
        if zsum > room:
            amp[2] *= room / zsum

        tp[1] = self.ramp
        tp[2:5] = centre
        tp[_RND_BASE : _RND_BASE + 4 * k * 3] = np.stack([amp, omega, phase], axis=-1).ravel()

        # Peaks over the episode, on a dense grid; v and a scale linearly with the amplitudes
        # (the time warp does not depend on them), so one evaluation fixes the scale.
        ref = reference_trajectory(tp, np.arange(0.0, self.duration + _BOUND_DT, _BOUND_DT))
        v_pk = float(np.sqrt((ref[:, R.VEL] ** 2).sum(axis=1)).max())
        a_pk = float(np.sqrt((ref[:, R.ACC] ** 2).sum(axis=1)).max())
        r_pk = float(np.abs(ref[:, R.YAW_RATE]).max())
        ra_pk = float(np.abs(ref[:, R.YAW_ACC]).max())
        target = rho * _BOUND_SAFETY

        def factor(ratio):
            return min(1.0, target / ratio) if ratio > 0.0 else 1.0

        amp[:3] *= factor(max(v_pk / self.max_speed, a_pk / self.max_acc))
        amp[3] *= factor(max(r_pk / self.max_yaw_rate, ra_pk / self.max_yaw_acc))
        tp[_RND_BASE : _RND_BASE + 4 * k * 3] = np.stack([amp, omega, phase], axis=-1).ravel()


_TASK_CLASSES = {cls.name: cls for cls in (HoverTask, WaypointsTask, HelixTask, RandomTask)}
assert tuple(_TASK_CLASSES) == TASK_NAMES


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
    return [((x, y, z), ta, tl) for (x, y, z, _, ta, tl) in spec._table()]


# ---------------------------------------------------------------------------
# Kernels
# ---------------------------------------------------------------------------
_TWO_PI = 2.0 * math.pi


@njit(cache=True, inline="always")
def _wrap(a):
    return math.pi - (math.pi - a) % _TWO_PI


@njit(cache=True, inline="always")
def _quintic(u):
    """s, s', s'' of s(u) = 10u^3 - 15u^4 + 6u^5 (u in [0, 1])."""
    u2 = u * u
    s = u2 * u * (10.0 + u * (-15.0 + 6.0 * u))
    ds = 30.0 * u2 * (1.0 + u * (-2.0 + u))
    dds = 60.0 * u * (1.0 + u * (-3.0 + 2.0 * u))
    return s, ds, dds


@njit(cache=True, inline="always")
def _time_warp(t, ramp):
    """tau, tau', tau'' of the start-from-rest warp (tau' = quintic(t / ramp))."""
    if ramp <= 0.0 or t >= ramp:
        return t - 0.5 * ramp, 1.0, 0.0
    u = t / ramp
    u2 = u * u
    big_h = u2 * u2 * (2.5 + u * (-3.0 + u))  # integral of the quintic
    s, ds, _ = _quintic(u)
    return ramp * big_h, s, ds / ramp


@njit(cache=True)
def _ref_hover(tp, out):
    for i in range(12):
        out[i] = 0.0
    out[0] = tp[1]
    out[1] = tp[2]
    out[2] = tp[3]
    out[9] = _wrap(tp[4])


@njit(cache=True)
def _ref_waypoints(tp, t, out):
    for i in range(12):
        out[i] = 0.0
    n = int(tp[1])
    j = n - 1  # hold at j unless a motion segment is found
    moving = False
    for i in range(n):
        b = 4 + 6 * i
        if i > 0 and t < tp[b + 4]:
            moving = True
            j = i
            break
        if t < tp[b + 5]:
            j = i
            break
    b = 4 + 6 * j
    if not moving:
        out[0] = tp[b]
        out[1] = tp[b + 1]
        out[2] = tp[b + 2]
        out[9] = _wrap(tp[b + 3])
        return
    a = b - 6
    t0 = tp[a + 5]
    dur = tp[b + 4] - t0
    u = (t - t0) / dur
    if u < 0.0:
        u = 0.0
    s, ds, dds = _quintic(u)
    ds /= dur
    dds /= dur * dur
    for k in range(3):
        d = tp[b + k] - tp[a + k]
        out[k] = tp[a + k] + d * s
        out[3 + k] = d * ds
        out[6 + k] = d * dds
    d = tp[b + 3] - tp[a + 3]
    out[9] = _wrap(tp[a + 3] + d * s)
    out[10] = d * ds
    out[11] = d * dds


@njit(cache=True)
def _ref_helix(tp, t, out):
    radius, freq, climb, z0, zmax, t1, tb, ramp = tp[1], tp[2], tp[3], tp[4], tp[5], tp[6], tp[7], tp[8]
    tau, dtau, ddtau = _time_warp(t, ramp)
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
        s, ds, _ = _quintic(u)
        z = z0 + climb * t1 + climb * tb * (u - big_h)
        dz = climb * (1.0 - s)
        ddz = -climb * ds / tb
    else:
        z, dz, ddz = zmax, 0.0, 0.0
    d2 = dtau * dtau
    out[0] = x
    out[1] = y
    out[2] = z
    out[3] = dx * dtau
    out[4] = dy * dtau
    out[5] = dz * dtau
    out[6] = ddx * d2 + dx * ddtau
    out[7] = ddy * d2 + dy * ddtau
    out[8] = ddz * d2 + dz * ddtau
    out[9] = 0.0
    out[10] = 0.0
    out[11] = 0.0


@njit(cache=True)
def _ref_random(tp, t, out):
    tau, dtau, ddtau = _time_warp(t, tp[1])
    d2 = dtau * dtau
    for c in range(4):
        p = 0.0
        dp = 0.0
        ddp = 0.0
        for k in range(3):
            b = 8 + 9 * c + 3 * k
            a, w, ph = tp[b], tp[b + 1], tp[b + 2]
            arg = w * tau + ph
            sn = math.sin(arg)
            cs = math.cos(arg)
            p += a * sn
            dp += a * w * cs
            ddp -= a * w * w * sn
        if c < 3:
            out[c] = tp[2 + c] + p
            out[3 + c] = dp * dtau
            out[6 + c] = ddp * d2 + dp * ddtau
        else:
            out[9] = _wrap(p)
            out[10] = dp * dtau
            out[11] = ddp * d2 + dp * ddtau


@njit(cache=True)
def reference(tp, t, out):
    """Write the 12-vector reference (``R`` layout) at time ``t >= 0`` s into ``out``.

    ``tp`` is a parameter vector from :meth:`TaskSpec.sample_params`. No allocation.
    An unknown type id writes NaN.
    """
    kind = int(tp[0])
    if kind == 0:
        _ref_hover(tp, out)
    elif kind == 1:
        _ref_waypoints(tp, t, out)
    elif kind == 2:
        _ref_helix(tp, t, out)
    elif kind == 3:
        _ref_random(tp, t, out)
    else:
        for i in range(12):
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
