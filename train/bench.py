"""``quad-gym bench``: AGDI, the baseline controllers and learned policies on one scenario suite.

    quad-gym bench                                   # everything, default suite (about a minute, 2 cores)
    quad-gym bench --episodes 64 --full              # more episodes, the paper's 100 s helix
    quad-gym bench --policy runs/ppo_x/model.zip:mine --no-shipped --controllers agdi
    quad-gym bench --backend ray --ray-address auto  # the same jobs on a Ray cluster

What runs
---------

*Entrants*: the controllers (``--controllers``, default ``agdi,gdi,pid,se3``, flown by
:func:`baselines.rollout.rollout`), every shipped policy under ``train/policies/<name>/``
(``--no-shipped`` leaves them out) and any ``--policy PATH[:NAME]`` (a policy folder or a
model ``.zip``, see :func:`train.policy.load_policy`). A policy flies in its own action
mode (a residual policy on top of its reference controller, AGDI) with deterministic
actions and its frozen observation normalisation. The env's interface settings
(``action_mode``, ``residual_scale``, ``reference_controller``, ``control_rate``,
``physics_rate``) come from the policy's training config; everything else (task, wind,
randomization, episode length, termination limits) from the scenario, the same for every
entrant. A policy that cannot be loaded (corrupt, missing, incompatible file) is
reported as skipped, naming the file and the reason, and the run goes on.

Policies are evaluated through an exact float64 re-implementation of their MLP actor
(:func:`extract_actor`, checked against the torch forward pass to 1e-4 at load time),
computed row by row: a row's action does not depend on the batch around it, so results
do not depend on chunking, and the workers need neither torch nor stable-baselines3.
Architectures it does not recognise fall back to torch in fixed, zero-padded batches of
``POLICY_BATCH`` rows (the entrant's details say which).

*Scenarios*: :mod:`train.scenarios` (``--scenarios``, default all five).

*Work unit*: one job = one (scenario, entrant, chunk of up to ``--chunk`` seeds) whose
episodes run together as one batched ``QuadAGDIVectorEnv`` (``num_envs`` = chunk size).
Episode ``e`` of a scenario always has seed ``base + offset + e`` and the vector env is
bit-identical to single envs, so the numbers do not depend on chunking, ``--workers``,
the backend, or on resuming.

Outputs (``--out``, default ``results/bench``)
---------------------------------------------

* ``results.jsonl``: one JSON object per episode, appended and flushed as each job
  finishes: ``scenario``, ``entrant``, ``kind``, ``episode``, ``seed``, ``scenario_id`` /
  ``entrant_id`` (fingerprints of the scenario definition and of the policy files),
  ``metrics`` (deterministic: the same command gives the same numbers), ``timing``
  (wall-clock measurements: vary from run to run, never compared), ``versions``.
  NaN is written as ``null``.
* ``traces.jsonl``: per episode, the position error at 10 Hz, and for episode 0 of each
  scenario the path and reference at 20 Hz (for the plots).
* ``summary.csv``: per (scenario, entrant), the mean and 95 % bootstrap CI
  (:func:`quad_gym.metrics.bootstrap_ci`, seed 0, over episodes ordered by seed) of every
  metric; the ``timing_*`` columns are measurements, not deterministic.
* ``table.txt`` (the table printed at the end), ``report.md`` and its PNG plots.

Resume: by default rows already in ``results.jsonl`` for the same (scenario definition,
entrant, seed) are kept and only missing episodes are flown (``--fresh`` starts over).
An interrupted run (Ctrl-C, crash, ``--stop-after``) loses at most the jobs in flight.

Metrics per episode (definitions in :mod:`quad_gym.metrics`): position RMSE and max error
over the window ``t >= skip``; attitude RMSE against the attitude the controller
commanded (``attitude_desired``; learned policies command none: NaN, shown as "—");
success (no termination, max error <= the scenario's bound and, for ``waypoints``, every
waypoint reached); control effort (mean of (omega / omega_hover)^2 with the plant's own
hover speed, so 1 = hover thrust); saturation (fraction of steps with a rotor command at a
limit); chatter (mean |omega(t) - omega(t - dt)|, rad/s); compute time per control step
per env (controller call, or policy normalisation + forward pass, plus the reference
controller for residual policies; microseconds, wall clock).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import platform
import shlex
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numba import njit

from .scenarios import DEFAULT_SCENARIOS, EVAL_SEED_BASE, SCENARIOS, check_seed_base, get_scenario, waypoints_reached

__all__ = ["Entrant", "Job", "run_job", "run_bench", "policy_rollout", "main", "build_parser", "discover_policies",
           "extract_actor", "ExactActor", "PaddedActor", "CONTROLLER_NAMES", "POLICY_BATCH", "StopRun"]

BENCH_VERSION = 1
RESULTS_FILE = "results.jsonl"
TRACES_FILE = "traces.jsonl"
CONTROLLER_NAMES = ("agdi", "gdi", "pid", "se3")
POLICY_BATCH = 32
DEFAULT_EPISODES = 32
DEFAULT_CHUNK = 32
ERROR_TRACE_DT = 0.1  # s, position-error trace resolution
PATH_TRACE_DT = 0.05  # s, path trace resolution (episode 0 only)
#: Env settings that belong to a policy's interface (taken from its training config).
POLICY_ENV_KEYS = ("action_mode", "residual_scale", "reference_controller", "control_rate", "physics_rate")

SHIPPED_DIR = Path(__file__).resolve().parent / "policies"

CONTROLLER_DETAILS = {
    "agdi": "adaptive generalized dynamic inversion (the paper's controller)",
    "gdi": "generalized dynamic inversion (AGDI without adaptation)",
    "pid": "cascaded PID",
    "se3": "geometric SE(3) tracking controller",
}


# ---------------------------------------------------------------------------------------
# Entrants and jobs
# ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Entrant:
    """A controller (``kind="controller"``, ``name`` in CONTROLLER_NAMES) or a learned policy."""

    name: str
    kind: str  # "controller" | "policy"
    path: str | None = None
    fingerprint: str = ""
    detail: str = ""
    trust_pickle: bool = False  # a legacy pickle policy the user chose to trust (--trust-pickle)

    @property
    def id(self) -> str:
        return self.fingerprint or self.name


@dataclass(frozen=True)
class Job:
    """One work unit: a chunk of episodes of one scenario for one entrant, flown as one batch."""

    scenario: str
    full: bool
    entrant: Entrant
    episodes: tuple  # episode indices
    seeds: tuple  # env seeds, same length
    trace_episode: int | None = 0  # this episode (if in the job) also records its 3-D path
    length_cap: float | None = None
    actor: dict | None = None  # policies: extract_actor() arrays (None: load the policy, torch forward)
    policy_env: dict | None = None  # policies: env interface settings (POLICY_ENV_KEYS)

    @property
    def cost(self) -> float:
        sc = get_scenario(self.scenario)
        length = sc.episode_length(self.full)
        if self.length_cap is not None:
            length = min(length, self.length_cap)
        per_step = 1.5 if self.entrant.kind == "policy" else 1.0
        return length * per_step * (0.5 + len(self.seeds) / 16)


def _file_hash(paths) -> str:
    h = hashlib.sha256()
    for p in paths:
        p = Path(p)
        h.update(p.name.encode())
        if p.exists():
            with open(p, "rb") as f:
                for block in iter(lambda: f.read(1 << 20), b""):
                    h.update(block)
    return h.hexdigest()[:12]


def policy_name_from_path(path: Path) -> str:
    """Default entrant name: the folder of ``.../<name>/policy.safetensors`` (or legacy ``model.zip``,
    or of a policy folder), else the file stem."""
    path = Path(path)
    if path.is_dir() or path.suffix not in (".zip", ".safetensors"):
        return path.name if path.name else "policy"
    stem = path.stem
    folder = path.parent.parent.name if path.parent.name == "checkpoints" else path.parent.name
    if stem in ("model", "policy") and folder:
        return folder
    if stem in ("best_model", "best_policy", "last", "last_policy") and folder:
        return f"{folder}_{'best' if stem.startswith('best') else 'last'}"
    return stem


def parse_policy_arg(text: str) -> tuple[Path, str]:
    """``PATH[:NAME]`` -> (path, name)."""
    if ":" in text and not Path(text).exists():
        path, _, name = text.rpartition(":")
        if not path or not name or "/" in name:
            raise ValueError(f"--policy {text!r}: expected PATH or PATH:NAME")
        return Path(path), name
    p = Path(text)
    return p, policy_name_from_path(p)


def discover_policies(root=None) -> list[tuple[Path, str]]:
    """Shipped policies: every ``<root>/<name>/`` holding a ``policy.safetensors`` (or a legacy
    ``model.zip``, which then needs ``--trust-pickle``), sorted by name."""
    root = Path(SHIPPED_DIR if root is None else root)
    if not root.is_dir():
        return []
    return [(d, d.name) for d in sorted(root.iterdir())
            if d.is_dir() and ((d / "policy.safetensors").exists() or (d / "model.zip").exists())]


# -- exact, batch-invariant policy forward pass ------------------------------------------


@njit(cache=True)
def mlp_forward(x, params, table, out):
    """Row by row MLP in float64. ``table`` rows are ``(offset, n_in, n_out, activation)``;
    a layer's weights are ``params[offset : offset + n_in * n_out]`` stored (n_in, n_out)
    row-major, then its ``n_out`` biases. Each output element is the same sequence of
    IEEE operations whatever the batch (no reassociation, no fastmath), so a row's result
    does not depend on the rows around it."""
    width = x.shape[1]
    for l in range(table.shape[0]):
        width = max(width, table[l, 1], table[l, 2])
    N = x.shape[0]
    A = np.empty((N, width))
    B = np.empty((N, width))
    A[:, : x.shape[1]] = x
    n_last = x.shape[1]
    for l in range(table.shape[0]):
        off, n_in, n_out, act = table[l, 0], table[l, 1], table[l, 2], table[l, 3]
        W = params[off : off + n_in * n_out].reshape((n_in, n_out))
        bias = params[off + n_in * n_out : off + n_in * n_out + n_out]
        for n in range(N):
            row = B[n]
            arow = A[n]
            for j in range(n_out):
                row[j] = 0.0
            for k in range(n_in):
                xk = arow[k]
                wk = W[k]
                for j in range(n_out):
                    row[j] += xk * wk[j]
            for j in range(n_out):
                v = row[j] + bias[j]
                if act == 1:
                    v = math.tanh(v)
                elif act == 2:
                    v = v if v > 0.0 else 0.0
                elif act == 3:
                    v = v if v > 0.0 else math.expm1(v)
                elif act == 4:
                    v = v if v > 0.0 else 0.01 * v
                elif act == 5:
                    v = 1.0 / (1.0 + math.exp(-v))
                elif act == 6:
                    v = v / (1.0 + math.exp(-v))
                row[j] = v
        A, B = B, A
        n_last = n_out
    for n in range(N):
        for j in range(n_last):
            out[n, j] = A[n, j]


def extract_actor(policy) -> dict | None:
    """The deterministic actor of a loaded :class:`train.policy.LearnedPolicy` as plain float64
    arrays (picklable, no torch): ``{"params", "table", "obs_mean", "obs_scale", "clip_obs",
    "obs_size"}``, read from its weights (:meth:`~train.policy.LearnedPolicy.actor_spec`);
    None when the architecture is not a plain MLP."""
    return policy.actor_spec()


def _has_torch() -> bool:
    import importlib.util

    return importlib.util.find_spec("torch") is not None and importlib.util.find_spec("stable_baselines3") is not None


class ExactActor:
    """Observation normalisation + :func:`mlp_forward` (float64, row by row) + clip to [-1, 1]."""

    def __init__(self, spec: dict):
        self.params = np.ascontiguousarray(spec["params"], dtype=np.float64)
        self.table = np.ascontiguousarray(spec["table"], dtype=np.int64)
        self.mean = np.asarray(spec["obs_mean"], dtype=np.float64)
        self.scale = np.asarray(spec["obs_scale"], dtype=np.float64)
        self.clip = float(spec["clip_obs"])

    def __call__(self, obs) -> np.ndarray:
        x = (np.asarray(obs, dtype=np.float64) - self.mean) / self.scale
        if math.isfinite(self.clip):
            np.clip(x, -self.clip, self.clip, out=x)
        out = np.empty((x.shape[0], 4))
        mlp_forward(np.ascontiguousarray(x), self.params, self.table, out)
        return np.clip(out, -1.0, 1.0)


def check_actor(spec, policy, n: int = 64, tol: float = 1e-4) -> float:
    """Largest |exact - torch| action difference on typical observations; raises if > tol."""
    rng = np.random.default_rng(0)
    obs = (rng.normal(size=(n, policy.observation_size)) * spec["obs_scale"] + spec["obs_mean"]).astype(np.float32)
    diff = float(np.max(np.abs(ExactActor(spec)(obs) - np.asarray(policy.act(obs), dtype=np.float64))))
    if not diff <= tol:
        raise ValueError(f"the float64 re-implementation of the policy differs from torch by {diff:.2e}")
    return diff


class PaddedActor:
    """Fallback: the policy's own (torch) ``act`` in fixed-size, zero-padded batches of
    ``batch`` rows, so the float32 matrix products always have the same shape."""

    def __init__(self, act, obs_size: int, batch: int = POLICY_BATCH):
        self.act = act
        self.batch = int(batch)
        self._buf = np.zeros((self.batch, obs_size), dtype=np.float32)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        n = obs.shape[0]
        out = np.empty((n, 4), dtype=np.float64)
        for lo in range(0, n, self.batch):
            hi = min(n, lo + self.batch)
            self._buf[:] = 0.0
            self._buf[: hi - lo] = obs[lo:hi]
            out[lo:hi] = np.asarray(self.act(self._buf), dtype=np.float64)[: hi - lo]
        return out


def _policy_entrant(path: Path, name: str, trust_pickle: bool = False):
    """``(Entrant, info, None)`` or ``(None, None, reason)`` after loading the policy once;
    ``info = {"actor": extract_actor(...) or None, "policy_env": {...}}``. Loading runs no code
    from the files (safetensors + JSON) unless ``trust_pickle`` lets a legacy SB3 zip load."""
    try:
        from .policy import load_policy, policy_files

        files = policy_files(path)
        pol = load_policy(path, torch_threads=1, trust_pickle=trust_pickle)
        cfg = pol.config
        ref = cfg.reference_controller.rpartition(":")[2] or cfg.reference_controller
        mode = f"residual on {ref}" if cfg.residual else cfg.action_mode
        train_kw = pol.env_kwargs()
        policy_env = {k: train_kw[k] for k in POLICY_ENV_KEYS if train_kw.get(k) is not None}
        if policy_env.get("action_mode") != "residual":
            policy_env.pop("reference_controller", None)
            policy_env.pop("residual_scale", None)
        from quad_gym.envs.batch import EnvConfig

        EnvConfig(**policy_env)  # an interface this env supports
        actor = extract_actor(pol)
        forward = "torch float32 forward, padded batches"
        if actor is not None:
            try:
                if _has_torch():  # the float64 actor is read from the weights; checked against torch if present
                    check_actor(actor, pol)
                forward = "exact float64 MLP forward"
            except ValueError:
                actor = None
        detail = f"{cfg.algo.upper()}, {mode}, trained on {cfg.task} ({forward})"
        ent = Entrant(name=name, kind="policy", path=str(Path(path).resolve()),
                      fingerprint=f"{name}-{_file_hash(files)}", detail=detail, trust_pickle=trust_pickle)
        return ent, {"actor": actor, "policy_env": policy_env}, None
    except ImportError as e:
        return None, None, f"learned policies need stable-baselines3 and torch (pip install 'quad_gym[rl]'): {e}"
    except Exception as e:  # noqa: BLE001 - any reason is reported, the run goes on
        msg = str(e)
        if str(path) not in msg:
            msg = f"{path}: {msg}"
        return None, None, f"{type(e).__name__}: {msg}"


# ---------------------------------------------------------------------------------------
# Running episodes
# ---------------------------------------------------------------------------------------
_POLICY_CACHE: dict = {}


def _load_cached_policy(entrant: Entrant):
    pol = _POLICY_CACHE.get(entrant.id)
    if pol is None:
        from .policy import load_policy

        pol = load_policy(entrant.path, torch_threads=1, trust_pickle=entrant.trust_pickle)  # one thread: same numbers
        _POLICY_CACHE.clear()  # one policy at a time per process is plenty
        _POLICY_CACHE[entrant.id] = pol
    return pol


def policy_env_kwargs(policy_env: dict | None, scenario_kwargs: dict) -> dict:
    """The scenario's env kwargs with a policy's interface settings (``POLICY_ENV_KEYS``)."""
    kw = dict(scenario_kwargs)
    kw.update(policy_env or {})
    return kw


def policy_rollout(act, seeds, env_kwargs: dict):
    """Fly one episode per seed with ``act(obs (N, d) float32) -> actions (N, 4)`` on the
    batched env; returns a :class:`baselines.rollout.Rollout` laid out exactly like the
    controllers' (row k = state k and the rotor command computed from it; an env stops
    recording when its first episode ends; ``attitude_desired`` is NaN: a policy
    commands no attitude)."""
    from baselines.rollout import EpisodeRecorder
    from quad_gym.envs import kernel as K
    from quad_gym.envs.vector_env import QuadAGDIVectorEnv
    from quad_gym.vehicle import P_OMEGA_MAX, P_OMEGA_MIN

    seeds = [int(s) for s in seeds]
    num_envs = len(seeds)
    venv = QuadAGDIVectorEnv(num_envs=num_envs, **env_kwargs)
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


def _clean(v):
    """JSON-safe values (NaN/inf -> None, numpy -> python)."""
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        v = float(v)
        return v if math.isfinite(v) else None
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    return v


def _round_list(a, digits=4):
    return [None if not math.isfinite(x) else round(float(x), digits) for x in np.asarray(a, dtype=np.float64).ravel()]


def _versions(kind: str) -> dict:
    import numba

    import quad_gym

    v = {"bench": BENCH_VERSION, "quad_gym": quad_gym.__version__, "numpy": np.__version__,
         "numba": numba.__version__, "python": platform.python_version()}
    if kind == "policy" and "torch" in sys.modules:
        try:
            import stable_baselines3
            import torch

            v["torch"] = torch.__version__
            v["stable_baselines3"] = stable_baselines3.__version__
        except ImportError:
            pass
    return v


def episode_row(sc, r, n: int, kind: str, task_spec) -> dict:
    """Metrics of episode ``n`` of rollout ``r`` (see the module docstring)."""
    from quad_gym.envs.kernel import REASONS
    from quad_gym.metrics import episode_metrics
    from quad_gym.vehicle import Vehicle

    ep = r.episode(n)
    plant = Vehicle.from_array(r.params_true[n])
    lo, hi = plant.omega_min, plant.omega_max
    omega = np.clip(ep["omega_cmd"], lo, hi)  # what the env applies (actions are clipped); NaN stays NaN
    pos = ep["measured"][:, 0:3]
    att_d = ep["attitude_desired"] if kind == "controller" else None
    m = episode_metrics(ep["t"], pos, ep["reference"][:, 0:3], ep["measured"][:, 6:9], att_d, omega,
                        omega_limits=(lo, hi), omega_hover=plant.hover_omega, terminated=bool(r.termination[n]),
                        skip=sc.skip, bound=sc.bound)
    m.setdefault("attitude_rmse_deg", float("nan"))
    m["termination"] = REASONS[int(r.termination[n])]
    if sc.waypoint_tolerance is not None:
        reached, total, closest = waypoints_reached(ep["t"], pos, task_spec, sc.waypoint_tolerance)
        m["waypoints_reached"] = int(reached)
        m["waypoints_total"] = int(total)
        m["waypoint_closest"] = [round(c, 6) if math.isfinite(c) else None for c in closest]
        m["success"] = bool(m["success"] and reached == total)
    return m


def _cap_tag(cap) -> str:
    return "" if cap is None else f"-cap{float(cap):g}"


def run_job(job: Job) -> dict:
    """Fly a job's episodes as one batch; returns ``{"rows": [...], "traces": [...]}``."""
    from quad_gym.envs.batch import EnvConfig

    sc = get_scenario(job.scenario)
    env_kw = sc.env_kwargs(job.full)
    if job.length_cap is not None:
        env_kw["episode_length"] = min(env_kw["episode_length"], float(job.length_cap))
    t0 = time.perf_counter()
    ent = job.entrant
    if ent.kind == "controller":
        from baselines.rollout import rollout

        r = rollout(ent.name, num_envs=len(job.seeds), seed=[int(s) for s in job.seeds], **env_kw)
        task_spec = EnvConfig(**env_kw).task
    elif ent.kind == "policy":
        kw = policy_env_kwargs(job.policy_env, env_kw)
        if job.actor is not None:
            actor = ExactActor(job.actor)
        else:
            pol = _load_cached_policy(ent)
            actor = PaddedActor(pol.act, pol.observation_size)
            if job.policy_env is None:
                train_kw = pol.env_kwargs()
                kw = policy_env_kwargs({k: train_kw[k] for k in POLICY_ENV_KEYS if train_kw.get(k) is not None},
                                       env_kw)
        r = policy_rollout(actor, job.seeds, kw)
        task_spec = EnvConfig(**kw).task
    else:
        raise ValueError(f"unknown entrant kind {ent.kind!r}")
    wall = time.perf_counter() - t0
    n_env = len(job.seeds)
    dt = float(r.t[1] - r.t[0]) if len(r.t) > 1 else 0.01
    stride_e = max(1, int(round(ERROR_TRACE_DT / dt)))
    stride_p = max(1, int(round(PATH_TRACE_DT / dt)))
    versions = _versions(ent.kind)
    sid = sc.fingerprint(job.full) + _cap_tag(job.length_cap)
    rows, traces = [], []
    for n, (e, seed) in enumerate(zip(job.episodes, job.seeds)):
        m = episode_row(sc, r, n, ent.kind, task_spec)
        rows.append({
            "scenario": sc.name, "scenario_id": sid, "entrant": ent.name, "entrant_id": ent.id, "kind": ent.kind,
            "episode": int(e), "seed": int(seed), "full": bool(job.full),
            "metrics": _clean(m),
            "timing": {"compute_us_per_step": _clean(r.compute_time / n_env * 1e6),
                       "job_wall_s": round(wall, 4), "job_episodes": n_env},
            "versions": versions,
        })
        ep = r.episode(n)
        err = np.linalg.norm(ep["measured"][:, 0:3] - ep["reference"][:, 0:3], axis=1)
        tr = {"scenario": sc.name, "scenario_id": sid, "entrant": ent.name, "entrant_id": ent.id,
              "episode": int(e), "seed": int(seed), "dt": dt * stride_e, "error": _round_list(err[::stride_e]),
              "terminated": bool(r.termination[n])}
        if job.trace_episode is not None and int(e) == int(job.trace_episode):
            tr["path_dt"] = dt * stride_p
            tr["path"] = _round_list(ep["measured"][::stride_p, 0:3], 3)
            tr["ref"] = _round_list(ep["reference"][::stride_p, 0:3], 3)
        traces.append(tr)
    return {"rows": rows, "traces": traces}


