"""What a benchmark run flies: its entrants (controllers, shipped and given policies, each
loaded once here to check it) and the jobs of the episodes not yet in the results.
"""

from __future__ import annotations

import importlib.util
from dataclasses import dataclass, field
from pathlib import Path

from quad_gym import plugins
from quad_gym import safe_io
from quad_gym.baselines.rollout import controller_class
from quad_gym.envs.batch import EnvConfig
from quad_gym.train.inference.actor import check_actor, extract_actor
from quad_gym.train.inference.augment import augmenter_spec
from quad_gym.train.inference.policy import load_policy, policy_files
from quad_gym.train.export.build import bench_entrants  # C exports fly through ctypes as controllers
from quad_gym.train.inference.sets import is_set, load_set
from quad_gym.train.run_folder import SHIPPED_DIR  # the shipped policies: train/policies/<name>/

from . import results
from .jobs import Entrant, Job, cap_tag, policy_interface
from .results import file_hash
from .scenarios import FULL_EPISODES, get_scenario

__all__ = ["BenchPlan", "make_plan", "plan_jobs", "discover_policies", "parse_policy_arg", "policy_name_from_path",
           "run_checkpoint", "CHECKPOINTS",
           "DEFAULT_EPISODES", "DEFAULT_CHUNK", "SHIPPED_DIR"]

DEFAULT_EPISODES = FULL_EPISODES  # the API's default: the full protocol (the command's: bench.scenarios.DEFAULT_SUITE)
DEFAULT_CHUNK = 32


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


CHECKPOINTS = ("final", "best", "selected")

#: Policy interface keys that belong to some action modes only.
MODE_ONLY_KEYS = {"reference_controller": ("residual", "residual_accel"), "residual_scale": ("residual",),
                  "residual_accel_scale": ("residual_accel",), "rate_gain": ("rates",), "rate_limits": ("rates",)}


def run_checkpoint(path: Path, checkpoint: str) -> Path:
    """The policy of a run folder that ``--checkpoint`` names: ``"best"``, its validation-best
    ``best_policy.safetensors`` (written by ``train.train`` at each new best validation
    evaluation); ``"selected"``, its ``selected_policy.safetensors`` (written by
    ``bench.select``); or the folder itself when it is a packaged run whose
    ``policy.*`` is that checkpoint (``train.ship`` records ``"policy_checkpoint"`` in its
    ``run_info.json``). ``"final"``, or a path that is not a run folder, is returned as given."""
    path = Path(path)
    if checkpoint == "final" or not (path.is_dir() and (path / "config.json").exists()):
        return path
    chosen = path / f"{checkpoint}_policy.safetensors"
    if chosen.exists():
        return chosen
    info = path / "run_info.json"
    try:
        packaged = info.exists() and safe_io.read_json(info, "run info file").get("policy_checkpoint") == checkpoint
    except (ValueError, AttributeError, OSError):
        packaged = False
    if not packaged:
        how = ("trained without validation evaluations" if checkpoint == "best" else
               "run quad-gym select on it first")
        raise ValueError(f"--checkpoint {checkpoint}: run folder {path} has no {chosen.name} ({how}); "
                         "use --checkpoint final")
    return path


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
            if d.is_dir() and ((d / "policy.safetensors").exists() or (d / "model.zip").exists() or is_set(d))]


def expand_sets(specs, log=print, allow_imports=()):
    """``[(path, name)]`` with every policy set (train.inference.sets) replaced by its runs, named
    ``<set>.<run>``; returns ``(specs, sets, skipped)``. A set that does not load (missing run,
    runs with different observation spaces) is one skipped entry with a one-line reason."""
    out, sets, skipped = [], {}, []
    for path, name in specs:
        if not is_set(path):
            out.append((path, name))
            continue
        try:
            runs = load_set(path, allow_imports)
        except (ValueError, FileNotFoundError) as e:
            log(f"quad-gym bench: skipping policy set {name!r}: {e}")
            skipped.append((name, str(path), str(e)))
            continue
        sets[name] = [f"{name}.{run}" for _, run in runs]
        out.extend((p, f"{name}.{run}") for p, run in runs)
    return out, sets, skipped


