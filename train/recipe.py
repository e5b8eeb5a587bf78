"""Recipes: how a shipped entrant is trained, as data (``train/recipes/<entrant>.toml``).

    quad-gym train --recipe ppo_residual_agdi --dry-run     # the stages, steps and an estimated wall time
    quad-gym train --recipe ppo_residual_agdi               # train, select, package: runs/recipes/<name>/
    quad-gym train --recipe ppo_tracker --seeds 1 --out runs/t1   # one run of each stage
    quad-gym train --recipe my_variant.toml                        # a recipe file of your own

A recipe file holds ``description``, ``seeds`` (runs in the set) and ``[[stages]]``, in order. A stage:

* ``name``: a plain folder name, unique in the recipe;
* ``steps``: the runs' step counter at the end of the stage (their ``total_timesteps``; a resumed stage
  continues the counter of the stage it resumes, a warm start starts it at 0);
* where it starts: nothing (the first stage: fresh runs), ``resume = "STAGE"`` (continue that earlier stage's
  runs from their last checkpoint: same seeds, optimiser and counter, ``quad-gym train --resume``) or
  ``warm_start = "STAGE"`` (fresh runs that begin from that earlier stage's chosen policies, run k from run k,
  :mod:`train.warm_start`);
* ``seed``: the first run's training seed (fresh and warm-started stages; run k's is ``train.sets.run_seeds``);
* ``preset`` (first stage only) and ``[stages.config]``: the TrainConfig fields that differ from the preset /
  the defaults (first stage) or from the stage it starts from (a config delta);
* ``policy``: the checkpoint the stage hands on and, for the last stage, ships: ``final``, ``best`` (its
  validation-best) or ``selected`` (chosen after training by ``quad-gym select`` on ``[stages.selection]``:
  ``targets``, ``chatter``, ``survival`` (``{scenario = bound}``), ``episodes``, ``seed``, ``since``, ``rank``,
  ``reference``, its options).

Recipes name data only: registered names (presets, controllers, bench scenarios, tasks), never a module or a
class. :func:`load_recipe` checks everything (fields, values, every stage's full TrainConfig, the selection) and
raises a one-line ``ValueError`` naming the recipe, the stage and the field before anything is trained.

:func:`run_recipe` trains into ``OUT/stages/<stage>/`` (a policy set per stage), runs the stage's selection,
packages a stage that a later one warm-starts from in ``OUT/handoff/<stage>/`` (as ``train.ship_set`` does: the
later stage reads it like a shipped set, lineage included) and the last stage in ``OUT/<recipe name>/``, the
entrant. It resumes where it stopped: a finished stage (``recipe_stage.json``), a finished run and a finished
selection are not redone; an interrupted run continues from its last checkpoint (which, like any resume, reseeds
its episodes: the result is then not bit-identical to an uninterrupted run).
"""

from __future__ import annotations

import importlib
import json
import math
import shutil
import statistics
import sys
import tomllib
from dataclasses import dataclass, field, fields, replace
from pathlib import Path

from quad_gym import plugins
from quad_gym.plugins import controller_names

from .config import VALIDATION_SEED_BASE, TrainConfig, _is_int, _is_safe_name
from .presets import PRESETS
from .run_folder import SET_FILE
from .set_folder import DONE_STATUSES, run_seeds
from .ship import package
from .train import train as train_one

__all__ = ["RECIPES_DIR", "Recipe", "Stage", "Selection", "recipe_names", "load_recipe", "plan", "run_recipe",
           "describe", "shrink"]

RECIPES_DIR = Path(__file__).resolve().parent / "recipes"
POLICIES_DIR = Path(__file__).resolve().parent / "policies"
STAGE_DONE_FILE = "recipe_stage.json"
CHECKPOINTS = ("final", "best", "selected")
RANKS = ("worst", "misses")
_TOP_KEYS = ("description", "seeds", "stages")
_STAGE_KEYS = ("name", "steps", "seed", "resume", "warm_start", "preset", "config", "policy", "selection")
_SELECTION_KEYS = ("targets", "chatter", "survival", "episodes", "seed", "since", "rank", "reference")
# Fields a stage sets itself (steps, seed), or the runner does (folders, the warm-start source).
_STAGE_OWNED = {"total_timesteps": "steps", "seed": "seed", "output_dir": "--out", "run_name": "the stage name",
                "init_policy": "warm_start"}


