"""``QuadSB3VecEnv``: the natively batched ``QuadAGDIVectorEnv`` as a stable-baselines3 ``VecEnv``.

stable-baselines3 does not take a Gymnasium ``VectorEnv``; it has its own ``VecEnv`` API
(``reset() -> obs``, ``step() -> obs, rewards, dones, infos`` with ``infos`` a *list* of
one dict per env). This adapter translates, without copying the physics into N Python
envs: one ``step_wait`` is one call of the batched kernel.

Semantics (what SB3's algorithms and wrappers rely on)
------------------------------------------------------

* **Autoreset, same step.** When env ``i`` ends, ``obs[i]`` is already the first
  observation of its next episode, ``dones[i]`` is True and ``infos[i]`` holds
  ``"terminal_observation"`` (the last observation of the finished episode, exactly the
  vector env's ``infos["final_obs"][i]``), ``"TimeLimit.truncated"`` (True when the episode
  hit ``episode_length`` without terminating: PPO and the replay buffers then bootstrap
  from the terminal observation) and ``"termination"`` (the env's reason string,
  ``"none"`` on truncation). ``"episode"`` (return, length, time) is added by
  :class:`~stable_baselines3.common.vec_env.VecMonitor`, as for every SB3 env.
* **Infos are small.** Every step returns a fresh list of N dicts (distinct objects: SB3
  wrappers write into the dicts of done envs, e.g. ``VecNormalize`` replaces
  ``terminal_observation``); envs that did not finish get an empty dict. Measured at
  N = 4096 (random task, 2 s episodes): 12.1 ms a step through the adapter against 11.6 ms
  for the raw batched env (about 5 %, of which the list of dicts is 0.2-0.3 ms). The full
  per-env state (positions, references, wind ...) is in ``self.last_infos``, the vector
  env's dict of arrays, for callers that want it without the per-env cost.
* **Seeding** follows SB3: ``seed(s)`` only stores ``s``; the next ``reset()`` seeds env
  ``i`` with ``s + i`` (``QuadAGDIVectorEnv`` semantics, so env ``i`` replays the single
  ``QuadAGDI-v0`` env reset with seed ``s + i``, autoresets included). ``reset()`` without a
  stored seed keeps each env's generator running (a batch whose stored seeds are partly
  None reseeds those envs from fresh entropy). Seeds are consumed by one ``reset()``.
  ``set_options({"initial_state": ...})`` is applied at the next reset to every env (the
  batched env takes one options dict for the batch; different per-env options raise).
* ``reset()`` returns the observations only; ``self.reset_infos`` holds N empty dicts.
* Rewards are returned as float32 (like ``DummyVecEnv``), dones as bool.

A batch may also be the concatenation of several ``QuadAGDIVectorEnv`` (for instance
256 envs on the ``random`` task and 256 on ``hover``): pass a list; they must share the
observation and action spaces. Global env index ``i`` runs through the parts in order.

Attribute and method access (``get_attr`` / ``set_attr`` / ``env_method``)
---------------------------------------------------------------------------

There are no per-env Python objects: the N envs of a part share one config and one
batch. So:

* ``get_attr(name, indices)``: the attribute of the ``QuadAGDIVectorEnv`` part that holds
  each index (``config``, ``batch``, ``render_mode``, ``single_observation_space`` ...);
  the same object is returned for all indices of a part.
* ``set_attr(name, value, indices)`` and ``env_method(name, ..., indices)``: only for index
  sets that cover whole parts (``indices=None`` = all); the method is called once per part
  and its result repeated for each index. A subset of a part raises ``ValueError`` (the
  batch cannot give one env an attribute of its own).
* ``env_is_wrapped`` is False for every env (no Gymnasium wrappers); ``get_images`` and
  ``render`` are not supported (use ``QuadAGDI-v0`` with ``render_mode`` for videos).
"""

from __future__ import annotations

