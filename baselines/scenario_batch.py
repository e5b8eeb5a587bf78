"""The batch the runner flies (:mod:`baselines.rollout`): one vector env per scenario, side by side.

:class:`ScenarioBatch` steps the scenarios' vector envs as one batch of N envs. A controller's
batch is *fused*: every scenario's arrays are stepped by one kernel call per batch, and a fused
batch just after its reset is cached (``_RESET_CACHE``: the tuners fly the same seeds many times).
"""

from __future__ import annotations

from collections import OrderedDict

import numpy as np

from quad_gym.envs import kernel as K
from quad_gym.envs import layout as L
from quad_gym.envs.vector_env import QuadAGDIVectorEnv
from quad_gym.estimator import EstimatorArrays, estimator_step

__all__ = ["ScenarioBatch"]

#: Fused batches just after their reset (:meth:`ScenarioBatch.fused`), the most recent last.
_IMU_STATES = EstimatorArrays._fields.index("imu_states")
_IMU_SAMPLES = K.Episodes._fields.index("imu_samples")
_RESET_CACHE: OrderedDict = OrderedDict()
_RESET_CACHE_SIZE = 4
_RESET_CACHE_MAX_ENVS = 4096


def _copy_estimator(settings_est):
    """A chunk's ``(settings, estimator)`` with the estimator's per-env arrays copied."""
    settings, est = settings_est
    return settings, None if est is None else (tuple(x.copy() for x in est[0]), est[1])


