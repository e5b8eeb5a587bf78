"""The one interface every controller (and, through an adapter, every learned policy) uses.

A controller is constructed with the *nominal* vehicle (never the perturbed plant), the
control period ``dt`` and the batch size ``num_envs``. Each control step it receives
what an onboard controller would know, for the whole batch:

* ``measured`` (N, 12): position, velocity (world, z up), Euler angles (phi, theta, psi),
  body rates (p, q, r) — see docs/conventions.md;
* ``reference`` (N, 12): position, velocity, acceleration, yaw, yaw rate, yaw
  acceleration of the task's reference at this step;

and returns rotor-speed commands (N, 4) in rad/s, already through the prioritised
inverse mixer (:mod:`quad_gym.mixer`). After each call:

* ``wrench`` (N, 4): the commanded [T, tau_x, tau_y, tau_z] (before the mixer);
* ``saturated`` (N,): the mixer's flag;
* ``attitude_desired`` (N, 3): roll, pitch, yaw (rad) the *position loop* asks for at this
  step, before any filter of the inner loop (AGDI/GDI: the outer loop's (phi_d, theta_d)
  after the tilt limit and before the command filter, with the reference yaw);
* ``attitude_command`` (N, 3): roll, pitch, yaw (rad) that the *inner loop actually
  tracks* at this step, after its own filters: AGDI/GDI the command filter's output
  (filtered phi_d, theta_d and the reference yaw, ``diag[:, D.ATT_DES]``); PID the
  (phi_d, theta_d, psi_d) its attitude P loop acts on (no filter on the set-point, so the
  same values as ``attitude_desired``); SE(3) the Z-Y-X Euler angles of ``R_d`` (likewise
  unfiltered). The error against it measures the inner loop alone; the error against
  ``attitude_desired`` adds the command-to-attitude delay of each design's filters.

It never sees the wind or the true parameters.
Internal states (integrators, filters, adaptive gains) are kept per env;
``reset(mask)`` re-initialises the envs where ``mask`` is True (all when None).
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import fields
from pathlib import Path

import numpy as np

import quad_gym
from quad_gym import _numba_cache
from quad_gym.vehicle import X4_FLYER, Vehicle

# Every controller module imports this one before defining its kernels: fence their numba
# cache on baselines' and quad_gym's sources, since they inline quad_gym's mixer and fold
# its vehicle constants (without this an edit there would leave stale controller kernels).
_numba_cache.install(str(Path(__file__).resolve().parent), depends_on=(str(Path(quad_gym.__file__).resolve().parent),))

__all__ = ["Controller", "KernelController", "Gains", "validate_gains", "TUNED_DIR"]

TUNED_DIR = Path(__file__).resolve().parent / "tuned"


class Controller:
    """Base class: holds the nominal vehicle, batch size and control period.

    Class attributes every registered controller sets (the benchmark, the paper apps and
    the gain-robustness test read them): ``name`` (its registered name, see
    ``pyproject.toml`` group ``quad_gym.controllers``), ``detail`` (one line for tables),
    ``feedback_gains`` (the fields of its gains dataclass that are feedback gains, as
    opposed to limits, bounds and filter constants) and ``filter_constants`` (the fields
    that are filter and integrator constants: filter bandwidths and time constants,
    integrator and adaptation clamps). The gain-robustness test perturbs each group in its
    own sweep, so that every controller is perturbed in the same class of constants.
    ``default_gains()`` is the gain set the class flies when given none.
    """

    name = "controller"
    detail = ""
    feedback_gains: tuple = ()
    filter_constants: tuple = ()
    Gains: type = None

    @classmethod
    def default_gains(cls):
        """The gains used when none are given (the shipped tuning)."""
        return cls.Gains()

    def __init__(self, vehicle: Vehicle = X4_FLYER, dt: float = 0.01, num_envs: int = 1):
        if not isinstance(vehicle, Vehicle):
            raise TypeError(f"vehicle must be a quad_gym.Vehicle, got {type(vehicle).__name__}")
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a finite number > 0 (seconds), got {dt!r}")
        if int(num_envs) != num_envs or num_envs < 1:
            raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        self.vehicle = vehicle
        self.dt = float(dt)
        self.num_envs = int(num_envs)
        # Nominal parameters, one row per env (controllers may be given per-env nominal models).
        self.params = np.repeat(vehicle.to_array()[None], self.num_envs, axis=0)
        self.wrench = np.zeros((self.num_envs, 4))  # last [T, tau_x, tau_y, tau_z] command
        self.saturated = np.zeros(self.num_envs, dtype=np.bool_)
        self.omega = np.zeros((self.num_envs, 4))
        self.attitude_desired = np.zeros((self.num_envs, 3))  # (phi, theta, psi)_d, rad
        self.attitude_command = self.attitude_desired  # subclasses with a command filter override

    def reset(self, mask=None) -> None:  # pragma: no cover - overridden
        raise NotImplementedError

    def compute(self, measured: np.ndarray, reference: np.ndarray) -> np.ndarray:  # pragma: no cover
        raise NotImplementedError

    def __call__(self, measured, reference):
        return self.compute(measured, reference)

    def _check_inputs(self, measured, reference):
        n = self.num_envs
        if measured.shape != (n, 12) or reference.shape != (n, 12):
            raise ValueError(
                f"{self.name}: measured and reference must have shape ({n}, 12), got "
                f"{measured.shape} and {reference.shape}"
            )

    @staticmethod
    def _mask(mask, n):
        if mask is None:
            return np.ones(n, dtype=np.bool_)
        mask = np.asarray(mask, dtype=np.bool_)
        if mask.shape != (n,):
            raise ValueError(f"reset mask must have shape ({n},), got {mask.shape}")
        return mask


class KernelController(Controller):
    """A controller whose batch step is one numba kernel
    ``kernel(measured, reference, params, gain_array, state, dt, wrench, omega, saturated,
    attitude_desired)`` (PID, SE(3)). Subclasses set ``Gains``, ``state_size`` and
    ``_kernel = staticmethod(...)``. Their attitude loops track the kernel's
    ``attitude_desired`` unfiltered, so ``attitude_command`` is that same array."""

    Gains: type = None
    state_size: int = 0

    def __init__(self, vehicle: Vehicle = X4_FLYER, dt: float = 0.01, num_envs: int = 1, gains=None):
        super().__init__(vehicle, dt, num_envs)
        gains = self.default_gains() if gains is None else gains
        if not isinstance(gains, self.Gains):
            raise TypeError(f"gains must be {self.Gains.__name__}, got {type(gains).__name__}")
        if not gains.acc_z_max < vehicle.g:
            raise ValueError(f"{self.Gains.__name__}.acc_z_max must be < g = {vehicle.g}, got {gains.acc_z_max!r}")
        self.gains = gains
        # One gain row per env (the tuners evaluate many gain sets in one batch).
        self.gain_array = np.repeat(gains.to_array()[None], self.num_envs, axis=0)
        self._state = np.zeros((self.num_envs, self.state_size))

    def set_env_gains(self, gains, envs) -> None:
        """Give the envs ``envs`` (indices or a bool mask) other gains (the tuners fly many
        gain sets in one batch)."""
        if not isinstance(gains, self.Gains):
            raise TypeError(f"gains must be {self.Gains.__name__}, got {type(gains).__name__}")
        self.gain_array[envs] = gains.to_array()

    def reset(self, mask=None) -> None:
        mask = self._mask(mask, self.num_envs)
        self._state[mask] = 0.0
        self.wrench[mask] = 0.0
        self.omega[mask] = 0.0
        self.saturated[mask] = False
        self.attitude_desired[mask] = 0.0

    def compute(self, measured: np.ndarray, reference: np.ndarray) -> np.ndarray:
        if measured.shape != (self.num_envs, 12) or reference.shape != (self.num_envs, 12):
            self._check_inputs(measured, reference)
        self._kernel(measured, reference, self.params, self.gain_array, self._state, self.dt,
                     self.wrench, self.omega, self.saturated, self.attitude_desired)
        return self.omega


def validate_gains(gains) -> None:
    """Every field of a gains dataclass must be a finite number; fields named in
    ``gains._nonneg`` may be zero, all others must be > 0; a field of ``gains._below``
    (``{name: bound}``) must be below its bound. Raises ValueError naming it."""
    nonneg = set(getattr(gains, "_nonneg", ()))
    for f in fields(gains):
        v = getattr(gains, f.name)
        if not isinstance(v, (int, float, np.floating, np.integer)) or not math.isfinite(v):
            raise ValueError(f"{type(gains).__name__}.{f.name} must be a finite number, got {v!r}")
        if f.name in nonneg:
            if v < 0:
                raise ValueError(f"{type(gains).__name__}.{f.name} must be >= 0, got {v!r}")
        elif v <= 0:
            raise ValueError(f"{type(gains).__name__}.{f.name} must be > 0, got {v!r}")
    for name, bound in getattr(gains, "_below", {}).items():
        v = getattr(gains, name)
        if not v < bound:
            raise ValueError(f"{type(gains).__name__}.{name} must be < {bound:g}, got {v!r}")


class Gains:
    """Conversions shared by the frozen gain dataclasses (``AGDIGains``, ``PIDGains``,
    ``SE3Gains``). A subclass sets ``_tuned_file``, the tuner output its defaults come from."""

    _nonneg: tuple = ()
    _below: dict = {}
    _tuned_file: str = ""

    def replace(self, **changes):
        return dataclasses.replace(self, **changes)

    def to_array(self) -> np.ndarray:
        return np.array([float(getattr(self, f.name)) for f in fields(self)], dtype=np.float64)

    def as_dict(self) -> dict:
        return {f.name: float(getattr(self, f.name)) for f in fields(self)}

    @classmethod
    def from_dict(cls, d: dict):
        unknown = set(d) - {f.name for f in fields(cls)}
        if unknown:
            raise ValueError(f"unknown {cls.__name__} field(s) {sorted(unknown)}")
        return cls(**{k: float(v) for k, v in d.items()})

    @classmethod
    def from_json(cls, path=None):
        """Gains from a tuner output file (its ``"gains"`` entry); default: the shipped one."""
        data = json.loads(Path(path or TUNED_DIR / cls._tuned_file).read_text())
        return cls.from_dict(data["gains"] if "gains" in data else data)
