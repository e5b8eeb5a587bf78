"""Where a learned policy's error comes from, second by second, against AGDI on the same episodes.

    python scripts/residual_phases.py [--policy train/policies/ppo_residual_agdi/seed0]
                                      [--scenario waypoints] [--episodes 8]

Flies the policy (a run folder or one run of a set) and AGDI on ``--episodes`` validation
episodes (seeds ``10^9 + k``, never the bench's held-out ones) of a bench scenario and prints,
per 1 s window: the position-error RMS of each (mm) and the policy's mean action per axis
(action units; for a residual, 0 is AGDI itself). On the waypoint square this separates the
moves (where AGDI lags) from the holds (where AGDI's error is sub-millimetre and a residual's
steady bias is all that is left).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from quad_gym.baselines.rollout import policy_rollout, rollout  # noqa: E402
from quad_gym.bench.scenarios import SCENARIOS  # noqa: E402
from quad_gym.metrics import rmse  # noqa: E402
from quad_gym.train.config import VALIDATION_SEED_BASE  # noqa: E402
from quad_gym.train.inference.policy import load_policy  # noqa: E402
from quad_gym.envs import layout as L  # noqa: E402


def position_error(r) -> np.ndarray:
    """(T, N) distance between position and reference (m)."""
    return np.linalg.norm(r.measured[..., L.MEAS_POS] - r.reference[..., L.REF_POS], axis=-1)


def fly(policy_path, scenario: str, episodes: int):
    """``(t, policy error, AGDI error, policy actions)``: (T,), (T, N), (T, N), (steps, N, 4), the
    policy and AGDI flown on the same ``episodes`` validation episodes of a bench scenario."""
    sc = SCENARIOS[scenario]
    seeds = [VALIDATION_SEED_BASE + k for k in range(episodes)]
    policy = load_policy(policy_path)
    act, actions = policy.actor(), []

    def recorded(obs):
        out = act(obs)
        actions.append(np.array(out))
        return out

    flown = policy_rollout(recorded, seeds, policy.env_kwargs(episode_length=sc.length, **sc.env))
    agdi = rollout("agdi", num_envs=episodes, seed=seeds, episode_length=sc.length, **sc.env)
    return flown.t, position_error(flown), position_error(agdi), np.array(actions)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--policy", default=str(ROOT / "train/policies/ppo_residual_agdi/seed0"))
    p.add_argument("--scenario", default="waypoints", choices=sorted(SCENARIOS))
    p.add_argument("--episodes", type=int, default=8)
    a = p.parse_args(argv)
    if a.episodes < 1:
        p.error(f"--episodes must be >= 1, got {a.episodes}")
    sc = SCENARIOS[a.scenario]
    t, e_pol, e_agdi, act_arr = fly(a.policy, a.scenario, a.episodes)
    metric = t >= sc.skip
    rms = lambda e, sel: 1000 * rmse(e[sel].ravel())  # noqa: E731 - mm, over the window's steps of every episode
    print(f"{a.scenario}, {a.episodes} validation episodes; policy {a.policy}")
    print(f"position RMSE over t >= {sc.skip} s: policy {rms(e_pol, metric):.2f} mm, AGDI {rms(e_agdi, metric):.2f} mm")
    print(f"{'window (s)':>11} {'policy mm':>10} {'AGDI mm':>8}  mean action (x, y, z, yaw)")
    for start in np.arange(0.0, t[-1], 1.0):
        sel = (t >= start) & (t < start + 1.0)
        mean = act_arr[sel[:len(act_arr)]].mean(axis=(0, 1))
        print(f"{start:5.0f}-{start + 1:<5.0f} {rms(e_pol, sel):10.2f} {rms(e_agdi, sel):8.2f}  "
              + " ".join(f"{v:+.3f}" for v in mean))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
