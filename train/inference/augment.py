"""Optional observations for learned policies: the bounded integral of the position error, and
the fine tracking error.

A memoryless policy ``a = pi(obs)`` cannot remove a steady offset (a waypoint hold under a
parameter error, a steady wind): it has no integral action. ``TrainConfig.obs_error_integral
= B`` (m s, 0 = off) appends three entries to the env observation:

    I_0 = 0 at every episode start,  I_k = clip(I_{k-1} + dt * e_k, -B, B),  obs += I_k / B

where ``e_k = p - p_ref`` (m, world frame) is read from the observation itself
(``quad_gym.envs.layout.OBS_POS_ERR``, scaled by ``1 / OBS_POS_SCALE``) and ``dt`` is the control period. Clipping is
the anti-windup: the entry stays in [-1, 1] and forgets what lies beyond the bound. The
integral is computed in float64 and appended as float32.

``TrainConfig.obs_fine_error = s`` (m, 0 = off) appends six more, after the integral if both are on:

    obs += tanh((p - p_ref) / s), tanh((v - v_ref) / (s per second))

The env scales the position error by 1/2 m so that metres of error fit the observation; after
the training normalisation a centimetre is then ~0.01 of a unit, and a policy whose training
errors are decimetres resolves centimetres poorly. These entries are linear, with slope one per
``s``, inside ``+-s`` and saturate beyond: a steep channel for the errors that decide precision.
They are memoryless (computed from the observation alone).

One definition, :class:`ObsAugmenter`, serves both places that must agree bit for bit:

* training: :class:`train.vec_env.ErrorIntegralVecEnv`, an SB3 ``VecEnvWrapper`` directly on the batched
  env (it resets the integral of every env that autoresets and completes the
  ``terminal_observation``);
* flying (``train.evaluate``, the benchmark's policy runner, ``LearnedPolicy.actor()``):
  :class:`IntegralActor` (any augmenter, despite its name) wraps ``act(policy_obs)`` into ``act(env_obs)``. It keeps the
  state between calls, so one actor flies one batch of episodes from their reset (the
  runners do: one episode per env, a fresh actor per rollout); ``reset()`` starts over.
"""

from __future__ import annotations

import numpy as np

from quad_gym.envs.layout import OBS_POS_ERR, OBS_POS_SCALE, OBS_VEL_ERR, OBS_VEL_SCALE
from quad_gym.envs.batch import EnvConfig

__all__ = ["ErrorIntegral", "ObsAugmenter", "IntegralActor", "INTEGRAL_SIZE", "FINE_SIZE",
           "augmenter_spec", "fine_error", "wrap_actor", "observation_size"]

INTEGRAL_SIZE = 3
FINE_SIZE = 6


