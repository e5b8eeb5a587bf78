"""``QuadAGDIVectorEnv``: N quadrotors stepped together by the same kernel as the single env.

``gym.make_vec("QuadAGDI-v0", num_envs=N, vectorization_mode="vector_entry_point", ...)``
returns it; it takes the same keyword arguments as ``QuadAGDI-v0``.

* Autoreset: Gymnasium 1.x's three modes, chosen by ``autoreset_mode=`` (an
  ``AutoresetMode`` or its value string) and declared in ``metadata["autoreset_mode"]``
  and the ``autoreset_mode`` attribute:

  - ``NEXT_STEP`` (the default, Gymnasium's): the step that ends env ``i`` returns its last
    observation and info; the next ``step()`` ignores ``actions[i]``, resets env ``i`` and
    returns its first observation with reward 0 and ``terminated = truncated = False``.
    Gymnasium's vector wrappers (``NormalizeObservation``, ``FlattenObservation``, ...) need it.
  - ``SAME_STEP`` (what stable-baselines3 and this project's runners use, see
    ``train/vec_env.py``): when env ``i`` ends, the returned ``obs[i]`` is already the first
    observation of its next episode, and ``infos["final_obs"][i]`` / ``infos["final_info"]``
    (masks ``"_final_obs"``, ``"_final_info"``) hold the last observation and info of the
    finished one.
  - ``DISABLED``: nothing is reset by ``step()``; reset the finished envs with
    ``reset(options={"reset_mask": mask})`` (a bool array of shape (N,)); stepping an env
    that has ended and was not reset raises ``RuntimeError``.

  Every mode gives env ``i`` exactly the episodes of a ``SyncVectorEnv`` of ``QuadAGDI-v0``
  in the same mode (tested bit for bit).
* ``max_episode_steps`` (like ``gym.make``'s ``TimeLimit``): truncate every episode after
  that many steps (besides ``episode_length``); ``make_vec`` passes the registered value.
* Seeding: ``reset(seed=s)`` seeds env ``i`` with ``s + i`` (a list gives one int seed per
  env; seeds are integers in ``[0, 2**63)``, ``quad_gym.envs.batch.SEED_LIMIT``), so env ``i`` replays ``QuadAGDI-v0`` reset with seed
  ``s + i`` bit for bit, including its autoresets, parameter draws and wind. With a
  ``reset_mask`` only the masked envs are reseeded.
* Infos: the single env's schema (:mod:`quad_gym.envs.info`) with the env axis first and
  Gymnasium's ``"_key"`` masks: ``position`` (N, 3), ``termination`` (N,) reason names
  (``str`` objects; ``infos["termination"] == "crash"`` is a mask; ``termination_code``
  the ints), ...;
  ``params_true`` (N, NUM_FIELDS) holds the plant parameters of the episodes that began at
  this call (all envs at ``reset``, the autoreset ones in ``step``, masked by
  ``"_params_true"``; present at every call: zeros when no episode began, else every
  env's current plant), columns in
  ``quad_gym.vehicle.PARAM_NAMES``. ``info_format="numeric"``: numbers only, the same keys
  at every call (``params_true`` every env's current plant, all masks True), as the single
  env in that format gives through Gymnasium's vector envs (:mod:`quad_gym.envs.info`).
* ``threads`` (default 1): the step kernel and the estimator run over that many env ranges
  side by side (:mod:`quad_gym.envs.env_threads`; ranges of at least 256 envs), each env's
  arithmetic unchanged, so the episodes are the same bit for bit at any count (tested).
  Worth it where N is large and cores are free (``python benchmarks/speed.py``).
* A non-finite action raises ``ValueError`` naming the env index, before any env moves.
"""

from __future__ import annotations


import sys

import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from . import layout as L
from .batch import SEED_LIMIT, EnvConfig, QuadBatch, ResetError
from .env_threads import check_threads
from .info import info_views
from .spec_json import JsonSpec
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
        k = self._reusable()
        if k >= 0:
            np.copyto(self._bufs[k], src)
            return self._bufs[k]
        return self._keep(src.copy())

    def _reusable(self) -> int:
        """The index of a buffer nothing outside the pool references, or -1."""
        bufs = self._bufs
        for k in range(len(bufs)):
            if sys.getrefcount(bufs[k]) <= self._free:
                return k
        return -1

    def _keep(self, out: np.ndarray) -> np.ndarray:
        if self._size:
            if len(self._bufs) >= self._size:
                del self._bufs[0]  # all in use: forget the oldest (its holder keeps it)
                self._forget_oldest()
            self._bufs.append(out)
        return out

    def _forget_oldest(self) -> None:
        pass