@dataclass(frozen=True)
class Selection:
    """``quad-gym select``'s settings for a stage (``train.scenario_select``)."""

    targets: dict
    chatter: dict = field(default_factory=dict)
    survival: dict = field(default_factory=dict)
    episodes: int = 16
    seed: int = VALIDATION_SEED_BASE + 500_000_000
    since: int = 0
    rank: str = "worst"
    reference: str = "agdi"
    length_cap: float | None = None  # s; shortens every selection episode (shrink(): tests, smoke runs)

    def argv(self, set_dir: Path, bench_dir: Path) -> list[str]:
        """The ``quad-gym select`` command line that runs it (without ``length_cap``, which has no flag)."""
        def bounds(d):
            return ",".join(f"{k}={v!r}" for k, v in d.items())

        argv = [str(set_dir), "--targets", bounds(self.targets)]
        if self.chatter:
            argv += ["--chatter", bounds(self.chatter)]
        if self.survival:
            argv += ["--survival", bounds(self.survival)]
        return argv + ["--episodes", str(self.episodes), "--seed", str(self.seed), "--since", str(self.since),
                       "--rank", self.rank, "--reference", self.reference, "--out", str(bench_dir), "--no-progress"]


@dataclass(frozen=True)
class Stage:
    name: str
    steps: int
    start: str  # "fresh" | "resume" | "warm"
    source: str | None  # the stage it resumes or warm-starts from
    seed: int | None  # the first run's seed (fresh / warm); a resumed stage keeps its runs' seeds
    config: dict  # the stage's full TrainConfig fields, without the per-run ones (_STAGE_OWNED)
    delta: dict  # what the recipe file says for the stage
    policy: str
    selection: Selection | None


@dataclass(frozen=True)
class Recipe:
    name: str
    description: str
    seeds: int
    stages: tuple
    path: Path | None = None

    def stage(self, name: str) -> Stage:
        return next(s for s in self.stages if s.name == name)


def recipe_names() -> list[str]:
    return sorted(p.stem for p in RECIPES_DIR.glob("*.toml"))


def load_recipe(name_or_path) -> Recipe:
    """A shipped recipe by name (``train/recipes/<name>.toml``) or a recipe file by path, checked."""
    text = str(name_or_path)
    path = Path(text)
    if not text.endswith(".toml"):
        if text not in recipe_names():
            raise ValueError(f"--recipe {text!r}: unknown recipe; known: {', '.join(recipe_names())}")
        path = RECIPES_DIR / f"{text}.toml"
    try:
        doc = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"--recipe {text}: file not found") from None
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"recipe {path}: not valid TOML ({e})") from None
    return parse_recipe(doc, path.stem, path)


def _where(recipe: str, stage: str | None, key: str) -> str:
    return f"recipe {recipe}" + (f", stage {stage}" if stage else "") + f": {key}"


def _unknown(keys, allowed, where) -> None:
    extra = [k for k in keys if k not in allowed]
    if extra:
        raise ValueError(f"{where}: unknown field {extra[0]!r}; allowed: {', '.join(allowed)}")


def _int(v, low: int, what: str) -> int:
    if not _is_int(v) or v < low:
        raise ValueError(f"{what}: must be an integer >= {low}, got {v!r}")
    return v


def parse_recipe(doc: dict, name: str, path: Path | None = None) -> Recipe:
    """A :class:`Recipe` from a parsed recipe document (see the module docstring), every stage checked."""
    _unknown(doc, _TOP_KEYS, f"recipe {name}")
    seeds = _int(doc.get("seeds"), 1, _where(name, None, "seeds"))
    description = doc.get("description", "")
    if not isinstance(description, str):
        raise ValueError(f"{_where(name, None, 'description')}: must be text, got {description!r}")
    raw = doc.get("stages")
    if not isinstance(raw, list) or not raw or not all(isinstance(s, dict) for s in raw):
        raise ValueError(f"{_where(name, None, 'stages')}: must be a non-empty list of [[stages]] tables")
    stages: list[Stage] = []
    every = [st.get("name") for st in raw]
    for k, st in enumerate(raw):
        stages.append(_parse_stage(name, k, st, stages, every))
    recipe = Recipe(name, description, seeds, tuple(stages), path)
    plan(recipe)  # every run's full config, checked now: nothing is trained from a recipe that fails later
    return recipe