class ErrorIntegral:
    """The per-env integral state (N, 3) in m s, bounded by ``bound``."""

    def __init__(self, bound: float, dt: float):
        if not (isinstance(bound, (int, float)) and np.isfinite(bound) and bound > 0):
            raise ValueError(f"obs_error_integral bound must be a number > 0 (m s), got {bound!r}")
        if not (isinstance(dt, (int, float)) and np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a number > 0 (s), got {dt!r}")
        self.bound, self.dt = float(bound), float(dt)
        self.value: np.ndarray | None = None

    def reset(self, num_envs: int, mask=None) -> None:
        """Zero the integral of every env (``mask`` None) or of the envs where ``mask`` is True."""
        if mask is None or self.value is None or len(self.value) != num_envs:
            self.value = np.zeros((num_envs, INTEGRAL_SIZE))
        else:
            self.value[np.asarray(mask, dtype=bool)] = 0.0

    def advance(self, obs, value=None) -> np.ndarray:
        """``clip(value + dt * e(obs))`` (``value``: the current state); does not store it."""
        v = self.value if value is None else value
        e = np.asarray(obs, dtype=np.float64)[..., OBS_POS_ERR] * OBS_POS_SCALE
        return np.clip(v + self.dt * e, -self.bound, self.bound)

    def augment(self, obs, value=None) -> np.ndarray:
        """``obs`` with ``value / bound`` appended (float32)."""
        v = self.value if value is None else value
        obs = np.asarray(obs, dtype=np.float32)
        return np.concatenate([obs, (v / self.bound).astype(np.float32)], axis=-1)


def fine_error(obs, scale: float) -> np.ndarray:
    """``tanh(e_p / scale), tanh(e_v / scale)`` (N, 6) float32 from env observations (N, D)."""
    obs = np.asarray(obs, dtype=np.float64)
    e = np.concatenate([obs[..., OBS_POS_ERR] * OBS_POS_SCALE, obs[..., OBS_VEL_ERR] * OBS_VEL_SCALE], axis=-1)
    return np.tanh(e / scale).astype(np.float32)


class ObsAugmenter:
    """The entries a spec appends: the error integral (stateful) then the fine error (memoryless)."""

    def __init__(self, spec: dict):
        bound = float(spec.get("error_integral") or 0.0)
        self.integral = ErrorIntegral(bound, spec["dt"]) if bound > 0 else None
        self.fine = spec.get("fine_error") or 0.0
        if not (isinstance(self.fine, (int, float)) and np.isfinite(self.fine) and self.fine >= 0):
            raise ValueError(f"obs_fine_error must be a number >= 0 (m), got {self.fine!r}")
        if self.integral is None and not self.fine:
            raise ValueError("an observation augmenter needs obs_error_integral > 0 or obs_fine_error > 0")
        self.size = (INTEGRAL_SIZE if self.integral else 0) + (FINE_SIZE if self.fine else 0)

    @property
    def value(self):
        return None if self.integral is None else self.integral.value

    @value.setter
    def value(self, v) -> None:
        if self.integral is not None:
            self.integral.value = v

    def reset(self, num_envs: int, mask=None) -> None:
        if self.integral is not None:
            self.integral.reset(num_envs, mask)

    def advance(self, obs, value=None):
        """The next integral state (None without an integral); does not store it."""
        return None if self.integral is None else self.integral.advance(obs, value)

    def augment(self, obs, value=None) -> np.ndarray:
        """``obs`` with the integral ``value`` (default: the current state) and the fine error appended."""
        out = np.asarray(obs, dtype=np.float32)
        if self.integral is not None:
            out = self.integral.augment(out, value)
        if self.fine:
            out = np.concatenate([out, fine_error(obs, self.fine)], axis=-1)
        return out


def augmenter_spec(config) -> dict | None:
    """``{"error_integral": bound, "dt": s}`` (plus ``"fine_error": scale`` with ``obs_fine_error``)
    for a :class:`~train.config.TrainConfig` that asks for an extra observation, else None (the
    env observation as it is). JSON-ready: the benchmark ships it to its workers with the policy."""
    bound = float(getattr(config, "obs_error_integral", 0.0) or 0.0)
    fine = float(getattr(config, "obs_fine_error", 0.0) or 0.0)
    if bound <= 0 and fine <= 0:
        return None

    dt = EnvConfig(**config.env_kwargs_list()[0]).dt
    spec = {"error_integral": bound, "dt": float(dt)}
    if fine > 0:
        spec["fine_error"] = fine
    return spec


def observation_size(env_obs_size: int, spec: dict | None) -> int:
    return env_obs_size + (ObsAugmenter(spec).size if spec else 0)


class IntegralActor:
    """``act(policy_obs)`` as ``act(env_obs)``: appends the augmenter's entries, the integral kept
    between calls.

    The first call after construction or :meth:`reset` (or with a new batch size) is taken
    as the episodes' first observation (integral 0), every later call as the next step.
    """

    def __init__(self, act, bound: float, dt: float, fine_error: float = 0.0):
        self.act = act
        self.integral = ObsAugmenter({"error_integral": bound, "dt": dt, "fine_error": fine_error})
        self._started = False

    def reset(self) -> None:
        self._started = False

    def __call__(self, obs):
        obs = np.asarray(obs)
        single = obs.ndim == 1
        obs2 = obs[None, :] if single else obs
        n = obs2.shape[0]
        if not self._started or (self.integral.integral is not None and
                                 (self.integral.value is None or len(self.integral.value) != n)):
            self.integral.reset(n)
            self._started = True
        else:
            self.integral.value = self.integral.advance(obs2)
        out = self.act(self.integral.augment(obs2))
        return out[0] if single else out


def wrap_actor(act, spec: dict | None):
    """``act`` itself when ``spec`` is None, else an :class:`IntegralActor` around it."""
    if not spec:
        return act
    return IntegralActor(act, spec["error_integral"], spec["dt"], spec.get("fine_error", 0.0))