# ---------------------------------------------------------------------------------------
# Results files
# ---------------------------------------------------------------------------------------
def read_jsonl(path) -> list[dict]:
    """Rows of a JSON-lines file; a truncated or corrupt line (an interrupted write) is skipped."""
    path = Path(path)
    if not path.exists():
        return []
    out = []
    with open(path, encoding="utf-8") as f:
        for line in f:
            line = line.strip()
            if not line:
                continue
            try:
                row = json.loads(line)
            except json.JSONDecodeError:
                continue
            if isinstance(row, dict):
                out.append(row)
    return out


def row_key(row) -> tuple:
    return (row.get("scenario"), row.get("scenario_id"), row.get("entrant"), row.get("entrant_id"),
            row.get("code_id"), int(row.get("seed", -1)))


_CODE_GLOBS = ("quad_gym/**/*.py", "baselines/*.py", "baselines/tuned/*.json", "train/bench.py", "train/scenarios.py")


def code_fingerprint() -> str:
    """Hash of the code that produces a row (simulator, controllers and their tuned gains,
    metrics, this module and the scenarios): rows from other code are never reused."""
    root = Path(__file__).resolve().parent.parent
    h = hashlib.sha256()
    files = sorted({p for g in _CODE_GLOBS for p in root.glob(g) if p.is_file() and "__pycache__" not in p.parts})
    for p in files:
        h.update(str(p.relative_to(root)).encode())
        h.update(p.read_bytes())
    return h.hexdigest()[:12]


