"""Reading a policy set: N independently seeded training runs of one config, the unit a learned entrant is.

    quad-gym train --preset hover-fast --seeds 5           # runs/<set>/seed<k>/ (5 runs) + set.json
    quad-gym bench --policy runs/<set>                      # every run on the same episodes, aggregated

A set folder holds ``set.json`` (``{"name", "config", "seeds", "runs"}``: the shared config
and the run folder of each seed) and one ordinary run folder per seed (``seed<s>/``, written
by :func:`train.train.train`; :mod:`train.train_set` trains them). Run ``k`` trains with seed ``seed + k * stride``, ``stride`` =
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

from ..config import TrainConfig, load_config
from ..run_folder import CONFIG_FILE, SET_FILE
from .augment import augmenter_spec, observation_size

__all__ = ["SET_FILE", "is_set", "load_set", "set_observation_size"]


def is_set(path) -> bool:
    return (Path(path) / SET_FILE).is_file()


def _obs_size(config: TrainConfig) -> int:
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
        sizes[run] = _obs_size(load_config(path / run / CONFIG_FILE))
    if len(set(sizes.values())) > 1:
        detail = ", ".join(f"{r}: {n}" for r, n in sizes.items())
        raise ValueError(f"policy set {path}: its runs have different observation spaces ({detail})")
    return [(path / run, run) for run in runs]


def set_observation_size(path) -> int:
    """The (common) observation size of the runs of a set."""
    (run, _), *_ = load_set(path)
    return _obs_size(load_config(run / CONFIG_FILE))
