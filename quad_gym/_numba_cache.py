"""The numba cache fence: a cached quad_gym kernel is reused only if none of the sources it
is built from changed.

numba keys a cached function on its own file only, but a compiled kernel also contains
the code of every jitted function it calls or inlines from other modules (the step kernel
holds the wind, the tasks, the mixer and the dynamics) and the constants it folds (the
layouts), so editing ``wind.py`` alone would leave a stale step kernel that runs the old
physics. This module installs a cache locator for the files of this package that keys each
cached function on the content of **its own module and every package module that module
imports, transitively** (:func:`kernel_sources`: the import statements, function-level ones
included, resolved to files under the fenced package folders), and, for kernels built on
``envs/_borrow.py``, on the ``QUAD_GYM_NO_BORROW`` switch. Any edit to a module a kernel is
built from recompiles it; an edit elsewhere (``metric_kernels.py`` for the step kernel)
does not. Imported first by ``quad_gym/__init__.py``, before any kernel is defined.

Every module on an import path counts, numba or not: constants reach a kernel through plain
modules too. A parent package's ``__init__.py`` counts only when a module imports from it.

It subclasses numba's ``InTreeCacheLocator`` (caches stay in ``__pycache__``) and
registers it in ``numba.core.caching.CacheImpl._locator_classes``: internals, hence the
bounded numba version in ``pyproject.toml`` and ``tests/test_speed_fences.py``. If the
hook is missing (an untested numba), import fails with a message instead of risking
stale kernels.

Compiling takes long (the first env step of a fresh install compiles for tens of seconds):
:class:`CompileNotice` says so in one line on stderr before the first kernel of a fenced
package compiles in a process.
"""

from __future__ import annotations

import ast
import functools
import hashlib
import importlib.machinery
import os
import re
import sys

from numba.core import caching, event

_PACKAGE_DIR = os.path.dirname(os.path.abspath(__file__))
#: The module whose build depends on ``QUAD_GYM_NO_BORROW``.
BORROW_MODULE = os.path.join(_PACKAGE_DIR, "envs", "_borrow.py")


def borrow_enabled() -> bool:
    """False when the environment sets ``QUAD_GYM_NO_BORROW=1`` (see ``envs/_borrow.py``)."""
    return os.environ.get("QUAD_GYM_NO_BORROW", "") != "1"


# An import statement: ``import a.b``, ``from .a import b``, parenthesised or continued lines.
_IMPORT = re.compile(rb"^[ \t]*(?:from[ \t]+[\w.]+[ \t]+import[ \t]*(?:\([^)]*\)|[^\n]*(?:\\\n[^\n]*)*)"
                     rb"|import[ \t]+[^\n]*(?:\\\n[^\n]*)*)", re.M)


def _import_nodes(source: bytes, path: str) -> list:
    """The ``Import``/``ImportFrom`` statements of ``source``: each one the scan finds is
    parsed alone (a whole-module parse costs milliseconds per file on every import); if
    one does not parse alone, the whole module is parsed."""
    nodes = []
    for match in _IMPORT.finditer(source):
        try:
            nodes += ast.parse(match.group(0).strip()).body
        except SyntaxError:
            return [n for n in ast.walk(ast.parse(source, filename=path))
                    if isinstance(n, (ast.Import, ast.ImportFrom))]
    return nodes


@functools.lru_cache(maxsize=None)
def _imported_names(path: str, package: str) -> tuple:
    """The absolute module names ``path``'s import statements name (``package``: the one
    its relative imports start from); ``from A import b`` names ``A`` and ``A.b``."""
    with open(path, "rb") as f:
        source = f.read()
    names = []
    for node in _import_nodes(source, path):
        if isinstance(node, ast.Import):
            names += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parts = package.split(".")
                base = ".".join(parts[:len(parts) - node.level + 1])
                module = f"{base}.{node.module}" if node.module else base
            else:
                module = node.module
            names.append(module)
            names += [f"{module}.{a.name}" for a in node.names if a.name != "*"]
    return tuple(dict.fromkeys(names))


def _module_file(name: str):
    """The source file of module ``name`` (None if there is none), found without importing
    anything: from ``sys.modules``, else in its parent package's folders."""
    module = sys.modules.get(name)
    if module is not None:
        path = getattr(module, "__file__", None)
        return os.path.abspath(path) if path else None
    parent, _, leaf = name.rpartition(".")
    if not parent:
        spec = importlib.machinery.PathFinder.find_spec(name)
        return os.path.abspath(spec.origin) if spec is not None and spec.has_location else None
    parent_module = sys.modules.get(parent)
    if parent_module is not None:
        search = list(getattr(parent_module, "__path__", []))
    else:
        parent_file = _module_file(parent)
        is_package = parent_file is not None and os.path.basename(parent_file) == "__init__.py"
        search = [os.path.dirname(parent_file)] if is_package else []
    for folder in search:
        for candidate in (os.path.join(folder, leaf + ".py"), os.path.join(folder, leaf, "__init__.py")):
            if os.path.isfile(candidate):
                return os.path.abspath(candidate)
    return None


def _inside(path: str, dirs: tuple) -> bool:
    return any(path.startswith(d + os.sep) for d in dirs)