class JsonlWriter:
    """Appends rows; flushes (and fsyncs) after each batch, so a crash loses nothing written."""

    def __init__(self, path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        torn = self.path.exists() and self.path.stat().st_size > 0 and not self._ends_with_newline()
        self.f = open(self.path, "a", encoding="utf-8")
        if torn:  # a previous run died mid-line: start on a fresh line
            self.f.write("\n")

    def _ends_with_newline(self) -> bool:
        with open(self.path, "rb") as f:
            f.seek(-1, os.SEEK_END)
            return f.read(1) == b"\n"

    def write(self, rows) -> None:
        for row in rows:
            self.f.write(json.dumps(row, sort_keys=True, allow_nan=False) + "\n")
        self.f.flush()
        try:
            os.fsync(self.f.fileno())
        except OSError:
            pass

    def close(self) -> None:
        self.f.close()


# ---------------------------------------------------------------------------------------
# The run
# ---------------------------------------------------------------------------------------
@dataclass
class BenchPlan:
    scenarios: list
    entrants: list  # Entrant, in display order
    skipped: list  # [(name, path, reason)]
    episodes: int
    base: int
    full: bool
    length_cap: float | None
    chunk: int
    policy_info: dict = field(default_factory=dict)  # entrant name -> {"actor", "policy_env"}
    code_id: str = ""
    jobs: list = field(default_factory=list)
    expected: set = field(default_factory=set)  # row keys of the complete run


def _git_commit() -> str | None:
    here = Path(__file__).resolve().parent
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=here, capture_output=True, text=True,
                             timeout=5)
        if out.returncode != 0:
            return None
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=here,
                               capture_output=True, text=True, timeout=5)
        return out.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        return None


