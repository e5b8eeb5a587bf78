"""Nested state (arrays, tensors, numbers, strings, lists, dicts) in one ``.safetensors`` file, no pickle.

Loading a pickle runs whatever code the file names, so nothing this project writes for
itself to read back is a pickle: the arrays go into a safetensors file (raw little-endian
buffers plus a JSON header) and the structure around them (dict keys, lists, scalars,
which arrays were torch tensors) into that file's JSON metadata. Reading it back parses
JSON and copies buffers; nothing in the file is executed or imported.

    save_state("ck/last_state.safetensors", {"optim": opt.state_dict(), "num_timesteps": 4096})
    tree = load_state("ck/last_state.safetensors", as_torch=True)   # tensors back as torch tensors

Only numpy is needed to read a file (``as_torch=True`` needs torch).
"""

from __future__ import annotations

import json
import math
import struct
from pathlib import Path

import numpy as np

from quad_gym import safe_io

__all__ = ["save_state", "load_state", "FORMAT"]

FORMAT = "quad_gym.state/1"


def _is_torch_tensor(x) -> bool:
    return type(x).__module__.startswith("torch") and hasattr(x, "detach") and hasattr(x, "numpy")


def _encode(obj, tensors: dict, path: str):
    if _is_torch_tensor(obj):
        tensors[path] = np.array(obj.detach().cpu().numpy(), order="C")  # (ascontiguousarray makes 0-d 1-d)
        return {"__tensor__": path, "torch": True}
    if isinstance(obj, np.ndarray):
        tensors[path] = np.array(obj, order="C")
        return {"__tensor__": path}
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        v = float(obj)
        return v if math.isfinite(v) else {"__float__": repr(v)}
    if obj is None or isinstance(obj, str):
        return obj
    if isinstance(obj, dict):
        items = []
        for i, (k, v) in enumerate(obj.items()):
            if not isinstance(k, (str, int)) or isinstance(k, bool):
                raise TypeError(f"save_state: dict key {k!r} at {path or '/'} is not a str or int")
            items.append([k, _encode(v, tensors, f"{path}/{i}")])
        return {"__dict__": items}
    if isinstance(obj, (list, tuple)):
        key = "__tuple__" if isinstance(obj, tuple) else "__list__"
        return {key: [_encode(v, tensors, f"{path}/{i}") for i, v in enumerate(obj)]}
    raise TypeError(f"save_state: cannot store a {type(obj).__name__} at {path or '/'} "
                    "(only arrays, tensors, numbers, strings, None, lists, tuples and dicts)")


def _decode(node, tensors: dict, as_torch: bool):
    if isinstance(node, dict):
        if "__tensor__" in node:
            arr = tensors[node["__tensor__"]]
            if as_torch and node.get("torch"):
                import torch  # torch (the rl extra): only when tensors are asked for

                return torch.from_numpy(np.array(arr))  # a writable copy
            return arr
        if "__float__" in node:
            return float(node["__float__"])
        if "__dict__" in node:
            return {k: _decode(v, tensors, as_torch) for k, v in node["__dict__"]}
        if "__list__" in node:
            return [_decode(v, tensors, as_torch) for v in node["__list__"]]
        if "__tuple__" in node:
            return tuple(_decode(v, tensors, as_torch) for v in node["__tuple__"])
        raise ValueError(f"unknown node {sorted(node)}")
    return node


def save_state(path, tree) -> None:
    """Write ``tree`` to ``path`` (through a temporary file and a rename: never half a file)."""
    path = Path(path)
    tensors: dict = {}
    meta = json.dumps(_encode(tree, tensors, ""), allow_nan=False)
    from safetensors.numpy import save  # safetensors (the rl / bench extra): only when reading or writing weights

    safe_io.write_bytes(path, save(tensors, metadata={"format": FORMAT, "tree": meta}), "training state")


def load_state(path, as_torch: bool = False):
    """The tree saved by :func:`save_state`; ``ValueError`` naming the file if it is not one
    (read bounded, a regular file only: quad_gym.safe_io)."""
    from safetensors.numpy import load  # safetensors (the rl / bench extra): only when reading or writing weights

    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"state file not found: {path}")
    try:
        data = safe_io.read_bytes(path, "state file", safe_io.WEIGHTS_MAX_BYTES)
        (n,) = struct.unpack("<Q", data[:8])
        meta = json.loads(data[8:8 + n].decode("utf-8")).get("__metadata__") or {}
        tensors = load(data)
        if meta.get("format") != FORMAT:
            raise ValueError(f"not a {FORMAT} file (format {meta.get('format')!r})")
        return _decode(json.loads(meta["tree"]), tensors, as_torch)
    except Exception as e:  # noqa: BLE001 - any unreadable file is reported with its name
        raise ValueError(f"could not read state file {path} ({type(e).__name__}: {e})") from None
