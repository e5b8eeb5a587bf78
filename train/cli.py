"""``quad-gym train``: train a policy with stable-baselines3, one flag per TrainConfig field.

    quad-gym train --task random+hover --initial-noise 0.5 --timesteps 5e6
    quad-gym train --config train/policies/ppo_tracking/config.json           # repeat a run
    quad-gym train --resume runs/ppo_random_s0                                 # continue from the last checkpoint
    quad-gym train --recipe ppo_residual_agdi --dry-run                       # a shipped entrant (train.recipe)

Every TrainConfig field is a flag, ``--field-name VALUE`` (``--timesteps``, ``--output`` and ``--name`` are the
short names of ``total_timesteps``, ``output_dir`` and ``run_name``; a true/false field is ``--field`` /
``--no-field``; a table or list is JSON), grouped by the config's sections with its default and unit in
``--help``. ``--set FIELD=VALUE`` still sets any field.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from pathlib import Path

from quad_gym import plugins, safe_io
from quad_gym.command_line import user_error

from .config import ALGORITHMS, SECTIONS, TrainConfig, load_config
from .inference.policy import TRUST_PICKLE_HELP
from .inference.sets import is_set
from .presets import preset
from .recipe import describe, load_recipe, plan, run_recipe
from .set_folder import run_seeds
from .summary import run_summary
from .train import Terminated, train, train_set

__all__ = ["build_parser", "config_from_args", "main", "FLAG_ALIASES", "flags_of", "field_help"]

# the short flags of three fields (the long form --field-name works too)
FLAG_ALIASES = {"total_timesteps": "--timesteps", "output_dir": "--output", "run_name": "--name"}
_CHOICES = {"algo": ALGORITHMS, "action_mode": ("rotors", "wrench", "rates", "accel"),
            "action_bias": ("zero", "hover")}


def _count(text: str) -> int:
    """A whole number, also written 2e6."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if not math.isfinite(v) or v != int(v):
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}")
    return int(v)


def _parse_value(text: str):
    """JSON where it parses (a table, a list, a number, true/false/null), else the text itself."""
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def _optional(parse):
    def parse_or_none(text: str):
        return None if text.strip().lower() in ("none", "null") else parse(text)

    return parse_or_none


