"""``waypoints``: scenario A of the paper, waypoints joined by bounded minimum-jerk segments.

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

Parameter vector (after ``tp[TASK_TYPE]``): ``COUNT``, ``HOLD``, ``START_HOLD``, then one
row of ``ROW_SIZE`` per waypoint from ``TABLE_AT``: x, y, z, unwrapped yaw, t_arrive,
t_leave.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

from numba import njit

from ..envs.layout import REF_ACC_AT, REF_POS_AT, REF_SIZE, REF_VEL_AT, REF_YAW, REF_YAW_ACC, REF_YAW_RATE
from ._common import QUINTIC_PEAK_ACC, QUINTIC_PEAK_VEL, TASK_BODY_AT, TASK_PARAM_SIZE, TaskSpec, check, quintic, wrap, \
    wrap_angle

NAME = "waypoints"
COUNT = TASK_BODY_AT
HOLD = TASK_BODY_AT + 1  # s
START_HOLD = TASK_BODY_AT + 2  # s
TABLE_AT = TASK_BODY_AT + 3
ROW_XYZ_AT, ROW_YAW, ROW_T_ARRIVE, ROW_T_LEAVE = 0, 3, 4, 5
ROW_SIZE = 6
MAX_WAYPOINTS = (TASK_PARAM_SIZE - TABLE_AT) // ROW_SIZE  # 10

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
    type_id: ClassVar[int] = 1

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
            raise ValueError(f"{own}.waypoints must be a sequence of (x, y, z[, yaw]), got {self.waypoints!r}") from None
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
            object.__setattr__(self, opt, check(own, opt, getattr(self, opt), low=0.0, low_open=True))
        for opt in ("hold", "start_hold"):
            object.__setattr__(self, opt, check(own, opt, getattr(self, opt), low=0.0))
        super().__post_init__()

    def _segment_time(self, dist: float, dyaw: float) -> float:
        return max(
            QUINTIC_PEAK_VEL * dist / self.max_speed,
            math.sqrt(QUINTIC_PEAK_ACC * dist / self.max_acc),
            QUINTIC_PEAK_VEL * abs(dyaw) / self.max_yaw_rate,
            math.sqrt(QUINTIC_PEAK_ACC * abs(dyaw) / self.max_yaw_acc),
        )

    def _table(self) -> list:
        """Rows (x, y, z, unwrapped yaw, t_arrive, t_leave)."""
        out = []
        prev = None
        for x, y, z, yaw in self.waypoints:
            if prev is None:
                yaw_u = wrap_angle(yaw)
                t_arr, t_leave = 0.0, self.start_hold
            else:
                px, py, pz, pyaw, _, pleave = prev
                yaw_u = pyaw + wrap_angle(yaw - pyaw)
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
        tp[COUNT] = float(len(table))
        tp[HOLD] = self.hold
        tp[START_HOLD] = self.start_hold
        for i, row in enumerate(table):
            b = TABLE_AT + ROW_SIZE * i
            tp[b : b + ROW_SIZE] = row



def schedule(spec: WaypointsTask) -> list:
    """``[(xyz, t_arrive, t_leave), ...]`` of a waypoints spec (see ``waypoint_schedule``)."""
    return [((x, y, z), ta, tl) for (x, y, z, _, ta, tl) in spec._table()]


@njit(cache=True)
def reference_kernel(tp, t, out):
    """The reference at ``t``: hold, or a quintic segment between consecutive waypoints."""
    for i in range(REF_SIZE):
        out[i] = 0.0
    n = int(tp[COUNT])
    j = n - 1  # hold at j unless a motion segment is found
    moving = False
    for i in range(n):
        b = TABLE_AT + ROW_SIZE * i
        if i > 0 and t < tp[b + ROW_T_ARRIVE]:
            moving = True
            j = i
            break
        if t < tp[b + ROW_T_LEAVE]:
            j = i
            break
    b = TABLE_AT + ROW_SIZE * j
    if not moving:
        for k in range(3):
            out[REF_POS_AT + k] = tp[b + ROW_XYZ_AT + k]
        out[REF_YAW] = wrap(tp[b + ROW_YAW])
        return
    a = b - ROW_SIZE
    t0 = tp[a + ROW_T_LEAVE]
    dur = tp[b + ROW_T_ARRIVE] - t0
    u = (t - t0) / dur
    if u < 0.0:
        u = 0.0
    s, ds, dds = quintic(u)
    ds /= dur
    dds /= dur * dur
    for k in range(3):
        d = tp[b + ROW_XYZ_AT + k] - tp[a + ROW_XYZ_AT + k]
        out[REF_POS_AT + k] = tp[a + ROW_XYZ_AT + k] + d * s
        out[REF_VEL_AT + k] = d * ds
        out[REF_ACC_AT + k] = d * dds
    d = tp[b + ROW_YAW] - tp[a + ROW_YAW]
    out[REF_YAW] = wrap(tp[a + ROW_YAW] + d * s)
    out[REF_YAW_RATE] = d * ds
    out[REF_YAW_ACC] = d * dds
