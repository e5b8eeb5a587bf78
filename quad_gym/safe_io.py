"""File primitives for every file quad_gym reads or writes from a folder someone else may control.

Writes never follow a symbolic link: a file is written into a new temporary file in the same
folder (``O_CREAT | O_EXCL | O_NOFOLLOW``), fsynced and renamed over the destination
(:func:`write_bytes`, :func:`write_text`, :func:`write_json`, :func:`atomic_open`); an append
(:func:`open_append`) and a lock file (:func:`open_lock`) open with ``O_NOFOLLOW``. A
destination or a folder that is a symbolic link is refused with one :class:`UnsafePathError`
line and its target is left untouched. :func:`atomic_folder` writes a group of files (a
checkpoint) into a temporary folder and renames it into place, so they appear together or not
at all.

Reads open regular files only (a FIFO, a device or a folder is refused by name, without
blocking: ``O_NONBLOCK`` then ``fstat``) and stop at a size cap per kind of file
(:data:`JSON_MAX_BYTES`, :data:`WEIGHTS_MAX_BYTES`, :data:`LINE_MAX_BYTES`), named in the
error. JSON-lines files are read line by line (:func:`iter_lines`), never whole.

Standard library only (no numpy): any layer can use it.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import shutil
import stat
from pathlib import Path

__all__ = ["UnsafePathError", "FileTooLargeError", "JSON_MAX_BYTES", "WEIGHTS_MAX_BYTES", "LINE_MAX_BYTES",
           "TEXT_MAX_BYTES", "read_bytes", "read_text", "read_json", "iter_lines", "open_regular", "write_bytes",
           "write_text", "write_json", "atomic_open", "open_append", "open_lock", "atomic_folder",
           "recover_folder", "check_writable_folder", "save_figure", "copy_file", "read_json_lines"]

#: JSON metadata (``config.json``, ``policy.json``, ``obs_norm.json``, ``set.json``, ...): 16 MiB
#: is over 100x the largest shipped one (a 256x256 policy's ``policy.json`` is a few kB).
JSON_MAX_BYTES = 16 << 20
#: Weights and training state (``*.safetensors``): 1 GiB (a replay buffer of 300k steps is ~100 MB).
WEIGHTS_MAX_BYTES = 1 << 30
#: One line of a JSON-lines file (``results.jsonl``, ``traces.jsonl``, ``stages.jsonl``): 16 MiB.
LINE_MAX_BYTES = 16 << 20
#: Other text read whole (tables, CSV logs, README): 64 MiB.
TEXT_MAX_BYTES = 64 << 20

_NOFOLLOW = getattr(os, "O_NOFOLLOW", 0)
_CLOEXEC = getattr(os, "O_CLOEXEC", 0)
_NONBLOCK = getattr(os, "O_NONBLOCK", 0)


class UnsafePathError(OSError):
    """A path that is not a regular file where one is read, or a symbolic link where a file
    is written (one line naming it). An ``OSError``: callers that report I/O errors report it."""

    def __str__(self) -> str:
        return self.args[0] if self.args else super().__str__()


class FileTooLargeError(ValueError):
    """A file (or one line of it) over its kind's size cap."""


def _mib(n: int) -> str:
    return f"{n / (1 << 20):g} MiB"


