"""Compiling across processes: each cached kernel compiles once however many processes need it,
and on an empty cache an env's two kernels compile at once.

**Once.** Processes that start together (the benchmark's workers, a vector env's subprocesses,
the test suite and its helper) used to compile the same kernel side by side, each for the full
time. Here a cached quad_gym kernel compiles under a file lock beside its cache index
(``<index>.nbi.lock`` in numba's cache folder, where numba writes anyway): a process that finds
the lock taken waits, then loads what the other one compiled. The lock is per function and
re-entrant within a process (numba compiles a kernel's callees while it compiles the kernel); a
process waits at most :data:`WAIT_S`, then compiles the kernel itself. The compiled code is the
same either way: the same compiler on the same sources and types. Numba writes each cache file
whole and renames it into place, so no process sees half a file.

**Two at once.** On an empty cache an env's first ``reset()`` compiled the reset kernel and its
first ``step()`` the step kernel (and, with ``estimator="ekf"``, the estimator's two), one after
the other on one core. At its first reset ``QuadBatch`` lists the kernels it is about to call;
where two or more are not cached, :func:`compile_ahead` starts a helper process (:func:`_main` in
a fresh interpreter) that compiles all but the first, in order, for the env's exact argument
types, while this process compiles the first; then :func:`compile_unclaimed` takes the helper's
list from the other end. A call that needs a kernel the helper is compiling waits on its lock and
loads it (``benchmarks/first_step.py`` measures the first step). A helper still running when
this process exits is stopped. ``QUAD_GYM_COMPILE_AHEAD=0`` starts no helper.

Each kernel is named to the helper as ``(module, name, key)`` (``quad_gym.envs.kernel``'s
``STEP_KERNELS[case]``) with its signature as pickled numba types, over the helper's stdin:
nothing a user wrote reaches it. Both mechanisms use numba internals (``Dispatcher.compile``, the cache
index), fenced by ``tests/test_parallel_compile.py`` and the numba range in ``pyproject.toml``.
"""

from __future__ import annotations

import atexit
import importlib
import os
import pickle
import subprocess
import sys
import threading
import time

from numba.core import dispatcher as _dispatcher_module
from numba.core import sigutils

from ._numba_cache import NOTICE, PackageCacheLocator

try:
    import fcntl
except ImportError:  # not POSIX: every process compiles for itself, as numba does
    fcntl = None

__all__ = ["compile_ahead", "compile_seconds", "compile_unclaimed", "enabled", "is_cached", "lock_path"]

#: The environment switch: ``0`` starts no compile-ahead helper.
SWITCH = "QUAD_GYM_COMPILE_AHEAD"
#: How long a process waits for another one's compilation before compiling the kernel itself.
WAIT_S = 600.0
_POLL_S = 0.05

_helpers: list = []  # helper processes, stopped at exit if still running
_held: dict = {}  # lock path -> [file descriptor, depth] for the locks this process holds
_held_guard = threading.Lock()


def enabled() -> bool:
    """False when the environment sets ``QUAD_GYM_COMPILE_AHEAD=0``."""
    return os.environ.get(SWITCH, "1") != "0"


# -- once: a file lock per cached function ------------------------------------------------

def lock_path(dispatcher) -> str | None:
    """The lock file of a cached quad_gym kernel (beside its cache index), or None for a
    function without a cache or outside the fenced packages."""
    cache = getattr(dispatcher, "_cache", None)
    cache_file = getattr(cache, "_cache_file", None)
    impl = getattr(cache, "_impl", None)
    if cache_file is None or not isinstance(getattr(impl, "locator", None), PackageCacheLocator):
        return None
    return cache_file._index_path + ".lock"


def _acquire(path: str, wait: bool = True) -> bool:
    """Take the lock at ``path`` (re-entrant in this process); False if not taken: without
    ``fcntl``, when the file cannot be opened, after :data:`WAIT_S`, or at once when another
    process holds it and ``wait`` is False. A caller that waited in vain compiles unlocked."""
    with _held_guard:
        if path in _held:
            _held[path][1] += 1
            return True
    if fcntl is None:
        return False
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0), 0o644)
    except OSError:
        return False
    deadline = time.monotonic() + WAIT_S
    while True:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            break
        except BlockingIOError:
            if not wait or time.monotonic() > deadline:
                os.close(fd)
                return False
            time.sleep(_POLL_S)
        except OSError:
            os.close(fd)
            return False
    with _held_guard:
        _held[path] = [fd, 1]
    return True


def _release(path: str) -> None:
    with _held_guard:
        entry = _held[path]
        entry[1] -= 1
        if entry[1]:
            return
        del _held[path]
    os.close(entry[0])  # closing the descriptor releases the lock


_numba_compile = _dispatcher_module.Dispatcher.compile


def _compile_once(self, sig):
    """``Dispatcher.compile`` under the function's lock (:func:`lock_path`): a process that
    waited finds the kernel in the cache, which numba's compile loads before compiling."""
    path = lock_path(self)
    if path is None or tuple(sigutils.normalize_signature(sig)[0]) in self.overloads:
        return _numba_compile(self, sig)
    locked = _acquire(path)
    try:
        return _numba_compile(self, sig)
    finally:
        if locked:
            _release(path)