from typing import Any, Iterable, Sequence

import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices, VecEnvWrapper

from quad_gym.envs import kernel as K
from quad_gym.envs.layout import CFG_RESIDUAL_SCALE, OBS_POS_ERR, OBS_POS_SCALE, OBS_PREV_ACTION, OBS_REFERENCE_COMMAND
from quad_gym.envs.vector_env import QuadAGDIVectorEnv

from .inference.augment import ObsAugmenter

__all__ = ["QuadSB3VecEnv", "ErrorIntegralVecEnv", "TrackingRewardWrapper", "ChatterPenaltyWrapper", "ResidualPenaltyWrapper", "applied_actions",
           "distinct_batches"]


def _equal(a, b) -> bool:
    """Structural equality of option values (dicts, sequences, arrays, numbers)."""
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_equal(a[k], b[k]) for k in a)
    try:
        return bool(np.array_equal(np.asarray(a), np.asarray(b)))
    except (TypeError, ValueError):
        return a == b


class QuadSB3VecEnv(VecEnv):
    """SB3 ``VecEnv`` over one or several ``QuadAGDIVectorEnv`` (see the module docstring).

    ``QuadSB3VecEnv(vector_env)`` wraps existing batched envs (one or a list);
    ``QuadSB3VecEnv.make(num_envs, **env_kwargs)`` builds one from ``QuadAGDI-v0`` kwargs.
    """

    def __init__(self, venv: QuadAGDIVectorEnv | Sequence[QuadAGDIVectorEnv]):
        parts = [venv] if isinstance(venv, QuadAGDIVectorEnv) else list(venv)
        if not parts:
            raise ValueError("QuadSB3VecEnv needs at least one QuadAGDIVectorEnv")
        for p in parts:
            if not isinstance(p, QuadAGDIVectorEnv):
                raise TypeError(f"QuadSB3VecEnv wraps QuadAGDIVectorEnv instances, got {type(p).__name__}")
            if p.autoreset_mode != AutoresetMode.SAME_STEP:
                raise ValueError(
                    "QuadSB3VecEnv needs QuadAGDIVectorEnv(..., autoreset_mode='SameStep') (SB3's VecEnv resets in the "
                    f"same step), got autoreset_mode={p.autoreset_mode.value!r}"
                )
        obs_space, act_space = parts[0].single_observation_space, parts[0].single_action_space
        for p in parts[1:]:
            if p.single_observation_space != obs_space or p.single_action_space != act_space:
                raise ValueError(
                    "all parts must share observation and action spaces (same action_mode), got "
                    f"{obs_space} / {act_space} and {p.single_observation_space} / {p.single_action_space}"
                )
        self.parts = parts
        self.offsets = np.cumsum([0] + [p.num_envs for p in parts]).tolist()
        num_envs = self.offsets[-1]
        self._actions = None
        self._needs_reset = True
        self.last_infos: dict | list = {}
        super().__init__(num_envs, obs_space, act_space)

    @classmethod
    def make(cls, num_envs: int = 1, **env_kwargs) -> "QuadSB3VecEnv":
        """One ``QuadAGDIVectorEnv(num_envs, **env_kwargs)`` behind the SB3 API."""
        return cls(QuadAGDIVectorEnv(num_envs=num_envs, autoreset_mode="SameStep", **env_kwargs))

    @property
    def vector_env(self) -> QuadAGDIVectorEnv:
        """The wrapped batched env (the first part when there are several)."""
        return self.parts[0]

    # -- core API -------------------------------------------------------------------
    def reset(self) -> np.ndarray:
        options = self._batch_options()
        seeds = self._seeds
        obs, infos = [], []
        for k, p in enumerate(self.parts):
            lo, hi = self.offsets[k], self.offsets[k + 1]
            s = seeds[lo:hi]
            # Partly None: those envs are reseeded from fresh entropy (the vector env takes
            # only integer seeds in a list).
            seed = None if all(x is None for x in s) else [
                np.random.SeedSequence().entropy if x is None else x for x in s]
            o, info = p.reset(seed=seed, options=options)
            obs.append(o)
            infos.append(info)
        self._reset_seeds()
        self._reset_options()
        self.reset_infos = [{} for _ in range(self.num_envs)]
        self.last_infos = infos[0] if len(infos) == 1 else infos
        self._needs_reset = False
        return obs[0] if len(obs) == 1 else np.concatenate(obs)

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self):
        if self._needs_reset:
            raise RuntimeError("QuadSB3VecEnv: call reset() before step()")
        actions = np.asarray(self._actions)
        self._actions = None
        n = self.num_envs
        if actions.shape != (n, 4):
            raise ValueError(f"actions must have shape ({n}, 4), got {actions.shape}")
        infos_list = [{} for _ in range(n)]
        if len(self.parts) == 1:
            obs, rew, term, trunc, info = self.parts[0].step(actions)
            self._fill_done_infos(infos_list, 0, term, trunc, info)
            self.last_infos = info
        else:
            obs_l, rew_l, term_l, trunc_l, info_l = [], [], [], [], []
            for k, p in enumerate(self.parts):
                lo, hi = self.offsets[k], self.offsets[k + 1]
                o, r, te, tr, info = p.step(actions[lo:hi])
                self._fill_done_infos(infos_list, lo, te, tr, info)
                obs_l.append(o), rew_l.append(r), term_l.append(te), trunc_l.append(tr), info_l.append(info)
            obs, rew = np.concatenate(obs_l), np.concatenate(rew_l)
            term, trunc = np.concatenate(term_l), np.concatenate(trunc_l)
            self.last_infos = info_l
        dones = term | trunc
        return obs, rew.astype(np.float32), dones, infos_list

    @staticmethod
    def _fill_done_infos(infos_list, offset, term, trunc, info) -> None:
        if "final_obs" not in info:
            return
        final_obs = info["final_obs"]
        reasons = info["final_info"]["termination"]  # reason names
        for i in np.flatnonzero(info["_final_obs"]):
            infos_list[offset + i] = {
                "terminal_observation": final_obs[i],
                "TimeLimit.truncated": bool(trunc[i] and not term[i]),
                "termination": str(reasons[i]),
            }

    def _batch_options(self):
        opts = self._options
        if all(not o for o in opts):
            return None
        first = opts[0]
        for o in opts[1:]:
            if not _equal(o, first):
                raise ValueError("QuadSB3VecEnv: set_options with different options per env is not supported "
                                 "(the batched env takes one options dict for all envs)")
        return first

    def close(self) -> None:
        for p in self.parts:
            p.close()

    # -- attribute access ----------------------------------------------------------------
    def _part_of(self, i: int) -> int:
        for k in range(len(self.parts)):
            if i < self.offsets[k + 1]:
                return k
        raise IndexError(i)

    def _whole_parts(self, indices: VecEnvIndices, what: str) -> list[int]:
        idx = list(self._get_indices(indices))
        wanted = set(idx)
        parts = sorted({self._part_of(i) for i in idx})
        for k in parts:
            members = set(range(self.offsets[k], self.offsets[k + 1]))
            if not members <= wanted:
                raise ValueError(
                    f"QuadSB3VecEnv.{what}: indices must cover whole batched envs (envs "
                    f"{self.offsets[k]}..{self.offsets[k + 1] - 1} share one QuadAGDIVectorEnv); "
                    "use indices=None for all envs"
                )
        return parts

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        idx = list(self._get_indices(indices))
        return [getattr(self.parts[self._part_of(i)], attr_name) for i in idx]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        for k in self._whole_parts(indices, "set_attr"):
            setattr(self.parts[k], attr_name, value)

    def env_method(self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs) -> list[Any]:
        idx = list(self._get_indices(indices))
        results = {k: getattr(self.parts[k], method_name)(*method_args, **method_kwargs)
                   for k in self._whole_parts(indices, "env_method")}
        return [results[self._part_of(i)] for i in idx]

    def env_is_wrapped(self, wrapper_class, indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]

    def get_images(self) -> Sequence[np.ndarray | None]:
        raise NotImplementedError("QuadSB3VecEnv does not render; use QuadAGDI-v0 with render_mode for videos")

    def _get_indices(self, indices: VecEnvIndices) -> Iterable[int]:
        if indices is None:
            return range(self.num_envs)
        if isinstance(indices, (int, np.integer)):
            indices = [int(indices)]
        out = [int(i) for i in indices]
        for i in out:
            if not 0 <= i < self.num_envs:
                raise IndexError(f"env index {i} out of range for {self.num_envs} envs")
        return out


