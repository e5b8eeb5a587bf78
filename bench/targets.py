"""Targets against a reference entrant: ``quad-gym bench --targets FILE`` (TOML or JSON).

A targets file bounds, per scenario, an entrant's aggregate against the reference's on the
same episodes (``reference``, default ``agdi``)::

    reference = "agdi"                  # optional
    entrants = ["ppo_residual_agdi"]    # optional; default: every learned entrant (a policy or a set)

    [helix_paper]
    position_rmse = 0.70                # IQM over runs x episodes <= 0.70 x the reference's IQM
    chatter = 2.0
    [hard]
    max_terminated = 0.25               # fraction of episodes terminated, absolute
    min_success = 0.75                  # fraction of episodes that succeeded, absolute

Ratio keys (:data:`RATIO_METRICS`) compare IQMs (``bench/aggregate.py``); rate keys
(:data:`RATE_KEYS`) bound the mean rate itself, since a ratio to a reference that never
terminates means nothing. The file is read and checked before any episode flies
(:func:`load_targets`, :func:`check_against_plan`); after the run :func:`evaluate` gives one
row per (entrant, scenario, key), and ``quad-gym bench`` exits 1 when a target is unmet.
"""

from __future__ import annotations

import json
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

from quad_gym import safe_io

__all__ = ["RATIO_METRICS", "RATE_KEYS", "Target", "Targets", "TargetsError", "load_targets", "learned_groups",
           "checked_entrants", "check_against_plan",
           "evaluate", "format_targets", "write_targets"]

#: Metrics bounded as the ratio of the entrant's IQM to the reference's.
RATIO_METRICS = ("position_rmse", "position_max", "chatter")
#: Rate keys: (aggregate metric, whether the bound is an upper one).
RATE_KEYS = {"max_terminated": ("terminated", True), "min_success": ("success", False)}
TARGETS_FILE = "targets.txt"


class TargetsError(ValueError):
    """A targets file that cannot be used (one line naming the file and the key)."""


@dataclass(frozen=True)
class Target:
    scenario: str
    key: str  # a RATIO_METRICS name or a RATE_KEYS name
    bound: float

    @property
    def is_ratio(self) -> bool:
        return self.key in RATIO_METRICS


@dataclass(frozen=True)
class Targets:
    path: str
    reference: str
    entrants: tuple | None  # None: every learned entrant
    targets: tuple

    @property
    def scenarios(self) -> list:
        return list(dict.fromkeys(t.scenario for t in self.targets))


def _read(path: Path) -> dict:
    try:
        text = safe_io.read_bytes(path, "--targets file")  # a regular file, size-capped
    except FileNotFoundError:
        raise TargetsError(f"--targets: {path} is not a file") from None
    except (OSError, ValueError) as e:
        raise TargetsError(f"--targets: {e}") from None
    try:
        if path.suffix.lower() == ".json":
            doc = json.loads(text)
        elif path.suffix.lower() == ".toml":
            doc = tomllib.loads(text.decode("utf-8"))
        else:
            raise TargetsError(f"--targets: {path} must end in .toml or .json")
    except (UnicodeDecodeError, json.JSONDecodeError, tomllib.TOMLDecodeError) as e:
        raise TargetsError(f"--targets: {path} is not valid {path.suffix[1:].upper()}: "
                           f"{str(e).splitlines()[0]}") from None
    if not isinstance(doc, dict):
        raise TargetsError(f"--targets: {path} must hold a table (object) of scenarios")
    return doc


def load_targets(path, known_scenarios) -> Targets:
    """Parse and check a targets file; ``known_scenarios``: the scenario names it may name."""
    path = Path(path)
    doc = dict(_read(path))
    where = f"--targets {path}"
    reference = doc.pop("reference", "agdi")
    if not isinstance(reference, str) or not reference:
        raise TargetsError(f"{where}: 'reference' must be an entrant name (a string)")
    entrants = doc.pop("entrants", None)
    if entrants is not None:
        if not (isinstance(entrants, list) and entrants and all(isinstance(e, str) and e for e in entrants)):
            raise TargetsError(f"{where}: 'entrants' must be a non-empty list of entrant names")
        entrants = tuple(entrants)
    allowed = (*RATIO_METRICS, *RATE_KEYS)
    targets = []
    for scenario, bounds in doc.items():
        if scenario not in known_scenarios:
            raise TargetsError(f"{where}: unknown scenario {scenario!r}; allowed: {', '.join(known_scenarios)} "
                               "(and the keys 'reference', 'entrants')")
        if not isinstance(bounds, dict) or not bounds:
            raise TargetsError(f"{where}: [{scenario}] must be a table of bounds ({', '.join(allowed)})")
        for key, bound in bounds.items():
            name = f"{scenario}.{key}"
            if key not in allowed:
                raise TargetsError(f"{where}: unknown key {name!r}; allowed: {', '.join(allowed)}")
            if isinstance(bound, bool) or not isinstance(bound, (int, float)) or not math.isfinite(bound):
                raise TargetsError(f"{where}: {name} must be a finite number, got {bound!r}")
            if key in RATIO_METRICS and bound <= 0:
                raise TargetsError(f"{where}: {name} is a ratio to {reference!r} and must be > 0, got {bound!r}")
            if key in RATE_KEYS and not 0 <= bound <= 1:
                raise TargetsError(f"{where}: {name} is a fraction of episodes and must be in [0, 1], got {bound!r}")
            targets.append(Target(scenario, key, float(bound)))
    if not targets:
        raise TargetsError(f"{where}: no targets (give at least one [scenario] table with a bound)")
    return Targets(str(path), reference, entrants, tuple(targets))


