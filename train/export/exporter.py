"""Resolve an entrant, write its export files, record them in the folder's manifest.

An entrant is a registered controller name (``pid``), a controller reference
``module:Class`` or class, or a learned policy: a run folder, a set folder (each run, or the
one named by ``run``) or the name of a shipped policy (``train/policies/NAME``).
"""

from __future__ import annotations

import importlib
import json
from dataclasses import dataclass
from pathlib import Path

import quad_gym
from quad_gym import plugins
from quad_gym.baselines.base import Controller
from quad_gym.vehicle import VEHICLE_PRESETS, make_vehicle

from quad_gym.train.inference.sets import is_set, load_set

from . import outdir
from .ccode import c_prefix
from .controllers import EXPORTERS, controller_hash, controller_program
from .errors import ExportError, NotExportableError, UnknownFormatError
from .learned import learned_files

__all__ = ["FORMATS", "export", "resolve_entrant", "Entrant", "SHIPPED_DIR", "c_prefix"]

FORMATS = ("c", "onnx")
SHIPPED_DIR = Path(__file__).resolve().parent.parent / "policies"


@dataclass
class Entrant:
    """What is exported: a controller class, or the runs of a learned policy."""

    name: str
    controller: type | None = None
    runs: tuple = ()  # ((run folder, run name or ""), ...)


def parse_vehicle(vehicle):
    """A preset name, or a JSON object ``{"preset": name, field: value, ...}`` (a preset with some
    fields changed, :func:`quad_gym.vehicle.make_vehicle`), checked; returns the name or the dict."""
    if isinstance(vehicle, str) and vehicle.lstrip().startswith("{"):
        try:
            vehicle = json.loads(vehicle)
        except ValueError as e:
            raise ExportError(f"--vehicle: not a JSON object ({e})") from None
    if isinstance(vehicle, str) and vehicle not in VEHICLE_PRESETS:
        raise ExportError(f"--vehicle {vehicle!r} is not one of {', '.join(VEHICLE_PRESETS)} (or a JSON object)")
    try:
        make_vehicle(vehicle)
    except (TypeError, ValueError) as e:
        raise ExportError(f"--vehicle: {e}") from None
    return vehicle


def _controller_from_ref(ref: str):
    module, _, attr = ref.partition(":")
    try:
        obj = getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError) as e:
        raise ExportError(f"entrant {ref!r}: cannot import it ({e})") from None
    return obj


def resolve_entrant(entrant, run: str | None = None) -> Entrant:
    """The :class:`Entrant` of a name, path, ``module:Class`` reference or controller class."""
    if isinstance(entrant, type):
        cls, name = entrant, getattr(entrant, "name", entrant.__name__)
    elif isinstance(entrant, str) and entrant in plugins.controller_names():
        cls, name = plugins.controller_class(entrant), entrant
    elif isinstance(entrant, str) and ":" in entrant and not Path(entrant).exists():
        cls, name = _controller_from_ref(entrant), entrant
    else:
        return _learned_entrant(str(entrant), run)
    if not (isinstance(cls, type) and issubclass(cls, Controller)):
        raise ExportError(f"entrant {name!r} is not a quad_gym controller class")
    if cls not in EXPORTERS:
        known = sorted(c.name for c in EXPORTERS)
        raise NotExportableError(f"entrant {name!r} cannot be exported: controller {cls.__module__}.{cls.__qualname__} "
                                 f"has no export hook (exportable controllers: {', '.join(known)})")
    if run is not None:
        raise ExportError(f"--run {run!r}: only a set of learned runs has runs, not controller {name!r}")
    return Entrant(name=name, controller=cls)


