"""``EnvConfig``: the validated keyword arguments of ``QuadAGDI-v0`` and its vector twin.

Every argument is checked when the env is built, with a one-line error naming it; the env's
docstring (:mod:`quad_gym.envs.quad_env`) lists them. :class:`~quad_gym.envs.batch.QuadBatch`
allocates and steps what a config describes.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields

import numpy as np

from ..latency import LatencySpec, make_latency
from ..randomization import Randomization, make_randomization
from ..blocks import OPTIONAL_PHYSICS, needs_optional_physics
from ..estimator import make_estimator, make_output_tau
from ..rate_filter import make_rate_process_noise
from ..sensors import IMUSpec, SensorSpec, make_imu, make_sensors
from ..tasks import TaskSpec, make_task
from ..vehicle import COLUMN_GROUPS, X4_FLYER, Vehicle, make_vehicle
from ..wind import WindSpec, make_wind
from . import kernel
from . import layout as L
from .info import INFO_FORMATS
from .residual_guard import ResidualGuard, make_residual_guard

__all__ = ["EnvConfig", "DEFAULT_REFERENCE_CONTROLLER", "UnknownArgumentError"]


class UnknownArgumentError(ValueError, TypeError):
    """An unknown keyword argument to an env: a ``ValueError`` (the project's bad-input rule)
    and a ``TypeError`` (Python's own for unexpected keywords), worded like Python's, because
    wrappers probe optional kwargs that way: TorchRL's ``GymEnv`` passes ``frameskip`` and
    drops it only on a ``TypeError`` reading "unexpected keyword argument 'frameskip'"."""

#: A name registered in the ``quad_gym.controllers`` entry points (:mod:`quad_gym.plugins`).
DEFAULT_REFERENCE_CONTROLLER = "agdi"


def _positive(name, value, allow_zero=False, high=None, unit=""):
    """``float(value)`` (numpy scalars normalised, so the kernels see one type), or a
    ``ValueError`` naming ``name`` and its allowed range."""
    ok = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool) and math.isfinite(value)
    if not ok or value < 0 or (value == 0 and not allow_zero) or (high is not None and value > high):
        rng = ">= 0" if allow_zero else "> 0"
        if high is not None:
            rng = f"in [0, {high:g}]{unit}" if allow_zero else f"in (0, {high:g}]{unit}"
        raise ValueError(f"{name} must be a finite number {rng}, got {value!r}")
    return float(value)


def _tuples(v):
    """JSON lists back to tuples (the form spec objects hold)."""
    return tuple(_tuples(x) for x in v) if isinstance(v, list) else v


#: Seeds of every reset, single and vector env, are integers in [0, SEED_LIMIT) (Gymnasium's
#: generators take any size; the limit keeps every seed an int64 and rules out uint64 wrap-around).
SEED_LIMIT = 2**63

# Upper bounds (beyond them a step never ends or the numbers overflow).
MAX_CONTROL_RATE = 10_000.0  # Hz
MAX_PHYSICS_RATE = 100_000.0  # Hz (1e12 Hz would run 1e10 RK4 substeps per control step)
MIN_CONTROL_RATE = 1.0  # Hz
MAX_EPISODE_LENGTH = 1e7  # s (1e9 control steps at 100 Hz)


def _whole(x: float) -> bool:
    return x >= 1.0 - 1e-9 and abs(x - round(x)) < 1e-9


def _may_need_options(config) -> bool:
    """Whether a plant this config draws may have optional physics (``blocks.OPTIONAL_PHYSICS``) or a
    battery: its nominal plant has them, or its randomization draws one of those parameters. Only then
    do the envs compile and run the block physics that has them (a plant with them reaching the
    kernel compiled without them raises there)."""
    plant = config.vehicle.replace(**dict(config.plant_overrides))
    names = set(OPTIONAL_PHYSICS) | set(COLUMN_GROUPS)
    return needs_optional_physics(plant.to_array()) or any(name in names for name in config.randomize.ranges) \
        or plant.battery_capacity > 0.0  # the battery runs in the same kernel case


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
    residual_accel_scale: float = 2.0
    reference_controller: str | object = DEFAULT_REFERENCE_CONTROLLER
    task_options: dict = field(default_factory=dict)
    plant_overrides: dict = field(default_factory=dict)
    sensors: SensorSpec | str | dict | None = "none"
    latency: LatencySpec | float | dict | None = None
    info_format: str = "gymnasium"
    action_time_constant: float = 0.0
    action_filter_order: int = 1
    rate_gain: float | tuple = 20.0
    rate_limits: float | tuple = (6.0, 6.0, 3.0)
    action_rate_limit: float = 0.0
    residual_guard: ResidualGuard | dict | None = None
    estimator: str | None = "none"
    imu: IMUSpec | str | dict | None = None
    rate_process_noise: float | None = None
    estimator_output_tau: float | None = None
    obs_predict_delay: bool = False

    def __post_init__(self):
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731
        for name in ("task_options", "plant_overrides"):
            if not isinstance(getattr(self, name), Mapping):
                raise ValueError(f"{name} must be a dict, got {getattr(self, name)!r}")
        # Options apply to a TaskSpec too (make_task(spec, **options) returns a changed copy).
        # (JSON lists back to tuples, so a spec read from JSON gives an equal task.)
        set_("task", make_task(self.task, **{k: _tuples(v) for k, v in self.task_options.items()}))
        try:
            set_("wind", make_wind(self.wind))
        except TypeError as e:
            raise ValueError(f"wind: {e}") from None
        set_("randomize", make_randomization(self.randomize))
        if not isinstance(self.action_mode, str) or self.action_mode not in kernel.ACTION_MODES:
            raise ValueError(f"action_mode must be one of {list(kernel.ACTION_MODES)}, got {self.action_mode!r}")
        cr = _positive("control_rate", self.control_rate, high=MAX_CONTROL_RATE, unit=" Hz")
        if cr < MIN_CONTROL_RATE:
            raise ValueError(f"control_rate must be in [{MIN_CONTROL_RATE:g}, {MAX_CONTROL_RATE:g}] Hz, got {cr!r}")
        pr = _positive("physics_rate", self.physics_rate, high=MAX_PHYSICS_RATE, unit=" Hz")
        ratio = pr / cr
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ValueError(
                f"physics_rate ({pr} Hz) must be an integer multiple of control_rate ({cr} Hz)"
            )
        set_("control_rate", cr)
        set_("physics_rate", pr)
        if self.episode_length is not None:
            set_("episode_length", _positive("episode_length", self.episode_length, high=MAX_EPISODE_LENGTH, unit=" s"))
        elif not self.task.duration <= MAX_EPISODE_LENGTH:
            raise ValueError(f"the task's duration ({self.task.duration:g} s, from its options) must be <= "
                             f"{MAX_EPISODE_LENGTH:g} s (or set episode_length)")
        set_("vehicle", make_vehicle(self.vehicle))
        tilt = _positive("max_tilt_deg", self.max_tilt_deg)
        if not 0 < tilt <= 180:
            raise ValueError(f"max_tilt_deg must be in (0, 180], got {tilt}")
        set_("max_tilt_deg", tilt)
        set_("max_position_error", _positive("max_position_error", self.max_position_error))
        box = self.world_box
        if isinstance(box, (str, bytes)) or not hasattr(box, "__len__") or len(box) != 2:
            raise ValueError(f"world_box must be (half-width xy, height) in m, got {box!r}")
        set_("world_box", tuple(_positive("world_box", v) for v in box))
        set_("initial_noise", _positive("initial_noise", self.initial_noise, allow_zero=True,
                                        high=self.MAX_INITIAL_NOISE))
        # Unmodelled plant properties (e.g. {"motor_tau": 0.05}): applied to the plant after
        # randomization; controllers still get the nominal vehicle.
        try:
            self.vehicle.replace(**dict(self.plant_overrides))
        except (ValueError, TypeError) as e:
            raise ValueError(f"plant_overrides: {e}") from None
        sensors_given = self.sensors is not None and not (isinstance(self.sensors, str) and self.sensors == "none")
        set_("sensors", make_sensors(self.sensors))
        self._check_estimator(sensors_given)
        set_("latency", make_latency(self.latency))
        self.latency.warn_off_grid(1.0 / pr)
        # Every plant a reset can draw must be valid: checked now, not at a random reset.
        self.randomize.check_vehicle(self.vehicle)  # a relative range on a zero nominal
        self.randomize.check_extremes(self.vehicle, self.plant_overrides)
        rs = _positive("residual_scale", self.residual_scale)
        if rs > 1:
            raise ValueError(f"residual_scale must be in (0, 1] (fraction of half the rotor range), got {rs}")
        set_("residual_scale", rs)
        set_("residual_accel_scale", _positive("residual_accel_scale", self.residual_accel_scale,
                                               high=self.MAX_RESIDUAL_ACCEL, unit=" m/s^2"))
        set_("action_time_constant", _positive("action_time_constant", self.action_time_constant, allow_zero=True,
                                                high=self.MAX_ACTION_TIME_CONSTANT, unit=" s"))
        order = self.action_filter_order
        if isinstance(order, bool) or not isinstance(order, (int, np.integer)) or order not in (1, 2):
            raise ValueError(f"action_filter_order must be 1 or 2 (low-pass stages), got {order!r}")
        set_("action_filter_order", int(order))
        if order == 2 and self.action_time_constant == 0:
            raise ValueError("action_filter_order=2 needs action_time_constant > 0 s (the time constant of each stage)")
        set_("action_rate_limit", _positive("action_rate_limit", self.action_rate_limit, allow_zero=True,
                                             unit=" action units/s"))
        try:
            set_("residual_guard", make_residual_guard(self.residual_guard))
        except TypeError as e:
            raise ValueError(f"residual_guard: {e}") from None
        if self.residual_guard is not None and self.action_mode not in ("residual", "residual_accel"):
            raise ValueError("residual_guard hands control back to the reference controller: it needs action_mode "
                             f"'residual' or 'residual_accel', got {self.action_mode!r}")
        # The rate loop's gain is bounded by the control rate (see _rate_triple), so it is checked
        # against it in "rates" mode only; elsewhere the loop does not run, and a setting that is
        # not the default would be silently ignored: an error instead.
        rates_mode = self.action_mode == "rates"
        set_("rate_gain", self._rate_triple("rate_gain", self.rate_gain, high=cr if rates_mode else math.inf,
                                            unit=" 1/s"))
        set_("rate_limits", self._rate_triple("rate_limits", self.rate_limits, high=self.MAX_RATE_LIMIT, unit=" rad/s"))
        for name in ("rate_gain", "rate_limits"):
            default = self._rate_triple(name, type(self).__dataclass_fields__[name].default, high=math.inf)
            if not rates_mode and getattr(self, name) != default:
                raise ValueError(f"{name} sets the rate loop of action_mode='rates'; with action_mode="
                                 f"{self.action_mode!r} it would be ignored (got {getattr(self, name)!r})")
        if not isinstance(self.info_format, str) or self.info_format not in INFO_FORMATS:
            raise ValueError(f"info_format must be one of {list(INFO_FORMATS)}, got {self.info_format!r}")
        rc = self.reference_controller
        if not (isinstance(rc, str) and rc) and not callable(rc):
            raise ValueError(
                "reference_controller must be a registered controller name, 'module:Class' or a "
                f"factory(vehicle=, dt=, num_envs=), got {rc!r}"
            )
        if not isinstance(self.obs_predict_delay, (bool, np.bool_)):
            raise ValueError(f"obs_predict_delay must be True or False, got {self.obs_predict_delay!r}")
        set_("obs_predict_delay", bool(self.obs_predict_delay))

    @property
    def predicts_delay(self) -> bool:
        """Whether the policy observation is predicted over the latency (``obs_predict_delay``,
        :mod:`quad_gym.envs.delay_prediction`): asked for, with latency and no estimator (the EKF's
        estimate is already at the current time); elsewhere the option is a no-op."""
        return self.obs_predict_delay and self.latency.enabled and self.estimator == "none"

    def _check_estimator(self, sensors_given: bool) -> None:
        """``estimator`` / ``imu`` / ``rate_process_noise`` / ``estimator_output_tau`` (quad_gym.estimator):
        the EKF needs measurements to fuse, and an IMU, a rate filter and an output filter are only read by it."""
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731
        set_("estimator", make_estimator(self.estimator))
        if self.estimator == "none":
            parts = {"imu": "IMU", "rate_process_noise": "rate filter", "estimator_output_tau": "output filter"}
            for name, part in parts.items():
                if getattr(self, name) is not None:
                    raise ValueError(f"{name} sets the {part} of estimator='ekf'; "
                                     f"with estimator='none' it would be ignored (got {getattr(self, name)!r})")
            return
        set_("rate_process_noise", make_rate_process_noise(self.rate_process_noise))
        set_("estimator_output_tau", make_output_tau(self.estimator_output_tau))
        if not sensors_given:
            raise ValueError(f"estimator={self.estimator!r} needs sensors to fuse (sensors='mocap', 'onboard', a "
                             "SensorSpec or a dict of its fields), got sensors='none'")
        set_("imu", make_imu(self.imu))
        rate = self.imu.rate
        if rate > 0 and not (_whole(rate / self.control_rate) and _whole(self.physics_rate / rate)):
            raise ValueError(f"imu rate ({rate:g} Hz) must be a multiple of control_rate ({self.control_rate:g} Hz) "
                             f"that divides physics_rate ({self.physics_rate:g} Hz): it samples at the physics substeps")

    @property
    def imu_every(self) -> int:
        """Physics substeps per IMU sample (``imu.rate``; 0: the IMU's per-period outputs)."""
        return int(round(self.physics_rate / self.imu.rate)) if self.estimator != "none" and self.imu.rate > 0 else 0

    # initial_noise s offsets the attitude by up to +-0.2 s rad: s <= 2.5 pi keeps it within
    # the |theta| <= pi/2 enforced on an explicit initial state (and velocity, rates within theirs).
    MAX_INITIAL_NOISE = 2.5 * math.pi
    # A low-pass slower than 1 s would leave a 100 Hz policy almost no authority.
    MAX_ACTION_TIME_CONSTANT = 1.0
    # An acceleration correction of 2 g is no longer a correction of the reference controller.
    MAX_RESIDUAL_ACCEL = 20.0
    # "rates" mode: a body-rate command past 50 rad/s is beyond any quadrotor's rate loop (and
    # near the observation's 250 rad/s range).
    MAX_RATE_LIMIT = 50.0

    @staticmethod
    def _rate_triple(name, value, high, unit=""):
        """``rate_gain`` / ``rate_limits``: one positive number (every axis) or three (roll,
        pitch, yaw), each in (0, high]. The gain's bound is the control rate: its product with
        the control period is at most 1 (1 is a deadbeat loop; beyond it the discrete loop
        overshoots, and past 2 it diverges)."""
        vals = [value] * 3 if isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool) \
            else value
        rng = f"> 0{unit}" if high == math.inf else f"(0, {high:g}]{unit}"
        if isinstance(vals, (str, bytes)) or not hasattr(vals, "__len__") or len(vals) != 3:
            raise ValueError(f"{name} must be a number or 3 numbers (roll, pitch, yaw), each in {rng}, got {value!r}")
        out = []
        for v in vals:
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) or not math.isfinite(v) \
                    or not 0 < v <= high:
                raise ValueError(f"{name} must be a number or 3 numbers (roll, pitch, yaw), each in {rng}, got {value!r}")
            out.append(float(v))
        return tuple(out)

    @property
    def action_alpha(self) -> float:
        """The action low-pass's weight on the previous applied action per control step,
        ``exp(-dt / action_time_constant)`` (0 when off)."""
        tau = self.action_time_constant
        return math.exp(-self.dt / tau) if tau > 0 else 0.0

    @property
    def guard_hold_steps(self) -> int:
        """``residual_guard``'s hold time in control steps (at least the triggering one)."""
        return max(1, math.ceil(self.residual_guard.hold_s * self.control_rate - 1e-9)) if self.residual_guard else 0

    @classmethod
    def from_kwargs(cls, **kwargs) -> "EnvConfig":
        """``EnvConfig(**kwargs)``, with an unknown keyword an :class:`UnknownArgumentError` naming it."""
        allowed = [f.name for f in fields(cls)]
        unknown = sorted(set(kwargs) - set(allowed))
        if unknown:
            named = ", ".join(f"unexpected keyword argument {name!r}" for name in unknown)
            raise UnknownArgumentError(f"QuadAGDI-v0 got an {named}; allowed: {allowed}")
        return cls(**kwargs)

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

    def config_vector(self) -> np.ndarray:
        """The kernels' termination limits and scales (layout ``CFG_*``)."""
        cfg = np.zeros(L.CFG_SIZE)
        cfg[L.CFG_COS_MAX_TILT] = math.cos(math.radians(self.max_tilt_deg))
        cfg[L.CFG_MAX_POS_ERR] = self.max_position_error
        cfg[L.CFG_BOX_XY] = self.world_box[0]
        cfg[L.CFG_BOX_Z] = self.world_box[1]
        cfg[L.CFG_AIRBORNE_HEIGHT] = 0.05
        cfg[L.CFG_RESIDUAL_SCALE] = self.residual_scale
        cfg[L.CFG_ACTION_ALPHA] = self.action_alpha
        cfg[L.CFG_ACTION_ORDER] = self.action_filter_order
        cfg[L.CFG_FILTER_STAGE_INDEX] = self.base_observation_size
        cfg[L.CFG_RATE_GAIN] = self.rate_gain
        cfg[L.CFG_RATE_LIMIT] = self.rate_limits
        cfg[L.CFG_ACTION_MAX_STEP] = self.action_rate_limit * self.dt
        return cfg

    @property
    def base_observation_size(self) -> int:
        """The observation size before the filter-stage entries: 34 in ``residual`` mode (the
        reference controller's command), else 30."""
        return L.RESIDUAL_OBS_SIZE if self.action_mode == "residual" else L.OBS_SIZE

    @property
    def observation_size(self) -> int:
        return self.base_observation_size + (L.FILTER_STAGE_OBS_SIZE if self.action_filter_order == 2 else 0)
