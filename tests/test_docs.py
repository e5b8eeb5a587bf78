"""The docs tell the truth: every file path, Python module (and attribute), ``quad-gym``
subcommand and ``--option`` that README.md, train/README.md, CONTRIBUTING.md and docs/*.md
name exists. Modules are located and parsed, not imported (no torch), and each command's
parser is built without running the command.

What counts as a reference:

* a path: a code span or fenced-block word whose first component is a top-level entry of the
  checkout that git does not ignore (``train/policies/...``, ``docs/...``), or a markdown link
  target (relative to the document); outputs (``runs/``, ``results/``) are ignored by git and
  so are not references; placeholders (``<run>``, ``*``, ``{}``) and ``COMMIT:path`` are skipped;
* a module: ``python -m MODULE``, ``import MODULE`` / ``from MODULE import NAME`` in a fenced
  block, and any dotted name starting with ``quad_gym.`` (the longest prefix that is a module,
  then one attribute defined at its top level); a dependency's modules need only the
  dependency installed; ``baselines.``, ``train.`` and ``bench.`` names are stale (they resolve
  from a checkout only);
* a command: ``quad-gym SUB``; an option ``--opt`` belongs to the last command named before it
  in the same paragraph (a table is one paragraph, a fenced block's continued line is one line):
  a subcommand's parser, or the source of a ``python -m MODULE`` / ``python path.py`` script;
  an option with no command before it must belong to some subcommand.
"""

from __future__ import annotations

import ast
import importlib
import importlib.util
import re
from functools import lru_cache
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", ROOT / "train" / "README.md", ROOT / "CONTRIBUTING.md", *sorted((ROOT / "docs").glob("*.md"))]
SETUP = [
    'python3 -m venv .venv && . .venv/bin/activate && pip install torch==2.13.0 && pip install -e ".[rl,plot]" && quad-gym bench',
    'python3 -m venv .venv && . .venv/bin/activate && pip install torch==2.13.0 && pip install -e ".[test,rl,plot]" && python -m pytest',
]

FENCE = re.compile(r"^```(\w*)\n(.*?)^```", re.S | re.M)
SPAN = re.compile(r"`([^`\n]+)`")
LINK = re.compile(r"\]\(([^)\s]+)\)")
WORD = re.compile(r"[\w./@:+\-]+")
DOTTED = re.compile(r"(?<![\w/.])(?:quad_gym|baselines|train|bench)(?:\.\w+)+(?![\w/])")
FILE_SUFFIXES = ("py", "md", "json", "jsonl", "toml", "txt", "csv", "png", "gif", "safetensors", "sh", "zip", "pkl")
COMMAND = re.compile(r"\bquad-gym\s+([a-z][\w-]*)|\bpython3?\s+-m\s+([\w.]+)|\bpython3?\s+([\w./-]+\.py)\b")
OPTION = re.compile(r"(?<![\w-])--[a-z][\w-]*")
IMPORT = re.compile(r"^\s*(?:from\s+([\w.]+)\s+import\s+([\w, ()]+)|import\s+([\w.]+))", re.M)


def _ignored_top_level() -> set:
    names = set()
    for line in (ROOT / ".gitignore").read_text().splitlines():
        line = line.strip()
        if line and not line.startswith("#") and not any(c in line for c in "*?["):
            names.add(line.strip("/"))
    return names


IGNORED = _ignored_top_level()
LAYER_FOLDERS = ("baselines", "train", "bench", "benchmarks", "scripts")
TOP = {p.name for p in ROOT.iterdir()} - IGNORED - {".git"}


def paragraphs(text: str) -> list:
    """The doc as paragraphs of logical lines: fenced blocks one line per (continued) command,
    prose split at blank lines; each item is ``(kind, [lines])``, kind "prose" or the fence's language."""
    out, pos = [], 0
    for m in FENCE.finditer(text):
        out += [("prose", p.splitlines()) for p in re.split(r"\n\s*\n", text[pos:m.start()]) if p.strip()]
        body = re.sub(r"\\\n\s*", " ", m.group(2))  # a continued shell line is one command
        out.append((m.group(1) or "text", body.splitlines()))
        pos = m.end()
    out += [("prose", p.splitlines()) for p in re.split(r"\n\s*\n", text[pos:]) if p.strip()]
    return out


def code_of(kind: str, line: str) -> list:
    """The code in a line: its code spans in prose, the whole line in a fenced block."""
    if kind == "prose":
        return SPAN.findall(line)
    return [line.split(" #")[0]]  # a shell comment is prose


