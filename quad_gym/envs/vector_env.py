"""``QuadAGDIVectorEnv``: N quadrotors stepped together by the same kernel as the single env.

``gym.make_vec("QuadAGDI-v0", num_envs=N, vectorization_mode="vector_entry_point", ...)``
returns it; it takes the same keyword arguments as ``QuadAGDI-v0``.

* Autoreset: **same-step** (``metadata["autoreset_mode"] = AutoresetMode.SAME_STEP``):
  when env ``i`` terminates or truncates, the returned ``obs[i]`` is already the first
  observation of its next episode, and ``infos["final_obs"][i]`` /
  ``infos["final_info"]`` (with masks ``"_final_obs"``, ``"_final_info"``) hold the last
  observation and info of the finished one — Gymnasium's documented format, and exactly
  what stable-baselines3 expects (see ``train/vec_env.py``).
* Seeding: ``reset(seed=s)`` seeds env ``i`` with ``s + i`` (a list gives one seed per
  env), so env ``i`` replays ``QuadAGDI-v0`` reset with seed ``s + i`` bit for bit,
  including its autoresets, parameter draws and wind.
* Infos: a dict of arrays over the batch (``position`` (N, 3), ``termination`` (N,)
  reason codes into ``quad_gym.envs.kernel.REASONS``, ...), the vector form of the
  single env's info; ``params_true`` (N, NUM_FIELDS) holds the plant parameters of the episodes
  that began at this call (all envs at ``reset``, the autoreset ones in ``step``, masked by
  ``"_params_true"``), columns in ``quad_gym.vehicle.PARAM_NAMES``.
* A non-finite action raises ``ValueError`` naming the env index, before any env moves.
"""

from __future__ import annotations

import sys

import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from . import kernel as K
from .batch import EnvConfig, QuadBatch
from ..vehicle import NUM_FIELDS

__all__ = ["QuadAGDIVectorEnv"]


class _CopyPool:
    """``copy(src)``: like ``src.copy()``, but into a recycled buffer when one is free.

    A buffer is reused only when nothing outside the pool references it any more (every
    array, view and dict returned with it has been dropped), so no returned array ever
    changes under a caller; otherwise a new one is allocated. At N = 4096 this saves
    allocating (and page-faulting) megabytes per step. Off where reference counts are not
    reliable (no ``sys.getrefcount``, or a free-threaded build).
    """

    def __init__(self, size: int = 4):
        gil = getattr(sys, "_is_gil_enabled", lambda: True)()
        self._size = size if (hasattr(sys, "getrefcount") and gil) else 0
        self._bufs = []
        probe = [np.empty(0)]
        self._free = sys.getrefcount(probe[0]) if self._size else 0  # count of an unreferenced entry

    def copy(self, src: np.ndarray) -> np.ndarray:
        bufs = self._bufs
        for k in range(len(bufs)):
            if sys.getrefcount(bufs[k]) <= self._free:
                np.copyto(bufs[k], src)
                return bufs[k]
        out = src.copy()
        if self._size:
            if len(bufs) >= self._size:
                del bufs[0]  # all in use: forget the oldest (its holder keeps it)
            bufs.append(out)
        return out


class QuadAGDIVectorEnv(VectorEnv):
    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(self, num_envs: int = 1, render_mode: str | None = None, **kwargs):
        if isinstance(num_envs, bool) or int(num_envs) != num_envs or num_envs < 1:
            raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        if render_mode is not None:
            raise ValueError("QuadAGDIVectorEnv does not render; use QuadAGDI-v0 with render_mode for videos")
        self.num_envs = int(num_envs)
        self.config = EnvConfig(**kwargs)
        self._batch = QuadBatch(self.config, self.num_envs)
        self.single_action_space = spaces.Box(-1.0, 1.0, (4,), dtype=np.float32)
        self.single_observation_space = spaces.Box(-K.OBS_LIMIT, K.OBS_LIMIT, (self._batch.obs_size,), dtype=np.float32)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.render_mode = None
        self._rngs = [np.random.default_rng() for _ in range(self.num_envs)]
        self._actions = np.zeros((self.num_envs, 4))
        self._obs_pool, self._info_pool = _CopyPool(), _CopyPool()

    @property
    def batch(self) -> QuadBatch:
        return self._batch

    def reset(self, *, seed=None, options=None):
        n = self.num_envs
        if seed is not None:
            seeds = [seed + i for i in range(n)] if isinstance(seed, (int, np.integer)) else list(seed)
            if len(seeds) != n:
                raise ValueError(f"seed must be an int or a list of {n} seeds, got {len(seeds)} seeds")
            self._rngs = [np.random.default_rng(s) for s in seeds]
        options = options or {}
        unknown = set(options) - {"initial_state"}
        if unknown:
            raise ValueError(f"reset options: unknown keys {sorted(unknown)}; allowed: ['initial_state']")
        for i in range(n):
            self._batch.reset_env(i, self._rngs[i], options.get("initial_state"))
        self._batch.refresh_reference_command(np.ones(n, dtype=np.bool_))
        infos = self._infos()
        infos["params_true"] = self._batch.params[:, :NUM_FIELDS].copy()
        infos["_params_true"] = np.ones(n, dtype=np.bool_)
        return self._batch.obs.copy(), infos

    def step(self, actions):
        b = self._batch
        actions = np.asarray(actions)
        if actions.shape != (self.num_envs, 4):
            raise ValueError(f"actions must have shape ({self.num_envs}, 4), got {actions.shape}")
        self._actions[:] = actions
        bad = b.step(self._actions)
        if bad >= 0:
            raise ValueError(
                f"actions[{bad}] must be finite (no NaN or inf), got {actions[bad].tolist()}; no env was stepped"
            )
        terminated = b.terminated.copy()
        truncated = ~terminated & (b.steps >= b.max_steps)
        rewards = b.reward.copy()
        done = terminated | truncated
        # Every env's next reference-controller command (residual mode), computed at the
        # state just reached, so a finished episode's final observation is complete.
        b.refresh_reference_command()
        if not done.any():
            infos = self._infos()
        else:
            idx = np.flatnonzero(done)
            final_obs = np.empty(self.num_envs, dtype=object)
            for i in idx:
                final_obs[i] = b.obs[i].copy()
            final_info = self._infos()
            for i in idx:
                b.reset_env(int(i), self._rngs[i])
            # The new episodes' first infos replace the finished ones in the top level:
            # reset_env(i) rewrites only row i of the info array, so one copy taken now
            # holds them and every other env's infos of this step.
            infos = self._infos()
            infos["final_obs"] = final_obs
            infos["_final_obs"] = done.copy()
            infos["final_info"] = final_info
            infos["_final_info"] = done.copy()
            infos["params_true"] = b.params[:, :NUM_FIELDS].copy()
            infos["_params_true"] = done.copy()
            b.refresh_reference_command(reset_mask=done, only=done)
        return self._obs_pool.copy(b.obs), rewards, terminated, truncated, infos

    def _infos(self) -> dict:
        row = self._info_pool.copy(self._batch.info)
        return {
            "position": row[:, 0:3],
            "velocity": row[:, 3:6],
            "euler": row[:, 6:9],
            "body_rates": row[:, 9:12],
            "rotor_speeds": row[:, 12:16],
            "reference_vector": row[:, 16:28],
            "wind": row[:, 28:31],
            "time": row[:, 31],
            "termination": row[:, 32].astype(np.int64),
            "tilt": row[:, 33],
            "measured": row[:, 0:12],
        }

    def close_extras(self, **kwargs):
        pass


assert K.INFO_SIZE == 34