def _policy_entrant(path: Path, name: str, trust_pickle: bool = False, allow_imports=()):
    """``(Entrant, info, None)`` or ``(None, None, reason)`` after loading the policy once;
    ``info = {"actor": extract_actor(...) or None, "policy_env": {...}}``. Loading runs no code
    from the files (safetensors + JSON) unless ``trust_pickle`` lets a legacy SB3 zip load."""
    try:
        files = policy_files(path)
        pol = load_policy(path, torch_threads=1, trust_pickle=trust_pickle, allow_imports=allow_imports)
        cfg = pol.config
        ref = _controller_label(cfg.reference_controller)
        target = " (acceleration)" if cfg.residual and cfg.action_mode == "accel" else ""
        mode = f"residual{target} on {ref}" if cfg.residual else cfg.action_mode
        policy_env = policy_interface(pol.env_kwargs())
        for key, modes in MODE_ONLY_KEYS.items():  # settings another action mode would not accept
            if policy_env.get("action_mode") not in modes:
                policy_env.pop(key, None)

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
                      fingerprint=f"{name}-{file_hash(files)}", detail=detail, trust_pickle=trust_pickle,
                      allow_imports=tuple(allow_imports))

        return ent, {"actor": actor, "policy_env": policy_env, "obs_augment": augmenter_spec(cfg)}, None
    except ImportError as e:
        return None, None, f"learned policies need stable-baselines3 and torch (pip install 'quad_gym[rl]'): {e}"
    except Exception as e:  # noqa: BLE001 - any reason is reported, the run goes on
        msg = str(e)
        if str(path) not in msg:
            msg = f"{path}: {msg}"
        return None, None, f"{type(e).__name__}: {msg}"


def _controller_label(ref: str) -> str:
    """A reference controller as the report names it: its class name (``agdi`` -> ``AGDI``)."""

    ep = plugins.entry_points(plugins.CONTROLLERS).get(ref)
    target = ep.value if ep is not None else ref
    return target.rpartition(":")[2].strip() or ref


def _has_torch() -> bool:
    return importlib.util.find_spec("torch") is not None and importlib.util.find_spec("stable_baselines3") is not None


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
    policy_info: dict = field(default_factory=dict)  # entrant name -> {"actor", "policy_env", "obs_augment"}
    sets: dict = field(default_factory=dict)  # policy set name -> its runs' entrant names (train.inference.sets)
    code_id: str = ""
    jobs: list = field(default_factory=list)
    expected: set = field(default_factory=set)  # row keys of the complete run


def make_plan(scenarios, controllers, policies, episodes, base, full=False, length_cap=None, chunk=DEFAULT_CHUNK,
              shipped=True, log=print, shipped_dir=None, trust_pickle=False, checkpoint="final",
              allow_imports=(), exported=()) -> BenchPlan:
    """Entrants (loading each policy once to check it) and the episodes of a complete run.
    ``checkpoint="best"`` flies the validation-best policy (``best_policy.*``) of every run folder
    given in ``policies`` (a set's runs included) instead of its final one (``policy.*``),
    ``"selected"`` its ``selected_policy.*`` (:func:`run_checkpoint`); the shipped policies are
    packaged chosen checkpoints already."""
    if checkpoint not in CHECKPOINTS:
        raise ValueError(f"checkpoint must be one of {list(CHECKPOINTS)}, got {checkpoint!r}")
    entrants, skipped, policy_info = [], [], {}
    for c in controllers:
        entrants.append(Entrant(name=c, kind="controller", detail=controller_class(c).detail))
    for folder in exported:  # C exports (quad-gym export), flown through ctypes as controllers
        for name, spec, fingerprint, detail in bench_entrants(folder):
            entrants.append(Entrant(name=name, kind="exported", path=spec, fingerprint=fingerprint, detail=detail))
    own, own_sets, skipped = expand_sets([(Path(p), n) for p, n in policies], log, allow_imports)
    if checkpoint != "final":
        chosen = []
        for p, n in own:
            try:
                chosen.append((run_checkpoint(p, checkpoint), n))
            except ValueError as e:  # reported like a policy that does not load
                skipped.append((n, str(p), str(e)))
        own = chosen
    pol_specs, sets, skipped_shipped = expand_sets(discover_policies(shipped_dir) if shipped else [], log)
    pol_specs, skipped = pol_specs + own, skipped_shipped + skipped
    sets.update(own_sets)
    used = set(controllers)
    for path, name in pol_specs:
        base_name, k = name, 2
        while name in used:
            name, k = f"{base_name}-{k}", k + 1
        used.add(name)
        ent, info, reason = _policy_entrant(Path(path), name, trust_pickle, allow_imports)
        if ent is None:
            log(f"quad-gym bench: skipping policy {name!r}: {reason}")
            skipped.append((name, str(path), reason))
        else:
            entrants.append(ent)
            policy_info[ent.name] = info
    plan = BenchPlan(scenarios=list(scenarios), entrants=entrants, skipped=skipped, episodes=int(episodes),
                     base=int(base), full=bool(full), length_cap=length_cap, chunk=max(1, int(chunk)),
                     policy_info=policy_info, code_id=results.code_fingerprint(), sets=sets)
    for name in plan.scenarios:
        sc = get_scenario(name)
        sid = sc.fingerprint(full) + cap_tag(length_cap)
        for ent in entrants:
            for e in range(plan.episodes):
                plan.expected.add((name, sid, ent.name, ent.id, plan.code_id, sc.seed(e, base)))
    return plan


