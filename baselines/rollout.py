"""The one closed-loop runner: fly any entrant on the batched env, one episode per env.

:func:`run_episodes` flies an *entrant* on a scenario (``QuadAGDI-v0`` keyword arguments)
and a list of seeds, as one batch, and returns a per-episode record
(:func:`episode_record`, metrics from :mod:`quad_gym.metrics`) and, when asked, the time
series (:class:`Rollout`). An entrant is

* a controller: a registered name (``"agdi"``, :func:`controller_names`), a controller
  class (built as ``cls(vehicle=, dt=, num_envs=)``), or a built instance (e.g. one with
  per-env gains from ``set_env_gains``). Any other callable is a policy: give a factory
  *function* to :func:`rollout`, which flies controllers only. It flies through the env exactly as a policy
  would (``action_mode="rotors"``, its rotor speeds mapped to actions), seeing only
  ``info["measured"]``, ``info["reference_vector"]`` and the nominal vehicle;
* a policy: a callable ``act(obs (N, d) float32) -> actions (N, 4)`` flown in the env's
  ``action_mode``; in ``"residual"`` mode it is a residual on the env's reference
  controller.

``env_kwargs`` may also be a list of scenarios with one list of seeds each: their
episodes fly side by side, one vector env per scenario, under one controller of the
combined batch (the tuners score every candidate on every scenario in one batch).
``initial_state`` (e.g. ``{"velocity": (0, 0, 0)}``: start at rest on the reference)
goes to every env's reset. Recording stops for an env when its episode ends, so every env
contributes exactly one episode; the rows are laid out by :class:`EpisodeRecorder`.
:func:`rollout` and :func:`policy_rollout` are the time-series front ends the benchmark
and the paper scripts use.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from numba import njit

from quad_gym import metrics as M
from quad_gym import plugins
from quad_gym.envs import kernel as K
from quad_gym.envs import layout as L
from quad_gym.envs.action_map import actions_to_omegas
from quad_gym.vehicle import P_OMEGA_MAX, P_OMEGA_MIN, Vehicle
from quad_gym.envs.batch import EnvConfig

from .scenario_batch import _RESET_CACHE, ScenarioBatch  # noqa: F401 - _RESET_CACHE: the tests clear it here

__all__ = ["Rollout", "Episodes", "EpisodeRecorder", "Hooks", "metric_stream", "run_episodes", "episode_record", "rollout",
           "policy_rollout", "fly_side_by_side",
           "make_controller", "controller_names", "controller_class", "is_controller"]


def controller_names() -> tuple:
    """The registered controllers (entry points ``quad_gym.controllers`` of ``pyproject.toml``)."""
    return plugins.controller_names()


def controller_class(name: str):
    """The controller class registered as ``name``; ``ValueError`` naming the registered ones."""
    return plugins.controller_class(name)


def make_controller(name_or_factory, vehicle, dt, num_envs, **kwargs):
    """A controller from a registered name (:func:`controller_names`) or a factory."""
    factory = controller_class(name_or_factory) if isinstance(name_or_factory, str) else name_or_factory
    return factory(vehicle=vehicle, dt=dt, num_envs=num_envs, **kwargs)


def is_controller(entrant) -> bool:
    """True for a controller (name, class, factory or instance), False for an ``act(obs)`` policy."""
    return isinstance(entrant, (str, type)) or hasattr(entrant, "compute")


@dataclass
class Rollout:
    """Time series of N episodes, arrays shaped (T, N, ...); ``alive[t, n]`` is True while
    env n's episode was running at step t (the first row is the reset state).
    ``attitude_command`` is the attitude the controller's inner loop tracks after its
    filters (``attitude_command`` of the controller, else its ``attitude_desired``);
    NaN for a policy, which commands none. ``measured`` is the *true* state (position,
    velocity, Euler angles, rates: the metrics are computed on it); ``sensed`` is what
    the sensors gave the controller (``info["measured"]``: the same with ``sensors="none"``
    and no latency)."""

    t: np.ndarray
    measured: np.ndarray
    reference: np.ndarray
    omega_cmd: np.ndarray
    rotor_speeds: np.ndarray
    wind: np.ndarray
    attitude_desired: np.ndarray
    attitude_command: np.ndarray
    reward: np.ndarray
    alive: np.ndarray
    termination: np.ndarray  # (N,) reason codes (kernel.REASONS)
    params_true: np.ndarray  # (N, NUM_PARAMS)
    compute_time: float  # seconds per control step (whole batch)
    extras: dict = field(default_factory=dict)
    sensed: np.ndarray | None = None

    @property
    def terminated(self) -> np.ndarray:
        return self.termination != 0

    def episode(self, n: int) -> dict:
        """The series of env ``n`` cut at its last alive step."""
        last = int(np.flatnonzero(self.alive[:, n]).max()) + 1
        out = {k: v[:last, n] for k, v in (
            ("t", np.broadcast_to(self.t[:, None], self.alive.shape)), ("measured", self.measured),
            ("reference", self.reference), ("omega_cmd", self.omega_cmd), ("rotor_speeds", self.rotor_speeds),
            ("wind", self.wind), ("attitude_desired", self.attitude_desired),
            ("attitude_command", self.attitude_command), ("reward", self.reward))}
        for k, v in self.extras.items():
            out[k] = v[:last, n]
        return out


#: What :class:`EpisodeRecorder` keeps: everything, or only what the metrics read.
ALL_SERIES = ("measured", "reference", "omega_cmd", "rotor_speeds", "wind", "attitude_desired", "attitude_command",
              "reward", "sensed")
METRIC_SERIES = ("measured", "reference", "omega_cmd", "attitude_command", "reward")


class EpisodeRecorder:
    """One episode per env, recorded from a same-step-autoreset vector env.

    Row ``k`` holds the state after ``k`` steps and the command computed from it. When env
    ``n`` ends at step ``k``, row ``k`` shows its *final* state (from ``final_info``); every
    command-side row ``k`` (rotor command, attitude commands, controller attributes) is NaN,
    because what the controller computed there belongs to the next, discarded episode;
    later rows are NaN. ``series`` names the arrays kept (None: none, only the episode ends).
    """

    def __init__(self, num_envs: int, n_steps: int, params_true: np.ndarray, record: bool = True,
                 series=ALL_SERIES):
        self.n_steps = n_steps
        self.record = bool(record) and bool(series)
        T = n_steps + 1
        shapes = {"measured": 12, "sensed": 12, "reference": 12, "omega_cmd": 4, "rotor_speeds": 4, "wind": 3,
                  "attitude_desired": 3, "attitude_command": 3, "reward": None}
        keep = set(series) if self.record else set()
        self.rec = {}
        for key, width in shapes.items():
            rows = T if key in keep else 1  # a placeholder row keeps the Rollout's layout
            shape = (rows, num_envs) if width is None else (rows, num_envs, width)
            command_side = key.startswith("attitude") or key == "omega_cmd"  # NaN until computed
            self.rec[key] = np.full(shape, np.nan) if command_side else np.zeros(shape)
        self.keep = keep
        self.extras: dict = {}
        self.alive = np.zeros((n_steps + 1, num_envs), dtype=bool)
        self.alive[0] = True
        self.running = np.ones(num_envs, dtype=bool)
        self.just_done = np.zeros(num_envs, dtype=bool)
        self.termination = np.zeros(num_envs, dtype=np.int64)
        self.params_true = params_true.copy()

    def record_state(self, k, src, rows=slice(None)):
        if not self.record:
            return
        if "measured" in self.keep:  # the true state (the metrics' input)
            m = self.rec["measured"]
            for j, src_key in ((0, "position"), (3, "velocity"), (6, "euler"), (9, "body_rates")):
                m[k, rows, j:j + 3] = src[src_key][rows]
        for key, src_key in (("sensed", "measured"), ("reference", "reference_vector"),
                             ("rotor_speeds", "rotor_speeds"), ("wind", "wind")):
            if key in self.keep:
                self.rec[key][k, rows] = src[src_key][rows]

    def record_command(self, k, omega, attitude_desired=None, attitude_command=None, attrs=None):
        """The command computed from row ``k``'s state (NaN where that state starts the next episode)."""
        if not self.record:
            return
        done = self.just_done
        for key, value in (("omega_cmd", omega), ("attitude_desired", attitude_desired),
                           ("attitude_command", attitude_command)):
            if value is not None and key in self.keep:
                self.rec[key][k] = value
                self.rec[key][k, done] = np.nan
        for name, value in (attrs or {}).items():
            arr = self.extras.get(name)
            if arr is None:
                arr = self.extras[name] = np.full((self.n_steps + 1,) + np.shape(value), np.nan)
            arr[k] = value
            arr[k, done] = np.nan

    def after_step(self, k, reward, term, trunc, info) -> np.ndarray:
        """Book the result of step ``k`` -> ``k + 1``; returns the envs that just ended."""
        done = term | trunc
        self.just_done = self.running & done
        for n in np.flatnonzero(self.running & term):
            self.termination[n] = int(info["final_info"]["termination_code"][n])
        self.record_state(k + 1, info)
        if self.just_done.any():
            self.record_state(k + 1, info["final_info"], self.just_done)
        if "guard_triggers" in info:  # residual_guard: the episode's trigger count so far (Rollout.extras)
            g = self.extras.setdefault("guard_triggers", np.zeros(self.alive.shape))
            g[k + 1] = info["guard_triggers"]
            if self.just_done.any():
                g[k + 1, self.just_done] = info["final_info"]["guard_triggers"][self.just_done]
        if "reward" in self.keep:
            self.rec["reward"][k + 1] = reward
        self.alive[k + 1] = self.running
        self.running &= ~done
        return done

    def record_reference(self, k, reference) -> None:
        """Row ``k``'s reference as the controller was given it (:class:`Hooks`)."""
        if "reference" in self.keep:
            self.rec["reference"][k] = reference

    def record_row(self, k, src, reward, alive) -> None:
        """Row ``k`` of a batch without autoreset (an episode's final state is its row):
        the envs ``alive`` there, their state from ``src`` and the reward that led to it."""
        self.alive[k] = alive
        self.record_state(k, src)
        if "reward" in self.keep:
            self.rec["reward"][k] = reward

    def result(self, dt, compute_time, extras=None) -> Rollout:
        if self.record:
            for key in self.keep:
                self.rec[key][~self.alive] = np.nan
            for arr in self.extras.values():
                arr[~self.alive] = np.nan
        t = np.arange(self.n_steps + 1) * dt
        return Rollout(t=t, alive=self.alive, termination=self.termination, params_true=self.params_true,
                       compute_time=compute_time, extras=dict(self.extras, **(extras or {})), **self.rec)


