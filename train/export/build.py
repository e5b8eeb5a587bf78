"""Compile an exported C entrant on this host and fly it in the simulator through ctypes.

:func:`compile_library` builds ``PREFIX.c`` with the host harness (``c/harness.c``: batch entry
points over double arrays, not part of the export) into a shared library, with
``cc -std=c99 -Wall -Wextra -Werror``; a compiler error is a :class:`CompileError` carrying its
first line. :class:`ExportedController` is a :class:`quad_gym.baselines.base.Controller` whose
``compute`` calls that library, so every runner that flies a controller (the bench, the tests)
flies the export exactly like the Python entrant it came from.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from quad_gym.baselines.base import Controller
from quad_gym.vehicle import X4_FLYER, Vehicle

from .ccode import FRAGMENTS
from .outdir import read_manifest

__all__ = ["CompileError", "NoCompilerError", "compiler", "C_FLAGS", "compile_library", "ExportedLibrary",
           "ExportedController", "exported_factory"]

C_FLAGS = ("-std=c99", "-Wall", "-Wextra", "-Werror")


class CompileError(RuntimeError):
    """The C compiler rejected an export (the message is its first line of output)."""


class NoCompilerError(RuntimeError):
    """No C compiler on this host (``$CC`` or ``cc``)."""


def compiler() -> str | None:
    """The host C compiler: ``$CC`` or ``cc`` on the PATH, None if there is none."""
    return shutil.which(os.environ.get("CC", "cc"))


def run_compiler(args, what: str) -> None:
    cc = compiler()
    if cc is None:
        raise NoCompilerError(f"no C compiler: set CC or install cc to build {what}")
    res = subprocess.run([cc, *args], capture_output=True, text=True)
    if res.returncode != 0:
        lines = [ln for ln in (res.stderr + res.stdout).splitlines() if ln.strip()]
        raise CompileError(f"cc failed on {what}: {lines[0] if lines else f'exit {res.returncode}'}")


def compile_library(folder, prefix: str, build_dir=None, opt: str = "-O2") -> Path:
    """``folder/PREFIX.c`` and the harness as a shared library (in ``build_dir``, default a new
    temporary folder); returns its path."""
    folder = Path(folder)
    src, header = folder / f"{prefix}.c", folder / f"{prefix}.h"
    for f in (src, header):
        if not f.is_file():
            raise FileNotFoundError(f"export folder {folder}: {f.name} is missing")
    digest = hashlib.sha256(src.read_bytes() + header.read_bytes()).hexdigest()[:16]
    build = Path(build_dir) if build_dir is not None else default_build_dir()
    build.mkdir(parents=True, exist_ok=True)
    lib = build / f"lib{prefix}-{digest}{opt}.so"
    if not lib.exists():  # keyed on the sources: a changed export builds anew
        tmp = build / f".{lib.name}.{os.getpid()}"
        run_compiler([*C_FLAGS, opt, "-fPIC", "-shared", f"-I{folder}", f'-DQG_HEADER="{prefix}.h"',
                      str(FRAGMENTS / "harness.c"), str(src), "-o", str(tmp), "-lm"], src.name)
        os.replace(tmp, lib)
    return lib


def default_build_dir() -> Path:
    """Where the host libraries are built (one per source digest, shared by the processes)."""
    return Path(tempfile.gettempdir()) / f"quad_gym_export_{os.getuid()}"


class ExportedLibrary:
    """The ctypes view of a compiled export: batch init, reset and step over N states."""

    def __init__(self, path):
        self.lib = ctypes.CDLL(str(path))
        dp = ctypes.POINTER(ctypes.c_double)
        up = ctypes.POINTER(ctypes.c_ubyte)
        self.lib.qg_harness_state_size.restype = ctypes.c_int
        self.lib.qg_harness_init.argtypes = [ctypes.c_void_p, ctypes.c_int]
        self.lib.qg_harness_reset.argtypes = [ctypes.c_void_p, ctypes.c_int, up]
        self.lib.qg_harness_step.argtypes = [ctypes.c_void_p, ctypes.c_int, dp, dp, dp, up, dp]
        self.state_size = int(self.lib.qg_harness_state_size())

    def states(self, n: int) -> np.ndarray:
        buf = np.zeros(n * self.state_size + 16, dtype=np.uint8)
        return buf[(-buf.ctypes.data) % 16:][: n * self.state_size]  # 16-byte aligned

    @staticmethod
    def _p(a, kind):
        return a.ctypes.data_as(ctypes.POINTER(kind))

    def init(self, states, n) -> None:
        self.lib.qg_harness_init(states.ctypes.data, n)

    def reset(self, states, n, mask) -> None:
        self.lib.qg_harness_reset(states.ctypes.data, n, self._p(mask, ctypes.c_ubyte))

    def step(self, states, n, measured, reference, omega, saturated, attitude_command) -> None:
        self.lib.qg_harness_step(states.ctypes.data, n, self._p(measured, ctypes.c_double),
                                 self._p(reference, ctypes.c_double), self._p(omega, ctypes.c_double),
                                 self._p(saturated, ctypes.c_ubyte), self._p(attitude_command, ctypes.c_double))


class ExportedController(Controller):
    """An exported C entrant (a folder written by ``quad-gym export --format c``) flown as a
    controller: ``compute(measured, reference)`` calls its ``step`` once per env. Its vehicle
    and period are compiled in, so the env's nominal vehicle and ``dt`` must be the exported ones."""

    name = "exported"
    detail = "exported C entrant"

    def __init__(self, folder, vehicle: Vehicle = X4_FLYER, dt: float = 0.01, num_envs: int = 1, build_dir=None,
                 run: str | None = None):
        super().__init__(vehicle, dt, num_envs)
        sub = exported_run(folder, run)
        self.folder = Path(folder) / sub["folder"]
        self.entrant = read_manifest(folder)["entrant"] + (f"/{sub['run']}" if sub["run"] else "")
        self.hash = sub["hash"]
        if not np.array_equal(np.asarray(sub["vehicle"]), vehicle.to_array()):
            raise ValueError(f"exported entrant {self.entrant!r} was exported for another vehicle than this env's "
                             "nominal one (export it again with --vehicle)")
        if abs(sub["dt"] - self.dt) > 1e-12:
            raise ValueError(f"exported entrant {self.entrant!r} runs at dt={sub['dt']:g} s, the env at {self.dt:g} s "
                             f"(export it again with --rate {1.0 / self.dt:g})")
        self.library = ExportedLibrary(compile_library(self.folder, sub["prefix"], build_dir))
        self._states = self.library.states(self.num_envs)
        self.library.init(self._states, self.num_envs)
        self._sat = np.zeros(self.num_envs, dtype=np.uint8)
        self.attitude_command = np.zeros((self.num_envs, 3))

    def reset(self, mask=None) -> None:
        mask = self._mask(mask, self.num_envs)
        self.library.reset(self._states, self.num_envs, np.ascontiguousarray(mask, dtype=np.uint8))
        self.omega[mask] = 0.0
        self.saturated[mask] = False

    def compute(self, measured: np.ndarray, reference: np.ndarray) -> np.ndarray:
        self._check_inputs(measured, reference)
        self.library.step(self._states, self.num_envs, np.ascontiguousarray(measured, dtype=np.float64),
                          np.ascontiguousarray(reference, dtype=np.float64), self.omega, self._sat,
                          self.attitude_command)
        self.saturated[:] = self._sat != 0
        self.attitude_desired = self.attitude_command
        return self.omega


