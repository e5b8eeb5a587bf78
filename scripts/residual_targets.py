"""The residual policy's issue-14 item-4 targets, read from ``quad-gym bench`` aggregates.

    python scripts/residual_targets.py runs/bench_residual [more bench folders ...]

For every learned entrant (a set or a single run) of each folder's ``aggregate.json``, against
the ``agdi`` entrant of the same folder (same episodes): position-RMSE IQM ratio to AGDI per
scenario, helix_paper chatter ratio, terminations, and which targets are met:
helix_paper and random_turbulence ratio <= 0.70 (>= 30 % lower), hover_gusts and waypoints
<= 1.05 (never worse by more than 5 %), helix_paper chatter <= 2x AGDI's. ``score`` = targets
met; ``mean ratio`` = mean RMSE ratio over the four scenarios (the tie-break of the A/B rule
in train/README.md, "Residual policy targets").
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_ratios import learned_entrants, ratio_to_agdi  # noqa: E402

TARGETS = {"helix_paper": 0.70, "random_turbulence": 0.70, "hover_gusts": 1.05, "waypoints": 1.05}
CHATTER = ("helix_paper", 2.0)


def rows(folder) -> list[dict]:
    out = []
    for ent, sc in learned_entrants(folder):
        r = {"folder": str(folder), "entrant": ent, "met": [], "terminated": 0.0}
        for name, bound in TARGETS.items():
            if name not in sc:
                continue
            ratio = ratio_to_agdi(sc, name, ent)
            r[name] = ratio
            r["terminated"] += sc[name][ent]["terminated"]["mean"]
            if ratio <= bound:
                r["met"].append(name)
        name, bound = CHATTER
        if name in sc:
            r["chatter_ratio"] = ratio_to_agdi(sc, name, ent, "chatter")
            if r["chatter_ratio"] <= bound:
                r["met"].append("chatter")
        ratios = [r[n] for n in TARGETS if n in r]
        r["mean_ratio"] = sum(ratios) / len(ratios)
        out.append(r)
    return out


def main(argv=None) -> int:
    folders = (argv if argv is not None else sys.argv[1:]) or ["runs/bench_residual"]
    head = ["entrant", *TARGETS, "helix chatter x", "term.", "score", "mean ratio"]
    print(" | ".join(head))
    for f in folders:
        for r in rows(f):
            cells = [r["entrant"]] + [f"{r[n]:.3f}" if n in r else "-" for n in TARGETS]
            cells += [f"{r.get('chatter_ratio', float('nan')):.1f}", f"{r['terminated']:.3f}",
                      f"{len(r['met'])}/5", f"{r['mean_ratio']:.3f}"]
            print(" | ".join(cells))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