def learned_groups(plan, groups: dict) -> list:
    """The groups whose runs are learned policies (not registered controllers)."""
    kind = {e.name: e.kind for e in plan.entrants}
    return [g for g, runs in groups.items() if any(kind.get(r) != "controller" for r in runs)]


def checked_entrants(targets: Targets, groups: dict, learned) -> list:
    """The entrants a file checks: its ``entrants``, else every learned group but the reference."""
    if targets.entrants is not None:
        return list(targets.entrants)
    return [g for g in groups if g != targets.reference and g in learned]


def check_against_plan(targets: Targets, plan, groups: dict) -> None:
    """Raise :class:`TargetsError` unless the run flies every scenario, the reference and the
    entrants the file names, and has an entrant to check (``groups``: :func:`bench.aggregate.groups`)."""
    where = f"--targets {targets.path}"
    missing = [s for s in targets.scenarios if s not in plan.scenarios]
    if missing:
        raise TargetsError(f"{where}: scenario(s) {missing} are not in this run's --scenarios")
    if targets.reference not in groups:
        raise TargetsError(f"{where}: reference {targets.reference!r} is not an entrant of this run; "
                           f"entrants: {', '.join(groups)}")
    for e in targets.entrants or ():
        if e not in groups:
            raise TargetsError(f"{where}: entrant {e!r} is not an entrant of this run; entrants: {', '.join(groups)}")
        if e == targets.reference:
            raise TargetsError(f"{where}: entrant {e!r} is the reference itself")
    if not checked_entrants(targets, groups, learned_groups(plan, groups)):
        raise TargetsError(f"{where}: no learned entrant in this run to check; name entrants with 'entrants'")


def evaluate(targets: Targets, agg: dict, groups: dict, learned) -> list:
    """One dict per (entrant, target): ``entrant, scenario, key, value, bound, met``. ``agg``:
    :func:`bench.aggregate.aggregate_rows`; ``learned``: the group names that are learned.
    A value that cannot be computed (no data, a reference IQM of 0) is NaN and unmet."""
    out = []
    for ent in checked_entrants(targets, groups, learned):
        for t in targets.targets:
            per = agg.get(t.scenario, {})
            value = math.nan
            if t.is_ratio and ent in per and targets.reference in per:
                ref = per[targets.reference][t.key]["iqm"]
                value = per[ent][t.key]["iqm"] / ref if ref and math.isfinite(ref) else math.nan
            elif not t.is_ratio and ent in per:
                value = per[ent][RATE_KEYS[t.key][0]]["mean"]
            upper = t.is_ratio or RATE_KEYS[t.key][1]
            met = math.isfinite(value) and (value <= t.bound if upper else value >= t.bound)
            out.append({"entrant": ent, "scenario": t.scenario, "key": t.key, "value": value, "bound": t.bound,
                        "met": bool(met)})
    return out


def format_targets(targets: Targets, results: list) -> str:
    """The table: one line per (entrant, target), then each entrant's count of targets met."""
    lines = [f"Targets ({targets.path}; ratios: IQM over the reference {targets.reference!r}'s IQM on the same "
             "episodes; max_/min_: fractions of episodes)"]
    w = max([len("entrant")] + [len(r["entrant"]) for r in results]) + 2
    lines.append(f"{'entrant':<{w}}{'scenario':<22}{'target':<16}{'value':>10}{'bound':>10}  met")
    for r in results:
        op = ">=" if r["key"] == "min_success" else "<="
        value = "—" if not math.isfinite(r["value"]) else f"{r['value']:.3f}"
        lines.append(f"{r['entrant']:<{w}}{r['scenario']:<22}{r['key']:<16}{value:>10}{op:>4}{r['bound']:>6.3g}  "
                     f"{'yes' if r['met'] else 'NO'}")
    for ent in dict.fromkeys(r["entrant"] for r in results):
        mine = [r for r in results if r["entrant"] == ent]
        lines.append(f"{ent}: {sum(r['met'] for r in mine)} of {len(mine)} targets met")
    return "\n".join(lines)


def write_targets(out, table: str) -> Path:
    path = Path(out) / TARGETS_FILE
    safe_io.write_text(path, table + "\n", "targets table")
    return path