# ---------------------------------------------------------------------------------------
# The references a text names
# ---------------------------------------------------------------------------------------
def path_refs(text: str, doc: Path) -> list:
    """``(shown, resolved Path)`` for every path reference of ``text`` (``doc``: its file)."""
    refs = []
    for target in LINK.findall(text):
        if target.startswith(("http://", "https://", "mailto:", "#")):
            continue
        target = target.split("#")[0]
        refs.append((target, (doc.parent / target).resolve()))
    for kind, lines in paragraphs(text):
        if kind == "python":
            continue
        for line in lines:
            for code in code_of(kind, line):
                for word in WORD.findall(code):
                    word = word.rstrip(".,:;")
                    if any(c in word for c in "<>{}*") or re.match(r"^[0-9a-f]{7,40}[\^~\d]*:", word) or "://" in word:
                        continue
                    first = word.split("/")[0]
                    if "/" not in word and "." not in word:
                        continue
                    if first in TOP and not word.startswith("."):
                        refs.append((word, ROOT / word.split(":")[0]))  # PATH:NAME (bench --policy)
                    elif first.startswith(".") and first in TOP:
                        refs.append((word, ROOT / word))
    return refs


def module_refs(text: str) -> list:
    """Dotted names that must resolve: ``python -m`` modules, fenced imports, ``quad_gym.*`` names."""
    refs = []
    for kind, lines in paragraphs(text):
        for line in lines:
            for code in code_of(kind, line):
                refs += [m.group(2) for m in COMMAND.finditer(code) if m.group(2)]
                refs += [d for d in DOTTED.findall(code) if d.rsplit(".", 1)[1] not in FILE_SUFFIXES]
        if kind == "python":
            for m in IMPORT.finditer("\n".join(lines)):
                if m.group(3):
                    refs.append(m.group(3))
                else:
                    refs += [f"{m.group(1)}.{n.strip()}" for n in m.group(2).strip("()").split(",") if n.strip()]
    return refs


def command_refs(text: str) -> list:
    """``(command, option or None)``: command is ``("quad-gym", SUB)``, ``("module", NAME)``,
    ``("script", PATH)`` or None (an option with no command to belong to). An option belongs to
    the command before it in its own code span or shell line, else to the last command of its
    paragraph (a table row is a paragraph of its own); a code span that starts
    with another program's name (``ray start --head``) names that program's options, not ours."""
    refs = []
    for kind, lines in paragraphs(text):
        if kind == "python":
            continue
        context = None  # the last command of the paragraph (prose)
        for line in lines:
            if kind != "prose" or line.lstrip().startswith("|"):
                context = None
            for code in code_of(kind, line):
                marks = [(m.start(), ("quad-gym", m.group(1)) if m.group(1) else
                          ("module", m.group(2)) if m.group(2) else ("script", m.group(3)))
                         for m in COMMAND.finditer(code)]
                foreign = not marks and not code.lstrip().startswith("--") and re.match(r"^\s*[a-z][\w.-]* ", code)
                if foreign:
                    continue
                marks += [(m.start(), ("option", m.group(0))) for m in OPTION.finditer(code)]
                current = context
                for _, (what, name) in sorted(marks):
                    if what == "option":
                        refs.append((current, name))
                        continue
                    current = context = (what, name)
                    refs.append((current, None))
    return refs


# ---------------------------------------------------------------------------------------
# Checks
# ---------------------------------------------------------------------------------------
@lru_cache(maxsize=None)
def _top_level_names(origin: str) -> frozenset:
    tree = ast.parse(Path(origin).read_text(encoding="utf-8"))
    names = set()
    for node in tree.body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            names.add(node.name)
        elif isinstance(node, (ast.Assign, ast.AnnAssign)):
            for t in node.targets if isinstance(node, ast.Assign) else [node.target]:
                names |= {n.id for n in ast.walk(t) if isinstance(n, ast.Name)}
        elif isinstance(node, (ast.Import, ast.ImportFrom)):
            names |= {(a.asname or a.name).split(".")[0] for a in node.names}
        if isinstance(node, ast.Assign) and any(isinstance(t, ast.Name) and t.id == "__all__" for t in node.targets):
            names |= {e.value for e in getattr(node.value, "elts", []) if isinstance(e, ast.Constant)}  # lazy exports
    return frozenset(names)


@lru_cache(maxsize=None)
def _find(module: str):
    """The module's spec; only its parent *packages* are imported (``find_spec`` of ``a.b.c``
    imports ``a.b``; a plain module, which may import torch, is located but not run)."""
    parts = module.split(".")
    spec = None
    for k in range(1, len(parts) + 1):
        if spec is not None and spec.submodule_search_locations is None:
            return None  # a.b is a plain module: a.b.c is an attribute, not a module
        try:
            spec = importlib.util.find_spec(".".join(parts[:k]))
        except (ImportError, ValueError):
            return None
        if spec is None:
            return None
    return spec


