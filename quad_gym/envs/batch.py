"""``QuadBatch``: the structure-of-arrays world that both envs step (its settings: :mod:`.config`).

The single env is a ``QuadBatch`` of one; the vector env a ``QuadBatch`` of N. All
per-episode draws (plant parameters, task, wind, noise key, initial offsets) come from
the env's own ``numpy.random.Generator`` at reset, in a fixed order, so that env ``i`` of
a batch seeded ``s + i`` replays a single env seeded ``s + i`` bit for bit.
"""

from __future__ import annotations

import math

import numpy as np

from .. import _parallel_compile
from ..battery import BATTERY_STATE_SIZE, start_batteries
from ..estimator import Estimator
from .delay_prediction import delay_seconds, predict_observation
from .env_threads import EnvThreads
from ..sensors import IMU_SAMPLE_SIZE, SENSOR_STATE_SIZE
from ..vehicle import NUM_FIELDS, NUM_PARAMS, Vehicle
from . import kernel
from . import layout as L
from .config import SEED_LIMIT, DEFAULT_REFERENCE_CONTROLLER, EnvConfig, UnknownArgumentError, _may_need_options
from .info import info_views
from .reference_controller import compute_masked, compute_peek, load_controller

# EnvConfig and its names live in .config; they stay importable from here, where the envs have always taken them.
__all__ = ["EnvConfig", "QuadBatch", "DEFAULT_REFERENCE_CONTROLLER", "UnknownArgumentError", "ResetError", "SEED_LIMIT"]


class ResetError(RuntimeError):
    """Drawing env ``index``'s new episode failed (``__cause__``: the original error)."""

    def __init__(self, index: int, error: Exception):
        super().__init__(f"reset of env {index} failed ({type(error).__name__}: {error})")
        self.index = index