class _RowsPool(_CopyPool):
    """``take(src, rows)``: an array like ``src`` holding ``src[rows]`` in those rows and 0 in
    the others (what Gymnasium's vector envs hold for the envs a masked key is not about),
    recycled like :class:`_CopyPool`; a reused buffer clears only the rows it held before, so
    the cost is in the rows taken, not in N (``final_info`` of a same-step autoreset)."""

    def __init__(self, size: int = 4):
        super().__init__(size)
        self._rows = []  # per buffer: the rows it holds

    def take(self, src: np.ndarray, rows: np.ndarray) -> np.ndarray:
        k = self._reusable()
        if k >= 0:
            buf = self._bufs[k]
            buf[self._rows[k]] = 0
            buf[rows] = src[rows]
            self._rows[k] = rows
            return buf
        out = np.zeros_like(src)
        out[rows] = src[rows]
        out = self._keep(out)
        if self._size:
            self._rows.append(rows)
        return out

    def _forget_oldest(self) -> None:
        del self._rows[0]


def _autoreset_mode(value) -> AutoresetMode:
    try:
        return AutoresetMode(value)
    except ValueError:
        allowed = [m.value for m in AutoresetMode]
        raise ValueError(f"autoreset_mode must be an AutoresetMode or one of {allowed}, got {value!r}") from None


def _max_episode_steps(value) -> int | None:
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"max_episode_steps must be None or an integer >= 1, got {value!r}")
    return int(value)


def _seed_list(seed, n) -> list[int]:
    """``reset(seed=...)`` as one Python int per env, each in ``[0, SEED_LIMIT)`` (no uint64
    wrap-around: ``seed + i`` past the range is refused, not wrapped)."""
    if isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
        if not 0 <= int(seed) <= SEED_LIMIT - n:
            raise ValueError(f"seed must be an integer in [0, 2**63 - {n}] (env i is seeded seed + i < 2**63) or a "
                             f"list of {n} of them, got {seed!r}")
        return [int(seed) + i for i in range(n)]
    if isinstance(seed, (str, bytes, dict)) or not hasattr(seed, "__len__"):
        raise ValueError(f"seed must be None, an integer >= 0 or a list of {n} of them, got {seed!r}")
    seeds = list(seed)
    if len(seeds) != n:
        raise ValueError(f"seed must be an int or a list of {n} seeds (one per env), got {len(seeds)} seeds")
    for i, s in enumerate(seeds):
        if isinstance(s, bool) or not isinstance(s, (int, np.integer)) or not 0 <= int(s) < SEED_LIMIT:
            raise ValueError(f"seed[{i}] must be an integer in [0, 2**63), got {s!r} (seed=None keeps every env's "
                             "generator)")
    return [int(s) for s in seeds]


