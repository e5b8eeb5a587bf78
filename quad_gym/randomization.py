"""Per-episode parameter randomization: the plant flies perturbed values, the controller
is given only the nominal ones.

A :class:`Randomization` maps parameter names to a range of *relative* changes
``(lo, hi)``: each episode the plant's value is ``nominal * (1 + u)``, ``u ~ U(lo, hi)``
drawn independently per parameter from the env's RNG. ``lo == hi`` is a fixed
perturbation (no randomness), e.g. the paper's -10 % case.

Presets (``randomize=`` accepts any of these names):

============== ==================================================================
``none``       nominal plant
``paper``      -10 % fixed on mass, Jx, Jy, Jz, b, k and arm (scenario B). Note that
               it nearly cancels (b/m and k/J are unchanged; only roll/pitch
               effectiveness d b / J drops 10 %), so it is a weak robustness test.
``heavy``      a non-cancelling fixed case: mass +15 %, Jx, Jy, Jz +20 %, b -10 %,
               k -10 % (heavier, more sluggish vehicle with weaker rotors).
``uniform15``  +-15 % independently on mass, Jx, Jy, Jz, b, k, arm, drag_lin and
               drag_quad.
``uniform30``  +-30 % on the same parameters (the hard benchmark case).
============== ==================================================================

``randomize`` also accepts a float ``f`` (``+-f`` on the ``uniform`` set), a dict
``{name: f}`` or ``{name: (lo, hi)}``, or a :class:`Randomization`.

Absolute ranges: ``{name: ("abs", lo, hi)}`` draws the plant's value itself uniformly in
``[lo, hi]`` (SI units; ``lo == hi`` fixes it), for parameters whose nominal can be 0,
e.g. ``{"motor_tau": ("abs", 0.0, 0.05)}`` (a motor lag of 0 to 50 ms) or
``{"ground_effect": ("abs", 0.0, 1.0)}``. Every corner of the ranges must give a valid
vehicle (``check_extremes``, when the env is built). A relative range on a parameter whose nominal is 0 would change
nothing, so a ``randomize`` dict (or ``Randomization``) that asks for one is a
``ValueError`` saying so; the presets and the float shorthand are relative changes of
whatever their parameters are and leave a zero nominal at 0 (e.g. the Crazyflie's
``drag_quad``).

Per-rotor and vector fields: ``rotor_b_scale`` (nominal 1, relative or absolute) and
``com_offset`` (nominal 0: absolute, m) give every column the same range and draw each
independently, e.g. ``{"rotor_b_scale": ("abs", 0.95, 1.05), "com_offset": ("abs", -0.002,
0.002)}`` (a +-5 % spread per rotor, a +-2 mm offset per axis); their columns
(``rotor_b_scale1``..``4``, ``com_x``, ``com_y``, ``com_z``) can be given one by one
instead. ``motor_accel_max`` (rad/s^2, nominal 0 = no limit) takes an absolute range. A vehicle with
a battery (:func:`quad_gym.vehicle.with_battery`) randomizes ``battery_charge`` (0-1, the charge an
episode starts at), ``battery_resistance`` (Ohm) and ``battery_capacity`` (Ah), e.g.
``{"battery_charge": ("abs", 0.1, 1.0), "battery_resistance": ("abs", 0.163, 0.28)}``.
"""

from __future__ import annotations

import itertools
import math
import numbers
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np

from .presets import resolve_preset

from .vehicle import _ROTOR_EXTRAS, COLUMN_GROUPS, PARAM_NAMES, Vehicle, replace_columns

__all__ = ["Randomization", "RANDOMIZATION_PRESETS", "make_randomization", "RANDOMIZABLE"]

# Parameters that may be perturbed (rotor limits and g are design constants, not errors).
_BATTERY_RANDOMIZABLE = ("battery_capacity", "battery_charge", "battery_resistance")
RANDOMIZABLE = ("mass", "arm", "Jx", "Jy", "Jz", "b", "k", "drag_lin", "drag_quad", "motor_tau",
                "ground_effect", "rotor_drag_xy", "rotor_drag_z", "rot_damping", "motor_tau_down", "ground_effect_body",
                "rotor_flapping") + _ROTOR_EXTRAS + _BATTERY_RANDOMIZABLE
