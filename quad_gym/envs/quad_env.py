"""``QuadAGDI-v0``: the X-4 Flyer quadrotor tracking a reference under wind and model error."""

from __future__ import annotations


import numpy as np
import gymnasium as gym
from gymnasium import spaces

from . import layout as L
from .batch import SEED_LIMIT, EnvConfig, QuadBatch
from .info import info_views
from .spec_json import JsonSpec
from ..vehicle import NUM_FIELDS

__all__ = ["QuadAGDIEnv"]


def _compiled_step(batch: QuadBatch, actions: np.ndarray):
    """The compiled step kernel for this env's argument types, to call without numba's dispatcher
    (which resolves the types of the kernel's 30 array arguments at every call: ~1 us of a
    single env's ~8 us step), or False where ``QuadBatch.step`` does more than call the kernel
    (``residual_accel`` mode, the residual guard, the delay prediction) or no compiled version
    matches. Valid for the env's lifetime: its arrays keep their types. Found after the batch's
    first step, which loads or compiles it."""
    from . import kernel

    if batch.mode == kernel.MODE_RESIDUAL_ACCEL or batch.guard is not None or batch.obs_delay is not None:
        return False
    dispatcher = kernel.STEP_KERNELS[batch.kernel_case]  # the kernel of the env's case
    args = (*batch._args, actions)
    compiled = getattr(dispatcher, "overloads", {}).get(tuple(dispatcher.typeof_pyval(x) for x in args))
    return getattr(compiled, "entry_point", None) or False