def metric_stream(params_true: np.ndarray, dt: float, **metric_kw) -> M.MetricStream:
    """A :class:`quad_gym.metrics.MetricStream` for episodes flown on the plants
    ``params_true`` (N, NUM_PARAMS): their rotor limits, hover speeds and gravity."""
    plants = {}
    for row in params_true:  # plants shared by many envs (the same seed) are read once
        key = row.tobytes()
        if key not in plants:
            plants[key] = Vehicle.from_array(row)
    rows = [plants[row.tobytes()] for row in params_true]
    return M.MetricStream(len(rows), dt, (np.array([p.omega_min for p in rows]), np.array([p.omega_max for p in rows])),
                          [p.hover_omega for p in rows], [p.g for p in rows], **metric_kw)


@njit(cache=True)
def _rotor_actions(omega, nominal, running, out):
    """The ``rotors`` actions of the commands ``omega`` (the env's action map inverted);
    zero for an env whose episode ended (it is stepped on, no longer recorded)."""
    K.omega_to_rotor_action(omega, nominal, out)
    for n in range(out.shape[0]):
        if not running[n]:
            for i in range(4):
                out[n, i] = 0.0


@njit(cache=True)
def _book_step(k, reason, max_steps, running, alive, command_ok, termination):
    """Book control step ``k`` -> ``k + 1`` of a one-episode-per-env batch (no autoreset):
    ``alive`` := the envs that were running (row ``k + 1`` is theirs), ``command_ok`` :=
    not ended at this step (no command belongs to its row ``k + 1``), the termination
    code of an env that terminated now, ``running`` without the envs that ended (terminated,
    or truncated at their ``max_steps``). Returns (envs still running, any ended now)."""
    n_running = 0
    ended = False
    for n in range(running.shape[0]):
        code = int(reason[n])
        term = code != 0
        done = term or k + 1 >= max_steps[n]
        was = running[n]
        alive[n] = was
        command_ok[n] = not (was and done)
        if was and done:
            ended = True
            running[n] = False
            if term:
                termination[n] = code
        elif was:
            n_running += 1
    return n_running, ended