class QuadBatch:
    """Arrays of N quadrotor episodes and the two operations on them: reset and step.

    The arrays live in three records (:class:`~quad_gym.envs.kernel.Episodes`,
    :class:`~quad_gym.envs.kernel.Outputs`, :class:`~quad_gym.envs.kernel.Settings`,
    whose field comments give shapes and layouts) that the kernels take; each array is
    also an attribute of the same name (``batch.state``, ``batch.task_params``,
    ``batch.limits``, ...). They are allocated once: write into them, never rebind.
    """

    def __init__(self, config: EnvConfig, num_envs: int, threads: int = 1):
        self.config = config
        self.n = n = int(num_envs)
        self.mode = kernel.ACTION_MODES.index(config.action_mode)
        self.nominal_vehicle = config.vehicle
        nominal = np.repeat(config.vehicle.to_array()[None], n, axis=0)
        dt_phys = 1.0 / config.physics_rate
        imu_every = config.imu_every  # an IMU at its own rate samples inside the substep-resolved (delayed) physics
        delayed = config.latency.enabled or imu_every > 0
        ring = config.latency.max_steps(dt_phys, config.substeps) if config.latency.enabled else 1
        self.episodes = kernel.Episodes(
            state=np.zeros((n, L.STATE_SIZE)),
            params=nominal.copy(),
            nominal=nominal,
            task_params=np.zeros((n, L.TASK_PARAM_SIZE)),
            wind_params=np.zeros((n, L.WIND_PARAM_SIZE)),
            wind_state=np.zeros((n, L.WIND_STATE_SIZE)),
            noise_keys=np.zeros(n, dtype=np.uint64),
            t=np.zeros(n),
            steps=np.zeros(n, dtype=np.int64),
            airborne=np.zeros(n, dtype=np.bool_),
            prev_action=np.zeros((n, 4)),
            filter_stage=np.zeros((n, 4)),
            base_cmd=np.zeros((n, 4)),
            sensor_bias=np.zeros((n, SENSOR_STATE_SIZE)),
            latency=np.zeros((n, L.LATENCY_SIZE), dtype=np.int64),
            command_ring=np.zeros((n, ring, 4)),
            sample_ring=np.zeros((n, ring, L.SAMPLE_SIZE)),
            battery=np.zeros((n, BATTERY_STATE_SIZE)),
            imu_samples=np.zeros((n, config.substeps // imu_every if imu_every else 0, IMU_SAMPLE_SIZE)),
        )
        #: Whether the plants have a battery (the nominal one has; quad_gym.battery).
        self.has_battery = config.vehicle.replace(**dict(config.plant_overrides)).battery_capacity > 0.0
        self.obs_size = config.observation_size
        self.accel_scale = config.residual_accel_scale
        self.outputs = kernel.Outputs(
            obs=np.zeros((n, self.obs_size), dtype=np.float32),
            reward=np.zeros(n),
            terminated=np.zeros(n, dtype=np.bool_),
            info=np.zeros((n, L.INFO_SIZE)),
        )
        self.settings = kernel.Settings(
            mode=self.mode, dt=config.dt, dt_phys=1.0 / config.physics_rate, substeps=config.substeps,
            limits=config.config_vector(), sensor=config.sensors.to_array(),
            sensing=bool(config.sensors.enabled or delayed), delayed=bool(delayed), options=_may_need_options(config),
            imu_every=imu_every,
        )
        #: The key of this batch's step kernel in ``kernel.STEP_KERNELS`` (fixed for its lifetime).
        self.kernel_case = kernel.kernel_case(self.settings)
        # What the kernels are called with (see kernel.py: plain tuples type faster).
        self._args = (tuple(self.episodes), tuple(self.outputs), tuple(self.settings))
        # Each array is also a plain attribute (batch.state, batch.task_params, batch.obs,
        # ...; plain rather than properties: the envs read several of them every step).
        for record in (self.episodes, self.outputs):
            for name, array in record._asdict().items():
                setattr(self, name, array)
        self.limits = self.settings.limits
        self._first_reset = True  # (an empty cache: the step kernel compiles beside the first reset's, quad_gym._parallel_compile)
        # The onboard estimator (estimator="ekf"): its own arrays and compiled functions, run after the step kernel.
        self.estimator = None
        if config.estimator != "none":
            self.estimator = Estimator(self, config.imu, config.sensors, ring + 1 if delayed else 2,
                                       config.rate_process_noise, config.estimator_output_tau)
        # threads > 1 (quad_gym.envs.env_threads): the step kernel and the estimator over env ranges side by side
        self._threads = EnvThreads(n, threads, self._args, shared=(2,))
        if self.estimator is not None:
            self.estimator.use_threads(threads)
        # obs_predict_delay (quad_gym.envs.delay_prediction): each env's latency in s, set at its reset.
        self.obs_delay = np.zeros(n) if config.predicts_delay else None
        self._base_action = np.zeros((n, 4))
        self.max_steps = config.max_steps
        self.dt = config.dt
        self.dt_phys = self.settings.dt_phys
        self.substeps = config.substeps
        self.hover_action = self._hover_action()
        self._allocate_draws()
        self.controller = None
        self.guard = config.residual_guard
        self.guard_hold = np.zeros(n, dtype=np.int64)  # steps the guard still holds the residual at zero
        if self.mode in (kernel.MODE_RESIDUAL, kernel.MODE_RESIDUAL_ACCEL):
            self.controller = load_controller(config.reference_controller, config.vehicle, self.dt, n)

    def applied_actions(self, clipped: np.ndarray) -> np.ndarray:
        """The actions the next step applies for the clipped actions ``clipped`` (N, 4), the
        step kernel's arithmetic bit for bit: the low-pass ``alpha * prev_action + (1 - alpha)
        * clipped`` when ``action_time_constant > 0`` (with ``action_filter_order=2`` its input
        is first ``alpha * filter_stage + (1 - alpha) * clipped``), then the rate limit (a change
        from ``prev_action`` of at most ``action_rate_limit * dt``), and zero for the envs the
        residual guard holds (:meth:`guarded`). After the step they are ``prev_action`` and the
        observation's previous-action entries: what the reward's smoothness term, the penalty
        wrappers and the bench's command record all read."""
        smoothed = self._smoothed(clipped)
        if self.guard is not None:
            held = self.guarded(smoothed)
            if held.any():
                smoothed = np.where(held[:, None], 0.0, smoothed)
        return smoothed

    def _smoothed(self, clipped: np.ndarray) -> np.ndarray:
        """``clipped`` through the low-pass and the rate limit (:meth:`applied_actions`)."""
        alpha = self.limits[L.CFG_ACTION_ALPHA]
        v = clipped
        if alpha > 0.0:
            if self.config.action_filter_order == 2:
                v = alpha * self.filter_stage + (1.0 - alpha) * v
            v = alpha * self.prev_action + (1.0 - alpha) * v
        max_step = self.limits[L.CFG_ACTION_MAX_STEP]
        if max_step > 0.0:
            prev = self.prev_action
            d = v - prev
            v = np.where(d > max_step, prev + max_step, np.where(d < -max_step, prev - max_step, v))
        return v

    def guarded(self, smoothed: np.ndarray) -> np.ndarray:
        """(N,) bool: the envs whose residual the guard holds at zero at the next step, for the
        residuals ``smoothed`` (:meth:`_smoothed`) the step would otherwise apply: those still in
        their hold time and those outside the envelope now (:mod:`quad_gym.envs.residual_guard`)."""
        return (self.guard_hold > 0) | self.guard.violated(self.info[:, L.INFO_MEASURED], smoothed)

    def _apply_guard(self, actions: np.ndarray, smoothed: np.ndarray) -> np.ndarray:
        """Before a step: engage the guard where the envelope is left (count the trigger, restart
        the hold), and for every env it holds zero the residual at once: the action and the
        low-pass and rate-limit states (``prev_action``, ``filter_stage``). Returns the actions
        to step (a copy where any env is held); ``smoothed`` (their :meth:`_smoothed` residuals) is zeroed
        in place for the held envs, so that it is what the step applies."""
        violated = self.guard.violated(self.info[:, L.INFO_MEASURED], smoothed)
        info = self.info
        info[:, L.INFO_GUARD_TRIGGERS] += violated & (self.guard_hold == 0)
        self.guard_hold[violated] = self.config.guard_hold_steps
        held = self.guard_hold > 0
        info[:, L.INFO_GUARD_ACTIVE] = held
        if not held.any():
            return actions
        self.guard_hold[held] -= 1
        self.prev_action[held] = 0.0
        self.filter_stage[held] = 0.0
        actions = actions.copy()
        actions[held] = 0.0
        smoothed[held] = 0.0  # = the low-pass and rate limit of a zero action from zeroed states
        return actions

    def _hover_action(self) -> np.ndarray:
        v = self.nominal_vehicle
        if self.mode == kernel.MODE_ROTORS:
            return np.array([2.0 * (w - v.omega_min) / (v.omega_max - v.omega_min) - 1.0 for w in v.hover_omegas])
        if self.mode in (kernel.MODE_WRENCH, kernel.MODE_RATES):
            return np.array([2.0 * v.mass * v.g / v.max_thrust - 1.0, 0.0, 0.0, 0.0])
        return np.zeros(4)

    # -- reset -----------------------------------------------------------------------
    #: Envs drawn per start_episodes call (bounds the draw buffers whatever N is).
    RESET_CHUNK = 256

    def reset_env(self, i: int, rng: np.random.Generator, initial_state=None) -> None:
        """Draw a new episode for env ``i`` from ``rng``: :meth:`reset_envs` of one."""
        self.reset_envs((i,), (rng,), initial_state)

    def reset_envs(self, indices, rngs, initial_state=None) -> None:
        """Draw new episodes for envs ``indices``, env ``indices[j]`` from ``rngs[j]`` (fixed
        draw order per env: plant, task, wind, noise key, initial offsets, latency), then
        start them all in one compiled call.

        ``initial_state`` (the same for every env) is validated before anything is drawn or
        written, so a rejected reset leaves the running episodes and the generators
        untouched. A draw that fails raises :class:`ResetError` naming the env; envs of the
        failing call may then be half-started (the vector env then demands a reset()).
        """
        overrides = self.validate_initial_state(initial_state, self.config.vehicle.omega_max)
        start = self._initial_state_record(overrides) if overrides else self._no_overrides
        d = self._draws
        for c0 in range(0, len(indices), self.RESET_CHUNK):
            chunk = np.asarray(indices[c0:c0 + self.RESET_CHUNK], dtype=np.int64)
            for j, i in enumerate(chunk):
                try:
                    self._draw(j, rngs[c0 + j])
                except Exception as e:
                    raise ResetError(int(i), e) from e
            m = len(chunk)
            args = (chunk, tuple(a[:m] for a in d), start, *self._args, self.hover_action)
            ahead = self._compile_ahead(args) if self._first_reset else ()
            self._first_reset = False
            kernel.start_episodes(*args)
            if self.has_battery:
                start_batteries(self.params, self.state, self.battery, self.info, chunk, self.dt)
            if self.guard is not None:  # a new episode starts unguarded, its trigger count at zero
                self.guard_hold[chunk] = 0
                self.info[chunk, L.INFO_GUARD_ACTIVE] = 0.0
                self.info[chunk, L.INFO_GUARD_TRIGGERS] = 0.0
            if self.estimator is not None:
                self.estimator.reset(chunk)
            if self.obs_delay is not None:
                self.obs_delay[chunk] = delay_seconds(self.latency[chunk], self.substeps, self.dt_phys)
                predict_observation(self.obs, self.obs_delay, chunk)
            _parallel_compile.compile_unclaimed(ahead)

    def _compile_ahead(self, reset_args) -> tuple:
        """On an empty cache: a helper process compiles the kernels this batch calls after its
        first reset kernel while this process compiles that one
        (:func:`quad_gym._parallel_compile.compile_ahead`)."""
        sensing = bool(self.kernel_case[1])
        est = self.estimator
        kernels = [("quad_gym.envs.kernel", "START_EPISODES", sensing, reset_args)]
        if est is not None:
            kernels.append(("quad_gym.estimator", "estimator_reset", None, (reset_args[0], *est._args)))
        kernels.append(("quad_gym.envs.kernel", "STEP_KERNELS", self.kernel_case, (*self._args, np.zeros((self.n, 4)))))
        if est is not None:
            kernels.append(("quad_gym.estimator", "ESTIMATOR_STEPS", est.case, est._args))
        return _parallel_compile.compile_ahead(kernels)

    def _draw(self, j: int, rng: np.random.Generator) -> None:
        """One env's episode into row ``j`` of the draw buffers (rows of a fixed plant or a
        fixed latency are filled once, at construction)."""
        cfg, d = self.config, self._draws
        if not self._fixed_plant:
            d.params[j], d.rotors[j] = self._plant(rng)
        cfg.task.sample_params(rng, out=d.task_params[j])
        cfg.wind.sample_params(rng, out=d.wind_params[j])
        d.noise_keys[j] = rng.integers(0, 2**63 - 1, dtype=np.int64)
        noise = cfg.initial_noise
        if noise > 0:
            off = d.offsets[j]
            off[L.MEAS_POS] = rng.uniform(-noise, noise, 3)  # the offsets have the measured layout
            off[L.MEAS_VEL] = rng.uniform(-0.5 * noise, 0.5 * noise, 3)
            off[L.MEAS_EULER] = rng.uniform(-0.2 * noise, 0.2 * noise, 3)
            off[L.MEAS_RATES] = rng.uniform(-0.5 * noise, 0.5 * noise, 3)
        # Drawn last, and only when random, so that other configs keep their draws.
        if cfg.latency.is_random:
            d.latency[j] = cfg.latency.sample(rng, self.dt_phys, self.substeps)

    def _plant(self, rng: np.random.Generator) -> tuple:
        """One episode's plant: its parameter row and hover rotor speeds."""
        cfg = self.config
        plant = cfg.randomize.sample(cfg.vehicle, rng)
        if cfg.plant_overrides:
            plant = plant.replace(**cfg.plant_overrides)
        return plant.to_array(), plant.hover_omegas

    def _allocate_draws(self) -> None:
        """The draw buffers of :meth:`reset_envs` (``RESET_CHUNK`` rows), with the rows that
        no draw changes filled once, and the initial-state record of a reset without
        overrides."""
        cfg = self.config
        k = min(self.n, self.RESET_CHUNK)
        d = self._draws = kernel.EpisodeDraws(
            params=np.zeros((k, NUM_PARAMS)), rotors=np.zeros((k, 4)), task_params=np.zeros((k, L.TASK_PARAM_SIZE)),
            wind_params=np.zeros((k, L.WIND_PARAM_SIZE)), noise_keys=np.zeros(k, dtype=np.uint64),
            offsets=np.zeros((k, 12)), latency=np.zeros((k, L.LATENCY_SIZE), dtype=np.int64),
        )
        # A randomization without random ranges draws nothing, so every episode's plant is
        # the same: its rows are written once.
        self._fixed_plant = not cfg.randomize.is_random
        if self._fixed_plant:
            d.params[:], d.rotors[:] = self._plant(np.random.default_rng(0))  # draws nothing
        if not cfg.latency.is_random:
            d.latency[:] = cfg.latency.sample(None, self.dt_phys, self.substeps)
        self._no_overrides = self._initial_state_record({})

    def _initial_state_record(self, overrides: dict) -> tuple:
        """The :class:`~quad_gym.envs.kernel.InitialState` of a reset (as a plain tuple)."""
        on = np.zeros(5, dtype=np.bool_)
        values = np.zeros(16)
        for k, (key, at) in enumerate((("position", 0), ("velocity", 3), ("euler", 6), ("rates", 9), ("rotors", 12))):
            if key in overrides:
                on[k] = True
                v = overrides[key]
                values[at:at + len(v)] = v
        return (bool(self.config.initial_noise > 0), on, values)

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
        if self.mode == kernel.MODE_RESIDUAL_ACCEL:  # its command needs the action: computed in step()
            return
        measured = np.ascontiguousarray(self.info[:, L.INFO_MEASURED])
        ref = np.ascontiguousarray(self.info[:, L.INFO_REF])
        if only is None:
            self.base_cmd[:] = self.controller.compute(measured, ref)
        else:
            cmd = compute_masked(self.controller, measured, ref, only)
            self.base_cmd[only] = cmd[only]
        kernel.omega_to_rotor_action(self.base_cmd, self.nominal, self._base_action)
        self.obs[:, L.OBS_REFERENCE_COMMAND] = self._base_action

    # -- step ------------------------------------------------------------------------
    def step(self, actions: np.ndarray) -> int:
        """One control period for every env; returns -1 or the index of a non-finite action
        (then no env was stepped)."""
        episodes, outputs, settings = self._args
        if self.mode == kernel.MODE_RESIDUAL_ACCEL or self.guard is not None:
            finite = np.isfinite(actions).all(axis=1)
            if not finite.all():
                return int(np.flatnonzero(~finite)[0])
            smoothed = self._smoothed(np.clip(actions, -1.0, 1.0))
            if self.guard is not None:
                actions = self._apply_guard(actions, smoothed)
            if self.mode == kernel.MODE_RESIDUAL_ACCEL:
                self.base_cmd[:] = self.accel_residual_command(smoothed)
        step = kernel.STEP_KERNELS[self.kernel_case]
        if not self._threads.parallel:
            bad = step(episodes, outputs, settings, actions)
        else:  # the kernel's own check, before any range steps: a non-finite action changes nothing
            finite = np.isfinite(actions).all(axis=1)
            bad = -1 if finite.all() else int(np.flatnonzero(~finite)[0])
            if bad < 0:
                self._threads.run(step, (actions,))
        if bad < 0 and self.estimator is not None:
            self.estimator.update()
        if bad < 0 and self.obs_delay is not None:
            predict_observation(self.obs, self.obs_delay)
        return bad

    def shaped_reference(self, applied: np.ndarray) -> np.ndarray:
        """``residual_accel`` mode: the reference the controller tracks at this step for the
        applied actions ``applied`` (N, 4): the task's reference with ``residual_accel_scale *
        applied[:, :3]`` m/s^2 added to its acceleration and ``residual_accel_scale *
        applied[:, 3]`` rad/s^2 to its yaw acceleration (the feed-forward terms every
        controller takes; position, velocity and yaw are the task's)."""
        ref = self.info[:, L.INFO_REF].copy()
        ref[:, L.REF_ACC] += self.accel_scale * applied[:, L.ACCEL_ACT_ACC]
        ref[:, L.REF_YAW_ACC] += self.accel_scale * applied[:, L.ACCEL_ACT_YAW_ACC]
        return ref

    def accel_residual_command(self, applied: np.ndarray, peek: bool = False) -> np.ndarray:
        """``residual_accel`` mode: the reference controller's rotor command (N, 4), rad/s, for
        the applied actions ``applied`` (:meth:`applied_actions`) at the current measured
        states: what the next step flies. ``peek=True`` leaves the controller's states as they
        were (the bench records the command before it steps)."""
        measured = np.ascontiguousarray(self.info[:, L.INFO_MEASURED])
        ref = self.shaped_reference(applied)
        if peek:
            return compute_peek(self.controller, measured, ref)
        return self.controller.compute(measured, ref)

    # -- reporting -------------------------------------------------------------------
    def info_dict(self, i: int) -> dict:
        """Env ``i``'s info in the schema of :mod:`quad_gym.envs.info` (copies, SI units)."""
        return info_views(self.info[i].copy(), guard=self.guard is not None, battery=self.has_battery)

    def reset_info(self, i: int) -> dict:
        """:meth:`info_dict` plus the reset-only keys: ``params_true`` and ``params``."""
        info = self.info_dict(i)
        info["params_true"] = self.params[i, :NUM_FIELDS].copy()
        info["params"] = self.params_dict(i)
        return info

    def params_dict(self, i: int) -> dict:
        return {"true": Vehicle.from_array(self.params[i]).as_dict(), "nominal": self.nominal_vehicle.as_dict()}