def module_problem(dotted: str) -> str | None:
    """None when ``dotted`` is a module, or a module and an attribute defined at its top level."""
    parts = dotted.split(".")
    if parts[0] in LAYER_FOLDERS:  # resolvable from a checkout only, not once installed
        return f"{parts[0]} is a folder of the checkout: import it as quad_gym.{dotted}"
    if parts[0] != "quad_gym":  # a dependency (torchrl, gymnasium): installed, not imported (torch is slow)
        return None if _find(parts[0]) else f"no module {parts[0]!r} installed"
    for k in range(len(parts), 0, -1):
        spec = _find(".".join(parts[:k]))
        if spec is None:
            continue
        if k == len(parts):
            return None
        if spec.origin and spec.origin.endswith(".py") and parts[k] in _top_level_names(spec.origin):
            return None
        return f"{'.'.join(parts[:k])} has no {parts[k]!r}"
    return f"no module {parts[0]!r}"


@lru_cache(maxsize=None)
def subcommand_options(sub: str) -> frozenset | None:
    """The option strings of ``quad-gym SUB``'s parser (its module's ``build_parser()``), None if no such command."""
    from quad_gym import plugins

    commands = plugins.entry_points(plugins.COMMANDS)
    if sub not in commands:
        return None
    parser = importlib.import_module(commands[sub].module).build_parser()
    return frozenset(parser._option_string_actions)


def _script_text(command) -> str | None:
    what, name = command
    if what == "script":
        path = ROOT / name
        return path.read_text(encoding="utf-8") if path.is_file() else None
    spec = _find(name)
    if spec is None or not spec.origin or not spec.origin.endswith(".py"):
        return None
    main = Path(spec.origin).with_name("__main__.py") if spec.submodule_search_locations else Path(spec.origin)
    return main.read_text(encoding="utf-8") if main.is_file() else ""


def script_defines(source: str, option: str) -> bool:
    """Whether a script's argparse source defines ``option``: as a literal, as the ``--no-``
    form of a ``BooleanOptionalAction``, or generated from a field name (``"--" + name``)."""
    def literal(opt):
        return f'"{opt}"' in source or f"'{opt}'" in source

    if literal(option):
        return True
    if option.startswith("--no-") and "BooleanOptionalAction" in source and literal("--" + option[5:]):
        return True
    generated = re.search(r"""f["']--\{|["']--["']\s*\+""", source)
    return bool(generated) and re.search(rf"\b{option[2:].replace('-', '_')}\b", source) is not None


def command_problems(refs) -> list:
    from quad_gym import plugins

    problems = []
    every = None
    for command, option in refs:
        if command is None:
            if every is None:
                every = set().union(*(subcommand_options(s) for s in plugins.entry_points(plugins.COMMANDS)))
            if option not in every:
                problems.append(f"{option}: an option of no quad-gym subcommand")
            continue
        what, name = command
        if what == "quad-gym":
            opts = subcommand_options(name)
            if opts is None:
                problems.append(f"quad-gym {name}: no such subcommand")
            elif option is not None and option not in opts:
                problems.append(f"quad-gym {name} {option}: no such option")
        else:
            text = _script_text(command)
            if text is None:
                problems.append(f"{name}: no such {'script' if what == 'script' else 'module'}")
            elif option not in (None, "--help") and not script_defines(text, option):
                problems.append(f"{name} {option}: the script defines no such option")
    return problems


def _all(extract):
    return [(doc.relative_to(ROOT), ref) for doc in DOCS
            for ref in (extract(doc.read_text(encoding="utf-8"), doc) if extract is path_refs
                        else extract(doc.read_text(encoding="utf-8")))]


# ---------------------------------------------------------------------------------------
# Tests
# ---------------------------------------------------------------------------------------
def test_the_readme_starts_with_the_two_setup_commands_and_ci_runs_the_second():
    lang, body = FENCE.search((ROOT / "README.md").read_text(encoding="utf-8")).groups()
    assert (lang, body.splitlines()) == ("bash", SETUP)
    assert SETUP[1].removeprefix("python3 -m venv .venv && . .venv/bin/activate && ") in (ROOT / ".ci" / "run").read_text()


def test_the_manuals_stay_short_and_train_readme_has_the_config_reference_markers():
    assert len((ROOT / "README.md").read_text().splitlines()) <= 250
    text = (ROOT / "train" / "README.md").read_text()
    assert len(text.splitlines()) <= 400
    begin, end = "<!-- config-reference:begin -->", "<!-- config-reference:end -->"
    assert text.count(begin) == 1 and text.count(end) == 1 and text.index(begin) < text.index(end)