_UNIFORM_SET = ("mass", "Jx", "Jy", "Jz", "b", "k", "arm", "drag_lin", "drag_quad")
_PAPER_SET = ("mass", "Jx", "Jy", "Jz", "b", "k", "arm")


ABSOLUTE = "abs"  # marks an absolute range: (ABSOLUTE, lo, hi)


def _nominal(vehicle: Vehicle, name: str) -> float:
    """The value a relative range scales: a spin-down constant left at None is motor_tau's."""
    return vehicle.spin_down_tau if name == "motor_tau_down" else getattr(vehicle, name)

# Boxes of ranges (with their nominal vehicle and overrides) already found valid.
_VALID_EXTREMES: set = set()


def _is_number(v) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, (bool, np.bool_))  # numpy scalars too


@dataclass(frozen=True)
class Randomization:
    """Parameter ranges: ``{name: (lo, hi)}`` relative (``-1 < lo <= hi``, value
    ``nominal * (1 + u)``) or ``{name: ("abs", lo, hi)}`` absolute (value ``~ U(lo, hi)``).

    ``zero_nominal``: what a relative range does to a parameter whose nominal is 0:
    ``"error"`` (:meth:`check_vehicle` raises) or ``"keep"`` (it stays 0; the presets).
    """

    ranges: MappingProxyType = field(default_factory=lambda: MappingProxyType({}))
    zero_nominal: str = "error"

    def __post_init__(self):
        if self.zero_nominal not in ("error", "keep"):
            raise ValueError(f"Randomization.zero_nominal must be 'error' or 'keep', got {self.zero_nominal!r}")
        clean = {}
        for name, rng in _expand_groups(dict(self.ranges)).items():
            if name not in RANDOMIZABLE:
                raise ValueError(f"randomize: unknown parameter {name!r}; allowed: "
                                 f"{list(RANDOMIZABLE) + list(COLUMN_GROUPS)}")
            if isinstance(rng, (tuple, list)) and len(rng) == 3 and rng[0] == ABSOLUTE:
                lo, hi = rng[1], rng[2]
                if not (_is_number(lo) and _is_number(hi) and math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
                    raise ValueError(f"randomize[{name!r}] absolute range ('abs', lo, hi) must have finite "
                                     f"lo <= hi (SI units), got {rng!r}")
                clean[name] = (ABSOLUTE, float(lo), float(hi))
                continue
            if _is_number(rng):
                rng = (-abs(float(rng)), abs(float(rng)))
            try:
                if isinstance(rng, str) or len(rng) != 2 or not all(_is_number(v) for v in rng):
                    raise TypeError
                lo, hi = (float(rng[0]), float(rng[1]))
            except TypeError:
                raise ValueError(f"randomize[{name!r}] must be a number f (meaning +-f), a relative pair (lo, hi) "
                                 f"or an absolute range ('abs', lo, hi), got {rng!r}") from None
            if not (math.isfinite(lo) and math.isfinite(hi) and -1.0 < lo <= hi):
                raise ValueError(
                    f"randomize[{name!r}] relative range must satisfy -1 < lo <= hi (finite), got ({lo}, {hi})"
                )
            clean[name] = (lo, hi)
        object.__setattr__(self, "ranges", MappingProxyType(clean))

    def __reduce__(self):
        # A MappingProxyType cannot be pickled or deep-copied; rebuild from a plain dict
        # (re-validated by __post_init__), so envs, configs and specs pickle.
        return (type(self), (dict(self.ranges), self.zero_nominal))

    @staticmethod
    def _bounds(rng) -> tuple:
        return (rng[1], rng[2]) if rng[0] == ABSOLUTE else rng

    @property
    def is_random(self) -> bool:
        return any(lo != hi for lo, hi in map(self._bounds, self.ranges.values()))

    def check_vehicle(self, nominal: Vehicle) -> None:
        """Raise ``ValueError`` for a relative range on a parameter whose nominal is 0 (it
        would change nothing) unless ``zero_nominal="keep"``. (Whether every draw gives a
        valid vehicle is :meth:`check_extremes`.) A battery parameter needs a vehicle with a battery,
        and an absolute capacity range above 0 (0 is no battery)."""
        battery = [n for n in self.ranges if n in _BATTERY_RANDOMIZABLE]
        if battery and nominal.battery_capacity == 0.0:
            raise ValueError(f"randomize{battery}: the vehicle has no battery (battery_capacity 0); give it one, "
                             f"e.g. vehicle=quad_gym.vehicle.with_battery('crazyflie2')")
        capacity = self.ranges.get("battery_capacity", ("rel",))
        if capacity[0] == ABSOLUTE and capacity[1] <= 0.0:
            raise ValueError(f"randomize['battery_capacity'] = {capacity!r} must stay above 0 Ah (0 is no battery)")
        if self.zero_nominal == "keep":
            return
        for name, rng in self.ranges.items():
            if rng[0] != ABSOLUTE and rng != (0.0, 0.0) and _nominal(nominal, name) == 0.0:
                raise ValueError(
                    f"randomize[{name!r}] = {rng!r} is relative, but the nominal {name} is 0, so it would change "
                    f"nothing; give an absolute range in SI units instead, e.g. {{{name!r}: ('abs', lo, hi)}}"
                )

    def draws(self, rng: np.random.Generator) -> dict:
        """One episode's draws ``{name: (kind, value)}``, kind ``"rel"`` (the change u) or
        ``"abs"`` (the value); fixed order (PARAM_NAMES), one uniform per random range."""
        out = {}
        for name in PARAM_NAMES:
            if name in self.ranges:
                r = self.ranges[name]
                lo, hi = self._bounds(r)
                out[name] = (ABSOLUTE if r[0] == ABSOLUTE else "rel", lo if lo == hi else float(rng.uniform(lo, hi)))
        return out

    def factors(self, rng: np.random.Generator) -> dict:
        """Draw the relative changes ``u`` of the relative ranges for one episode (the same
        generator draws as :meth:`draws`, whose absolute values are left out)."""
        return {name: u for name, (kind, u) in self.draws(rng).items() if kind == "rel"}

    def sample(self, nominal: Vehicle, rng: np.random.Generator) -> Vehicle:
        """The plant for one episode: ``nominal * (1 + u)`` for every relative range, the
        drawn value for every absolute one."""
        changes = {name: (v if kind == ABSOLUTE else _nominal(nominal, name) * (1.0 + v))
                   for name, (kind, v) in self.draws(rng).items()}
        try:
            return replace_columns(nominal, changes)
        except ValueError as e:
            raise ValueError(f"randomize: the perturbed plant is not a valid vehicle: {e}") from None

    def as_dict(self) -> dict:
        return {k: list(v) for k, v in self.ranges.items()}

    def check_extremes(self, nominal: Vehicle, plant_overrides: dict | None = None) -> None:
        """Raise ``ValueError`` if some episode could draw a plant that is not a valid vehicle
        (e.g. one that cannot hover), naming the parameters; call it at construction.

        Every corner of the box of ranges is built (each randomized parameter at its low
        and at its high end, ``plant_overrides`` applied after, as at a reset): the vehicle
        checks are monotone in each parameter, so a box whose corners are all valid holds
        only valid plants (the four ``rotor_b_scale`` columns count as one). At most 2^10 corners (~20 ms for ``uniform30``; a box found
        valid is remembered, so constructing many envs of one config checks it once).
        """
        overrides = dict(plant_overrides or {})
        try:
            key = (tuple(sorted(self.ranges.items())), nominal, tuple(sorted(overrides.items())))
            hash(key)
        except TypeError:
            key = None
        if key is not None and key in _VALID_EXTREMES:
            return
        self._check_corners(nominal, overrides)
        if key is not None:
            if len(_VALID_EXTREMES) > 256:
                _VALID_EXTREMES.clear()
            _VALID_EXTREMES.add(key)

    def _check_corners(self, nominal: Vehicle, overrides: dict) -> None:
        names = [n for n in PARAM_NAMES if n in self.ranges]
        ends = [sorted(set(self._bounds(self.ranges[n]))) for n in names]
        absolute = [self.ranges[n][0] == ABSOLUTE for n in names]

        def plant(us):
            changes = {n: (u if ab else _nominal(nominal, n) * (1.0 + u)) for n, u, ab in zip(names, us, absolute)}
            return replace_columns(nominal, changes).replace(**overrides)

        # Each rotor's checks depend on its own scale alone, monotonically, so the scale columns
        # move together: all at their low ends, then all at their high ends reach every rotor's
        # extremes (2 corners for the four instead of 16).
        tied = [k for k, n in enumerate(names) if n in COLUMN_GROUPS["rotor_b_scale"]]
        axes = [[k] for k in range(len(names)) if k not in tied] + ([tied] if tied else [])

        def corners():
            for choice in itertools.product(*(range(max(len(ends[k]) for k in axis)) for axis in axes)):
                corner = [0.0] * len(names)
                for axis, c in zip(axes, choice):
                    for k in axis:
                        corner[k] = ends[k][min(c, len(ends[k]) - 1)]
                yield tuple(corner)

        for corner in corners():
            try:
                plant(corner)
            except ValueError as e:
                # Name the parameters whose move to the other end (or to nominal) alone
                # makes this corner valid: those the range must narrow.
                culprits = []
                for k, n in enumerate(names):
                    for u in (*ends[k], _nominal(nominal, n) if absolute[k] else 0.0):
                        if u == corner[k]:
                            continue
                        try:
                            plant(corner[:k] + (u,) + corner[k + 1:])
                        except ValueError:
                            continue
                        culprits.append(n)
                        break
                culprits = culprits or names
                at = ", ".join(f"{n} = {corner[names.index(n)]:g}" if absolute[names.index(n)]
                               else f"{n} {corner[names.index(n)]:+.0%}" for n in culprits)
                extra = f" with plant_overrides {overrides}" if overrides else ""
                raise ValueError(
                    f"randomize: the ranges of {culprits} can draw a plant that is not a valid vehicle "
                    f"(at {at}{extra}: {e}); narrow them"
                ) from None


def _expand_groups(ranges: dict) -> dict:
    """A tuple field's key (``COLUMN_GROUPS``: ``rotor_b_scale``, ``com_offset``) becomes the
    same range on each of its columns, each drawn independently."""
    out = {}
    for name, rng in ranges.items():
        for column in COLUMN_GROUPS.get(name, (name,)):
            if column in out:
                raise ValueError(f"randomize: {column!r} is given twice (once through {name!r}); give either "
                                 f"the field or its columns {list(COLUMN_GROUPS.get(name, ()))}")
            out[column] = rng
    return out


def _fixed(names, u):
    return Randomization(MappingProxyType({n: (u, u) for n in names}), zero_nominal="keep")


def _sym(names, f):
    return Randomization(MappingProxyType({n: (-f, f) for n in names}), zero_nominal="keep")


RANDOMIZATION_PRESETS = MappingProxyType(
    {
        "none": Randomization(),
        "paper": _fixed(_PAPER_SET, -0.10),
        "heavy": Randomization(
            MappingProxyType(
                {"mass": (0.15, 0.15), "Jx": (0.2, 0.2), "Jy": (0.2, 0.2), "Jz": (0.2, 0.2), "b": (-0.1, -0.1), "k": (-0.1, -0.1)}
            ),
            zero_nominal="keep",
        ),
        "uniform15": _sym(_UNIFORM_SET, 0.15),
        "uniform30": _sym(_UNIFORM_SET, 0.30),
    }
)


def make_randomization(randomize) -> Randomization:
    """Resolve the env's ``randomize=`` argument (see module docstring)."""
    return resolve_preset("randomize", randomize, Randomization, RANDOMIZATION_PRESETS, default="none",
                          from_dict=lambda d: Randomization(MappingProxyType(d)), other=_randomization_other)


def _randomization_other(randomize):
    """``False`` (no randomization) and a number ``f`` (every parameter within +-f)."""
    if randomize is False:
        return RANDOMIZATION_PRESETS["none"]
    if isinstance(randomize, numbers.Real) and not isinstance(randomize, bool):  # numpy scalars too
        f = float(randomize)
        if not (math.isfinite(f) and 0.0 <= f < 1.0):
            raise ValueError(f"randomize as a number is the symmetric relative range f, need 0 <= f < 1, got {f}")
        return _sym(_UNIFORM_SET, f)
    return None