class ScenarioBatch:
    """One vector env per scenario, stepped side by side and seen as one batch of N envs."""

    def __init__(self, env_kwargs, seeds, controller: bool):
        if isinstance(env_kwargs, dict):
            groups = [(dict(env_kwargs), [int(s) for s in seeds])]
        else:
            groups = [(dict(kw), [int(s) for s in ss]) for kw, ss in zip(env_kwargs, seeds, strict=True)]
        if not groups or any(not ss for _, ss in groups):
            raise ValueError("seeds: give at least one seed per scenario")
        self.venvs = []
        for kw, ss in groups:
            if controller:
                kw["action_mode"] = "rotors"
                if kw.get("action_time_constant"):  # the recorded command would not be the one applied
                    raise ValueError("action_time_constant must be 0 for a controller: the low-pass is part of "
                                     f"a learned policy's action interface, got {kw['action_time_constant']!r}")
            self.venvs.append(QuadAGDIVectorEnv(num_envs=len(ss), autoreset_mode="SameStep", **kw))
        self.seeds = [ss for _, ss in groups]
        sizes = [len(ss) for ss in self.seeds]
        self.slices = [slice(a, a + n) for a, n in zip(np.cumsum([0] + sizes[:-1]), sizes)]
        self.num_envs = sum(sizes)
        self.single = len(self.venvs) == 1
        first = self.venvs[0].config
        for v in self.venvs[1:]:
            if v.config.dt != first.dt or v.config.vehicle != first.vehicle:
                raise ValueError("env_kwargs: scenarios flown together need the same control rate and vehicle")
        self.dt, self.vehicle = first.dt, first.vehicle
        self.n_steps = max(v.config.max_steps for v in self.venvs)
        cat = (lambda xs: xs[0]) if self.single else np.concatenate
        self.nominal = cat([v.batch.nominal for v in self.venvs])
        self._cat = cat
        self._last = [None] * len(self.venvs)
        self.active = [True] * len(self.venvs)
        self._chunks = None  # fuse()

    def params(self):
        if self._chunks:  # fused: the batch's own copy (the venvs may not have been reset, :meth:`fused`)
            at = K.Episodes._fields.index("params")
            return np.concatenate([chunk[2][at] for chunk in self._chunks])
        return self._cat([v.batch.params for v in self.venvs])

    @classmethod
    def fused(cls, env_kwargs, seeds, initial_state) -> "ScenarioBatch":
        """A controller's scenarios, reset and fused (:meth:`fuse`). A reset's draws depend
        only on the envs' configs, the seeds and the initial state, so the fused arrays of
        the last few resets are kept, keyed on those, and a call that asks for the same
        episodes again (a tuner scores every candidate set on them) starts from a copy
        instead of resetting every env."""
        sc = cls(env_kwargs, seeds, True)
        key = (tuple(repr(v.config) for v in sc.venvs), tuple(tuple(ss) for ss in sc.seeds), repr(initial_state))
        if sc.num_envs > _RESET_CACHE_MAX_ENVS or any("..." in part for part in key[0] + key[2:]):
            key = None  # too large to keep, or a repr that numpy abbreviated (not a faithful key)
        kept = _RESET_CACHE.get(key) if key is not None else None
        if kept is None:
            sc.reset(initial_state)
            sc.fuse()
            if key is not None:
                _RESET_CACHE[key] = sc._fused_arrays(copy=True)
                while len(_RESET_CACHE) > _RESET_CACHE_SIZE:
                    _RESET_CACHE.popitem(last=False)
        else:
            _RESET_CACHE.move_to_end(key)
            info, reward, terminated, max_steps, chunks = kept
            sc.info, sc.reward, sc._terminated, sc.max_steps = info.copy(), reward.copy(), terminated.copy(), max_steps
            sc._chunks = [(g0, g1, tuple(x.copy() for x in episodes), obs.copy(), _copy_estimator(settings))
                          for g0, g1, episodes, obs, settings in chunks]
            sc._calls = None
        return sc

    def _fused_arrays(self, copy=False):
        c = (lambda x: x.copy()) if copy else (lambda x: x)
        return (c(self.info), c(self.reward), c(self._terminated), self.max_steps,
                [(g0, g1, tuple(c(x) for x in episodes), c(obs), _copy_estimator(settings) if copy else settings)
                 for g0, g1, episodes, obs, settings in self._chunks])

    def _merge(self, infos, dones=None):
        if self.single:
            return infos[0]
        keys = ("measured", "position", "velocity", "euler", "body_rates", "reference_vector", "rotor_speeds", "wind",
                "termination", "termination_code")
        if all("guard_triggers" in inf for inf in infos):  # every group guarded (residual_guard)
            keys += ("guard_triggers",)
        out = {k: np.concatenate([inf[k] for inf in infos]) for k in keys}
        if dones is not None and any(d.any() for d in dones):
            out["final_info"] = {k: np.concatenate([inf.get("final_info", inf)[k] for inf in infos]) for k in keys}
        return out

    def reset(self, initial_state):
        options = None if initial_state is None else {"initial_state": initial_state}
        res = [v.reset(seed=ss, options=options) for v, ss in zip(self.venvs, self.seeds)]
        self._last = [r[1] for r in res]
        return self._cat([r[0] for r in res]), self._merge(self._last)

    # -- a controller's batch: the scenarios' arrays as one batch, stepped by the kernel ----
    def fuse(self) -> None:
        """After :meth:`reset`, gather the scenarios' :class:`QuadBatch` arrays into one
        batch of N envs (one episode each, no autoreset): ``self.info``, ``self.reward``
        (N, ...) hold every env's rows, and consecutive scenarios with the same kernel
        settings share one array per field, so that :meth:`step_fused` steps them with one
        kernel call (per-env arithmetic does not depend on the batch: the same bits)."""
        batches = [v.batch for v in self.venvs]
        cat = np.concatenate  # copies: the batch owns its arrays, the venvs keep theirs
        self.info = cat([b.info for b in batches])
        self.reward = cat([b.reward for b in batches])
        terminated = cat([b.terminated for b in batches])
        self.max_steps = np.concatenate([np.full(len(ss), b.max_steps) for b, ss in zip(batches, self.seeds)])

        def flat(settings):
            return tuple(x.tobytes() if isinstance(x, np.ndarray) else x for x in settings)

        def key(b):  # every kernel setting (the estimator's too), and the per-env array shapes
            est = None if b.estimator is None else (flat(b.estimator.settings),
                                                    tuple(x.shape[1:] for x in b.estimator.arrays))
            return (flat(b.settings), b.obs.shape[1:], tuple(x.shape[1:] for x in b.episodes), est)

        self._chunks = []  # (first group, last group + 1, episodes, obs, settings)
        g0 = 0
        for g in range(1, len(batches) + 1):
            if g == len(batches) or key(batches[g]) != key(batches[g0]):
                part = batches[g0:g]
                episodes = tuple(cat(list(xs)) for xs in zip(*(tuple(b.episodes) for b in part)))
                # estimator="ekf": its arrays fused the same way, stepped after the kernel (quad_gym.estimator)
                est = None if part[0].estimator is None else (
                    tuple(cat(list(xs)) for xs in zip(*(tuple(b.estimator.arrays) for b in part))),
                    tuple(part[0].estimator.settings))
                if est is not None:  # the IMU's sample states: one array the kernel writes and the filter reads
                    arrays = list(est[0])
                    arrays[_IMU_STATES] = episodes[_IMU_SAMPLES]
                    est = (tuple(arrays), est[1])
                self._chunks.append((g0, g, episodes, cat([b.obs for b in part]), (tuple(part[0].settings), est)))
                g0 = g
        self._terminated = terminated
        self._calls = None

    def _kernel_calls(self):
        """``(first env, last env + 1, step kernel, kernel arguments)`` for each run of consecutive active
        scenarios within a chunk (views of the fused arrays: no copies)."""
        calls = []
        for g0, g1, episodes, obs, settings_est in self._chunks:
            base = self.slices[g0].start
            g = g0
            while g < g1:
                if not self.active[g]:
                    g += 1
                    continue
                h = g
                while h < g1 and self.active[h]:
                    h += 1
                a, b = self.slices[g].start, self.slices[h - 1].stop
                views = tuple(x[a - base:b - base] for x in episodes)
                outputs = (obs[a - base:b - base], self.reward[a:b], self._terminated[a:b], self.info[a:b])
                settings, est = settings_est
                if est is not None:
                    e = K.Episodes(*views)
                    est = (tuple(x[a - base:b - base] for x in est[0]), est[1], e.state, e.params, e.noise_keys,
                           e.steps, e.latency, e.command_ring, outputs[3], outputs[0])
                calls.append((a, b, K.STEP_KERNELS[K.kernel_case(settings)], (views, outputs, settings), est))
                g = h
        return calls

    def step_fused(self, actions) -> None:
        """One control step of the fused batch (:meth:`fuse`); a scenario whose episodes all
        ended is not stepped (:meth:`retire`)."""
        if self._calls is None:
            self._calls = self._kernel_calls()
        for a, b, step_kernel, (episodes, outputs, settings), est in self._calls:
            bad = step_kernel(episodes, outputs, settings, actions[a:b])
            if bad >= 0:
                raise ValueError(f"actions[{a + bad}] must be finite (no NaN or inf), got {actions[a + bad].tolist()}")
            if est is not None:
                estimator_step(*est)

    def retire(self, running) -> None:
        """Stop stepping the scenarios none of whose episodes is running."""
        for g, sl in enumerate(self.slices):
            if self.active[g] and not running[sl].any():
                self.active[g] = False
                self._calls = None

    def set_mean_wind(self, wind) -> None:
        """Every env's mean wind (world frame, m/s; (N, 3) or (3,)) from the next step on, written
        into the fused batch's wind parameters, which the step kernel reads at every step (the
        runner's wind hook, :class:`baselines.rollout.Hooks`)."""
        w = np.asarray(wind, dtype=np.float64)
        if w.shape not in ((3,), (self.num_envs, 3)) or not np.all(np.isfinite(w)):
            raise ValueError(f"the mean wind must be 3 or ({self.num_envs}, 3) finite numbers (m/s), got {wind!r}")
        w = np.broadcast_to(w, (self.num_envs, 3))
        at = K.Episodes._fields.index("wind_params")
        for g0, g1, episodes, _, _ in self._chunks:
            a, b = self.slices[g0].start, self.slices[g1 - 1].stop
            episodes[at][:, L.WIND_MEAN_AT:L.WIND_MEAN_AT + 3] = w[a:b]

    def step(self, actions, running):
        obs, rew, term, trunc, infos, dones = [], [], [], [], [], []
        for g, (v, sl) in enumerate(zip(self.venvs, self.slices)):
            if self.active[g] and not running[sl].any():
                self.active[g] = False  # every episode of this scenario is over: stop stepping it
            if self.active[g]:
                o, r, te, tr, inf = v.step(actions[sl])
                self._last[g] = inf
            else:
                o, r = np.zeros((v.num_envs,) + v.single_observation_space.shape, np.float32), np.zeros(v.num_envs)
                te, tr, inf = np.zeros(v.num_envs, bool), np.ones(v.num_envs, bool), self._last[g]
                inf = {k: x for k, x in inf.items() if k != "final_info"}
            obs.append(o), rew.append(r), term.append(te), trunc.append(tr), infos.append(inf)
            dones.append(te | tr)
        if self.single:
            return obs[0], rew[0], term[0], trunc[0], infos[0]
        return (np.concatenate(obs), np.concatenate(rew), np.concatenate(term), np.concatenate(trunc),
                self._merge(infos, dones))
