"""Package a trained policy set (``train.sets``) as a shipped policy set in ``train/policies/<name>/``.

    python -m train.ship_set runs/ppo_residual_agdi_x5 ppo_residual_agdi --bench results/bench_sets \\
        --description "PPO residual on AGDI" --retrain "quad-gym train --config ... --seeds 5"

Copies, for each run, what flying it needs and nothing that can be regenerated: the
validation-best policy (``best_policy.*`` renamed ``policy.*``: safetensors + JSON, no pickle;
with ``--checkpoint selected`` the one :mod:`train.scenario_select` chose, ``selected_policy.*``,
and its ``selection.json``), ``config.json`` and ``evaluations.csv`` (the validation curve); writes the
set's ``set.json`` and a ``README.md`` with the retrain command and, from a ``quad-gym bench``
output folder holding this set (``--bench``), the aggregate table over runs x episodes
(``aggregate.txt``) with the bench command that produced it.
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

from quad_gym import safe_io

from .inference.sets import SET_FILE, load_set
from .train import STAGES_FILE

POLICIES = Path(__file__).resolve().parent / "policies"
POLICY_FILES = ("policy.safetensors", "policy.json", "obs_norm.json")
RUN_FILES = ("config.json", "evaluations.csv", "run_info.json", "selection.json", STAGES_FILE)
CHECKPOINTS = {"best": "validation-best checkpoint (`evaluations.csv`)",
               "final": "final policy (its last training step)",
               "selected": "checkpoint chosen by `train.scenario_select` on the target scenarios (`selection.json`)"}


def package(src, name: str, description: str, retrain: str, bench=None, bench_command: str = "",
            dest_root=None, checkpoint: str = "best") -> Path:
    """``checkpoint``: which policy of each run ships: ``"best"`` (``best_policy.*``, the final
    ``policy.*`` for a run trained without validation) or ``"selected"`` (``selected_policy.*``)."""
    if checkpoint not in CHECKPOINTS:
        raise ValueError(f"checkpoint: must be one of {list(CHECKPOINTS)}, got {checkpoint!r}")
    src = Path(src)
    runs = load_set(src)
    if checkpoint == "selected":
        missing = [r for r, _ in runs if not (r / "selected_policy.safetensors").exists()]
        if missing:
            raise ValueError(f"checkpoint 'selected': {missing[0]} has no selected_policy.safetensors "
                             "(run quad-gym select on the set first)")
    dest = Path(dest_root or POLICIES) / name
    if dest.exists():
        if not dest.resolve().is_relative_to(Path(dest_root or POLICIES).resolve()):
            raise ValueError(f"refusing to replace {dest}: not under the policies folder")
        shutil.rmtree(dest)
    dest.mkdir(parents=True)
    meta = safe_io.read_json(src / SET_FILE, "policy set file")
    meta["name"] = name
    safe_io.write_json(dest / SET_FILE, meta, "policy set file", indent=2, sort_keys=True)
    infos = []
    for run, run_name in runs:
        (dest / run_name).mkdir()
        chosen = checkpoint if (run / f"{checkpoint}_policy.safetensors").exists() else "final"
        for b in POLICY_FILES:  # no validation during training: the final policy
            safe_io.copy_file(run / (b if chosen == "final" else f"{chosen}_{b}"), dest / run_name / b, "policy file")
        for b in RUN_FILES:
            if (run / b).exists() or b == "config.json":  # no curve or selection without validation
                safe_io.copy_file(run / b, dest / run_name / b, "run file")
        info = safe_io.read_json(run / "run_info.json", "run info file")
        # which checkpoint the packaged policy.* is (bench --checkpoint best / selected reads it)
        info["policy_checkpoint"] = chosen
        safe_io.write_json(dest / run_name / "run_info.json", info, "run info file", indent=2)
        infos.append(info)
    lines = [f"# {name}", "", description, "", f"Policy set: {len(runs)} independently seeded training runs "
             f"(seeds {meta['seeds']}); each run's policy is its {CHECKPOINTS[checkpoint]}.", "",
             f"Retrain: `{retrain}`", "",
             "Training: " + "; ".join(_training_line(run, r, i) for (run, r), i in zip(runs, infos)), ""]
    if bench:
        table = safe_io.read_text(Path(bench) / "aggregate.txt", "aggregate table", safe_io.TEXT_MAX_BYTES)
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
    p = argparse.ArgumentParser(prog="python -m train.ship_set", description=__doc__.split("\n\n")[0])
    p.add_argument("set", help="a trained set folder (quad-gym train --seeds N)")
    p.add_argument("name", help="the shipped name: train/policies/<name>/")
    p.add_argument("--description", default="")
    p.add_argument("--retrain", default="", help="the exact retrain command, for the README")
    p.add_argument("--bench", help="a quad-gym bench output folder that flew this set (aggregate.txt)")
    p.add_argument("--bench-command", default="", help="the bench command, for the README")
    p.add_argument("--checkpoint", choices=list(CHECKPOINTS), default="best",
                   help="which policy of each run ships: best_policy.* (validation-best) or selected_policy.* "
                        "(train.scenario_select)")
    args = p.parse_args(argv)
    try:
        out = package(args.set, args.name, args.description, args.retrain, args.bench, args.bench_command,
                      checkpoint=args.checkpoint)
    except (ValueError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"shipped {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