def _float(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None


# the annotation of each TrainConfig field (a string: the module uses postponed annotations) -> its parser
_PARSERS = {"int": _count, "int | None": _optional(_count), "float": _float, "float | None": _optional(_float),
            "str": str, "str | None": str, "dict": _parse_value, "list": _parse_value, "Any": _parse_value}


_METAVARS = {"int": "N", "float": "X", "str": "TEXT", "dict": "JSON", "list": "JSON", "Any": "VALUE"}


def _default(f: dataclasses.Field):
    return f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default


def _default_text(f: dataclasses.Field) -> str:
    d = _default(f)
    if isinstance(d, bool):
        return "on" if d else "off"
    return "None" if d is None else json.dumps(d) if isinstance(d, (dict, list)) else str(d)


def flags_of(f: dataclasses.Field) -> list[str]:
    """The command-line spellings of a TrainConfig field."""
    return ([FLAG_ALIASES[f.name]] if f.name in FLAG_ALIASES else []) + ["--" + f.name.replace("_", "-")]


def field_help(f: dataclasses.Field) -> str:
    unit = f.metadata.get("unit")
    return f"{f.metadata['help']}{f' [{unit}]' if unit else ''} (default {_default_text(f)})"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="quad-gym train", description="Train a policy on QuadAGDI-v0 "
                                "(stable-baselines3), or a shipped entrant from its recipe (--recipe).",
                                epilog="Every TrainConfig field is listed above by section (train/README.md has "
                                "the same table); --set FIELD=VALUE sets any of them, VALUE as JSON.")
    run = p.add_argument_group("run")
    run.add_argument("--config", help="start from this config.json (other flags override it)")
    run.add_argument("--preset", help="start from a named preset (train.presets: hover-fast); other flags override it")
    run.add_argument("--seeds", type=int, metavar="N",
                     help="train N independently seeded runs into one policy set folder (train.sets); with --recipe: "
                          "the number of runs of each stage (default: the recipe's)")
    run.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                     help="any TrainConfig field, VALUE as JSON (e.g. --set net_arch=[128,128])")
    run.add_argument("--resume", metavar="RUN_DIR",
                     help="continue RUN_DIR from its last checkpoint (safetensors + JSON: runs no code from files; "
                          "a legacy pickle checkpoint needs --trust-pickle)")
    run.add_argument("--trust-pickle", action="store_true", help=TRUST_PICKLE_HELP)
    run.add_argument("--overwrite", action="store_true",
                     help="replace an existing run folder (only one holding a quad_gym run marker)")
    run.add_argument("--no-progress", action="store_true",
                     help="no progress bar (none anyway when stdout is not a terminal)")
    run.add_argument("--debug", action="store_true", help="show the full traceback of an error")
    run.add_argument("--allow-import", action="append", default=[], metavar="MODULE",
                     help="let reference_controller (from --config, --resume or --set) be 'MODULE:attr', not a "
                          "registered controller: importing it runs that module's code; repeatable")
    recipe = p.add_argument_group("recipes (train/recipes/*.toml, train.recipe)")
    recipe.add_argument("--recipe", metavar="NAME",
                        help="train a shipped entrant end to end from train/recipes/NAME.toml (or a recipe file "
                             "PATH.toml): its stages, warm starts, selection, packaging; resumes where it stopped")
    recipe.add_argument("--out", metavar="DIR", help="the recipe's output folder (default runs/recipes/NAME)")
    recipe.add_argument("--dry-run", action="store_true",
                        help="print the recipe's stages, steps and estimated wall time; train nothing")
    groups = {name: p.add_argument_group(f"{name}: {title}") for name, title in SECTIONS.items()}
    for f in dataclasses.fields(TrainConfig):
        flags = flags_of(f)
        group = groups[f.metadata["section"]]
        if f.type == "bool":
            group.add_argument(*flags, dest=f.name, action=argparse.BooleanOptionalAction, default=None,
                               help=field_help(f))
        else:
            group.add_argument(*flags, dest=f.name, type=_PARSERS[f.type], choices=_CHOICES.get(f.name),
                               default=None, metavar=_METAVARS[f.type.split(" ")[0]], help=field_help(f))
    return p


def _field_flags(args) -> list[str]:
    """The field flags given (their first spelling), plus --config/--preset/--set."""
    given = [f"--{k}" for k in ("config", "preset") if getattr(args, k) is not None]
    given += [flags_of(f)[0] for f in dataclasses.fields(TrainConfig) if getattr(args, f.name) is not None]
    return given + (["--set"] if args.set else [])


def config_from_args(args) -> TrainConfig:
    if args.resume:
        run = Path(args.resume)
        if run.name in ("", ".", ".."):
            run = run.resolve()
        base = load_config(run / "config.json", args.allow_import).to_dict()
        base["output_dir"] = str(run.parent)
        base["run_name"] = run.name
    elif args.config:
        base = load_config(args.config, args.allow_import).to_dict()
    else:
        base = {}
    if args.preset:
        base.update(preset(args.preset))
    for f in dataclasses.fields(TrainConfig):
        v = getattr(args, f.name)
        if v is not None:
            base[f.name] = v
    for item in args.set:
        if "=" not in item:
            raise ValueError(f"--set needs FIELD=VALUE, got {item!r}")
        k, v = item.split("=", 1)
        base[k.strip()] = _parse_value(v)
    if args.no_progress:
        base["progress_bar"] = False
    return _registered_controller(TrainConfig.from_dict(base), "quad-gym train", args.allow_import)


def _registered_controller(config: TrainConfig, source: str, allow_imports) -> TrainConfig:
    """``config`` with its reference controller resolved through the registry: an import path
    only for a module the user named with ``--allow-import`` (quad_gym.plugins.name_from_file)."""
    name = plugins.name_from_file(plugins.CONTROLLERS, config.reference_controller, source, "reference_controller",
                                  allow_imports)
    return config if name == config.reference_controller else config.replace(reference_controller=name)


def _refuse_set_overrides(args) -> None:
    """``--resume SET`` finishes the set's runs with the config stored in its ``set.json``; a flag that would
    change that config is refused (named), not silently ignored."""
    given = _field_flags(args)
    if given:
        raise ValueError(f"--resume {args.resume} is a policy set: it continues with the config in its set.json, so "
                         f"{', '.join(given)} would be ignored; to train a finished run further, resume that run "
                         f"(--resume {Path(args.resume) / 'seedS'} --timesteps N)")


