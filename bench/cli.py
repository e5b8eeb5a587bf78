"""``quad-gym bench``: benchmark AGDI, the baselines and learned policies side by side (the main job).

The command line of :func:`bench.run.run_bench`; see :mod:`bench` for what it runs and writes.
"""

from __future__ import annotations

import argparse
import math
import os
import shlex
import sys
from pathlib import Path
import signal
import threading

from quad_gym.baselines.rollout import controller_names
from quad_gym.flyable import FLYABLE, parse_thresholds
from quad_gym.safe_io import UnsafePathError
from quad_gym.vehicle import VEHICLE_PRESETS
from quad_gym.train.inference.policy import TRUST_PICKLE_HELP

from .plan import CHECKPOINTS, DEFAULT_CHUNK, parse_policy_arg
from .results import RESULTS_FILE, BenchOutputError
from .run import BrokenEntrantError, StopRun, run_bench
from .scenarios import (DEFAULT_SCENARIOS, DEFAULT_SUITE, EVAL_SEED_BASE, SCENARIOS, SUITES, check_seed_base,
                        on_vehicle)
from .targets import TargetsError, load_targets

__all__ = ["build_parser", "main"]


def _csv_list(text, allowed, what):
    items = [x.strip() for x in text.split(",") if x.strip()] if text.strip().lower() not in ("", "none") else []
    bad = [x for x in items if x not in allowed]
    if bad:
        raise argparse.ArgumentTypeError(f"unknown {what} {bad}; allowed: {', '.join(allowed)}")
    return items