def _parse_stage(recipe: str, index: int, st: dict, earlier: list[Stage], every: list) -> Stage:
    label = st.get("name", f"#{index + 1}")
    where = lambda key: _where(recipe, label, key)  # noqa: E731
    _unknown(st, _STAGE_KEYS, _where(recipe, label, "field"))
    if not _is_safe_name(st.get("name")) or st["name"] in {s.name for s in earlier}:
        raise ValueError(f"{where('name')}: must be a plain folder name unique in the recipe, got {st.get('name')!r}")
    steps = _int(st.get("steps"), 1, where("steps"))
    starts = [k for k in ("resume", "warm_start") if k in st]
    if len(starts) > 1:
        raise ValueError(f"{where('resume')}: a stage resumes or warm-starts, not both")
    start, source = ("fresh", None) if not starts else ({"resume": "resume", "warm_start": "warm"}[starts[0]],
                                                          st[starts[0]])
    names = [s.name for s in earlier]
    if start == "fresh" and earlier:
        raise ValueError(f"{where('resume')}: a later stage must start from an earlier one (resume = \"STAGE\" or "
                         f"warm_start = \"STAGE\"; earlier stages: {', '.join(names)})")
    if start != "fresh" and source not in names:
        what = ("this stage itself" if source == st["name"] else "a later stage" if source in every
                else "a missing stage")
        raise ValueError(f"{where(starts[0])}: {source!r} is {what}; it must name an earlier stage "
                         f"({', '.join(names) or 'none: the first stage starts fresh'})")
    src = next((s for s in earlier if s.name == source), None)
    if start == "resume":
        if "seed" in st:
            raise ValueError(f"{where('seed')}: a resumed stage keeps its runs' seeds; remove it")
        if steps <= src.steps:
            raise ValueError(f"{where('steps')}: a resumed stage continues the counter of {source} "
                             f"({src.steps}); must be more, got {steps}")
        seed = None
    else:
        seed = _int(st.get("seed"), 0, where("seed"))
    if "preset" in st and index:
        raise ValueError(f"{where('preset')}: only the first stage starts from a preset")
    delta = st.get("config", {})
    if not isinstance(delta, dict):
        raise ValueError(f"{where('config')}: must be a table of TrainConfig fields")
    config = _stage_config(st.get("preset"), src, delta, where)
    policy = st.get("policy", "final")
    if policy not in CHECKPOINTS:
        raise ValueError(f"{where('policy')}: must be one of {', '.join(CHECKPOINTS)}, got {policy!r}")
    selection = _parse_selection(st["selection"], where, config) if "selection" in st else None
    if (policy == "selected") != (selection is not None):
        raise ValueError(f"{where('policy')}: 'selected' and a [stages.selection] table go together "
                         f"(policy {policy!r}, selection {'given' if selection else 'none'})")
    if policy == "best" and not config.get("eval_freq"):
        raise ValueError(f"{where('policy')}: 'best' needs validation during training (eval_freq > 0)")
    stage = Stage(st["name"], steps, start, source, seed, config, dict(delta), policy, selection)
    _check_configs(stage, where)
    return stage


