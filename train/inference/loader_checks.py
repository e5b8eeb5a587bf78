"""What a policy's files must hold before anything is built from them (no torch, no code from files).

:func:`check_arch` type- and range-checks ``policy.json`` and checks its ``net_arch`` and actor
layers against the shapes in the safetensors header (:func:`safetensors_shapes`), so a file
cannot make torch allocate more than the weights it ships; :func:`check_weights` refuses
non-float or non-finite weights; :func:`check_obs_norm` checks ``obs_norm.json``. Each error is
one ``ValueError`` line naming the file and the key.
"""

from __future__ import annotations

import json
import math
import struct

import numpy as np

from quad_gym.envs.batch import EnvConfig

from .augment import augmenter_spec, observation_size

__all__ = ["safetensors_shapes", "check_arch", "check_weights", "check_obs_norm", "MAX_WIDTH", "MAX_OBS_SIZE"]

#: Largest layer width and observation size a policy file may declare.
MAX_WIDTH = 65_536
MAX_OBS_SIZE = 4_096
_FLOAT_DTYPES = ("float32", "float64")
_SAFETENSORS_DTYPES = {"F32": 4, "F64": 8, "F16": 2, "BF16": 2}
_MAX_HEADER = 16 << 20


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_num(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def safetensors_shapes(data: bytes, path) -> dict:
    """``{tensor name: (dtype, shape)}`` from the header of a safetensors file's bytes, checked:
    float tensors whose byte ranges lie inside the file."""
    def bad(why):
        return ValueError(f"load_policy: weights file {path} is not a valid safetensors file ({why})")

    if len(data) < 8:
        raise bad("shorter than its 8-byte header length")
    (n,) = struct.unpack("<Q", data[:8])
    if n > min(_MAX_HEADER, len(data) - 8):
        raise bad(f"header of {n} bytes")
    try:
        header = json.loads(data[8:8 + n].decode("utf-8"))
    except (ValueError, RecursionError) as e:
        raise bad(f"header is not JSON: {e}") from None
    if not isinstance(header, dict):
        raise bad("header is not a JSON object")
    out, body = {}, len(data) - 8 - n
    for name, info in header.items():
        if name == "__metadata__":
            continue
        if not (isinstance(info, dict) and info.get("dtype") in _SAFETENSORS_DTYPES
                and isinstance(info.get("shape"), list) and all(_is_int(s) and s >= 0 for s in info["shape"])
                and isinstance(info.get("data_offsets"), list) and len(info["data_offsets"]) == 2
                and all(_is_int(o) for o in info["data_offsets"])):
            raise bad(f"tensor {name!r}: dtype {info.get('dtype') if isinstance(info, dict) else info!r} or shape "
                      "not a float tensor's")
        start, end = info["data_offsets"]
        if not 0 <= start <= end <= body or end - start != math.prod(info["shape"]) * _SAFETENSORS_DTYPES[info["dtype"]]:
            raise bad(f"tensor {name!r}: data offsets {info['data_offsets']} do not fit its shape or the file")
        out[name] = (info["dtype"], tuple(info["shape"]))
    return out


def _check_box(arch: dict, key: str, path, size: int | None = None) -> int:
    box = arch.get(key)
    shape = box.get("shape") if isinstance(box, dict) else None
    if not (isinstance(shape, list) and len(shape) == 1 and _is_int(shape[0]) and 1 <= shape[0] <= MAX_OBS_SIZE):
        raise ValueError(f"load_policy: {path}: {key}.shape must be [n] with 1 <= n <= {MAX_OBS_SIZE}, "
                         f"got {shape!r}")
    n = shape[0]
    if size is not None and n != size:
        raise ValueError(f"load_policy: {path}: {key}.shape must be [{size}], got {shape!r}")
    if box.get("dtype") not in _FLOAT_DTYPES:
        raise ValueError(f"load_policy: {path}: {key}.dtype must be one of {list(_FLOAT_DTYPES)}, "
                         f"got {box.get('dtype')!r}")
    low, high = box.get("low"), box.get("high")
    if not (isinstance(low, list) and isinstance(high, list) and len(low) == len(high) == n
            and all(_is_num(a) and _is_num(b) and a <= b for a, b in zip(low, high))):
        raise ValueError(f"load_policy: {path}: {key}.low / .high must be {n} finite numbers each, low <= high")
    return n


def _widths(net_arch, path) -> list:
    """The layer-width chains of ``policy_kwargs.net_arch`` (a list, or a dict of lists)."""
    chains = net_arch.values() if isinstance(net_arch, dict) else [net_arch]
    ok = (isinstance(net_arch, (list, dict)) and (not isinstance(net_arch, dict)
                                                 or all(k in ("pi", "vf", "qf") for k in net_arch)))
    ok = ok and all(isinstance(c, list) and all(_is_int(h) and 1 <= h <= MAX_WIDTH for h in c) for c in chains)
    if not ok:
        raise ValueError(f"load_policy: {path}: policy_kwargs.net_arch must be a list of layer widths in "
                         f"[1, {MAX_WIDTH}] or a dict of them (keys pi, vf, qf), got {net_arch!r}")
    return [list(c) for c in chains]


def check_arch(arch: dict, shapes: dict, path, weights_path, formats: tuple, policy_classes, activations) -> None:
    """``policy.json`` (``arch``) against its weights' header ``shapes``: format, algorithm,
    policy class, spaces, constructor arguments, and every hidden layer of ``net_arch`` and of the
    actor layout present in the weights with that shape (before torch builds anything)."""
    if arch.get("format") not in formats or arch.get("policy_class") not in policy_classes:
        raise ValueError(f"load_policy: {path} is not a {formats[0]} architecture file "
                         f"(policy_class must be one of {sorted(policy_classes)})")
    if arch.get("algo") not in ("ppo", "sac", "td3"):
        raise ValueError(f"load_policy: {path}: algo must be 'ppo', 'sac' or 'td3', got {arch.get('algo')!r}")
    obs = _check_box(arch, "observation_space", path)
    act = _check_box(arch, "action_space", path, size=4)
    kwargs = arch.get("policy_kwargs")
    if not isinstance(kwargs, dict):
        raise ValueError(f"load_policy: {path}: policy_kwargs must be a JSON object, got {type(kwargs).__name__}")
    if "n_critics" in kwargs and not (_is_int(kwargs["n_critics"]) and 1 <= kwargs["n_critics"] <= 16):
        raise ValueError(f"load_policy: {path}: policy_kwargs.n_critics must be an integer in [1, 16], "
                         f"got {kwargs['n_critics']!r}")
    if "log_std_init" in kwargs and not _is_num(kwargs["log_std_init"]):
        raise ValueError(f"load_policy: {path}: policy_kwargs.log_std_init must be a finite number, "
                         f"got {kwargs['log_std_init']!r}")
    matrices = {s for _, s in shapes.values() if len(s) == 2}
    for chain in _widths(kwargs.get("net_arch", []), path):
        for k, h in enumerate(chain):
            found = any(s[0] == h and s[1] in (obs, obs + act) for s in matrices) if k == 0 \
                else (h, chain[k - 1]) in matrices
            if not found:
                want = f"({h}, {obs})" if k == 0 else f"({h}, {chain[k - 1]})"
                raise ValueError(f"load_policy: {path}: policy_kwargs.net_arch {chain} does not match the weights "
                                 f"in {weights_path} (no {want} layer)")
    layout = arch.get("actor")
    if layout is None:
        return
    layers = layout.get("layers") if isinstance(layout, dict) else None
    if not (isinstance(layers, list) and layers and all(
            isinstance(x, list) and len(x) == 3 and isinstance(x[0], str) and (x[1] is None or isinstance(x[1], str))
            and x[2] in activations for x in layers)):
        raise ValueError(f"load_policy: {path}: actor.layers must be a list of [weight key, bias key or null, "
                         f"activation in {list(activations)}]")
    width = obs
    for wkey, bkey, _ in layers:
        w = shapes.get(wkey, (None, ()))[1]
        if len(w) != 2 or w[1] != width or (bkey is not None and shapes.get(bkey, (None, ()))[1] != (w[0],)):
            raise ValueError(f"load_policy: {path} names actor layer {wkey!r} that {weights_path} lacks "
                             f"(or with another shape than a ({width} -> n) layer)")
        width = w[0]


def check_weights(weights: dict, path) -> None:
    """Every tensor float and finite (a NaN weight flies NaN actions)."""
    for k, v in weights.items():
        if v.dtype.kind != "f" or not np.all(np.isfinite(v)):
            raise ValueError(f"load_policy: weights file {path}: tensor {k!r} is not all finite floats")


def check_obs_norm(norm: dict, path, size: int, formats: tuple) -> None:
    """``obs_norm.json``: ``norm_obs`` true or false; when true, ``size`` finite means and
    variances >= 0, ``0 < epsilon <= 1`` and ``0 < clip_obs <= 1e6``, a ``count`` >= 0."""
    def bad(key, allowed):
        raise ValueError(f"load_policy: normalisation file {path}: {key} must be {allowed}, got {norm.get(key)!r}"
                         if key in norm else f"load_policy: normalisation file {path} lacks {key} ({allowed})")

    if "format" in norm and norm["format"] not in formats:
        bad("format", repr(formats[0]))
    if not isinstance(norm.get("norm_obs"), bool):
        bad("norm_obs", "true or false")
    if not norm["norm_obs"]:
        return
    for key in ("mean", "var"):
        v = norm.get(key)
        if not (isinstance(v, list) and len(v) == size and all(_is_num(x) for x in v)) or \
                (key == "var" and min(v) < 0):
            bad(key, f"a list of {size} finite numbers{' >= 0' if key == 'var' else ''}")
    if not (_is_num(norm.get("epsilon")) and 0 < norm["epsilon"] <= 1):
        bad("epsilon", "a number in (0, 1]")
    if not (_is_num(norm.get("clip_obs")) and 0 < norm["clip_obs"] <= 1e6):
        bad("clip_obs", "a number in (0, 1e6]")
    if "count" in norm and not (_is_num(norm["count"]) and norm["count"] >= 0):
        bad("count", "a number >= 0")


#: The most runs a policy set may list.
MAX_SET_RUNS = 1000


def run_interface(config, arch: dict | None) -> dict:
    """What the runs of one policy set must share to fly as one entrant: observation and action
    spaces, action mode, reference controller and observation features."""

    env = EnvConfig(**config.env_kwargs_list()[0])
    space = lambda key: None if not arch else json.dumps(arch.get(key), sort_keys=True)  # noqa: E731
    return {"observation size": observation_size(env.observation_size, augmenter_spec(config)),
            "observation space": space("observation_space"), "action space": space("action_space"),
            "action mode": env.action_mode,
            "reference controller": config.reference_controller if config.residual else None,
            "observation features": json.dumps({"augmenter": augmenter_spec(config),
                                                "action_filter_order": env.action_filter_order}, sort_keys=True)}


def check_set_interfaces(path, interfaces: dict) -> None:
    """One ``ValueError`` line naming the first field on which the runs of the set ``path``
    (``{run: run_interface(...)}``) differ, and each run's value."""
    first = next(iter(interfaces.values()))
    for key in first:
        values = {run: i[key] for run, i in interfaces.items()}
        if len(set(values.values())) > 1:
            detail = ", ".join(f"{r}: {v}" for r, v in values.items())
            what = "observation spaces" if key == "observation size" else f"{key}s"
            raise ValueError(f"policy set {path}: its runs have different {what} ({detail})")