class TrackingRewardWrapper(VecEnvWrapper):
    """Adds ``weight * exp(-|p - p_ref|^2 / sigma^2)`` to every reward (training-time shaping).

    The env's tracking term ``exp(-|e_p| / 0.5 m)`` is nearly flat at the centimetre errors a
    good controller already reaches (a residual on AGDI), so its gradient carries little
    signal there; a Gaussian kernel of width ``sigma`` (e.g. 0.05 m) is steep exactly there.
    It is positive and bounded, so surviving stays better than crashing (a quadratic
    penalty would make a crash look cheap against a long run of large penalties).
    The position error comes from the raw observation (``OBS_POS_ERR`` is ``(p - p_ref) / OBS_POS_SCALE``,
    see ``QuadAGDI-v0``), for a done env from its ``terminal_observation``: the error after
    the step, like the env's reward. Wrap it around ``VecMonitor`` (so episode returns stay
    the env's own reward, comparable across runs) and inside ``VecNormalize``.
    """

    def __init__(self, venv, weight: float, sigma: float):
        super().__init__(venv)
        if not (weight > 0 and sigma > 0):
            raise ValueError(f"TrackingRewardWrapper: weight and sigma must be > 0, got {weight}, {sigma}")
        self.weight = float(weight)
        self.inv_sigma2 = 1.0 / float(sigma) ** 2

    def reset(self):
        return self.venv.reset()

    def step_wait(self):
        obs, rew, dones, infos = self.venv.step_wait()
        e = obs[:, OBS_POS_ERR].astype(np.float64) * OBS_POS_SCALE
        for i in np.flatnonzero(dones):
            term = infos[i].get("terminal_observation")
            if term is not None:
                e[i] = np.asarray(term[OBS_POS_ERR], dtype=np.float64) * OBS_POS_SCALE
        bonus = self.weight * np.exp(-np.sum(e * e, axis=1) * self.inv_sigma2)
        return obs, (rew + bonus).astype(np.float32), dones, infos



