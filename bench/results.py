"""The benchmark's results store: JSON-lines rows, the code fingerprint that keys them, versions.

``results.jsonl`` holds one row per episode and ``traces.jsonl`` one trace per episode,
appended and flushed as each job finishes (:class:`JsonlWriter`), read back tolerantly
(:func:`read_jsonl` skips a line torn by an interrupted write). A row is reused on
resume only when its :func:`row_key` (scenario definition, entrant, code fingerprint,
seed) matches the plan.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import platform
import subprocess
import sys
from pathlib import Path

import numpy as np

__all__ = ["BENCH_VERSION", "RESULTS_FILE", "TRACES_FILE", "read_jsonl", "row_key", "code_fingerprint",
           "JsonlWriter", "file_hash", "clean", "round_list", "versions", "git_commit"]

BENCH_VERSION = 1
RESULTS_FILE = "results.jsonl"
TRACES_FILE = "traces.jsonl"


def file_hash(paths) -> str:
    """Short hash of the names and contents of ``paths`` (a missing file counts by name)."""
    h = hashlib.sha256()
    for p in paths:
        p = Path(p)
        h.update(p.name.encode())
        if p.exists():
            with open(p, "rb") as f:
                for block in iter(lambda: f.read(1 << 20), b""):
                    h.update(block)
    return h.hexdigest()[:12]


def clean(v):
    """JSON-safe values (NaN/inf -> None, numpy -> python)."""
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        v = float(v)
        return v if math.isfinite(v) else None
    if isinstance(v, (list, tuple)):
        return [clean(x) for x in v]
    if isinstance(v, dict):
        return {k: clean(x) for k, x in v.items()}
    return v


def round_list(a, digits=4):
    return [None if not math.isfinite(x) else round(float(x), digits) for x in np.asarray(a, dtype=np.float64).ravel()]


def versions(kind: str) -> dict:
    import numba

    import quad_gym

    v = {"bench": BENCH_VERSION, "quad_gym": quad_gym.__version__, "numpy": np.__version__,
         "numba": numba.__version__, "python": platform.python_version()}
    if kind == "policy" and "torch" in sys.modules:
        try:
            import stable_baselines3
            import torch

            v["torch"] = torch.__version__
            v["stable_baselines3"] = stable_baselines3.__version__
        except ImportError:
            pass
    return v


def read_jsonl(path) -> list[dict]:
    """Rows of a JSON-lines file; a truncated or corrupt line (an interrupted write) is skipped."""
    path = Path(path)
    if not path.exists():
        return []
    out = []
    with open(path, encoding="utf-8") as f:
        for line in f:
            line = line.strip()
            if not line:
                continue
            try:
                row = json.loads(line)
            except json.JSONDecodeError:
                continue
            if isinstance(row, dict):
                out.append(row)
    return out


def row_key(row) -> tuple:
    return (row.get("scenario"), row.get("scenario_id"), row.get("entrant"), row.get("entrant_id"),
            row.get("code_id"), int(row.get("seed", -1)))


#: The code a row's numbers depend on: the simulator, the controllers and their tuned gains,
#: the runner and metrics, the float64 policy actor, and the bench code that makes a row.
_CODE_GLOBS = ("quad_gym/**/*.py", "baselines/*.py", "baselines/tuned/*.json", "train/actor.py", "bench/jobs.py",
               "bench/results.py", "bench/scenarios.py")


def code_fingerprint() -> str:
    """Hash of the code that produces a row (``_CODE_GLOBS``): rows from other code are never reused."""
    root = Path(__file__).resolve().parent.parent
    h = hashlib.sha256()
    files = sorted({p for g in _CODE_GLOBS for p in root.glob(g) if p.is_file() and "__pycache__" not in p.parts})
    for p in files:
        h.update(str(p.relative_to(root)).encode())
        h.update(p.read_bytes())
    return h.hexdigest()[:12]


class JsonlWriter:
    """Appends rows; flushes (and fsyncs) after each batch, so a crash loses nothing written."""

    def __init__(self, path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        torn = self.path.exists() and self.path.stat().st_size > 0 and not self._ends_with_newline()
        self.f = open(self.path, "a", encoding="utf-8")
        if torn:  # a previous run died mid-line: start on a fresh line
            self.f.write("\n")

    def _ends_with_newline(self) -> bool:
        with open(self.path, "rb") as f:
            f.seek(-1, os.SEEK_END)
            return f.read(1) == b"\n"

    def write(self, rows) -> None:
        for row in rows:
            self.f.write(json.dumps(row, sort_keys=True, allow_nan=False) + "\n")
        self.f.flush()
        try:
            os.fsync(self.f.fileno())
        except OSError:
            pass

    def close(self) -> None:
        self.f.close()


def git_commit() -> str | None:
    """Short commit of the checkout (``+dirty`` with uncommitted changes), None outside git."""
    here = Path(__file__).resolve().parent
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=here, capture_output=True, text=True,
                             timeout=5)
        if out.returncode != 0:
            return None
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=here,
                               capture_output=True, text=True, timeout=5)
        return out.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        return None