def _learned_entrant(text: str, run: str | None) -> Entrant:

    path = Path(text)
    if not path.exists() and (SHIPPED_DIR / text).is_dir() and "/" not in text:
        path = SHIPPED_DIR / text
    if not path.is_dir():
        shipped = sorted(p.name for p in SHIPPED_DIR.iterdir() if p.is_dir()) if SHIPPED_DIR.is_dir() else []
        controllers = ", ".join(plugins.controller_names())
        raise ExportError(f"unknown entrant {text!r}: give a registered controller ({controllers}), "
                          f"a shipped policy ({', '.join(shipped)}) or a policy run or set folder")
    name = path.resolve().name
    if is_set(path):
        runs = [(Path(p), n) for p, n in load_set(path)]
        if run is not None:
            chosen = [(p, n) for p, n in runs if n == run or Path(p).name == run]
            if not chosen:
                raise ExportError(f"--run {run!r} is not a run of set {name!r} (runs: {', '.join(n for _, n in runs)})")
            runs = chosen
        return Entrant(name=name, runs=tuple((p, Path(p).name) for p, _ in runs))
    if not (path / "policy.json").is_file():
        raise ExportError(f"entrant {text!r}: a folder without policy.json or set.json is not a policy run or set")
    if run is not None:
        raise ExportError(f"--run {run!r}: {name!r} is one run, not a set")
    return Entrant(name=name, runs=((path, ""),))


def export(entrant, fmt: str, out, *, overwrite: bool = False, run: str | None = None, vehicle="x4_flyer",
           control_rate: float = 100.0, obs_delay: float = 0.0) -> dict:
    """Export ``entrant`` as ``fmt`` (:data:`FORMATS`) into the folder ``out``; returns its manifest.

    A controller is exported for ``vehicle`` (a preset name) at ``control_rate`` Hz (both
    compiled in); a learned policy for the vehicle and rate it was trained on. Every check
    runs before the first file is written."""
    if fmt not in FORMATS:
        raise UnknownFormatError(f"--format {fmt!r} is not one of {', '.join(FORMATS)}")
    vehicle = parse_vehicle(vehicle)
    if isinstance(obs_delay, bool) or not isinstance(obs_delay, (int, float)) or not 0.0 <= obs_delay <= 1.0:
        raise NotExportableError(f"--obs-delay must be a number of seconds in [0, 1], got {obs_delay!r}")
    ent = resolve_entrant(entrant, run)
    delete = outdir.prepare(out, overwrite)
    if ent.controller is not None:
        if obs_delay:
            raise NotExportableError(f"--obs-delay is for a learned policy with obs_predict_delay; {ent.name!r} is a "
                                     "controller")
        if fmt != "c":
            raise NotExportableError(f"entrant {ent.name!r} is a controller: --format onnx is for learned policies "
                                     "(use --format c)")
        files, runs = _controller_files(ent, vehicle, control_rate)
    else:

        files, runs = learned_files(ent, fmt, vehicle, float(obs_delay))
    manifest = {"entrant": ent.name, "format": fmt, "runs": runs, "quad_gym": quad_gym.__version__}
    return outdir.write_files(out, files, manifest, delete)


def _vehicle_label(vehicle) -> str:
    return vehicle if isinstance(vehicle, str) else json.dumps(vehicle, sort_keys=True)


def _controller_files(ent: Entrant, vehicle_name, control_rate: float):
    vehicle = make_vehicle(vehicle_name)
    if not (isinstance(control_rate, (int, float)) and 1.0 <= float(control_rate) <= 10_000.0):
        raise ExportError(f"--rate must be a control rate in [1, 10000] Hz, got {control_rate!r}")
    ctrl = ent.controller(vehicle=vehicle, dt=1.0 / float(control_rate), num_envs=1)
    digest = controller_hash(ent.name, ctrl)
    prefix = c_prefix(ent.name)
    provenance = [f"Entrant: controller {ent.name!r} ({ent.controller.__module__}.{ent.controller.__qualname__}), "
                  f"default gains, vehicle {_vehicle_label(vehicle_name)}, "
                  f"{float(control_rate):g} Hz",
                  f"Entrant hash (sha256 of its class source, gains, vehicle, period): {digest}",
                  f"Written by quad_gym {quad_gym.__version__} (quad-gym export); do not edit."]
    prog = controller_program(ent.name, ctrl, prefix, provenance, digest)
    files = {f"{prefix}.h": prog.header(), f"{prefix}.c": prog.source()}
    runs = [{"run": "", "folder": ".", "prefix": prefix, "hash": digest, "kind": "controller",
             "vehicle": vehicle.to_array().tolist(), "dt": ctrl.dt, "files": sorted(files)}]
    return files, runs