# ---------------------------------------------------------------------------------------
# The closed loop
# ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Hooks:
    """Per-step changes to a controller's closed loop for what no env option expresses (the
    AGDI probes, :mod:`baselines.probes`). Each is called at control step ``k`` (episode time
    ``t = k dt``; every env of the batch starts at t = 0); None keeps the env's own:

    * ``reference(k, t, reference (N, 12)) -> (N, 12)``: the reference the controller is given,
      and the records show, instead of the task's;
    * ``command(k, t, omega (N, 4)) -> (N, 4)``: the rotor speeds sent instead of the controller's
      command (``omega_cmd`` records the controller's own);
    * ``wind(k, t) -> (N, 3), (3,) or None``: the mean wind (world frame, m/s) from step ``k`` on,
      written into the env's wind parameters (:meth:`ScenarioBatch.set_mean_wind`); None: unchanged.
    """

    reference: Callable | None = None
    command: Callable | None = None
    wind: Callable | None = None


def _fly(entrant, env_kwargs, seeds, *, series=ALL_SERIES, initial_state=None, controller_kwargs=None,
         record_attrs=(), controller=None, stream_metrics=None, hooks: Hooks | None = None):
    """The one closed loop behind :func:`run_episodes`, :func:`rollout`, :func:`fly_side_by_side`
    and :func:`policy_rollout` (``controller``: True / False, or None to tell from the entrant,
    :func:`is_controller`). Row ``k`` holds the state after ``k`` steps and the command computed
    from it (:class:`EpisodeRecorder`); the loop stops when the last episode ends. A controller
    flies the fused batch (:meth:`ScenarioBatch.fused`: one kernel call per step, no autoreset,
    rows read from its info array, layout :mod:`quad_gym.envs.layout`), with ``stream_metrics``
    (keyword arguments of :class:`quad_gym.metrics.MetricStream`) summing every row's metric
    terms as it flies, and ``hooks`` (:class:`Hooks`); a policy flies the scenarios' vector envs
    (its observations, action interface and same-step autoreset).
    Returns ``(records, Rollout of the ``series``)``, records None without ``stream_metrics``."""
    controller = is_controller(entrant) if controller is None else bool(controller)
    if hooks is not None and not isinstance(hooks, Hooks):
        raise ValueError(f"hooks must be a baselines.rollout.Hooks or None, got {type(hooks).__name__}")
    if not controller and (stream_metrics is not None or hooks is not None):
        raise ValueError("streamed metrics and hooks fly a controller's batch: the entrant is a policy")
    hooks = hooks or Hooks()
    sc = ScenarioBatch.fused(env_kwargs, seeds, initial_state) if controller else ScenarioBatch(env_kwargs, seeds, False)
    N, n_steps, dt = sc.num_envs, sc.n_steps, sc.dt
    ctrl = None
    ref_time = [0.0]
    patched = []
    if controller:
        if hasattr(entrant, "compute") and not isinstance(entrant, type):  # a built instance
            ctrl = entrant
            if ctrl.num_envs != N:
                raise ValueError(f"the controller was built for num_envs={ctrl.num_envs}, the seeds give {N} episodes")
        else:
            ctrl = make_controller(entrant, sc.vehicle, dt, N, **(controller_kwargs or {}))
    else:
        for v in sc.venvs:  # residual mode: time the env's reference controller too
            ref = v.batch.controller
            if ref is not None:
                inner = ref.compute

                def timed(measured, reference, inner=inner):
                    t0 = time.perf_counter()
                    out = inner(measured, reference)
                    ref_time[0] += time.perf_counter() - t0
                    return out

                ref.compute = timed
                patched.append(ref)
    if not controller:
        obs, rows = sc.reset(initial_state)
    rec = EpisodeRecorder(N, n_steps, sc.params(), record=bool(series), series=series or ())  # the plants flown
    attrs = [a for a in record_attrs if ctrl is not None and isinstance(getattr(ctrl, a, None), np.ndarray)]
    action, omega = np.zeros((N, 4)), np.zeros((N, 4))
    stream = None
    if ctrl is not None:
        ctrl.reset()
        info, reward = sc.info, sc.reward
        rows = {"measured": info[:, L.INFO_MEASURED], "position": info[:, L.INFO_POS], "velocity": info[:, L.INFO_VEL],
                "euler": info[:, L.INFO_EULER], "body_rates": info[:, L.INFO_RATES],
                "reference_vector": info[:, L.INFO_REF], "rotor_speeds": info[:, L.INFO_ROTORS],
                "wind": info[:, L.INFO_WIND]}
        reason = info[:, L.INFO_REASON]
        measured, reference = np.empty((N, 12)), np.empty((N, 12))
        alive, command_ok = np.ones(N, bool), np.ones(N, bool)
        if stream_metrics is not None:
            stream = metric_stream(sc.params(), dt, **stream_metrics)

    def hooked_reference(k, ref):
        if hooks.reference is None:
            return ref
        out = np.ascontiguousarray(hooks.reference(k, k * dt, ref.copy()), dtype=np.float64)
        rec.record_reference(k, out)
        return out

    compute = 0.0
    rec.record_state(0, rows)
    try:
        for k in range(n_steps + 1):
            if ctrl is not None:
                np.copyto(measured, rows["measured"])
                np.copyto(reference, rows["reference_vector"])
                ref_k = hooked_reference(k, reference)
                t0 = time.perf_counter()
                omega = ctrl.compute(measured, ref_k)
                compute += time.perf_counter() - t0
                att_cmd = getattr(ctrl, "attitude_command", None)
                att_cmd = ctrl.attitude_desired if att_cmd is None else att_cmd
                if stream is not None:
                    stream.add_row(k, alive, rows["position"], ref_k, rows["euler"], att_cmd, omega, reward, command_ok)
                rec.just_done = ~command_ok
                rec.record_command(k, omega, ctrl.attitude_desired, att_cmd, {a: getattr(ctrl, a) for a in attrs})
                if k == n_steps:
                    break
                sent = omega if hooks.command is None else np.ascontiguousarray(hooks.command(k, k * dt, omega),
                                                                                  dtype=np.float64)
                wind = None if hooks.wind is None else hooks.wind(k, k * dt)
                if wind is not None:
                    sc.set_mean_wind(wind)
                _rotor_actions(sent, sc.nominal, rec.running, action)
                sc.step_fused(action)
                n_running, ended = _book_step(k, reason, sc.max_steps, rec.running, alive, command_ok, rec.termination)
                rec.record_row(k + 1, rows, reward, alive)
                if not n_running:  # the last row: the final states, no commands
                    ref_last = hooked_reference(k + 1, rows["reference_vector"])
                    if stream is not None:
                        stream.add_row(k + 1, alive, rows["position"], ref_last, rows["euler"], att_cmd, omega, reward,
                                       command_ok)
                    break
                if ended:
                    ctrl.reset(~command_ok)  # a finished env's later episodes are not recorded
                    sc.retire(rec.running)
            else:
                t0 = time.perf_counter()
                raw = entrant(obs)
                compute += time.perf_counter() - t0
                step_action = np.clip(np.asarray(raw, dtype=np.float64), -1.0, 1.0)
                for v, sl in zip(sc.venvs, sc.slices):
                    _action_to_omega(v, v.batch.applied_actions(step_action[sl]), omega[sl])
                rec.record_command(k, omega)
                if k == n_steps:
                    break
                obs, rew, term, trunc, step_info = sc.step(step_action, rec.running)
                rec.after_step(k, rew, term, trunc, step_info)
                if not rec.running.any():
                    break
    finally:
        for ref in patched:
            del ref.compute  # back to the class's method
    compute_time = (compute + ref_time[0]) / (n_steps + 1)
    records = None if stream is None else _streamed_records(stream, rec.termination)
    return records, rec.result(dt, compute_time)


