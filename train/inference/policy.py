"""Load a trained policy (weights + observation normalisation + config) for flying, not training.

A policy is stored as plain data, so loading one never runs code from a file:

* ``policy.safetensors``: the SB3 policy's weights (``state_dict``, float32), readable with
  numpy alone (``safetensors.numpy``);
* ``policy.json``: the architecture (algorithm, policy class, constructor arguments, the
  observation and action spaces, and the layers of the deterministic actor);
* ``obs_norm.json``: the frozen observation normalisation (running mean / variance,
  epsilon, clip);
* ``config.json``: the :class:`~train.config.TrainConfig` of the run.

``load_policy(path)`` takes a policy folder (``train/policies/<name>/`` or a run folder
written by :func:`train.train.train`) or the path of a weights file
(``best_policy.safetensors`` -> ``best_policy.json`` + ``best_obs_norm.json``, and
``config.json`` beside it or one folder up, as in a run's ``checkpoints/``)::

    pol = load_policy("train/policies/ppo_tracking")
    env = pol.make_env(num_envs=8)               # the env it was trained on (overridable)
    obs, _ = env.reset(seed=0)
    actions = pol.act(obs)                       # (8, 4) float32 in [-1, 1] (torch forward)
    act = pol.actor()                            # the same, or with the error-integral observation
                                                 # appended (stateful: one per batch of episodes)
    action, _ = pol.predict(obs[0])              # SB3-style: (4,), state None
    spec = pol.actor_spec()                      # float64 arrays of the actor, numpy only

Legacy stable-baselines3 files (``model.zip`` + ``vecnormalize.pkl``) are pickles: loading
one can run any code stored in it. They are refused unless the caller passes
``trust_pickle=True`` (``--trust-pickle`` on the command line), which warns; convert such a
policy once to the safe format with ``python -m quad_gym.train.inference.policy convert SRC [DST] --trust-pickle``.
"""

from __future__ import annotations

import argparse
import os
import sys
import warnings
import zipfile
from pathlib import Path
import importlib
import pickle

import numpy as np

from quad_gym import safe_io
from quad_gym.envs.vector_env import QuadAGDIVectorEnv

from ..config import load_config, TrainConfig
from ..run_folder import ARCH_FILE, CONFIG_FILE, LEGACY_MODEL_FILE, LEGACY_VECNORM_FILE, NORM_FILE, WEIGHTS_FILE
from .loader_checks import check_arch, check_obs_norm, check_weights, safetensors_shapes
from .policy_format import (_ACTIVATIONS, _POLICY_CLASSES, FORMAT, _box_from, _kwargs_from_json, _prefixed, _write_json,
                            _write_weights,
                            obs_norm_state, policy_arch, save_policy_files)
from .augment import augmenter_spec, observation_size, wrap_actor

__all__ = ["LearnedPolicy", "load_policy", "policy_files", "save_policy_files", "obs_norm_state",
           "convert_legacy", "PickleRefusedError", "UnsafeLoadWarning", "TRUST_PICKLE_HELP"]


TRUST_PICKLE_HELP = ("load legacy stable-baselines3 .zip / vecnormalize.pkl files: they are pickles, and "
                     "loading one runs any code stored in it; only for files you trust (the only option that "
                     "runs code from files)")


class PickleRefusedError(ValueError):
    """A legacy (pickle) policy or checkpoint was given without ``trust_pickle=True``."""


class UnsafeLoadWarning(UserWarning):
    """Issued when a pickle is loaded because the caller passed ``trust_pickle=True``."""


def refuse_pickle(path, what: str = "policy") -> PickleRefusedError:
    return PickleRefusedError(
        f"{path} is a legacy stable-baselines3 {what} (a pickle): loading it can run any code stored in the file, "
        f"so it is not loaded by default. If you trust the file, pass --trust-pickle (trust_pickle=True), or "
        f"convert it once: python -m quad_gym.train.inference.policy convert {path} --trust-pickle")


def warn_pickle(path) -> None:
    warnings.warn(f"trust_pickle=True: unpickling {path}; this runs any code stored in the file",
                  UnsafeLoadWarning, stacklevel=4)


