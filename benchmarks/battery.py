"""The Crazyflie's battery (:mod:`quad_gym.battery`, ``vehicle=with_battery("crazyflie2", charge)``) measured.

    python benchmarks/battery.py            # ~2 min on 2 cores (kernels compiled)
    python benchmarks/battery.py --quick    # fewer episodes and envs, a smoke check (writes nothing)

Prints three tables and writes ``benchmarks/results/battery.json``:

1. **The pack.** Hover endurance from a full charge (the model's drain at the 28 g vehicle's hover
   load, integrated to empty; Bitcraze's datasheet says 7 minutes), and the thrust ceiling at full
   command by charge: the env flies 0.5 s of full command from hover (exact compensation, then the
   firmware's filtered one) and reports the settled voltage and rotor thrust, as a share of the
   battery-free full-command thrust.
2. **AGDI on the Crazyflie** without a battery and with one at each charge, the same episodes:
   position RMSE (mean and worst episode), rotor saturation share and terminations, on the
   ``crazyflie_gusts`` conditions (hover, gusts), on random trajectories in moderate turbulence,
   and on those carrying 40 % more mass than AGDI knows of (where the ceiling matters).
3. **Speed**: env-steps/s of the vector env at N = 4096 on the Crazyflie hovering, with and without
   the battery, per CPU-second (best of three).

Episode seeds: ``SEED_BASE + e`` (fresh seeds, not the bench's evaluation seeds).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

from quad_gym.baselines.rollout import run_episodes
from quad_gym.battery import open_circuit_voltage, terminal_voltage
from quad_gym.bench.scenarios import get_scenario
from quad_gym.envs.quad_env import QuadAGDIEnv
from quad_gym.vehicle import CRAZYFLIE2, with_battery

sys.path.insert(0, str(Path(__file__).resolve().parent))
from estimator import hover_steps_per_s  # noqa: E402  (one speed loop for the benchmark scripts)

SEED_BASE = 4_200_000_000
OUT = Path(__file__).resolve().parent / "results" / "battery.json"
CHARGES = (1.0, 0.8, 0.5, 0.3, 0.1, 0.0)
CONDITIONS = {
    "crazyflie_gusts": dict(get_scenario("crazyflie_gusts").env_kwargs()),
    "crazyflie_random": {"task": "random", "wind": "moderate_turbulence", "randomize": "none",
                         "vehicle": "crazyflie2", "episode_length": 20.0},
    # The same flights carrying 40 % more mass than AGDI knows of (a fixed range draws nothing, so the
    # trajectories are the same): hover then takes 61 % of full-command thrust, so the ceiling matters.
    "crazyflie_random_payload": {"task": "random", "wind": "moderate_turbulence", "randomize": {"mass": (0.4, 0.4)},
                                 "vehicle": "crazyflie2", "episode_length": 20.0},
}


def hover_endurance_s(vehicle, dt: float = 0.1) -> float:
    """Seconds a full pack holds the hover load (the drain equation, integrated to empty)."""
    power = vehicle.motor_power[0] + vehicle.motor_power[1] * vehicle.mass * vehicle.g
    q, t = 1.0, 0.0
    while q > 0.0:
        volts = terminal_voltage.py_func(open_circuit_voltage.py_func(q, vehicle.battery_cells),
                                         vehicle.battery_resistance, power)
        q -= power / volts * dt / (3600.0 * vehicle.battery_capacity)
        t += dt
    return t


def ceiling(charge: float, filter_tau: float) -> dict:
    env = QuadAGDIEnv(vehicle=with_battery("crazyflie2", charge).replace(battery_filter_tau=filter_tau),
                      task="hover", wind="none", randomize="none")
    env.reset(seed=SEED_BASE)
    for _ in range(50):
        _, _, term, _, info = env.step(np.ones(4, dtype=np.float32))
    v = env.config.vehicle
    thrust = v.b * float(np.sum(info["rotor_speeds"] ** 2))
    return {"voltage": float(info["battery_voltage"]), "thrust_share": thrust / v.max_thrust,
            "terminated": bool(term)}


def agdi(env: dict, episodes: int) -> dict:
    seeds = [SEED_BASE + e for e in range(episodes)]
    cases = {"no_battery": env}
    cases.update({f"charge_{c:.0%}": {**env, "vehicle": with_battery("crazyflie2", c)} for c in CHARGES})
    out = {}
    for name, kw in cases.items():
        recs = run_episodes("agdi", kw, seeds, streaming=True).records
        rmse = [r["position_rmse"] for r in recs]
        out[name] = {"rmse": float(np.mean(rmse)), "rmse_worst": float(np.max(rmse)),
                     "saturation": float(np.mean([r["saturation"] for r in recs])),
                     "terminated": int(sum(r["termination"] != "none" for r in recs))}
    return out


def speed(n: int, steps: int) -> dict:
    kw = {"task": "hover", "wind": "gusts", "randomize": "none"}
    out = {name: hover_steps_per_s(n, steps, SEED_BASE, vehicle=vehicle, **kw)
           for name, vehicle in (("no_battery", CRAZYFLIE2), ("battery", with_battery("crazyflie2")))}
    return {"num_envs": n, "steps": steps, "steps_per_s": out, "load_average": os.getloadavg()[0],
            "cpus": os.cpu_count()}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="4 episodes per case, N = 512")
    ap.add_argument("--episodes", type=int, default=20, help="episodes per case and condition (default 20)")
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args(argv)
    if args.episodes < 1:
        ap.error(f"--episodes must be >= 1, got {args.episodes}")
    episodes = 4 if args.quick else args.episodes
    t0 = time.time()
    pack = {"hover_endurance_s": hover_endurance_s(with_battery("crazyflie2")),
            "ceiling": {f"{c:.0%}": {"exact": ceiling(c, 0.0), "filtered": ceiling(c, CRAZYFLIE2.battery_filter_tau)}
                        for c in CHARGES}}
    res = {"pack": pack, "agdi": {name: {"env": {k: str(v) for k, v in env.items()}, "rows": agdi(env, episodes)}
                                  for name, env in CONDITIONS.items()},
           "episodes": episodes, "speed": speed(512 if args.quick else 4096, 20),
           "python": platform.python_version(), "argv": sys.argv[1:]}
    res["wall_s"] = round(time.time() - t0, 1)
    print(f"Hover endurance from full: {pack['hover_endurance_s'] / 60:.2f} min (Bitcraze: 7 min)")
    print(f"Full command from hover, 0.5 s:  {'charge':>8}{'volts':>8}{'thrust':>9}{'volts (filtered)':>18}{'thrust':>9}")
    for c, row in pack["ceiling"].items():
        e, f = row["exact"], row["filtered"]
        print(f"{'':33}{c:>8}{e['voltage']:>8.3f}{e['thrust_share']:>9.1%}{f['voltage']:>18.3f}{f['thrust_share']:>9.1%}")
    for name, block in res["agdi"].items():
        print(f"AGDI, {name}, {episodes} episodes:  {'RMSE m':>9}{'worst m':>9}{'saturated':>11}{'terminated':>12}")
        for case, r in block["rows"].items():
            print(f"  {case:34}{r['rmse']:>9.4f}{r['rmse_worst']:>9.4f}{r['saturation']:>11.1%}{r['terminated']:>12}")
    s = res["speed"]
    print(f"Speed, N = {s['num_envs']}, Crazyflie hover, per CPU-second: {s['steps_per_s']['no_battery'] / 1e6:.3f}M "
          f"steps/s without the battery, {s['steps_per_s']['battery'] / 1e6:.3f}M with "
          f"(load average {s['load_average']:.1f} on {s['cpus']} CPUs); {res['wall_s']} s")
    if not args.quick:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(res, indent=1, default=str) + "\n")
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