def _streamed_records(stream, termination) -> list:
    """The per-episode records of a :class:`quad_gym.metrics.MetricStream`, keyed like :func:`episode_record`'s."""
    records = []
    for n in range(termination.shape[0]):
        m = stream.result(n, bool(termination[n]))
        m["termination"] = K.REASONS[int(termination[n])]
        m["steps"], m["return"] = m.pop("steps"), m.pop("return")
        records.append(m)
    return records


def _action_to_omega(venv, a, out):
    """The rotor speeds the env applies for applied actions ``a`` (clipped and low-passed,
    ``QuadBatch.applied_actions``; its action map, vectorised)."""
    batch, cfg = venv.batch, venv.config
    nominal = batch.nominal
    lo, hi = nominal[:, P_OMEGA_MIN][:, None], nominal[:, P_OMEGA_MAX][:, None]
    if batch.mode == K.MODE_ROTORS:
        out[:] = lo + 0.5 * (a + 1.0) * (hi - lo)
    elif batch.mode == K.MODE_RESIDUAL:
        out[:] = batch.base_cmd + 0.5 * (hi - lo) * cfg.residual_scale * a
    elif batch.mode == K.MODE_RESIDUAL_ACCEL:  # the controller's command for the shaped reference
        out[:] = batch.accel_residual_command(a, peek=True)
    else:  # wrench and rates: the env's own map ("rates" reads the measured body rates of this step's observation)
        rates = batch.obs[:, L.OBS_RATES].astype(np.float64) * L.OBS_RATE_SCALE
        actions_to_omegas(np.ascontiguousarray(a, dtype=np.float64), batch.mode, batch.base_cmd, batch.limits,
                          nominal, rates, out)


