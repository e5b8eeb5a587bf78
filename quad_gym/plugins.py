"""Controllers and commands by name, through package entry points.

``quad_gym`` imports and names nothing above itself. Packages that provide a controller or
a ``quad-gym`` subcommand (the upper layers of this project, or any third-party package)
declare it as an entry point in their ``pyproject.toml``::

    [project.entry-points."quad_gym.controllers"]
    lqr = "my_controllers.lqr:LQR"

    [project.entry-points."quad_gym.commands"]
    mytool = "my_controllers.cli:main"

and ``quad_gym`` finds it by name through :func:`importlib.metadata.entry_points`.
A controller entry point names a controller class, called as ``cls(vehicle=, dt=,
num_envs=)`` (the interface of ``QuadAGDIEnv``'s residual mode); a command entry point a
``main(argv) -> int``.

Running from a source checkout: when ``quad_gym`` is imported from a folder whose
``pyproject.toml`` is this distribution's, that file's entry points stand for this
distribution's (an uninstalled checkout has no metadata, and an editable install's
metadata is as old as its last ``pip install``); other installed distributions add theirs
either way. The first declaration of a name wins, this distribution's first.
"""

from __future__ import annotations

import re
import sys
from importlib import metadata
from pathlib import Path

__all__ = ["CONTROLLERS", "COMMANDS", "entry_points", "names", "load", "controller_class", "controller_names",
           "extras_providing", "clear_cache", "registered_name", "name_from_file", "import_target", "LAYERS"]

CONTROLLERS = "quad_gym.controllers"
COMMANDS = "quad_gym.commands"
DISTRIBUTION = "quad_gym"

_cache: dict = {}


def _normalize(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def checkout_project() -> dict | None:
    """The ``[project]`` table of the checkout ``quad_gym`` is imported from, or None
    (installed normally, no such file, or Python < 3.11 without ``tomllib``)."""
    key = ("project",)
    if key not in _cache:
        project = None
        path = Path(__file__).resolve().parent.parent / "pyproject.toml"
        try:
            import tomllib

            if path.is_file():
                data = tomllib.loads(path.read_text(encoding="utf-8")).get("project", {})
                if _normalize(str(data.get("name", ""))) == _normalize(DISTRIBUTION):
                    project = data
        except (ImportError, OSError, ValueError):
            project = None
        _cache[key] = project
    return _cache[key]


def entry_points(group: str) -> dict:
    """``{name: importlib.metadata.EntryPoint}`` of ``group``, this distribution's first."""
    key = (group, tuple(sys.path))
    if key in _cache:
        return _cache[key]
    own = _normalize(DISTRIBUTION)
    project = checkout_project()
    found: dict = {}
    if project is not None:
        for name, value in project.get("entry-points", {}).get(group, {}).items():
            found[name] = metadata.EntryPoint(name=name, value=value, group=group)
    installed = sorted(metadata.entry_points(group=group),
                       key=lambda ep: (ep.dist is None or _normalize(ep.dist.name) != own,
                                       "" if ep.dist is None else _normalize(ep.dist.name)))
    for ep in installed:
        if project is not None and ep.dist is not None and _normalize(ep.dist.name) == own:
            continue  # the checkout's pyproject.toml speaks for this distribution
        found.setdefault(ep.name, ep)
    _cache[key] = found
    return found


def names(group: str) -> tuple:
    """Registered names of ``group``, in declaration order."""
    return tuple(entry_points(group))


def load(group: str, name: str, what: str = "name"):
    """The object registered as ``name`` in ``group``; ``ValueError`` naming the registered ones
    when there is none. Import errors of the providing package propagate."""
    eps = entry_points(group)
    if name not in eps:
        raise ValueError(f"unknown {what} {name!r}; registered: {', '.join(eps) or 'none'} "
                         f"(entry point group {group!r})")
    return eps[name].load()


#: The layer packages that once were top-level modules (now subpackages of ``quad_gym``):
#: files written before the move name their paths without the ``quad_gym.`` prefix.
LAYERS = ("baselines", "train", "bench")


def import_target(value: str) -> str:
    """A ``"module:attr"`` path with a legacy top-level layer module put under ``quad_gym``."""
    module, sep, attr = value.partition(":")
    if module.partition(".")[0] in LAYERS:
        module = "quad_gym." + module
    return module + sep + attr


def registered_name(group: str, value) -> str | None:
    """The registered name ``value`` stands for: itself when registered in ``group``, the name
    whose entry point targets the ``"module:attr"`` path ``value`` (a legacy layer path, one
    without its ``quad_gym.`` prefix, included), else None. Imports nothing."""
    if not isinstance(value, str):
        return None
    eps = entry_points(group)
    if value in eps:
        return value
    if ":" not in value:
        return None
    target = import_target(value.strip())
    return next((name for name, ep in eps.items() if import_target(ep.value.strip()) == target), None)


def name_from_file(group: str, value, source, key: str, allow_imports=(), what: str = "controller") -> str:
    """A plugin name read from a file (``source``, at ``key``), resolved through the registry
    only: a registered name, or a ``"module:attr"`` equal to a registered entry point's target
    (returned as that name). Any other import path is a one-line ``ValueError`` naming the file
    and key, unless its module (or a package above it) is in ``allow_imports``, the modules the
    user named with ``--allow-import`` (then it is returned as given). Imports nothing."""
    name = registered_name(group, value)
    if name is not None:
        return name
    if isinstance(value, str) and ":" in value:
        module = value.partition(":")[0].strip()
        for allowed in allow_imports or ():
            if module == allowed or module.startswith(allowed + "."):
                return value
    registered = ", ".join(entry_points(group)) or "none"
    hint = (f" (to import it anyway, pass --allow-import {value.partition(':')[0].strip()}, or allow_imports= "
            "in Python)" if isinstance(value, str) and ":" in value else "")
    raise ValueError(f"{source}: {key} {value!r} is not a registered {what} (registered: {registered}); "
                     f"files name registered plugins, never code to import{hint}")


def controller_class(name: str):
    """The controller class registered as ``name`` (group ``quad_gym.controllers``)."""
    return load(CONTROLLERS, name, "controller")


def controller_names() -> tuple:
    """Names of the registered controllers, in declaration order."""
    return names(CONTROLLERS)


def extras_providing(module: str) -> list:
    """The extras of this distribution whose requirements include the package of ``module``
    (e.g. ``"matplotlib"`` -> ``["plot", "test", "bench"]``), for install hints."""
    top = _normalize(module.partition(".")[0])
    project = checkout_project()
    reqs = []
    if project is not None:
        for extra, items in project.get("optional-dependencies", {}).items():
            reqs += [(extra, r) for r in items]
    else:
        try:
            for r in metadata.requires(DISTRIBUTION) or []:
                m = re.search(r"extra\s*==\s*['\"]([^'\"]+)['\"]", r)
                if m:
                    reqs.append((m.group(1), r))
        except metadata.PackageNotFoundError:
            pass
    out = []
    for extra, r in reqs:
        dist = re.match(r"\s*([A-Za-z0-9._-]+)", r)
        if dist and _normalize(dist.group(1)) == top and extra not in out:
            out.append(extra)
    return out


def clear_cache() -> None:
    """Forget what was found (after installing a package in this process)."""
    _cache.clear()
