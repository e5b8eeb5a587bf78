"""``QuadBatch``: the structure-of-arrays world that both envs step.

The single env is a ``QuadBatch`` of one; the vector env a ``QuadBatch`` of N. All
per-episode draws (plant parameters, task, wind, noise key, initial offsets) come from
the env's own ``numpy.random.Generator`` at reset, in a fixed order, so that env ``i`` of
a batch seeded ``s + i`` replays a single env seeded ``s + i`` bit for bit.
"""

from __future__ import annotations

import importlib
import math
from dataclasses import dataclass, field

import numpy as np

from .. import dynamics
from ..randomization import Randomization, make_randomization
from ..tasks import TASK_PARAM_SIZE, TaskSpec, make_task, reference
from ..vehicle import NUM_PARAMS, X4_FLYER, Vehicle, make_vehicle
from ..wind import WIND_PARAM_SIZE, WIND_STATE_SIZE, WindSpec, make_wind
from . import kernel as K

__all__ = ["EnvConfig", "QuadBatch", "DEFAULT_REFERENCE_CONTROLLER"]

DEFAULT_REFERENCE_CONTROLLER = "baselines.agdi:AGDI"


def _positive(name, value, allow_zero=False):
    ok = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool) and math.isfinite(value)
    if not ok or value < 0 or (value == 0 and not allow_zero):
        rng = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"{name} must be a finite number {rng}, got {value!r}")
    return float(value)


@dataclass(frozen=True)
class EnvConfig:
    """Validated keyword arguments of ``QuadAGDI-v0`` (see the env docstring)."""

    task: TaskSpec | str = "helix"
    wind: WindSpec | str | dict | None = "paper"
    randomize: Randomization | str | float | dict | None = "paper"
    action_mode: str = "rotors"
    control_rate: float = 100.0
    physics_rate: float = 500.0
    episode_length: float | None = None
    vehicle: Vehicle | str = X4_FLYER
    max_tilt_deg: float = 90.0
    max_position_error: float = 10.0
    world_box: tuple = (500.0, 500.0)
    initial_noise: float = 0.0
    residual_scale: float = 0.1
    reference_controller: str | object = DEFAULT_REFERENCE_CONTROLLER
    task_options: dict = field(default_factory=dict)
    plant_overrides: dict = field(default_factory=dict)

    def __post_init__(self):
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731
        set_("task", make_task(self.task, **dict(self.task_options)) if isinstance(self.task, str) else make_task(self.task))
        try:
            set_("wind", make_wind(self.wind))
        except TypeError as e:
            raise ValueError(f"wind: {e}") from None
        set_("randomize", make_randomization(self.randomize))
        if self.action_mode not in K.ACTION_MODES:
            raise ValueError(f"action_mode must be one of {list(K.ACTION_MODES)}, got {self.action_mode!r}")
        cr = _positive("control_rate", self.control_rate)
        pr = _positive("physics_rate", self.physics_rate)
        ratio = pr / cr
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ValueError(
                f"physics_rate ({pr} Hz) must be an integer multiple of control_rate ({cr} Hz)"
            )
        if self.episode_length is not None:
            _positive("episode_length", self.episode_length)
        set_("vehicle", make_vehicle(self.vehicle))
        tilt = _positive("max_tilt_deg", self.max_tilt_deg)
        if not 0 < tilt <= 180:
            raise ValueError(f"max_tilt_deg must be in (0, 180], got {tilt}")
        _positive("max_position_error", self.max_position_error)
        if len(self.world_box) != 2:
            raise ValueError(f"world_box must be (half-width xy, height) in m, got {self.world_box!r}")
        for v in self.world_box:
            _positive("world_box", v)
        _positive("initial_noise", self.initial_noise, allow_zero=True)
        # Unmodelled plant properties (e.g. {"motor_tau": 0.05}): applied to the plant after
        # randomization; controllers still get the nominal vehicle.
        try:
            self.vehicle.replace(**dict(self.plant_overrides))
        except (ValueError, TypeError) as e:
            raise ValueError(f"plant_overrides: {e}") from None
        rs = _positive("residual_scale", self.residual_scale)
        if rs > 1:
            raise ValueError(f"residual_scale must be in (0, 1] (fraction of half the rotor range), got {rs}")

    @property
    def substeps(self) -> int:
        return int(round(self.physics_rate / self.control_rate))

    @property
    def dt(self) -> float:
        return 1.0 / self.control_rate

    @property
    def max_steps(self) -> int:
        length = self.task.duration if self.episode_length is None else self.episode_length
        return max(1, int(round(length * self.control_rate)))

    def cfg_vector(self) -> np.ndarray:
        cfg = np.zeros(K.CFG_SIZE)
        cfg[K.C_COS_MAX_TILT] = math.cos(math.radians(self.max_tilt_deg))
        cfg[K.C_MAX_POS_ERR] = self.max_position_error
        cfg[K.C_BOX_XY] = self.world_box[0]
        cfg[K.C_BOX_Z] = self.world_box[1]
        cfg[K.C_AIRBORNE_H] = 0.05
        cfg[K.C_RESID_SCALE] = self.residual_scale
        return cfg


