"""The benchmark's results store: JSON-lines rows, the code fingerprint that keys them, versions.

``results.jsonl`` holds one row per episode and ``traces.jsonl`` one trace per episode,
appended and flushed as each job finishes (:class:`JsonlWriter`), each line with a
``checksum`` of its contents. They are read back tolerantly (:func:`read_jsonl`): a line
that is not UTF-8, not JSON, lacks a field or has one of the wrong type, or whose checksum
does not match (torn by an interrupted write, edited, corrupted) is skipped and counted
(:class:`ReadStats`), never fatal; its episode is flown again, and every valid line is
kept. A row is reused on resume only when its :func:`row_key` (scenario definition,
entrant, code fingerprint, seed) matches the plan.

One process at a time writes an output folder (:class:`OutputLock`, an ``fcntl`` lock on
``OUT/.bench.lock``); :func:`prepare_out` turns an ``--out`` that is a file or cannot be
created or written into one :class:`BenchOutputError` line.
"""

from __future__ import annotations

import stat
import functools
import hashlib
import json
import math
import os
import platform
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numba
import numpy as np

from quad_gym import safe_io
import quad_gym

__all__ = ["BENCH_VERSION", "RESULTS_FILE", "TRACES_FILE", "read_jsonl", "row_key", "code_fingerprint",
           "JsonlWriter", "file_hash", "clean", "round_list", "versions", "git_commit", "ReadStats", "row_checksum",
           "OutputLock", "BenchOutputError", "BenchLockedError", "prepare_out", "exclusive_output", "LOCK_FILE"]

BENCH_VERSION = 1
RESULTS_FILE = "results.jsonl"
TRACES_FILE = "traces.jsonl"
LOCK_FILE = ".bench.lock"
CHECKSUM_FIELD = "checksum"


def file_hash(paths) -> str:
    """Short hash of the names and contents of ``paths`` (a missing file counts by name)."""
    h = hashlib.sha256()
    for p in paths:
        p = Path(p)
        h.update(p.name.encode())
        if p.exists():
            with os.fdopen(safe_io.open_regular(p, "policy file"), "rb") as f:  # never a FIFO or a device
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
    v = {"bench": BENCH_VERSION, "quad_gym": quad_gym.__version__, "numpy": np.__version__,
         "numba": numba.__version__, "python": platform.python_version()}
    if kind == "policy" and "torch" in sys.modules:
        try:
            import stable_baselines3  # SB3 (the rl extra), loaded already: only to read its version
            import torch  # torch (the rl extra), loaded already: only to read its version

            v["torch"] = torch.__version__
            v["stable_baselines3"] = stable_baselines3.__version__
        except ImportError:
            pass
    return v


def row_checksum(row: dict) -> str:
    """SHA-256 (16 hex digits) of a line's canonical JSON without its ``checksum`` field."""
    body = {k: v for k, v in row.items() if k != CHECKSUM_FIELD}
    text = json.dumps(body, sort_keys=True, allow_nan=False, separators=(",", ":"))
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]


#: Fields every results / traces line must have, with their types (bool is not an int here).
_KEY_FIELDS = {"scenario": str, "scenario_id": str, "entrant": str, "entrant_id": str, "code_id": str,
               "seed": int, "episode": int}
ROW_FIELDS = {**_KEY_FIELDS, "metrics": dict}
TRACE_FIELDS = {**_KEY_FIELDS, "error": list}


@dataclass
class ReadStats:
    """What :func:`read_jsonl` skipped, by reason."""

    valid: int = 0
    not_utf8: int = 0
    not_json: int = 0
    bad_fields: int = 0
    bad_checksum: int = 0
    too_long: int = 0

    @property
    def skipped(self) -> int:
        return self.not_utf8 + self.not_json + self.bad_fields + self.bad_checksum + self.too_long

    def describe(self) -> str:
        parts = [f"{n} {what}" for n, what in ((self.not_utf8, "not UTF-8"), (self.not_json, "not JSON"),
                                               (self.too_long, f"over {safe_io.LINE_MAX_BYTES >> 20} MiB"),
                                               (self.bad_fields, "missing or mistyped fields"),
                                               (self.bad_checksum, "checksum mismatch")) if n]
        return f"{self.skipped} line{'s' if self.skipped != 1 else ''} ({', '.join(parts)})"