def _read_only(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


class QuadAGDIVectorEnv(JsonSpec, VectorEnv):
    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int = 1, render_mode: str | None = None,
                 autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
                 max_episode_steps: int | None = None, threads: int = 1, **kwargs):
        if isinstance(num_envs, bool) or int(num_envs) != num_envs or num_envs < 1:
            raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        if render_mode is not None:
            raise ValueError("QuadAGDIVectorEnv does not render; use QuadAGDI-v0 with render_mode for videos")
        self.num_envs = int(num_envs)
        self.autoreset_mode = _autoreset_mode(autoreset_mode)
        self.metadata = {**type(self).metadata, "autoreset_mode": self.autoreset_mode}
        self.max_episode_steps = _max_episode_steps(max_episode_steps)
        self.config = EnvConfig.from_kwargs(**kwargs)
        self.threads = check_threads(threads)
        self._batch = QuadBatch(self.config, self.num_envs, self.threads)
        self.single_action_space = spaces.Box(-1.0, 1.0, (4,), dtype=np.float32)
        self.single_observation_space = spaces.Box(-L.OBS_LIMIT, L.OBS_LIMIT, (self._batch.obs_size,), dtype=np.float32)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.render_mode = None
        self._rngs = [np.random.default_rng() for _ in range(self.num_envs)]
        self._actions = np.zeros((self.num_envs, 4))
        self._obs_pool, self._info_pool, self._rows_pool = _CopyPool(), _CopyPool(), _RowsPool()
        # Shared read-only masks and the rows of params_true when no episode began.
        self._all_true = _read_only(np.ones(self.num_envs, dtype=np.bool_))
        self._none_began = _read_only(np.zeros(self.num_envs, dtype=np.bool_))
        self._no_params = _read_only(np.zeros((self.num_envs, NUM_FIELDS)))
        # Envs whose episode ended at the last step and that are not reset yet (NEXT_STEP:
        # reset by the next step; DISABLED: by reset(options={"reset_mask": ...})).
        self._ended = np.zeros(self.num_envs, dtype=np.bool_)
        self._needs_reset = True  # before the first reset(), and after a failed autoreset

    @property
    def batch(self) -> QuadBatch:
        return self._batch

    def reset(self, *, seed=None, options=None):
        n = self.num_envs
        seeds = None if seed is None else _seed_list(seed, n)
        options = dict(options or {})
        mask = options.pop("reset_mask", None)
        unknown = set(options) - {"initial_state"}
        if unknown:
            raise ValueError(f"reset options: unknown keys {sorted(unknown)}; allowed: ['initial_state', 'reset_mask']")
        if mask is None:
            mask = np.ones(n, dtype=np.bool_)
        else:
            mask = np.asarray(mask)
            if mask.shape != (n,) or mask.dtype != np.bool_ or not mask.any():
                raise ValueError(f"options['reset_mask'] must be a bool array of shape ({n},) with at least one True, "
                                 f"got {mask!r}")
            if self._needs_reset and not mask.all():
                raise ValueError("options['reset_mask']: the first reset() (or the one after a failed autoreset) "
                                 "must reset every env")
        initial_state = options.get("initial_state")
        QuadBatch.validate_initial_state(initial_state, self.config.vehicle.omega_max)
        if seeds is not None:
            for i in np.flatnonzero(mask):
                self._rngs[i] = np.random.default_rng(seeds[i])
        idx = np.flatnonzero(mask)
        self._batch.reset_envs(idx, [self._rngs[i] for i in idx], initial_state)
        self._batch.refresh_reference_command(mask, only=None if mask.all() else mask)
        self._ended[mask] = False
        self._needs_reset = False
        return self._batch.obs.copy(), self._infos(began=mask)

    def step(self, actions):
        if self._needs_reset:
            raise RuntimeError("QuadAGDIVectorEnv.step() called before reset() (or after an autoreset failed)")
        b = self._batch
        actions = np.asarray(actions)
        if actions.shape != (self.num_envs, 4):
            raise ValueError(f"actions must have shape ({self.num_envs}, 4), got {actions.shape}")
        mode = self.autoreset_mode
        pending = self._ended
        if pending.any() and mode == AutoresetMode.DISABLED:
            raise RuntimeError(
                f"envs {np.flatnonzero(pending).tolist()} have ended; with autoreset_mode=DISABLED reset them "
                "first: reset(options={'reset_mask': terminated | truncated})"
            )
        self._actions[:] = actions
        if pending.any():  # NEXT_STEP: these envs are reset below, their actions ignored
            self._actions[pending] = 0.0
        bad = b.step(self._actions)
        if bad >= 0:
            raise ValueError(
                f"actions[{bad}] must be finite (no NaN or inf), got {actions[bad].tolist()}; no env was stepped"
            )
        terminated = b.terminated.copy()
        truncated = ~terminated & (b.steps >= b.max_steps)
        if self.max_episode_steps is not None:  # gym.make's TimeLimit: truncated even if terminated
            truncated |= b.steps >= self.max_episode_steps
        rewards = b.reward.copy()
        done = terminated | truncated
        # Every env's next reference-controller command (residual mode), computed at the
        # state just reached, so a finished episode's final observation is complete.
        b.refresh_reference_command()
        if mode == AutoresetMode.SAME_STEP:
            if not done.any():
                infos = self._infos()
            else:
                idx = np.flatnonzero(done)
                final_obs = np.empty(self.num_envs, dtype=object)
                ended_obs = b.obs[idx]  # one copy; each final_obs[i] is a row of it
                for j, i in enumerate(idx):
                    final_obs[i] = ended_obs[j]
                final_info = self._infos(masks=_read_only(done.copy()), rows=idx)
                self._autoreset(done)
                # The new episodes' first infos replace the finished ones in the top level:
                # reset_envs rewrites only the reset rows of the info array, so one copy taken now
                # holds them and every other env's infos of this step.
                infos = self._infos(began=done)
                infos["final_obs"] = final_obs
                infos["_final_obs"] = done.copy()
                infos["final_info"] = final_info
                infos["_final_info"] = done.copy()
            return self._obs_pool.copy(b.obs), rewards, terminated, truncated, infos
        if pending.any():
            # NEXT_STEP: the envs that ended at the previous step were stepped above with a
            # zero action only to keep the kernel call whole; they now start their next
            # episode, exactly as SyncVectorEnv's env.reset() at this step.
            self._autoreset(pending)
            rewards[pending] = 0.0
            terminated[pending] = False
            truncated[pending] = False
            done = terminated | truncated
        infos = self._infos(began=pending if pending.any() else None)
        self._ended = done
        return self._obs_pool.copy(b.obs), rewards, terminated, truncated, infos

    def _autoreset(self, mask) -> None:
        """Start the next episode of the envs in ``mask`` (each from its own generator).

        Should a reset fail (it cannot once the config was validated, but a user's
        controller or task may raise), no env is left half-way: the vector env then needs
        ``reset()`` before the next ``step()``, and the error names the env.
        """
        b = self._batch
        idx = np.flatnonzero(mask)
        try:
            b.reset_envs(idx, [self._rngs[i] for i in idx])
            b.refresh_reference_command(reset_mask=mask, only=mask)
        except Exception as e:
            self._needs_reset = True
            cause = e.__cause__ if isinstance(e, ResetError) else e
            which = f"env {e.index}" if isinstance(e, ResetError) else f"envs {idx.tolist()}"
            raise RuntimeError(f"autoreset of {which} failed ({type(cause).__name__}: {cause}); "
                               "call reset() before the next step()") from e

    def _infos(self, began=None, masks=None, rows=None) -> dict:
        """The info schema of both envs (:mod:`quad_gym.envs.info`) for the whole batch;
        ``began``: the envs whose episode began at this call (their ``params_true`` rows);
        ``masks``: the envs the infos are about (default all; ``final_info``: the ended ones,
        as Gymnasium's vector envs mark it), ``rows``: their indices when not all (the
        other rows then hold zeros, as in Gymnasium's)."""
        b = self._batch
        masks = self._all_true if masks is None else masks
        info = self._info_pool.copy(b.info) if rows is None else self._rows_pool.take(b.info, rows)
        if self.config.info_format == "numeric":  # every key at every call: params_true too
            infos = info_views(info, masks, numeric=True, guard=b.guard is not None, battery=b.has_battery)
            infos["params_true"], infos["_params_true"] = b.params[:, :NUM_FIELDS].copy(), masks
            return self._estimator_info(infos, masks, rows)
        infos = self._estimator_info(info_views(info, masks, guard=b.guard is not None, battery=b.has_battery), masks, rows)
        if began is None or not began.any():
            infos["params_true"], infos["_params_true"] = self._no_params, self._none_began
        else:
            infos["params_true"], infos["_params_true"] = b.params[:, :NUM_FIELDS].copy(), began.copy()
        return infos

    def _estimator_info(self, infos: dict, masks, rows) -> dict:
        """``estimator="ekf"``: the ``"estimate"`` and ``"sensed"`` keys (rows not in ``rows`` zero)."""
        est = self._batch.estimator
        if est is None:
            return infos
        est.add_info(infos, None, masks)
        if rows is not None:
            sensed = np.zeros_like(infos["sensed"])
            sensed[rows] = infos["sensed"][rows]
            infos["sensed"] = sensed
        return infos

    def close_extras(self, **kwargs):
        pass