def load_controller(spec, vehicle, dt, num_envs):
    """Build the residual mode's reference controller from ``"module:Class"`` or a factory."""
    if isinstance(spec, str):
        mod, _, name = spec.partition(":")
        try:
            factory = getattr(importlib.import_module(mod), name)
        except (ImportError, AttributeError) as e:
            raise ValueError(f"reference_controller {spec!r} could not be loaded ({e})") from None
    else:
        factory = spec
    return factory(vehicle=vehicle, dt=dt, num_envs=num_envs)


def compute_masked(controller, measured, reference, mask):
    """``controller.compute`` for the envs where ``mask`` is True only.

    Every per-env array attribute of the controller (leading axis N: internal states,
    diagnostics, outputs) keeps its old rows where ``mask`` is False, so envs that start
    a new episode mid-batch get their first command without advancing the others'
    controllers twice. A controller may provide its own ``compute_masked`` instead.
    """
    own = getattr(controller, "compute_masked", None)
    if own is not None:
        return own(measured, reference, mask)
    n = mask.shape[0]
    keep = ~mask
    saved = {k: v[keep].copy() for k, v in vars(controller).items()
             if isinstance(v, np.ndarray) and v.shape[:1] == (n,)}
    out = controller.compute(measured, reference)
    for k, v in saved.items():
        getattr(controller, k)[keep] = v
    return out


