"""Headroom of an outer-loop correction of AGDI: AGDI with a fixed integral of the position
error added to its acceleration feed-forward, against AGDI, on validation seeds.

    python scripts/integral_headroom.py [--episodes 16] [--gains 0,0.5,1,2,4]

The correction is ``-ki * clip(int e dt, -2, 2)`` m/s^2 (``e = p - p_ref``, world frame) on the
reference acceleration AGDI tracks: what ``action_mode="residual_accel"`` lets a learned residual
do, written by hand. Per bench scenario (its env settings, length and metric window), the mean
position RMSE and rotor chatter over ``--episodes`` validation episodes (seeds ``10^9 + k``,
never the bench's held-out ones) and their ratios to ki = 0 (AGDI itself). Writes
``benchmarks/results/integral_headroom.json``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from quad_gym.baselines.agdi import AGDI  # noqa: E402
from quad_gym.bench.scenarios import SCENARIOS  # noqa: E402
from quad_gym.envs import layout as L  # noqa: E402
from quad_gym.envs.vector_env import QuadAGDIVectorEnv  # noqa: E402
from quad_gym.train.config import VALIDATION_SEED_BASE as VALIDATION_SEED  # noqa: E402  (10^9: never a bench seed)

SCENES = ("helix_paper", "random_turbulence", "hover_gusts", "waypoints")
INTEGRAL_CLAMP = 2.0  # m s: anti-windup


class IntegralAGDI:
    """AGDI whose reference acceleration gets ``-ki * (bounded integral of the position error)``."""

    def __init__(self, vehicle, dt, num_envs, ki):
        self.agdi = AGDI(vehicle=vehicle, dt=dt, num_envs=num_envs)
        self.dt, self.ki = dt, ki
        self.integral = np.zeros((num_envs, 3))

    def reset(self, mask=None):
        self.agdi.reset(mask)
        self.integral[slice(None) if mask is None else np.asarray(mask, dtype=bool)] = 0.0

    def compute(self, measured, reference):
        e = measured[:, L.MEAS_POS] - reference[:, L.REF_POS]
        self.integral = np.clip(self.integral + e * self.dt, -INTEGRAL_CLAMP, INTEGRAL_CLAMP)
        ref = reference.copy()
        ref[:, L.REF_ACC] -= self.ki * self.integral
        return self.agdi.compute(measured, ref)


def mean_rmse(scenario: str, ki: float, episodes: int) -> tuple[float, float]:
    """Mean position RMSE (m) over the scenario's metric window (after ``skip``) and mean rotor
    chatter (rad/s per step: the mean over rotors of the flown command's change, over the whole
    episode, as :mod:`quad_gym.metrics` defines it)."""
    sc = SCENARIOS[scenario]
    make = lambda vehicle, dt, num_envs: IntegralAGDI(vehicle, dt, num_envs, ki)  # noqa: E731
    env = QuadAGDIVectorEnv(num_envs=episodes, action_mode="residual", episode_length=sc.length,
                            reference_controller=make, autoreset_mode="Disabled", **sc.env)
    env.reset(seed=VALIDATION_SEED)
    b = env.batch
    skip = int(round(sc.skip * b.config.control_rate))
    sq = np.zeros(episodes)
    chatter = np.zeros(episodes)
    count = 0
    zero = np.zeros((episodes, 4))
    previous = None  # the last step's command (chatter from the second step on)
    for k in range(b.max_steps):
        flown = b.base_cmd.copy()  # residual mode, zero action: this step's command is the controller's
        _, _, term, _, _ = env.step(zero)
        if term.any():
            raise RuntimeError(f"{scenario}, ki={ki}: an episode terminated")
        if k:
            chatter += np.mean(np.abs(flown - previous), axis=1)
        previous = flown
        if k + 1 >= skip:
            e = b.info[:, L.INFO_POS] - b.info[:, L.INFO_REF][:, L.REF_POS]
            sq += np.sum(e * e, axis=1)
            count += 1
    return float(np.mean(np.sqrt(sq / count))), float(np.mean(chatter / (b.max_steps - 1)))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--episodes", type=int, default=16)
    p.add_argument("--gains", default="0,0.5,1,2,4", help="ki values, 1/s^2 (0 = AGDI)")
    args = p.parse_args(argv)
    gains = [float(g) for g in args.gains.split(",")]
    if 0.0 not in gains:
        gains = [0.0, *gains]
    table, chatter = {}, {}
    print("scenario            ki   mean RMSE m   ratio to AGDI   chatter rad/s   ratio to AGDI")
    for scn in SCENES:
        table[scn], chatter[scn] = {}, {}
        for ki in gains:
            table[scn][ki], chatter[scn][ki] = mean_rmse(scn, ki, args.episodes)
            print(f"{scn:18s} {ki:4g}   {table[scn][ki]:.4f}        {table[scn][ki] / table[scn][0.0]:.3f}"
                  f"           {chatter[scn][ki]:.4f}          {chatter[scn][ki] / chatter[scn][0.0]:.3f}", flush=True)
    out = ROOT / "benchmarks" / "results" / "integral_headroom.json"
    out.write_text(json.dumps({"command": "python scripts/integral_headroom.py " + " ".join(argv or sys.argv[1:]),
                               "episodes": args.episodes, "seed_base": VALIDATION_SEED,
                               "mean_rmse_m": {s: {str(k): v for k, v in r.items()} for s, r in table.items()},
                               "ratio_to_agdi": {s: {str(k): v / r[0.0] for k, v in r.items()}
                                                 for s, r in table.items()},
                               "mean_chatter_rad_s": {s: {str(k): v for k, v in r.items()} for s, r in chatter.items()},
                               "chatter_ratio_to_agdi": {s: {str(k): v / r[0.0] for k, v in r.items()}
                                                         for s, r in chatter.items()}}, indent=1) + "\n")
    print(f"written {out.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
