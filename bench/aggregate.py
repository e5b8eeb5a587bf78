"""Aggregate statistics per entrant over its training runs and episodes (``aggregate.*`` files).

A learned entrant may be a *policy set* (:mod:`train.inference.sets`): N seeded training runs, each a
benchmark entrant of its own (``<set>.<run>``), all flying the same episodes. Per scenario and
per entrant group (a set, or a single controller / policy: a group of one run) this module
computes, with :mod:`quad_gym.stats` (the estimators of Agarwal et al. 2021, as in
``rliable``), for position RMSE, max error and chatter: the IQM and the mean with 95 %
stratified-bootstrap CIs over runs and episodes, the spread across runs (per-run means: min,
median, max); for success and termination the mean rate with a CI that is the wider of the
stratified bootstrap and the Wilson interval of the pooled count (a bootstrap of 0/1 outcomes
collapses to [1, 1] at 32/32; Wilson does not, and the bootstrap adds the spread across runs);
and a performance
profile per scenario (fraction of episodes with position RMSE <= tau, terminated episodes
counted as never below any tau), one plot per scenario.

Outputs in the bench folder: ``aggregate.json`` (everything), ``aggregate.txt`` (the table),
``ranking.md`` (the README's table: IQMs, an entrant credited on a scenario only where all its runs are
flyable) and ``profile_<scenario>.png``. Bootstrap seed 0, 2000 replicates: deterministic.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np

from quad_gym import safe_io
from quad_gym import stats as A
from quad_gym.flyable import FLYABLE, run_verdict
from quad_gym.stats import wilson_ci

from .colors import colors_for_groups

__all__ = ["groups", "aggregate_rows", "format_aggregate", "format_ranking", "write_aggregates", "METRICS", "flyable_of_rows"]

RATES = ("success", "terminated")

#: (metric key, column title, lower is better)
METRICS = (("position_rmse", "pos RMSE m", True), ("position_max", "max err m", True), ("chatter", "chatter rad/s", True),
           ("success", "success", False), ("terminated", "terminated", True))
PROFILE_POINTS = 60


def groups(plan) -> dict:
    """``{group name: [entrant names]}`` in plan order: each set, then every other entrant alone."""
    sets = dict(getattr(plan, "sets", {}) or {})
    member = {m for ms in sets.values() for m in ms}
    out = {}
    for ent in plan.entrants:
        for name, ms in sets.items():
            if ent.name == ms[0] and all(m in {e.name for e in plan.entrants} for m in ms):
                out[name] = list(ms)
        if ent.name not in member:
            out[ent.name] = [ent.name]
    return out


#: The per-episode metrics the flyable verdict reads (``position_rmse_lag`` / ``terminated_lag``: the lag check).
FLYABLE_KEYS = ("saturation", "high_frequency", "position_rmse", "position_rmse_lag", "terminated", "terminated_lag")


def flyable_of_rows(rows, thresholds=FLYABLE) -> dict | None:
    """One run's flyable figures (:func:`quad_gym.flyable.run_verdict`) from its rows on one scenario;
    None when the rows have no lag check (``--no-lag-check``) or there are none."""
    ms = [r.get("metrics") or {} for r in rows]
    if not ms or any(m.get("position_rmse_lag", "missing") == "missing" for m in ms):
        return None
    col = {k: np.array([np.nan if m.get(k) is None else float(m[k]) for m in ms]) for k in FLYABLE_KEYS}
    return run_verdict(col["saturation"], col["high_frequency"], col["position_rmse"], col["position_rmse_lag"],
                       col["terminated"] > 0, col["terminated_lag"] > 0, thresholds)


def _flyable_runs(rows, runs, scenario, thresholds=FLYABLE) -> dict | None:
    """``{"runs": {run: figures}, "count": flyable runs, "of": runs}`` or None (no lag check)."""
    per = {}
    for run in runs:
        v = flyable_of_rows([r for r in rows if r.get("scenario") == scenario and r.get("entrant") == run], thresholds)
        if v is None:
            return None
        per[run] = v
    return {"runs": per, "count": sum(v["flyable"] for v in per.values()), "of": len(per)}


def _profile_scores(rows, runs, scenario) -> np.ndarray:
    m, _ = A.score_matrix(rows, "position_rmse", runs, scenario)
    t, _ = A.score_matrix(rows, "terminated", runs, scenario)
    return np.where(t > 0, np.inf, m)


def aggregate_rows(rows, plan, reps: int = A.DEFAULT_REPS, flyable=FLYABLE) -> dict:
    """``{scenario: {group: {"runs", "episodes", metric: aggregate(...)}, "profile": ...}}``."""
    out: dict = {}
    grp = groups(plan)
    for sname in plan.scenarios:
        per: dict = {}
        finite = []
        for g, runs in grp.items():
            try:
                item = {"runs": runs}
                for key, _, _ in METRICS:
                    m, eps = A.score_matrix(rows, key, runs, sname)
                    item[key] = A.aggregate(m, reps=reps)
                    if key in RATES:
                        item[key]["mean_ci95"] = _rate_ci(m, item[key]["mean_ci95"])
                item["episodes"] = len(eps)
                item["flyable"] = _flyable_runs(rows, runs, sname, flyable)
                prof = _profile_scores(rows, runs, sname)
            except ValueError:  # no episode flown by every run (a skipped or partial entrant)
                continue
            finite.extend(prof[np.isfinite(prof)].ravel().tolist())
            item["_prof"] = prof
            per[g] = item
        if finite:
            lo, hi = max(min(finite), 1e-4), max(finite)
            taus = np.geomspace(lo * 0.9, hi * 1.1, PROFILE_POINTS) if hi > lo else np.array([lo * 0.9, lo * 1.1])
            for item in per.values():
                item["profile"] = A.performance_profile(item.pop("_prof"), taus, reps=reps)
        else:
            for item in per.values():
                item.pop("_prof", None)
        out[sname] = per
    return out


def _rate_ci(outcomes, bootstrap_ci) -> tuple:
    """The wider of the bootstrap CI and the Wilson interval of the pooled 0/1 outcomes."""
    o = np.asarray(outcomes, dtype=np.float64)
    o = o[np.isfinite(o)]
    w_lo, w_hi = wilson_ci(int(round(o.sum())), int(o.size))
    b_lo, b_hi = bootstrap_ci
    return (float(np.fmin(b_lo, w_lo)), float(np.fmax(b_hi, w_hi)))


def _c(a: dict, stat: str, digits: int = 3) -> str:
    p, (lo, hi) = a[stat], a[stat + "_ci95"]
    f = (lambda v: "inf" if not math.isfinite(v) else f"{v:.{digits}g}")  # noqa: E731
    return f"{f(p)} [{f(lo)}, {f(hi)}]"


def format_aggregate(agg: dict, flyable=FLYABLE) -> str:
    """The table: per scenario, one line per entrant group."""
    lines = ["Aggregates over runs x episodes (IQM and mean, 95 % stratified bootstrap CI; runs: per-run mean"
             " min / median / max)"]
    for sname, per in agg.items():
        if not per:
            continue
        lines.append("")
        lines.append(f"{sname}")
        w = max(len(g) for g in per) + 2
        lines.append(f"{'entrant':<{w}}{'runs':>5}{'eps':>5}  {'RMSE IQM':<30}{'RMSE mean':<30}{'RMSE per run':<28}"
                     f"{'worst run':<11}{'flyable':<9}{'success':<20}{'terminated':<20}{'chatter IQM':<24}")
        for g, it in per.items():
            sp = it["position_rmse"]["spread"]
            runs = f"{sp['min']:.3g} / {sp['median']:.3g} / {sp['max']:.3g}" if it["position_rmse"]["runs"] > 1 else "-"
            lines.append(f"{g:<{w}}{len(it['runs']):>5}{it['episodes']:>5}  {_c(it['position_rmse'], 'iqm'):<30}"
                         f"{_c(it['position_rmse'], 'mean'):<30}{runs:<28}{sp['max']:<11.3g}{_fly_cell(it):<9}"
                         f"{_c(it['success'], 'mean', 2):<20}"
                         f"{_c(it['terminated'], 'mean', 2):<20}{_c(it['chatter'], 'iqm'):<24}")
    lines += ["", "worst run: the largest per-run mean RMSE. flyable k/n: runs with saturation <= "
              f"{flyable.saturation:.0%}, rotor-command power above 20 Hz <= {flyable.high_frequency:.0%} and RMSE with "
              f"an unmodelled 30 ms motor lag <= {flyable.lag_sensitivity:g}x their RMSE without (quad_gym.flyable; "
              "docs/benchmark.md, \"Flyable\")."]
    lines += _flyable_section(agg)
    return "\n".join(lines)


def format_ranking(agg: dict) -> str:
    """``ranking.md``: position-RMSE IQM per entrant (rows) and scenario (columns), crediting an entrant
    on a scenario only where every run is flyable: a run that is not strikes its entrant's value
    through, with the count of flyable runs; the lowest credited value per scenario is bold."""
    scen = [s for s, per in agg.items() if per]
    entrants = list(dict.fromkeys(g for s in scen for g in agg[s]))
    best = {}
    for s in scen:
        credited = [it["position_rmse"]["iqm"] for it in agg[s].values() if _credited(it)]
        best[s] = min(credited) if credited else None
    lines = ["| entrant | runs | " + " | ".join(f"`{s}`" for s in scen) + " |",
             "|---|---|" + "---|" * len(scen)]
    for g in entrants:
        runs = next(len(agg[s][g]["runs"]) for s in scen if g in agg[s])
        cells = []
        for s in scen:
            it = agg[s].get(g)
            if it is None:
                cells.append("")
                continue
            v = it["position_rmse"]["iqm"]
            text = f"{v:.3g}" if math.isfinite(v) else "inf"
            if not _credited(it):
                f = it.get("flyable")
                text = f"~~{text}~~ " + ("no lag check" if f is None else f"{f['count']}/{f['of']}")
            elif v == best[s]:
                text = f"**{text}**"
            cells.append(text)
        lines.append(f"| `{g}` | {runs} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _credited(item) -> bool:
    f = item.get("flyable")
    return f is not None and f["count"] == f["of"]


def _fly_cell(item) -> str:
    f = item.get("flyable")
    return "-" if f is None else f"{f['count']}/{f['of']}"


def _flyable_section(agg: dict) -> list:
    """Per scenario and run: the three flyable figures, and which bound a non-flyable run misses."""
    out = []
    for sname, per in agg.items():
        rows = [(run, v) for it in per.values() if it.get("flyable") for run, v in it["flyable"]["runs"].items()]
        if not rows:
            continue
        out += ["", f"{sname}: flyable figures per run (saturation, power above 20 Hz, RMSE with 30 ms lag / without)"]
        w = max(len(r) for r, _ in rows) + 2
        for run, v in rows:
            missed = [k for k in ("saturation", "high_frequency", "lag_sensitivity") if not v[k + "_ok"]]
            out.append(f"  {run:<{w}}sat {v['saturation']:7.1%}   hf {v['high_frequency']:7.2%}   lag "
                       f"{v['lag_sensitivity']:6.3g}x   " + ("flyable" if v["flyable"] else "NOT flyable: " + ", ".join(missed)))
    return out


def write_aggregates(out, rows, plan, plots: bool = True, reps: int = A.DEFAULT_REPS, flyable=FLYABLE) -> dict:
    """Compute and write ``aggregate.json``, ``aggregate.txt`` and the profile plots; returns
    ``{"aggregate": ..., "table": ..., "plots": [...]}``."""
    out = Path(out)
    agg = aggregate_rows(rows, plan, reps=reps, flyable=flyable)
    table = format_aggregate(agg, flyable)
    safe_io.write_text(out / "aggregate.txt", table + "\n", "aggregate table")
    safe_io.write_text(out / "ranking.md", format_ranking(agg) + "\n", "ranking table")
    safe_io.write_text(out / "aggregate.json", _dumps({"groups": groups(plan), "reps": reps, "seed": 0,
                                                    "flyable_thresholds": dataclasses.asdict(flyable), "scenarios": agg}),
                       "aggregate file")
    written = []
    if plots:
        try:
            colors = colors_for_groups(groups(plan))
            for sname, per in agg.items():
                profs = {g: it["profile"] for g, it in per.items() if "profile" in it}
                if profs:
                    written.append(plot_profiles(sname, profs, out / f"profile_{sname}.png", colors))
        except ImportError:
            pass
    return {"aggregate": agg, "table": table, "plots": written}


def plot_profiles(sname: str, profiles: dict, path, colors: dict) -> Path:
    """``profile_<scenario>.png``: the scenario's performance profiles (``{group: profile}``)."""
    _plot_performance_profiles(profiles, path, title=f"{sname}: fraction of episodes with position RMSE <= "
                                                     "tau (terminated: never), 95 % CI", colors=colors)
    return Path(path)


def _clean(v):
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
    return v


def _dumps(doc) -> str:
    return json.dumps(_clean(doc), indent=1) + "\n"


def _plot_performance_profiles(profiles: dict, path, title: str = "", xlabel: str = "position RMSE (m)",
                               colors: dict | None = None) -> None:
    """One plot: ``profiles = {entrant: performance_profile(...)}``, log x axis, CI bands."""
    import matplotlib  # optional (the plot extra): only when plotting

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # after use('Agg')

    fig, ax = plt.subplots(figsize=(5.5, 3.6))
    for k, (name, p) in enumerate(profiles.items()):
        color = (colors or {}).get(name, f"C{k}")  # the entrant's colour in every plot (bench.colors)
        ax.plot(p["tau"], p["fraction"], color=color, label=name, lw=1.6)
        ax.fill_between(p["tau"], p["lo"], p["hi"], color=color, alpha=0.2, lw=0)
    ax.set_xscale("log")
    ax.set_ylim(-0.02, 1.02)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("fraction of episodes <= error")
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    safe_io.save_figure(fig, path, dpi=90)
    plt.close(fig)