def test_every_path_the_docs_name_exists():
    refs = _all(path_refs)
    assert len(refs) >= 50  # the extractor sees the docs' paths
    missing = [f"{doc}: {shown}" for doc, (shown, path) in refs if not path.exists()]
    assert not missing, "paths named in the docs that do not exist:\n" + "\n".join(missing)


def test_every_module_the_docs_name_resolves():
    refs = _all(module_refs)
    assert len(refs) >= 20
    bad = [f"{doc}: {ref}: {p}" for doc, ref in refs if (p := module_problem(ref))]
    assert not bad, "modules named in the docs that do not resolve:\n" + "\n".join(bad)


def test_every_command_and_option_the_docs_name_exists():
    refs = _all(command_refs)
    assert sum(o is not None for _, (c, o) in refs) >= 40 and {c[1] for _, (c, o) in refs if c and c[0] == "quad-gym"} >= \
        {"bench", "train", "select", "sweep", "reproduce", "demo"}
    bad = [f"{doc}: {p}" for doc, ref in refs for p in command_problems([ref])]
    assert not bad, "commands or options named in the docs that do not exist:\n" + "\n".join(bad)


@pytest.mark.parametrize("text, expect", [
    ("See `benchmarks/residual_targets.py`.", {"path"}),  # a research script that left the tree
    ("See [the guide](docs/nope.md).", {"path"}),
    ("`quad_gym.metrics.no_such_function`", {"module"}),
    ("`baselines.agdi.AGDI` works only from a checkout", {"module"}),
    ("```python\nfrom quad_gym.bench import no_such_name\n```\n", {"module"}),
    ("`python -m quad_gym.train.nope`", {"module", "command"}),
    ("Run `quad-gym nope`.", {"command"}),
    ("`quad-gym bench --no-such-option`", {"command"}),
    ("```bash\nquad-gym train --preset hover-fast \\\n    --no-such-flag\n```\n", {"command"}),
    ("| `quad-gym select` | (`--targets`, `--no-such`) |", {"command"}),
    ("`quad-gym select RUN` chooses; `--preset` sets nothing there.", {"command"}),
    ("`python benchmarks/speed.py --no-such-flag`", {"command"}),
    ("A lone `--no-such-option-anywhere`.", {"command"}),
])
def test_the_checks_catch_a_stale_reference(text, expect):
    doc = ROOT / "README.md"
    missing_paths = [s for s, p in path_refs(text, doc) if not p.exists()]
    bad_modules = [r for r in module_refs(text) if module_problem(r)]
    bad_commands = command_problems(command_refs(text))
    found = {k for k, v in (("path", missing_paths), ("module", bad_modules), ("command", bad_commands)) if v}
    assert found == expect, (missing_paths, bad_modules, bad_commands)


def test_the_checks_accept_what_exists():
    text = ("`train/policies/ppo_tracker` and [agdi](docs/agdi.md), `quad_gym.baselines.rollout.run_episodes`, "
            "`python -m quad_gym.train.evaluate x --baseline`, `runs/<run>:mine`, `quad-gym bench --targets F`, "
            "`git show 0654c0d:benchmarks/results/residual_round24/RULE.md`, `ray start --head`, "
            "`python examples/cleanrl_ppo.py --total-timesteps 1`, `python benchmarks/speed.py --no-peers`, "
            "| `quad-gym demo` | `--seconds` |\n| `quad-gym select` | `--since` |")
    assert all(p.exists() for _, p in path_refs(text, ROOT / "README.md"))
    assert not [r for r in module_refs(text) if module_problem(r)]
    assert not command_problems(command_refs(text))


HISTORY = re.compile(r"\b([0-9a-f]{7,40}\^?):([\w./-]+)")


def history_refs(text: str) -> list:
    """``COMMIT:path`` records named by the docs (``git show 0654c0d:...``), placeholders
    (``roundN``) left out."""
    return [f"{c}:{p.rstrip('.')}" for c, p in HISTORY.findall(text) if not re.search(r"[a-z]N\b", p)]


def test_every_record_the_docs_point_to_in_git_history_exists():
    import subprocess

    refs = sorted({r for doc in DOCS for r in history_refs(doc.read_text(encoding="utf-8"))})
    assert len(refs) >= 3
    out = subprocess.run(["git", "-C", str(ROOT), "cat-file", "--batch-check"], input="\n".join(refs) + "\n",
                         capture_output=True, text=True, check=True).stdout.splitlines()
    missing = [r for r, line in zip(refs, out) if line.endswith("missing")]
    assert not missing, "records named in the docs that git history does not hold:\n" + "\n".join(missing)
    assert history_refs("`git show 0654c0d:benchmarks/results/residual_roundN/RULE.md`") == []
