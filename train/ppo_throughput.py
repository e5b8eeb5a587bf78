"""End-to-end PPO throughput (env steps per second, learning included) on the batched env.

    python -m train.ppo_throughput                                # the TrainConfig PPO defaults
    python -m train.ppo_throughput --num-envs 1024 --n-steps 64 --batch-size 4096 --n-epochs 5
    python -m train.ppo_throughput --residual --task helix --wind moderate_turbulence --randomize uniform15
    python -m quad_gym.train.ppo_throughput --num-envs 256 --batch-size 4096 --smooth 3 --smooth-samples all,1024

Runs one warm-up rollout + update (numba/torch start-up excluded), then times
``--rollouts`` more through ``model.learn`` (collection + updates + VecMonitor/VecNormalize),
with torch on ``--threads`` threads (1 by default: faster on a 2-core machine). Prints the
wall-clock and process-CPU rates as JSON: on a shared machine the CPU-time rate is the
steadier one. ``--smooth W`` adds the CAPS terms (``smooth_temporal = smooth_spatial = W``);
``--smooth-samples`` lists ``smooth_samples`` values (``all``: None, the original form) timed
one after the other in the same process, each line with its rate relative to the first.
"""

from __future__ import annotations

import argparse
import json
import time

from .config import TrainConfig
from .model import make_env, make_model


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m train.ppo_throughput")
    p.add_argument("--num-envs", type=int, default=None)
    p.add_argument("--n-steps", type=int, default=None)
    p.add_argument("--batch-size", type=int, default=None)
    p.add_argument("--n-epochs", type=int, default=None)
    p.add_argument("--rollouts", type=int, default=4)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--task", default="random")
    p.add_argument("--wind", default="none")
    p.add_argument("--randomize", default="none")
    p.add_argument("--residual", action="store_true")
    p.add_argument("--smooth", type=float, default=0.0, help="CAPS weights smooth_temporal = smooth_spatial")
    p.add_argument("--smooth-samples", default="all",
                   help="comma-separated smooth_samples values to time in turn ('all': every sample)")
    args = p.parse_args(argv)
    try:
        variants = [None if v.strip() == "all" else int(v) for v in args.smooth_samples.split(",")]
    except ValueError:
        p.error(f"--smooth-samples: comma-separated integers or 'all', got {args.smooth_samples!r}")

    import torch  # torch (the rl extra): only when this path runs


    kw = {k: v for k, v in dict(num_envs=args.num_envs, n_steps=args.n_steps, batch_size=args.batch_size,
                                 n_epochs=args.n_epochs).items() if v is not None}
    smooth = dict(smooth_temporal=args.smooth, smooth_spatial=args.smooth) if args.smooth > 0 else {}
    first = None
    for samples in variants:
        try:
            cfg = TrainConfig(algo="ppo", task=args.task, wind=args.wind, randomize=args.randomize,
                              residual=args.residual, progress_bar=False, tensorboard=False,
                              torch_threads=args.threads, smooth_samples=samples, **smooth, **kw)
        except ValueError as e:
            p.error(str(e))
        torch.set_num_threads(args.threads)
        env = make_env(cfg)
        model = make_model(cfg, env)
        r = cfg.resolved_values()
        per_rollout = r["num_envs"] * cfg.n_steps
        model.learn(per_rollout)  # warm-up: compilation, first allocations
        w0, c0 = time.perf_counter(), time.process_time()
        model.learn(per_rollout * args.rollouts, reset_num_timesteps=False)
        wall, cpu = time.perf_counter() - w0, time.process_time() - c0
        env.close()
        steps = per_rollout * args.rollouts
        rate = steps / cpu
        first = first or rate
        print(json.dumps({"num_envs": r["num_envs"], "n_steps": cfg.n_steps, "batch_size": r["batch_size"],
                          "n_epochs": cfg.n_epochs, "threads": args.threads, "residual": args.residual,
                          "task": args.task, "smooth": args.smooth, "smooth_samples": samples,
                          "env_steps": steps, "wall_s": round(wall, 2), "steps_per_s_wall": round(steps / wall),
                          "steps_per_s_cpu": round(rate), "cpu_rate_vs_first": round(rate / first, 3)}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
