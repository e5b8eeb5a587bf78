"""Env-steps/s of QuadAGDI-v0 through TorchRL: ``GymEnv(num_envs=N)`` (Gymnasium's
AsyncVectorEnv over N single envs, one process each) and ``GymWrapper`` over the native vector
env (one process), both with ``info_format="numeric"`` and the infos read into the TensorDict.

    python benchmarks/torchrl_speed.py                 # N = 4, 1000 steps per env
    python benchmarks/torchrl_speed.py --num-envs 8 --steps 500

Random actions, default scenario (helix, wind and randomize "paper"); a warm-up rollout first
(so the numba kernels are loaded), then one timed ``rollout(steps, break_when_any_done=False)``.
"""

import argparse
import os
import sys
import time
from pathlib import Path

import gymnasium as gym

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # run from a checkout without installing
    sys.path.insert(0, str(ROOT))

import quad_gym  # noqa: F401, E402  (registers QuadAGDI-v0; TorchRL's spawned workers import this script)


def _rate(env, steps, n):
    env.rollout(10, break_when_any_done=False)
    t0 = time.perf_counter()
    env.rollout(steps, break_when_any_done=False)
    return n * steps / (time.perf_counter() - t0)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--num-envs", type=int, default=4, help="N (default: 4)")
    p.add_argument("--steps", type=int, default=1000, help="steps per env of the timed rollout (default: 1000)")
    args = p.parse_args(argv)
    import torchrl
    from torchrl.envs import GymEnv, GymWrapper

    n, steps = args.num_envs, args.steps
    print(f"torchrl {torchrl.__version__}, gymnasium {gym.__version__}, {os.cpu_count()} CPUs, "
          f"load {os.getloadavg()[0]:.1f}; N = {n}, {steps} steps per env")
    env = GymEnv("QuadAGDI-v0", num_envs=n, info_format="numeric")
    print(f"GymEnv('QuadAGDI-v0', num_envs={n}, info_format='numeric'): {_rate(env, steps, n):,.0f} env-steps/s")
    env.close()
    native = gym.make_vec("QuadAGDI-v0", num_envs=n, vectorization_mode="vector_entry_point",
                          autoreset_mode="Disabled", info_format="numeric")
    env = GymWrapper(native).auto_register_info_dict()
    print(f"GymWrapper(native vector env, Disabled, numeric): {_rate(env, steps, n):,.0f} env-steps/s")
    print(f"load at end {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