# ---------------------------------------------------------------------------------------
# Per-episode records and the runner
# ---------------------------------------------------------------------------------------
def episode_record(r: Rollout, n: int, *, skip: float = 0.0, bound: float = math.inf, task=None,
                   waypoint_tolerance: float | None = None, steady_after: float | None = None) -> dict:
    """Metrics of episode ``n`` of ``r`` (:func:`quad_gym.metrics.episode_metrics`): the
    commands are clipped to the plant's limits (what the env applies; NaN stays NaN);
    ``task`` and ``waypoint_tolerance`` add the waypoints reached (and make them part of
    success); ``termination`` names the reason the episode ended early; ``steps`` and
    ``return`` are the episode's length and sum of rewards."""
    ep = r.episode(n)
    plant = Vehicle.from_array(r.params_true[n])
    lo, hi = plant.omega_min, plant.omega_max
    omega = np.clip(ep["omega_cmd"], lo, hi)
    pos = ep["measured"][:, L.MEAS_POS]
    m = M.episode_metrics(ep["t"], pos, ep["reference"][:, L.REF_POS], ep["measured"][:, L.MEAS_EULER], omega=omega,
                          omega_limits=(lo, hi), omega_hover=plant.hover_omega, terminated=bool(r.termination[n]),
                          skip=skip, bound=bound, reference=ep["reference"], attitude_command=ep["attitude_command"],
                          g=plant.g, steady_after=steady_after)
    m["termination"] = K.REASONS[int(r.termination[n])]
    m["steps"] = len(ep["t"]) - 1
    m["return"] = float(np.sum(ep["reward"][1:]))
    if waypoint_tolerance is not None:
        reached, total, closest = M.waypoints_reached(ep["t"], pos, task, waypoint_tolerance)
        m["waypoints_reached"] = int(reached)
        m["waypoints_total"] = int(total)
        m["waypoint_closest"] = [round(c, 6) if math.isfinite(c) else None for c in closest]
        m["success"] = bool(m["success"] and reached == total)
    return m