# ---------------------------------------------------------------------------------------
# Files
# ---------------------------------------------------------------------------------------
def _config_near(path: Path) -> Path:
    config = path.with_name(CONFIG_FILE)
    if not config.exists() and (path.parent.parent / CONFIG_FILE).exists():
        config = path.parent.parent / CONFIG_FILE
    return config


def _legacy_files(path: Path) -> tuple[Path, Path, Path]:
    if path.is_dir():
        return path / LEGACY_MODEL_FILE, path / LEGACY_VECNORM_FILE, path / CONFIG_FILE
    model = path if path.suffix == ".zip" else path.with_suffix(".zip")
    # last.zip -> last_vecnormalize.pkl; best_model.zip -> best_vecnormalize.pkl; else vecnormalize.pkl
    stem = model.stem
    candidates = [model.with_name(f"{stem}_{LEGACY_VECNORM_FILE}")]
    if stem.endswith("model"):
        candidates.append(model.with_name(stem[: -len("model")] + LEGACY_VECNORM_FILE))
    vecnorm = next((c for c in candidates if c.exists()), model.with_name(LEGACY_VECNORM_FILE))
    return model, vecnorm, _config_near(model)


def is_legacy(path) -> bool:
    """True when ``path`` names a legacy SB3 policy (a ``.zip``, or a folder with only ``model.zip``)."""
    path = Path(path)
    if path.is_dir():
        return not (path / WEIGHTS_FILE).exists() and (path / LEGACY_MODEL_FILE).exists()
    return path.suffix in (".zip", ".pkl")


def policy_files(path) -> tuple[Path, ...]:
    """The files a policy is loaded from: ``(policy.safetensors, policy.json, obs_norm.json,
    config.json)``, or for a legacy policy ``(model.zip, vecnormalize.pkl, config.json)``."""
    path = Path(path)
    if is_legacy(path):
        model, vecnorm, config = _legacy_files(path)
        files, named = (model, vecnorm, config), ((model, "model"), (config, "training config"))
    else:
        if path.is_dir():
            weights, arch, norm = _prefixed(path, "")
            config = path / CONFIG_FILE
        else:
            if path.suffix != ".safetensors":
                raise ValueError(f"load_policy: {path} is neither a policy folder nor a {WEIGHTS_FILE} file")
            prefix = path.name[: -len(WEIGHTS_FILE)] if path.name.endswith(WEIGHTS_FILE) else path.stem + "_"
            weights, (_, arch, norm) = path, _prefixed(path.parent, prefix)
            config = _config_near(path)
        files = (weights, arch, norm, config)
        named = ((weights, "policy weights"), (arch, "policy architecture"), (config, "training config"))
    for f, what in named:
        if not f.exists():
            raise FileNotFoundError(f"load_policy: {what} file not found: {f}")
    return files


# ---------------------------------------------------------------------------------------
# The policy
# ---------------------------------------------------------------------------------------
class _NoOptimizer:
    """What an inference-only SB3 policy gets as its optimizer: nothing (the weights are loaded, never trained)."""

    def __init__(self, params, lr=None, **kwargs):
        del params, lr, kwargs


