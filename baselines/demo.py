"""``quad-gym demo``: fly one episode per controller and print what happened.

Defaults are the paper's scenario B (helix, "paper" wind, -10 % parameters), 100 s.
"""

from __future__ import annotations

import argparse
import time

from quad_gym.envs.batch import EnvConfig

from .rollout import controller_names, run_episodes


#: Metrics leave out the first seconds (the transient from the initial state) ...
SKIP_S = 5.0


def metric_window_start(episode_length: float) -> float:
    """... but never more than half the episode, so a short one still has a window to average."""
    return min(SKIP_S, 0.5 * float(episode_length))


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="quad-gym demo", description=__doc__.splitlines()[0].replace("``", ""))
    p.add_argument("--controllers", default=",".join(controller_names()),
                   help="comma-separated, from: " + ", ".join(controller_names()))
    p.add_argument("--task", default="helix", help="task name (quad_gym.tasks), e.g. helix, hover, waypoints")
    p.add_argument("--wind", default="paper", help="wind preset (quad_gym.wind.WIND_PRESETS) or 'none'")
    p.add_argument("--randomize", default="paper", help="parameter randomization preset, e.g. paper, uniform15, none")
    p.add_argument("--seconds", type=float, default=None, help="episode length in seconds (default: the task's)")
    p.add_argument("--seed", type=int, default=0, help="episode seed")
    p.add_argument("--debug", action="store_true", help="show the full traceback of an error")
    return p


def main(argv=None) -> int:
    p = build_parser()
    args = p.parse_args(argv)
    names = [c.strip() for c in args.controllers.split(",") if c.strip()]
    unknown = [c for c in names if c not in controller_names()]
    if not names or unknown:
        p.error(f"--controllers: unknown {unknown or 'none given'}; allowed: {', '.join(controller_names())}")
    env_kw = {"task": args.task, "wind": args.wind, "randomize": args.randomize, "episode_length": args.seconds}

    try:  # bad values are reported now, naming the option, not as a traceback from inside the episode
        config = EnvConfig(**env_kw)
    except (ValueError, TypeError) as e:
        p.error(str(e))
    length = config.max_steps / config.control_rate  # the task's own length when --seconds is not given
    skip = metric_window_start(length)
    print(f"task={args.task} wind={args.wind} randomize={args.randomize} seed={args.seed}")
    header = (f"{'controller':<10} {'end':>14} {'flown s':>8} {'pos RMSE m':>11} {'max err m':>10} {'att RMSE deg':>13} "
              f"{'att cmd deg':>13} {'wall s':>7}")
    print(header)
    print("-" * len(header))
    for name in names:
        t0 = time.perf_counter()
        m = run_episodes(name, env_kw, [args.seed], skip=skip).records[0]
        wall = time.perf_counter() - t0
        end = m["termination"] if m["terminated"] else "completed"
        print(f"{name:<10} {end:>14} {m['duration']:8.2f} {m['position_rmse']:11.4f} {m['position_max']:10.4f} "
              f"{m['attitude_rmse_deg']:13.3f} {m['attitude_cmd_rmse_deg']:13.3f} {wall:7.2f}")
    print(f"(after the first {skip:g} s; att RMSE: to the attitude the reference implies, att cmd: to the attitude "
          "each controller's inner loop was commanded)")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
