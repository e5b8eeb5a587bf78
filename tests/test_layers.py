"""The layer rule as data: which part of quad_gym may import which, function-level imports included.

    quad_gym core  <  quad_gym.baselines  <  quad_gym.train.inference  <  {quad_gym.train, quad_gym.bench}

A layer imports only layers below it; training and the bench are independent of each other (the
bench flies policies through ``quad_gym.train.inference`` alone), and no module imports itself back
through a circle. ``quad_gym.train.config`` and ``quad_gym.train.run_folder`` are the run folder's schema (what
``config.json`` holds, the file names): reading a policy needs them, so they sit in the inference layer;
so does ``quad_gym.train.export`` (an entrant written out as C or ONNX: it reads policies, never trains).
Imports inside functions are read too (an AST walk, not the import system); above the core they are
allowed only for the optional heavy dependencies (and platform-only modules), each with a comment.
"""

from __future__ import annotations

import ast
import functools
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
# Where each installed subpackage's files live (pyproject.toml's [tool.setuptools.package-dir]).
PACKAGE_DIRS = {"quad_gym": ROOT / "quad_gym", "quad_gym.baselines": ROOT / "baselines",
                "quad_gym.train": ROOT / "train", "quad_gym.bench": ROOT / "bench"}
# Layer of a module: the longest matching prefix; lower numbers are lower layers.
LAYERS = {"quad_gym": 0, "quad_gym.baselines": 1, "quad_gym.train.inference": 2, "quad_gym.train.config": 2,
          "quad_gym.train.run_folder": 2, "quad_gym.train.export": 2,
          "quad_gym.train": 3, "quad_gym.bench": 3}
INDEPENDENT = ("quad_gym.train", "quad_gym.bench")
# Optional dependencies (extras) that a function may import late, so that importing quad_gym needs none of them.
LAZY_OK = ("torch", "stable_baselines3", "ray", "matplotlib", "safetensors", "tqdm", "tensorboard", "PIL",
           "onnx", "onnxruntime", "imageio", "fcntl", "msvcrt")  # and the platform-only modules, imported where the platform has them
# The core keeps its deliberate late imports (PEP 562 attributes, the renderer, tomllib on 3.10, numba's
# cache internals): they serve `import quad_gym`'s speed and name nothing above the core, which the
# layers test checks. The rule below is for the layers built on it.
LATE_RULE_PACKAGES = ("quad_gym.baselines", "quad_gym.train", "quad_gym.bench")


def modules() -> dict[str, Path]:
    """Every module of the installed distribution, by dotted name."""
    out = {}
    for pkg, folder in PACKAGE_DIRS.items():
        for f in sorted(folder.rglob("*.py")):
            rel = f.relative_to(folder).with_suffix("").parts
            if "policies" in rel:
                continue
            name = ".".join((pkg,) + rel)
            name = name.removesuffix(".__init__")
            if any(name.startswith(p + ".") for p in PACKAGE_DIRS if p != pkg and p.startswith(pkg + ".")):
                continue  # a mapped subpackage's folder seen from its parent's (none today)
            out[name] = f
    return out


def imports(name: str, path: Path, known=()):
    """``(imported module, line, at module level, has comment)`` for every import in the file;
    ``from pkg import x`` names ``pkg.x`` when that is one of the ``known`` modules, else ``pkg``."""
    source = path.read_text()
    tree = ast.parse(source, str(path))
    lines = source.splitlines()
    is_pkg = path.name == "__init__.py"
    top = {id(n) for n in tree.body}
    top |= {id(c) for n in tree.body if isinstance(n, (ast.If, ast.Try)) for c in ast.walk(n)}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            mod = node.module
            if node.level:
                parts = name.split(".")
                base = parts[: len(parts) - node.level + (1 if is_pkg else 0)]
                mod = ".".join(base + ([node.module] if node.module else []))
            targets = [f"{mod}.{a.name}" if f"{mod}.{a.name}" in known else mod for a in node.names]
        else:
            continue
        above = lines[node.lineno - 2].strip() if node.lineno > 1 else ""
        commented = above.startswith("#") or any("#" in x for x in lines[node.lineno - 1: node.end_lineno])
        for t in dict.fromkeys(targets):
            yield t, node.lineno, id(node) in top, commented


