"""``quad-gym select``: choose each run's checkpoint after training, on the scenarios the policy is judged on.

    quad-gym select runs/r21/oi05 \\
        --targets helix_paper=0.70,random_turbulence=0.70,hover_gusts=1.05,waypoints=1.05 \\
        --chatter helix_paper=2.0 --episodes 16 --seed 1500000000

The training-time validation keeps one "best" policy per run, judged on one task
(``TrainConfig.eval_task``). A residual policy is judged against its reference controller on
several scenarios at once, and a checkpoint that is best on one of them can lose on another.
A run trained with ``keep_evaluated_policies`` keeps the policy of every validation
evaluation (``evaluated/step_<steps>_policy.*``); this module flies all of them and the
reference controller through ``quad-gym bench`` (:func:`bench.run.run_bench`, the bench's own
episodes, metrics and IQM) and keeps, per run, the one that meets the targets best:

* ``ratio(scenario)`` = the policy's position-RMSE IQM over the controller's, on the same
  episodes; ``chatter ratio`` the same for rotor chatter (``--chatter SCENARIO=BOUND``);
* ``--survival SCENARIO=RATE``: a scenario where surviving is the target (e.g. ``hard=0.75``): it
  adds ``RATE / survived`` (the fraction of episodes not terminated) to the score, and its
  terminated episodes are scored this way instead of disqualifying;
* ``score`` = ``max(ratio / bound)`` over the targets, the chatter bounds and the survival
  targets: below 1 means every target is met on these episodes, and the score says by how much
  the worst one is missed or met;
* a policy with a terminated episode on a target or chatter scenario, or not flyable
  (:mod:`quad_gym.flyable`: saturation, power above 20 Hz, lag sensitivity) on any of the
  scenarios, is not eligible; among the
  others the lowest score wins, ties the earlier step (``--rank misses``: the fewest targets
  missed, then the lowest sum of ``ln(part)`` over the missed ones, how far they are missed in
  log units);
* ``--since STEPS`` leaves out the policies kept before that step (to choose within the stage
  that a ``quad-gym train --resume RUN --timesteps N`` added).

The chosen policy is copied to ``selected_policy.*`` in its run folder beside
``selection.json`` (every candidate's ratios and score, the settings); the bench folder gets
``selection.png`` (each run's ratios / bounds against the step, the chosen one marked); ``quad-gym bench
--checkpoint selected`` flies it, ``python -m quad_gym.train.ship --checkpoint selected`` ships it.

``--among trials`` chooses a sweep's setting (:mod:`train.sweep`) instead: every trial's
validation-best model flies ``--episodes`` validation episodes (seeds ``VALIDATION_SEED_BASE + k``,
never the test seeds) of each ``--tasks`` entry in its training conditions, and AGDI alone (zero
residual) the same episodes. The rule, fixed before looking at any number: feasible is no crash
and rotor chatter <= ``--chatter-ratio`` (2) x AGDI's on every task; chosen is the feasible
setting with the lowest mean over tasks of the RMSE ratio policy / AGDI (IQM over its seeds), or
if none is feasible the one with the lowest worst chatter ratio. It writes ``selection.json`` and
``selection.md`` into the sweep folder; the test seeds are touched once, by the final bench.

Seeds: the bench's episodes are seeded ``--seed + scenario offset + e``. Choose a base in the
validation range [10^9, 2*10^9) that the later validation does not use (e.g. 1.5e9 when the
validation runs at 1e9): selection is model selection, so it must not see the test seeds
(>= 2*10^9), and an estimate on the episodes it chose on would be optimistic.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from quad_gym.command_line import user_error
from quad_gym import safe_io
from quad_gym.baselines.rollout import controller_names, run_episodes
from quad_gym.safe_io import save_figure
from quad_gym.stats import bootstrap_ci, iqm
from quad_gym.train.config import TEST_SEED_BASE, VALIDATION_SEED_BASE, _is_int, load_config
from quad_gym.train.inference.policy import load_policy
from quad_gym.train.inference.sets import is_set, load_set
from quad_gym.train.run_folder import (ARCH_FILE, BEST_PREFIX, CONFIG_FILE, EVALUATED_DIR, EVALUATED_STEP_PREFIX,
                                       NORM_FILE, RUN_INFO_FILE, SELECTED_PREFIX, SELECTION_FILE, WEIGHTS_FILE,
                                       evaluated_prefix)

from .results import clean
from .run import run_bench
from .scenarios import SCENARIOS

__all__ = ["EVALUATED_DIR", "evaluated_prefix", "evaluated_policies", "misses", "parse_bounds", "score", "score_parts",
           "select", "select_trials", "choose_setting", "evaluate_trial", "SELECTED_PREFIX", "SELECTION_FILE"]

RANKS = {"worst": "lowest max(ratio / bound, rate / survived)",
         "misses": "fewest targets missed (a part above 1), then the lowest sum of ln(part) over the missed ones, "
                   "then the lowest max(part)"}


def evaluated_policies(run: Path) -> list[tuple[int, Path]]:
    """``[(timesteps, weights file)]`` of a run's kept policies, by step."""
    folder = Path(run) / EVALUATED_DIR
    found = []
    for f in folder.glob(f"{EVALUATED_STEP_PREFIX}*_{WEIGHTS_FILE}") if folder.is_dir() else ():
        digits = f.name[len(EVALUATED_STEP_PREFIX):-len(f"_{WEIGHTS_FILE}")]
        if digits.isdigit():
            found.append((int(digits), f))
    if not found:
        raise ValueError(f"run {run} has no {EVALUATED_DIR}/{EVALUATED_STEP_PREFIX}*_{WEIGHTS_FILE}: train it with "
                         "keep_evaluated_policies=true to choose among its checkpoints")
    return sorted(found)