def _stage_config(preset_name, src: Stage | None, delta: dict, where) -> dict:
    allowed = [f.name for f in fields(TrainConfig) if f.name not in _STAGE_OWNED]
    for key in delta:
        if key in _STAGE_OWNED:
            raise ValueError(f"{where('config')}: {key!r} is set by the stage's {_STAGE_OWNED[key]}, not in config")
        if key not in allowed:
            raise ValueError(f"{where('config')}: unknown TrainConfig field {key!r}; allowed: {', '.join(allowed)}")
    if preset_name is not None and preset_name not in PRESETS:
        raise ValueError(f"{where('preset')}: unknown preset {preset_name!r}; known: {', '.join(sorted(PRESETS))}")
    rc = delta.get("reference_controller")
    if rc is not None:
        if rc not in controller_names():  # a recipe names data, never a module: no 'module:Class' here
            raise ValueError(f"{where('config')}: reference_controller must be a registered controller name "
                             f"({', '.join(controller_names())}), got {rc!r}")
    base = dict(src.config) if src else {k: v for k, v in PRESETS.get(preset_name, {}).items()
                                          if k not in _STAGE_OWNED}
    base.update(delta)
    return base


def _check_configs(stage: Stage, where) -> None:
    """Every field value, through TrainConfig's own validation (run 0's config of the stage)."""
    try:
        TrainConfig.from_dict({**stage.config, "total_timesteps": stage.steps, "seed": stage.seed or 0})
    except ValueError as e:
        raise ValueError(f"{where('config')}: {e}") from None


def _parse_selection(sel, where, config: dict) -> Selection:
    if not isinstance(sel, dict):
        raise ValueError(f"{where('selection')}: must be a table")
    _unknown(sel, _SELECTION_KEYS, where("selection"))
    if not config.get("keep_evaluated_policies"):
        raise ValueError(f"{where('selection')}: needs keep_evaluated_policies = true (the candidates)")
    scenarios = _scenario_names()
    for key in ("targets", "chatter", "survival"):
        bounds = sel.get(key, {})
        if not isinstance(bounds, dict) or (key == "targets" and not bounds):
            raise ValueError(f"{where('selection.' + key)}: must be a table {{scenario = bound}}"
                             + (" with at least one target" if key == "targets" else ""))
        for s, b in bounds.items():
            if s not in scenarios:
                raise ValueError(f"{where('selection.' + key)}: unknown scenario {s!r}; allowed: "
                                 f"{', '.join(scenarios)}")
            if isinstance(b, bool) or not isinstance(b, (int, float)) or not math.isfinite(b) or b <= 0 or (
                    key == "survival" and b > 1):
                raise ValueError(f"{where('selection.' + key)}: {s}'s bound must be a number > 0"
                                 + (" and <= 1" if key == "survival" else "") + f", got {b!r}")
    episodes = _int(sel.get("episodes", 16), 1, where("selection.episodes"))
    seed = sel.get("seed", VALIDATION_SEED_BASE + 500_000_000)
    if not _is_int(seed) or not VALIDATION_SEED_BASE <= seed < 2 * VALIDATION_SEED_BASE - 100_000:
        raise ValueError(f"{where('selection.seed')}: must be a validation seed in [{VALIDATION_SEED_BASE}, "
                         f"{2 * VALIDATION_SEED_BASE - 100_000}), got {seed!r}")
    since = _int(sel.get("since", 0), 0, where("selection.since"))
    rank = sel.get("rank", "worst")
    if rank not in RANKS:
        raise ValueError(f"{where('selection.rank')}: must be one of {', '.join(RANKS)}, got {rank!r}")
    reference = sel.get("reference", "agdi")

    if reference not in controller_names():
        raise ValueError(f"{where('selection.reference')}: unknown controller {reference!r}; allowed: "
                         f"{', '.join(controller_names())}")
    return Selection(dict(sel["targets"]), dict(sel.get("chatter", {})), dict(sel.get("survival", {})), episodes,
                     seed, since, rank, reference)


def _scenario_names() -> tuple:
    # The bench's scenario names, looked up at run time: training code imports nothing of the bench (the
    # selection itself runs as the registered `select` command, _select_command).

    return tuple(importlib.import_module("quad_gym.bench.scenarios").SCENARIOS)