class _HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Defaults in the help, except for on/off flags (whose default is the flag's absence)."""

    def _get_help_string(self, action):
        if action.nargs == 0:
            return action.help
        return super()._get_help_string(action)


class Terminated(KeyboardInterrupt):
    """SIGTERM: handled like Ctrl-C (the pool's workers are stopped, finished episodes kept)."""


def _unsafe_to_raise(frame) -> bool:
    """True while ``frame`` is inside an import or a ``__del__``: an exception raised there is
    swallowed with a traceback (``__del__``) or aborts the process (torch's C++ import callbacks)."""
    while frame is not None:
        if frame.f_code.co_filename.startswith("<frozen importlib") or frame.f_code.co_name == "__del__":
            return True
        frame = frame.f_back
    return False


def _sigterm_as_interrupt():
    """Make SIGTERM raise :class:`Terminated` in the main thread (returns the previous handler)."""
    if threading.current_thread() is not threading.main_thread():
        return None

    def handler(signum, frame):
        if _unsafe_to_raise(frame):
            t = threading.Timer(0.05, os.kill, (os.getpid(), signal.SIGTERM))  # deliver it again once it is done
            t.daemon = True
            t.start()
            return
        signal.signal(signal.SIGTERM, signal.SIG_IGN)  # once: let the cleanup finish
        raise Terminated("SIGTERM")

    return signal.signal(signal.SIGTERM, handler)


def build_parser() -> argparse.ArgumentParser:
    default_workers = max(1, min(2, os.cpu_count() or 1))
    p = argparse.ArgumentParser(
        prog="quad-gym bench",
        description="Benchmark AGDI, the baseline controllers and learned policies on a fixed scenario suite "
                    "(bench/scenarios.py). Writes OUT/results.jsonl (one row per episode, as jobs finish), "
                    "summary.csv, table.txt and report.md with PNG plots.",
        formatter_class=_HelpFormatter,
    )

    p.add_argument("--controllers", default=",".join(controller_names()),
                   help=f"comma-separated registered controllers ({', '.join(controller_names())}), or 'none'")
    p.add_argument("--policy", action="append", default=[], metavar="PATH[:NAME]",
                   help="a learned policy: a folder with policy.safetensors, policy.json, obs_norm.json and "
                        "config.json, or such a .safetensors file (train.inference.policy.load_policy); loading runs no code "
                        "from the files (a legacy SB3 .zip needs --trust-pickle); repeatable")
    p.add_argument("--exported", action="append", default=[], metavar="DIR",
                   help="a C export (quad-gym export --format c --out DIR), flown through ctypes like a native "
                        "entrant (each run of an exported set); repeatable")
    p.add_argument("--checkpoint", choices=CHECKPOINTS, default="final",
                   help="which policy of a run folder given with --policy (or of each run of a set) flies: its final "
                        "policy.* (default), its validation-best best_policy.* or the selected_policy.* that "
                        "quad-gym select chose (shipped policies are packaged chosen checkpoints)")
    p.add_argument("--trust-pickle", action="store_true", help=TRUST_PICKLE_HELP)
    p.add_argument("--allow-import", action="append", default=[], metavar="MODULE",
                   help="let a policy's config.json name a reference controller 'MODULE:attr' that is not a "
                        "registered controller: importing it runs that module's code (files name registered "
                        "controllers only otherwise); repeatable")
    p.add_argument("--skip-broken", action="store_true",
                   help="run without a requested policy that cannot be loaded (default: that is an error, exit 1)")
    p.add_argument("--no-shipped", action="store_true", help="leave out the shipped policies of train/policies/")
    p.add_argument("--scenarios", default=",".join(DEFAULT_SCENARIOS),
                   help=f"comma-separated scenarios ({', '.join(SCENARIOS)})")
    p.add_argument("--vehicle", default=None, choices=sorted(VEHICLE_PRESETS),
                   help="fly every chosen scenario on this vehicle preset (scenario@vehicle; default: each "
                        "scenario's own vehicle)")
    p.add_argument("--suite", choices=list(SUITES), default=DEFAULT_SUITE,
                   help="; ".join(f"{s.name}: {s.description}" for s in SUITES.values()))
    p.add_argument("--episodes", type=int, default=None,
                   help="episodes per scenario and entrant (default: the --suite's)")
    p.add_argument("--seed", type=int, default=EVAL_SEED_BASE,
                   help="seed base: episode e of a scenario is seeded base + scenario offset + e")
    p.add_argument("--allow-training-seeds", action="store_true",
                   help="allow a --seed base below 2e9 (overlapping train/'s training or model-selection seeds)")
    p.add_argument("--out", default="results/bench", help="output folder")
    p.add_argument("--workers", type=int, default=default_workers,
                   help="processes of the local backend (1: run in this process); CPUs of a local Ray")
    p.add_argument("--backend", choices=("local", "ray"), default="local",
                   help="where the jobs run (ray: pip install 'quad_gym[ray]')")
    p.add_argument("--ray-address", default=None, help="address of a Ray cluster (default: start a local Ray)")
    p.add_argument("--full", action="store_true",
                   help="full-length episodes (helix_paper: the paper's 100 s; the episode count is --suite's)")
    p.add_argument("--chunk", type=int, default=DEFAULT_CHUNK, help="episodes per job (batched in one vector env)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--resume", dest="resume", action="store_true", default=True,
                   help="keep the episodes already in OUT/results.jsonl and fly only the missing ones (the default)")
    g.add_argument("--fresh", dest="resume", action="store_false",
                   help="discard OUT/results.jsonl and start over (instead of resuming)")
    p.add_argument("--episode-length", type=float, default=None, metavar="S",
                   help="cap every episode at S seconds (quick smoke runs; the numbers are then not the benchmark's)")
    p.add_argument("--stop-after", type=int, default=None, metavar="K",
                   help="stop after K jobs, as if interrupted (finish later with the same command)")
    p.add_argument("--targets", default=None, metavar="FILE",
                   help="a TOML or JSON file of per-scenario bounds on each learned entrant's IQM ratio to AGDI's "
                        "(position_rmse, position_max, chatter) and on its rates (max_terminated, min_success); "
                        "writes OUT/targets.txt and exits 1 when a target is unmet (docs/benchmark.md)")
    p.add_argument("--flyable", default=None, metavar="KEY=VALUE,...",
                   help="bounds of the flyable verdict, any of saturation (share of steps at a rotor limit, "
                        f"default {FLYABLE.saturation:g}), high_frequency (share of rotor-command power above 20 Hz, "
                        f"default {FLYABLE.high_frequency:g}) and lag_sensitivity (RMSE with a 30 ms motor lag / "
                        f"without, default {FLYABLE.lag_sensitivity:g}); docs/benchmark.md, 'Flyable'")
    p.add_argument("--no-plots", action="store_true", help="write report.md without the PNG plots")
    p.add_argument("--no-progress", action="store_true",
                   help="no progress: neither the live bar (on a terminal) nor the line per job (otherwise)")
    p.add_argument("--debug", action="store_true", help="show the full traceback of an error")
    return p


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        controllers = _csv_list(args.controllers, controller_names(), "controller(s)")
        scenarios = _csv_list(args.scenarios, list(SCENARIOS), "scenario(s)")
        if not scenarios:
            raise argparse.ArgumentTypeError("--scenarios: give at least one scenario")
        scenarios = on_vehicle(scenarios, args.vehicle)
        policies = [parse_policy_arg(t) for t in args.policy]
        targets = load_targets(args.targets, scenarios) if args.targets else None
        flyable = parse_thresholds(args.flyable) if args.flyable is not None else FLYABLE
        for module in args.allow_import:
            if not all(part.isidentifier() for part in module.split(".")):
                raise ValueError(f"--allow-import {module!r}: expected a module name such as 'my_pkg.controllers'")
    except (argparse.ArgumentTypeError, ValueError) as e:
        parser.error(str(e))
    if args.episodes is None:
        args.episodes = SUITES[args.suite].episodes
    if args.episodes < 1:
        parser.error("--episodes must be >= 1")
    if args.chunk < 1:
        parser.error("--chunk must be >= 1")
    if args.workers < 1:
        parser.error("--workers must be >= 1")
    if args.stop_after is not None and args.stop_after < 1:
        parser.error("--stop-after must be >= 1")
    if args.episode_length is not None and not (math.isfinite(args.episode_length) and args.episode_length > 0):
        parser.error("--episode-length must be > 0")
    try:
        check_seed_base(args.seed, args.episodes, force=args.allow_training_seeds)
    except ValueError as e:
        parser.error(str(e))
    command = "quad-gym bench " + " ".join(shlex.quote(a) for a in argv)
    terminal = sys.stdout.isatty() and sys.stderr.isatty()
    progress = not args.no_progress and terminal
    previous = _sigterm_as_interrupt()
    try:
        res = run_bench(args.out, scenarios=scenarios, controllers=controllers, policies=policies,
                        shipped=not args.no_shipped, episodes=args.episodes, base=args.seed, full=args.full,
                        length_cap=args.episode_length, chunk=args.chunk, backend=args.backend,
                        workers=args.workers, ray_address=args.ray_address, resume=args.resume,
                        stop_after=args.stop_after, progress=progress, plots=not args.no_plots,
                        command=command.strip(), log=lambda m: print(m, file=sys.stderr, flush=True),
                        trust_pickle=args.trust_pickle, skip_broken=args.skip_broken, checkpoint=args.checkpoint,
                        targets=targets, allow_imports=tuple(args.allow_import),
                        job_lines=not args.no_progress and not terminal, exported=args.exported, flyable=flyable)
    except StopRun as e:
        print(f"quad-gym bench: {e}; the finished episodes are in {Path(args.out) / RESULTS_FILE} "
              "(rerun the same command to resume)", file=sys.stderr)
        return 3
    except KeyboardInterrupt as e:
        how = "terminated (SIGTERM)" if isinstance(e, Terminated) else "interrupted"
        print(f"\nquad-gym bench: {how}; the finished episodes are in {Path(args.out) / RESULTS_FILE} "
              "(rerun the same command to resume)", file=sys.stderr)
        return 143 if isinstance(e, Terminated) else 130
    except (BrokenEntrantError, BenchOutputError, TargetsError, UnsafePathError) as e:
        if args.debug:
            raise
        print(f"quad-gym bench: error: {e}", file=sys.stderr)
        return 1
    except OSError as e:  # e.g. the disk is full: rows already written stay valid (each line has a checksum)
        if args.debug:
            raise
        print(f"quad-gym bench: error: cannot write to {args.out}: {e.strerror or e}; the episodes written so far "
              f"are in {Path(args.out) / RESULTS_FILE} (rerun the same command to resume)", file=sys.stderr)
        return 1
    except RuntimeError as e:  # e.g. --backend ray without Ray installed, or Ray unreachable
        if args.debug:
            raise
        print(f"quad-gym bench: error: {e}", file=sys.stderr)
        return 1
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
    print(res["table"])
    if res["plan"].sets:  # policy sets: the aggregates over their runs (all entrants: aggregate.txt)
        print("\n" + res["aggregate_table"])
    ph = res["phases"]
    print(f"\n{len(res['rows'])} episodes in {res['wall_s']:.1f} s (loading entrants {ph['plan_s']:.1f} s, "
          f"episodes {ph['jobs_s']:.1f} s, report {ph.get('report_s', 0.0):.1f} s); results: {res['out'] / RESULTS_FILE}, "
          f"summary: {res['out'] / 'summary.csv'}, report: {res['out'] / 'report.md'}", flush=True)
    if targets is not None:
        print("\n" + res["targets_table"])
        if not all(r["met"] for r in res["targets"]):
            print(f"quad-gym bench: targets unmet (see {res['out'] / 'targets.txt'})", file=sys.stderr)
            return 1
    return 1 if res["errors"] else 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