def make_plan(scenarios, controllers, policies, episodes, base, full=False, length_cap=None, chunk=DEFAULT_CHUNK,
              shipped=True, log=print, shipped_dir=None, trust_pickle=False) -> BenchPlan:
    """Entrants (loading each policy once to check it) and the episodes of a complete run."""
    entrants, skipped, policy_info = [], [], {}
    for c in controllers:
        entrants.append(Entrant(name=c, kind="controller", detail=CONTROLLER_DETAILS.get(c, "")))
    pol_specs = (discover_policies(shipped_dir) if shipped else []) + [(Path(p), n) for p, n in policies]
    used = set(controllers)
    for path, name in pol_specs:
        base_name, k = name, 2
        while name in used:
            name, k = f"{base_name}-{k}", k + 1
        used.add(name)
        ent, info, reason = _policy_entrant(Path(path), name, trust_pickle)
        if ent is None:
            log(f"quad-gym bench: skipping policy {name!r}: {reason}")
            skipped.append((name, str(path), reason))
        else:
            entrants.append(ent)
            policy_info[ent.name] = info
    plan = BenchPlan(scenarios=list(scenarios), entrants=entrants, skipped=skipped, episodes=int(episodes),
                     base=int(base), full=bool(full), length_cap=length_cap, chunk=max(1, int(chunk)),
                     policy_info=policy_info, code_id=code_fingerprint())
    for name in plan.scenarios:
        sc = get_scenario(name)
        sid = sc.fingerprint(full) + _cap_tag(length_cap)
        for ent in entrants:
            for e in range(plan.episodes):
                plan.expected.add((name, sid, ent.name, ent.id, plan.code_id, sc.seed(e, base)))
    return plan