def _fields_ok(row: dict, fields: dict) -> bool:
    for k, t in fields.items():
        v = row.get(k)
        if not isinstance(v, t) or (t is int and isinstance(v, bool)):
            return False
    return True


def read_jsonl(path, fields: dict | None = None, checksum: bool = False, stats: ReadStats | None = None) -> list[dict]:
    """The JSON objects of a JSON-lines file, skipping (and counting in ``stats``) every line
    that is not UTF-8 or not a JSON object, lacks one of ``fields`` (name -> type) or has it
    with another type, or (``checksum=True``) whose ``checksum`` does not match its contents.
    Read line by line (a line over ``safe_io.LINE_MAX_BYTES`` is skipped and counted); a path
    that is not a regular file (a FIFO, a device, a folder) raises ``safe_io.UnsafePathError``."""
    path = Path(path)
    stats = stats if stats is not None else ReadStats()
    if not os.path.lexists(path):
        return []
    out = []
    for raw in safe_io.iter_lines(path, "results file"):
        if raw is None:
            stats.too_long += 1
            continue
        raw = raw.strip()
        if not raw:
            continue
        try:
            line = raw.decode("utf-8")
        except UnicodeDecodeError:
            stats.not_utf8 += 1
            continue
        try:
            row = json.loads(line)
        except (json.JSONDecodeError, RecursionError):
            stats.not_json += 1
            continue
        if not isinstance(row, dict):
            stats.not_json += 1
            continue
        if fields is not None and not _fields_ok(row, fields):
            stats.bad_fields += 1
            continue
        if checksum:
            try:
                ok = row.get(CHECKSUM_FIELD) == row_checksum(row)
            except (TypeError, ValueError):
                ok = False
            if not ok:
                stats.bad_checksum += 1
                continue
        stats.valid += 1
        out.append(row)
    return out


def read_rows(path, stats: ReadStats | None = None) -> list[dict]:
    """Valid rows of a ``results.jsonl`` (fields, types and checksum checked)."""
    return read_jsonl(path, ROW_FIELDS, checksum=True, stats=stats)


def read_traces(path, stats: ReadStats | None = None) -> list[dict]:
    """Valid traces of a ``traces.jsonl`` (fields, types and checksum checked)."""
    return read_jsonl(path, TRACE_FIELDS, checksum=True, stats=stats)


def row_key(row) -> tuple:
    return (row.get("scenario"), row.get("scenario_id"), row.get("entrant"), row.get("entrant_id"),
            row.get("code_id"), int(row.get("seed", -1)))


