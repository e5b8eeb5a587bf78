"""Policy sets: N independently seeded training runs of one config, the unit a learned entrant is.

    quad-gym train --preset hover-fast --seeds 5           # runs/<set>/seed<k>/ (5 runs) + set.json
    quad-gym bench --policy runs/<set>                      # every run on the same episodes, aggregated

A set folder holds ``set.json`` (``{"name", "config", "seeds", "runs"}``: the shared config
and the run folder of each seed) and one ordinary run folder per seed (``seed<s>/``, written
by :func:`train.train.train`). Run ``k`` trains with seed ``seed + k * stride``, ``stride`` =
``total_timesteps + num_envs`` rounded up to a multiple of 10^6, so the runs' training
episodes (env ``i`` of a run is seeded ``run_seed + i``, resumed ``run_seed + t + i``) never
overlap; validation and test seeds are shared by all runs (``train.config``).

:func:`load_set` checks that ``runs`` is a list of at most 1,000 distinct plain folder
names, each a real folder inside the set (no symbolic link, none of its policy files one), and
that all runs have the same observation and action spaces, action mode, reference controller
and observation features, else a one-line ``ValueError`` naming the set and the differing runs.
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
    _write_set_file(set_dir, meta)
    for k, (s, run) in enumerate(zip(seeds, runs)):
        c = config.replace(seed=s, output_dir=str(set_dir), run_name=run)
        if config.init_policy:  # warm start: run k from run k of a source set (train.warm_start)
            from ..warm_start import init_source

            c = c.replace(init_policy=init_source(config.init_policy, k, n))
        info = set_dir / run / "run_info.json"
        if resume and info.exists() and _status(info) in DONE_STATUSES:
            continue  # finished (all steps, or stopped at stop_rmse): nothing to resume
        has_ckpt = _has_checkpoint(set_dir / run)
        kw = {"trust_pickle": True} if trust_pickle else {}
        train_fn(c, resume=resume and has_ckpt, overwrite=overwrite or (resume and not has_ckpt), **kw)
    return set_dir


def _status(info: Path):
    from quad_gym.safe_io import read_json

    d = read_json(info, "run info file")
    return d.get("status") if isinstance(d, dict) else None


def _has_checkpoint(run_dir: Path) -> bool:
    """A checkpoint to resume from (a checkpoint swap cut short is finished first: quad_gym.safe_io)."""
    from quad_gym.safe_io import recover_folder

    return (recover_folder(run_dir / "checkpoints") / "last.json").exists()


def is_set(path) -> bool:
    return (Path(path) / SET_FILE).is_file()


def _obs_size(config: TrainConfig) -> int:
    from .augment import augmenter_spec, observation_size

    return observation_size(config.env_observation_size, augmenter_spec(config))


def _write_set_file(set_dir: Path, meta: dict) -> None:
    from quad_gym.safe_io import write_json

    write_json(set_dir / SET_FILE, meta, "policy set file", indent=2, sort_keys=True)


def _set_runs(path: Path) -> list:
    """The ``runs`` of ``set.json``: a list of at most ``MAX_SET_RUNS`` distinct plain names."""
    from quad_gym.safe_io import read_json
    from quad_gym.train.loader_checks import MAX_SET_RUNS

    from .config import _SAFE_NAME_RULE, _is_safe_name

    try:
        meta = read_json(path / SET_FILE, "policy set file")
    except (OSError, ValueError) as e:
        raise ValueError(f"policy set {path}: unreadable {SET_FILE} ({e})") from None
    runs = meta.get("runs") if isinstance(meta, dict) else None
    if not isinstance(runs, list):
        got = type(runs).__name__ if isinstance(meta, dict) and "runs" in meta else "no 'runs' key"
        raise ValueError(f"policy set {path}: unreadable {SET_FILE} ('runs' must be a list of run folder names, "
                         f"got {got})")
    if not runs:
        raise ValueError(f"policy set {path}: {SET_FILE} lists no runs")
    if len(runs) > MAX_SET_RUNS:
        raise ValueError(f"policy set {path}: {SET_FILE} lists {len(runs)} runs; at most {MAX_SET_RUNS} are allowed")
    for run in runs:
        if not _is_safe_name(run):
            raise ValueError(f"policy set {path}: bad run folder name {run!r} in {SET_FILE} ({_SAFE_NAME_RULE})")
    dup = sorted({r for r in runs if runs.count(r) > 1})
    if dup:
        raise ValueError(f"policy set {path}: {SET_FILE} lists run {dup[0]!r} more than once")
    return runs


def _check_inside(path: Path, run: str) -> Path:
    """The run folder, refused when it or one of its policy files is a symbolic link or leads
    out of the set folder."""
    import os

    folder = path / run
    real = path.resolve()
    for f in [folder] + [folder / n for n in ("config.json", "policy.safetensors", "policy.json", "obs_norm.json")]:
        if os.path.islink(f) or (f.exists() and real not in f.resolve().parents):
            raise ValueError(f"policy set {path}: run {run!r}: {f} is a symbolic link or lies outside the set "
                             "folder (a set's runs are real folders inside it)")
    if not folder.is_dir():
        raise FileNotFoundError(f"policy set {path}: run folder not found: {folder}")
    return folder


def load_set(path, allow_imports=()) -> list[tuple[Path, str]]:
    """``[(run_folder, run_name), ...]`` of a set folder, checked (see the module docstring);
    ``allow_imports``: as in :func:`train.config.load_config`."""
    from quad_gym.safe_io import read_json
    from quad_gym.train.loader_checks import check_set_interfaces, run_interface

    path = Path(path)
    interfaces = {}
    for run in _set_runs(path):
        folder = _check_inside(path, run)
        arch_file = folder / "policy.json"
        arch = read_json(arch_file, "policy architecture file") if arch_file.exists() else None
        interfaces[run] = run_interface(load_config(folder / "config.json", allow_imports),
                                        arch if isinstance(arch, dict) else None)
    check_set_interfaces(path, interfaces)
    return [(path / run, run) for run in interfaces]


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
    from quad_gym.safe_io import read_json

    set_dir = Path(set_dir)
    try:
        meta = read_json(set_dir / SET_FILE, "policy set file")
        if run not in meta["runs"]:
            return False
    except (OSError, ValueError, KeyError, TypeError):
        return False
    configs = {r: read_json(set_dir / r / "config.json", "training config") for r in meta["runs"]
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
    _write_set_file(set_dir, meta)
    return True