class QuadBatch:
    """Arrays of N quadrotor episodes and the two operations on them: reset and step."""

    def __init__(self, config: EnvConfig, num_envs: int):
        self.config = config
        self.n = n = int(num_envs)
        self.mode = K.ACTION_MODES.index(config.action_mode)
        self.nominal_vehicle = config.vehicle
        self.nominal = np.repeat(config.vehicle.to_array()[None], n, axis=0)
        self.params = self.nominal.copy()
        self.state = np.zeros((n, dynamics.STATE_SIZE))
        self.wp = np.zeros((n, WIND_PARAM_SIZE))
        self.ws = np.zeros((n, WIND_STATE_SIZE))
        self.keys = np.zeros(n, dtype=np.uint64)
        self.tp = np.zeros((n, TASK_PARAM_SIZE))
        self.t = np.zeros(n)
        self.steps = np.zeros(n, dtype=np.int64)
        self.airborne = np.zeros(n, dtype=np.bool_)
        self.prev_action = np.zeros((n, 4))
        self.obs_size = K.RESIDUAL_OBS_SIZE if self.mode == K.MODE_RESIDUAL else K.OBS_SIZE
        self.obs = np.zeros((n, self.obs_size), dtype=np.float32)
        self.reward = np.zeros(n)
        self.terminated = np.zeros(n, dtype=np.bool_)
        self.info = np.zeros((n, K.INFO_SIZE))
        self.cfg = config.cfg_vector()
        self.base_cmd = np.zeros((n, 4))
        self._base_action = np.zeros((n, 4))
        self.max_steps = config.max_steps
        self.dt = config.dt
        self.dt_phys = 1.0 / config.physics_rate
        self.substeps = config.substeps
        self.hover_action = self._hover_action()
        # A randomization without random ranges draws nothing, so every episode's plant
        # (immutable) is the same: built at the first reset, then reused (~18 us a reset).
        self._fixed_plant = None
        self.controller = None
        if self.mode == K.MODE_RESIDUAL:
            self.controller = load_controller(config.reference_controller, config.vehicle, self.dt, n)

    def _hover_action(self) -> np.ndarray:
        v = self.nominal_vehicle
        if self.mode == K.MODE_ROTORS:
            return np.array([2.0 * (w - v.omega_min) / (v.omega_max - v.omega_min) - 1.0 for w in v.hover_omegas])
        if self.mode == K.MODE_WRENCH:
            return np.array([2.0 * v.mass * v.g / v.max_thrust - 1.0, 0.0, 0.0, 0.0])
        return np.zeros(4)

    # -- reset -----------------------------------------------------------------------
    def reset_env(self, i: int, rng: np.random.Generator, initial_state=None) -> None:
        """Draw a new episode for env ``i`` from ``rng`` (fixed draw order).

        ``initial_state`` is validated before anything is drawn or written, so a rejected
        reset leaves the running episode and the RNG untouched.
        """
        cfg = self.config
        overrides = self.validate_initial_state(initial_state, cfg.vehicle.omega_max)
        if self._fixed_plant is not None:
            plant, plant_array = self._fixed_plant
        else:
            plant = cfg.randomize.sample(cfg.vehicle, rng)
            if cfg.plant_overrides:
                plant = plant.replace(**cfg.plant_overrides)
            plant_array = plant.to_array()
            if not cfg.randomize.is_random:
                self._fixed_plant = (plant, plant_array)
        tp = cfg.task.sample_params(rng)
        wp = cfg.wind.sample_params(rng)
        key = np.uint64(rng.integers(0, 2**63 - 1, dtype=np.int64))
        ref = np.empty(12)
        reference(tp, 0.0, ref)
        noise = cfg.initial_noise
        pos = ref[0:3].copy()
        vel = ref[3:6].copy()  # already flying the reference (the helix starts at 3.7 m/s)
        euler = np.array([0.0, 0.0, ref[9]])
        rates = np.zeros(3)
        if noise > 0:
            pos += rng.uniform(-noise, noise, 3)
            vel += rng.uniform(-0.5 * noise, 0.5 * noise, 3)
            euler += rng.uniform(-0.2 * noise, 0.2 * noise, 3)
            rates += rng.uniform(-0.5 * noise, 0.5 * noise, 3)
            pos[2] = max(pos[2], 0.5)
        x = dynamics.make_state(
            overrides.get("position", pos), overrides.get("velocity", vel), overrides.get("euler", euler),
            overrides.get("rates", rates), overrides.get("rotors", plant.hover_omegas),
        )
        K.start_episode(i, x, plant_array, tp, wp, key, self.dt, self.state, self.params, self.tp, self.wp, self.ws,
                        self.keys, self.t, self.steps, self.airborne, self.prev_action, self.hover_action,
                        self.nominal, self.cfg, self.obs, self.info, self.terminated, self.reward)

    # Physical ranges of an initial state (beyond them the 500 Hz RK4 is no longer
    # accurate; 250 rad/s is also the observation's +-50 saturation of the gyro).
    MAX_INITIAL_SPEED = 100.0  # m/s
    MAX_INITIAL_RATE = 250.0  # rad/s

    @classmethod
    def validate_initial_state(cls, init, omega_max) -> dict:
        """Check ``options["initial_state"]``; returns the overrides as arrays."""
        if init is None:
            return {}
        allowed = {"position": 3, "velocity": 3, "euler": 3, "rates": 3, "rotors": 4}
        if not isinstance(init, dict):
            raise ValueError(f"options['initial_state'] must be a dict with keys {list(allowed)}, got {type(init).__name__}")
        unknown = set(init) - set(allowed)
        if unknown:
            raise ValueError(f"options['initial_state']: unknown keys {sorted(unknown)}; allowed: {list(allowed)}")
        vals = {}
        for key, size in allowed.items():
            if key in init:
                try:
                    v = np.asarray(init[key], dtype=np.float64)
                except (TypeError, ValueError):
                    v = np.full(size + 1, np.nan)
                if v.shape != (size,) or not np.all(np.isfinite(v)):
                    raise ValueError(f"options['initial_state'][{key!r}] must be {size} finite numbers, got {init[key]!r}")
                vals[key] = v
        if "position" in vals and vals["position"][2] < 0:
            raise ValueError(f"options['initial_state']['position'] z must be >= 0 (ground at z=0), got {vals['position'][2]}")
        if "velocity" in vals and np.linalg.norm(vals["velocity"]) > cls.MAX_INITIAL_SPEED:
            raise ValueError(f"options['initial_state']['velocity'] must have norm <= {cls.MAX_INITIAL_SPEED} m/s, "
                             f"got {vals['velocity'].tolist()}")
        if "rates" in vals and np.max(np.abs(vals["rates"])) > cls.MAX_INITIAL_RATE:
            raise ValueError(f"options['initial_state']['rates'] must be within +-{cls.MAX_INITIAL_RATE} rad/s, "
                             f"got {vals['rates'].tolist()}")
        if "euler" in vals:
            phi, theta, psi = vals["euler"]
            if abs(theta) > math.pi / 2 or abs(phi) > math.pi or abs(psi) > math.pi:
                raise ValueError(
                    "options['initial_state']['euler'] must have |phi|, |psi| <= pi and |theta| <= pi/2 (rad), "
                    f"got {vals['euler'].tolist()}"
                )
        if "rotors" in vals and (np.any(vals["rotors"] < 0) or np.any(vals["rotors"] > omega_max)):
            raise ValueError(f"options['initial_state']['rotors'] must be in [0, {omega_max}] rad/s, got {vals['rotors'].tolist()}")
        return vals

    def refresh_reference_command(self, reset_mask=None, only=None) -> None:
        """Residual mode: the reference controller's command for the current states.

        ``reset_mask`` re-initialises those envs' controller states first; ``only``
        computes just those envs (the others' controller states are left as they are),
        which is how a same-step autoreset gives a fresh episode its first command
        without advancing the other envs' controllers twice.
        """
        if self.controller is None:
            return
        if reset_mask is not None:
            self.controller.reset(reset_mask)
        measured = np.ascontiguousarray(self.info[:, K.I_MEASURED])
        ref = np.ascontiguousarray(self.info[:, K.I_REF])
        if only is None:
            self.base_cmd[:] = self.controller.compute(measured, ref)
        else:
            cmd = compute_masked(self.controller, measured, ref, only)
            self.base_cmd[only] = cmd[only]
        K.omega_to_rotor_action(self.base_cmd, self.nominal, self._base_action)
        self.obs[:, K.OBS_SIZE:] = self._base_action

    # -- step ------------------------------------------------------------------------
    def step(self, actions: np.ndarray) -> int:
        """One control period for every env; returns -1 or the index of a non-finite action."""
        bad = K.step_kernel(
            self.state, self.params, self.nominal, actions, self.mode, self.base_cmd, self.wp, self.ws,
            self.keys, self.tp, self.t, self.steps, self.dt, self.dt_phys, self.substeps, self.airborne,
            self.prev_action, self.cfg, self.obs, self.reward, self.terminated, self.info,
        )
        return bad

    # -- reporting -------------------------------------------------------------------
    def info_dict(self, i: int) -> dict:
        """What an outside tool or a model-based controller needs, SI units, copies."""
        row = self.info[i].copy()
        return {
            "position": row[0:3],
            "velocity": row[3:6],
            "euler": row[6:9],
            "body_rates": row[9:12],
            "rotor_speeds": row[12:16],
            "reference": {"position": row[16:19], "velocity": row[19:22], "acceleration": row[22:25],
                          "yaw": row[25], "yaw_rate": row[26], "yaw_acc": row[27]},
            "wind": row[28:31],
            "time": row[31],
            "termination": K.REASONS[int(row[32])],
            "tilt": row[33],
            "measured": row[0:12],
            "reference_vector": row[16:28],
        }

    def params_dict(self, i: int) -> dict:
        return {"true": Vehicle.from_array(self.params[i]).as_dict(), "nominal": self.nominal_vehicle.as_dict()}


assert NUM_PARAMS == 46
