"""Where a policy's error on the waypoint square is made: holds against segments, offset against fluctuation, fast
against slow (the diagnosis of round 10 of the from-scratch tracker).

    python scripts/waypoint_error_split.py train/policies/ppo_tracker [--episodes 8] [--seed 1000000000]

Flies each run of the policy (a run or a set folder) on the bench's ``waypoints`` scenario (the episodes the
bench would fly at that seed base; the default is the validation base) and prints, per run: the position RMSE
after the 1 s start hold, split into the holds (the reference at rest on a waypoint) and the segments; the
per-axis mean error (an offset) and standard deviation (a fluctuation) in each; and the fraction of the error's
power below 0.5 Hz and 1 Hz in the last hold (a slow, poorly damped position mode shows there).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def split(err: np.ndarray, t: np.ndarray, hold: np.ndarray, skip: float, last_hold: tuple) -> dict:
    """``err`` (T, N, 3) position errors at times ``t`` (T,), ``hold`` (T,) bool; the metrics window is t >= skip."""
    m = t >= skip
    e2 = (err ** 2).sum(-1)
    out = {"rmse": float(np.sqrt(e2[m].mean())), "episode_rmse": np.sqrt(e2[m].mean(0))}
    for name, w in (("hold", m & hold), ("segment", m & ~hold)):
        out[f"{name}_rmse"] = float(np.sqrt(e2[w].mean()))
        out[f"{name}_mean"] = err[w].mean(0).mean(0)  # per axis, averaged over episodes
        out[f"{name}_std"] = err[w].std(0).mean(0)
    w = (t >= last_hold[0]) & (t <= last_hold[1])
    x = err[w] - err[w].mean(0)  # each episode's own mean removed
    f = np.fft.rfftfreq(x.shape[0], float(t[1] - t[0]))
    p = (np.abs(np.fft.rfft(x, axis=0)) ** 2).sum((1, 2))[1:]
    f = f[1:]
    out["power_below_0.5hz"] = float(p[f < 0.5].sum() / p.sum())
    out["power_below_1hz"] = float(p[f < 1.0].sum() / p.sum())
    return out


def fly(run: Path, episodes: int, seed: int):
    """The position errors of ``run`` on the bench's waypoint episodes (as ``quad-gym bench`` flies them)."""
    from quad_gym.baselines.rollout import policy_rollout
    from quad_gym.envs import layout as L
    from quad_gym.bench.jobs import policy_env_kwargs, policy_interface
    from quad_gym.bench.scenarios import get_scenario
    from quad_gym.train.inference.actor import PaddedActor
    from quad_gym.train.inference.augment import augmenter_spec, wrap_actor
    from quad_gym.train.inference.policy import load_policy

    sc = get_scenario("waypoints")
    pol = load_policy(run, torch_threads=1)
    kw = policy_env_kwargs(policy_interface(pol.env_kwargs()), sc.env_kwargs())
    actor = wrap_actor(PaddedActor(pol.act, pol.observation_size), augmenter_spec(pol.config))
    r = policy_rollout(actor, sc.seeds(episodes, seed), kw)
    err = np.stack([r.episode(n)["measured"][:, L.MEAS_POS] - r.episode(n)["reference"][:, L.REF_POS] for n in range(episodes)], 1)
    return err, np.asarray(r.t)[: err.shape[0]], sc


def main(argv=None) -> int:
    from quad_gym.tasks import make_task, waypoint_schedule
    from quad_gym.train.inference.sets import is_set, load_set

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("policy", help="a run folder or a policy set folder")
    p.add_argument("--episodes", type=int, default=8)
    p.add_argument("--seed", type=int, default=1_000_000_000, help="bench seed base (default: validation)")
    args = p.parse_args(argv)
    runs = [r for r, _ in load_set(args.policy)] if is_set(args.policy) else [Path(args.policy)]
    sched = waypoint_schedule(make_task("waypoints"))
    for run in runs:
        err, t, sc = fly(run, args.episodes, args.seed)
        hold = np.zeros(t.shape, bool)
        for _, ta, tl in sched:
            hold |= (t >= ta) & (t <= tl)
        s = split(err, t, hold, sc.skip, sched[-1][1:])
        print(f"{run}: RMSE {s['rmse']:.4f} m (holds {s['hold_rmse']:.4f}, segments {s['segment_rmse']:.4f}); "
              f"episodes {s['episode_rmse'].min():.4f}-{s['episode_rmse'].max():.4f}")
        for name in ("hold", "segment"):
            print(f"  {name}s: mean error per axis {np.round(s[f'{name}_mean'], 4)} m, "
                  f"std per axis {np.round(s[f'{name}_std'], 4)} m")
        print(f"  last hold ({sched[-1][1]:.2f}-{sched[-1][2]:.2f} s): power below 0.5 Hz "
              f"{s['power_below_0.5hz']:.2f}, below 1 Hz {s['power_below_1hz']:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
