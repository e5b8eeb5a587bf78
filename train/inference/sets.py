"""Policy sets: N independently seeded training runs of one config, the unit a learned entrant is.

    quad-gym train --preset hover-fast --seeds 5           # runs/<set>/seed<k>/ (5 runs) + set.json
    quad-gym bench --policy runs/<set>                      # every run on the same episodes, aggregated

A set folder holds ``set.json`` (``{"name", "config", "seeds", "runs"}``: the shared config
and the run folder of each seed) and one ordinary run folder per seed (``seed<s>/``, written
by :func:`train.train.train`). Run ``k`` trains with seed ``seed + k * stride``, ``stride`` =
``total_timesteps + num_envs`` rounded up to a multiple of 10^6, so the runs' training
episodes (env ``i`` of a run is seeded ``run_seed + i``, resumed ``run_seed + t + i``) never
overlap; validation and test seeds are shared by all runs (``train.config``).

:func:`load_set` checks that every run exists and that all runs have the same observation
space (same action mode and observation options), else a one-line ``ValueError`` naming the
set and the differing runs.
"""

from __future__ import annotations

import json
from pathlib import Path

from ..config import VALIDATION_SEED_BASE, TrainConfig, load_config

__all__ = ["SET_FILE", "run_seeds", "train_set", "is_set", "load_set", "set_observation_size", "refresh_set_config"]

SET_FILE = "set.json"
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


def train_set(config: TrainConfig, n: int, resume: bool = False, overwrite: bool = False, train_fn=None,
              trust_pickle: bool = False) -> Path:
    """Train ``n`` seeded runs of ``config`` one after the other into one set folder; returns it.

    ``resume=True`` continues every run that has a checkpoint and starts the others (a set
    interrupted half way is finished by the same command with ``--resume``)."""
    from ..train import train as train_one

    train_fn = train_fn or train_one
    seeds = run_seeds(config, n)
    name = set_name(config, n)
    set_dir = Path(config.output_dir) / name
    runs = [f"seed{s}" for s in seeds]
    set_dir.mkdir(parents=True, exist_ok=True)
    meta = {"name": name, "config": config.replace(run_name=None, output_dir=".").to_dict(), "seeds": seeds,
            "runs": runs}
    (set_dir / SET_FILE).write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n")
    for k, (s, run) in enumerate(zip(seeds, runs)):
        c = config.replace(seed=s, output_dir=str(set_dir), run_name=run)
        if config.init_policy:  # warm start: run k from run k of a source set (train.warm_start)
            from ..warm_start import init_source

            c = c.replace(init_policy=init_source(config.init_policy, k, n))
        info = set_dir / run / "run_info.json"
        if resume and info.exists() and json.loads(info.read_text()).get("status") in DONE_STATUSES:
            continue  # finished (all steps, or stopped at stop_rmse): nothing to resume
        has_ckpt = (set_dir / run / "checkpoints" / "last.json").exists()
        kw = {"trust_pickle": True} if trust_pickle else {}
        train_fn(c, resume=resume and has_ckpt, overwrite=overwrite or (resume and not has_ckpt), **kw)
    return set_dir


def is_set(path) -> bool:
    return (Path(path) / SET_FILE).is_file()


def _obs_size(config: TrainConfig) -> int:
    from .augment import augmenter_spec, observation_size

    return observation_size(config.env_observation_size, augmenter_spec(config))


def load_set(path) -> list[tuple[Path, str]]:
    """``[(run_folder, run_name), ...]`` of a set folder, checked (see the module docstring)."""
    path = Path(path)
    try:
        meta = json.loads((path / SET_FILE).read_text())
        runs = list(meta["runs"])
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise ValueError(f"policy set {path}: unreadable {SET_FILE} ({type(e).__name__}: {e})") from None
    if not runs:
        raise ValueError(f"policy set {path}: {SET_FILE} lists no runs")
    sizes = {}
    for run in runs:
        if not isinstance(run, str) or "/" in run or run in ("", ".", ".."):
            raise ValueError(f"policy set {path}: bad run folder name {run!r} in {SET_FILE}")
        sizes[run] = _obs_size(load_config(path / run / "config.json"))
    if len(set(sizes.values())) > 1:
        detail = ", ".join(f"{r}: {n}" for r, n in sizes.items())
        raise ValueError(f"policy set {path}: its runs have different observation spaces ({detail})")
    return [(path / run, run) for run in runs]


def set_observation_size(path) -> int:
    """The (common) observation size of the runs of a set."""
    (run, _), *_ = load_set(path)
    return _obs_size(load_config(run / "config.json"))


def refresh_set_config(set_dir, run: str) -> bool:
    """Keep ``set.json`` true after run ``run`` of the set ``set_dir`` was resumed with a changed config
    (``quad-gym train --resume SET/RUN --timesteps N --set FIELD=VALUE``): a field on which the set's trained runs
    now agree becomes the set's; one on which they differ is listed in ``set.json``'s ``"run_config_differs"``
    (``{field: {run: value}}``) with the set's own value left as it was. Returns False (and writes nothing) when
    ``set_dir`` is not a set listing ``run``."""
    set_dir = Path(set_dir)
    try:
        meta = json.loads((set_dir / SET_FILE).read_text())
        if run not in meta["runs"]:
            return False
    except (OSError, ValueError, KeyError, TypeError):
        return False
    configs = {r: json.loads((set_dir / r / "config.json").read_text()) for r in meta["runs"]
               if (set_dir / r / "config.json").is_file()}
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
    (set_dir / SET_FILE).write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n")
    return True