# ---------------------------------------------------------------------------------------
# the plan: every run's config, stage by stage
# ---------------------------------------------------------------------------------------
def plan(recipe: Recipe, n_seeds: int | None = None, out=None) -> list[list[TrainConfig]]:
    """Per stage, the TrainConfig of each of the ``n_seeds`` runs (``output_dir`` the stage's set folder, the
    warm-start source its run in ``OUT/handoff/``); raises naming ``--seeds`` for a bad count."""
    n = recipe.seeds if n_seeds is None else n_seeds
    if not _is_int(n) or n < 1:
        raise ValueError(f"--seeds: the number of runs must be an integer >= 1, got {n!r}")
    out = Path(out) if out is not None else Path("runs") / "recipes" / recipe.name

    configs: dict[str, list[TrainConfig]] = {}
    for st in recipe.stages:
        stage_dir = out / "stages" / st.name
        runs = []
        if st.start == "resume":
            for prev in configs[st.source]:
                runs.append(prev.replace(**st.delta, total_timesteps=st.steps, output_dir=str(stage_dir)))
        else:
            first = TrainConfig.from_dict({**st.config, "total_timesteps": st.steps, "seed": st.seed})
            try:
                seeds = run_seeds(first, n)
            except ValueError as e:
                raise ValueError(f"recipe {recipe.name}, stage {st.name}: {e}") from None
            for k, s in enumerate(seeds):
                extra = {"init_policy": str(out / "handoff" / st.source / f"seed{configs[st.source][k].seed}")
                         } if st.start == "warm" else {}
                runs.append(first.replace(seed=s, output_dir=str(stage_dir), run_name=f"seed{s}", **extra))
        configs[st.name] = runs
    return [configs[st.name] for st in recipe.stages]


def shrink(recipe: Recipe, steps: int, length_cap: float = 1.0, **overrides) -> Recipe:
    """The recipe at a small scale (tests, smoke runs): each stage trains ``steps`` env steps (a resumed stage
    ``steps`` more than its source), every stage's config gets ``overrides``, selections fly 1 episode of at
    most ``length_cap`` s; the stages, warm starts and selections stay as they are."""
    stages, by_name = [], {}
    for st in recipe.stages:
        total = steps + (by_name[st.source].steps if st.start == "resume" else 0)
        delta, config = {**st.delta, **overrides}, {**st.config, **overrides}
        sel = st.selection
        if sel is not None:
            since = by_name[st.source].steps if sel.since and st.start == "resume" else 0
            sel = replace(sel, episodes=1, since=since, length_cap=length_cap)
        new = replace(st, steps=total, delta=delta, config=config, selection=sel)
        stages.append(new)
        by_name[st.name] = new
    small = replace(recipe, stages=tuple(stages))
    plan(small)
    return small


# ---------------------------------------------------------------------------------------
# dry run
# ---------------------------------------------------------------------------------------
def _lineage_rates(entrant: str) -> list[list[float]] | None:
    """The shipped set's measured env steps per second of each stage of each run (its ``stages.jsonl`` and
    ``run_info.json``: wall clock with validation, on the machine that trained it), or None."""
    folder = POLICIES_DIR / entrant
    try:
        runs = [folder / r for r in json.loads((folder / "set.json").read_text())["runs"]]
    except FileNotFoundError:
        runs = [folder]  # a single shipped run (train.ship: its run info is metrics.json's "training")
    except (OSError, ValueError, KeyError):
        return None
    rates = []
    for run in runs:
        infos = []
        stages = run / "stages.jsonl"
        try:
            if stages.exists():
                infos = [json.loads(line).get("run_info") for line in stages.read_text().splitlines() if line.strip()]
            info = run / "run_info.json"
            infos.append(json.loads(info.read_text()) if info.exists()
                         else json.loads((run / "metrics.json").read_text())["training"])
        except (OSError, ValueError, KeyError):
            return None
        rates.append([(i or {}).get("steps_per_s") for i in infos])
    return rates


