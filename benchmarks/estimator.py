"""The onboard estimator (``estimator="ekf"``, :mod:`quad_gym.estimator`) measured against issue 30's targets.

    python benchmarks/estimator.py              # ~5 min on 2 busy cores (kernels compiled)
    python benchmarks/estimator.py --quick      # fewer episodes and envs, a smoke check

Prints a table and writes ``benchmarks/results/estimator.json``:

1. **AGDI on the helix through mocap sensors and latency** (the ``sensors_latency`` bench
   scenario: scenario B conditions, ``sensors="mocap"``, 16 ms measurement + 4 ms actuation
   delay, 20 s, metrics on the true state after 5 s), without the EKF, with it and its body-rate
   filter (the default, :mod:`quad_gym.rate_filter`) and with it on the raw gyro less bias
   (``rate_process_noise=math.inf``: the filter off), against the same episodes noise-free (no
   sensors, no latency): position RMSE and rotor chatter (mean |omega(t) - omega(t - dt)|), as
   ratios to noise-free. Targets: RMSE <= 1.1x, chatter <= 5x.
2. **The Crazyflie with onboard sensors, 30 ms measurement latency, its 64.7 ms motor lag
   and the EKF**, with and without the
   rate filter, and without the EKF: AGDI's terminations in ``--cf-episodes`` (100)
   hover-gust episodes (the ``crazyflie_gusts`` conditions). Target 0.
3. **Speed**: env-steps/s of the vector env at N = 4096 with IMU + EKF + latency (mocap,
   16 + 4 ms), beside the same env without the EKF and with its IMU sampling at each 500 Hz
   substep (``imu={"preset": "bmi088", "rate": 500}``), hover actions, per CPU-second (best of
   three), and the EKF env per wall-clock second on one thread and with ``threads=2`` (the kernels
   over two env ranges side by side, :mod:`quad_gym.envs.env_threads`). Target >= 0.6M/s. On a shared machine the number is a lower bound (other jobs
   share the caches and the cores' other hyperthreads): the load is printed beside it.

Episode seeds: ``SEED_BASE + e`` (fresh seeds, not the bench's evaluation seeds).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

from quad_gym.baselines.rollout import run_episodes
from quad_gym.bench.scenarios import get_scenario
from quad_gym.envs.vector_env import QuadAGDIVectorEnv

SEED_BASE = 4_100_000_000
OUT = Path(__file__).resolve().parent / "results" / "estimator.json"
#: The EKF with its rate filter off: the body rates are the gyro less the bias estimate.
RAW_GYRO = {"estimator": "ekf", "rate_process_noise": math.inf}
TARGETS = {"rmse_ratio": 1.1, "chatter_ratio": 5.0, "crazyflie_terminations": 0, "steps_per_s": 0.6e6}


def _fly(env, seeds, skip):
    recs = run_episodes("agdi", env, seeds, skip=skip, streaming=True).records
    return {"rmse": float(np.mean([r["position_rmse"] for r in recs])),
            "chatter": float(np.mean([r["chatter"] for r in recs])),
            "terminated": int(sum(r["termination"] != "none" for r in recs))}


def helix(episodes: int) -> dict:
    sc = get_scenario("sensors_latency")
    env = sc.env_kwargs()
    seeds = [SEED_BASE + e for e in range(episodes)]
    clean = {k: v for k, v in env.items() if k not in ("sensors", "latency")}
    rows = {"noise_free": _fly(clean, seeds, sc.skip), "sensors_latency": _fly(env, seeds, sc.skip),
            "sensors_latency_ekf": _fly({**env, "estimator": "ekf"}, seeds, sc.skip),
            "sensors_latency_ekf_raw_gyro": _fly({**env, **RAW_GYRO}, seeds, sc.skip)}
    for row in rows.values():
        row["rmse_ratio"] = row["rmse"] / rows["noise_free"]["rmse"]
        row["chatter_ratio"] = row["chatter"] / rows["noise_free"]["chatter"]
    return {"env": env, "episodes": episodes, "rows": rows}


def crazyflie(episodes: int) -> dict:
    env = {"task": "hover", "wind": "gusts", "randomize": "none", "vehicle": "crazyflie2",
           "sensors": "onboard", "latency": {"measurement": 0.030, "actuation": 0.004}, "estimator": "ekf",
           "episode_length": 10.0}
    seeds = [SEED_BASE + 10_000 + e for e in range(episodes)]
    out = {"ekf": _fly(env, seeds, 0.0), "ekf_raw_gyro": _fly({**env, **RAW_GYRO}, seeds, 0.0)}
    no_ekf = {k: v for k, v in env.items() if k != "estimator"}
    out["no_ekf"] = _fly(no_ekf, seeds, 0.0)
    env_json = dict(env)
    return {"env": env_json, "episodes": episodes, "rows": out}


def hover_steps_per_s(n: int, steps: int, seed: int, clock=time.process_time, **env_kwargs) -> float:
    """Env-steps per CPU-second of the vector env of ``n`` envs holding the hover action, best of
    three rounds of ``steps`` (as benchmarks/speed.py: the machine is shared); after one step that
    compiles or loads the kernels. ``clock=time.perf_counter``: per wall-clock second (the
    rows with ``threads``, whose CPU seconds add up across threads). Also used by benchmarks/battery.py."""
    venv = QuadAGDIVectorEnv(num_envs=n, **env_kwargs)
    venv.reset(seed=seed)
    actions = np.repeat(venv.batch.hover_action[None], n, axis=0).astype(np.float32)
    venv.step(actions)
    best = 0.0
    for _ in range(3):
        t0 = clock()
        for _ in range(steps):
            venv.step(actions)
        best = max(best, n * steps / (clock() - t0))
    return best


def speed(n: int, steps: int) -> dict:
    env = dict(get_scenario("sensors_latency").env_kwargs())
    cases = (("no_ekf", env), ("ekf", {**env, "estimator": "ekf"}),
             ("ekf_imu_500", {**env, "estimator": "ekf", "imu": {"preset": "bmi088", "rate": 500}}))
    out = {name: hover_steps_per_s(n, steps, SEED_BASE, **kw) for name, kw in cases}
    # the same EKF env on one and on two threads (quad_gym.envs.env_threads), per wall-clock second
    for threads in (1, 2):
        out[f"ekf_threads{threads}_wall"] = hover_steps_per_s(n, steps, SEED_BASE, time.perf_counter,
                                                              threads=threads, **cases[1][1])
    out["load_average"] = os.getloadavg()[0]
    out["cpus"] = os.cpu_count()
    return {"num_envs": n, "steps": steps, "steps_per_s": out}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="4 helix, 10 Crazyflie episodes, N = 512")
    ap.add_argument("--episodes", type=int, default=16, help="helix episodes (default 16)")
    ap.add_argument("--cf-episodes", type=int, default=100, help="Crazyflie episodes (default 100)")
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args(argv)
    if args.quick:
        args.episodes, args.cf_episodes = 4, 10
    n_speed = 512 if args.quick else 4096
    t0 = time.time()
    res = {"helix": helix(args.episodes), "crazyflie": crazyflie(args.cf_episodes), "speed": speed(n_speed, 20),
           "targets": TARGETS, "python": platform.python_version(), "wall_s": None}
    res["wall_s"] = round(time.time() - t0, 1)
    print(f"AGDI, helix B through mocap + 16/4 ms latency, {args.episodes} episodes (metrics on the truth after 5 s)")
    print(f"{'':30}{'RMSE m':>10}{'x noise-free':>14}{'chatter rad/s':>15}{'x noise-free':>14}{'terminated':>12}")
    for name, r in res["helix"]["rows"].items():
        print(f"{name:30}{r['rmse']:>10.4f}{r['rmse_ratio']:>14.3f}{r['chatter']:>15.3f}{r['chatter_ratio']:>14.2f}"
              f"{r['terminated']:>12}")
    print(f"Crazyflie, onboard sensors, 30/4 ms latency, motor lag, hover gusts, {args.cf_episodes} episodes:")
    for name, r in res["crazyflie"]["rows"].items():
        print(f"  {name:14} terminated {r['terminated']:3d}   RMSE {r['rmse']:.4f} m   chatter {r['chatter']:.2f} rad/s")
    s = res["speed"]["steps_per_s"]
    print(f"Speed, N = {n_speed}, mocap + 16/4 ms latency, per CPU-second: {s['no_ekf'] / 1e6:.3f}M steps/s without the EKF, "
          f"{s['ekf'] / 1e6:.3f}M with, {s['ekf_imu_500'] / 1e6:.3f}M with its IMU sampling at 500 Hz "
          f"(load average {s['load_average']:.1f} on {s['cpus']} CPUs)")
    print(f"  per wall-clock second, with the EKF: {s['ekf_threads1_wall'] / 1e6:.3f}M on one thread, "
          f"{s['ekf_threads2_wall'] / 1e6:.3f}M with threads=2")
    if not args.quick:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(res, indent=1, default=str) + "\n")
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
