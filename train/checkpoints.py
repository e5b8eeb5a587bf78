"""Saving a run while it trains: its policy files and the checkpoint ``--resume`` continues from.

Every file is written through a temporary file and a rename (an interrupt never leaves half a file);
nothing is a pickle (:mod:`train.safe_state`), except a legacy ``last.zip`` read with ``--trust-pickle``.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

from quad_gym import safe_io

from .config import TrainConfig
from .model import _algo_class
from .inference.policy import warn_pickle
from .inference.policy_format import algo_name, restore_obs_norm, save_policy_files
from .run_folder import CHECKPOINT_BUFFER, CHECKPOINT_POLICY, CHECKPOINT_STATE, LEGACY_CHECKPOINT, NORM_FILE
from . import safe_state  # called through the module: a test can fail its writes

__all__ = ["save_policy", "training_state", "save_checkpoint", "restore_checkpoint"]


# ---------------------------------------------------------------------------------------
# saving
# ---------------------------------------------------------------------------------------
def _atomic(save_fn, path: Path) -> None:
    """Write through a temporary file and rename, so an interrupt never leaves half a file."""
    tmp = path.with_name(path.name + ".tmp" + path.suffix)
    save_fn(str(tmp))
    os.replace(tmp, path)


def save_policy(model, env, folder: Path, prefix: str = "") -> None:
    """``<prefix>policy.safetensors``, ``<prefix>policy.json`` and ``<prefix>obs_norm.json`` in
    ``folder`` (:func:`train.inference.policy.save_policy_files`: weights and JSON, no pickle)."""
    save_policy_files(model, env, folder, prefix=prefix)


_BUFFER_ARRAYS = ("observations", "next_observations", "actions", "rewards", "dones", "timeouts")


def training_state(model) -> dict:
    """What continues a run besides the policy weights: optimizer states, SAC's entropy
    coefficient, the counters (everything SB3 would pickle that matters for learning)."""
    from stable_baselines3.common.save_util import recursive_getattr  # SB3 (the rl extra) only when training


    names, tensors = model._get_torch_save_params()
    return {"algo": algo_name(model), "num_timesteps": int(model.num_timesteps),
            "n_updates": int(getattr(model, "_n_updates", 0)), "episode_num": int(getattr(model, "_episode_num", 0)),
            "state_dicts": {n: recursive_getattr(model, n).state_dict() for n in names if n != "policy"},
            "tensors": {n: recursive_getattr(model, n) for n in tensors}}


def save_checkpoint(model, env, run_dir: Path) -> None:
    """``checkpoints/``: the policy, normalisation, training state (and replay buffer) of one
    moment, written into a temporary folder and renamed into place (``safe_io.atomic_folder``):
    a failed write (a full disk) leaves the previous checkpoint whole, never half of a new one."""
    with safe_io.atomic_folder(run_dir / "checkpoints", "checkpoint") as ck:
        save_policy_files(model, env, ck, prefix="last_", full_norm=True)
        safe_state.save_state(ck / CHECKPOINT_STATE, training_state(model))
        rb = getattr(model, "replay_buffer", None)
        if rb is not None:
            arrays = {k: getattr(rb, k) for k in _BUFFER_ARRAYS if getattr(rb, k, None) is not None}
            safe_state.save_state(ck / CHECKPOINT_BUFFER, {"pos": int(rb.pos), "full": bool(rb.full), "arrays": arrays})
        safe_io.write_json(ck / "last.json", {"num_timesteps": int(model.num_timesteps), "time": time.time()},
                           "checkpoint")


def check_checkpoint(ck: Path) -> None:
    """A checkpoint is whole or refused, naming the first missing file (before any model is built)."""
    if (ck / CHECKPOINT_POLICY).exists():
        for name in ("last_policy.json", "last_obs_norm.json", CHECKPOINT_STATE, "last.json"):
            if not (ck / name).is_file():
                raise FileNotFoundError(f"--resume: checkpoint {ck} is incomplete: {name} is missing (it was "
                                        "written by an older version that could leave half a checkpoint)")


def restore_checkpoint(model, env, ck: Path) -> None:
    """Load ``checkpoints/last_*`` (written by :func:`save_checkpoint`) into a fresh ``model``
    and its ``VecNormalize`` ``env``: weights, observation/reward statistics, optimizer states,
    counters, replay buffer. Reads safetensors and JSON only."""
    import torch as th  # torch (the rl extra) only when training
    from safetensors.numpy import load  # safetensors (the rl extra)
    from stable_baselines3.common.save_util import recursive_getattr  # SB3 (the rl extra) only when training

    weights = load(safe_io.read_bytes(ck / CHECKPOINT_POLICY, "checkpoint weights", safe_io.WEIGHTS_MAX_BYTES))
    model.policy.load_state_dict({k: th.from_numpy(np.array(v)) for k, v in weights.items()}, strict=True)
    restore_obs_norm(env, safe_io.read_json(ck / f"last_{NORM_FILE}", "checkpoint normalisation file"))
    st = safe_state.load_state(ck / CHECKPOINT_STATE, as_torch=True)
    if st["algo"] != algo_name(model):
        raise ValueError(f"--resume: checkpoint {ck} is of algorithm {st['algo']!r}, the config says "
                         f"{algo_name(model)!r}")
    for name, sd in st["state_dicts"].items():
        recursive_getattr(model, name).load_state_dict(sd)
    with th.no_grad():
        for name, t in st["tensors"].items():
            recursive_getattr(model, name).copy_(t)
    model.num_timesteps = int(st["num_timesteps"])
    model._n_updates = int(st["n_updates"])
    model._episode_num = int(st["episode_num"])
    rb = getattr(model, "replay_buffer", None)
    if rb is not None and (ck / CHECKPOINT_BUFFER).exists():
        buf = safe_state.load_state(ck / CHECKPOINT_BUFFER)
        for k, a in buf["arrays"].items():
            if getattr(rb, k).shape != a.shape:
                raise ValueError(f"--resume: replay buffer {k} in {ck} has shape {a.shape}, expected {getattr(rb, k).shape}")
            getattr(rb, k)[...] = a
        rb.pos, rb.full = int(buf["pos"]), bool(buf["full"])


def _load_legacy_checkpoint(config: TrainConfig, env, ck: Path, tb):
    """``--trust-pickle``: continue from an SB3 ``last.zip`` + ``last_vecnormalize.pkl`` (pickles)."""
    from stable_baselines3.common.vec_env import VecNormalize  # SB3 (the rl extra) only when training


    warn_pickle(ck / LEGACY_CHECKPOINT)
    env = VecNormalize.load(str(ck / "last_vecnormalize.pkl"), env.venv)
    model = _algo_class(config.algo).load(str(ck / LEGACY_CHECKPOINT), env=env, device="cpu", tensorboard_log=tb)
    if (ck / "last_replay_buffer.pkl").exists() and hasattr(model, "replay_buffer"):
        model.load_replay_buffer(str(ck / "last_replay_buffer.pkl"))
    return model, env
