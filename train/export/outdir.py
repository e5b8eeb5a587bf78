"""The output folder of an export: written files tracked in a manifest, replaced only with ``overwrite``.

``quad_gym_export.json`` lists every file the export wrote (relative paths, with their sha256),
what it came from and how to fly it. A second export into the same folder is refused unless
``overwrite``; then only the files the previous manifest lists are deleted (anything else the
user put there stays), and the folder must hold such a manifest. Everything is checked before
the first file is written.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path, PurePosixPath

__all__ = ["MANIFEST", "OutputFolderError", "ManifestError", "prepare", "write_files", "read_manifest"]

MANIFEST = "quad_gym_export.json"
FORMAT = "quad_gym.export/1"


class OutputFolderError(ValueError):
    """The --out folder cannot take this export (it exists, or overwrite would delete foreign files)."""


class ManifestError(ValueError):
    """A folder that is not a readable export (no or a bad manifest)."""


def _safe_relative(name: str, folder: Path) -> Path:
    p = PurePosixPath(name)
    if p.is_absolute() or ".." in p.parts or not p.parts or name != p.as_posix():
        raise ManifestError(f"{folder / MANIFEST}: file entry {name!r} is not a plain relative path")
    return folder.joinpath(*p.parts)


def read_manifest(folder) -> dict:
    folder = Path(folder)
    path = folder / MANIFEST
    if not path.is_file():
        raise ManifestError(f"{folder} is not an export folder: {MANIFEST} is missing")
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise ManifestError(f"{path}: unreadable ({e})") from None
    if not isinstance(data, dict) or data.get("manifest") != FORMAT:
        raise ManifestError(f"{path}: not a {FORMAT} manifest")
    for name in data.get("files", {}):
        _safe_relative(name, folder)
    return data


def prepare(out, overwrite: bool) -> list:
    """Check that ``out`` can take an export; returns the previous export's files to delete."""
    out = Path(out)
    if not out.exists():
        return []
    if not out.is_dir():
        raise OutputFolderError(f"--out {out} exists and is not a folder")
    if not overwrite:
        raise OutputFolderError(f"--out {out} exists; give --overwrite to replace the export there")
    if not (out / MANIFEST).exists():
        if any(out.iterdir()):
            raise OutputFolderError(f"--out {out} holds no previous export ({MANIFEST}); --overwrite replaces only "
                                    "an export's own files")
        return []
    try:
        old = read_manifest(out)
    except ManifestError as e:
        raise OutputFolderError(str(e)) from None
    return [_safe_relative(name, out) for name in old.get("files", {})] + [out / MANIFEST]


def _bytes(data) -> bytes:
    return data if isinstance(data, bytes) else data.encode()


def write_files(out, files: dict, manifest: dict, delete: list) -> dict:
    """Delete ``delete`` (from :func:`prepare`), write ``files`` ({relative path: text or bytes}) and the
    manifest listing them; returns the manifest."""
    out = Path(out)
    for path in delete:
        if path.is_file() or path.is_symlink():
            path.unlink()
    for path in sorted({p.parent for p in delete if p.parent != out}, key=lambda p: -len(p.parts)):
        if path.is_dir() and not any(path.iterdir()):
            path.rmdir()  # a run sub-folder the previous export made, now empty
    manifest = dict(manifest, manifest=FORMAT,
                    files={name: hashlib.sha256(_bytes(data)).hexdigest() for name, data in sorted(files.items())})
    for name, data in sorted(files.items()):
        path = _safe_relative(name, out)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(_bytes(data))
    (out / MANIFEST).write_text(json.dumps(manifest, indent=1, sort_keys=True) + "\n")
    return manifest
