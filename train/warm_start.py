"""Warm start: a fresh training run that begins from a trained policy's weights.

    quad-gym train --config CFG --set init_policy=train/policies/ppo_tracker --seeds 5

``TrainConfig.init_policy`` names a policy folder (a run, or a shipped policy folder; safe
files only, no pickle) or a policy set (run ``k`` of the new set then starts from run ``k`` of
that set, so the runs stay independent lineages). The new run copies the source's actor and
critic weights, its ``log_std`` and its observation statistics; the optimiser, the reward
statistics and the step counter start fresh, as in any new run (``--resume`` is the way to
continue a run exactly).

The source must fly the same env interface: algorithm, action mode, network and env
observation alike. One change is allowed: the new config may add the fine-error observation
(``obs_fine_error``, ``train.inference.augment``), whose entries come last. The first layer of the
actor and of the critic then gets zero weights for them and the observation statistics mean 0,
variance 1, so the new run starts out flying exactly as its source did and learns to use them.
Anything else that differs is a one-line ``ValueError`` naming ``init_policy``.

The new run's ``stages.jsonl`` starts with its source's history (the source's own
``stages.jsonl`` lines, then its ``config.json`` and ``run_info.json`` marked
``"warm_start_from"``), so a run's lineage travels with it (``train.ship`` lists it).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from quad_gym import safe_io

from .inference.augment import augmenter_spec
from .inference.policy import load_policy
from .inference.sets import is_set, load_set
from .run_folder import STAGES_FILE

__all__ = ["init_source", "check_init_policy", "warm_start", "inherited_stages"]

_FIRST_LAYERS = ("mlp_extractor.policy_net.0.weight", "mlp_extractor.value_net.0.weight")


def init_source(init_policy: str, index: int, n_runs: int) -> str:
    """The policy folder run ``index`` of ``n_runs`` starts from: ``init_policy`` itself, or
    for a set its run ``index`` (the set must have at least ``n_runs`` runs)."""
    if not is_set(init_policy):
        return str(init_policy)
    runs = load_set(init_policy)
    if len(runs) < n_runs:
        raise ValueError(f"init_policy: the set {init_policy} has {len(runs)} runs, fewer than the {n_runs} to start")
    return str(runs[index][0])


def _layout(config) -> dict:
    spec = augmenter_spec(config) or {}
    return {"env": config.env_observation_size, "integral": float(spec.get("error_integral") or 0.0),
            "fine": float(spec.get("fine_error") or 0.0)}


def check_init_policy(config):
    """Load ``config.init_policy`` and check that ``config`` can start from it; returns the policy."""
    path = config.init_policy
    if is_set(path):
        raise ValueError(f"init_policy: {path} is a policy set; train a set (--seeds N) to start each run from one "
                         "of its runs, or name one run folder")
    try:
        src = load_policy(path)
    except (OSError, ValueError) as e:
        raise ValueError(f"init_policy: cannot load {path} ({e})") from None
    sc, mine = src.config, config
    for field in ("algo", "action_mode", "residual", "net_arch", "action_filter_order"):
        a, b = getattr(sc, field), getattr(mine, field)
        if (list(a) if isinstance(a, (list, tuple)) else a) != (list(b) if isinstance(b, (list, tuple)) else b):
            raise ValueError(f"init_policy: {path} was trained with {field}={a!r}, this config has {b!r}")
    have, want = _layout(sc), _layout(mine)
    if have["env"] != want["env"] or have["integral"] != want["integral"] or (have["fine"] and have["fine"] != want["fine"]):
        raise ValueError(f"init_policy: {path} observes {have}, this config {want}; only adding obs_fine_error "
                         "(appended last) is allowed")
    return src


def warm_start(model, env, src) -> None:
    """Copy the weights and observation statistics of ``src`` (the policy :func:`check_init_policy`
    returned) into a fresh ``model`` and its ``VecNormalize`` ``env`` (zero-padded for added
    fine-error entries; see the module docstring)."""
    import torch as th  # torch (the rl extra): only when this path runs

    n_new = int(np.prod(model.observation_space.shape))
    n_src = src.observation_size
    own = model.policy.state_dict()
    weights = {}
    for key, target in own.items():
        if key not in src.weights:
            raise ValueError(f"init_policy: {src.path} has no weight {key!r}")
        w = np.asarray(src.weights[key], dtype=np.float32)
        if key in _FIRST_LAYERS and w.shape != tuple(target.shape):
            w = np.concatenate([w, np.zeros((w.shape[0], n_new - n_src), dtype=np.float32)], axis=1)
        if w.shape != tuple(target.shape):
            raise ValueError(f"init_policy: weight {key} of {src.path} has shape {w.shape}, "
                             f"this model's is {tuple(target.shape)}")
        weights[key] = th.from_numpy(w)
    model.policy.load_state_dict(weights, strict=True)
    norm = src.obs_norm
    if getattr(env, "norm_obs", False):
        if not norm.get("norm_obs", False):
            raise ValueError(f"init_policy: {src.path} was trained without observation normalisation "
                             "(norm_obs); this config normalises")
        pad = n_new - n_src
        env.obs_rms.mean = np.concatenate([np.asarray(norm["mean"], dtype=np.float64), np.zeros(pad)])
        env.obs_rms.var = np.concatenate([np.asarray(norm["var"], dtype=np.float64), np.ones(pad)])
        env.obs_rms.count = float(norm.get("count", 1e4))


def inherited_stages(source) -> list[dict]:
    """The ``stages.jsonl`` lines a run warm-started from the policy folder ``source`` begins with."""
    src = Path(source)
    if src.is_file():
        src = src.parent
    stages = safe_io.read_json_lines(src / STAGES_FILE, "stages file") if (src / STAGES_FILE).exists() else []
    info = safe_io.read_json(src / "run_info.json", "run info file") if (src / "run_info.json").exists() else None
    stages.append({"config": safe_io.read_json(src / "config.json", "training config"), "run_info": info,
                   "warm_start_from": str(source), "warm_start_steps": _policy_steps(src, info)})
    return stages


def _policy_steps(src, info) -> int | None:
    """The training step of the policy a folder ships: its selected checkpoint's, or the final one's."""
    kind = (info or {}).get("policy_checkpoint", "final")
    if kind == "selected" and (src / "selection.json").exists():
        return int(safe_io.read_json(src / "selection.json", "selection file")["selected_timesteps"])
    if kind == "final" and info:
        return info.get("num_timesteps")
    return None  # "best": the validation-best policy, step not recorded here