_dispatcher_module.Dispatcher.compile = _compile_once


# -- two at once: a helper compiling ahead ----------------------------------------------------

def signature(dispatcher, args) -> tuple:
    """The numba argument types ``dispatcher`` would compile ``args`` for (as a call does)."""
    return tuple(dispatcher.typeof_pyval(a) for a in args)


def is_cached(dispatcher, sig) -> bool:
    """True if ``dispatcher`` has the signature ``sig`` compiled in this process or in its cache
    (a kernel without a cache counts as cached: a helper could not hand it over)."""
    if sig in dispatcher.overloads:
        return True
    cache_file = getattr(dispatcher._cache, "_cache_file", None)
    if cache_file is None:
        return True
    key = dispatcher._cache._index_key(sig, dispatcher.targetctx.codegen())
    return key in cache_file._load_index()


def _find(module: str, name: str, key):
    found = getattr(importlib.import_module(module), name)
    return found if key is None else found[key]


# (-c, not -m: run as __main__ this module would patch numba a second time, with a second lock table)
_HELPER = f"import sys; from {__name__} import _main; sys.exit(_main())"


#: About how long each env kernel compiles alone on an empty cache, in seconds, on the 2-core
#: machines this project is measured on (``benchmarks/first_step.py``, one process: the default
#: env's reset and step kernels 10 + 12 s, of 21-22 s; the EKF env's 44 s with its estimator's 2
#: and 18 s; the callees the reset and step kernels share compile once, with the first).
COMPILE_SECONDS = {"start_episodes": 10.0, "step_kernel": 12.0, "estimator_reset": 2.0, "estimator_step": 18.0}


def compile_seconds(names, helper: bool) -> float:
    """The first step's rough compile time for the kernels ``names`` (:data:`COMPILE_SECONDS`; 2 s for
    another): their sum in one process; with the helper, the longest of them or 0.65 of the sum,
    whichever is more (measured: the default env 15 s, the EKF env 27 s)."""
    costs = [COMPILE_SECONDS.get(n, 2.0) for n in names]
    total = sum(costs)
    return max(max(costs), 0.65 * total) if helper and len(costs) > 1 else total


def compile_ahead(kernels) -> tuple:
    """``kernels``: ``(module, name, key, args)`` of the kernels this process is about to call, in
    the order it calls them (``module.name``, or ``module.name[key]`` where ``key`` is not None,
    called with ``args``). Where two or more are neither compiled nor cached, a helper process
    compiles all but the first, in order, while this process goes on to compile the first.
    Where any is to compile, the process's compile notice names them first, with their estimate
    (:func:`compile_seconds`), with or without the helper.
    Returns the kernels handed to the helper, for :func:`compile_unclaimed` (empty where nothing
    is to gain, the switch is off or the helper did not start)."""
    todo = []
    for module, name, key, args in kernels:
        dispatcher = _find(module, name, key)
        sig = signature(dispatcher, args)
        if not is_cached(dispatcher, sig):
            todo.append((module, name, key, sig, dispatcher))
    if todo:
        names = [item[4].py_func.__name__ for item in todo]
        NOTICE.announce(names, compile_seconds(names, helper=enabled()))
    ahead = tuple(todo[1:])
    if not ahead or not enabled():
        return ()
    payload = pickle.dumps([item[:4] for item in ahead])
    # The helper imports what this process imported: the same quad_gym, hence the same cache.
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in sys.path if p))
    try:
        process = subprocess.Popen([sys.executable, "-c", _HELPER], stdin=subprocess.PIPE,
                                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    except OSError:
        return ()
    try:
        process.stdin.write(payload)
        process.stdin.close()
    except OSError:  # it died at start: this process compiles the kernels itself
        process.kill()
        process.wait()
        return ()
    _helpers[:] = [h for h in _helpers if h[1].poll() is None]  # (reaps the finished ones)
    _helpers.append((os.getpid(), process))
    return ahead


def compile_unclaimed(ahead) -> None:
    """Compile, from the last, the kernels of :func:`compile_ahead` that its helper has not
    started (their locks are free): the helper works forward, this process backward, and they
    meet in the middle; one the helper holds is left to it (the call that needs it waits)."""
    for _module, _name, _key, sig, dispatcher in reversed(ahead):
        path = lock_path(dispatcher)
        if path is None or sig in dispatcher.overloads or not _acquire(path, wait=False):
            continue
        try:
            dispatcher.compile(sig)  # or loads it, if the helper finished it meanwhile
        finally:
            _release(path)


@atexit.register
def _stop_helpers() -> None:
    for owner, process in _helpers:
        if owner == os.getpid() and process.poll() is None:  # (a forked child leaves its parent's helpers alone)
            process.kill()
            process.wait()


def _main() -> int:
    for module, name, key, sig in pickle.loads(sys.stdin.buffer.read()):
        _find(module, name, key).compile(sig)
    return 0
