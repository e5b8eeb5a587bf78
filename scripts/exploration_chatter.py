"""Why a chatter penalty on an acceleration residual teaches it to saturate (residual round 7).

    python scripts/exploration_chatter.py --config benchmarks/results/residual_round7/cand_cp03.json \\
        [--runs runs/r7/cp03/seed0 ...] [--steps 1000]

Part 1, the training env of ``--config`` (its training seeds, as training sees them): the mean
per-step change of the rotor command AGDI flies, ``mean_i |omega_i(t) - omega_i(t - dt)|`` rad/s
(what ``ChatterPenaltyWrapper`` charges ``chatter_penalty`` times in ``residual_accel`` mode), for
three actors: AGDI (zero action); the freshly initialised residual policy (mean action 0) with its
gSDE exploration noise, resampled every ``n_steps`` as PPO's rollouts do; and that noise on a mean
pushed past the action bound (+2 on every channel, so the env's [-1, 1] clip removes most of it).

Part 2, each ``--runs`` folder's final policy on 4 validation episodes (seeds ``10^9 + k``) under
the training helix conditions: per action channel, the share of steps whose deterministic action
mean lies outside [-1, 1] (there the clip hides the exploration noise) and the median noise
standard deviation of its gSDE distribution.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from quad_gym.train.config import TrainConfig  # noqa: E402
from quad_gym.train.evaluate import evaluate_episodes  # noqa: E402
from quad_gym.train.inference.policy import load_policy  # noqa: E402
from quad_gym.train.model import make_env, make_model  # noqa: E402
from quad_gym.train.vec_env import distinct_batches  # noqa: E402

VALIDATION_SEED = 10 ** 9
PUSHED_MEAN = 2.0  # pre-clip mean of the third actor, in action units (the bound is 1)


def flown_chatter(config: TrainConfig, actor: str, steps: int) -> float:
    """Mean per-step |d omega| (rad/s) of the command AGDI flies in the training env, one actor."""
    import torch

    env = make_env(config)
    model = make_model(config, env)  # residual: zeroed mean layer, the step-0 policy
    env.seed(config.seed)
    obs = env.reset()
    parts = distinct_batches(env)
    v = parts[0].nominal_vehicle
    prev, changes = None, []
    for t in range(steps):
        if t % config.n_steps == 0:
            model.policy.reset_noise(env.num_envs)
        if actor == "agdi":
            a = np.zeros((env.num_envs, 4), dtype=np.float32)
        else:
            with torch.no_grad():
                a = model.policy(torch.as_tensor(obs))[0].numpy()  # sampled: mean + exploration noise
            if actor == "pushed":
                a = a + PUSHED_MEAN
        obs, _, dones, _ = env.step(np.clip(a, -1.0, 1.0))
        w = np.clip(np.concatenate([b.base_cmd for b in parts]), v.omega_min, v.omega_max)
        if prev is not None:
            changes.append(np.where(dones, np.nan, np.abs(w - prev).mean(axis=1)))  # a reset is no change
        prev = w
    return float(np.nanmean(changes))


def clip_share(run: str, episodes: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """Per channel: share of steps with |mean action| > 1, and the median gSDE noise std."""
    import torch

    pol = load_policy(run)
    seen = []
    act = pol.act
    pol.act = lambda o: (seen.append(np.array(o, dtype=np.float32)), act(o))[1]  # the augmented observation
    evaluate_episodes(pol.actor(), pol.config.env_kwargs_list()[0], [VALIDATION_SEED + k for k in range(episodes)])
    tp = pol.torch_policy
    x = torch.as_tensor(pol.normalize(np.concatenate(seen)))
    with torch.no_grad():
        latent, _ = tp.mlp_extractor(tp.extract_features(x))
        mean = tp.action_net(latent).numpy()
        noise_sd = np.sqrt((latent.numpy() ** 2) @ (torch.exp(tp.log_std).numpy() ** 2))  # a = mean + latent . W
    return (np.abs(mean) > 1.0).mean(axis=0), np.median(noise_sd, axis=0)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--config", required=True, help="a residual_accel TrainConfig JSON")
    p.add_argument("--runs", nargs="*", default=[], help="run folders whose final policy to inspect")
    p.add_argument("--steps", type=int, default=1000, help="env steps per actor in part 1")
    args = p.parse_args(argv)
    config = TrainConfig(**json.loads(Path(args.config).read_text()))
    if not (config.residual and config.action_mode == "accel"):
        p.error("--config must be a residual run with action_mode 'accel'")
    print(f"flown rotor-command chatter, training env of {args.config} ({args.steps} steps x {config.num_envs} envs):")
    for actor, label in (("agdi", "AGDI (zero action)"), ("noise", "step-0 policy + exploration noise"),
                         ("pushed", f"mean +{PUSHED_MEAN:g} (clipped to +1) + the same noise")):
        c = flown_chatter(config, actor, args.steps)
        print(f"  {label:45s} {c:7.3f} rad/s per step (x chatter_penalty {config.chatter_penalty:g}: {c * config.chatter_penalty:.3f})")
    for run in args.runs:
        share, sd = clip_share(run)
        print(f"{run}: share of steps with |mean| > 1 per channel {np.round(share, 2)}, median noise sd {np.round(sd, 3)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