@dataclass
class Episodes:
    """What :func:`run_episodes` returns: ``records[i]`` are the metrics of the episode
    flown with seed ``seeds[i]`` (:func:`episode_record`); ``rollout`` holds the time series
    when ``traces=True`` (else None); ``compute_time`` is seconds per control step for the
    whole batch (controller call, or policy plus reference controller)."""

    records: list
    seeds: list
    rollout: Rollout | None
    compute_time: float


def run_episodes(entrant, env_kwargs, seeds, *, traces: bool | tuple = False, initial_state=None, skip: float = 0.0,
                 bound: float = math.inf, waypoint_tolerance: float | None = None, controller_kwargs=None,
                 record_attrs=("diag",), steady_after: float | None = None, streaming: bool = False, metrics=None,
                 hooks: Hooks | None = None) -> Episodes:
    """Fly ``entrant`` (see the module docstring) for one episode per seed, as one batch.

    ``env_kwargs``: ``QuadAGDI-v0`` keyword arguments (a controller always flies
    ``action_mode="rotors"``), or a list of them with ``seeds`` a list of seed lists (one
    per scenario, flown side by side). Metrics over ``t >= skip``; success needs max
    position error <= ``bound`` and, with ``waypoint_tolerance``, every waypoint reached
    (on the ``waypoints`` scenarios).
    ``traces=True`` keeps the full time series (and the controller attributes named in
    ``record_attrs``, e.g. AGDI's ``diag``) in ``Episodes.rollout``; without it only what
    the metrics read is kept and the loop stops when the last episode ends; a tuple of
    series names (from ``ALL_SERIES``, e.g. ``("measured",)``) keeps those in
    ``Episodes.rollout`` (the others are placeholder rows).
    ``steady_after`` adds the records' ``chatter_steady`` (chatter after that time).
    ``streaming=True`` (a controller, no traces, no waypoints): each step's metric terms are
    summed as the batch flies (:func:`_fly`, :class:`quad_gym.metrics.MetricStream`),
    no time series is kept; the records equal the default ones to ~1e-15 relative, at a
    fraction of the memory and time (what the tuners use); ``metrics`` (record keys, :attr:`MetricStream.KEYS`) then
    limits them to those (the others' terms are not computed; None: all).
    ``hooks`` (a controller only, :class:`Hooks`): per-step overrides of the reference, the rotor
    command sent and the mean wind, for what the env's options cannot express.
    """
    groups = [env_kwargs] if isinstance(env_kwargs, dict) else list(env_kwargs)
    seed_groups = [list(seeds)] if isinstance(env_kwargs, dict) else [list(s) for s in seeds]
    flat_seeds = [int(s) for ss in seed_groups for s in ss]

    def tasks():  # (validating a config costs milliseconds: only when needed)
        return [EnvConfig(**kw).task for kw in groups]

    waypoints = waypoint_tolerance is not None and any(task.name == "waypoints" for task in tasks())
    some = () if isinstance(traces, bool) else tuple(traces)  # the names of the series to keep
    if some and not set(some) <= set(ALL_SERIES):
        raise ValueError(f"traces must be True, False or names from {ALL_SERIES}, got {sorted(set(some) - set(ALL_SERIES))}")
    if streaming and traces is not True and not waypoints and is_controller(entrant):
        # Metrics streamed as the batch flies (quad_gym.metrics.MetricStream); only the series in ``some`` kept.
        records, r = _fly(entrant, env_kwargs, seeds, series=some, initial_state=initial_state,
                          controller_kwargs=controller_kwargs, controller=True, hooks=hooks,
                          stream_metrics=dict(skip=skip, bound=bound, steady_after=steady_after, keys=metrics))
        return Episodes(records=records, seeds=flat_seeds, rollout=r if some else None, compute_time=r.compute_time)
    full = traces is True
    _, r = _fly(entrant, env_kwargs, seeds, series=ALL_SERIES if full else tuple(dict.fromkeys(METRIC_SERIES + some)),
                initial_state=initial_state, controller_kwargs=controller_kwargs,
                record_attrs=record_attrs if full else (), hooks=hooks)
    records, n = [], 0
    for task, ss in zip(tasks(), seed_groups):
        tol = waypoint_tolerance if task.name == "waypoints" else None  # only a waypoints task has waypoints
        for _ in ss:
            records.append(episode_record(r, n, skip=skip, bound=bound, task=task, waypoint_tolerance=tol,
                                          steady_after=steady_after))
            n += 1
    return Episodes(records=records, seeds=flat_seeds, rollout=r if traces else None, compute_time=r.compute_time)


