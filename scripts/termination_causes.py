"""How the episodes of a ``quad-gym bench`` folder ended, per entrant (runs of a set pooled).

    python scripts/termination_causes.py runs/bench_scratch_r10 [--scenario hard]

Reads ``results.jsonl`` with the bench's own reader (:func:`bench.results.read_rows`: one checked row
per episode; ``metrics.termination`` is the env's reason: ``none``, ``flip``, ``out_of_bounds``,
``crash``, ...), pools a set's runs by the folder's ``aggregate.json`` groups, and prints, per entrant
and scenario, the
count of each reason and the median time to termination of the terminated episodes. A flip is a
lost attitude; out of bounds is a lost position (the distinction that sent round 6 of the
from-scratch tracker to the rate interface).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from collections import Counter, defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def causes(folder, scenario: str | None = None) -> dict:
    """``{(entrant, scenario): {"counts": Counter(reason), "median_s": float | None}}``."""
    from quad_gym.bench.results import RESULTS_FILE, read_rows

    folder = Path(folder)
    groups = json.loads((folder / "aggregate.json").read_text())["groups"]  # entrant -> its runs
    entrant_of = {run: ent for ent, runs in groups.items() for run in runs}
    counts, times = defaultdict(Counter), defaultdict(list)
    for row in read_rows(folder / RESULTS_FILE):
        if scenario is not None and row["scenario"] != scenario:
            continue
        key = (entrant_of.get(row["entrant"], row["entrant"]), row["scenario"])
        m = row["metrics"]
        counts[key][m["termination"]] += 1
        if m["terminated"]:
            times[key].append(m["duration"])
    return {k: {"counts": counts[k], "median_s": statistics.median(times[k]) if times[k] else None}
            for k in sorted(counts)}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("folder", help="a quad-gym bench output folder")
    p.add_argument("--scenario", help="only this scenario (default: all)")
    args = p.parse_args(argv)
    res = causes(args.folder, args.scenario)
    reasons = sorted({r for v in res.values() for r in v["counts"]})
    print(" | ".join(["entrant", "scenario", "episodes", *reasons, "median s to termination"]))
    for (ent, sc), v in res.items():
        c = v["counts"]
        med = "-" if v["median_s"] is None else f"{v['median_s']:.1f}"
        print(" | ".join([ent, sc, str(sum(c.values())), *(str(c.get(r, 0)) for r in reasons), med]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
