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


def numba_sources(package_dir: str = _PACKAGE_DIR) -> list:
    """The package's modules that use numba (their content keys every cached kernel)."""
    out = []
    for root, dirs, files in os.walk(package_dir):
        dirs[:] = sorted(d for d in dirs if d != "__pycache__")
        for name in sorted(files):
            if name.endswith(".py"):
                path = os.path.join(root, name)
                with open(path, "rb") as f:
                    if b"numba" in f.read():
                        out.append(path)
    return out


def borrow_enabled() -> bool:
    """False when the environment sets ``QUAD_GYM_NO_BORROW=1`` (see ``envs/_borrow.py``)."""
    return os.environ.get("QUAD_GYM_NO_BORROW", "") != "1"


def sources_digest(package_dir: str = _PACKAGE_DIR) -> str:
    """A digest of every numba module's path (relative) and content, and the borrow switch."""
    h = hashlib.sha256()
    for path in numba_sources(package_dir):
        with open(path, "rb") as f:
            h.update(os.path.relpath(path, package_dir).encode())
            h.update(b"\0")
            h.update(f.read())
    return f"{h.hexdigest()}-borrow={borrow_enabled()}"


# Once per process and package: a kernel compiled in this process is what it runs.
_stamp = functools.lru_cache(maxsize=None)(sources_digest)


def stamp(dirs: tuple) -> str:
    """The freshness stamp of kernels whose code comes from the numba modules under ``dirs``
    (a package and the packages its kernels inline, e.g. ``baselines`` and ``quad_gym``)."""
    return "+".join(_stamp(d) for d in dirs)


class PackageCacheLocator(caching.InTreeCacheLocator):
    """numba's in-tree locator (``__pycache__``; ``NUMBA_CACHE_DIR`` when set; numba's
    user-wide cache directory when neither is writable) for the files under
    ``package_dir``, whose freshness stamp covers all of that package's numba code."""

    package_dir = _PACKAGE_DIR
    stamp_dirs = (_PACKAGE_DIR,)

    def __init__(self, py_func, py_file, cache_path=None):
        super().__init__(py_func, py_file)
        if cache_path is not None:
            self._cache_path = cache_path

    def get_source_stamp(self):
        return (super().get_source_stamp(), stamp(self.stamp_dirs))

    def get_disambiguator(self):
        # The borrow and no-borrow builds are cached side by side (a test runs both).
        return super().get_disambiguator() + ("" if borrow_enabled() else "-noborrow")

    @classmethod
    def from_function(cls, py_func, py_file):
        if not os.path.abspath(py_file).startswith(cls.package_dir + os.sep):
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


def install(package_dir: str = _PACKAGE_DIR, depends_on: tuple = ()) -> type:
    """Put a :class:`PackageCacheLocator` for ``package_dir`` first in numba's locators.

    ``depends_on``: folders of other packages whose numba code the kernels of
    ``package_dir`` inline (their content joins the stamp). Upper layers fence their own
    cached kernels this way, e.g. ``baselines`` (whose controller kernels inline
    ``quad_gym``'s mixer and fold its vehicle constants) calls
    ``install(<baselines>, depends_on=(<quad_gym>,))``.
    """
    package_dir = os.path.abspath(package_dir)
    stamp_dirs = (package_dir, *(os.path.abspath(d) for d in depends_on))
    impl = getattr(caching, "CacheImpl", None) or getattr(caching, "_CacheImpl", None)
    classes = getattr(impl, "_locator_classes", None)
    if not isinstance(classes, list) or not hasattr(caching, "InTreeCacheLocator"):
        import numba

        raise ImportError(
            f"quad_gym: numba {numba.__version__} lacks the cache locator hook that quad_gym's cache fence "
            "(quad_gym/_numba_cache.py) needs to rule out stale compiled kernels; install a numba "
            "version in the range pyproject.toml allows."
        )
    for c in classes:
        if getattr(c, "package_dir", None) == package_dir and getattr(c, "stamp_dirs", None) == stamp_dirs:
            return c
    locator = type("PackageCacheLocator", (PackageCacheLocator,), {"package_dir": package_dir, "stamp_dirs": stamp_dirs})
    classes.insert(0, locator)
    return locator


install()