def layer(mod: str):
    best = max((p for p in LAYERS if mod == p or mod.startswith(p + ".")), key=len, default=None)
    return best


@functools.lru_cache(maxsize=1)  # one walk of the tree serves every test here
def _graph():
    mods = modules()
    edges = {}
    for name, path in mods.items():
        for target, line, _, _ in imports(name, path, mods):
            hit = target
            while hit and hit not in mods:  # `import quad_gym.envs.batch.X`-style names: the module holding X
                hit = hit.rpartition(".")[0]
            if hit and hit != name and hit.startswith("quad_gym"):
                edges.setdefault(name, {}).setdefault(hit, line)
    return mods, edges


def test_the_walk_sees_every_layer_and_function_level_imports():
    mods, edges = _graph()
    for pkg in PACKAGE_DIRS:
        assert pkg in mods
    assert "quad_gym.train.inference.policy" in mods and "quad_gym.bench.select" in mods
    late = [(t, line) for t, line, top, _ in imports("quad_gym.train.train", mods["quad_gym.train.train"]) if not top]
    assert any(t.startswith("torch") for t, _ in late)


def test_no_upward_imports_and_train_bench_independent():
    mods, edges = _graph()
    bad = []
    for src, targets in edges.items():
        for dst, line in targets.items():
            ls, ld = layer(src), layer(dst)
            if LAYERS[ld] > LAYERS[ls]:
                bad.append(f"{mods[src].relative_to(ROOT)}:{line} {src} imports {dst} (a higher layer)")
            roots = [p for p in INDEPENDENT if ls == p]
            if roots and ld in INDEPENDENT and ld != ls:
                bad.append(f"{mods[src].relative_to(ROOT)}:{line} {src} imports {dst} ({ls} and {ld} are independent)")
    assert not bad, "\n".join(bad)


def test_no_import_circles():
    mods, edges = _graph()
    # Tarjan's strongly connected components over every import, late ones included.
    index, low, stack, on, sccs = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in edges.get(v, {}):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                sccs.append(sorted(comp))

    for v in sorted(mods):
        if v not in index:
            visit(v)
    # A package's __init__ that re-exports its submodules is not a circle the layering cares about:
    # drop the package -> its own submodule edges and look again.
    circles = []
    for comp in sccs:
        inner = {v: {w for w in edges.get(v, {}) if w in comp and not w.startswith(v + ".")} for v in comp}
        if _has_cycle(inner):
            circles.append(comp)
    assert not circles, "import circles: " + "; ".join(" <-> ".join(c) for c in circles)


def _has_cycle(g) -> bool:
    state = {}

    def dfs(v):
        state[v] = 1
        for w in g.get(v, ()):
            if state.get(w) == 1 or (w not in state and dfs(w)):
                return True
        state[v] = 2
        return False

    return any(v not in state and dfs(v) for v in g)


def _heavy_modules(mods) -> set[str]:
    """Project modules that import an optional heavy dependency at their top (so count as one)."""
    return {name for name, path in mods.items()
            if any(top and t.split(".")[0] in LAZY_OK for t, _, top, _ in imports(name, path, mods))}


def test_function_level_imports_only_for_optional_heavy_dependencies():
    mods = modules()
    heavy = _heavy_modules(mods)
    bad = []
    for name, path in mods.items():
        if not name.startswith(LATE_RULE_PACKAGES):
            continue
        for target, line, top, commented in imports(name, path, mods):
            if top or target is None:
                continue
            root = target.split(".")[0]
            if root not in LAZY_OK and target not in heavy:
                bad.append(f"{path.relative_to(ROOT)}:{line} late import of {target}")
            elif not commented:
                bad.append(f"{path.relative_to(ROOT)}:{line} late import of {target} without a comment saying why")
    assert not bad, f"{len(bad)} function-level imports:\n" + "\n".join(sorted(set(bad)))
