"""``quad-gym demo``: fly one episode per controller and print what happened.

Defaults are the paper's scenario B (helix, "paper" wind, -10 % parameters), 100 s.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from quad_gym.envs.kernel import REASONS
from quad_gym.metrics import episode_metrics

from .rollout import controller_names, rollout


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
    header = f"{'controller':<10} {'end':>14} {'flown s':>8} {'pos RMSE m':>11} {'max err m':>10} {'att RMSE deg':>13} {'wall s':>7}"
    print(header)
    print("-" * len(header))
    for name in [c.strip() for c in args.controllers.split(",") if c.strip()]:
        t0 = time.perf_counter()
        r = rollout(name, num_envs=1, seed=args.seed, task=args.task, wind=args.wind, randomize=args.randomize,
                    episode_length=args.seconds)
        wall = time.perf_counter() - t0
        ep = r.episode(0)
        m = episode_metrics(ep["t"], ep["measured"][:, 0:3], ep["reference"][:, 0:3], ep["measured"][:, 6:9],
                            ep["attitude_desired"], skip=5.0)
        end = REASONS[int(r.termination[0])] if r.termination[0] else "completed"
        print(f"{name:<10} {end:>14} {ep['t'][-1]:8.2f} {m['position_rmse']:11.4f} {m['position_max']:10.4f} "
              f"{m.get('attitude_rmse_deg', np.nan):13.3f} {wall:7.2f}")
    print("(RMSE after the first 5 s; attitude error against each controller's own commanded attitude)")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
