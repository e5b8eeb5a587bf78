"""Time to a flying policy: wall clock of ``quad-gym train --preset hover-fast`` until it hovers.

    python benchmarks/time_to_hover.py                   # 3 seeds (median), ~ a few minutes on 2 cores
    python benchmarks/time_to_hover.py --seeds 3 --out benchmarks/results

It trains the ``hover-fast`` preset (:mod:`train.presets`) as a policy set of ``--seeds`` runs
(``quad-gym train --preset hover-fast --seeds 3``: independent seeds) into
``<runs>/ppo_hover_fast/``, timing each run; learning stops at
the first validation evaluation (validation seeds) with no crash and position RMSE <=
``stop_rmse``; the wall clock of the whole ``train()`` call (env construction, learning,
validation, saving) is the time to a flying policy. The stopped policy is then tested
once on ``--test-episodes`` (default 100) held-out test episodes (seeds ``TEST_SEED_BASE +
k``): the validation conditions (hover, paper wind, start offsets up to 0.1 m, 10 s), RMSE
over the whole episode (start transient included).
Each stopped policy also flies the bench's ``hover_gusts`` (its held-out seeds, ``--flyable-episodes``
episodes, with the bench's lag check) for the flyable verdict (:mod:`quad_gym.flyable`).
Target (issue 31): on every seed 0 crashes, RMSE <= 0.10 m and flyable, in <= 15 s (median over the seeds).

Before the timed runs it imports torch and stable-baselines3 and builds, steps and validates
a small copy of the config once (numba compiles its kernels on their first use in a fresh
checkout and caches them, ``cache=True``): that once-per-process cost is reported apart,
as ``startup`` (``import_s``, ``numba_warmup_s``); a ``quad-gym train`` command pays it
on top of the run's wall clock. Each timed run is the
wall clock of ``train()``, split in ``run_info.json`` into setup, rollouts (env steps and the
policy's forward pass), PPO updates, validation and checkpoints.

Writes ``<out>/time_to_hover.json`` (per seed: wall s, CPU s, load average before and after,
the time split, env steps, status, test numbers, the validation learning curve; the median;
machine load; versions) and
``<out>/time_to_hover.png`` (validation RMSE and crash rate against wall-clock seconds).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

TARGET_S = 15.0
TARGET_RMSE = 0.10


def startup(cfg) -> dict:
    """What a ``quad-gym train`` process pays once before learning, timed apart from the runs:
    imports (torch, stable-baselines3, the package) and the numba kernels (compiled on their
    first use in a fresh checkout and cached, ``cache=True``; later processes load them), by
    building, stepping and validating a 2-env copy of the config and building its model."""
    import numpy as np

    t0 = time.perf_counter()
    import stable_baselines3  # noqa: F401
    import torch

    torch.set_num_threads(1)  # as train() does (TrainConfig.torch_threads = 1)

    from quad_gym.train.evaluate import evaluate_episodes
    from quad_gym.train.model import make_env, make_model

    t1 = time.perf_counter()
    small = cfg.replace(num_envs=2, batch_size=64)
    env = make_env(small)
    env.reset()
    env.step(np.zeros((2, 4), dtype=np.float32))
    make_model(small, env)
    env.close()
    evaluate_episodes(None, cfg.eval_env_kwargs(), range(2), max_steps=2)
    return {"import_s": round(t1 - t0, 2), "numba_warmup_s": round(time.perf_counter() - t1, 2)}


def flyable_verdicts(set_dir: Path, episodes: int, out: Path) -> dict:
    """``{run: flyable figures}`` of the set's runs on the bench's ``hover_gusts`` (held-out seeds)."""
    from quad_gym.bench.run import run_bench

    run_bench(out, scenarios=("hover_gusts",), controllers=[], policies=[(set_dir, "set")], shipped=False,
              episodes=episodes, progress=False, plots=False, report=False, resume=False, log=lambda *a: None)
    agg = json.loads((out / "aggregate.json").read_text())["scenarios"]["hover_gusts"]["set"]["flyable"]
    return {run.split(".", 1)[1]: v for run, v in agg["runs"].items()}


def run_seeds_timed(n: int, runs: Path, test_episodes: int, flyable_episodes: int) -> tuple[list[dict], dict]:
    """Train the preset's set of ``n`` runs (``quad-gym train --preset hover-fast --seeds n``:
    independent seeds, disjoint training episodes) timing each ``train()`` call, then test each."""
    from quad_gym.train.config import TEST_SEED_BASE, TrainConfig
    from quad_gym.train.evaluate import evaluate_episodes, summarize
    from quad_gym.train.inference.policy import load_policy
    from quad_gym.train.presets import preset
    from quad_gym.train.train import train_set
    from quad_gym.train.train import train

    walls, cpus, loads = {}, {}, {}

    def timed(c, **kw):
        load0, t0, c0 = os.getloadavg()[0], time.perf_counter(), time.process_time()
        out = train(c, **kw)
        walls[c.seed], cpus[c.seed] = time.perf_counter() - t0, time.process_time() - c0
        loads[c.seed] = [round(load0, 2), round(os.getloadavg()[0], 2)]
        return out

    cfg = TrainConfig(**{**preset("hover-fast"), "output_dir": str(runs), "run_name": "ppo_hover_fast",
                         "progress_bar": False})
    started = startup(cfg)
    set_dir = train_set(cfg, n, overwrite=True, train_fn=timed)
    meta = json.loads((set_dir / "set.json").read_text())
    verdicts = flyable_verdicts(set_dir, flyable_episodes, runs / "flyable_bench")
    results = []
    for seed, name in zip(meta["seeds"], meta["runs"]):
        run = set_dir / name
        info = json.loads((run / "run_info.json").read_text())
        with open(run / "evaluations.csv") as f:
            curve = [{k: float(v) for k, v in r.items()} for r in csv.DictReader(f)]
        pol = load_policy(run, torch_threads=1)  # the policy at the stop (policy.*), not a later one
        kw = pol.config.eval_env_kwargs()  # the validation conditions (10 s, start offsets <= 0.1 m), test seeds
        res = evaluate_episodes(pol.actor(), kw, range(TEST_SEED_BASE, TEST_SEED_BASE + test_episodes))
        s = summarize(res)
        results.append({
            "seed": seed, "wall_s": round(walls[seed], 2), "cpu_s": round(cpus[seed], 2), "loadavg_1min": loads[seed],
            "setup_s": info.get("setup_s"), "time_split_s": info.get("time_split_s"),
            "env_steps": info.get("num_timesteps"), "status": info.get("status"),
            "test": {"episodes": test_episodes, "crashes": s["crashes"], "position_rmse": s["position_rmse"],
                     "position_rmse_ci95": s["position_rmse_ci95"]},
            "flyable": verdicts[name],
            "met": bool(s["crashes"] == 0 and s["position_rmse"] <= TARGET_RMSE and verdicts[name]["flyable"]),
            "curve": [{"wall_s": r["wall_s"], "timesteps": int(r["timesteps"]), "crash_rate": r["crash_rate"],
                       "position_rmse": r["position_rmse"]} for r in curve]})
    return results, started


def _ratio(v) -> str:
    return "inf" if v is None else f"{v:.3g}"  # aggregate.json writes an infinite lag sensitivity as null


def plot(results: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(10, 3.4))
    for k, r in enumerate(results):
        t = [c["wall_s"] for c in r["curve"]]
        ax[0].plot(t, [c["position_rmse"] for c in r["curve"]], "o-", ms=3, color=f"C{k}", label=f"seed {r['seed']}")
        ax[1].plot(t, [c["crash_rate"] for c in r["curve"]], "o-", ms=3, color=f"C{k}")
    ax[0].axhline(TARGET_RMSE, color="k", ls="--", lw=0.8)
    ax[0].set_yscale("log")
    ax[0].set_title("validation position RMSE (m)")
    ax[1].set_title("validation crash rate")
    for a in ax:
        a.axvline(TARGET_S, color="k", ls=":", lw=0.8)
        a.set_xlabel("wall clock (s, from the start of train())")
        a.grid(alpha=0.3)
    ax[0].legend(fontsize=8)
    fig.suptitle("quad-gym train --preset hover-fast", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", type=int, default=3, help="number of seeded runs (default 3; the median is over them)")
    p.add_argument("--test-episodes", type=int, default=100)
    p.add_argument("--flyable-episodes", type=int, default=32, help="hover_gusts episodes of the flyable verdict")
    p.add_argument("--runs", default="runs/time_to_hover", help="where the run folders go")
    p.add_argument("--out", default=str(ROOT / "benchmarks" / "results"))
    args = p.parse_args(argv)
    load0 = os.getloadavg()
    results, started = run_seeds_timed(args.seeds, Path(args.runs), args.test_episodes, args.flyable_episodes)
    med = statistics.median(r["wall_s"] for r in results)
    print(f"startup once per process (not in the runs): imports {started['import_s']:.1f} s, numba kernels "
          f"{started['numba_warmup_s']:.1f} s (compiled on a fresh checkout, else loaded from the cache)")
    print(f"{'seed':>6} {'wall s':>8} {'CPU s':>7} {'env steps':>10} {'status':>18} {'crashes':>8} {'test RMSE m':>12}"
          f" {'sat %':>6} {'hf %':>6} {'lag x':>6} {'flyable':>8}")
    for r in results:
        t, f = r["test"], r["flyable"]
        print(f"{r['seed']:>6} {r['wall_s']:>8.1f} {r['cpu_s']:>7.1f} {r['env_steps']:>10} {r['status']:>18} "
              f"{t['crashes']:>4}/{t['episodes']:<3} {t['position_rmse']:>12.4f} {100 * f['saturation']:>6.2f} "
              f"{100 * f['high_frequency']:>6.3f} {_ratio(f['lag_sensitivity']):>6} {'yes' if f['flyable'] else 'NO':>8}")
    all_met = all(r["met"] for r in results)
    print(f"median wall clock {med:.1f} s (target <= {TARGET_S:.0f} s: {'met' if med <= TARGET_S else 'missed'}); "
          f"test target (0 crashes, RMSE <= {TARGET_RMSE} m, flyable) {'met' if all_met else 'missed'} by "
          f"{sum(r['met'] for r in results)}/{len(results)} seeds")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    import numpy
    import stable_baselines3
    import torch

    doc = {"command": " ".join([Path(sys.argv[0]).name] + list(argv if argv is not None else sys.argv[1:])),
           "median_wall_s": med, "median_cpu_s": statistics.median(r["cpu_s"] for r in results),
           "startup": started, "target_s": TARGET_S, "target_rmse_m": TARGET_RMSE, "all_seeds_met_test_target": all_met,
           "results": results, "loadavg_start": load0, "loadavg_end": os.getloadavg(), "cpus": os.cpu_count(),
           "versions": {"python": platform.python_version(), "numpy": numpy.__version__, "torch": torch.__version__,
                        "stable_baselines3": stable_baselines3.__version__}}
    (out / "time_to_hover.json").write_text(json.dumps(doc, indent=2) + "\n")
    try:
        plot(results, out / "time_to_hover.png")
    except ImportError:
        pass
    print(f"wrote {out / 'time_to_hover.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
