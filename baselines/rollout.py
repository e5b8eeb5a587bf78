"""Closed-loop rollouts of a controller on the batched env: one episode per env.

The controller acts through the env exactly as a policy would (``action_mode="rotors"``,
its rotor speeds mapped to actions), seeing only ``info["measured"]`` and
``info["reference_vector"]`` and the nominal vehicle. Recording stops for an env when its
episode ends, so every env contributes exactly one episode.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from quad_gym import plugins
from quad_gym.envs import kernel as K
from quad_gym.envs.vector_env import QuadAGDIVectorEnv

__all__ = ["Rollout", "EpisodeRecorder", "rollout", "policy_rollout", "make_controller", "controller_names",
           "controller_class"]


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


@dataclass
class Rollout:
    """Time series of N episodes, arrays shaped (T, N, ...); ``alive[t, n]`` is True while
    env n's episode was running at step t (the first row is the reset state)."""

    t: np.ndarray
    measured: np.ndarray
    reference: np.ndarray
    omega_cmd: np.ndarray
    rotor_speeds: np.ndarray
    wind: np.ndarray
    attitude_desired: np.ndarray
    reward: np.ndarray
    alive: np.ndarray
    termination: np.ndarray  # (N,) reason codes (kernel.REASONS)
    params_true: np.ndarray  # (N, NUM_PARAMS)
    compute_time: float  # seconds per controller call (whole batch)
    extras: dict = field(default_factory=dict)

    @property
    def terminated(self) -> np.ndarray:
        return self.termination != 0

    def episode(self, n: int) -> dict:
        """The series of env ``n`` cut at its last alive step."""
        last = int(np.flatnonzero(self.alive[:, n]).max()) + 1
        return {k: v[:last, n] for k, v in (
            ("t", np.broadcast_to(self.t[:, None], self.alive.shape)), ("measured", self.measured),
            ("reference", self.reference), ("omega_cmd", self.omega_cmd), ("rotor_speeds", self.rotor_speeds),
            ("wind", self.wind), ("attitude_desired", self.attitude_desired), ("reward", self.reward))}


class EpisodeRecorder:
    """One episode per env, recorded from a same-step-autoreset vector env.

    Row ``k`` holds the state after ``k`` steps. When env ``n`` ends at step ``k``, row
    ``k`` shows its *final* state (from ``final_info``), its command row ``k`` is NaN (the
    command computed there is for the next, discarded episode) and later rows are NaN.
    Used by :func:`rollout` (controllers) and the benchmark's policy runner.
    """

    def __init__(self, num_envs: int, n_steps: int, params_true: np.ndarray, record: bool = True):
        self.n_steps = n_steps
        T = n_steps + 1 if record else 1
        self.record = record
        self.rec = {
            "measured": np.zeros((T, num_envs, 12)),
            "reference": np.zeros((T, num_envs, 12)),
            "omega_cmd": np.zeros((T, num_envs, 4)),
            "rotor_speeds": np.zeros((T, num_envs, 4)),
            "wind": np.zeros((T, num_envs, 3)),
            "attitude_desired": np.full((T, num_envs, 3), np.nan),
            "reward": np.zeros((T, num_envs)),
        }
        self.alive = np.zeros((n_steps + 1, num_envs), dtype=bool)
        self.alive[0] = True
        self.running = np.ones(num_envs, dtype=bool)
        self.just_done = np.zeros(num_envs, dtype=bool)
        self.termination = np.zeros(num_envs, dtype=np.int64)
        self.params_true = params_true.copy()

    def record_state(self, k, src, rows=slice(None)):
        if not self.record:
            return
        rec = self.rec
        rec["measured"][k, rows] = src["measured"][rows]
        rec["reference"][k, rows] = src["reference_vector"][rows]
        rec["rotor_speeds"][k, rows] = src["rotor_speeds"][rows]
        rec["wind"][k, rows] = src["wind"][rows]

    def record_command(self, k, omega, attitude_desired=None):
        if not self.record:
            return
        self.rec["omega_cmd"][k] = omega
        self.rec["omega_cmd"][k, self.just_done] = np.nan
        if attitude_desired is not None:
            self.rec["attitude_desired"][k] = attitude_desired
            self.rec["attitude_desired"][k, self.just_done] = np.nan

    def after_step(self, k, reward, term, trunc, info) -> np.ndarray:
        """Book the result of step ``k`` -> ``k + 1``; returns the envs that just ended."""
        done = term | trunc
        self.just_done = self.running & done
        for n in np.flatnonzero(self.running & term):
            self.termination[n] = int(info["final_info"]["termination"][n])
        self.record_state(k + 1, info)
        if self.just_done.any():
            self.record_state(k + 1, info["final_info"], self.just_done)
        if self.record:
            self.rec["reward"][k + 1] = reward
        self.alive[k + 1] = self.running
        self.running &= ~done
        return done

    def result(self, dt, compute_time, extras=None) -> Rollout:
        if self.record:
            for key in self.rec:
                self.rec[key][~self.alive] = np.nan
        t = np.arange(self.n_steps + 1) * dt
        return Rollout(t=t, alive=self.alive, termination=self.termination, params_true=self.params_true,
                       compute_time=compute_time, extras=extras or {}, **self.rec)


