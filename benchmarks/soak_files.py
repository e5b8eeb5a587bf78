"""The soak's policy-file and set-file probes (``python benchmarks/soak.py --file-probes K``)."""

from __future__ import annotations

import json
import time
from collections import Counter
from pathlib import Path

import numpy as np


# --- policy-file and set-file probes (issue 27) -------------------------------------------------
# Each probe copies a shipped run folder (or builds a two-run set) and spoils one thing: a file
# replaced by a device, a FIFO, a folder, nothing, a truncated / random / oversized file; one
# JSON value made invalid; a config naming code shipped beside it; a set's runs malformed,
# duplicated, out of the set or of mixed interfaces. Every probe is invalid by construction, so
# loading it must end in one line naming the file: a *named* error. A *silent* load (or code from
# the folder running), a *deep* error (another type, several lines, or the file not named) and a
# *hang* (over --input-seconds) are failures.
_BAD_JSON = {
    "config.json": {"reference_controller": ["payload:ctrl", "os:system", "nope", 5, None], "algo": ["dqn", None],
                    "net_arch": [[], "x", [0], [2**40]], "norm_obs": ["yes", 1], "action_mode": ["fly", 3],
                    "gamma": [2.0, "x", None], "task": ["", 5, "nope"], "obs_error_integral": [-1.0, "x"],
                    "total_timesteps": [-5, 1.5], "env_options": [[], "x"]},
    "policy.json": {"policy_kwargs": [None, [], "x", {"net_arch": {"pi": [10**5, 10**5], "vf": [64, 64]}},
                                      {"net_arch": {"pi": [128, 128], "vf": [64, 64]}}, {"net_arch": "x"}],
                    "observation_space": [None, "x", {"shape": [10**9]}, {"shape": [33], "dtype": "object"}],
                    "action_space": [{"shape": [5], "dtype": "float32", "low": [-1] * 5, "high": [1] * 5}, None],
                    "algo": ["dqn", None], "policy_class": ["os.system", None], "format": ["x", None],
                    "actor": ["x", {"layers": 5}, {"layers": [["nope", None, "Tanh"]]}]},
    "obs_norm.json": {"epsilon": [0, -1, 2.0, "x", None], "clip_obs": [0, -5, 1e9, "10"], "mean": [[0.0] * 3, None, "x"],
                      "var": [[-1.0] * 33, None], "norm_obs": ["yes", 1, None], "count": [-1, "x"]},
}
_POLICY_FILES = ("config.json", "policy.json", "obs_norm.json", "policy.safetensors")


def _spoil_file(rng, path: Path) -> str:
    """Replace ``path`` by something that is not a valid file of its kind; returns what."""
    import os

    kind = str(rng.choice(["dev_zero", "dev_null", "fifo", "folder", "missing", "empty", "truncated", "random",
                           "oversized"]))
    data = path.read_bytes()
    path.unlink()
    if kind == "dev_zero":
        path.symlink_to("/dev/zero")
    elif kind == "dev_null":
        path.symlink_to("/dev/null")
    elif kind == "fifo":
        os.mkfifo(path)
    elif kind == "folder":
        path.mkdir()
    elif kind == "empty":
        path.write_bytes(b"")
    elif kind == "truncated":
        path.write_bytes(data[: int(rng.integers(1, max(2, len(data) - 1)))])
    elif kind == "random":
        path.write_bytes(rng.bytes(int(rng.integers(1, 4096))))
    elif kind == "oversized":
        with open(path, "wb") as f:  # sparse, past every cap
            f.truncate((1 << 30) + 1)
    return f"{path.name}: {kind}"


def _policy_probe(rng, folder: Path, marker: Path) -> tuple[str, Path]:
    """Spoil a copy of a run folder; returns (description, what to load)."""
    kind = str(rng.choice(["file", "json", "code"], p=[0.35, 0.55, 0.10]))
    if kind == "file":
        name = str(rng.choice([f for f in _POLICY_FILES if f != "obs_norm.json" or rng.random() < 0.5]))
        return _spoil_file(rng, folder / name), folder
    name = "config.json" if kind == "code" else str(rng.choice(list(_BAD_JSON)))
    d = json.loads((folder / name).read_text())
    key = "reference_controller" if kind == "code" else str(rng.choice(list(_BAD_JSON[name])))
    values = _BAD_JSON[name][key]
    value = "payload:ctrl" if kind == "code" else values[int(rng.integers(len(values)))]
    if isinstance(d.get(key), dict) and isinstance(value, dict):
        value = {**d[key], **value}
    d[key] = value
    (folder / name).write_text(json.dumps(d))
    (folder / "payload.py").write_text(f"open({str(marker)!r}, 'w').write('ran')\nctrl = object\n")
    return f"{name}: {key} = {json.dumps(value)[:80]}", folder