def _kind(mode: int) -> str:
    for test, name in ((stat.S_ISDIR, "a folder"), (stat.S_ISFIFO, "a FIFO"), (stat.S_ISCHR, "a character device"),
                       (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"), (stat.S_ISLNK, "a symbolic link")):
        if test(mode):
            return name
    return "not a regular file"


# ---------------------------------------------------------------------------------------
# Reads
# ---------------------------------------------------------------------------------------
def open_regular(path, what: str = "file", follow: bool = True) -> int:
    """A read-only descriptor of ``path``, refused (:class:`UnsafePathError`) unless it is a
    regular file; opened non-blocking, so a FIFO never hangs, then set back to blocking.
    ``follow=False`` also refuses a symbolic link. A missing file raises ``FileNotFoundError``."""
    flags = os.O_RDONLY | _CLOEXEC | _NONBLOCK | (0 if follow else _NOFOLLOW)
    try:
        fd = os.open(path, flags)
    except FileNotFoundError:
        raise FileNotFoundError(f"{what} not found: {path}") from None
    except OSError as e:
        if not follow and os.path.islink(path):
            raise UnsafePathError(f"{what} {path} is a symbolic link; refusing to follow it") from None
        if os.path.isdir(path):
            raise UnsafePathError(f"{what} {path} is a folder, not a regular file") from None
        raise UnsafePathError(f"cannot open {what} {path}: {e.strerror or e}") from None
    return _regular_blocking(fd, lambda kind: f"{what} {path} is {kind}, not a regular file")


def read_bytes(path, what: str = "file", cap: int = JSON_MAX_BYTES, follow: bool = True) -> bytes:
    """The contents of the regular file ``path``, at most ``cap`` bytes (else :class:`FileTooLargeError`)."""
    fd = open_regular(path, what, follow)
    with os.fdopen(fd, "rb") as f:
        if os.fstat(f.fileno()).st_size > cap:
            raise FileTooLargeError(f"{what} {path} is larger than the {_mib(cap)} allowed for it")
        data = f.read(cap + 1)  # a file that grows while read is still capped
    if len(data) > cap:
        raise FileTooLargeError(f"{what} {path} is larger than the {_mib(cap)} allowed for it")
    return data


def read_text(path, what: str = "file", cap: int = JSON_MAX_BYTES, follow: bool = True) -> str:
    """:func:`read_bytes` decoded as UTF-8 (``ValueError`` naming the file if it is not)."""
    data = read_bytes(path, what, cap, follow)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise ValueError(f"{what} {path} is not UTF-8 text (byte {e.start})") from None


def read_json(path, what: str = "JSON file", cap: int = JSON_MAX_BYTES, follow: bool = True):
    """The JSON value of the regular file ``path`` (at most ``cap`` bytes); ``ValueError`` naming
    the file when it is not JSON (NaN and infinities are not JSON either)."""
    text = read_text(path, what, cap, follow)

    def constant(name):
        raise ValueError(f"{name} is not a JSON number")

    try:
        return json.loads(text, parse_constant=constant)
    except (ValueError, RecursionError) as e:
        raise ValueError(f"{what} {path} is not valid JSON ({type(e).__name__}: {e})") from None


def iter_lines(path, what: str = "JSON-lines file", cap: int = LINE_MAX_BYTES):
    """The lines of the regular file ``path``, one at a time (bytes, newline stripped); a line
    longer than ``cap`` is read in pieces, discarded and given as ``None`` (the caller counts it)."""
    fd = open_regular(path, what)
    with os.fdopen(fd, "rb") as f:
        while True:
            line = f.readline(cap + 1)
            if not line:
                return
            if len(line) > cap and not line.endswith(b"\n"):
                while line and not line.endswith(b"\n"):  # the rest of the over-long line
                    line = f.readline(1 << 20)
                yield None
                continue
            yield line.rstrip(b"\r\n")


# ---------------------------------------------------------------------------------------
# Writes
# ---------------------------------------------------------------------------------------
def _check_destination(path: Path, what: str) -> None:
    """Refuse a destination that is (or sits in a folder that is) a symbolic link, or that
    exists and is not a regular file."""
    parent = path.parent
    if os.path.islink(parent):
        raise UnsafePathError(f"cannot write {what} {path}: its folder {parent} is a symbolic link")
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        return
    if stat.S_ISLNK(st.st_mode):
        raise UnsafePathError(f"cannot write {what} {path}: it is a symbolic link (not followed; its target is "
                              "left untouched). Remove it or choose another folder")
    if not stat.S_ISREG(st.st_mode):
        raise UnsafePathError(f"cannot write {what} {path}: it is {_kind(st.st_mode)}, not a regular file")


def check_writable_folder(folder, what: str = "output folder") -> Path:
    """``folder`` if it is a real folder (not a symbolic link to one), else :class:`UnsafePathError`."""
    folder = Path(folder)
    if os.path.islink(folder):
        raise UnsafePathError(f"{what} {folder} is a symbolic link; refusing to write through it")
    if folder.exists() and not folder.is_dir():
        raise UnsafePathError(f"{what} {folder} is a file, not a folder")
    return folder


def _temp_file(path: Path) -> tuple[int, Path]:
    for _ in range(100):
        tmp = path.with_name(f".{path.name}.{os.getpid()}.{os.urandom(4).hex()}.tmp")
        try:
            return os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | _NOFOLLOW | _CLOEXEC, 0o666), tmp
        except FileExistsError:
            continue
    raise FileExistsError(f"cannot create a temporary file beside {path}")  # pragma: no cover


def _fsync_folder(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY | _CLOEXEC)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_open(path, mode: str = "w", what: str = "file", encoding: str = "utf-8", newline=None):
    """A file object writing a temporary file beside ``path``; on a clean exit it is fsynced and
    renamed over ``path`` (a symbolic link there is refused, never followed); on an error it is
    removed and ``path`` is left as it was."""
    path = Path(path)
    _check_destination(path, what)
    fd, tmp = _temp_file(path)
    try:
        raw = os.fdopen(fd, "wb")
        f = raw if "b" in mode else io.TextIOWrapper(raw, encoding=encoding, newline=newline)
        with f:
            yield f
            f.flush()
            os.fsync(raw.fileno())
        _check_destination(path, what)
        os.replace(tmp, path)  # rename replaces a link planted meanwhile, never writes through it
    except BaseException as e:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if type(e) is OSError and e.errno and not e.filename:  # a full disk: say which file it was
            raise OSError(e.errno, f"{e.strerror}: cannot write {what} {path}") from None
        raise
    _fsync_folder(path.parent)


def write_bytes(path, data: bytes, what: str = "file") -> None:
    """Write ``data`` to ``path`` atomically, never through a symbolic link (:func:`atomic_open`)."""
    with atomic_open(path, "wb", what) as f:
        f.write(data)


def write_text(path, text: str, what: str = "file", encoding: str = "utf-8") -> None:
    """Write ``text`` to ``path`` atomically, never through a symbolic link (:func:`atomic_open`)."""
    write_bytes(path, text.encode(encoding), what)


def write_json(path, obj, what: str = "JSON file", **dumps_kwargs) -> None:
    """``json.dumps(obj, **dumps_kwargs) + "\\n"`` written with :func:`write_text`."""
    write_text(path, json.dumps(obj, **dumps_kwargs) + "\n", what)


def _open_nofollow(path: Path, flags: int, what: str) -> int:
    _check_destination(path, what)
    try:
        fd = os.open(path, flags | _NOFOLLOW | _CLOEXEC | _NONBLOCK, 0o666)
    except OSError:
        if os.path.islink(path):
            raise UnsafePathError(f"cannot write {what} {path}: it is a symbolic link (not followed)") from None
        raise
    return _regular_blocking(fd, lambda kind: f"cannot write {what} {path}: it is {kind}, not a regular file")


def _regular_blocking(fd: int, refusal) -> int:
    """``fd`` if it is a regular file, made blocking again (it was opened non-blocking so that a
    FIFO cannot hang the open); else it is closed and :class:`UnsafePathError` ``refusal(kind)`` raised."""
    st = os.fstat(fd)
    if not stat.S_ISREG(st.st_mode):
        os.close(fd)
        raise UnsafePathError(refusal(_kind(st.st_mode)))
    if _NONBLOCK:
        import fcntl

        fcntl.fcntl(fd, fcntl.F_SETFL, fcntl.fcntl(fd, fcntl.F_GETFL) & ~_NONBLOCK)
    return fd


def open_append(path, what: str = "file", encoding: str = "utf-8", newline=None):
    """A text file appending to ``path`` (created if missing): ``O_APPEND | O_NOFOLLOW``, a
    regular file only (opened read-write, so its descriptor can also ``os.pread`` the file's end)."""
    fd = _open_nofollow(Path(path), os.O_RDWR | os.O_APPEND | os.O_CREAT, what)
    return open(fd, "a", encoding=encoding, newline=newline)


def open_lock(path, what: str = "lock file"):
    """A read-write text file on ``path`` (created if missing, not truncated): ``O_NOFOLLOW``,
    a regular file only; for an ``fcntl`` lock."""
    fd = _open_nofollow(Path(path), os.O_RDWR | os.O_CREAT, what)
    return open(fd, "r+", encoding="utf-8")


# ---------------------------------------------------------------------------------------
# Folders written as a whole
# ---------------------------------------------------------------------------------------
def _old(dest: Path) -> Path:
    return dest.with_name(f".{dest.name}.old")


def recover_folder(dest) -> Path:
    """Finish or undo an interrupted :func:`atomic_folder` swap of ``dest``: if ``dest`` is
    missing, its previous version (kept while the new one was renamed in) comes back; a
    leftover previous version beside a complete ``dest`` is removed."""
    dest = Path(dest)
    old = _old(dest)
    if os.path.isdir(old) and not os.path.islink(old):
        if not os.path.lexists(dest):
            os.rename(old, dest)
        else:
            shutil.rmtree(old, ignore_errors=True)
    return dest


@contextlib.contextmanager
def atomic_folder(dest, what: str = "folder"):
    """Yield a new temporary folder beside ``dest`` to write files into; on a clean exit every
    file in it and the folder are fsynced and it replaces ``dest`` (renamed in; the previous
    ``dest`` renamed aside first and deleted after), so readers see the old set of files or the
    new one, never a mix. On an error the temporary folder is deleted and ``dest`` is unchanged."""
    dest = Path(dest)
    check_writable_folder(dest.parent, f"folder of {what}")
    if os.path.islink(dest):
        raise UnsafePathError(f"cannot write {what} {dest}: it is a symbolic link (not followed)")
    if os.path.lexists(dest) and not os.path.isdir(dest):
        raise UnsafePathError(f"cannot write {what} {dest}: it is a file, not a folder")
    recover_folder(dest)
    tmp = dest.with_name(f".{dest.name}.{os.getpid()}.{os.urandom(4).hex()}.new")
    os.mkdir(tmp)
    try:
        yield tmp
        for entry in os.scandir(tmp):
            if entry.is_file(follow_symlinks=False):
                fd = os.open(entry.path, os.O_RDONLY | _CLOEXEC | _NOFOLLOW)
                try:
                    os.fsync(fd)
                finally:
                    os.close(fd)
        _fsync_folder(tmp)
        old = _old(dest)
        if os.path.lexists(dest):
            os.rename(dest, old)
        os.rename(tmp, dest)
        _fsync_folder(dest.parent)
        shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        recover_folder(dest)  # renamed aside but the new one not in: the previous one comes back
        raise


def save_figure(fig, path, **savefig_kwargs) -> None:
    """``fig.savefig`` (matplotlib) into ``path`` atomically, never through a symbolic link; the
    format from the suffix."""
    path = Path(path)
    with atomic_open(path, "wb", "plot") as f:
        fig.savefig(f, format=path.suffix.lstrip(".") or "png", **savefig_kwargs)


def copy_file(src, dst, what: str = "file", cap: int = WEIGHTS_MAX_BYTES) -> None:
    """Copy the regular file ``src`` (at most ``cap`` bytes) to ``dst`` with :func:`write_bytes`
    (never through a symbolic link at ``dst``; ``shutil.copy`` would write through one)."""
    write_bytes(dst, read_bytes(src, what, cap), what)


def read_json_lines(path, what: str = "JSON-lines file", cap: int = LINE_MAX_BYTES) -> list:
    """The JSON value of every non-blank line of ``path`` (read line by line, each at most
    ``cap`` bytes); ``ValueError`` naming the file and line otherwise."""
    out = []
    for k, line in enumerate(iter_lines(path, what, cap), 1):
        if line is None:
            raise FileTooLargeError(f"{what} {path}: line {k} is longer than the {_mib(cap)} allowed")
        if line.strip():
            try:
                out.append(json.loads(line))
            except (ValueError, RecursionError) as e:
                raise ValueError(f"{what} {path}: line {k} is not JSON ({e})") from None
    return out
