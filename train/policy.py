"""Load a trained policy (model + observation normalisation + config) for flying, not training.

``load_policy(path)`` takes a policy folder (``train/policies/<name>/`` or a run folder
written by :func:`train.train.train`) holding ``model.zip``, ``vecnormalize.pkl`` and
``config.json``, or the path of a model ``.zip`` (then ``<stem>_vecnormalize.pkl``,
``best_vecnormalize.pkl`` for ``best_model.zip``, or ``vecnormalize.pkl`` beside it, and ``config.json`` beside it or one folder up, as in a run's
``checkpoints/``). Nothing is downloaded and no env or training state is built.

The returned :class:`LearnedPolicy` normalises raw env observations with the saved
running statistics (frozen) and returns deterministic actions::

    pol = load_policy("train/policies/ppo_tracking")
    env = pol.make_env(num_envs=8)               # the env it was trained on (overridable)
    obs, _ = env.reset(seed=0)
    actions = pol.act(obs)                       # (8, 4) float32 in [-1, 1]
    act = pol.actor()                            # the same, or with the error-integral observation
                                                 # appended (stateful: one per batch of episodes)
    action, _ = pol.predict(obs[0])              # SB3-style: (4,), state None

``vecnormalize.pkl`` is a pickle (stable-baselines3's format): load only files you trust.
"""

from __future__ import annotations

import json
import pickle
import zipfile
from pathlib import Path

import numpy as np

from .config import TrainConfig

__all__ = ["LearnedPolicy", "load_policy", "policy_files"]

MODEL_FILE = "model.zip"
VECNORM_FILE = "vecnormalize.pkl"
CONFIG_FILE = "config.json"


def _algo_class(algo: str):
    from stable_baselines3 import PPO, SAC, TD3

    return {"ppo": PPO, "sac": SAC, "td3": TD3}[algo]


def policy_files(path) -> tuple[Path, Path, Path]:
    """``(model.zip, vecnormalize.pkl, config.json)`` for a policy folder or model path."""
    path = Path(path)
    if path.is_dir():
        model, vecnorm, config = path / MODEL_FILE, path / VECNORM_FILE, path / CONFIG_FILE
    else:
        model = path if path.suffix == ".zip" else path.with_suffix(".zip")
        # last.zip -> last_vecnormalize.pkl; best_model.zip -> best_vecnormalize.pkl; else vecnormalize.pkl
        stem = model.stem
        candidates = [model.with_name(f"{stem}_{VECNORM_FILE}")]
        if stem.endswith("model"):
            candidates.append(model.with_name(stem[: -len("model")] + VECNORM_FILE))
        vecnorm = next((c for c in candidates if c.exists()), model.with_name(VECNORM_FILE))
        config = model.with_name(CONFIG_FILE)
        if not config.exists() and (model.parent.parent / CONFIG_FILE).exists():
            config = model.parent.parent / CONFIG_FILE
    for f, what in ((model, "model"), (config, "training config")):
        if not f.exists():
            raise FileNotFoundError(f"load_policy: {what} file not found: {f}")
    return model, vecnorm, config