class LearnedPolicy:
    """A trained policy as data: weights, architecture, frozen observation normalisation, config.

    ``act`` runs the SB3 policy rebuilt from the weights (torch, float32: the numbers the
    policy had in training); :meth:`actor_spec` gives the deterministic actor as float64
    arrays for an exact numpy forward pass (no torch)."""

    def __init__(self, weights: dict, arch: dict, obs_norm: dict, config: TrainConfig, path: Path):
        self.weights = weights
        self.arch = arch
        self.obs_norm = obs_norm
        self.config = config
        self.path = Path(path)
        self.observation_size = int(np.prod(arch["observation_space"]["shape"]))
        self._torch_policy = None
        norm = obs_norm.get("norm_obs", False)
        self.obs_mean = np.asarray(obs_norm["mean"], dtype=np.float64) if norm else None
        self.obs_var = np.asarray(obs_norm["var"], dtype=np.float64) if norm else None

    @property
    def residual(self) -> bool:
        return self.config.residual

    @property
    def torch_policy(self):
        """The SB3 policy module rebuilt from :attr:`arch` with the stored weights (needs torch)."""
        if self._torch_policy is None:
            import torch  # torch (the rl extra): only when this path runs

            module, attr = _POLICY_CLASSES[self.arch["policy_class"]]
            cls = getattr(importlib.import_module(module), attr)
            kwargs = _kwargs_from_json(self.arch["policy_kwargs"])
            kwargs["optimizer_class"] = _NoOptimizer  # inference only: a torch optimizer imports torch._dynamo (~2 s)
            pol = cls(_box_from(self.arch["observation_space"]), _box_from(self.arch["action_space"]),
                      lambda _: 0.0, **kwargs)
            pol.load_state_dict({k: torch.from_numpy(np.array(v)) for k, v in self.weights.items()}, strict=True)
            pol.set_training_mode(False)
            self._torch_policy = pol
        return self._torch_policy

    def normalize(self, obs: np.ndarray) -> np.ndarray:
        """The frozen observation normalisation (stable-baselines3's ``VecNormalize.normalize_obs``)."""
        obs = np.asarray(obs, dtype=np.float32)
        if self.obs_mean is None:
            return obs
        clip = self.obs_norm["clip_obs"]
        return np.clip((obs - self.obs_mean) / np.sqrt(self.obs_var + self.obs_norm["epsilon"]),
                       -clip, clip).astype(np.float32)

    def act(self, obs) -> np.ndarray:
        """Deterministic actions for raw observations ``(N, d)`` (or one ``(d,)``), float32."""
        obs = np.asarray(obs, dtype=np.float32)
        if obs.shape[-1] != self.observation_size or obs.ndim not in (1, 2):
            raise ValueError(
                f"observations must have shape (N, {self.observation_size}) or ({self.observation_size},), "
                f"got {obs.shape} (a residual policy needs action_mode='residual' observations)"
            )
        actions, _ = self.torch_policy.predict(self.normalize(obs), deterministic=True)
        return np.asarray(actions, dtype=np.float32)

    def actor(self):
        """A fresh ``act(env_obs)`` for flying one batch of episodes from their reset: ``act``
        itself, or, for a policy with the error-integral observation (``train.inference.augment``),
        an actor that appends it (stateful: one actor per batch of episodes)."""
        return wrap_actor(self.act, augmenter_spec(self.config))

    def predict(self, obs, state=None, episode_start=None, deterministic: bool = True):
        """SB3-compatible ``predict``: ``(actions, None)``; always deterministic."""
        return self.act(obs), None

    __call__ = act

    def actor_spec(self) -> dict | None:
        """The deterministic actor as float64 arrays (numpy only): ``{"params", "table",
        "obs_mean", "obs_scale", "clip_obs", "obs_size"}``, the input of the bench's exact MLP
        actor (``table`` rows ``(offset, n_in, n_out, activation code)``, each layer's weights
        stored (n_in, n_out) row-major, then its biases); None when the actor is not a plain MLP."""
        layout = self.arch.get("actor")
        if not layout:
            return None
        params, table, off = [], [], 0
        for wkey, bkey, act in layout["layers"]:
            w = np.asarray(self.weights[wkey], dtype=np.float64)  # (out, in)
            b = np.asarray(self.weights[bkey], dtype=np.float64) if bkey else np.zeros(w.shape[0])
            wt = np.ascontiguousarray(w.T)  # (in, out)
            params += [wt.ravel(), b]
            table.append((off, wt.shape[0], wt.shape[1], _ACTIVATIONS.index(act)))
            off += wt.size + b.size
        d = self.observation_size
        if table[0][1] != d or table[-1][2] != 4:
            return None
        if self.obs_mean is not None:
            mean = self.obs_mean.copy()
            scale = np.sqrt(self.obs_var + float(self.obs_norm["epsilon"]))
            clip = float(self.obs_norm["clip_obs"])
        else:
            mean, scale, clip = np.zeros(d), np.ones(d), float("inf")
        return {"params": np.concatenate(params), "table": np.asarray(table, dtype=np.int64), "obs_mean": mean,
                "obs_scale": scale, "clip_obs": clip, "obs_size": d}

    def env_kwargs(self, **overrides) -> dict:
        """``QuadAGDI-v0`` kwargs of the (first) training task, with ``overrides`` applied."""
        kw = self.config.env_kwargs_list()[0]
        kw.update(overrides)
        return kw

    def make_env(self, num_envs: int = 1, **overrides):
        """A ``QuadAGDIVectorEnv`` like the training env (``overrides``: any env kwargs)."""
        return QuadAGDIVectorEnv(num_envs=num_envs, autoreset_mode="SameStep", **self.env_kwargs(**overrides))

    def save(self, folder, prefix: str = "") -> None:
        """Write this policy in the safe format (weights, ``policy.json``, ``obs_norm.json``, ``config.json``)."""
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        weights, arch, norm = _prefixed(folder, prefix)
        _write_weights(weights, {k: np.array(v, order="C") for k, v in self.weights.items()})
        _write_json(arch, self.arch)
        _write_json(norm, self.obs_norm)
        self.config.to_json(folder / CONFIG_FILE)

    def __repr__(self) -> str:
        c = self.config
        return (f"LearnedPolicy({self.path}, algo={c.algo}, task={c.task!r}, "
                f"{'residual on ' + c.reference_controller if c.residual else c.action_mode})")


