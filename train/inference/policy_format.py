"""A trained stable-baselines3 policy as plain data, and back: the files a policy folder holds.

``<prefix>policy.safetensors`` (the policy's ``state_dict``), ``<prefix>policy.json`` (the
architecture: spaces, network layout, constructor arguments, resolved from a fixed table of
classes only) and ``<prefix>obs_norm.json`` (the frozen observation normalisation). Writing them
needs the SB3 model (torch); reading them back is :mod:`train.inference.policy`.
"""

from __future__ import annotations

import sys
from pathlib import Path
import importlib

import numpy as np
from gymnasium.spaces import Box

from quad_gym import safe_io

from ..run_folder import ARCH_FILE, NORM_FILE, WEIGHTS_FILE

__all__ = ["save_policy_files", "policy_arch", "obs_norm_state", "restore_obs_norm", "actor_layout", "algo_name", "FORMAT"]

FORMAT = "quad_gym.policy/1"


def _prefixed(folder: Path, prefix: str) -> tuple[Path, Path, Path]:
    return folder / f"{prefix}{WEIGHTS_FILE}", folder / f"{prefix}{ARCH_FILE}", folder / f"{prefix}{NORM_FILE}"


_ACTIVATIONS = ("Identity", "Tanh", "ReLU", "ELU", "LeakyReLU", "Sigmoid", "SiLU")
# Classes a policy.json may name (constructor arguments), resolved from this table only.
_CLASSES = {
    **{f"torch.nn.{a}": ("torch.nn", a) for a in _ACTIVATIONS},
    "torch.optim.Adam": ("torch.optim", "Adam"),
    "stable_baselines3.common.torch_layers.FlattenExtractor": ("stable_baselines3.common.torch_layers",
                                                              "FlattenExtractor"),
}
_POLICY_CLASSES = {
    "ActorCriticPolicy": ("stable_baselines3.common.policies", "ActorCriticPolicy"),
    "SACPolicy": ("stable_baselines3.sac.policies", "SACPolicy"),
    "TD3Policy": ("stable_baselines3.td3.policies", "TD3Policy"),
}


def _class_name(cls) -> str:
    for name, (module, attr) in _CLASSES.items():
        mod = sys.modules.get(module)
        if mod is not None and getattr(mod, attr, None) is cls:
            return name
    raise ValueError(f"policy constructor argument of class {cls!r} cannot be stored safely")