def parse_bounds(text: str, what: str, scenarios) -> dict[str, float]:
    """``"a=0.7,b=1.05"`` -> ``{"a": 0.7, "b": 1.05}``; each name a bench scenario, each bound > 0."""
    out = {}
    for item in (text or "").split(","):
        name, sep, value = item.strip().partition("=")
        try:
            bound = float(value)
        except ValueError:
            bound = math.nan
        if not sep or not name or not math.isfinite(bound) or bound <= 0:
            raise ValueError(f"{what}: expected SCENARIO=BOUND[,...] with each bound a number > 0, got {item!r}")
        if name not in scenarios:
            raise ValueError(f"{what}: unknown scenario {name!r}; allowed: {', '.join(scenarios)}")
        out[name] = bound
    return out


def score_parts(ratios: dict, targets: dict, chatter: dict, survival: dict | None = None) -> list[float]:
    """Each target's ``ratio / bound`` (above 1: missed): the position-RMSE targets, the chatter bounds and the
    survival targets (keys ``"<scenario>"``, ``"chatter:<scenario>"`` and ``"survival:<scenario>"`` of
    ``ratios``; a survival target's part is ``rate / survived``, infinite when no episode survived)."""
    parts = [ratios[s] / b for s, b in targets.items()] + [ratios[f"chatter:{s}"] / b for s, b in chatter.items()]
    for s, rate in (survival or {}).items():
        survived = ratios[f"survival:{s}"]
        parts.append(rate / survived if survived > 0 else math.inf)
    return parts


def score(ratios: dict, targets: dict, chatter: dict, survival: dict | None = None) -> float:
    """The worst part (:func:`score_parts`): below 1 when every target is met."""
    return max(score_parts(ratios, targets, chatter, survival))


def misses(parts: list[float]) -> tuple[int, float]:
    """``(targets missed, shortfall)``: how many parts are above 1, and the sum of their ``ln(part)``."""
    missed = [p for p in parts if p > 1]
    return len(missed), sum(math.log(p) for p in missed)


def _ratios(scenarios: dict, entrant: str, reference: str, targets: dict, chatter: dict, survival: dict) -> dict:
    def r(scenario, metric):
        return scenarios[scenario][entrant][metric]["iqm"] / scenarios[scenario][reference][metric]["iqm"]

    out = {s: r(s, "position_rmse") for s in targets}
    out.update({f"chatter:{s}": r(s, "chatter") for s in chatter})
    out.update({f"survival:{s}": 1.0 - scenarios[s][entrant]["terminated"]["mean"] for s in survival})
    out["terminated"] = sum(scenarios[s][entrant]["terminated"]["mean"] for s in {*targets, *chatter})
    # flyable (quad_gym.flyable) on every scenario it is judged on; rows without the lag check count as flyable
    out["unflyable"] = sorted(s for s in {*targets, *chatter, *survival}
                              if (scenarios[s][entrant].get("flyable") or {"count": 1, "of": 1})["count"] < 1)
    return out