def rollout(controller="agdi", num_envs: int = 1, seed: int = 0, controller_kwargs=None, record: bool = True,
            record_attrs=("diag",), **env_kwargs) -> Rollout:
    """Fly ``num_envs`` episodes (env ``i`` seeded ``seed + i``) with ``controller``.

    ``env_kwargs`` are ``QuadAGDI-v0`` keyword arguments (task, wind, randomize, ...);
    ``action_mode`` is forced to ``"rotors"``. Controller attributes named in
    ``record_attrs`` (per-env arrays, e.g. AGDI's ``diag``) are recorded into ``extras``
    when the controller has them.
    """
    env_kwargs = dict(env_kwargs)
    env_kwargs["action_mode"] = "rotors"
    venv = QuadAGDIVectorEnv(num_envs=num_envs, autoreset_mode="SameStep", **env_kwargs)
    cfg = venv.config
    ctrl = make_controller(controller, cfg.vehicle, cfg.dt, num_envs, **(controller_kwargs or {}))
    n_steps = cfg.max_steps
    obs, info = venv.reset(seed=seed)
    ctrl.reset()
    nominal = venv.batch.nominal
    action = np.zeros((num_envs, 4))
    rec = EpisodeRecorder(num_envs, n_steps, venv.batch.params, record)
    attrs = [a for a in record_attrs if record and isinstance(getattr(ctrl, a, None), np.ndarray)]
    extras = {a: np.zeros((n_steps + 1,) + getattr(ctrl, a).shape) for a in attrs}
    compute = 0.0
    rec.record_state(0, info)
    for k in range(n_steps + 1):
        measured = np.ascontiguousarray(info["measured"])
        ref = np.ascontiguousarray(info["reference_vector"])
        t0 = time.perf_counter()
        omega = ctrl.compute(measured, ref)
        compute += time.perf_counter() - t0
        rec.record_command(k, omega, ctrl.attitude_desired)
        for a in attrs:
            extras[a][k] = getattr(ctrl, a)
        if k == n_steps:
            break
        K.omega_to_rotor_action(omega, nominal, action)
        obs, reward, term, trunc, info = venv.step(action)
        done = rec.after_step(k, reward, term, trunc, info)
        if not record and not rec.running.any():
            break
        if done.any():
            ctrl.reset(done)
    return rec.result(cfg.dt, compute / (n_steps + 1), extras)


def policy_rollout(act, seeds, env_kwargs: dict):
    """Fly one episode per seed with ``act(obs (N, d) float32) -> actions (N, 4)`` on the
    batched env; returns a :class:`Rollout` laid out exactly like the
    controllers' (row k = state k and the rotor command computed from it; an env stops
    recording when its first episode ends; ``attitude_desired`` is NaN: a policy
    commands no attitude)."""
    from quad_gym.vehicle import P_OMEGA_MAX, P_OMEGA_MIN

    seeds = [int(s) for s in seeds]
    num_envs = len(seeds)
    venv = QuadAGDIVectorEnv(num_envs=num_envs, autoreset_mode="SameStep", **env_kwargs)
    cfg, batch = venv.config, venv.batch
    ref_time = [0.0]
    if batch.controller is not None:  # residual mode: time the reference controller too
        ctrl = batch.controller
        inner = ctrl.compute

        def timed(measured, reference):
            t0 = time.perf_counter()
            out = inner(measured, reference)
            ref_time[0] += time.perf_counter() - t0
            return out

        ctrl.compute = timed
    obs, info = venv.reset(seed=seeds)
    n_steps = cfg.max_steps
    nominal = batch.nominal
    lo, hi = nominal[:, P_OMEGA_MIN][:, None], nominal[:, P_OMEGA_MAX][:, None]
    mode = batch.mode
    T = n_steps + 1
    rec = EpisodeRecorder(num_envs, n_steps, batch.params)
    compute = 0.0
    omega = np.zeros((num_envs, 4))
    rec.record_state(0, info)
    for k in range(T):
        t0 = time.perf_counter()
        action = act(obs)
        compute += time.perf_counter() - t0
        a = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        if mode == K.MODE_ROTORS:
            omega[:] = lo + 0.5 * (a + 1.0) * (hi - lo)
        elif mode == K.MODE_RESIDUAL:
            omega[:] = batch.base_cmd + 0.5 * (hi - lo) * cfg.residual_scale * a
        else:
            for n in range(num_envs):
                K.action_to_omega(a[n], mode, batch.base_cmd[n], cfg.residual_scale, nominal[n], omega[n])
        rec.record_command(k, omega)
        if k == n_steps:
            break
        obs, reward, term, trunc, info = venv.step(a)
        rec.after_step(k, reward, term, trunc, info)
    return rec.result(cfg.dt, (compute + ref_time[0]) / T)
