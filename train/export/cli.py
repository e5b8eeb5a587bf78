"""``quad-gym export``: write an entrant as C99 (controllers, learned policies) or ONNX (learned actors).

Examples::

    quad-gym export pid --format c --out exported/pid
    quad-gym export se3 --format c --vehicle crazyflie2 --rate 500 --out exported/se3_cf
    quad-gym export ppo_hover_fast --run seed0 --format c --out exported/hover
    quad-gym export ppo_tracker --format onnx --out exported/tracker_onnx   # every run of the set

The folder gets ``PREFIX.c`` / ``PREFIX.h`` (or ``PREFIX.onnx``) per run and a manifest,
``quad_gym_export.json``; ``quad-gym bench --exported DIR`` flies a C export like a native entrant.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from quad_gym.vehicle import VEHICLE_PRESETS

from .build import compile_library
from .errors import ExportError
from .exporter import FORMATS, export
from .outdir import OutputFolderError

__all__ = ["build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="quad-gym export", description=__doc__.splitlines()[0].split(": ", 1)[1],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("entrant", help="a registered controller (pid, se3, ...), a controller module:Class, a shipped "
                                   "policy (train/policies/NAME), or a policy run or set folder")
    p.add_argument("--format", required=True, help=f"output format: {', '.join(FORMATS)}")
    p.add_argument("--out", required=True, help="output folder (refused if it exists, unless --overwrite)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace a previous export in --out (deletes only the files its manifest lists)")
    p.add_argument("--run", default=None, help="a set: export only this run (default: every run)")
    p.add_argument("--vehicle", default="x4_flyer",
                   help=f"nominal vehicle compiled in: a preset ({', '.join(VEHICLE_PRESETS)}) or a JSON object "
                        "{\"preset\": NAME, FIELD: VALUE, ...} (e.g. the real Crazyflie's rotor_spin, docs/deploy.md)")
    p.add_argument("--rate", type=float, default=100.0,
                   help="a controller: control rate compiled in, Hz (a learned policy keeps its training rate)")
    p.add_argument("--obs-delay", type=float, default=0.0, metavar="S",
                   help="--format c, a policy with obs_predict_delay: the age of the state estimate it is given plus the "
                        "actuation delay, s, its observation is predicted over (default 0: the estimate is current, as "
                        "the Crazyflie's Kalman filter gives it)")
    p.add_argument("--check", action="store_true", help="--format c: compile the export with the host cc afterwards")
    p.add_argument("--debug", action="store_true", help="show the full traceback of an error")
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(sys.argv[1:] if argv is None else argv)
    try:
        manifest = export(args.entrant, args.format, args.out, overwrite=args.overwrite, run=args.run,
                          vehicle=args.vehicle, control_rate=args.rate, obs_delay=args.obs_delay)
        if args.check and args.format == "c":


            for r in manifest["runs"]:
                compile_library(Path(args.out) / r["folder"], r["prefix"])
    except (ExportError, OutputFolderError, RuntimeError) as e:  # bad input exits 2, a failed build 1
        if args.debug:
            raise
        print(f"quad-gym export: error: {type(e).__name__}: {e}", file=sys.stderr)
        return 1 if isinstance(e, RuntimeError) else 2
    for r in manifest["runs"]:
        print(f"{manifest['entrant']}{'/' + r['run'] if r['run'] else ''}: {', '.join(r['files'])} "
              f"(hash {r['hash'][:12]})")
    print(f"{len(manifest['files'])} files in {args.out} (manifest quad_gym_export.json)")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