def select(runs, targets: dict, chatter: dict | None = None, reference: str = "agdi", episodes: int = 16,
           seed: int = VALIDATION_SEED_BASE + 500_000_000, out=None, workers: int = 1, progress: bool = True,
           log=print, length_cap: float | None = None, since: int = 0, survival: dict | None = None,
           rank: str = "worst") -> dict:
    """Fly every kept policy of ``runs`` (a set folder or run folders) and ``reference`` on the
    ``targets``' scenarios (bench output in ``out``, default ``<first>/selection_bench``), write
    ``selected_policy.*`` and ``selection.json`` in each run; returns ``{run name: selection}``.
    ``length_cap`` (s) shortens every episode (the bench's ``--length-cap``: quick looks, tests); ``since``
    (env steps) leaves out the kept policies of earlier steps (e.g. to choose within the stage a ``--resume``
    added)."""
    chatter, survival = dict(chatter or {}), dict(survival or {})
    if reference not in controller_names():
        raise ValueError(f"reference: unknown controller {reference!r}; allowed: {', '.join(controller_names())}")
    if not targets:
        raise ValueError("targets: at least one SCENARIO=BOUND is needed")
    if rank not in RANKS:
        raise ValueError(f"rank: must be one of {list(RANKS)}, got {rank!r}")
    for s, rate in survival.items():
        if not (isinstance(rate, (int, float)) and 0 < rate <= 1):
            raise ValueError(f"survival: {s}'s rate must be a fraction in (0, 1], got {rate!r}")
        if s in targets or s in chatter:
            raise ValueError(f"survival: {s!r} is also a --targets or --chatter scenario, where a terminated "
                             "episode disqualifies; name it in one of them")
    if not (_is_int(episodes) and episodes >= 1):
        raise ValueError(f"episodes: must be an integer >= 1, got {episodes!r}")
    if not (_is_int(workers) and workers >= 1):
        raise ValueError(f"workers: must be an integer >= 1, got {workers!r}")
    if not (_is_int(since) and since >= 0):
        raise ValueError(f"since: must be an integer number of env steps >= 0, got {since!r}")
    if length_cap is not None and not (isinstance(length_cap, (int, float)) and not isinstance(length_cap, bool)
                                       and math.isfinite(length_cap) and length_cap > 0):
        raise ValueError(f"length_cap: must be None or a number of seconds > 0, got {length_cap!r}")
    if not (_is_int(seed) and VALIDATION_SEED_BASE <= seed < TEST_SEED_BASE - 100_000):
        raise ValueError(f"seed: the bench seed base must be a validation seed in [{VALIDATION_SEED_BASE}, "
                         f"{TEST_SEED_BASE - 100_000}) (selection never sees test seeds), got {seed!r}")
    runs = [Path(r) for r in runs]
    folders = [(p, n) for r in runs for p, n in (load_set(r) if is_set(r) else [(r, r.name)])]
    names = [n for _, n in folders]
    if len(set(names)) < len(names):  # the bench entrants "<run>@<step>" would collide
        raise ValueError(f"runs: two runs are named {next(n for n in names if names.count(n) > 1)!r}; "
                         "select them in separate calls")
    kept = {}  # run name -> [(step, weights file)]
    for run, name in folders:
        steps = evaluated_policies(run)
        kept[name] = [(step, f) for step, f in steps if step >= since]
        if not kept[name]:
            raise ValueError(f"since: run {run} has no kept policy at or after step {since} (its last is at step "
                             f"{steps[-1][0]})")
    out = Path(out) if out else runs[0] / "selection_bench"
    scenarios = list(dict.fromkeys([*targets, *chatter, *survival]))
    res = run_bench(out, scenarios=scenarios, controllers=[reference],
                    policies=[(f, f"{n}@{step}") for n, steps in kept.items() for step, f in steps], shipped=False,
                    episodes=episodes,
                    base=seed, length_cap=length_cap, workers=workers, progress=progress, report=False, plots=False,
                    log=log)
    if res["errors"]:
        raise RuntimeError(f"selection bench in {out}: {len(res['errors'])} jobs failed; first: "
                           f"{res['errors'][0]['error'].splitlines()[0]}")
    agg = safe_io.read_json(out / "aggregate.json", "aggregate file")["scenarios"]
    chosen = {}
    for run, name in folders:
        rows = []
        for step, _ in kept[name]:
            r = _ratios(agg, f"{name}@{step}", reference, targets, chatter, survival)
            parts = score_parts(r, targets, chatter, survival)
            eligible = r["terminated"] == 0 and not r["unflyable"]
            r["score"] = max(parts) if eligible else math.inf
            r["missed"], r["shortfall"] = misses(parts) if eligible else (math.inf, math.inf)
            rows.append({"timesteps": step, **r})
        by = (lambda r: (r["score"],)) if rank == "worst" else (lambda r: (r["missed"], r["shortfall"], r["score"]))
        best = min(rows, key=lambda r: (*by(r), r["timesteps"]))  # ties keep the earlier step
        if not math.isfinite(best["score"]):
            raise NoEligiblePolicyError(f"run {run}: every kept policy has a terminated episode or is not flyable "
                                        "(quad_gym.flyable) on the selection episodes")
        _copy_selected(dict(kept[name])[best["timesteps"]], run)
        doc = {"selected_timesteps": best["timesteps"], "selected": best, "candidates": rows, "reference": reference,
               "targets": targets, "chatter": chatter, "survival": survival, "episodes": episodes, "seed": seed,
               "length_cap": length_cap, "since": since, "rank": rank, "bench": str(out),
               "rule": RANKS[rank] + ", among the policies with no terminated episode on a target or chatter "
                       "scenario and flyable on every selection scenario; ties: earlier step"}
        safe_io.write_json(run / SELECTION_FILE, clean(doc), "selection file", indent=2)  # inf score -> null
        chosen[name] = doc
    plot_selection(chosen, out / "selection.png")
    return chosen


