"""Env speed of this tree against an older one, side by side in one run (issue 9's "speed
does not regress" check).

    git worktree add /tmp/old6d 6d57592                  # the first wave's last commit
    python benchmarks/speed_vs.py --old /tmp/old6d       # about 1.5 minutes on 2 cores

Four cases, each timed through the public API only (so any tree runs them):

* ``single``: ``gym.make("QuadAGDI-v0")``, random actions, reset by the loop (steps/s);
* ``n4096``: ``gym.make_vec(..., num_envs=4096)`` with random actions, same-step autoreset
  (the tree's default in the first wave), ~64 autoresets per step (env-steps/s);
* ``n4096_hover``: the same with near-hover actions (almost no resets: the per-step cost);
* ``n4096_sensors_latency`` (this tree only: the older one has no sensors):
  ``sensors="onboard", latency=0.02``, random actions.

Each case runs in a child process of its tree; trees alternate round by round, and the best
rate over ``--rounds`` (CPU time of the child, ``time.process_time``, which other processes
on the machine inflate least) is kept. Prints a table and writes
``benchmarks/results/speed_vs.json``.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

from side_by_side import commit, run_child, side_by_side_parser, write_result
from side_by_side import trees as side_by_side_trees

ROOT = Path(__file__).resolve().parents[1]

CHILD = r'''
import json, sys, time
import numpy as np
sys.path.insert(0, ".")
import gymnasium as gym
import quad_gym  # noqa: F401
case, seconds = sys.argv[1], float(sys.argv[2])
rng = np.random.default_rng(2)
if case == "single":
    env = gym.make("QuadAGDI-v0")
    env.reset(seed=0)
    acts = [a for a in rng.uniform(-1.0, 1.0, (4096, 4)).astype(np.float32)]
    def run(k, i):
        for j in range(k):
            _, _, term, trunc, _ = env.step(acts[(i + j) & 4095])
            if term or trunc:
                env.reset()
        return k
else:
    kw = {"sensors": "onboard", "latency": 0.02} if case == "n4096_sensors_latency" else {}
    env = gym.make_vec("QuadAGDI-v0", num_envs=4096, vectorization_mode="vector_entry_point", **kw)
    if getattr(env, "autoreset_mode", None) is not None and str(env.autoreset_mode).endswith("NEXT_STEP"):
        env = gym.make_vec("QuadAGDI-v0", num_envs=4096, vectorization_mode="vector_entry_point",
                           autoreset_mode="SameStep", **kw)
    env.reset(seed=0)
    if case == "n4096_hover":
        hover = float(env.unwrapped.batch.hover_action[0]) if hasattr(env, "unwrapped") else 0.384
        acts = [(hover + rng.normal(0.0, 0.01, (4096, 4))).astype(np.float32) for _ in range(16)]
    else:
        acts = [rng.uniform(-1.0, 1.0, (4096, 4)).astype(np.float32) for _ in range(16)]
        for i in range(300):  # past the first, synchronised episode ends
            env.step(acts[i % 16])
    def run(k, i):
        for j in range(k):
            env.step(acts[(i + j) % 16])
        return k * 4096
run(20, 0)
best, i = 0.0, 0
t_end = time.perf_counter() + seconds
while time.perf_counter() < t_end:
    c0 = time.process_time()
    units = run(20 if case != "single" else 4000, i)
    i += 20
    best = max(best, units / (time.process_time() - c0))
print(json.dumps({"rate": best}))
'''

CASES = {"single": "single env through gym.make (steps/s)", "n4096": "N=4096 random actions (env-steps/s)",
         "n4096_hover": "N=4096 near-hover actions (env-steps/s)",
         "n4096_sensors_latency": "N=4096 sensors onboard + 20 ms latency"}
TARGETS = {"single": 100_000, "n4096": 1_000_000, "n4096_sensors_latency": 800_000}


def time_tree(tree: Path, case: str, seconds: float) -> float | None:
    out = run_child(tree, CHILD, case, str(seconds))
    if out.returncode != 0:
        if "sensors" in out.stderr and case == "n4096_sensors_latency":
            return None  # a tree without sensors
        raise RuntimeError(f"{case} in {tree} failed:\n{out.stderr[-2000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])["rate"]


def main(argv=None) -> int:
    ap = side_by_side_parser(__doc__.split("\n\n")[0], "speed_vs.json", 3, ROOT)
    ap.add_argument("--seconds", type=float, default=3.0, help="timed seconds per case per child (default 3)")
    args = ap.parse_args(argv)
    if args.rounds < 1 or not args.seconds > 0:
        ap.error("--rounds must be >= 1 and --seconds > 0")
    trees = side_by_side_trees(args, ROOT)
    best: dict = {}
    t0 = time.perf_counter()
    load0 = os.getloadavg()
    for _ in range(args.rounds):
        for case in CASES:
            for name, tree in trees.items():
                if name == "old" and case == "n4096_sensors_latency":
                    continue
                rate = time_tree(tree, case, args.seconds)
                if rate is not None:
                    best[(case, name)] = max(rate, best.get((case, name), 0.0))
    print(f"{'case':42s} {'new':>12s} {'old':>12s} {'new/old':>8s}  target")
    rows = {}
    for case, label in CASES.items():
        new, old = best.get((case, "new")), best.get((case, "old"))
        ratio = new / old if (new and old) else None
        target = TARGETS.get(case)
        met = None if target is None or new is None else new >= target
        print(f"{label:42s} {new or float('nan'):12,.0f} {old or float('nan'):12,.0f} {ratio or float('nan'):8.3f}  "
              + ("" if target is None else f">= {target:,}: {'met' if met else 'MISSED'}"))
        rows[case] = {"new": new, "old": old, "ratio": ratio, "target": target, "met": met}
    write_result(args.out, "benchmarks/speed_vs.py", argv, ROOT, {
        "old_tree": str(args.old) if args.old else None, "old_commit": commit(args.old),
        "rounds": args.rounds, "seconds": args.seconds,
        "timing": "best rate over rounds, per CPU second of the child process (time.process_time)",
        "loadavg_start": load0, "loadavg_end": os.getloadavg(), "cases": rows,
        "wall_s": round(time.perf_counter() - t0, 1)})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
