"""``quad-gym``: the project's command line.

Subcommands are thin: each forwards its arguments to the ``main(argv)`` of the module
that does the work, imported only when used (so ``quad-gym --help`` and ``demo`` need
neither torch nor matplotlib).
"""

from __future__ import annotations

import argparse
import importlib
import sys

# name -> (module:function, one-line help, extra that provides its dependencies)
SUBCOMMANDS = {
    "bench": ("train.bench:main", "benchmark AGDI, baselines and learned policies side by side (the main job)", "bench,rl"),
    "demo": ("baselines.demo:main", "fly one episode with a controller and print what happened", None),
    "reproduce": ("baselines.reproduce:main", "reproduce the AGDI paper's scenarios A and B (figures + metrics)", "plot"),
    "train": ("train.train:main", "train a policy with stable-baselines3 (from scratch or residual on AGDI)", "rl"),
    "sweep": ("train.sweep:main", "grid / random search over training settings x seeds with Ray Tune", "rl,ray"),
}


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="quad-gym",
        description="Quadrotor control research gym: the AGDI controller and learned policies on the same physics.",
        epilog="Run 'quad-gym COMMAND --help' for the options of a command.",
    )
    p.add_argument("--version", action="version", version=f"quad_gym {_version()}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    for name, (_, help_, _) in SUBCOMMANDS.items():
        sub.add_parser(name, help=help_, add_help=False)
    return p


def _version() -> str:
    from . import __version__

    return __version__


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = _parser()
    if not argv or argv[0] not in SUBCOMMANDS:
        parser.parse_args(argv or ["--help"])
        return 0
    name, rest = argv[0], argv[1:]
    target, _, extra = SUBCOMMANDS[name]
    module, _, func = target.partition(":")
    try:
        entry = getattr(importlib.import_module(module), func)
    except ImportError as e:
        hint = f" Install it with: pip install 'quad_gym[{extra}]'" if extra else ""
        print(f"quad-gym {name}: a dependency is missing ({e}).{hint}", file=sys.stderr)
        return 2
    result = entry(rest)
    return int(result or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
