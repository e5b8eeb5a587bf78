"""Train, test and package the shipped policies (``train/policies/<name>/``).

    python -m train.ship ppo_tracking            # train (<= 10 min here), test, package
    python -m train.ship ppo_tracking --run runs/ppo_tracking   # package an existing run

The single-run shipped policy (``ppo_tracking``). The shipped *sets* (``ppo_residual_agdi``,
``ppo_hover_fast``) are trained with ``quad-gym train --config .../seed0/config.json --seeds 5``
and packaged by :mod:`train.ship_set` (each set's README has its exact commands).

Each shipped folder holds ``policy.safetensors`` + ``policy.json`` + ``obs_norm.json`` (the
validation-best model of the run as weights and JSON, :mod:`train.policy`), ``config.json`` (the run's :class:`~train.config.TrainConfig`),
``curve.png`` (validation learning curve), ``evaluations.csv``, ``metrics.json`` (the test
results below, with 95 % CIs) and ``README.md`` (numbers and the exact retrain command).

Test protocol: ``episodes`` episodes per scenario on the test seeds
``TEST_SEED_BASE + k`` (never used in training or model selection), deterministic
policy, position RMSE over ``t >= 5 s`` (``quad_gym.metrics`` definition). The baseline
(``AGDI``) flies the same seeds, hence the same plants, wind and initial states: for the
residual policy it is the same env with a zero residual; for the tracking policy AGDI
flies the env in residual mode with zero residual (the same draws).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from quad_gym import safe_io

from .config import TEST_SEED_BASE, TrainConfig
from .inference.policy import ARCH_FILE, NORM_FILE, WEIGHTS_FILE

POLICIES = Path(__file__).resolve().parent / "policies"

# The shipped runs. Hyperparameters found on this 2-core machine (see the README of each).
SPECS = {
    "ppo_tracking": dict(
        description="PPO from scratch (rotor-speed actions, no controller): hover and trajectory tracking",
        config=dict(
            algo="ppo", task="random+hover+helix", task_options={"random": {"max_speed": 4.0, "max_acc": 2.5}},
            wind="paper", randomize="uniform15", initial_noise=0.3, episode_length=20.0,
            total_timesteps=9_000_000, seed=0, num_envs=129, n_steps=64, batch_size=2048, n_epochs=10,
            log_std_init=-1.6, action_bias="hover", eval_task="helix", eval_episode_length=30.0,
            eval_freq=250_000, eval_episodes=32, checkpoint_freq=1_000_000, max_wall_s=600.0,
        ),
        tests=[
            dict(name="hover", task="hover", wind="paper", randomize="uniform15", initial_noise=0.3),
            dict(name="helix", task="helix", wind="paper", randomize="uniform15", initial_noise=0.3),
        ],
    ),
}


def rotor_chatter(act, env_kwargs: dict, seeds) -> dict:
    """Mean step-to-step change of the applied rotor commands, ``mean_t,i |omega_i(t) - omega_i(t - dt)|``
    (rad/s), per episode over the whole episode, with its 95 % bootstrap CI: the ``quad-gym bench``
    definition (:func:`baselines.rollout.run_episodes`, commands clipped to the plant's limits), on the
    same seeds and hence the same episodes as :func:`train.evaluate.run_episodes`. ``act=None``
    sends zero actions (in residual mode: AGDI alone)."""
    import numpy as np

    from quad_gym.baselines.rollout import run_episodes
    from quad_gym.metrics import bootstrap_ci

    if act is None:
        act = lambda obs: np.zeros((obs.shape[0], 4), dtype=np.float32)  # noqa: E731
    res = run_episodes(act, env_kwargs, seeds)
    m, lo, hi = bootstrap_ci(np.asarray([r["chatter"] for r in res.records]))
    return {"chatter": m, "chatter_ci95": [lo, hi]}


def test_policy(folder, tests, episodes: int = 100) -> dict:
    """Fly the test scenarios with the policy and with AGDI alone; JSON-ready results."""
    from .evaluate import paired_rmse_reduction, run_episodes, summarize
    from .inference.policy import load_policy

    pol = load_policy(folder, torch_threads=1)
    seeds = range(TEST_SEED_BASE, TEST_SEED_BASE + episodes)
    out = {}
    for t in tests:
        kw = pol.env_kwargs(task=t["task"], task_options=dict(pol.config.task_options.get(t["task"], {})),
                            wind=t["wind"], randomize=t["randomize"], initial_noise=t["initial_noise"],
                            episode_length=None)
        t0 = time.time()
        res = run_episodes(pol.actor(), kw, seeds, skip=5.0)
        base_kw = dict(kw, action_mode="residual", reference_controller="agdi")
        base = run_episodes(None, base_kw, seeds, skip=5.0)
        pol_s = dict(summarize(res), **rotor_chatter(pol.actor(), kw, seeds))
        base_s = dict(summarize(base), **rotor_chatter(None, base_kw, seeds))
        out[t["name"]] = {"scenario": {k: v for k, v in t.items() if k != "name"},
                          "seeds": [seeds[0], seeds[-1]], "policy": pol_s, "agdi": base_s,
                          "comparison": paired_rmse_reduction(res, base), "eval_wall_s": round(time.time() - t0, 1)}
    return out


def _fmt(m: dict, key: str, digits: int = 4) -> str:
    lo, hi = m[key + "_ci95"]
    return f"{m[key]:.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}]"


def write_readme(folder: Path, name: str, spec: dict, metrics: dict, run_info: dict) -> None:
    lines = [f"# {name}", "", spec["description"] + ".", "",
             f"Retrain (exact command): `python -m train.ship {name}`  "
             f"(= `python -m train.train --config train/policies/{name}/config.json --name {name} --overwrite`, "
             "then test and package).", "",
             f"Training: {run_info.get('num_timesteps')} env steps in {run_info.get('wall_s')} s wall clock "
             f"(status: {run_info.get('status')}); model = best validation evaluation (`evaluations.csv`, `curve.png`).",
             "", "## Test results (100 held-out episodes per scenario, seeds 2,000,000,000 + k, 95 % CI)", "",
             "| scenario | who | crashes | position RMSE (m) | max error (m) | RMSE change vs AGDI | chatter (rad/s) |",
             "|---|---|---|---|---|---|---|"]
    for scen, m in metrics.items():
        c = m["comparison"]
        red = f"{-100 * c['rmse_reduction']:+.1f} % [{-100 * c['rmse_reduction_ci95'][1]:+.1f}, {-100 * c['rmse_reduction_ci95'][0]:+.1f}]"
        for who in ("policy", "agdi"):
            s = m[who]
            lines.append(f"| {scen} | {who} | {s['crashes']}/{s['episodes']} | {_fmt(s, 'position_rmse')} | "
                         f"{_fmt(s, 'position_max')} | {red if who == 'policy' else ''} | "
                         f"{_fmt(s, 'chatter', 2) if 'chatter' in s else ''} |")
    lines += ["", "Scenarios: " + "; ".join(f"{k}: {v['scenario']}" for k, v in metrics.items()), "",
              "Chatter: mean over time and rotors of |omega(t) - omega(t - dt)| of the applied rotor commands "
              "(rad/s, whole episode, same episodes; the `quad-gym bench` definition).", ""]
    safe_io.write_text(folder / "README.md", "\n".join(lines) + "\n", "README")


def ship(name: str, run_dir: str | None = None, episodes: int = 100, output_dir: str = "runs") -> Path:
    from .train import train

    spec = SPECS[name]
    if run_dir is None:
        cfg = TrainConfig(**spec["config"], output_dir=output_dir, run_name=name, progress_bar=True)
        run = train(cfg, overwrite=True)
    else:
        run = Path(run_dir)
    folder = POLICIES / name
    folder.mkdir(parents=True, exist_ok=True)
    prefix = "best_" if (run / f"best_{WEIGHTS_FILE}").exists() else ""
    for f in (WEIGHTS_FILE, ARCH_FILE, NORM_FILE):  # weights + JSON: loading them runs no code
        safe_io.copy_file(run / f"{prefix}{f}", folder / f, "policy file")
    cfg = TrainConfig.from_json(run / "config.json").replace(output_dir="runs", run_name=name, progress_bar=True)
    cfg.to_json(folder / "config.json")
    for f in ("curve.png", "evaluations.csv"):
        if (run / f).exists():
            safe_io.copy_file(run / f, folder / f, "training log")
    run_info = safe_io.read_json(run / "run_info.json", "run info file")
    metrics = test_policy(folder, spec["tests"], episodes)
    safe_io.write_json(folder / "metrics.json", {"training": {k: run_info.get(k) for k in (
        "status", "num_timesteps", "wall_s", "steps_per_s", "versions")}, "test": metrics}, "metrics file", indent=2)
    write_readme(folder, name, spec, metrics, run_info)
    return folder


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m train.ship")
    p.add_argument("name", choices=sorted(SPECS))
    p.add_argument("--run", help="package this existing run folder instead of training")
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--output", default="runs")
    args = p.parse_args(argv)
    folder = ship(args.name, args.run, args.episodes, args.output)
    print((folder / "README.md").read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
