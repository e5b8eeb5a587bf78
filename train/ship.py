"""Package trained policies as shipped entrants (``train/policies/<name>/``): one module, a run is a set of one.

    python -m quad_gym.train.ship runs/ppo_residual_agdi_x5 ppo_residual_agdi --bench results/bench_sets \\
        --description "PPO residual on AGDI" --retrain "quad-gym train --config ... --seeds 5"
    python -m quad_gym.train.ship ppo_tracking              # train (<= 10 min here), test, package
    python -m quad_gym.train.ship ppo_tracking --run runs/ppo_tracking   # test and package an existing run

:func:`package` copies, for each run of a set folder (``train.train_set``), or for one run folder
(packaged as a set of one), what flying it needs and nothing that can be regenerated: the
validation-best policy (``best_policy.*`` renamed ``policy.*``: safetensors + JSON, no pickle;
with ``--checkpoint selected`` the one ``quad-gym select`` chose, ``selected_policy.*``, and its
``selection.json``), ``config.json`` and ``evaluations.csv`` (the validation curve); writes the
set's ``set.json`` and a ``README.md`` with the retrain command and, from a ``quad-gym bench``
output folder holding this set (``--bench``), the aggregate table over runs x episodes
(``aggregate.txt``) with the bench command that produced it.

:func:`ship` is the single-run shipped policy of :data:`SPECS` (``ppo_tracking``): it trains
the run (or takes ``--run``), copies its validation-best model into ``train/policies/<name>/``
with ``config.json``, ``curve.png``, ``evaluations.csv``, ``metrics.json`` (the test results
below, with 95 % CIs) and ``README.md`` (numbers and the exact retrain command).

Test protocol (:func:`test_policy`): ``episodes`` episodes per scenario on the test seeds
``TEST_SEED_BASE + k`` (never used in training or model selection), deterministic
policy, position RMSE over ``t >= 5 s`` (``quad_gym.metrics`` definition). The baseline
(``AGDI``) flies the same seeds, hence the same plants, wind and initial states: for the
residual policy it is the same env with a zero residual; for the tracking policy AGDI
flies the env in residual mode with zero residual (the same draws).
"""

from __future__ import annotations

import argparse
import shutil
import sys
import time
from pathlib import Path

import numpy as np

from quad_gym import safe_io
from quad_gym.command_line import user_error
from quad_gym.baselines.rollout import run_episodes
from quad_gym.stats import bootstrap_ci

from .config import TEST_SEED_BASE, TrainConfig
from .evaluate import evaluate_episodes, paired_rmse_reduction, summarize
from .inference.policy import load_policy
from .inference.sets import is_set, load_set
from .run_folder import (ARCH_FILE, BEST_PREFIX, CONFIG_FILE, EVALUATIONS_FILE, NORM_FILE, POLICY_FILES,
                         RUN_INFO_FILE, SELECTED_PREFIX, SELECTION_FILE, SET_FILE, SHIPPED_DIR, STAGES_FILE, WEIGHTS_FILE)
from .train import train

__all__ = ["package", "ship", "test_policy", "rotor_chatter", "SPECS", "CHECKPOINTS"]