def estimate(recipe: Recipe, n_seeds: int) -> tuple[list[float], str]:
    """Estimated training seconds of each stage (all its runs, one after the other) and how it was estimated."""
    rates = _lineage_rates(recipe.name)
    per_stage = []
    if rates and all(len(r) == len(recipe.stages) for r in rates):
        per_stage = [statistics.median(r[k] for r in rates if r[k]) for k in range(len(recipe.stages))]
        how = (f"each stage's env steps / the median steps/s the shipped runs of train/policies/{recipe.name} "
               "measured in that stage (run_info.json, stages.jsonl, metrics.json; validation included, selection "
               "benches not)")
    else:
        every = [v for name in recipe_names() for r in (_lineage_rates(name) or []) for v in r if v]
        rate = statistics.median(every) if every else None
        per_stage = [rate] * len(recipe.stages)
        how = ("env steps / the median steps/s measured over every stage of every shipped set (this entrant's "
               "own runs recorded none per stage; validation included, selection benches not)")
    seconds = []
    prev = {}
    for st, rate in zip(recipe.stages, per_stage):
        trained = st.steps - (prev[st.source] if st.start == "resume" else 0)
        prev[st.name] = st.steps
        seconds.append(n_seeds * trained / rate if rate else math.nan)
    return seconds, how


def describe(recipe: Recipe, n_seeds: int | None = None, out=None) -> str:
    """The ``--dry-run`` text: the stages, their steps and seeds, and the estimated wall time."""
    n = recipe.seeds if n_seeds is None else n_seeds
    configs = plan(recipe, n, out)
    seconds, how = estimate(recipe, n)
    out = Path(out) if out is not None else Path("runs") / "recipes" / recipe.name
    lines = [f"recipe {recipe.name}: {len(recipe.stages)} stage(s) x {n} run(s) -> {out / recipe.name}",
             f"{'stage':<12} {'starts':<22} {'steps':>12}  {'policy':<9} {'est. wall':>10}  run seeds"]
    for st, runs, s in zip(recipe.stages, configs, seconds):
        start = {"fresh": "fresh", "resume": f"resume {st.source}", "warm": f"warm start {st.source}"}[st.start]
        bound = "<=" if runs[0].stop_rmse is not None or runs[0].max_wall_s is not None else ""
        lines.append(f"{st.name:<12} {start:<22} {st.steps:>12,}  {st.policy:<9} {bound + _hms(s):>10}  "
                     + ", ".join(str(c.seed) for c in runs))
        if st.delta and st.start != "fresh":
            lines.append(f"{'':<12} changes: " + ", ".join(f"{k}={json.dumps(v)}" for k, v in st.delta.items()))
        if st.selection:
            argv = st.selection.argv(Path("SET"), Path("BENCH"))[1:-3]
            lines.append(f"{'':<12} then quad-gym select SET " + " ".join(argv))
    lines.append(f"estimated wall time: {_hms(sum(seconds))} for training ({how}; '<=': the stage may stop "
                 "earlier, at stop_rmse or max_wall_s)")
    return "\n".join(lines)


def _hms(s: float) -> str:
    if not math.isfinite(s):
        return "unknown"
    return f"{s / 3600:.1f} h" if s >= 3600 else f"{s / 60:.1f} min" if s >= 60 else f"{s:.0f} s"


# ---------------------------------------------------------------------------------------
# the run
# ---------------------------------------------------------------------------------------
def _selector():
    """``select()`` of the module behind ``quad-gym select``, found through the command registry (the
    composition root), so that training code imports nothing of the bench that selection flies."""


    entry = plugins.load(plugins.COMMANDS, "select", "command")
    return sys.modules[entry.__module__].select


def _same_config(path: Path, config: TrainConfig) -> bool:
    try:
        have = json.loads(path.read_text())
    except (OSError, ValueError):
        return False
    return TrainConfig.from_dict({**have, "output_dir": config.output_dir}).to_dict() == config.to_dict()


def _run_done(config: TrainConfig) -> bool:
    run = Path(config.output_dir) / config.name
    try:
        status = json.loads((run / "run_info.json").read_text()).get("status")
    except (OSError, ValueError):
        return False
    return status in DONE_STATUSES and _same_config(run / "config.json", config)


def _write_set(stage_dir: Path, name: str, runs: list[TrainConfig]) -> None:
    stage_dir.mkdir(parents=True, exist_ok=True)
    meta = {"name": name, "config": runs[0].replace(run_name=None, output_dir=".", init_policy=None).to_dict(),
            "seeds": [c.seed for c in runs], "runs": [c.name for c in runs]}
    (stage_dir / SET_FILE).write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n")