def _recipe(args) -> int:
    """``--recipe NAME``: everything checked (the recipe, --seeds) before anything is trained."""
    ignored = _field_flags(args) + [flag for flag, on in (("--resume", args.resume), ("--overwrite", args.overwrite),
                                                          ("--trust-pickle", args.trust_pickle)) if on]
    try:
        if ignored:
            raise ValueError(f"--recipe trains the recipe's own configs and resumes by itself; {', '.join(ignored)} "
                             "would be ignored")
        recipe = load_recipe(args.recipe)
        plan(recipe, args.seeds, args.out)
    except (ValueError, FileNotFoundError) as e:
        print(f"quad-gym train: error: {e}", file=sys.stderr)
        return 2
    if args.dry_run:
        print(describe(recipe, args.seeds, args.out))
        return 0
    try:
        out = run_recipe(recipe, args.seeds, args.out, log=lambda line: print(line, flush=True))
    except KeyboardInterrupt:
        print(f"quad-gym train: interrupted; the same command resumes --recipe {recipe.name}", file=sys.stderr)
        return 130
    except Exception as e:  # noqa: BLE001 - one line for users; --debug shows the traceback
        return user_error(f"quad-gym train: error: {type(e).__name__}: {e}", args.debug, code=1)
    print(f"saved the set to {out}")
    return 0


def main(argv=None) -> int:
    """``quad-gym train``: returns 0; 2 on bad arguments or config; 1 on a runtime error (one line; ``--debug``
    for the traceback); 130 on Ctrl-C, 143 on SIGTERM."""

    args = build_parser().parse_args(argv)
    if args.recipe:
        return _recipe(args)
    if args.out or args.dry_run:
        print(f"quad-gym train: error: {'--out' if args.out else '--dry-run'} goes with --recipe NAME",
              file=sys.stderr)
        return 2
    n_set = None
    try:
        if args.resume and is_set(args.resume):  # a policy set: finish / continue every run
            _refuse_set_overrides(args)
            set_file = Path(args.resume) / "set.json"
            meta = safe_io.read_json(set_file, "policy set file")
            config = _registered_controller(TrainConfig.from_dict(meta["config"]), f"policy set file {set_file}",
                                            args.allow_import).replace(
                seed=meta["seeds"][0], output_dir=str(Path(args.resume).parent), run_name=Path(args.resume).name)
            n_set = args.seeds if args.seeds is not None else len(meta["seeds"])  # --seeds N: grow the set
        else:
            config = config_from_args(args)
            n_set = args.seeds
        if n_set is not None:
            run_seeds(config, n_set)  # validates the count
        if Path(config.output_dir).exists() and not Path(config.output_dir).is_dir():
            raise ValueError(f"--output {config.output_dir} is a file, not a folder (the parent folder of run folders)")
    except (ValueError, FileNotFoundError, KeyError, TypeError, safe_io.UnsafePathError) as e:
        print(f"quad-gym train: error: {e}", file=sys.stderr)
        return 2
    try:
        if n_set is not None:
            run_dir = train_set(config, n_set, resume=bool(args.resume), overwrite=args.overwrite,
                                trust_pickle=args.trust_pickle)
        else:
            run_dir = train(config, resume=bool(args.resume), overwrite=args.overwrite, trust_pickle=args.trust_pickle)
    except Terminated:
        print(f"quad-gym train: terminated (SIGTERM); saved to {Path(config.output_dir) / config.name}",
              file=sys.stderr)
        return 143
    except KeyboardInterrupt:
        print(f"quad-gym train: interrupted; saved to {Path(config.output_dir) / config.name}", file=sys.stderr)
        return 130
    except (FileExistsError, FileNotFoundError, safe_io.UnsafePathError) as e:
        return user_error(f"quad-gym train: error: {e}", args.debug)
    except Exception as e:  # noqa: BLE001 - one line for users; --debug shows the traceback
        return user_error(f"quad-gym train: error: {type(e).__name__}: {e}", args.debug, code=1)
    print(run_summary(run_dir))  # final and best validation, where the policy is, the bench command
    return 0


if __name__ == "__main__":
    sys.exit(main())