#: The code a row's numbers depend on: the simulator, the controllers and their tuned gains,
#: the runner and metrics, policy inference (the float64 actor, the augmenters), and the bench code that makes a row.
_CODE_GLOBS = ("quad_gym/**/*.py", "baselines/*.py", "baselines/tuned/*.json", "train/inference/*.py", "bench/jobs.py",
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
        self.f = safe_io.open_append(self.path, "results file")  # O_APPEND | O_NOFOLLOW, a regular file only
        if not self._ends_with_newline():  # a previous run died mid-line: start on a fresh line
            self.f.write("\n")

    def _ends_with_newline(self) -> bool:
        """True when the file is empty or ends with a newline (read through the open descriptor)."""
        fd = self.f.fileno()
        size = os.fstat(fd).st_size
        return size == 0 or os.pread(fd, 1, size - 1) == b"\n"

    def write(self, rows) -> None:
        """Append ``rows``, each with its ``checksum``; one write call, then flush and fsync."""
        text = "".join(json.dumps(dict(row, **{CHECKSUM_FIELD: row_checksum(row)}), sort_keys=True,
                                  allow_nan=False) + "\n" for row in rows)
        self.f.write(text)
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


class BenchOutputError(RuntimeError):
    """``--out`` cannot be used (a file, not creatable, not writable)."""


class BenchLockedError(BenchOutputError):
    """Another benchmark process holds ``OUT/.bench.lock``."""


def prepare_out(out) -> Path:
    """Create the output folder; :class:`BenchOutputError` (one line) if ``out`` is a file or
    cannot be created."""
    out = Path(out)
    if os.path.islink(out):
        raise BenchOutputError(f"--out {out} is a symbolic link; refusing to write through it (pass the folder "
                               "it points to)")
    if out.exists() and not out.is_dir():
        raise BenchOutputError(f"--out {out} is a file, not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise BenchOutputError(f"cannot create --out {out}: {e.strerror or e}") from None
    _check_out_files(out)
    return out


#: What a bench run writes in ``--out`` (checked before any work starts).
OUTPUT_SUFFIXES = (".jsonl", ".csv", ".txt", ".md", ".json", ".png", ".html", ".lock")


def _check_out_files(out: Path) -> None:
    """Refuse (one :class:`BenchOutputError` line) an ``--out`` holding a symbolic link or a
    non-regular file where the bench writes or reads its files, before any work starts."""

    for entry in os.scandir(out):
        if not entry.name.endswith(OUTPUT_SUFFIXES):
            continue
        mode = entry.stat(follow_symlinks=False).st_mode
        if stat.S_ISLNK(mode) or not stat.S_ISREG(mode):
            what = "a symbolic link" if stat.S_ISLNK(mode) else "not a regular file"
            raise BenchOutputError(f"--out {out}: {entry.name} is {what}; the bench writes and reads only regular "
                                   "files there (not following links). Remove it or use another --out")


class OutputLock:
    """An exclusive ``fcntl.flock`` on ``OUT/.bench.lock`` for as long as a run writes ``OUT``
    (released by the kernel if the process dies; the file holds the owner's pid, for the message)."""

    def __init__(self, out):
        self.out = Path(out)
        self.path = self.out / LOCK_FILE
        self.f = None

    def __enter__(self):
        try:
            import fcntl  # POSIX only: the file lock
        except ImportError:  # pragma: no cover - not POSIX: no lock
            return self
        try:
            self.f = safe_io.open_lock(self.path)  # O_NOFOLLOW: a planted link is refused, its target untouched
        except safe_io.UnsafePathError as e:
            raise BenchOutputError(str(e)) from None
        except OSError as e:
            raise BenchOutputError(f"cannot write to --out {self.out}: {e.strerror or e}") from None
        try:
            fcntl.flock(self.f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            self.f.seek(0)
            owner = self.f.read().strip() or "?"
            self.f.close()
            self.f = None
            raise BenchLockedError(f"another quad-gym bench (pid {owner}) is writing to {self.out}; "
                                   "wait for it to finish, or use another --out") from None
        self.f.seek(0)
        self.f.truncate()
        self.f.write(f"{os.getpid()}\n")
        self.f.flush()
        return self

    def __exit__(self, *exc):
        if self.f is not None:
            import fcntl  # POSIX only: the file lock

            fcntl.flock(self.f.fileno(), fcntl.LOCK_UN)
            self.f.close()
            self.f = None
        return False


def exclusive_output(fn):
    """Decorator for ``fn(out, ...)``: prepare ``out`` and hold its :class:`OutputLock` while ``fn`` runs."""
    @functools.wraps(fn)
    def wrapper(out, *args, **kwargs):
        out = prepare_out(out)
        with OutputLock(out):
            return fn(out, *args, **kwargs)

    return wrapper
