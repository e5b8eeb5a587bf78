"""The from-scratch tracker's issue-14 item-3 targets, read from ``quad-gym bench`` aggregates.

    python scripts/scratch_targets.py runs/val_NAME [more bench folders ...]

For every learned entrant (a set or a single run) of each folder's ``aggregate.json``, against
the ``agdi`` entrant of the same folder (same episodes): position-RMSE IQM ratio to AGDI on
hover_gusts and waypoints, termination rates, and which of the five targets are met:
hover_gusts and waypoints ratio <= 1.5, no termination on hover_gusts nor on waypoints,
``hard`` survived (not terminated) in >= 75 % of episodes. ``score`` = targets met; ``mean
ratio`` = mean of the two RMSE ratios (the tie-break of the rule in
benchmarks/results/scratch_tracker/RULE.md and RULE-round2.md); ``shortfall`` = how far the three
graded targets are missed, in log units, ``max(0, ln(hover ratio / 1.5)) + max(0, ln(waypoints ratio
/ 1.5)) + max(0, ln(0.75 / hard survived))`` (0 when all three are met; the second key of round 10's
rule, RULE-round10.md).
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_ratios import learned_entrants, ratio_to_agdi  # noqa: E402

RATIO_BOUND = 1.5
RATIO_SCENARIOS = ("hover_gusts", "waypoints")
HARD_SURVIVED = 0.75
TARGETS = ("hover_gusts", "waypoints", "hover_gusts_no_term", "waypoints_no_term", "hard_survived")


def shortfall(r: dict) -> float:
    """Sum of the log misses of the graded targets a row has (a hard case never survived: inf)."""
    total = sum(max(0.0, math.log(r[n] / RATIO_BOUND)) for n in RATIO_SCENARIOS if n in r)
    if "hard_survived" in r:
        total += max(0.0, math.log(HARD_SURVIVED / r["hard_survived"])) if r["hard_survived"] > 0 else math.inf
    return total


def rows(folder) -> list[dict]:
    out = []
    for ent, sc in learned_entrants(folder):
        r = {"folder": str(folder), "entrant": ent, "met": []}
        for name in RATIO_SCENARIOS:
            if name not in sc:
                continue
            r[name] = ratio_to_agdi(sc, name, ent)
            r[f"{name}_terminated"] = sc[name][ent]["terminated"]["mean"]
            if r[name] <= RATIO_BOUND:
                r["met"].append(name)
            if r[f"{name}_terminated"] == 0:
                r["met"].append(f"{name}_no_term")
        if "hard" in sc:
            r["hard_survived"] = 1.0 - sc["hard"][ent]["terminated"]["mean"]
            if r["hard_survived"] >= HARD_SURVIVED:
                r["met"].append("hard_survived")
        ratios = [r[n] for n in RATIO_SCENARIOS if n in r]
        r["mean_ratio"] = sum(ratios) / len(ratios) if ratios else float("nan")
        r["shortfall"] = shortfall(r)
        out.append(r)
    return out


def main(argv=None) -> int:
    folders = (argv if argv is not None else sys.argv[1:]) or ["runs/bench_scratch"]
    head = ["entrant", "hover ratio", "hover term.", "waypoints ratio", "wp term.", "hard survived", "score",
            "mean ratio", "shortfall"]
    print(" | ".join(head))
    for f in folders:
        for r in rows(f):
            cells = [r["entrant"]]
            for n in RATIO_SCENARIOS:
                cells += [f"{r[n]:.3f}" if n in r else "-", f"{r[f'{n}_terminated']:.3f}" if n in r else "-"]
            cells += [f"{r['hard_survived']:.3f}" if "hard_survived" in r else "-", f"{len(r['met'])}/5",
                      f"{r['mean_ratio']:.3f}", f"{r['shortfall']:.3f}"]
            print(" | ".join(cells))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