def _batches(plan: BenchPlan) -> list:
    """The entrants as lists flown together: each policy set's runs that share one policy
    interface and have exact actors in one list (their per-step Python work is then paid once
    for all of them), every other entrant alone."""
    by_name = {e.name: e for e in plan.entrants}
    in_set = {}
    for runs in plan.sets.values():
        present = [by_name[r] for r in runs if r in by_name]
        keyed = {}
        for ent in present:
            info = plan.policy_info.get(ent.name, {})
            if ent.kind != "policy" or info.get("actor") is None:
                continue
            key = repr((info.get("policy_env"), info.get("obs_augment")))
            keyed.setdefault(key, []).append(ent)
        for batch in keyed.values():
            for ent in batch:
                in_set[ent.name] = batch
    out, seen = [], set()
    for ent in plan.entrants:
        batch = in_set.get(ent.name, [ent])
        if batch[0].name not in seen:
            seen.add(batch[0].name)
            out.append(batch)
    return out


def plan_jobs(plan: BenchPlan, done: set) -> list:
    """Jobs for the episodes not in ``done``: each scenario's longest, then the rest, longest first
    (better packing on the workers); a set's runs (:func:`_batches`) share their jobs, each job the
    same episodes for every run."""
    jobs = []
    for name in plan.scenarios:
        sc = get_scenario(name)
        sid = sc.fingerprint(plan.full) + cap_tag(plan.length_cap)
        for batch in _batches(plan):
            missing = [e for e in range(plan.episodes)
                       if any((name, sid, ent.name, ent.id, plan.code_id, sc.seed(e, plan.base)) not in done
                              for ent in batch)]
            infos = [plan.policy_info.get(ent.name, {}) if ent.kind == "policy" else {} for ent in batch]
            for i in range(0, len(missing), plan.chunk):
                eps = tuple(missing[i:i + plan.chunk])
                jobs.append(Job(scenario=name, full=plan.full, entrants=tuple(batch), episodes=eps,
                                seeds=tuple(sc.seed(e, plan.base) for e in eps), trace_episode=0,
                                length_cap=plan.length_cap, actors=tuple(info.get("actor") for info in infos),
                                policy_env=infos[0].get("policy_env"), obs_augment=infos[0].get("obs_augment")))
    jobs.sort(key=lambda j: -j.cost)
    # Each scenario's longest job first, then the rest longest first: on a cold cache the
    # workers then compile different scenarios' kernels side by side, where two jobs of one
    # scenario had one worker wait for the other's compile (quad_gym._parallel_compile's lock).
    # Quick bench on empty caches, alternating: 88.5-89.0 s against 97.4-102.8 s, rows unchanged.
    first = {}
    for k, j in enumerate(jobs):
        first.setdefault(j.scenario, k)
    lead = set(first.values())
    jobs = [j for k, j in enumerate(jobs) if k in lead] + [j for k, j in enumerate(jobs) if k not in lead]
    # The first two jobs go to two workers at once: a policy job and a controller job build
    # different step kernels (the vector env's and the fused batch's), so on a cold cache
    # the two workers compile side by side instead of the same kernel twice.
    other = next((k for k, j in enumerate(jobs[1:], 1) if j.kind != jobs[0].kind), None) if jobs else None
    if other is not None and other > 1:
        jobs.insert(1, jobs.pop(other))
    return jobs
