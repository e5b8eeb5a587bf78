"""``quad-gym demo``: fly one episode per controller and print what happened.

Defaults are the paper's scenario B (helix, "paper" wind, -10 % parameters), 100 s.
"""

from __future__ import annotations

import argparse
import time

from .rollout import controller_names, run_episodes


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="quad-gym demo", description=__doc__.splitlines()[0])
    p.add_argument("--controllers", default=",".join(controller_names()),
                   help="comma-separated, from: " + ", ".join(controller_names()))
    p.add_argument("--task", default="helix")
    p.add_argument("--wind", default="paper")
    p.add_argument("--randomize", default="paper")
    p.add_argument("--seconds", type=float, default=None, help="episode length (default: the task's)")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    print(f"task={args.task} wind={args.wind} randomize={args.randomize} seed={args.seed}")
    header = (f"{'controller':<10} {'end':>14} {'flown s':>8} {'pos RMSE m':>11} {'max err m':>10} {'att RMSE deg':>13} "
              f"{'att cmd deg':>13} {'wall s':>7}")
    print(header)
    print("-" * len(header))
    env_kw = {"task": args.task, "wind": args.wind, "randomize": args.randomize, "episode_length": args.seconds}
    for name in [c.strip() for c in args.controllers.split(",") if c.strip()]:
        t0 = time.perf_counter()
        m = run_episodes(name, env_kw, [args.seed], skip=5.0).records[0]
        wall = time.perf_counter() - t0
        end = m["termination"] if m["terminated"] else "completed"
        print(f"{name:<10} {end:>14} {m['duration']:8.2f} {m['position_rmse']:11.4f} {m['position_max']:10.4f} "
              f"{m['attitude_rmse_deg']:13.3f} {m['attitude_cmd_rmse_deg']:13.3f} {wall:7.2f}")
    print("(after the first 5 s; att RMSE: to the attitude the reference implies, att cmd: to the attitude each "
          "controller's inner loop was commanded)")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