class NoEligiblePolicyError(ValueError):
    """A result, not a usage error: no kept policy of a run qualifies (``quad-gym select`` exits 1)."""


def plot_selection(chosen: dict, path) -> Path | None:
    """``selection.png``: per run, each target's ratio / bound against the step (1 = the bound), the
    score (their maximum) in black and the chosen step marked; None without matplotlib."""
    try:
        import matplotlib  # optional (the plot extra): the plot is skipped without it

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt  # after use('Agg')
    except ImportError:
        return None
    fig, axes = plt.subplots(1, len(chosen), figsize=(3.2 * len(chosen) + 0.6, 3.0), sharey=True, squeeze=False)
    for ax, (name, doc) in zip(axes[0], chosen.items()):
        rows = doc["candidates"]
        steps = [r["timesteps"] / 1e6 for r in rows]
        bounds = {**doc["targets"], **{f"chatter:{s}": b for s, b in doc["chatter"].items()}}
        for k, (key, bound) in enumerate(bounds.items()):
            ax.plot(steps, [r[key] / bound for r in rows], ".-", color=f"C{k}", lw=1, ms=3, label=key)
        for k, (s, rate) in enumerate(doc.get("survival", {}).items(), start=len(bounds)):
            ax.plot(steps, [rate / max(r[f"survival:{s}"], 1e-9) for r in rows], ".-", color=f"C{k}", lw=1, ms=3,
                    label=f"{rate:g} / survival:{s}")
        ax.plot(steps, [r["score"] for r in rows], "k-", lw=1.6, label="score (max)")
        ax.axhline(1.0, color="0.5", lw=0.8, ls="--")
        ax.axvline(doc["selected_timesteps"] / 1e6, color="k", lw=0.8, ls=":")
        ax.set_title(f"{name}: step {doc['selected_timesteps'] / 1e6:.3g} M", fontsize=8)
        ax.set_xlabel("env steps (M)")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("ratio to reference / bound")
    axes[0][0].set_ylim(0, 2)
    axes[0][-1].legend(fontsize=6, loc="upper right")
    fig.tight_layout()
    path = Path(path)
    save_figure(fig, path, dpi=80)
    plt.close(fig)
    return path