def applied_actions(obs, dones, infos, column) -> np.ndarray:
    """The action each env applied at the step just taken, float64: ``obs[:, column]`` (the
    observation's previous-action block), for a done env from its ``terminal_observation``
    (its ``obs`` row is already the next episode's)."""
    a = np.asarray(obs[:, column], dtype=np.float64).copy()
    for i in np.flatnonzero(dones):
        term = infos[i].get("terminal_observation")
        if term is not None:
            a[i] = np.asarray(term[column], dtype=np.float64)
    return a


class ChatterPenaltyWrapper(VecEnvWrapper):
    """Subtracts ``weight * mean_i |omega_i(t) - omega_i(t - dt)|`` (rad/s) from every reward
    (training-time shaping against rotor-command chatter).

    ``omega`` is the rotor command the env applies: in ``residual`` mode the reference
    controller's command plus the residual, in ``rotors`` mode the action itself, in
    ``residual_accel`` mode the controller's command for the shaped reference (read from the
    batches' ``base_cmd``, so the in-process batched env only; ``wrench`` mode is not supported). The penalty is exactly the chatter metric of
    :mod:`quad_gym.metrics` (the ``quad-gym bench`` column), per step. It is the *applied*
    command that matters: a residual policy on AGDI chattered (~5 rad/s per step under
    moderate turbulence against AGDI's 0.6) mostly through AGDI's reaction to the residual,
    not through the residual's own steps, so a penalty on ``(a - a_prev)^2`` alone (the env's
    own smoothness term, even 500x larger) left the chatter nearly unchanged.

    Read from the raw observations (nominal rotor limits, like the env's action maps): the
    action applied at a step is ``OBS_PREV_ACTION`` of the observation after it (for a done env, of
    its ``terminal_observation``), the reference controller's command for that step is
    ``OBS_REFERENCE_COMMAND`` of the observation before it. A new episode's first step is not penalised
    (no previous command; the metric's ``diff`` starts there too). Wrap it around
    ``VecMonitor`` (episode returns stay the env's reward) and inside ``VecNormalize``.
    """

    ACTION = OBS_PREV_ACTION  # the previous (applied, clipped) action
    BASE = OBS_REFERENCE_COMMAND  # residual mode: the reference controller's command, as a rotors action

    def __init__(self, venv, weight: float):
        super().__init__(venv)
        if not weight > 0:
            raise ValueError(f"ChatterPenaltyWrapper: weight must be > 0, got {weight}")
        self.weight = float(weight)
        batch = venv.get_attr("batch", indices=[0])[0]
        self._accel_batches = None
        if batch.mode == K.MODE_RESIDUAL:
            self.residual_scale = float(batch.limits[CFG_RESIDUAL_SCALE])
        elif batch.mode == K.MODE_ROTORS:
            self.residual_scale = None
        elif batch.mode == K.MODE_RESIDUAL_ACCEL:
            self.residual_scale = None
            self._accel_batches = distinct_batches(venv)
            self._accel_nominal = np.concatenate([b.nominal for b in self._accel_batches])
            self._accel_u = np.empty((self.num_envs, 4))
        else:
            raise ValueError("ChatterPenaltyWrapper: needs action_mode 'rotors', 'residual' or 'residual_accel' "
                             f"(not {K.ACTION_MODES[batch.mode]!r})")
        v = batch.nominal_vehicle
        self.half_range = 0.5 * (v.omega_max - v.omega_min)  # rad/s per rotors-action unit
        self._base = None
        self._prev = None  # last applied command (rotors-action units), per env
        self._has_prev = np.zeros(self.num_envs, dtype=bool)

    def _command(self, a, base):
        u = a if self.residual_scale is None else base + self.residual_scale * a
        return np.clip(u, -1.0, 1.0)  # the nominal rotor limits

    def reset(self):
        obs = self.venv.reset()
        self._base = self._read_base(obs)
        self._prev = np.zeros((self.num_envs, 4))
        self._has_prev[:] = False
        return obs

    def _read_base(self, obs):
        return None if self.residual_scale is None else np.asarray(obs[:, self.BASE], dtype=np.float64).copy()

    def _accel_command(self):
        """``residual_accel``: the controller's command each env flew at this step (its batch's
        ``base_cmd``, untouched by an autoreset), as a rotors action."""
        w = np.concatenate([b.base_cmd for b in self._accel_batches])
        K.omega_to_rotor_action(w, self._accel_nominal, self._accel_u)  # the env's inverse rotors map
        return np.clip(self._accel_u, -1.0, 1.0)

    def step_wait(self):
        obs, rew, dones, infos = self.venv.step_wait()
        if self._prev is None:  # stepped without a reset through this wrapper
            self._prev, self._base = np.zeros((self.num_envs, 4)), self._read_base(obs)
        if self._accel_batches is not None:
            u = self._accel_command()
        else:
            u = self._command(applied_actions(obs, dones, infos, self.ACTION), self._base)
        dw = self.half_range * np.mean(np.abs(u - self._prev), axis=1)
        penalty = np.where(self._has_prev, self.weight * dw, 0.0)
        self._prev = u
        self._has_prev = ~np.asarray(dones, dtype=bool)
        self._base = self._read_base(obs)  # for done envs: the new episode's first command
        return obs, (rew - penalty).astype(np.float32), dones, infos


