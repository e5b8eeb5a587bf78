"""The numba cache fence: a cached quad_gym kernel is reused only if no numba source changed.

numba keys a cached function on its own file only, but a compiled kernel also contains
the code of every jitted function it calls or inlines from other modules (the step kernel
holds the wind, the tasks, the mixer and the dynamics), so editing ``wind.py`` alone would
leave a stale step kernel that runs the old physics. This module installs a cache locator
for the files of this package that keys every cached function on the content of **all**
the package's numba modules (any ``.py`` file under ``quad_gym/`` that imports numba) and
on the ``QUAD_GYM_NO_BORROW`` switch; any edit there recompiles, nothing stale can run.
Imported first by ``quad_gym/__init__.py``, before any kernel is defined.

It subclasses numba's ``InTreeCacheLocator`` (caches stay in ``__pycache__``) and
registers it in ``numba.core.caching.CacheImpl._locator_classes``: internals, hence the
bounded numba version in ``pyproject.toml`` and ``tests/test_speed_fences.py``. If the
hook is missing (an untested numba), import fails with a message instead of risking
stale kernels.
"""

from __future__ import annotations

import functools
import hashlib
import os

from numba.core import caching

_PACKAGE_DIR = os.path.dirname(os.path.abspath(__file__))


def numba_sources() -> list:
    """The package's modules that use numba (their content keys every cached kernel)."""
    out = []
    for root, dirs, files in os.walk(_PACKAGE_DIR):
        dirs[:] = sorted(d for d in dirs if d != "__pycache__")
        for name in sorted(files):
            if name.endswith(".py"):
                path = os.path.join(root, name)
                with open(path, "rb") as f:
                    if b"numba" in f.read():
                        out.append(path)
    return out


def _borrow_enabled() -> bool:
    return os.environ.get("QUAD_GYM_NO_BORROW", "") != "1"


@functools.lru_cache(maxsize=None)
def sources_stamp() -> str:
    """A digest of every numba module's path and content, and the borrow switch (once per
    process: a kernel compiled in this process is what this process runs)."""
    h = hashlib.sha256()
    for path in numba_sources():
        with open(path, "rb") as f:
            h.update(os.path.relpath(path, _PACKAGE_DIR).encode())
            h.update(f.read())
    return f"{h.hexdigest()}-borrow={_borrow_enabled()}"


class PackageCacheLocator(caching.InTreeCacheLocator):
    """numba's in-tree locator (``__pycache__``, or numba's user-wide cache directory when
    that is not writable, or ``NUMBA_CACHE_DIR`` when set) whose freshness stamp covers all
    of quad_gym's numba code."""

    def __init__(self, py_func, py_file, cache_path=None):
        super().__init__(py_func, py_file)
        if cache_path is not None:
            self._cache_path = cache_path

    def get_source_stamp(self):
        return (super().get_source_stamp(), sources_stamp())

    def get_disambiguator(self):
        # The borrow and no-borrow builds are cached side by side (a test runs both).
        return super().get_disambiguator() + ("" if _borrow_enabled() else "-noborrow")

    @classmethod
    def from_function(cls, py_func, py_file):
        if not os.path.abspath(py_file).startswith(_PACKAGE_DIR + os.sep):
            return None
        from numba.core import config
        from numba.misc.appdirs import AppDirs

        sub = cls.get_suitable_cache_subpath(py_file)
        candidates = [os.path.join(config.CACHE_DIR, sub)] if config.CACHE_DIR else []
        candidates += [None, os.path.join(AppDirs(appname="numba", appauthor=False).user_cache_dir, sub)]
        for path in candidates:
            self = cls(py_func, py_file, path)
            try:
                self.ensure_cache_path()
            except OSError:
                continue
            return self
        return None


def install() -> None:
    impl = getattr(caching, "CacheImpl", None)
    classes = getattr(impl, "_locator_classes", None)
    if not isinstance(classes, list):
        import numba

        raise ImportError(
            f"quad_gym: numba {numba.__version__} has no cache locator hook; the cache fence "
            "(quad_gym._numba_cache) cannot guard against stale kernels. Install a numba version "
            "in the range pyproject.toml allows."
        )
    if not any(c is PackageCacheLocator or c.__name__ == "PackageCacheLocator" for c in classes):
        classes.insert(0, PackageCacheLocator)


install()