class LearnedPolicy:
    """A trained SB3 model with its frozen observation normalisation and training config."""

    def __init__(self, model, normalizer, config: TrainConfig, path: Path):
        self.model = model
        self.normalizer = normalizer  # a VecNormalize without venv, or None (no normalisation)
        self.config = config
        self.path = Path(path)
        self.observation_size = int(model.observation_space.shape[0])

    @property
    def residual(self) -> bool:
        return self.config.residual

    def normalize(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs, dtype=np.float32)
        if self.normalizer is None or not self.normalizer.norm_obs:
            return obs
        return self.normalizer.normalize_obs(obs).astype(np.float32)

    def act(self, obs) -> np.ndarray:
        """Deterministic actions for raw observations ``(N, d)`` (or one ``(d,)``), float32."""
        obs = np.asarray(obs, dtype=np.float32)
        if obs.shape[-1] != self.observation_size or obs.ndim not in (1, 2):
            raise ValueError(
                f"observations must have shape (N, {self.observation_size}) or ({self.observation_size},), "
                f"got {obs.shape} (a residual policy needs action_mode='residual' observations)"
            )
        actions, _ = self.model.policy.predict(self.normalize(obs), deterministic=True)
        return np.asarray(actions, dtype=np.float32)

    def actor(self):
        """A fresh ``act(env_obs)`` for flying one batch of episodes from their reset: ``act``
        itself, or, for a policy with the error-integral observation (``train.obs_integral``),
        an actor that appends it (stateful: one actor per batch of episodes)."""
        from .obs_integral import augmenter_spec, wrap_actor

        return wrap_actor(self.act, augmenter_spec(self.config))

    def predict(self, obs, state=None, episode_start=None, deterministic: bool = True):
        """SB3-compatible ``predict``: ``(actions, None)``; always deterministic."""
        return self.act(obs), None

    __call__ = act

    def env_kwargs(self, **overrides) -> dict:
        """``QuadAGDI-v0`` kwargs of the (first) training task, with ``overrides`` applied."""
        kw = self.config.env_kwargs_list()[0]
        kw.update(overrides)
        return kw

    def make_env(self, num_envs: int = 1, **overrides):
        """A ``QuadAGDIVectorEnv`` like the training env (``overrides``: any env kwargs)."""
        from quad_gym.envs.vector_env import QuadAGDIVectorEnv

        return QuadAGDIVectorEnv(num_envs=num_envs, **self.env_kwargs(**overrides))

    def __repr__(self) -> str:
        c = self.config
        return (f"LearnedPolicy({self.path}, algo={c.algo}, task={c.task!r}, "
                f"{'residual on ' + c.reference_controller if c.residual else c.action_mode})")


def load_policy(path, torch_threads: int | None = None) -> LearnedPolicy:
    """Load a policy folder or model zip (see the module docstring).

    Missing files raise ``FileNotFoundError`` and unreadable ones ``ValueError``, both naming
    the file. ``torch_threads`` (e.g. 1) calls ``torch.set_num_threads`` (process-wide).
    """
    model_path, vecnorm_path, config_path = policy_files(path)
    from .config import load_config

    config = load_config(config_path)
    if torch_threads is not None:
        import torch

        torch.set_num_threads(int(torch_threads))
    try:
        with zipfile.ZipFile(model_path) as z:
            bad = z.testzip()
        if bad is not None:
            raise ValueError(f"corrupt member {bad}")
        model = _algo_class(config.algo).load(str(model_path), device="cpu")
    except Exception as e:  # noqa: BLE001 - any failure to read the file is reported with its name
        raise ValueError(f"load_policy: could not load model file {model_path} ({type(e).__name__}: {e})") from None
    normalizer = None
    if config.norm_obs:
        if not vecnorm_path.exists():
            raise FileNotFoundError(f"load_policy: observation normalisation file not found: {vecnorm_path}")
        try:
            with open(vecnorm_path, "rb") as f:
                normalizer = pickle.load(f)
            normalizer.obs_rms  # noqa: B018 - must be a VecNormalize
            normalizer.training = False
        except Exception as e:  # noqa: BLE001
            raise ValueError(f"load_policy: could not load normalisation file {vecnorm_path} "
                             f"({type(e).__name__}: {e})") from None
    from quad_gym.envs import kernel as K

    from .obs_integral import augmenter_spec, observation_size

    expected = observation_size(K.RESIDUAL_OBS_SIZE if config.residual else K.OBS_SIZE, augmenter_spec(config))
    if model.observation_space.shape != (expected,):
        raise ValueError(f"load_policy: {model_path} expects observations of shape {model.observation_space.shape}, "
                         f"but its config {config_path} describes a {expected}-observation env")
    return LearnedPolicy(model, normalizer, config, Path(path))


def read_metrics(path) -> dict | None:
    """The ``metrics.json`` of a shipped policy folder, or None."""
    f = Path(path) / "metrics.json"
    return json.loads(f.read_text()) if f.exists() else None
