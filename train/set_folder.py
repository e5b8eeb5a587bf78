"""A policy set's folder while it trains (:func:`train.train.train_set` trains it, :mod:`train.inference.sets` reads it).

Run ``k`` trains with seed ``seed + k * stride`` (:func:`run_seeds`, the stride keeps the runs'
training episodes disjoint), in ``<set>/seed<s>/``; :func:`refresh_set_config` keeps ``set.json``
true after one run was resumed with a changed config.
"""

from __future__ import annotations

import json
from pathlib import Path

from quad_gym import safe_io

from .config import VALIDATION_SEED_BASE, TrainConfig
from .run_folder import CONFIG_FILE, SET_FILE

__all__ = ["run_seeds", "refresh_set_config", "set_name", "write_set_file", "run_status", "has_checkpoint",
           "PER_RUN_FIELDS", "DONE_STATUSES"]

# Fields a set's runs differ in by design (train_set gives each its own); the rest is the set's config.
PER_RUN_FIELDS = ("seed", "output_dir", "run_name", "init_policy")
DONE_STATUSES = ("completed", "reached_stop_rmse")


def run_seeds(config: TrainConfig, n: int) -> list[int]:
    """The training seed of each of ``n`` runs of ``config`` (disjoint training episodes)."""
    if not isinstance(n, int) or isinstance(n, bool) or n < 1:
        raise ValueError(f"--seeds: the number of training runs must be an integer >= 1, got {n!r}")
    span = config.total_timesteps + config.resolved_values()["num_envs"]
    stride = -(-span // 1_000_000) * 1_000_000
    seeds = [config.seed + k * stride for k in range(n)]
    if seeds[-1] + span >= VALIDATION_SEED_BASE:
        raise ValueError(f"--seeds {n}: the runs' training seeds would reach the validation seeds "
                         f"({VALIDATION_SEED_BASE}); use fewer runs or a smaller total_timesteps")
    return seeds


def set_name(config: TrainConfig, n: int) -> str:
    if config.run_name:
        return config.run_name
    task = config.task.replace("+", "-").replace("@", "_")
    return f"{config.algo}_{task}{'_residual' if config.residual else ''}_x{n}"


def refresh_set_config(set_dir, run: str) -> bool:
    """Keep ``set.json`` true after run ``run`` of the set ``set_dir`` was resumed with a changed config
    (``quad-gym train --resume SET/RUN --timesteps N --set FIELD=VALUE``): a field on which the set's trained runs
    now agree becomes the set's; one on which they differ is listed in ``set.json``'s ``"run_config_differs"``
    (``{field: {run: value}}``) with the set's own value left as it was. Returns False (and writes nothing) when
    ``set_dir`` is not a set listing ``run``."""
    set_dir = Path(set_dir)
    try:
        meta = safe_io.read_json(set_dir / SET_FILE, "policy set file")
        if run not in meta["runs"]:
            return False
    except (OSError, ValueError, KeyError, TypeError):
        return False
    configs = {r: safe_io.read_json(set_dir / r / CONFIG_FILE, "training config") for r in meta["runs"]
               if (set_dir / r / CONFIG_FILE).is_file()}
    shared, differs = dict(meta["config"]), {}
    for field in sorted({k for c in configs.values() for k in c} - set(PER_RUN_FIELDS)):
        values = {r: c.get(field) for r, c in configs.items()}
        if len({json.dumps(v, sort_keys=True) for v in values.values()}) == 1:
            shared[field] = next(iter(values.values()))
        else:
            differs[field] = values
    meta["config"] = shared
    meta.pop("run_config_differs", None)
    if differs:
        meta["run_config_differs"] = differs
    write_set_file(set_dir, meta)
    return True


def write_set_file(set_dir, meta: dict) -> None:
    safe_io.write_json(Path(set_dir) / SET_FILE, meta, "policy set file", indent=2, sort_keys=True)


def run_status(info: Path):
    """The ``status`` of a run's ``run_info.json`` (read bounded), or None."""
    d = safe_io.read_json(info, "run info file")
    return d.get("status") if isinstance(d, dict) else None


def has_checkpoint(run_dir: Path) -> bool:
    """A checkpoint to resume from (a checkpoint swap cut short is finished first: quad_gym.safe_io)."""
    return (safe_io.recover_folder(Path(run_dir) / "checkpoints") / "last.json").exists()