@functools.lru_cache(maxsize=None)
def kernel_sources(py_file: str, module_name: str, dirs: tuple) -> tuple:
    """The files a cached function of module ``module_name`` (file ``py_file``) is built
    from: that file and every module under ``dirs`` it imports, transitively (sorted)."""
    py_file = os.path.abspath(py_file)
    seen = {py_file: module_name}
    todo = [py_file]
    while todo:
        path = todo.pop()
        name = seen[path]
        package = name if os.path.basename(path) == "__init__.py" else name.rpartition(".")[0]
        for imported in _imported_names(path, package):
            found = _module_file(imported)
            if found is not None and found.endswith(".py") and found not in seen and _inside(found, dirs):
                seen[found] = imported
                todo.append(found)
    return tuple(sorted(seen))


@functools.lru_cache(maxsize=None)
def _file_digest(path: str) -> str:
    # Once per process: a kernel compiled in this process is what it runs.
    with open(path, "rb") as f:
        return hashlib.sha256(f.read()).hexdigest()


def sources_digest(paths, dirs: tuple) -> str:
    """A digest of ``paths`` (each named relative to the first of ``dirs`` it lies under)
    and their contents, plus the borrow switch when ``envs/_borrow.py`` is among them."""
    h = hashlib.sha256()
    for path in sorted(paths):
        root = next(d for d in dirs if path.startswith(d + os.sep))
        h.update(f"{dirs.index(root)}:{os.path.relpath(path, root)}\0{_file_digest(path)}\0".encode())
    borrow = f"-borrow={borrow_enabled()}" if BORROW_MODULE in paths else ""
    return h.hexdigest() + borrow


class PackageCacheLocator(caching.InTreeCacheLocator):
    """numba's in-tree locator (``__pycache__``; ``NUMBA_CACHE_DIR`` when set; numba's
    user-wide cache directory when neither is writable) for the files under
    ``package_dir``; a function's freshness stamp covers the files it is built from
    (:func:`kernel_sources`), searched under ``stamp_dirs``."""

    package_dir = _PACKAGE_DIR
    stamp_dirs = (_PACKAGE_DIR,)

    def __init__(self, py_func, py_file, cache_path=None):
        super().__init__(py_func, py_file)
        if cache_path is not None:
            self._cache_path = cache_path
        self._module_name = py_func.__module__ or ""

    def sources(self) -> tuple:
        """The files this function's cached code is built from."""
        return kernel_sources(self._py_file, self._module_name, self.stamp_dirs)

    def get_source_stamp(self):
        return (super().get_source_stamp(), sources_digest(self.sources(), self.stamp_dirs))

    def get_disambiguator(self):
        # The borrow and no-borrow builds are cached side by side (a test runs both).
        plain = not borrow_enabled() and BORROW_MODULE in self.sources()
        return super().get_disambiguator() + ("-noborrow" if plain else "")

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
    ``package_dir`` inline or whose constants they fold (the modules imported from there
    join a kernel's stamp). Upper layers fence their own cached kernels this way, e.g.
    ``baselines`` (whose controller kernels inline ``quad_gym``'s mixer and fold its
    vehicle constants) calls ``install(<baselines>, depends_on=(<quad_gym>,))``.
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


class CompileNotice(event.Listener):
    """One line on stderr, before the first kernel of a fenced package compiles in this
    process: compiling takes a while, once; later processes load the kernels from the cache.
    A process whose kernels all come from the cache prints nothing. An env that knows which of
    its kernels are to compile says so first, with their estimate (:meth:`announce`)."""

    # benchmarks/first_step.py: the first step of a fresh install takes 14-15 s here with two processes
    # compiling at once (quad_gym._parallel_compile), 20-21 s with one (QUAD_GYM_COMPILE_AHEAD=0)
    message = ("quad_gym: compiling numba kernels ({name}, ...) for this machine, once (later runs load them "
               "from the cache); the first env step takes about {seconds} s")

    def __init__(self):
        self.said = False

    def announce(self, names, seconds: float) -> None:
        """The line for the kernels ``names`` an env is about to compile, which take about
        ``seconds`` (:func:`quad_gym._parallel_compile.compile_seconds`); once per process."""
        if self.said:
            return
        self.said = True
        print(self.message.format(name=", ".join(names[:2]), seconds=int(5 * round(seconds / 5.0)) or 5),
              file=sys.stderr, flush=True)

    def on_start(self, ev):
        if self.said:
            return
        py_func = ev.data["dispatcher"].py_func
        module = sys.modules.get(py_func.__module__ or "")
        path = os.path.abspath(getattr(module, "__file__", "") or "")
        classes = getattr(getattr(caching, "CacheImpl", None) or getattr(caching, "_CacheImpl", None),
                          "_locator_classes", [])
        if any(path.startswith(getattr(c, "package_dir", "\0") + os.sep) for c in classes):
            one_process = os.environ.get("QUAD_GYM_COMPILE_AHEAD", "1") == "0"
            self.announce([py_func.__name__], 20 if one_process else 15)

    def on_end(self, ev):
        pass


install()
#: The process's notice (:meth:`CompileNotice.announce` for an env's kernels).
NOTICE = CompileNotice()
event.register("numba:compile", NOTICE)
