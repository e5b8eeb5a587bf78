"""Reading a policy set: N independently seeded training runs of one config, the unit a learned entrant is.

    quad-gym train --preset hover-fast --seeds 5           # runs/<set>/seed<k>/ (5 runs) + set.json
    quad-gym bench --policy runs/<set>                      # every run on the same episodes, aggregated

A set folder holds ``set.json`` (``{"name", "config", "seeds", "runs"}``: the shared config
and the run folder of each seed) and one ordinary run folder per seed (``seed<s>/``, written
by :func:`train.train.train`; :mod:`train.train_set` trains them). Run ``k`` trains with seed ``seed + k * stride``, ``stride`` =
``total_timesteps + num_envs`` rounded up to a multiple of 10^6, so the runs' training
episodes (env ``i`` of a run is seeded ``run_seed + i``, resumed ``run_seed + t + i``) never
overlap; validation and test seeds are shared by all runs (``train.config``).

:func:`load_set` checks that ``runs`` is a list of at most 1,000 distinct plain folder
names, each a real folder inside the set (no symbolic link, none of its policy files one), and
that all runs have the same observation and action spaces, action mode, reference controller
and observation features, else a one-line ``ValueError`` naming the set and the differing runs.
"""

from __future__ import annotations

import os
from pathlib import Path

from quad_gym import safe_io

from ..config import _SAFE_NAME_RULE, TrainConfig, _is_safe_name, load_config
from ..run_folder import ARCH_FILE, CONFIG_FILE, NORM_FILE, SET_FILE, WEIGHTS_FILE
from .augment import augmenter_spec, observation_size
from .loader_checks import MAX_SET_RUNS, check_set_interfaces, run_interface

__all__ = ["SET_FILE", "is_set", "load_set", "set_observation_size"]


def is_set(path) -> bool:
    return (Path(path) / SET_FILE).is_file()


def _obs_size(config: TrainConfig) -> int:
    return observation_size(config.env_observation_size, augmenter_spec(config))


def _set_runs(path: Path) -> list:
    """The ``runs`` of ``set.json``: a list of at most ``MAX_SET_RUNS`` distinct plain names."""
    try:
        meta = safe_io.read_json(path / SET_FILE, "policy set file")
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
    folder = path / run
    real = path.resolve()
    for f in [folder] + [folder / n for n in (CONFIG_FILE, WEIGHTS_FILE, ARCH_FILE, NORM_FILE)]:
        if os.path.islink(f) or (f.exists() and real not in f.resolve().parents):
            raise ValueError(f"policy set {path}: run {run!r}: {f} is a symbolic link or lies outside the set "
                             "folder (a set's runs are real folders inside it)")
    if not folder.is_dir():
        raise FileNotFoundError(f"policy set {path}: run folder not found: {folder}")
    return folder


def load_set(path, allow_imports=()) -> list[tuple[Path, str]]:
    """``[(run_folder, run_name), ...]`` of a set folder, checked (see the module docstring);
    ``allow_imports``: as in :func:`quad_gym.train.config.load_config`."""
    path = Path(path)
    interfaces = {}
    for run in _set_runs(path):
        folder = _check_inside(path, run)
        arch_file = folder / ARCH_FILE
        arch = safe_io.read_json(arch_file, "policy architecture file") if arch_file.exists() else None
        interfaces[run] = run_interface(load_config(folder / CONFIG_FILE, allow_imports),
                                        arch if isinstance(arch, dict) else None)
    check_set_interfaces(path, interfaces)
    return [(path / run, run) for run in interfaces]


def set_observation_size(path) -> int:
    """The (common) observation size of the runs of a set."""
    (run, _), *_ = load_set(path)
    return _obs_size(load_config(run / CONFIG_FILE))