def plan_jobs(plan: BenchPlan, done: set) -> list:
    """Jobs for the episodes not in ``done``, longest first (better packing on the workers)."""
    jobs = []
    for name in plan.scenarios:
        sc = get_scenario(name)
        sid = sc.fingerprint(plan.full) + _cap_tag(plan.length_cap)
        for ent in plan.entrants:
            missing = [e for e in range(plan.episodes)
                       if (name, sid, ent.name, ent.id, plan.code_id, sc.seed(e, plan.base)) not in done]
            info = plan.policy_info.get(ent.name, {}) if ent.kind == "policy" else {}
            for i in range(0, len(missing), plan.chunk):
                eps = tuple(missing[i:i + plan.chunk])
                jobs.append(Job(scenario=name, full=plan.full, entrant=ent, episodes=eps,
                                seeds=tuple(sc.seed(e, plan.base) for e in eps), trace_episode=0,
                                length_cap=plan.length_cap, actor=info.get("actor"),
                                policy_env=info.get("policy_env")))
    jobs.sort(key=lambda j: -j.cost)
    return jobs


class _Progress:
    def __init__(self, total, enabled, desc, unit="job"):
        self.bar = None
        if enabled and total:
            try:
                from tqdm.auto import tqdm

                self.bar = tqdm(total=total, desc=desc, unit=unit, dynamic_ncols=True, leave=True)
            except ImportError:
                self.bar = None

    def update(self, n=1, **postfix):
        if self.bar is not None:
            self.bar.update(n)
            if postfix:
                self.bar.set_postfix(postfix, refresh=False)

    def close(self):
        if self.bar is not None:
            self.bar.close()