def rollout(controller="agdi", num_envs: int = 1, seed=0, controller_kwargs=None, record: bool = True,
            record_attrs=("diag",), initial_state=None, **env_kwargs) -> Rollout:
    """Time series of ``num_envs`` episodes of a controller (a registered name, a class or
    factory ``f(vehicle=, dt=, num_envs=)``, or an instance; env ``i`` seeded ``seed + i``,
    or ``seed[i]`` for a list). ``env_kwargs`` are ``QuadAGDI-v0`` keyword arguments
    (``action_mode`` is forced to ``"rotors"``); controller attributes named in
    ``record_attrs`` (per-env arrays, e.g. AGDI's ``diag``) are recorded into ``extras``.
    ``record=False`` keeps only the episode ends (and stops when the last one ends)."""
    seeds = [int(s) for s in seed] if isinstance(seed, (list, tuple, np.ndarray)) else \
        [int(seed) + i for i in range(num_envs)]
    if len(seeds) != num_envs:
        raise ValueError(f"seed: a list needs num_envs={num_envs} seeds, got {len(seeds)}")
    return _fly(controller, env_kwargs, seeds, series=ALL_SERIES if record else (), initial_state=initial_state,
                controller_kwargs=controller_kwargs, record_attrs=record_attrs if record else (), controller=True)[1]


def fly_side_by_side(entrant, env_kwargs: list, seeds: list, *, controller: bool) -> Rollout:
    """Full time series of groups of episodes flown as one batch: ``env_kwargs[g]`` with the seeds
    ``seeds[g]`` (a list per group; every group on the same vehicle and control rate), by a
    controller (``controller=True``: a name, class, factory or instance) or an ``act(obs)`` policy.
    Episode ``n`` of group ``g`` is column ``sum(len(seeds[:g])) + n``, bit for bit what it would be
    flown alone (the bench's lag check flies the same seeds twice this way)."""
    return _fly(entrant, list(env_kwargs), [list(s) for s in seeds], series=ALL_SERIES, controller=controller)[1]


def policy_rollout(act, seeds, env_kwargs: dict, initial_state=None) -> Rollout:
    """Time series of one episode per seed with ``act(obs (N, d) float32) -> actions (N, 4)``,
    laid out exactly like the controllers' (``attitude_*`` are NaN: a policy commands no
    attitude)."""
    return _fly(act, env_kwargs, seeds, series=ALL_SERIES, initial_state=initial_state, controller=False)[1]