def _copy_selected(weights: Path, run: Path) -> None:
    prefix = weights.name[: -len(WEIGHTS_FILE)]
    for name in (WEIGHTS_FILE, ARCH_FILE, NORM_FILE):  # each file whole (temp + rename), never through a link
        safe_io.copy_file(weights.with_name(prefix + name), run / f"{SELECTED_PREFIX}{name}", "selected policy")


def format_selection(chosen: dict) -> str:
    lines = []
    for name, doc in chosen.items():
        b = doc["selected"]
        ratios = ", ".join(f"{k} {v:.3f}" for k, v in b.items()
                           if k not in ("timesteps", "score", "terminated", "missed", "shortfall", "unflyable"))
        unflyable = f", not flyable on {', '.join(b['unflyable'])}" if b.get("unflyable") else ""
        lines.append(f"{name}: step {b['timesteps']}, score {b['score']:.3f}, missed {b['missed']}, shortfall "
                     f"{b['shortfall']:.3f} ({ratios}{unflyable})")
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------
# --among trials: a sweep's settings, each trial's validation-best policy against AGDI alone
# ---------------------------------------------------------------------------------------
def _fly_validation(act, kw: dict, seeds) -> dict:
    """Mean position RMSE (over t >= 5 s), crashes and mean rotor chatter (whole episodes) of ``act``
    (None: zero actions, AGDI alone in residual mode) on the validation episodes ``seeds``."""
    if act is None:
        act = lambda obs: np.zeros((obs.shape[0], 4), dtype=np.float32)  # noqa: E731
    tracked = run_episodes(act, kw, seeds, skip=5.0).records
    whole = run_episodes(act, kw, seeds).records
    return {"rmse": float(np.nanmean(np.array([r["position_rmse"] for r in tracked], dtype=np.float64))),
            "crashes": int(np.sum([r["terminated"] for r in tracked])),
            "chatter": bootstrap_ci(np.asarray([r["chatter"] for r in whole]))[0]}


def evaluate_trial(run: Path, tasks, episodes: int) -> dict:
    """Per task: the trial's validation-best policy and AGDI alone on ``episodes`` validation episodes."""
    model = run / f"{BEST_PREFIX}{WEIGHTS_FILE}"
    pol = load_policy(model if model.exists() else run, torch_threads=1)
    cfg = pol.config
    seeds = [int(s) for s in range(VALIDATION_SEED_BASE, VALIDATION_SEED_BASE + episodes)]
    out = {}
    for task in tasks:
        kw = next((k for k in cfg.env_kwargs_list() if k["task"] == task), None) or pol.env_kwargs(task=task)
        mine, base = _fly_validation(pol.actor(), kw, seeds), _fly_validation(None, kw, seeds)
        out[task] = {"rmse": mine["rmse"], "agdi_rmse": base["rmse"], "crashes": mine["crashes"],
                     "agdi_crashes": base["crashes"], "chatter": mine["chatter"], "agdi_chatter": base["chatter"]}
    return out


def choose_setting(rows: list[dict], fields: list[str], chatter_ratio: float = 2.0) -> dict:
    """``--among trials``: group the trials by the swept fields and apply the rule of the module docstring."""
    groups: dict = {}
    for r in rows:
        groups.setdefault(tuple(json.dumps(r["params"].get(f)) for f in fields), []).append(r)
    table = []
    for key, rs in groups.items():
        tasks = list(rs[0]["tasks"])
        ratio = iqm([[np.mean([r["tasks"][t]["rmse"] / r["tasks"][t]["agdi_rmse"] for t in tasks]) for r in rs]])
        chat = max(r["tasks"][t]["chatter"] / r["tasks"][t]["agdi_chatter"] for r in rs for t in tasks)
        crashes = sum(r["tasks"][t]["crashes"] for r in rs for t in tasks)
        table.append({"params": {f: json.loads(k) for f, k in zip(fields, key)}, "seeds": len(rs), "rmse_ratio": ratio,
                      "worst_chatter_ratio": chat, "crashes": crashes,
                      "feasible": bool(crashes == 0 and chat <= chatter_ratio),
                      "per_task": {t: {k: float(np.mean([r["tasks"][t][k] for r in rs])) for k in rs[0]["tasks"][t]}
                                   for t in tasks}})
    feas = [t for t in table if t["feasible"]]
    chosen = min(feas, key=lambda t: t["rmse_ratio"]) if feas else min(table, key=lambda t: t["worst_chatter_ratio"])
    return {"rule": f"feasible: 0 crashes and chatter <= {chatter_ratio} x AGDI on every task; chosen: lowest mean "
                    "RMSE ratio to AGDI (IQM over seeds)", "table": sorted(table, key=lambda t: t["rmse_ratio"]),
            "chosen": chosen["params"], "chosen_feasible": chosen["feasible"]}