class QuadAGDIEnv(JsonSpec, gym.Env):
    """
    ## Description

    A 6-DOF quadrotor (the X-4 Flyer of the AGDI paper, Table I) tracks a time-varying
    reference (hover, waypoints, helix or random smooth trajectories) under wind (steady,
    sinusoidal gusts, Dryden turbulence) and per-episode parameter errors. The physics
    (``quad_gym.dynamics``) is rigid-body Newton-Euler with quaternion attitude, RK4 at
    ``physics_rate`` (default 500 Hz), rotor speed limits 100-1200 rad/s, optional motor
    lag, and airframe drag on the air-relative velocity. Frames: world z up, body
    forward-left-up (``docs/conventions.md``). The defaults reproduce the paper's
    scenario B: the helix, the "continuous wind field" preset ``"paper"`` and -10 % on
    mass, inertia, thrust and drag coefficients and arm length.

    ## Action Space

    ``Box(-1, 1, (4,), float32)``; meaning set by ``action_mode``:

    * ``"rotors"`` (default): each entry maps linearly to one rotor's speed command,
      -1 -> ``omega_min`` (100 rad/s), +1 -> ``omega_max`` (1200 rad/s); hover is 0.384.
    * ``"wrench"``: ``a[0]`` is collective thrust, -1 -> 0 N, +1 -> ``4 b omega_max^2``
      (76 N); ``a[1:3]`` roll/pitch torque as a fraction of ``d b omega_max^2`` (6.0 N m),
      ``a[3]`` yaw torque as a fraction of ``2 k omega_max^2`` (0.31 N m); allocated to
      rotors by the prioritised mixer (thrust, then roll/pitch, then yaw).
    * ``"rates"``: collective thrust and body rates (CTBR, the interface of most learned
      flight policies): ``a[0]`` is collective thrust as in ``"wrench"``; ``a[1:4]`` command
      the body rates p, q, r, +-1 -> +-``rate_limits`` (default 6, 6, 3 rad/s). A
      proportional rate loop, the innermost loop of an autopilot, turns them into torques
      ``tau = J K (w_cmd - w) + w x J w`` (nominal inertia ``J``, per-axis gain ``K =
      rate_gain``, default 20 1/s; ``w`` the *measured* rates, the observation's) for the
      same mixer. It runs at the control rate; no reference controller is involved. The
      product ``K * limit`` is how hard one unit of action drives the rotors: at the
      defaults one unit of roll is ~680 rad/s of rotor-speed difference on the X-4, and its
      yaw loop saturates the rotors past ~0.1 rad/s of yaw-rate error.
    * ``"residual"``: the reference controller (AGDI by default, ``reference_controller``)
      computes rotor speeds each step; the action adds ``a * residual_scale *
      (omega_max - omega_min) / 2`` to them (``residual_scale = 0.1`` -> +-55 rad/s, about
      +-13 % of hover thrust per rotor). A zero action flies exactly the AGDI episode. The
      controller's internal states advance every step and reset with the episode.
    * ``"residual_accel"``: a residual on the reference controller's *outer loop*: the
      controller tracks the task's reference with ``residual_accel_scale * a[0:3]`` m/s^2
      added to its acceleration (world frame, the feed-forward every controller takes) and
      ``residual_accel_scale * a[3]`` rad/s^2 to its yaw acceleration (default 2.0: up to
      +-2 m/s^2, 0.2 g, per axis); its rotor command then flies. The correction passes
      through the controller's own attitude loop and filters, so it cannot fight that loop
      or switch the rotors directly (the rotor residual can). A zero action flies exactly
      the AGDI episode of ``"residual"`` mode; the controller runs inside ``step()``, once.

    ``action_time_constant = tau`` (s, default 0 = off) low-passes the clipped action
    before any of these maps: ``u_t = alpha u_{t-1} + (1 - alpha) a_t`` with ``alpha =
    exp(-dt / tau)``, ``u`` starting each episode at the hover action. ``u`` is what is
    applied, observed as the previous action and penalised by the reward, so the
    observation still holds the whole state (a smooth actuator a policy cannot switch
    bang-bang; ``tau = 0.02`` s at 100 Hz gives ``alpha = 0.61``). ``action_filter_order=2``
    cascades two such stages (``s_t = alpha s_{t-1} + (1 - alpha) a_t``, then ``u_t = alpha
    u_{t-1} + (1 - alpha) s_t``, both starting at hover): white noise on the action then
    reaches ``u`` attenuated by ``(dt / tau)^2`` instead of ``dt / tau`` at high frequency,
    and the first stage ``s`` is appended to the observation. ``action_rate_limit = r``
    (action units per second, default 0 = off) then bounds the applied action's change:
    ``u_t = u_{t-1} + clip(v_t - u_{t-1}, -r dt, r dt)``, ``v_t`` the low-pass's output (the
    clipped action when it is off), so a step of size ``s`` in the action arrives after ``s /
    r`` seconds as a linear ramp. Both work in every action mode, and ``u`` is the one applied
    command: the action map's input, the observation's previous action, the reward's
    smoothness term, the training wrappers' penalties and the bench's command record.

    ``residual_guard`` (residual modes, default None = off) hands control back to the
    reference controller when the vehicle or the residual leaves an envelope: a dict with
    ``max_tilt_deg`` (tilt of the *measured* attitude), ``max_rate`` (norm of the measured body
    rates, rad/s), ``max_residual`` (largest entry of the residual the step would apply, in
    action units) and ``hold_s`` (default 0.5 s); a missing bound is not checked, each given
    one must be positive. Checked before every step: outside the envelope the applied residual
    is zero at once (the low-pass and rate-limit states too, so the reference controller alone
    flies) for ``hold_s``, restarted while it stays outside; then the residual returns through
    the low-pass and rate limit. Each engagement counts one trigger (info ``guard_triggers``;
    ``guard_active`` says whether the guard held the step just taken). The bench flies its
    residual entrants with ``quad_gym.train.inference.interface.RESIDUAL_GUARD``.

    Actions outside ``[-1, 1]`` are clipped (the Gymnasium convention for a ``Box``);
    NaN or infinite entries raise ``ValueError`` and leave the state unchanged; a wrong
    shape raises ``ValueError``. All mappings use the *nominal* vehicle, like a real
    autopilot; the plant saturates at its own limits.

    ## Observation Space

    ``Box(-50, 50, (30,), float32)`` (34 in ``"residual"`` mode; 4 more with
    ``action_filter_order=2``); every entry saturates at
    +-50 scaled units, like a sensor's range (250 rad/s body rate, 100 m/s velocity
    error; a 10 m position error already ends the episode). ``info`` has true values.

    | index | observation                                   | scale      |
    |-------|-----------------------------------------------|------------|
    | 0-2   | position error ``p - p_ref`` (world)           | / 2 m      |
    | 3-5   | velocity error ``v - v_ref``                    | / 2 m/s    |
    | 6-14  | rotation matrix body to world, row-major      | 1          |
    | 15-17 | body rates p, q, r                            | / 5 rad/s  |
    | 18-20 | reference velocity                            | / 5 m/s    |
    | 21-23 | reference acceleration                        | / 5 m/s^2  |
    | 24-25 | sin, cos of the yaw error                     | 1          |
    | 26-29 | previous action (the applied one)             | 1          |
    | 30-33 | (``"residual"`` only) reference controller's command as a ``rotors`` action | 1 |
    | last 4 | (``action_filter_order=2`` only) the action low-pass's first stage ``s`` | 1 |

    The rotation matrix has no discontinuity (unlike Euler angles) and is what a policy
    needs for the thrust direction. Absolute position is not observed (the task is
    translation invariant); ``info`` has everything in SI units.

    ## Rewards

    Per step: ``exp(-|e_p| / 0.5 m) + 0.2 exp(-|e_v| / 1 m/s) - 0.02 |Omega| -
    0.1 mean((a - a_prev)^2)`` (``a`` the applied action), minus ``0.05 mean(a^2)`` in both residual modes (a small
    correction is preferred), and ``-10`` on termination. The tracking terms are
    positive and bounded (surviving is always better than crashing); the penalties
    discourage violent rotation and chattering commands.

    ## Starting State

    At the reference's position and velocity at t = 0 (at rest for hover, waypoints and
    random; the paper's helix starts moving at (3.14, 0, 2) m/s), level, yawed to the
    reference yaw, rotors at the plant's hover speed. ``initial_noise = s`` (default 0) adds uniform
    offsets: +-s m position, +-s/2 m/s velocity, +-0.2 s rad attitude, +-s/2 rad/s rates.
    ``reset(options={"initial_state": {"position": ..., "velocity": ..., "euler": ...,
    "rates": ..., "rotors": ...}})`` sets any of them explicitly (validated).
    ``reset(seed=s)`` takes an integer in ``[0, 2**63)`` (``SEED_LIMIT``; the vector env: every
    ``s + i`` in that range); anything else is a ``ValueError``.

    ## Episode End

    Terminated on: a crash (touching the ground, z = 0, after having been airborne;
    a vehicle started on the ground may take off), a flip (tilt past ``max_tilt_deg``,
    default 90 deg), leaving the box (more than ``max_position_error`` = 10 m from the
    reference, or outside ``|x|, |y| <= 500 m``, ``z <= 500 m``), or a non-finite state.
    Truncated at ``episode_length`` seconds (default: the task's length, 100 s for the
    helix). ``info["termination"]`` names the reason.

    ## Info

    Every step: ``position``, ``velocity``, ``euler`` (phi, theta, psi), ``body_rates``,
    ``rotor_speeds`` (true state, SI), ``reference`` (position, velocity, acceleration,
    yaw, yaw_rate, yaw_acc), ``wind`` (air velocity, world frame), ``time``, ``tilt``,
    ``termination`` (the reason's name; ``termination_code`` its index in ``REASONS``), and
    ``measured`` / ``reference_vector``, the 12-vectors a :class:`baselines.base.Controller`
    takes. ``measured`` is what the sensors measured (``sensors``, ``latency``); the
    observation's position and velocity errors, rotation, body rates and yaw error are
    computed from the same measurement; every other entry is true. With the defaults
    (``sensors="none"``, no latency) ``measured`` is the true state. At reset also ``params_true``, the
    episode's plant parameter vector (``quad_gym.vehicle.PARAM_NAMES``; the key for the true
    parameters in both envs), and ``params``, a deprecated alias of it: the ``true`` (perturbed)
    and ``nominal`` vehicle parameters as dicts by name. The
    vector env gives the same keys with the env axis first and ``"_key"`` masks; the full
    table is in :mod:`quad_gym.envs.info`. ``info_format="numeric"`` gives only numbers
    and numeric arrays, the same keys at every step: without ``reference``,
    ``termination`` and ``params`` (their numeric twins stay) and with ``params_true``
    at every step, as tensor-based clients (TorchRL) need. With ``residual_guard`` every info
    also has ``guard_active`` and ``guard_triggers`` (see Action Space); with a vehicle that has
    a battery, ``battery_charge`` (0-1) and ``battery_voltage`` (V).
    With ``estimator="ekf"``
    ``measured`` (and the observation) is the onboard estimate, ``estimate`` the same 12
    values and ``sensed`` (12,) the sensors' raw, delayed measurement the filter fused; the
    true state stays in ``position``, ``velocity``, ``euler``, ``body_rates``.

    ## Arguments

    ``gym.make("QuadAGDI-v0", task="helix", wind="paper", randomize="paper",
    action_mode="rotors", control_rate=100, physics_rate=500, episode_length=None,
    vehicle=X4_FLYER, max_tilt_deg=90, max_position_error=10, initial_noise=0,
    residual_scale=0.1, residual_accel_scale=2.0, reference_controller="agdi", task_options={},
    plant_overrides={}, sensors="none", latency=None, info_format="gymnasium",
    action_time_constant=0, action_filter_order=1, rate_gain=20, rate_limits=(6, 6, 3),
    action_rate_limit=0, residual_guard=None, estimator="none", imu=None, rate_process_noise=None,
    estimator_output_tau=None, obs_predict_delay=False, render_mode=None)``

    * ``task``: ``"hover" | "waypoints" | "helix" | "random"`` or a ``TaskSpec``;
      ``task_options`` are passed to ``make_task``.
    * ``wind``: a preset (``quad_gym.wind.WIND_PRESETS``), a ``WindSpec`` or a dict of its
      fields, or None.
    * ``randomize``: a preset (``"none" | "paper" | "heavy" | "uniform15" | "uniform30"``),
      a number f (+-f uniform), a dict ``{param: f or (lo, hi)}`` or a ``Randomization``.
    * ``physics_rate`` must be an integer multiple of ``control_rate``.
    * ``vehicle``: a ``quad_gym.Vehicle`` or a preset name (``"x4_flyer"`` (default),
      ``"crazyflie2"``, ``"hummingbird"``; ``quad_gym.vehicle.VEHICLE_PRESETS``).
      ``quad_gym.vehicle.with_aero(name)`` is a preset with its published aerodynamics on,
      ``with_battery("crazyflie2", charge)`` the Crazyflie with its battery (``quad_gym.battery``).
    * ``plant_overrides``: unmodelled plant properties set after randomization, e.g.
      ``{"motor_tau": 0.05}`` (a 50 ms rotor lag the controllers do not know about).
    * ``sensors``: ``"none" | "mocap" | "onboard"`` (``quad_gym.sensors.SENSOR_PRESETS``,
      sources there), a ``SensorSpec`` or a dict of its fields: white noise, turn-on bias
      and bias random walk on position, velocity, attitude and body rates.
    * ``latency``: measurement and actuation delays in s (``quad_gym.latency.LatencySpec``,
      a dict ``{"measurement": s, "actuation": s}``, or one number: the measurement
      delay); a pair ``(lo, hi)`` is drawn per episode. Applied at physics substeps.
    * ``estimator``: ``"none"`` (default) or ``"ekf"``: an onboard error-state EKF
      (``quad_gym.estimator``) fuses the IMU with the sensors' position and attitude,
      compensating the measurement latency; every controller and policy then sees its
      estimate instead of the raw measurement. Needs ``sensors`` (not ``"none"``; a
      zero-noise ``SensorSpec()`` is a perfect sensor).
    * ``imu``: the estimator's IMU (``quad_gym.sensors.IMUSpec``, a preset ``"bmi088"``
      (default) or ``"ideal"``, or a dict of its fields, ``rate`` to sample at the physics
      substeps); only with ``estimator="ekf"``.
    * ``rate_process_noise``: the estimator's body-rate filter (``quad_gym.rate_filter``): the
      unmodelled angular acceleration it allows for, rad/s^2/sqrt(Hz), > 0 (None: 0.001;
      ``math.inf``: the raw gyro less bias); only with ``estimator="ekf"``.
    * ``estimator_output_tau``: the time constant of the estimator's output filter, s, >= 0
      (None: 7/300 s, the gain 0.3 per 10 ms step; 0: off, the delayed estimate predicted to
      now as it is; ``quad_gym.estimator``); only with ``estimator="ekf"``.
    * ``obs_predict_delay``: False (default) or True: with ``latency`` and no estimator, the
      observation's position error and rotation are predicted over the episode's measurement
      plus actuation delay from the measured velocity and body rates (``quad_gym.envs.delay_prediction``);
      ``info["measured"]``, the residual's reference controller and the guard keep the raw
      measurement. Without latency, or with ``estimator="ekf"`` (its estimate is current), a no-op.
    * ``info_format``: ``"gymnasium"`` (default) or ``"numeric"`` (see Info;
      ``quad_gym.envs.info.INFO_FORMATS``).
    * ``action_time_constant``: the action low-pass (see Action Space), in [0, 1] s;
      ``action_filter_order``: 1 or 2 stages of it (2 needs ``action_time_constant > 0``);
      ``action_rate_limit``: the rate limit after it, a finite number >= 0 (action units/s).
    * ``residual_guard``: None or the envelope dict (see Action Space), residual modes only.
    * ``rate_gain``, ``rate_limits`` (``"rates"`` mode; see Action Space): a number or 3
      (roll, pitch, yaw); the gain in (0, ``control_rate``] 1/s (its product with the
      control period at most 1), the limits in (0, 50] rad/s.
    * ``residual_scale``: in (0, 1] (``"residual"``); ``residual_accel_scale``: in (0, 20]
      m/s^2 (``"residual_accel"``); ``reference_controller``: a registered controller name
      (``quad_gym.plugins``), ``"module:Class"`` or a factory ``(vehicle=, dt=, num_envs=)``.

    ## Rendering

    ``render_mode="rgb_array"``: (480, 960, 3) frames, top and side view (Pillow, the
    ``render`` extra); ``"human"`` shows them with matplotlib. ``metadata["render_fps"]`` is
    the control rate, so a recorded video plays at real speed. The drawn path is the last
    6 s, so a frame costs the same all episode (``quad_gym.render``).

    ## Version History

    * Per-task IDs ``QuadAGDI-Hover-v0``, ``-Waypoints-v0``, ``-Helix-v0``, ``-Random-v0``: this env
      with the task fixed and ``max_episode_steps`` in the spec (:mod:`quad_gym.envs`).
    * v0: initial release; later additions are keyword arguments that default to the
      earlier behaviour (``info_format``, ``action_time_constant``, ``sensors``, ``latency``,
      ``action_mode="residual_accel"`` with ``residual_accel_scale``, ``action_filter_order``,
      ``action_mode="rates"`` with ``rate_gain`` and ``rate_limits``, ``action_rate_limit``,
      ``residual_guard``, ``estimator`` with ``imu``, ``rate_process_noise`` and ``estimator_output_tau``,
      ``obs_predict_delay``);
      the vehicle's battery fields (``battery_capacity`` 0, no battery, by default).
    """

    # render_fps is the control rate (one frame per step, so videos play at real speed);
    # the class value is the default rate, an instance's follows its control_rate.
    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 100}

    def __init__(self, render_mode: str | None = None, **kwargs):
        self.config = EnvConfig.from_kwargs(**kwargs)
        rate = self.config.control_rate
        self.metadata = {**type(self).metadata, "render_fps": int(rate) if rate == int(rate) else rate}
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        self.render_mode = render_mode
        self._batch = QuadBatch(self.config, 1)
        self.action_space = spaces.Box(-1.0, 1.0, (4,), dtype=np.float32)
        self.observation_space = spaces.Box(-L.OBS_LIMIT, L.OBS_LIMIT, (self._batch.obs_size,), dtype=np.float32)
        self._action = np.zeros((1, 4))
        self._numeric_info = self.config.info_format == "numeric"
        self._guard = self.config.residual_guard is not None
        self._battery = self._batch.has_battery
        self._kernel = None  # the step kernel's compiled entry, found at the first step (_compiled_step)
        self._bind_rows()
        self._needs_reset = True
        self._renderer = None
        if render_mode is not None:
            from ..render import Renderer

            self._renderer = Renderer()

    # ------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, (int, np.integer))
                                 or not 0 <= int(seed) < SEED_LIMIT):
            raise ValueError(f"seed must be None or an integer in [0, 2**63), got {seed!r}")
        super().reset(seed=None if seed is None else int(seed))
        options = options or {}
        unknown = set(options) - {"initial_state"}
        if unknown:
            raise ValueError(f"reset options: unknown keys {sorted(unknown)}; allowed: ['initial_state']")
        b = self._batch
        b.reset_env(0, self.np_random, options.get("initial_state"))
        b.refresh_reference_command(np.ones(1, dtype=np.bool_))
        self._needs_reset = False
        if self._renderer is not None:
            self._renderer.reset()
            self._renderer.record(b)
        return b.obs[0].copy(), self._info(reset=True)

    def step(self, action):
        if self._needs_reset:
            raise RuntimeError("QuadAGDIEnv.step() called before reset()")
        b = self._batch
        a = self._action
        shape = action.shape if type(action) is np.ndarray else np.shape(action)
        if shape != (4,):
            raise ValueError(f"action must have shape (4,), got {np.shape(action)}")
        try:
            self._action_row[...] = action
        except (ValueError, TypeError):
            raise ValueError(f"action must be 4 numbers, got {action!r}") from None
        kernel = self._kernel
        if kernel:
            episodes, outputs, settings = b._args
            bad = kernel(episodes, outputs, settings, a)
            if bad < 0 and b.estimator is not None:
                b.estimator.update()
        else:
            bad = b.step(a)
            if kernel is None:
                self._kernel = _compiled_step(b, a)
        if bad >= 0:
            raise ValueError(f"action must be finite (no NaN or inf), got {np.asarray(action).tolist()}")
        if b.controller is not None:
            b.refresh_reference_command()
        terminated = b.terminated.item(0)
        truncated = (not terminated) and b.steps.item(0) >= b.max_steps
        if self._renderer is not None:
            self._renderer.record(b)
            if self.render_mode == "human":
                self.render()
        obs = self._obs_row.copy()
        if self._numeric_info or b.estimator is not None:
            return obs, b.reward.item(0), terminated, truncated, self._info(reset=False)
        info = info_views(self._info_row.copy(), guard=self._guard, battery=self._battery)
        return obs, b.reward.item(0), terminated, truncated, info

    def _bind_rows(self) -> None:
        """Views of env 0's action, observation and info rows, made once (the arrays live as long as the env)."""
        self._action_row, self._obs_row, self._info_row = self._action[0], self._batch.obs[0], self._batch.info[0]

    def __getstate__(self):
        state = dict(self.__dict__)
        state["_kernel"] = None  # a compiled function's entry does not pickle: found again at the next step
        del state["_action_row"], state["_obs_row"], state["_info_row"]  # a pickled view would be a copy
        return state

    def __setstate__(self, state):
        self.__dict__.update(state)
        self._bind_rows()

    def _info(self, reset: bool) -> dict:
        """The info in the env's ``info_format`` (:mod:`quad_gym.envs.info`): ``"numeric"`` has
        the same keys at every call (``params_true`` included), ``"gymnasium"`` adds the
        reset-only keys at reset."""
        b = self._batch
        if self._numeric_info:
            info = info_views(b.info[0].copy(), numeric=True, guard=b.guard is not None, battery=b.has_battery)
            info["params_true"] = b.params[0, :NUM_FIELDS].copy()
        else:
            info = b.reset_info(0) if reset else b.info_dict(0)
        if b.estimator is not None:
            b.estimator.add_info(info, 0)
        return info

    # ------------------------------------------------------------------------------
    @property
    def plant(self):
        """The perturbed vehicle of the current episode (``Vehicle``)."""
        from ..vehicle import Vehicle

        return Vehicle.from_array(self._batch.params[0])

    @property
    def batch(self) -> QuadBatch:
        return self._batch

    def render(self):
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array' or 'human'")
            return None
        frame = self._renderer.frame(self._batch)
        if self.render_mode == "human":
            self._renderer.show(frame)
            return None
        return frame

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