def _kwargs_to_json(v):
    if isinstance(v, type):
        return {"__class__": _class_name(v)}
    if isinstance(v, dict):
        return {k: _kwargs_to_json(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_kwargs_to_json(x) for x in v]
    if v is None or isinstance(v, (bool, int, float, str)):
        return v
    raise ValueError(f"policy constructor argument {v!r} cannot be stored safely")


def _kwargs_from_json(v):
    if isinstance(v, dict):
        if set(v) == {"__class__"}:
            if v["__class__"] not in _CLASSES:
                raise ValueError(f"policy.json names class {v['__class__']!r}, not one of {sorted(_CLASSES)}")
            module, attr = _CLASSES[v["__class__"]]
            return getattr(importlib.import_module(module), attr)
        return {k: _kwargs_from_json(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_kwargs_from_json(x) for x in v]
    return v


def _box(space) -> dict:
    return {"shape": list(space.shape), "dtype": str(space.dtype),
            "low": [float(x) for x in np.asarray(space.low).ravel()],
            "high": [float(x) for x in np.asarray(space.high).ravel()]}


def _box_from(d):
    shape = tuple(int(s) for s in d["shape"])
    return Box(np.asarray(d["low"], dtype=d["dtype"]).reshape(shape), np.asarray(d["high"], dtype=d["dtype"]).reshape(shape),
               dtype=d["dtype"])


def _layers(named_modules) -> list | None:
    """``[[weight_key, bias_key | None, activation], ...]`` of Linear/activation modules, or None if unsupported."""
    layers = []
    for name, m in named_modules:
        kind = type(m).__name__
        if kind == "Linear":
            layers.append([f"{name}.weight", f"{name}.bias" if m.bias is not None else None, "Identity"])
        elif kind in _ACTIVATIONS and kind != "Identity":
            if not layers or layers[-1][2] != "Identity":
                return None
            if kind == "LeakyReLU" and float(m.negative_slope) != 0.01:
                return None
            layers[-1][2] = kind
        elif kind in ("Identity", "Flatten"):
            continue
        else:
            return None
    return layers


def actor_layout(policy) -> dict | None:
    """The deterministic actor of an SB3 MLP policy (PPO/A2C Gaussian or unsquashed gSDE mean,
    SAC tanh(mean), TD3 mu) as ``{"layers": [[weight_key, bias_key, activation], ...]}``
    naming ``state_dict`` entries; None when it is not a plain MLP."""
    def seq(prefix, container):
        return [(f"{prefix}.{i}", m) for i, m in enumerate(container)]

    try:
        if type(policy.features_extractor).__name__ != "FlattenExtractor":
            return None
        if hasattr(policy, "mlp_extractor") and hasattr(policy, "action_net"):  # PPO / A2C
            from stable_baselines3.common.distributions import (  # SB3 (the rl extra): only for an SB3 policy
                DiagGaussianDistribution, StateDependentNoiseDistribution)

            # Gaussian (or gSDE without squashing): the deterministic action is the mean, action_net(latent).
            gaussian = isinstance(policy.action_dist, DiagGaussianDistribution) or (
                isinstance(policy.action_dist, StateDependentNoiseDistribution)
                and getattr(policy.action_dist, "bijector", None) is None)
            if not gaussian or getattr(policy, "squash_output", False):
                return None
            layers = _layers(seq("mlp_extractor.policy_net", policy.mlp_extractor.policy_net))
            head = _layers([("action_net", policy.action_net)])
            squash = False
        elif hasattr(policy, "actor") and hasattr(policy.actor, "latent_pi"):  # SAC: tanh(mean)
            if getattr(policy.actor, "use_sde", False):
                return None
            layers = _layers(seq("actor.latent_pi", policy.actor.latent_pi))
            head = _layers([("actor.mu", policy.actor.mu)])
            squash = True
        elif hasattr(policy, "actor") and hasattr(policy.actor, "mu"):  # TD3: mu ends with Tanh
            layers = _layers(seq("actor.mu", policy.actor.mu))
            head = []
            squash = False
        else:
            return None
    except Exception:  # noqa: BLE001 - anything unexpected: no exact actor (torch forward instead)
        return None
    if layers is None or head is None or not layers + head:
        return None
    layers = layers + head
    if squash:
        if layers[-1][2] != "Identity":
            return None
        layers[-1][2] = "Tanh"
    return {"layers": layers}


def algo_name(model) -> str:
    """``"ppo"``, ``"sac"`` or ``"td3"`` for an SB3 model (``train.smooth_ppo.SmoothPPO`` is PPO)."""
    from stable_baselines3 import PPO, SAC, TD3  # SB3 (the rl extra): only when this path runs

    return next(name for name, cls in (("ppo", PPO), ("sac", SAC), ("td3", TD3)) if isinstance(model, cls))


def policy_arch(model) -> dict:
    """``policy.json`` contents for an SB3 algorithm ``model``."""
    algo = algo_name(model)
    policy = model.policy
    if type(policy).__name__ not in _POLICY_CLASSES:
        raise ValueError(f"policy class {type(policy).__name__} cannot be stored (allowed: {sorted(_POLICY_CLASSES)})")
    kwargs = {k: v for k, v in policy._get_constructor_parameters().items()
              if k not in ("observation_space", "action_space", "lr_schedule")}
    return {"format": FORMAT, "algo": algo, "policy_class": type(policy).__name__,
            "observation_space": _box(policy.observation_space), "action_space": _box(policy.action_space),
            "policy_kwargs": _kwargs_to_json(kwargs), "actor": actor_layout(policy)}


def obs_norm_state(vecnormalize, full: bool = False) -> dict:
    """``obs_norm.json`` contents of an SB3 ``VecNormalize`` (``full``: also the reward
    statistics and running returns, for resuming training)."""
    v = vecnormalize
    d = {"format": FORMAT, "norm_obs": bool(v.norm_obs), "clip_obs": float(v.clip_obs), "epsilon": float(v.epsilon),
         "mean": [float(x) for x in np.asarray(v.obs_rms.mean, dtype=np.float64).ravel()],
         "var": [float(x) for x in np.asarray(v.obs_rms.var, dtype=np.float64).ravel()],
         "count": float(v.obs_rms.count)}
    if full:
        d.update(norm_reward=bool(v.norm_reward), clip_reward=float(v.clip_reward), gamma=float(v.gamma),
                 ret_mean=float(np.asarray(v.ret_rms.mean)), ret_var=float(np.asarray(v.ret_rms.var)),
                 ret_count=float(v.ret_rms.count), returns=[float(x) for x in np.asarray(v.returns).ravel()])
    return d


def restore_obs_norm(vecnormalize, d: dict) -> None:
    """Put the statistics of :func:`obs_norm_state` (``full=True``) back into a ``VecNormalize``."""
    v = vecnormalize
    v.obs_rms.mean = np.asarray(d["mean"], dtype=np.float64).reshape(v.obs_rms.mean.shape)
    v.obs_rms.var = np.asarray(d["var"], dtype=np.float64).reshape(v.obs_rms.var.shape)
    v.obs_rms.count = float(d["count"])
    if "ret_mean" in d:
        v.ret_rms.mean = np.float64(d["ret_mean"])
        v.ret_rms.var = np.float64(d["ret_var"])
        v.ret_rms.count = float(d["ret_count"])
        v.returns = np.asarray(d["returns"], dtype=np.float64).reshape(v.returns.shape)


def _write_json(path: Path, d: dict) -> None:
    safe_io.write_json(path, d, "policy file", indent=1, allow_nan=False)


def _write_weights(path: Path, tensors: dict) -> None:
    """A safetensors file written atomically, never through a symbolic link (quad_gym.safe_io)."""
    from safetensors.numpy import save  # safetensors (the rl / bench extra): only when reading or writing weights

    safe_io.write_bytes(path, save(tensors, metadata={"format": FORMAT}), "policy weights")


def save_policy_files(model, vecnormalize, folder, prefix: str = "", full_norm: bool = False) -> None:
    """``<prefix>policy.safetensors``, ``<prefix>policy.json``, ``<prefix>obs_norm.json`` in ``folder``
    (each written through a temporary file and a rename)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    weights, arch, norm = _prefixed(folder, prefix)
    _write_weights(weights, {k: np.array(t.detach().cpu().numpy(), order="C") for k, t in model.policy.state_dict().items()})
    _write_json(arch, policy_arch(model))
    if vecnormalize is not None:
        _write_json(norm, obs_norm_state(vecnormalize, full=full_norm))
    else:
        _write_json(norm, {"format": FORMAT, "norm_obs": False})
