"""What the side-by-side scripts (``speed_vs.py``, ``tuner_speed.py``) share: running a
timing snippet in a child process of a tree, naming a tree's commit, writing the results."""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path


def run_child(tree: Path, code: str, *args: str) -> subprocess.CompletedProcess:
    """``python -c code args`` with ``tree`` as the working directory (the snippet puts it
    first on ``sys.path``), without this process's ``PYTHONPATH``, so it imports that tree."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    return subprocess.run([sys.executable, "-c", code, *args], cwd=tree, capture_output=True, text=True, env=env)


def commit(tree: Path | None) -> str:
    """The short commit hash of ``tree`` ("" if None or not a git checkout)."""
    if tree is None:
        return ""
    return subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=tree, capture_output=True,
                          text=True).stdout.strip()


def write_result(out: Path, script: str, argv, root: Path, fields: dict) -> None:
    """Write ``{"command", "commit", **fields}`` as JSON to ``out`` and say so."""
    command = " ".join(["python", script] + list(argv if argv is not None else sys.argv[1:]))
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"command": command, "commit": commit(root), **fields}, indent=1) + "\n")
    print(f"wrote {out}")


def side_by_side_parser(description: str, result_file: str, rounds: int, root: Path) -> argparse.ArgumentParser:
    """The options every side-by-side script takes: ``--old TREE``, ``--rounds`` and ``--out``."""
    ap = argparse.ArgumentParser(description=description)
    ap.add_argument("--old", type=Path, default=None, help="a checkout of an older tree to time side by side")
    ap.add_argument("--rounds", type=int, default=rounds, help=f"interleaved rounds (best kept, default {rounds})")
    ap.add_argument("--out", type=Path, default=root / "benchmarks" / "results" / result_file)
    return ap


def trees(args, root: Path) -> dict:
    """``{"new": this tree, "old": --old}`` (without "old" when no --old is given)."""
    return {"new": root} | ({"old": args.old.resolve()} if args.old else {})
