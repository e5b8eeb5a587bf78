"""What ``quad-gym train`` prints when a run (or a set) ends: validation metrics, files, the next command.

Read back from the run folder (``evaluations.csv``, ``config.json``), so the summary says what
the run wrote, also for a resumed run. "best" is the evaluation whose policy was kept as
``best_policy.*``: the lowest :func:`train.checkpoint_select.selection_score` under the run's
``select_by`` rule.
"""

from __future__ import annotations

import csv
import json
import math
import shlex
from pathlib import Path

from .config import selection_score
from .inference.sets import is_set, load_set

__all__ = ["run_summary", "evaluations"]


def evaluations(run_dir) -> list[dict]:
    """The rows of ``run_dir/evaluations.csv`` as numbers (empty when the run has none)."""
    path = Path(run_dir) / "evaluations.csv"
    if not path.exists():
        return []
    with open(path, newline="", encoding="utf-8") as f:
        return [{k: float(v) if v not in ("", None) else math.nan for k, v in row.items()} for row in csv.DictReader(f)]


def _metrics(row: dict) -> str:
    return (f"position RMSE {row['position_rmse']:.4g} m, crash rate {row['crash_rate']:.3g}, "
            f"return {row['mean_return']:.4g}, chatter {row['chatter']:.4g} rad/s at {int(row['timesteps']):,} steps")


def _best(rows: list, run_dir: Path) -> dict:
    try:
        cfg = json.loads((run_dir / "config.json").read_text())
    except (OSError, ValueError):
        cfg = {}
    rule, chatter_max = cfg.get("select_by", "rmse"), cfg.get("select_chatter_max")
    return min(rows, key=lambda r: selection_score(r, rule, chatter_max))  # min keeps the earliest tie, as training


def _one_run(run_dir: Path) -> list[str]:
    rows = evaluations(run_dir)
    if not rows:
        return [f"  {run_dir.name}: no validation evaluation (eval_freq 0 or stopped before the first)"]
    best = _best(rows, run_dir)
    lines = [f"  {run_dir.name}: final: {_metrics(rows[-1])}"]
    lines.append(f"  {' ' * len(run_dir.name)}  best:  {_metrics(best)}")
    return lines


def run_summary(run_dir) -> str:
    """The end-of-run summary of a run folder or a policy set folder (several lines)."""
    run_dir = Path(run_dir)

    runs = [p for p, _ in load_set(run_dir)] if is_set(run_dir) else [run_dir]
    what = f"policy set of {len(runs)} runs" if is_set(run_dir) else "run"
    lines = [f"quad-gym train: {what} saved to {run_dir}", "validation (held-out validation seeds):"]
    for r in runs:
        lines.extend(_one_run(Path(r)))
    where = f"{run_dir}/<run>/" if is_set(run_dir) else f"{run_dir}/"
    lines.append(f"policy: {where}policy.safetensors (final), {where}best_policy.safetensors (best validation)")
    lines.append(f"evaluate it: quad-gym bench --policy {shlex.quote(str(run_dir))}:{run_dir.name} --no-shipped "
                 "(add --checkpoint best for the best validation policy)")
    return "\n".join(lines)