def _set_probe(rng, root: Path, base_config) -> tuple[str, Path]:
    """A two-run set with one thing wrong; returns (description, set folder)."""

    d = root / "set"
    for run, cfg in (("r1", {}), ("r2", {})):
        (d / run).mkdir(parents=True)
        base_config.replace(**cfg).to_json(d / run / "config.json")
    runs: object = ["r1", "r2"]
    kind = str(rng.choice(["runs", "set_file", "outside", "mixed"]))
    what = kind
    if kind == "runs":
        runs = [["r1", "r1"], "r1", {"r1": 1}, [f"r{k}" for k in range(1001)], ["../r1"], ["r\x00"], [".."], [],
                ["gone"], [1], None][int(rng.integers(11))]
        what = f"runs = {json.dumps(runs)[:60]}"
    elif kind == "outside":
        outside = root / "outside"
        base_config.to_json((outside.mkdir() or outside) / "config.json")
        if rng.random() < 0.5:
            import shutil

            shutil.rmtree(d / "r2")
            (d / "r2").symlink_to(outside)
            what = "run r2 is a link out of the set"
        else:
            (d / "r2" / "config.json").unlink()
            (d / "r2" / "config.json").symlink_to(outside / "config.json")
            what = "r2/config.json is a link out of the set"
    elif kind == "mixed":
        change = [{"action_mode": "wrench"}, {"residual": True}, {"obs_error_integral": 0.5},
                  {"action_time_constant": 0.05, "action_filter_order": 2}][int(rng.integers(4))]
        base_config.replace(**change).to_json(d / "r2" / "config.json")
        what = f"mixed: r2 {change}"
    (d / "set.json").write_text(json.dumps({"runs": runs}))
    if kind == "set_file":
        what = _spoil_file(rng, d / "set.json")
        if what.endswith(("missing",)):  # no set.json: not a set at all; load_set must still name it
            pass
    return what, d


def fuzz_files(rng, count: int, seconds: float) -> dict:
    """``count`` policy-file and set-file probes; counts ``named`` / ``silent`` / ``deep`` / ``hangs``."""
    import shutil
    import signal
    import tempfile

    from quad_gym.train import __file__ as train_init
    from quad_gym.train.config import TrainConfig
    from quad_gym.train.inference.policy import load_policy
    from quad_gym.train.inference.sets import load_set

    base_run = Path(train_init).resolve().parent / "policies" / "ppo_hover_fast" / "seed0"
    base_config = TrainConfig(task="hover", wind="none", randomize="none")
    out = Counter()
    examples: dict = {}

    class _Hang(Exception):
        pass

    def alarm(*_):
        raise _Hang()

    previous = signal.signal(signal.SIGALRM, alarm)
    with tempfile.TemporaryDirectory(prefix="soak_files_") as tmp:
        for k in range(count):
            root = Path(tmp) / f"p{k}"
            root.mkdir()
            marker = root / "payload_ran"
            policy = rng.random() < 0.6
            if policy:
                shutil.copytree(base_run, root / "run")
                what, target = _policy_probe(rng, root / "run", marker)
            else:
                what, target = _set_probe(rng, root, base_config)
            t0 = time.perf_counter()
            signal.setitimer(signal.ITIMER_REAL, seconds)
            try:
                if policy:
                    pol = load_policy(target)
                    pol.act(np.zeros((1, pol.observation_size), dtype=np.float32))
                else:
                    load_set(target)
                outcome, detail = "silent", "loaded"
            except _Hang:
                outcome, detail = "hangs", f"over {seconds} s"
            except Exception as e:  # noqa: BLE001 - judged below
                msg = str(e)
                named = isinstance(e, (ValueError, OSError)) and "\n" not in msg and str(target) in msg
                outcome, detail = ("named" if named else "deep"), f"{type(e).__name__}: {msg}"[:240]
            finally:
                signal.setitimer(signal.ITIMER_REAL, 0)
            if marker.exists():
                outcome, detail = "silent", "code shipped in the folder ran"
                out["code_ran"] += 1
            out[outcome] += 1
            out["policy_probes" if policy else "set_probes"] += 1
            if outcome != "named" or len(examples.get(outcome, [])) < 3:
                examples.setdefault(outcome, []).append({"probe": what, "detail": detail,
                                                         "seconds": round(time.perf_counter() - t0, 3)})
            shutil.rmtree(root, ignore_errors=True)
    signal.signal(signal.SIGALRM, previous)
    return {"probes_tried": count, **{key: out[key] for key in ("named", "silent", "deep", "hangs", "code_ran",
                                                                "policy_probes", "set_probes")},
            "examples": {k: v[:10] for k, v in examples.items()}}
