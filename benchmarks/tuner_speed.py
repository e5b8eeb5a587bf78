"""CPU seconds of one tuner objective evaluation, this tree against an older one, side by side.

    python benchmarks/tuner_speed.py                          # this tree only
    git worktree add /tmp/old 6d57592                         # the tuners before the shared runner
    python benchmarks/tuner_speed.py --old /tmp/old --rounds 3

Two objective evaluations, as the searches call them:

* ``agdi``: 8 AGDI gain sets x the 8 tuning scenarios x 3 seeds (192 closed-loop runs of
  10-32 s flown as one batch; ``baselines.tuning.agdi.evaluate``);
* ``pid``: a population of 32 PID gain rows x (6 perturbed + 3 lag plants + the lag-margin
  plant) on the 20 s helix, plus the recovery runs of the lag plants
  (``baselines.tuning.pid_se3.evaluate``).

Each evaluation runs in a child process of its tree (one warm-up call compiles, then the
best of ``--repeats`` calls, CPU time: ``time.process_time``, what a loaded machine does not
inflate); trees are interleaved round by round and the best over ``--rounds`` is kept.
An older tree with ``baselines/tune_agdi.py`` (before commit 6d57592's successor moved the
tuners to ``baselines/tuning/``) is timed through its own modules. Prints a table and writes
``benchmarks/results/tuner_speed.json``.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from side_by_side import run_child, side_by_side_parser, write_result
from side_by_side import trees as side_by_side_trees

ROOT = Path(__file__).resolve().parents[1]

CHILD = r'''
import json, sys, time
import numpy as np
sys.path.insert(0, ".")
which, repeats = sys.argv[1], int(sys.argv[2])
legacy = __import__("pathlib").Path("baselines/tune_agdi.py").exists()
if which == "agdi":
    from quad_gym.baselines.agdi import AGDIGains
    if legacy:
        import quad_gym.baselines.tune_agdi as T
    else:
        from quad_gym.baselines.tuning import agdi as T
    g, sc = [AGDIGains()] * 8, list(T.SCENARIOS.values())
    T.evaluate(g[:1], sc[:1], [0])
    run = lambda: float(T.evaluate(g, sc, [0, 1, 2])[0][0])
else:
    from quad_gym.baselines.pid import PIDGains
    rows = np.repeat(PIDGains().to_array()[None], 32, axis=0)
    if legacy:
        import quad_gym.baselines.tune_baselines as T
        from quad_gym.vehicle import X4_FLYER
        plants, is_lag = T.make_plants(0, 6, 3, 0.15, 0.05)
        margin = [X4_FLYER.replace(motor_tau=0.075)]
        ev = lambda r: T.evaluate("pid", r, plants, is_lag, margin_plants=margin)
    else:
        from quad_gym.baselines.tuning import pid_se3 as T
        groups = T.plant_groups(0, 6, 3, 0.15, 0.05)
        ev = lambda r: T.evaluate("pid", r, groups, lag_margin_tau=0.075)
    ev(rows[:1])
    run = lambda: float(ev(rows)["objective"][0])
best = float("inf")
for _ in range(repeats):
    c0 = time.process_time()
    obj = run()
    best = min(best, time.process_time() - c0)
print(json.dumps({"cpu_s": best, "objective": obj}))
'''


def time_tree(tree: Path, which: str, repeats: int) -> dict:
    out = run_child(tree, CHILD, which, str(repeats))
    if out.returncode != 0:
        raise RuntimeError(f"{which} in {tree} failed:\n{out.stderr[-2000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    ap = side_by_side_parser(__doc__.split("\n\n")[0], "tuner_speed.json", 2, ROOT)
    ap.add_argument("--repeats", type=int, default=3, help="timed calls per child process (default 3)")
    args = ap.parse_args(argv)
    if args.rounds < 1 or args.repeats < 1:
        ap.error("--rounds and --repeats must be >= 1")
    trees = side_by_side_trees(args, ROOT)
    best: dict = {}
    t0 = time.perf_counter()
    for _ in range(args.rounds):
        for which in ("agdi", "pid"):
            for name, tree in trees.items():
                r = time_tree(tree, which, args.repeats)
                key = (which, name)
                if key not in best or r["cpu_s"] < best[key]["cpu_s"]:
                    best[key] = r
    print(f"{'objective evaluation':24s} {'new CPU s':>10s} {'old CPU s':>10s} {'new/old':>8s}  objective new (old)")
    rows = {}
    for which, label in (("agdi", "agdi 8 x 8 sc x 3 seeds"), ("pid", "pid 32 x 10 + recovery")):
        new, old = best[(which, "new")], best.get((which, "old"))
        ratio = new["cpu_s"] / old["cpu_s"] if old else None
        print(f"{label:24s} {new['cpu_s']:10.3f} {old['cpu_s'] if old else float('nan'):10.3f} "
              f"{ratio if ratio else float('nan'):8.2f}  {new['objective']:.4f}"
              + (f" ({old['objective']:.4f})" if old else ""))
        rows[which] = {"new_cpu_s": new["cpu_s"], "old_cpu_s": old["cpu_s"] if old else None, "ratio": ratio,
                       "objective_new": new["objective"], "objective_old": old["objective"] if old else None}
    write_result(args.out, "benchmarks/tuner_speed.py", argv, ROOT, {
        "old_tree": str(args.old) if args.old else None, "rounds": args.rounds, "repeats": args.repeats,
        "timing": "CPU s (time.process_time), best over repeats and rounds", "evaluations": rows,
        "wall_s": round(time.perf_counter() - t0, 1)})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