POLICIES = SHIPPED_DIR
RUN_FILES = (CONFIG_FILE, EVALUATIONS_FILE, RUN_INFO_FILE, SELECTION_FILE, STAGES_FILE)
CHECKPOINTS = {"best": "validation-best checkpoint (`evaluations.csv`)",
               "final": "final policy (its last training step)",
               "selected": "checkpoint chosen by `quad-gym select` on the target scenarios (`selection.json`)"}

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
    same seeds and hence the same episodes as :func:`train.evaluate.evaluate_episodes`. ``act=None``
    sends zero actions (in residual mode: AGDI alone)."""
    if act is None:
        act = lambda obs: np.zeros((obs.shape[0], 4), dtype=np.float32)  # noqa: E731
    res = run_episodes(act, env_kwargs, seeds)
    m, lo, hi = bootstrap_ci(np.asarray([r["chatter"] for r in res.records]))
    return {"chatter": m, "chatter_ci95": [lo, hi]}


def test_policy(folder, tests, episodes: int = 100) -> dict:
    """Fly the test scenarios with the policy and with AGDI alone; JSON-ready results."""
    pol = load_policy(folder, torch_threads=1)
    seeds = range(TEST_SEED_BASE, TEST_SEED_BASE + episodes)
    out = {}
    for t in tests:
        kw = pol.env_kwargs(task=t["task"], task_options=dict(pol.config.task_options.get(t["task"], {})),
                            wind=t["wind"], randomize=t["randomize"], initial_noise=t["initial_noise"],
                            episode_length=None)
        t0 = time.time()
        res = evaluate_episodes(pol.actor(), kw, seeds, skip=5.0)
        base_kw = dict(kw, action_mode="residual", reference_controller="agdi")
        base = evaluate_episodes(None, base_kw, seeds, skip=5.0)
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
    spec = SPECS[name]
    if run_dir is None:
        cfg = TrainConfig(**spec["config"], output_dir=output_dir, run_name=name, progress_bar=True)
        run = train(cfg, overwrite=True)
    else:
        run = Path(run_dir)
    folder = POLICIES / name
    folder.mkdir(parents=True, exist_ok=True)
    prefix = BEST_PREFIX if (run / f"{BEST_PREFIX}{WEIGHTS_FILE}").exists() else ""
    for f in (WEIGHTS_FILE, ARCH_FILE, NORM_FILE):  # weights + JSON: loading them runs no code
        safe_io.copy_file(run / f"{prefix}{f}", folder / f, "policy file")
    cfg = TrainConfig.from_json(run / CONFIG_FILE).replace(output_dir="runs", run_name=name, progress_bar=True)
    cfg.to_json(folder / CONFIG_FILE)
    for f in ("curve.png", EVALUATIONS_FILE):
        if (run / f).exists():
            safe_io.copy_file(run / f, folder / f, "training log")
    run_info = safe_io.read_json(run / RUN_INFO_FILE, "run info file")
    metrics = test_policy(folder, spec["tests"], episodes)
    safe_io.write_json(folder / "metrics.json", {"training": {k: run_info.get(k) for k in (
        "status", "num_timesteps", "wall_s", "steps_per_s", "versions")}, "test": metrics}, "metrics file", indent=2)
    write_readme(folder, name, spec, metrics, run_info)
    return folder


def package(src, name: str, description: str, retrain: str, bench=None, bench_command: str = "",
            dest_root=None, checkpoint: str = "best") -> Path:
    """Package the set (or the single run) ``src`` as ``<dest_root>/<name>/`` (see the module docstring).

    ``checkpoint``: which policy of each run ships: ``"best"`` (``best_policy.*``, the final
    ``policy.*`` for a run trained without validation) or ``"selected"`` (``selected_policy.*``)."""
    if checkpoint not in CHECKPOINTS:
        raise ValueError(f"checkpoint: must be one of {list(CHECKPOINTS)}, got {checkpoint!r}")
    src = Path(src)
    single = not is_set(src)  # a run is a set of one
    runs = [(src, src.name)] if single else load_set(src)
    if checkpoint == "selected":
        missing = [r for r, _ in runs if not (r / f"{SELECTED_PREFIX}{WEIGHTS_FILE}").exists()]
        if missing:
            raise ValueError(f"checkpoint 'selected': {missing[0]} has no selected_policy.safetensors "
                             "(run quad-gym select on the set first)")
    dest = Path(dest_root or POLICIES) / name
    if dest.exists():
        if not dest.resolve().is_relative_to(Path(dest_root or POLICIES).resolve()):
            raise ValueError(f"refusing to replace {dest}: not under the policies folder")
        shutil.rmtree(dest)
    dest.mkdir(parents=True)
    if single:
        config = safe_io.read_json(src / CONFIG_FILE, "training config")
        meta = {"config": config, "runs": [src.name], "seeds": [config.get("seed")]}
    else:
        meta = safe_io.read_json(src / SET_FILE, "policy set file")
    meta["name"] = name
    safe_io.write_json(dest / SET_FILE, meta, "policy set file", indent=2, sort_keys=True)
    infos = []
    for run, run_name in runs:
        (dest / run_name).mkdir()
        chosen = checkpoint if (run / f"{checkpoint}_{WEIGHTS_FILE}").exists() else "final"
        for b in POLICY_FILES:  # no validation during training: the final policy
            safe_io.copy_file(run / (b if chosen == "final" else f"{chosen}_{b}"), dest / run_name / b, "policy file")
        for b in RUN_FILES:
            if (run / b).exists() or b == CONFIG_FILE:  # no curve or selection without validation
                safe_io.copy_file(run / b, dest / run_name / b, "run file")
        info = safe_io.read_json(run / RUN_INFO_FILE, "run info file")
        # which checkpoint the packaged policy.* is (bench --checkpoint best / selected reads it)
        info["policy_checkpoint"] = chosen
        safe_io.write_json(dest / run_name / RUN_INFO_FILE, info, "run info file", indent=2)
        infos.append(info)
    lines = [f"# {name}", "", description, "", f"Policy set: {len(runs)} independently seeded training runs "
             f"(seeds {meta['seeds']}); each run's policy is its {CHECKPOINTS[checkpoint]}.", "",
             f"Retrain: `{retrain}`", "",
             "Training: " + "; ".join(_training_line(run, r, i) for (run, r), i in zip(runs, infos)), ""]
    if bench:
        table = safe_io.read_text(Path(bench) / "aggregate.txt", "bench aggregate table")
        lines += ["## Benchmark aggregates (held-out bench seeds)", "",
                  f"Command: `{bench_command}`", "", "```", table.rstrip(), "```", ""]
    safe_io.write_text(dest / "README.md", "\n".join(lines), "README")
    return dest


def _training_line(run: Path, name: str, info: dict) -> str:
    """``seedS: N steps, W s (status)``; a resumed run lists its stages (``stages.jsonl``) and their wall clock."""
    path = run / STAGES_FILE
    stages = safe_io.read_json_lines(path, "stages file") if path.exists() else []
    if not stages:
        return f"{name}: {info.get('num_timesteps')} steps, {info.get('wall_s')} s ({info.get('status')})"
    parts = [st["run_info"] or {} for st in stages] + [info]
    steps = ""
    for st, p in zip(stages + [{}], parts):
        steps += f"{p.get('num_timesteps')}"
        if "warm_start_from" in st:  # the counter starts again after a warm start (train.warm_start)
            steps += f" (warm start from its policy at {st.get('warm_start_steps')} steps), then "
        elif st:
            steps += ", "
    walls = " + ".join(f"{p.get('wall_s')}" for p in parts)
    return f"{name}: {len(parts)} stages to {steps} steps, {walls} s ({info.get('status')})"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m quad_gym.train.ship", description=__doc__.split("\n\n")[0])
    p.add_argument("src", help=f"a trained set or run folder to package, or the name of a spec'd shipped run ({', '.join(sorted(SPECS))})")
    p.add_argument("name", nargs="?", help="the shipped name: train/policies/<name>/ (omitted for a spec'd run)")
    p.add_argument("--description", default="")
    p.add_argument("--retrain", default="", help="the exact retrain command, for the README")
    p.add_argument("--bench", help="a quad-gym bench output folder that flew this set (aggregate.txt)")
    p.add_argument("--bench-command", default="", help="the bench command, for the README")
    p.add_argument("--checkpoint", choices=list(CHECKPOINTS), default="best",
                   help="which policy of each run ships: best_policy.* (validation-best) or selected_policy.* "
                        "(quad-gym select)")
    p.add_argument("--run", help="spec'd run: test and package this existing run folder instead of training")
    p.add_argument("--episodes", type=int, default=100, help="spec'd run: test episodes per scenario")
    p.add_argument("--output", default="runs", help="spec'd run: where it trains")
    args = p.parse_args(argv)
    if args.name is None:
        if args.src not in SPECS:
            print(f"error: {args.src!r} is not a spec'd shipped run ({', '.join(sorted(SPECS))}); to package a "
                  "folder give SRC NAME", file=sys.stderr)
            return 2
        folder = ship(args.src, args.run, args.episodes, args.output)
        print((folder / "README.md").read_text())
        return 0
    try:
        out = package(args.src, args.name, args.description, args.retrain, args.bench, args.bench_command,
                      checkpoint=args.checkpoint)
    except (ValueError, FileNotFoundError) as e:
        return user_error(f"error: {e}")
    print(f"shipped {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
