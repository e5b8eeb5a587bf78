"""``hover``: hold a point (optionally a random one).

Hold ``position=(0, 0, 5)`` m with ``yaw=0``. Optional randomisation: a uniform offset
in ``[-spread, spread]`` per axis and a uniform yaw in ``[-yaw_spread, yaw_spread]``
(both 0 by default, i.e. deterministic).

Parameter vector (after ``tp[TASK_TYPE]``): ``POINT_AT`` x, y, z; ``YAW``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from numba import njit

from ..envs.layout import REF_POS_AT, REF_SIZE, REF_YAW
from ._common import TASK_BODY_AT, TaskSpec, as_generator, check, vec3, wrap, wrap_angle

NAME = "hover"
POINT_AT = TASK_BODY_AT  # x, y, z (m)
YAW = POINT_AT + 3  # rad


@dataclass(frozen=True)
class HoverTask(TaskSpec):
    """Hold a point (optionally a random one)."""

    name: ClassVar[str] = "hover"
    type_id: ClassVar[int] = 0

    position: tuple = (0.0, 0.0, 5.0)  # m
    yaw: float = 0.0  # rad
    spread: float = 0.0  # m, uniform random offset per axis in [-spread, spread]
    yaw_spread: float = 0.0  # rad, uniform random yaw offset in [-yaw_spread, yaw_spread]

    def _default_duration(self) -> float:
        return 10.0

    def __post_init__(self) -> None:
        own = type(self).__name__
        pos = vec3(own, "position", self.position)
        object.__setattr__(self, "position", pos)
        object.__setattr__(self, "yaw", check(own, "yaw", self.yaw, low=-math.pi, high=math.pi))
        object.__setattr__(self, "spread", check(own, "spread", self.spread, low=0.0))
        object.__setattr__(self, "yaw_spread", check(own, "yaw_spread", self.yaw_spread, low=0.0, high=math.pi))
        if pos[2] - self.spread <= 0.0:
            raise ValueError(
                f"{own}.position z={pos[2]} minus spread={self.spread} must be > 0 (above ground)"
            )
        super().__post_init__()

    def _fill(self, tp, rng) -> None:
        pos = np.array(self.position)
        yaw = self.yaw
        if self.spread > 0.0 or self.yaw_spread > 0.0:
            g = as_generator(rng)
            pos = pos + g.uniform(-1.0, 1.0, 3) * self.spread
            yaw = wrap_angle(yaw + g.uniform(-1.0, 1.0) * self.yaw_spread)
        tp[POINT_AT : POINT_AT + 3] = pos
        tp[YAW] = yaw



@njit(cache=True)
def reference_kernel(tp, t, out):
    """The reference at ``t`` (constant: the point)."""
    for i in range(REF_SIZE):
        out[i] = 0.0
    for k in range(3):
        out[REF_POS_AT + k] = tp[POINT_AT + k]
    out[REF_YAW] = wrap(tp[YAW])