def _setting_table(sel: dict, fields) -> str:
    tasks = list(sel["table"][0]["per_task"]) if sel["table"] else []
    head = fields + [f"{t} RMSE (AGDI)" for t in tasks] + [f"{t} chatter (AGDI)" for t in tasks] + ["RMSE ratio", "feasible"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for t in sel["table"]:
        pt = t["per_task"]
        cells = [str(t["params"][f]) for f in fields]
        cells += [f"{pt[k]['rmse']:.4f} ({pt[k]['agdi_rmse']:.4f})" for k in tasks]
        cells += [f"{pt[k]['chatter']:.2f} ({pt[k]['agdi_chatter']:.2f})" for k in tasks]
        cells += [f"{t['rmse_ratio']:.3f}", "yes" if t["feasible"] else "no"]
        lines.append("| " + " | ".join(cells) + " |")
    lines.append("")
    lines.append(f"Rule: {sel['rule']}. Chosen: {sel['chosen']}"
                 f"{'' if sel['chosen_feasible'] else ' (none feasible: least chatter)'}.")
    return "\n".join(lines)


def select_trials(sweep, tasks, episodes: int = 32, chatter_ratio: float = 2.0) -> dict:
    """``--among trials``: evaluate every trial of a sweep folder and choose its setting; writes
    ``selection.json`` and ``selection.md`` into the sweep folder and returns the selection."""
    sweep = Path(sweep)
    try:
        meta = safe_io.read_json(sweep / "sweep.json", "sweep file")
    except (OSError, ValueError) as e:
        raise ValueError(f"sweep {sweep}: unreadable sweep.json ({type(e).__name__}: {e})") from None
    fields = sorted(meta["space"])
    rows = []
    for run in sorted(d for d in sweep.iterdir() if (d / CONFIG_FILE).exists() and (d / RUN_INFO_FILE).exists()):
        cfg = load_config(run / CONFIG_FILE)
        r = {"run": run.name, "params": {f: getattr(cfg, f) for f in fields}, "seed": cfg.seed,
             "tasks": evaluate_trial(run, tasks, episodes)}
        print(json.dumps(r), flush=True)
        rows.append(r)
    sel = choose_setting(rows, fields, chatter_ratio)
    sel.update(runs=rows, episodes=episodes, seeds=[VALIDATION_SEED_BASE, VALIDATION_SEED_BASE + episodes - 1])
    safe_io.write_json(sweep / SELECTION_FILE, sel, "selection file", indent=2)
    md = _setting_table(sel, fields)
    safe_io.write_text(sweep / "selection.md", md + "\n", "selection table")
    print(md)
    return sel


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="quad-gym select", description="Choose on validation episodes by a rule fixed in "
                                "advance: each run's checkpoint (--among checkpoints: fly every kept policy and the "
                                "reference controller through the bench on the target scenarios and keep the one with "
                                "the lowest max(ratio / bound)), or a sweep's setting (--among trials).")
    p.add_argument("runs", nargs="+", help="policy set folders or run folders trained with keep_evaluated_policies "
                                           "(--among trials: one sweep folder)")
    p.add_argument("--among", choices=("checkpoints", "trials"), default="checkpoints",
                   help="what is chosen: each run's checkpoint (default) or a sweep's setting (quad_gym.train.sweep)")
    p.add_argument("--targets", default=None, metavar="SCENARIO=BOUND[,...]",
                   help="position-RMSE ratio bounds against the reference controller, e.g. waypoints=1.05 "
                        "(required with --among checkpoints)")
    p.add_argument("--tasks", default="helix,random", help="--among trials: the tasks each trial flies (default helix,random)")
    p.add_argument("--chatter-ratio", type=float, default=2.0,
                   help="--among trials: the feasible chatter bound as a multiple of AGDI's (default 2)")
    p.add_argument("--chatter", default="", metavar="SCENARIO=BOUND[,...]",
                   help="rotor-chatter ratio bounds against the reference controller (default: none)")
    p.add_argument("--reference", default="agdi", help="the registered controller the ratios are taken against (default agdi)")
    p.add_argument("--episodes", type=int, default=None,
                   help="episodes per scenario and candidate (default 16; --among trials: per task, default 32)")
    p.add_argument("--seed", type=int, default=VALIDATION_SEED_BASE + 500_000_000,
                   help="bench seed base: a validation seed the later validation does not use (default 1500000000)")
    p.add_argument("--survival", default="", metavar="SCENARIO=RATE[,...]",
                   help="scenarios where surviving is the target, e.g. hard=0.75: adds RATE / survived to the "
                        "score, and their terminated episodes do not disqualify (default: none)")
    p.add_argument("--rank", choices=list(RANKS), default="worst",
                   help="worst: the lowest worst part max(ratio / bound) (default); misses: the fewest targets "
                        "missed, then the lowest sum of ln(part) over the missed ones")
    p.add_argument("--since", type=int, default=0, metavar="STEPS",
                   help="choose only among the policies kept at or after this env step, e.g. the stage a --resume "
                        "added (default 0: all)")
    p.add_argument("--out", default=None, help="bench output folder (default: <first run>/selection_bench)")
    p.add_argument("--workers", type=int, default=1, help="bench processes (default 1)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar (also off when output is not a terminal)")
    p.add_argument("--debug", action="store_true", help="show the traceback of an error instead of one line")
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    if args.among == "trials":
        return _main_trials(args)
    try:
        if args.targets is None:
            raise ValueError("--targets: required with --among checkpoints (SCENARIO=BOUND[,...])")
        episodes = 16 if args.episodes is None else args.episodes
        targets = parse_bounds(args.targets, "--targets", SCENARIOS)
        chatter = parse_bounds(args.chatter, "--chatter", SCENARIOS) if args.chatter else {}
        survival = parse_bounds(args.survival, "--survival", SCENARIOS) if args.survival else {}
        progress = not args.no_progress and sys.stdout.isatty() and sys.stderr.isatty()
        chosen = select(args.runs, targets, chatter, args.reference, episodes, args.seed, args.out,
                        args.workers, progress=progress, since=args.since, survival=survival,
                        rank=args.rank)
    except (NoEligiblePolicyError, RuntimeError) as e:  # the selection ran: a failed run or an unmet target
        return user_error(f"quad-gym select: error: {e}", args.debug, code=1)
    except (ValueError, FileNotFoundError) as e:
        return user_error(f"quad-gym select: error: {e}", args.debug, code=2)
    print(format_selection(chosen))
    return 0


def _main_trials(args) -> int:
    try:
        if len(args.runs) != 1:
            raise ValueError(f"--among trials: give one sweep folder, got {len(args.runs)}")
        episodes = 32 if args.episodes is None else args.episodes
        if not (_is_int(episodes) and episodes >= 1):
            raise ValueError(f"--episodes: must be an integer >= 1, got {episodes!r}")
        if not (args.chatter_ratio > 0 and math.isfinite(args.chatter_ratio)):
            raise ValueError(f"--chatter-ratio: must be a finite number > 0, got {args.chatter_ratio!r}")
        tasks = [t.strip() for t in args.tasks.split(",") if t.strip()]
        if not tasks:
            raise ValueError("--tasks: name at least one task")
        import torch  # optional (the rl extra): a legacy policy may fly through torch; keep it single-threaded

        torch.set_num_threads(1)
        select_trials(args.runs[0], tasks, episodes, args.chatter_ratio)
    except (ValueError, FileNotFoundError) as e:
        if args.debug:
            raise
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