def _read_json(path: Path, what: str) -> dict:
    """A JSON object file, bounded and regular-only (quad_gym.safe_io), errors naming it."""
    try:
        d = safe_io.read_json(path, f"{what} file")
        if not isinstance(d, dict):
            raise ValueError("not a JSON object")
        return d
    except FileNotFoundError as e:
        raise FileNotFoundError(f"load_policy: {e}") from None
    except (OSError, ValueError) as e:
        msg = str(e) if str(path) in str(e) else f"could not read {what} file {path} ({e})"
        raise ValueError(f"load_policy: {msg}") from None


def _check_norm(norm: dict, path: Path, size: int) -> None:
    check_obs_norm(norm, path, size, (FORMAT,))


def _load_safe(files, path, config: TrainConfig) -> tuple[dict, dict, dict]:
    """Weights, architecture and normalisation of a safe-format policy, each file read bounded
    and checked (:mod:`.loader_checks`) before the weights are decoded."""
    from safetensors.numpy import load  # safetensors (the rl / bench extra): only when reading or writing weights

    weights_path, arch_path, norm_path, config_path = files
    try:
        data = safe_io.read_bytes(weights_path, "policy weights file", safe_io.WEIGHTS_MAX_BYTES)
    except (OSError, ValueError) as e:
        raise ValueError(f"load_policy: could not load weights file {weights_path} ({e})") from None
    shapes = safetensors_shapes(data, weights_path)
    arch = _read_json(arch_path, "policy architecture")
    check_arch(arch, shapes, arch_path, weights_path, (FORMAT,), _POLICY_CLASSES, _ACTIVATIONS)
    try:
        weights = load(data)
    except Exception as e:  # noqa: BLE001
        raise ValueError(f"load_policy: could not load weights file {weights_path} ({type(e).__name__}: {e})") from None
    check_weights(weights, weights_path)
    if norm_path.exists() or os.path.islink(norm_path):
        norm = _read_json(norm_path, "observation normalisation")
    elif config.norm_obs:
        raise FileNotFoundError(f"load_policy: observation normalisation file not found: {norm_path} "
                                f"(its config {config_path} says norm_obs: true)")
    else:
        norm = {"norm_obs": False}
    if config.norm_obs and norm.get("norm_obs") is False:
        raise ValueError(f"load_policy: normalisation file {norm_path} says norm_obs: false, but its config "
                         f"{config_path} normalises observations (norm_obs: true)")
    return weights, arch, norm


