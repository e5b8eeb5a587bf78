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
"""

from __future__ import annotations

import itertools
import math
import numbers
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np

from .vehicle import PARAM_NAMES, Vehicle

__all__ = ["Randomization", "RANDOMIZATION_PRESETS", "make_randomization", "RANDOMIZABLE"]

# Parameters that may be perturbed (rotor limits and g are design constants, not errors).
RANDOMIZABLE = ("mass", "arm", "Jx", "Jy", "Jz", "b", "k", "drag_lin", "drag_quad", "motor_tau",
                "ground_effect", "rotor_drag_xy", "rotor_drag_z", "rot_damping")
_UNIFORM_SET = ("mass", "Jx", "Jy", "Jz", "b", "k", "arm", "drag_lin", "drag_quad")
_PAPER_SET = ("mass", "Jx", "Jy", "Jz", "b", "k", "arm")


# Boxes of ranges (with their nominal vehicle and overrides) already found valid.
_VALID_EXTREMES: set = set()


@dataclass(frozen=True)
class Randomization:
    """Relative parameter ranges ``{name: (lo, hi)}`` with ``-1 < lo <= hi``."""

    ranges: MappingProxyType = field(default_factory=lambda: MappingProxyType({}))

    def __post_init__(self):
        clean = {}
        for name, rng in dict(self.ranges).items():
            if name not in RANDOMIZABLE:
                raise ValueError(f"randomize: unknown parameter {name!r}; allowed: {list(RANDOMIZABLE)}")
            if isinstance(rng, numbers.Real) and not isinstance(rng, bool):  # numpy scalars too
                rng = (-abs(float(rng)), abs(float(rng)))
            try:
                lo, hi = (float(rng[0]), float(rng[1]))
            except (TypeError, IndexError, ValueError):
                raise ValueError(f"randomize[{name!r}] must be a number f (meaning +-f) or a pair (lo, hi), got {rng!r}") from None
            if not (math.isfinite(lo) and math.isfinite(hi) and -1.0 < lo <= hi):
                raise ValueError(
                    f"randomize[{name!r}] relative range must satisfy -1 < lo <= hi (finite), got ({lo}, {hi})"
                )
            clean[name] = (lo, hi)
        object.__setattr__(self, "ranges", MappingProxyType(clean))

    def __reduce__(self):
        # A MappingProxyType cannot be pickled or deep-copied; rebuild from a plain dict
        # (re-validated by __post_init__), so envs, configs and specs pickle.
        return (type(self), (dict(self.ranges),))

    @property
    def is_random(self) -> bool:
        return any(lo != hi for lo, hi in self.ranges.values())

    def factors(self, rng: np.random.Generator) -> dict:
        """Draw the relative changes ``u`` for one episode (fixed order: PARAM_NAMES)."""
        out = {}
        for name in PARAM_NAMES:
            if name in self.ranges:
                lo, hi = self.ranges[name]
                out[name] = lo if lo == hi else float(rng.uniform(lo, hi))
        return out

    def sample(self, nominal: Vehicle, rng: np.random.Generator) -> Vehicle:
        """The plant for one episode: ``nominal * (1 + u)`` for every perturbed parameter."""
        changes = {name: getattr(nominal, name) * (1.0 + u) for name, u in self.factors(rng).items()}
        try:
            return nominal.replace(**changes) if changes else nominal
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
        only valid plants. At most 2^10 corners (~20 ms for ``uniform30``; a box found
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
        ends = [sorted(set(self.ranges[n])) for n in names]

        def plant(us):
            changes = {n: getattr(nominal, n) * (1.0 + u) for n, u in zip(names, us)}
            return nominal.replace(**changes).replace(**overrides)

        for corner in itertools.product(*ends):
            try:
                plant(corner)
            except ValueError as e:
                # Name the parameters whose move to the other end (or to nominal) alone
                # makes this corner valid: those the range must narrow.
                culprits = []
                for k, n in enumerate(names):
                    for u in (*ends[k], 0.0):
                        if u == corner[k]:
                            continue
                        try:
                            plant(corner[:k] + (u,) + corner[k + 1:])
                        except ValueError:
                            continue
                        culprits.append(n)
                        break
                culprits = culprits or names
                at = ", ".join(f"{n} {corner[names.index(n)]:+.0%}" for n in culprits)
                extra = f" with plant_overrides {overrides}" if overrides else ""
                raise ValueError(
                    f"randomize: the ranges of {culprits} can draw a plant that is not a valid vehicle "
                    f"(at {at}{extra}: {e}); narrow them"
                ) from None


def _fixed(names, u):
    return Randomization(MappingProxyType({n: (u, u) for n in names}))


def _sym(names, f):
    return Randomization(MappingProxyType({n: (-f, f) for n in names}))


RANDOMIZATION_PRESETS = MappingProxyType(
    {
        "none": Randomization(),
        "paper": _fixed(_PAPER_SET, -0.10),
        "heavy": Randomization(
            MappingProxyType(
                {"mass": (0.15, 0.15), "Jx": (0.2, 0.2), "Jy": (0.2, 0.2), "Jz": (0.2, 0.2), "b": (-0.1, -0.1), "k": (-0.1, -0.1)}
            )
        ),
        "uniform15": _sym(_UNIFORM_SET, 0.15),
        "uniform30": _sym(_UNIFORM_SET, 0.30),
    }
)


def make_randomization(randomize) -> Randomization:
    """Resolve the env's ``randomize=`` argument (see module docstring)."""
    if randomize is None or randomize is False:
        return RANDOMIZATION_PRESETS["none"]
    if isinstance(randomize, Randomization):
        return randomize
    if isinstance(randomize, str):
        if randomize not in RANDOMIZATION_PRESETS:
            raise ValueError(f"randomize: unknown preset {randomize!r}; allowed: {list(RANDOMIZATION_PRESETS)}")
        return RANDOMIZATION_PRESETS[randomize]
    if isinstance(randomize, numbers.Real) and not isinstance(randomize, bool):  # numpy scalars too
        f = float(randomize)
        if not (math.isfinite(f) and 0.0 <= f < 1.0):
            raise ValueError(f"randomize as a number is the symmetric relative range f, need 0 <= f < 1, got {f}")
        return _sym(_UNIFORM_SET, f)
    if isinstance(randomize, dict):
        return Randomization(MappingProxyType(dict(randomize)))
    raise ValueError(
        f"randomize must be None, a preset name {list(RANDOMIZATION_PRESETS)}, a number, a dict or a "
        f"Randomization, got {type(randomize).__name__}"
    )
