"""``quad-gym``: the project's command line.

The subcommands are the entry points of group ``quad_gym.commands`` (declared in
``pyproject.toml``, see :mod:`quad_gym.plugins`): each is a ``main(argv) -> int`` that
gets the rest of the command line. Exit codes: 0 success, 1 a failed run or an unmet
target (a one-line message; an exception escaping the command is caught here), 2 usage
errors only (bad arguments, a dependency the command needs is not installed). Every error
line starts with the command's name, and argparse's usage errors are one line too
(``quad-gym COMMAND: error: ... (see quad-gym COMMAND --help)``); ``--debug`` shows the
traceback instead. This module names no package: a command is imported
only when it runs (so ``quad-gym --help`` needs neither torch nor matplotlib), and its
one-line help is the first line of its module's docstring, read without importing it.
"""

from __future__ import annotations

import argparse
import ast
import contextlib
import importlib.util
import re
import sys

from . import plugins


def _help_line(entry_point) -> str:
    """First docstring line of the entry point's module, without importing the module."""
    try:
        spec = importlib.util.find_spec(entry_point.module)
        if spec is None or not spec.origin or not spec.origin.endswith(".py"):
            return ""
        with open(spec.origin, encoding="utf-8") as f:
            doc = ast.get_docstring(ast.parse(f.read())) or ""
    except (ImportError, OSError, SyntaxError, ValueError):
        return ""
    line = doc.strip().splitlines()[0] if doc.strip() else ""
    line = re.sub(r"^``quad-gym \w+``\s*:\s*", "", line).replace("``", "")
    return line[:1].lower() + line[1:].rstrip(".")


def _parser(commands) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="quad-gym",
        description="Quadrotor control research gym: the AGDI controller and learned policies on the same physics.",
        epilog="Run 'quad-gym COMMAND --help' for the options of a command.",
    )
    p.add_argument("--version", action="version", version=f"quad_gym {_version()}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    for name, ep in commands.items():
        sub.add_parser(name, help=_help_line(ep), add_help=False)
    return p


@contextlib.contextmanager
def one_line_usage_errors():
    """argparse's usage errors as one line naming the command (its default prints the whole usage
    block first, dozens of lines for ``bench``, burying the error)."""
    original = argparse.ArgumentParser.error

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")

    argparse.ArgumentParser.error = error
    try:
        yield
    finally:
        argparse.ArgumentParser.error = original


def _version() -> str:
    from . import __version__

    return __version__


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    commands = plugins.entry_points(plugins.COMMANDS)
    if not argv:
        _parser(commands).print_help()
        return 0
    if argv[0] not in commands:
        _parser(commands).parse_args(argv)  # --help, --version, or an error naming the commands
        return 0
    name, rest = argv[0], argv[1:]
    try:
        entry = commands[name].load()
    except ImportError as e:
        extras = plugins.extras_providing(e.name or "")
        hint = f" Install it with: pip install 'quad_gym[{extras[0]}]'" if extras else ""
        print(f"quad-gym {name}: a dependency is missing ({e}).{hint}", file=sys.stderr)
        return 2
    try:
        with one_line_usage_errors():
            result = entry(rest)
    except KeyboardInterrupt:
        print(f"quad-gym {name}: interrupted", file=sys.stderr)
        return 130
    except Exception as e:  # noqa: BLE001 - a runtime error is one line; --debug shows the traceback
        if "--debug" in rest:
            raise
        print(f"quad-gym {name}: error: {type(e).__name__}: {e} (--debug shows the traceback)", file=sys.stderr)
        return 1
    return int(result or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