def _load_legacy(files, config: TrainConfig) -> tuple[dict, dict, dict]:
    """Unpickle an SB3 zip and its VecNormalize (only with trust_pickle=True) into plain data."""
    from stable_baselines3 import PPO, SAC, TD3  # SB3 (the rl extra): only when this path runs

    model_path, vecnorm_path, _ = files
    warn_pickle(model_path)
    try:
        with zipfile.ZipFile(model_path) as z:
            bad = z.testzip()
        if bad is not None:
            raise ValueError(f"corrupt member {bad}")
        model = {"ppo": PPO, "sac": SAC, "td3": TD3}[config.algo].load(str(model_path), device="cpu")
    except Exception as e:  # noqa: BLE001 - any failure to read the file is reported with its name
        raise ValueError(f"load_policy: could not load model file {model_path} ({type(e).__name__}: {e})") from None
    norm = {"format": FORMAT, "norm_obs": False}
    if config.norm_obs:
        if not vecnorm_path.exists():
            raise FileNotFoundError(f"load_policy: observation normalisation file not found: {vecnorm_path}")
        try:
            with open(vecnorm_path, "rb") as f:
                normalizer = pickle.load(f)  # noqa: S301 - the caller passed trust_pickle=True
            norm = obs_norm_state(normalizer)
        except Exception as e:  # noqa: BLE001
            raise ValueError(f"load_policy: could not load normalisation file {vecnorm_path} "
                             f"({type(e).__name__}: {e})") from None
    weights = {k: t.detach().cpu().numpy().copy() for k, t in model.policy.state_dict().items()}
    return weights, policy_arch(model), norm


def load_policy(path, torch_threads: int | None = None, trust_pickle: bool = False, allow_imports=()) -> LearnedPolicy:
    """Load a policy folder or weights file (see the module docstring); never runs code from
    a file unless ``trust_pickle=True`` is given for a legacy SB3 ``.zip`` (then it warns).

    Missing files raise ``FileNotFoundError`` and unreadable ones ``ValueError``, both naming
    the file; a legacy file without ``trust_pickle`` raises :class:`PickleRefusedError`.
    ``torch_threads`` (e.g. 1) calls ``torch.set_num_threads`` (process-wide) if torch is installed.
    Names in the files resolve through the registries only (``config.json``'s
    ``reference_controller``: :func:`quad_gym.train.config.load_config`); ``allow_imports``: modules a
    file may name anyway (``--allow-import``).
    """
    files = policy_files(path)
    legacy = is_legacy(path)
    if legacy and not trust_pickle:
        raise refuse_pickle(files[0])

    config = load_config(files[-1], allow_imports)
    if torch_threads is not None:
        try:
            import torch  # torch (the rl extra): only when this path runs

            torch.set_num_threads(int(torch_threads))
        except ImportError:
            pass
    weights, arch, norm = _load_legacy(files, config) if legacy else _load_safe(files, path, config)
    size = int(np.prod(arch["observation_space"]["shape"]))
    _check_norm(norm, files[1] if legacy else files[2], size)

    expected = observation_size(config.env_observation_size, augmenter_spec(config))
    if arch["observation_space"]["shape"] != [expected]:
        raise ValueError(f"load_policy: {files[0]} expects observations of shape {tuple(arch['observation_space']['shape'])}, "
                         f"but its config {files[-1]} describes a {expected}-observation env")
    return LearnedPolicy(weights, arch, norm, config, Path(path))


def convert_legacy(src, dst=None, trust_pickle: bool = False) -> Path:
    """Load a legacy SB3 policy (needs ``trust_pickle=True``) and write it in the safe format to
    ``dst`` (default: the source folder); returns ``dst``."""
    src = Path(src)
    pol = load_policy(src, trust_pickle=trust_pickle)
    dst = Path(dst) if dst is not None else (src if src.is_dir() else src.parent)
    pol.save(dst)
    return dst


def read_metrics(path) -> dict | None:
    """The ``metrics.json`` of a shipped policy folder, or None."""
    f = Path(path) / "metrics.json"
    return safe_io.read_json(f, "policy metrics file") if f.exists() else None


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m quad_gym.train.inference.policy", description="Policy file utilities.")
    sub = p.add_subparsers(dest="command", required=True)
    c = sub.add_parser("convert", help="convert a legacy SB3 policy (model.zip + vecnormalize.pkl) to the safe format")
    c.add_argument("src", help="legacy policy folder or model .zip (config.json beside it)")
    c.add_argument("dst", nargs="?", help="output folder (default: the source folder)")
    c.add_argument("--trust-pickle", action="store_true", help=TRUST_PICKLE_HELP)
    args = p.parse_args(argv)
    try:
        dst = convert_legacy(args.src, args.dst, trust_pickle=args.trust_pickle)
    except (ValueError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    print(f"wrote {dst / WEIGHTS_FILE}, {dst / ARCH_FILE}, {dst / NORM_FILE}, {dst / CONFIG_FILE}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
