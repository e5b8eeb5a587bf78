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

from quad_gym.envs import kernel as K
from quad_gym.envs.vector_env import QuadAGDIVectorEnv

__all__ = ["Rollout", "EpisodeRecorder", "rollout", "make_controller", "CONTROLLERS"]

CONTROLLERS = {
    "agdi": "baselines.agdi:AGDI",
    "agdi_paper": "baselines.agdi:AGDIPaper",
    "gdi": "baselines.agdi:GDI",
    "pid": "baselines.pid:PID",
    "se3": "baselines.se3:SE3",
}


def make_controller(name_or_factory, vehicle, dt, num_envs, **kwargs):
    """A controller from a short name (``agdi``, ``gdi``, ``pid``, ``se3``) or a factory."""
    if isinstance(name_or_factory, str):
        import importlib

        if name_or_factory not in CONTROLLERS:
            raise ValueError(f"unknown controller {name_or_factory!r}; allowed: {list(CONTROLLERS)}")
        mod, _, cls = CONTROLLERS[name_or_factory].partition(":")
        factory = getattr(importlib.import_module(mod), cls)
    else:
        factory = name_or_factory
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
    params_true: np.ndarray  # (N, 13)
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
    venv = QuadAGDIVectorEnv(num_envs=num_envs, **env_kwargs)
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