class StopRun(Exception):
    """Raised by ``run_bench(stop_after=k)`` after k jobs were written (a simulated interruption)."""


def run_bench(out, scenarios=DEFAULT_SCENARIOS, controllers=CONTROLLER_NAMES, policies=(), shipped=True,
              episodes=DEFAULT_EPISODES, base=EVAL_SEED_BASE, full=False, length_cap=None, chunk=DEFAULT_CHUNK,
              backend="local", workers=1, ray_address=None, resume=True, stop_after=None, progress=True,
              report=True, plots=True, command=None, log=print, shipped_dir=None, trust_pickle=False) -> dict:
    """Run the benchmark into ``out``; returns ``{"plan", "rows", "summary", "errors", "table", ...}``.

    ``policies``: ``[(path, name), ...]``. ``backend``: "local" (``workers`` processes, 1 =
    this process) or "ray". ``stop_after=k`` raises :class:`StopRun` after ``k`` jobs were
    written (a simulated interruption: rerun with ``resume=True`` to finish)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    results_path, traces_path = out / RESULTS_FILE, out / TRACES_FILE
    if not resume:
        for p in [results_path, traces_path] + sorted(out.glob("*.png")):
            p.unlink(missing_ok=True)
    t_start = time.perf_counter()
    plan = make_plan(scenarios, controllers, policies, episodes, base, full, length_cap, chunk, shipped, log,
                     shipped_dir, trust_pickle)
    t_plan = time.perf_counter() - t_start
    stored = [row_key(r) for r in read_jsonl(results_path) if "metrics" in r]
    done = set(stored) & plan.expected
    stale = len(stored) - sum(k in plan.expected for k in stored)
    if stale:
        log(f"quad-gym bench: {stale} rows of {results_path} are from other settings or code versions "
            "(ignored; --fresh discards them)")
    plan.jobs = plan_jobs(plan, done)
    n_eps = sum(len(j.seeds) for j in plan.jobs)
    if done:
        log(f"quad-gym bench: resuming: {len(done)} of {len(plan.expected)} episodes already in {results_path}")
    errors = []
    if plan.jobs:
        commit = _git_commit()
        be = _make_backend(backend, workers, ray_address)
        where = f"local, {be.workers} worker{'s' if be.workers > 1 else ''}" if be.name == "local" else "ray"
        log(f"quad-gym bench: {len(plan.jobs)} jobs, {n_eps} episodes ({len(plan.entrants)} entrants x "
            f"{len(plan.scenarios)} scenarios), backend {where}")
        writer, twriter = JsonlWriter(results_path), JsonlWriter(traces_path)
        bar = _Progress(len(plan.jobs), progress, "bench")
        finished = eps_done = 0
        results = be.run(plan.jobs, run_job)
        try:
            for job, result, err in results:
                if err is not None:
                    first = err.splitlines()[0]
                    log(f"quad-gym bench: job {job.scenario}/{job.entrant.name} (episodes {job.episodes[0]}.."
                        f"{job.episodes[-1]}) failed: {first}")
                    errors.append({"scenario": job.scenario, "entrant": job.entrant.name, "error": err})
                else:
                    for row in result["rows"]:
                        row["versions"] = dict(row["versions"], git=commit)
                        row["code_id"] = plan.code_id
                    for tr in result["traces"]:
                        tr["code_id"] = plan.code_id
                    twriter.write(result["traces"])  # traces first: a row implies its trace
                    writer.write(result["rows"])
                    eps_done += len(result["rows"])
                finished += 1
                bar.update(1, episodes=eps_done)
                if stop_after is not None and finished >= stop_after:
                    raise StopRun(f"stopped after {finished} of {len(plan.jobs)} jobs")
        finally:
            results.close()  # stops the backend's pending jobs when interrupted
            bar.close()
            writer.close()
            twriter.close()
            if hasattr(be, "shutdown"):
                be.shutdown()
    uniq = {}
    for r in read_jsonl(results_path):
        if "metrics" in r and row_key(r) in plan.expected:
            uniq.setdefault(row_key(r), r)  # a key written twice (two runs racing) counts once
    rows = sorted(uniq.values(), key=lambda r: (plan.scenarios.index(r["scenario"]), r["entrant"], r["seed"]))
    t_jobs = time.perf_counter() - t_start - t_plan
    from . import report as R

    summary = R.aggregate(rows, plan)
    table = R.format_table(summary, plan)
    (out / "table.txt").write_text(table + "\n", encoding="utf-8")
    R.write_summary_csv(out / "summary.csv", summary, plan)
    result = {"plan": plan, "rows": rows, "summary": summary, "errors": errors, "table": table, "out": out,
              "plots": [], "phases": {"plan_s": t_plan, "jobs_s": t_jobs}}
    if report:
        seen, traces = set(), []
        for t in read_jsonl(traces_path):  # one trace per row (a resumed job may have written one twice)
            k = row_key(t)
            if k in uniq and k not in seen:
                seen.add(k)
                traces.append(t)
        result["plots"] = R.write_report(out, summary, plan, traces, errors=errors, plots=plots, command=command,
                                         phases=result["phases"], progress=progress)
    result["wall_s"] = time.perf_counter() - t_start
    return result


def _make_backend(name, workers, address):
    from .backends import make_backend

    return make_backend(name, workers, address)


# ---------------------------------------------------------------------------------------
# Command line
# ---------------------------------------------------------------------------------------
def _csv_list(text, allowed, what):
    items = [x.strip() for x in text.split(",") if x.strip()] if text.strip().lower() not in ("", "none") else []
    bad = [x for x in items if x not in allowed]
    if bad:
        raise argparse.ArgumentTypeError(f"unknown {what} {bad}; allowed: {', '.join(allowed)}")
    return items


def build_parser() -> argparse.ArgumentParser:
    default_workers = max(1, min(2, os.cpu_count() or 1))
    p = argparse.ArgumentParser(
        prog="quad-gym bench",
        description="Benchmark AGDI, the baseline controllers and learned policies on a fixed scenario suite "
                    "(train/scenarios.py). Writes OUT/results.jsonl (one row per episode, as jobs finish), "
                    "summary.csv, table.txt and report.md with PNG plots.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    from .policy import TRUST_PICKLE_HELP

    p.add_argument("--controllers", default=",".join(CONTROLLER_NAMES),
                   help=f"comma-separated controllers ({', '.join(CONTROLLER_NAMES)}), or 'none'")
    p.add_argument("--policy", action="append", default=[], metavar="PATH[:NAME]",
                   help="a learned policy: a folder with policy.safetensors, policy.json, obs_norm.json and "
                        "config.json, or such a .safetensors file (train.policy.load_policy); loading runs no code "
                        "from the files (a legacy SB3 .zip needs --trust-pickle); repeatable")
    p.add_argument("--trust-pickle", action="store_true", help=TRUST_PICKLE_HELP)
    p.add_argument("--no-shipped", action="store_true", help="leave out the shipped policies of train/policies/")
    p.add_argument("--scenarios", default=",".join(DEFAULT_SCENARIOS),
                   help=f"comma-separated scenarios ({', '.join(SCENARIOS)})")
    p.add_argument("--episodes", type=int, default=DEFAULT_EPISODES, help="episodes per scenario and entrant")
    p.add_argument("--seed", type=int, default=EVAL_SEED_BASE,
                   help="seed base: episode e of a scenario is seeded base + scenario offset + e")
    p.add_argument("--allow-training-seeds", action="store_true",
                   help="allow a --seed base below 2e9 (overlapping train/'s training or model-selection seeds)")
    p.add_argument("--out", default="results/bench", help="output folder")
    p.add_argument("--workers", type=int, default=default_workers,
                   help="processes of the local backend (1: run in this process); CPUs of a local Ray")
    p.add_argument("--backend", choices=("local", "ray"), default="local",
                   help="where the jobs run (ray: pip install 'quad_gym[ray]')")
    p.add_argument("--ray-address", default=None, help="address of a Ray cluster (default: start a local Ray)")
    p.add_argument("--full", action="store_true", help="full-length episodes (helix_paper: the paper's 100 s)")
    p.add_argument("--chunk", type=int, default=DEFAULT_CHUNK, help="episodes per job (batched in one vector env)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--resume", dest="resume", action="store_true", default=True,
                   help="keep the episodes already in OUT/results.jsonl and fly only the missing ones")
    g.add_argument("--fresh", dest="resume", action="store_false", help="discard OUT/results.jsonl and start over")
    p.add_argument("--episode-length", type=float, default=None, metavar="S",
                   help="cap every episode at S seconds (quick smoke runs; the numbers are then not the benchmark's)")
    p.add_argument("--stop-after", type=int, default=None, metavar="K",
                   help="stop after K jobs, as if interrupted (finish later with the same command)")
    p.add_argument("--no-plots", action="store_true", help="write report.md without the PNG plots")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    return p


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        controllers = _csv_list(args.controllers, CONTROLLER_NAMES, "controller(s)")
        scenarios = _csv_list(args.scenarios, list(SCENARIOS), "scenario(s)")
        if not scenarios:
            raise argparse.ArgumentTypeError("--scenarios: give at least one scenario")
        policies = [parse_policy_arg(t) for t in args.policy]
    except (argparse.ArgumentTypeError, ValueError) as e:
        parser.error(str(e))
    if args.episodes < 1:
        parser.error("--episodes must be >= 1")
    if args.chunk < 1:
        parser.error("--chunk must be >= 1")
    if args.workers < 1:
        parser.error("--workers must be >= 1")
    if args.stop_after is not None and args.stop_after < 1:
        parser.error("--stop-after must be >= 1")
    if args.episode_length is not None and not (math.isfinite(args.episode_length) and args.episode_length > 0):
        parser.error("--episode-length must be > 0")
    try:
        check_seed_base(args.seed, args.episodes, force=args.allow_training_seeds)
    except ValueError as e:
        parser.error(str(e))
    command = "quad-gym bench " + " ".join(shlex.quote(a) for a in argv)
    try:
        res = run_bench(args.out, scenarios=scenarios, controllers=controllers, policies=policies,
                        shipped=not args.no_shipped, episodes=args.episodes, base=args.seed, full=args.full,
                        length_cap=args.episode_length, chunk=args.chunk, backend=args.backend,
                        workers=args.workers, ray_address=args.ray_address, resume=args.resume,
                        stop_after=args.stop_after, progress=not args.no_progress, plots=not args.no_plots,
                        command=command.strip(), log=lambda m: print(m, file=sys.stderr, flush=True),
                        trust_pickle=args.trust_pickle)
    except StopRun as e:
        print(f"quad-gym bench: {e}; the finished episodes are in {Path(args.out) / RESULTS_FILE} "
              "(rerun the same command to resume)", file=sys.stderr)
        return 3
    except KeyboardInterrupt:
        print(f"\nquad-gym bench: interrupted; the finished episodes are in {Path(args.out) / RESULTS_FILE} "
              "(rerun the same command to resume)", file=sys.stderr)
        return 130
    except RuntimeError as e:  # e.g. --backend ray without Ray installed
        print(f"quad-gym bench: {e}", file=sys.stderr)
        return 2
    print(res["table"])
    ph = res["phases"]
    print(f"\n{len(res['rows'])} episodes in {res['wall_s']:.1f} s (loading entrants {ph['plan_s']:.1f} s, "
          f"episodes {ph['jobs_s']:.1f} s, report {ph.get('report_s', 0.0):.1f} s); results: {res['out'] / RESULTS_FILE}, "
          f"summary: {res['out'] / 'summary.csv'}, report: {res['out'] / 'report.md'}", flush=True)
    return 1 if res["errors"] else 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