def distinct_batches(venv) -> list:
    """The in-process ``QuadBatch`` objects behind ``venv`` in env order (a task mix has one per
    part); their rows, concatenated, are the envs."""
    batches = venv.get_attr("batch")
    out, i = [], 0
    while i < len(batches):
        out.append(batches[i])
        i += batches[i].n
    if i != venv.num_envs:
        raise ValueError("distinct_batches: needs the in-process batched env (QuadSB3VecEnv), whose batches' rows are "
                         "its envs")
    return out


class ResidualPenaltyWrapper(VecEnvWrapper):
    """Subtracts ``weight * mean_i a_i^2`` from every reward, ``a`` the residual action the env
    applied at the step (in [-1, 1]: ``OBS_PREV_ACTION`` of the observation after it; for a done
    env, of its ``terminal_observation``), residual modes only (training-time shaping).

    A residual trained under turbulence and parameter errors kept correcting where AGDI alone
    does better (nominal plant, no wind: waypoints RMSE 2.4x AGDI's on validation seeds); this
    makes every unit of residual cost reward, so it is used only where it pays. Wrap it around
    ``VecMonitor`` (episode returns stay the env's reward) and inside ``VecNormalize``.
    """

    ACTION = OBS_PREV_ACTION

    def __init__(self, venv, weight: float):
        super().__init__(venv)
        if not weight > 0:
            raise ValueError(f"ResidualPenaltyWrapper: weight must be > 0, got {weight}")
        if venv.get_attr("batch", indices=[0])[0].mode not in (K.MODE_RESIDUAL, K.MODE_RESIDUAL_ACCEL):
            raise ValueError("ResidualPenaltyWrapper: needs action_mode 'residual' or 'residual_accel'")
        self.weight = float(weight)

    def reset(self):
        return self.venv.reset()

    def step_wait(self):
        obs, rew, dones, infos = self.venv.step_wait()
        a = applied_actions(obs, dones, infos, self.ACTION)
        penalty = self.weight * np.mean(a * a, axis=1)
        return obs, (rew - penalty).astype(np.float32), dones, infos