def exported_run(folder, run: str | None = None) -> dict:
    """The manifest entry of run ``run`` of the C export in ``folder`` (None: its only run)."""
    manifest = read_manifest(folder)
    if manifest["format"] != "c":
        raise ValueError(f"exported entrant {folder}: format {manifest['format']!r} cannot fly "
                         "(give a --format c export)")
    runs = manifest["runs"]
    names = [r["run"] for r in runs]
    if run is None and len(runs) > 1:
        raise ValueError(f"exported entrant {folder} holds {len(runs)} runs: name one ({', '.join(names)})")
    if run is not None and run not in names:
        raise ValueError(f"exported entrant {folder}: no run {run!r} (runs: {', '.join(names) or 'none'})")
    return runs[0] if run is None else runs[names.index(run)]


def exported_factory(folder, build_dir=None, run: str | None = None) -> type:
    """A controller class for the C export in ``folder`` (run ``run`` of a set), built as
    ``cls(vehicle=, dt=, num_envs=)`` like a registered controller, so that every runner
    (:func:`quad_gym.baselines.rollout.run_episodes`, ``rollout``, the bench) flies it."""
    sub = exported_run(folder, run)

    class Exported(ExportedController):
        name = f"{read_manifest(folder)['entrant']}{'/' + sub['run'] if sub['run'] else ''}@c"

        def __init__(self, vehicle=X4_FLYER, dt=0.01, num_envs=1):
            super().__init__(folder, vehicle=vehicle, dt=dt, num_envs=num_envs, build_dir=build_dir, run=run)

    return Exported


def bench_entrants(folder) -> list:
    """``[(name, spec, fingerprint, detail)]``: one bench entrant per run of the C export in
    ``folder`` (``quad-gym bench --exported``); ``spec`` is ``FOLDER`` or ``FOLDER#RUN`` for
    :func:`factory_from_spec`, the fingerprint the entrant's hash (a changed export is a new entrant)."""
    manifest = read_manifest(folder)
    if manifest["format"] != "c":
        raise ValueError(f"--exported {folder}: a {manifest['format']!r} export cannot fly (give a --format c export)")
    out = []
    for r in manifest["runs"]:
        label = manifest["entrant"] + (f"/{r['run']}" if r["run"] else "")
        spec = str(Path(folder).resolve()) + (f"#{r['run']}" if r["run"] else "")
        out.append((f"{label}@c", spec, f"c-{r['hash'][:16]}", f"exported C of {label} ({r['prefix']}.c)"))
    return out


def factory_from_spec(spec: str):
    """:func:`exported_factory` of a :func:`bench_entrants` spec ``FOLDER`` or ``FOLDER#RUN``."""
    folder, _, run = spec.partition("#")
    return exported_factory(folder, run=run or None)