def _train_stage(st: Stage, runs: list[TrainConfig], stage_dir: Path, out: Path, train_fn, log) -> None:
    for c in runs:
        run_dir = stage_dir / c.name
        if _run_done(c):
            log(f"  {st.name}/{c.name}: done")
            continue
        if st.start == "resume" and not run_dir.exists():  # continue a copy: the source stage stays as it was
            src = out / "stages" / st.source / c.name
            tmp = stage_dir / f".copy-{c.name}"
            shutil.rmtree(tmp, ignore_errors=True)
            shutil.copytree(src, tmp)
            tmp.rename(run_dir)
        has_ckpt = (run_dir / "checkpoints" / "last.json").exists()
        log(f"  {st.name}/{c.name}: {'resuming' if has_ckpt else 'training'} to {c.total_timesteps:,} steps")
        train_fn(c, resume=has_ckpt, overwrite=not has_ckpt)


SELECTION_FILE = "selection.json"  # what quad-gym select writes in each run


def _select(st: Stage, stage_dir: Path, runs: list[TrainConfig], log) -> None:
    sel = st.selection
    settings = (sel.targets, sel.chatter, sel.survival, sel.episodes, sel.seed, sel.since, sel.rank, sel.reference,
                sel.length_cap)

    def done(c):
        try:
            doc = json.loads((stage_dir / c.name / SELECTION_FILE).read_text())
        except (OSError, ValueError):
            return False
        return (stage_dir / c.name / "selected_policy.safetensors").exists() and settings == tuple(
            doc.get(k) for k in ("targets", "chatter", "survival", "episodes", "seed", "since", "rank", "reference",
                                 "length_cap"))

    if all(done(c) for c in runs):
        log(f"  {st.name}: selection done")
        return
    log(f"  {st.name}: quad-gym select {' '.join(sel.argv(stage_dir, stage_dir / 'selection_bench'))}")
    _selector()([stage_dir], sel.targets, sel.chatter, sel.reference, sel.episodes, sel.seed,
                stage_dir / "selection_bench", progress=False, log=log, length_cap=sel.length_cap, since=sel.since,
                survival=sel.survival, rank=sel.rank)


def run_recipe(recipe: Recipe, n_seeds: int | None = None, out=None, log=print, train_fn=None) -> Path:
    """Train, select and package ``recipe`` (``n_seeds`` runs, default the recipe's) into ``out`` (default
    ``runs/recipes/<name>``); returns the packaged set, ``OUT/<recipe name>/``. Resumes where it stopped."""

    train_fn = train_fn or train_one
    n = recipe.seeds if n_seeds is None else n_seeds
    out = Path(out) if out is not None else Path("runs") / "recipes" / recipe.name
    configs = plan(recipe, n, out)  # every config checked before anything is written
    handoffs = {st.source for st in recipe.stages if st.start == "warm"}
    final = out / recipe.name
    for k, (st, runs) in enumerate(zip(recipe.stages, configs)):
        stage_dir = out / "stages" / st.name
        marker = stage_dir / STAGE_DONE_FILE
        want = {"recipe": recipe.name, "stage": st.name, "runs": [c.name for c in runs], "steps": st.steps}
        if marker.exists() and json.loads(marker.read_text()) == want:
            log(f"stage {st.name}: done")
            continue
        log(f"stage {st.name} ({k + 1}/{len(recipe.stages)}): {len(runs)} run(s) to {st.steps:,} steps")
        _write_set(stage_dir, st.name, runs)
        _train_stage(st, runs, stage_dir, out, train_fn, log)
        if st.selection is not None:
            _select(st, stage_dir, runs, log)
        last = k == len(recipe.stages) - 1
        if st.name in handoffs or last:
            dest_root, name = (out, recipe.name) if last else (out / "handoff", st.name)
            package(stage_dir, name, recipe.description, f"quad-gym train --recipe {recipe.name}",
                    dest_root=dest_root, checkpoint=st.policy)
        marker.write_text(json.dumps(want) + "\n")
    return final