class ErrorIntegralVecEnv(VecEnvWrapper):
    """SB3 wrapper appending the observation augmenter's entries (:mod:`train.inference.augment`): it resets
    the integral of every env that autoresets and completes the ``terminal_observation``."""

    def __init__(self, venv, bound: float, dt: float, fine_error: float = 0.0):
        self.integral = ObsAugmenter({"error_integral": bound, "dt": dt, "fine_error": fine_error})
        space = venv.observation_space
        low = np.concatenate([space.low, -np.ones(self.integral.size, dtype=space.dtype)])
        high = np.concatenate([space.high, np.ones(self.integral.size, dtype=space.dtype)])
        super().__init__(venv, observation_space=spaces.Box(low, high, dtype=space.dtype))

    def reset(self):
        obs = self.venv.reset()
        self.integral.reset(self.num_envs)
        return self.integral.augment(obs)

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        nxt = self.integral.advance(obs)
        for i in np.flatnonzero(dones):
            term = infos[i].get("terminal_observation")
            if term is not None:
                v = None if nxt is None else self.integral.advance(term[None, :], self.integral.value[i:i + 1])
                infos[i]["terminal_observation"] = self.integral.augment(term[None, :], v)[0]
        if nxt is not None:
            nxt[np.asarray(dones, dtype=bool)] = 0.0  # the new episodes start from zero
        self.integral.value = nxt
        return self.integral.augment(obs), rewards, dones, infos
