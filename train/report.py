"""Aggregates, the terminal table, ``summary.csv`` and ``report.md`` (+ PNG plots) of ``quad-gym bench``.

Aggregation: per (scenario, entrant), the mean and 95 % percentile-bootstrap confidence
interval of each per-episode metric (:func:`quad_gym.metrics.bootstrap_ci`, 2000
resamples, seed 0, episodes ordered by seed: deterministic). Success is averaged as 0/1,
so its interval is the bootstrap interval of the success rate. NaN metrics (attitude
RMSE of a learned policy, which commands no attitude) are left out, and an entrant with
no finite value shows "—". Compute time is a wall-clock measurement: reported (columns
``timing_*``, marked ``*`` in the table), never part of what must repeat exactly.
"""

from __future__ import annotations

import csv
import math
import platform
import time
import warnings
from pathlib import Path

import numpy as np

from quad_gym.metrics import bootstrap_ci

from .scenarios import get_scenario

__all__ = ["METRICS", "TIMING", "aggregate", "format_table", "write_summary_csv", "write_report", "entrant_colors"]

# key, label, unit, scale for display, log axis in bar charts
METRICS = (
    ("success", "success", "%", 100.0, False),
    ("position_rmse", "pos RMSE", "m", 1.0, True),
    ("position_max", "max err", "m", 1.0, True),
    ("attitude_rmse_deg", "att RMSE", "deg", 1.0, True),
    ("effort", "effort", "x hover", 1.0, False),
    ("saturation", "saturated", "%", 100.0, False),
    ("chatter", "chatter", "rad/s", 1.0, True),
)
TIMING = (("compute_us_per_step", "compute*", "us/step", 1.0, True),)

_CONTROLLER_COLORS = {"agdi": "#1f77b4", "gdi": "#ff7f0e", "pid": "#2ca02c", "se3": "#d62728"}
_OTHER_COLORS = ("#9467bd", "#8c564b", "#e377c2", "#17becf", "#bcbd22", "#7f7f7f", "#393b79", "#637939")


def entrant_colors(names) -> dict:
    out, k = {}, 0
    for n in names:
        if n in _CONTROLLER_COLORS:
            out[n] = _CONTROLLER_COLORS[n]
        else:
            out[n] = _OTHER_COLORS[k % len(_OTHER_COLORS)]
            k += 1
    return out


def _f(v) -> float:
    return float("nan") if v is None else float(v)


# ---------------------------------------------------------------------------------------
# Aggregation
# ---------------------------------------------------------------------------------------
def aggregate(rows, plan) -> list:
    """One dict per (scenario, entrant) of the plan, in plan order (skipped entrants too)."""
    by = {}
    for r in rows:
        by.setdefault((r["scenario"], r["entrant"]), []).append(r)
    out = []
    for sname in plan.scenarios:
        for ent in plan.entrants:
            rs = sorted(by.get((sname, ent.name), []), key=lambda r: r["seed"])
            item = {"scenario": sname, "entrant": ent.name, "kind": ent.kind, "detail": ent.detail, "n": len(rs),
                    "expected": plan.episodes, "status": "ok" if len(rs) == plan.episodes else
                    ("missing" if not rs else "partial"), "metrics": {}, "timing": {}}
            for key, *_ in METRICS:
                vals = [_f(r["metrics"].get(key)) for r in rs]
                if key == "success":
                    vals = [float(bool(r["metrics"].get("success"))) for r in rs]
                item["metrics"][key] = bootstrap_ci(vals, seed=0) if rs else (float("nan"),) * 3
            for key, *_ in TIMING:
                vals = [_f(r["timing"].get(key)) for r in rs]
                item["timing"][key] = bootstrap_ci(vals, seed=0) if rs else (float("nan"),) * 3
            reasons = {}
            for r in rs:
                reason = r["metrics"].get("termination", "none")
                if reason != "none":
                    reasons[reason] = reasons.get(reason, 0) + 1
            item["terminations"] = reasons
            item["crashes"] = sum(reasons.values())
            if rs and "waypoints_total" in rs[0]["metrics"]:
                item["waypoints"] = (sum(int(r["metrics"]["waypoints_reached"]) for r in rs),
                                     sum(int(r["metrics"]["waypoints_total"]) for r in rs))
            out.append(item)
        for name, path, reason in plan.skipped:
            out.append({"scenario": sname, "entrant": name, "kind": "policy", "detail": "", "n": 0,
                        "expected": plan.episodes, "status": "skipped", "reason": reason, "path": path,
                        "metrics": {}, "timing": {}, "terminations": {}, "crashes": 0})
    return out


# ---------------------------------------------------------------------------------------
# Formatting
# ---------------------------------------------------------------------------------------
def _num(v, scale=1.0) -> str:
    if v is None or not math.isfinite(v):
        return "—"
    v = v * scale
    a = abs(v)
    if a == 0:
        return "0"
    if a >= 100:
        return f"{v:.0f}"
    if a >= 10:
        return f"{v:.1f}"
    if a >= 1:
        return f"{v:.2f}"
    if a >= 0.01:
        return f"{v:.3f}"
    if a >= 0.001:
        return f"{v:.4f}"
    return f"{v:.2g}"


def _cell(ci, scale=1.0, with_ci=True) -> str:
    mean, lo, hi = ci
    if mean is None or not math.isfinite(mean):
        return "—"
    if not with_ci:
        return _num(mean, scale)
    return f"{_num(mean, scale)} [{_num(lo, scale)}, {_num(hi, scale)}]"


def scenario_header(sname, plan) -> str:
    sc = get_scenario(sname)
    length = sc.length_note(plan.full)
    if plan.length_cap is not None and plan.length_cap < sc.episode_length(plan.full):
        length = f"{plan.length_cap:g} s (capped by --episode-length; full: {sc.episode_length(plan.full):g} s)"
    window = f"metrics after {sc.skip:g} s" if sc.skip else "metrics over the whole episode"
    succ = f"success: no termination, max err <= {sc.bound:g} m"
    if sc.waypoint_tolerance is not None:
        succ += f", every waypoint within {sc.waypoint_tolerance:g} m during its hold"
    s0, s1 = sc.seed(0, plan.base), sc.seed(plan.episodes - 1, plan.base)
    return (f"{sname}: {sc.title} | {length}, {window} | {succ} | {plan.episodes} episodes, "
            f"seeds {s0}..{s1}")


_TABLE_COLS = (  # key, header, with CI
    ("success", "success %", True),
    ("position_rmse", "pos RMSE m", True),
    ("position_max", "max err m", True),
    ("attitude_rmse_deg", "att RMSE deg", False),
    ("effort", "effort", False),
    ("saturation", "sat %", False),
    ("chatter", "chatter rad/s", False),
)


def format_table(summary, plan) -> str:
    """Plain aligned text, one block per scenario (means [95 % CI])."""
    scale = {k: s for k, _, _, s, _ in METRICS}
    lines = []
    heads = ["entrant", "n", "term."] + [h for _, h, _ in _TABLE_COLS] + ["compute us*"]
    for sname in plan.scenarios:
        items = [it for it in summary if it["scenario"] == sname]
        body = []
        for it in items:
            if it["status"] == "skipped":
                body.append([it["entrant"], "0", "—", "skipped: " + it["reason"].splitlines()[0][:90]])
                continue
            row = [it["entrant"], str(it["n"]), str(it["crashes"])]
            for key, _, ci in _TABLE_COLS:
                row.append(_cell(it["metrics"][key], scale[key], ci))
            row.append(_cell(it["timing"]["compute_us_per_step"], 1.0, False))
            body.append(row)
        widths = [max(len(h), *(len(r[i]) for r in body if len(r) > i and len(r) == len(heads))) if body else len(h)
                  for i, h in enumerate(heads)]
        lines.append(scenario_header(sname, plan))
        lines.append("  ".join(h.ljust(widths[i]) if i == 0 else h.rjust(widths[i]) for i, h in enumerate(heads)))
        lines.append("  ".join("-" * w for w in widths))
        for r in body:
            if len(r) != len(heads):  # skipped
                lines.append("  ".join([r[0].ljust(widths[0]), r[1].rjust(widths[1]), r[2].rjust(widths[2]), r[3]]))
            else:
                lines.append("  ".join(c.ljust(widths[i]) if i == 0 else c.rjust(widths[i]) for i, c in enumerate(r)))
        lines.append("")
    lines.append("Means over episodes [95 % bootstrap CI]. term.: episodes terminated early (crash, flip, out of "
                 "bounds). att RMSE: against the commanded attitude (learned policies command none: —). effort: mean (omega/omega_hover)^2. sat: steps with a rotor at a limit. "
                 "* compute time per control step per env, wall clock (varies run to run).")
    return "\n".join(lines)


def _g(v) -> str:
    return "" if v is None or not math.isfinite(v) else f"{v:.6g}"


def write_summary_csv(path, summary, plan) -> None:
    cols = ["scenario", "entrant", "kind", "status", "episodes", "terminations"]
    for key, *_ in METRICS:
        cols += [f"{key}_mean", f"{key}_lo", f"{key}_hi"]
    cols += ["waypoints_reached", "waypoints_total"]
    for key, *_ in TIMING:
        cols += [f"timing_{key}_mean", f"timing_{key}_lo", f"timing_{key}_hi"]
    with open(path, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(cols)
        for it in summary:
            row = [it["scenario"], it["entrant"], it["kind"],
                   it["status"] if it["status"] != "skipped" else "skipped: " + it["reason"].splitlines()[0],
                   it["n"], ";".join(f"{k}={v}" for k, v in sorted(it["terminations"].items()))]
            for key, *_ in METRICS:
                row += [_g(v) for v in it["metrics"].get(key, (None,) * 3)]
            wp = it.get("waypoints")
            row += [wp[0], wp[1]] if wp else ["", ""]
            for key, *_ in TIMING:
                row += [_g(v) for v in it["timing"].get(key, (None,) * 3)]
            w.writerow(row)


# ---------------------------------------------------------------------------------------
# Plots
# ---------------------------------------------------------------------------------------
def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update({"font.size": 10, "axes.titlesize": 11, "figure.dpi": 110, "savefig.dpi": 110,
                         "axes.grid": True, "grid.alpha": 0.3})
    return plt


def _nan_array(lst):
    return np.array([np.nan if v is None else v for v in lst], dtype=np.float64)


def plot_paths(plt, sname, traces, names, colors, path, styles=None):
    """Left: 3-D paths of one episode against the reference. Right: the horizontal error
    (p - p_ref in x-y) of the same episode, zoomed on the success bound."""
    sc = get_scenario(sname)
    styles = styles or {}
    fig = plt.figure(figsize=(12.0, 5.6))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    ax2 = fig.add_subplot(1, 2, 2)
    ref_done = False
    lim = 0.0
    for name in names:
        tr = traces.get(name)
        if tr is None:
            continue
        p = _nan_array(tr["path"]).reshape(-1, 3)
        ref = _nan_array(tr["ref"]).reshape(-1, 3)
        if not ref_done:
            ax.plot(ref[:, 0], ref[:, 1], ref[:, 2], "k--", lw=1.6, label="reference", zorder=10)
            ref_done = True
        ok = np.all(np.isfinite(p), axis=1)
        pe, re = p[ok], ref[ok]
        ax.plot(pe[:, 0], pe[:, 1], pe[:, 2], color=colors[name], lw=1.2, ls=styles.get(name, "-"), label=name)
        ended = bool(tr.get("terminated"))
        if ended and len(pe):
            ax.scatter([pe[-1, 0]], [pe[-1, 1]], [pe[-1, 2]], color=colors[name], marker="x", s=60)
        e = pe - re
        ax2.plot(e[:, 0], e[:, 1], color=colors[name], lw=1.0, ls=styles.get(name, "-"),
                 label=name + (" (ended early)" if ended else ""))
        if len(e):
            ax2.plot(e[-1, 0], e[-1, 1], marker="x" if ended else "o", color=colors[name], ms=5)
            if not ended:
                lim = max(lim, float(np.max(np.abs(e[:, 0:2]))))
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    seed = next(iter(traces.values()))["seed"] if traces else ""
    ax.set_title(f"3-D path, episode 0 (seed {seed})", fontsize=10)
    ax.legend(loc="upper left", fontsize=8, framealpha=0.8)
    circle = plt.Circle((0, 0), sc.bound, fill=False, ls="--", color="0.4", lw=0.9)
    ax2.add_patch(circle)
    lim = min(max(lim * 1.15, 0.05 * sc.bound), 1.5 * sc.bound) if lim > 0 else 1.2 * sc.bound
    ax2.set_xlim(-lim, lim)
    ax2.set_ylim(-lim, lim)
    ax2.set_aspect("equal")
    ax2.axhline(0, color="0.6", lw=0.6)
    ax2.axvline(0, color="0.6", lw=0.6)
    ax2.set_xlabel("x error (m)")
    ax2.set_ylabel("y error (m)")
    ax2.set_title(f"horizontal error p - p_ref of the same episode\n(dashed: success bound {sc.bound:g} m; "
                  "zoomed, paths leaving the frame left it)", fontsize=9)
    ax2.legend(fontsize=8, loc="upper right", framealpha=0.8)
    fig.suptitle(f"{sname}: {sc.title}", fontsize=11)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _bootstrap_band(E, n_boot=400, level=0.95, seed=0):
    """Mean over episodes (rows of E, NaN = episode over) and a percentile-bootstrap band
    of that mean at every time, resampling episodes (deterministic)."""
    n = E.shape[0]
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN columns (every episode over)
        mean = np.nanmean(E, axis=0)
        if n < 2:
            return mean, mean, mean
        idx = np.random.default_rng(seed).integers(0, n, size=(n_boot, n))
        means = np.nanmean(E[idx], axis=1)  # (n_boot, T)
        a = (1 - level) / 2
        lo, hi = np.nanquantile(means, [a, 1 - a], axis=0)
    return mean, lo, hi


def plot_errors(plt, sname, traces_by_entrant, names, colors, path, skip, styles=None):
    sc = get_scenario(sname)
    styles = styles or {}
    fig, ax = plt.subplots(figsize=(9.0, 5.2))
    floor = []
    for name in names:
        trs = traces_by_entrant.get(name, [])
        if not trs:
            continue
        dt = trs[0]["dt"]
        T = max(len(t["error"]) for t in trs)
        E = np.full((len(trs), T), np.nan)
        for i, t in enumerate(trs):
            e = _nan_array(t["error"])
            E[i, : len(e)] = e
        cnt = np.sum(np.isfinite(E), axis=0)
        mean, lo, hi = _bootstrap_band(E)
        t = np.arange(T) * dt
        ok = cnt > 0
        ended = sum(bool(t_.get("terminated")) for t_ in trs)
        label = f"{name} (n={len(trs)}" + (f", {ended} ended early)" if ended else ")")
        ax.plot(t[ok], mean[ok], color=colors[name], lw=1.4, ls=styles.get(name, "-"), label=label)
        band = cnt > 1
        ax.fill_between(t[band], lo[band], hi[band], color=colors[name], alpha=0.22, lw=0)
        settled = ok & (t >= max(0.5, min(skip, 1.0)))
        if settled.any():
            floor.append(np.nanmin(mean[settled]))
    if skip:
        ax.axvspan(0, skip, color="0.85", alpha=0.5, lw=0)
        ax.text(skip / 2, 0.98, "not scored", transform=ax.get_xaxis_transform(), fontsize=8, va="top",
                ha="center", color="0.3")
    ax.axhline(sc.bound, color="0.3", ls="--", lw=0.9)
    ax.text(0.0, sc.bound, f" success bound {sc.bound:g} m", fontsize=8, va="bottom", color="0.3")
    ax.set_yscale("log")
    if floor:
        ax.set_ylim(bottom=max(1e-4, 0.5 * min(f for f in floor if f > 0) if any(f > 0 for f in floor) else 1e-4))
    ax.set_xlabel("time (s)")
    ax.set_ylabel("position error |p - p_ref| (m)")
    ax.set_title(f"{sname}: position error, mean over the episodes still flying\n"
                 "band: 95 % bootstrap CI of the mean across episodes", fontsize=10)
    ax.legend(fontsize=8, ncol=min(4, max(1, len(names))), loc="upper center", bbox_to_anchor=(0.5, -0.13),
              frameon=False)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def plot_bars(plt, key, label, unit, scale, log, summary, plan, colors, path, timing=False):
    names = [e.name for e in plan.entrants]
    hatches = {e.name: "//" for e in plan.entrants if e.kind == "policy"}  # learned policies: hatched
    S = len(plan.scenarios)
    k = max(1, len(names))
    width = 0.8 / k
    fig, ax = plt.subplots(figsize=(min(14.0, max(8.0, 1.2 * S + 0.22 * S * k)), 4.4))
    x = np.arange(S)
    index = {(it["scenario"], it["entrant"]): it for it in summary if it["status"] != "skipped"}
    any_bar = False
    for j, name in enumerate(names):
        means, los, his = [], [], []
        for s in plan.scenarios:
            it = index.get((s, name))
            ci = (it["timing"] if timing else it["metrics"]).get(key, (np.nan,) * 3) if it else (np.nan,) * 3
            m, lo, hi = (np.nan if v is None else v * scale for v in ci)
            means.append(m), los.append(lo), his.append(hi)
        means, los, his = map(np.asarray, (means, los, his))
        ok = np.isfinite(means)
        if log:
            ok &= means > 0
        if not ok.any():
            continue
        any_bar = True
        yerr = np.vstack([np.maximum(means - los, 0), np.maximum(his - means, 0)])
        xs = x + (j - (k - 1) / 2) * width
        ax.bar(xs[ok], means[ok], width * 0.92, color=colors[name], label=name, hatch=hatches.get(name),
               edgecolor="white" if hatches.get(name) else None, linewidth=0,
               yerr=yerr[:, ok], capsize=2.5, error_kw={"lw": 0.9, "ecolor": "0.15"})
        if not log:
            for xv, mv in zip(xs[ok], means[ok]):
                if mv == 0:
                    ax.text(xv, 0, "0", ha="center", va="bottom", fontsize=7, color=colors[name])
    ax.set_xticks(x)
    ax.set_xticklabels(plan.scenarios, rotation=0)
    if log and any_bar:
        ax.set_yscale("log")
    if key in ("success", "saturation"):
        ax.set_ylim(0, 105)
    ax.set_ylabel(f"{label} ({unit})")
    note = " (wall clock; varies)" if timing else ""
    ax.set_title(f"{label}{note}: mean per entrant and scenario, 95 % bootstrap CI")
    if key == "attitude_rmse_deg":
        ax.text(0.99, 0.97, "learned policies command no attitude: no bar", transform=ax.transAxes,
                ha="right", va="top", fontsize=8, color="0.3")
    ax.legend(fontsize=8, ncol=min(len(names), 6), loc="upper center", bbox_to_anchor=(0.5, -0.1), frameon=False)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def make_plots(out, summary, plan, traces, progress=False) -> list:
    plt = _plt()
    names = [e.name for e in plan.entrants]
    colors = entrant_colors(names)
    styles = {e.name: ("--" if e.kind == "policy" else "-") for e in plan.entrants}
    files = []
    tasks = []
    by_scen = {}
    for t in traces:
        by_scen.setdefault(t["scenario"], {}).setdefault(t["entrant"], []).append(t)
    for s in plan.scenarios:
        tasks.append(("paths", s))
        tasks.append(("error", s))
    for m in METRICS:
        tasks.append(("bars", m))
    for m in TIMING:
        tasks.append(("timing", m))
    bar = None
    if progress:
        try:
            from tqdm.auto import tqdm

            bar = tqdm(total=len(tasks), desc="plots", unit="plot", dynamic_ncols=True)
        except ImportError:
            bar = None
    for kind, what in tasks:
        if kind == "paths":
            per = {n: next((t for t in by_scen.get(what, {}).get(n, []) if "path" in t), None) for n in names}
            per = {n: t for n, t in per.items() if t is not None}
            if per:
                f = out / f"paths_{what}.png"
                plot_paths(plt, what, per, names, colors, f, styles)
                files.append(f)
        elif kind == "error":
            per = {n: sorted(by_scen.get(what, {}).get(n, []), key=lambda t: t["seed"]) for n in names}
            if any(per.values()):
                f = out / f"error_{what}.png"
                plot_errors(plt, what, per, names, colors, f, get_scenario(what).skip, styles)
                files.append(f)
        else:
            key, label, unit, scale, log = what
            f = out / f"bars_{key}.png"
            plot_bars(plt, key, label, unit, scale, log, summary, plan, colors, f, timing=(kind == "timing"))
            files.append(f)
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    return files


# ---------------------------------------------------------------------------------------
# report.md
# ---------------------------------------------------------------------------------------
def _md_table(heads, rows) -> str:
    out = ["| " + " | ".join(heads) + " |", "|" + "|".join("---" for _ in heads) + "|"]
    out += ["| " + " | ".join(str(c).replace("|", "\\|") for c in r) + " |" for r in rows]
    return "\n".join(out)


def _versions_line() -> str:
    import numba

    import quad_gym

    parts = [f"quad_gym {quad_gym.__version__}", f"numpy {np.__version__}", f"numba {numba.__version__}",
             f"python {platform.python_version()}"]
    try:
        import stable_baselines3
        import torch

        parts += [f"torch {torch.__version__}", f"stable-baselines3 {stable_baselines3.__version__}"]
    except ImportError:
        pass
    return ", ".join(parts)


def write_report(out, summary, plan, traces, errors=(), plots=True, command=None, phases=None,
                 progress=False) -> list:
    """``report.md`` (+ the PNG plots unless ``plots=False``); returns the plot files.
    ``phases`` (seconds of the run so far) gets ``report_s`` added."""
    t0 = time.perf_counter()
    out = Path(out)
    files = []
    plot_note = None
    if plots:
        try:
            files = make_plots(out, summary, plan, traces, progress=progress)
        except ImportError as e:  # matplotlib is an optional extra
            plot_note = f"Plots skipped: matplotlib is not installed ({e}); pip install 'quad_gym[bench]'."
    phases = phases if phases is not None else {}
    phases["report_s"] = time.perf_counter() - t0
    scale = {k: s for k, _, _, s, _ in METRICS}
    L = ["# quad_gym benchmark", ""]
    if command:
        L += [f"Command: `{command}`  "]
    wall = ""
    if "jobs_s" in phases:
        wall = (f", wall time {sum(phases.values()):.1f} s (loading entrants {phases.get('plan_s', 0):.1f} s, "
                f"episodes {phases['jobs_s']:.1f} s, plots {phases['report_s']:.1f} s)")
    L += [f"Written {time.strftime('%Y-%m-%d %H:%M:%S UTC', time.gmtime())}{wall}; {_versions_line()}.  ",
          f"{plan.episodes} episodes per scenario and entrant; seed base {plan.base} "
          "(episode e of a scenario: base + scenario offset + e).", ""]
    if plan.length_cap is not None:
        L += [f"**Episodes capped at {plan.length_cap:g} s (--episode-length): not the benchmark's numbers.**", ""]
    L += ["## Scenarios", "", "Definitions: `train/scenarios.py`." + ("" if plan.full else
          " Default lengths (the helix flies 40 s instead of the paper's 100 s; `--full` for 100 s)."), ""]
    rows = []
    for s in plan.scenarios:
        sc = get_scenario(s)
        succ = f"max err <= {sc.bound:g} m" + (f", all waypoints within {sc.waypoint_tolerance:g} m"
                                                if sc.waypoint_tolerance is not None else "")
        rows.append([f"`{s}`", sc.description, sc.length_note(plan.full), f"t >= {sc.skip:g} s", succ,
                     f"{sc.seed(0, plan.base)}..{sc.seed(plan.episodes - 1, plan.base)}"])
    L += [_md_table(["scenario", "conditions", "length", "window", "success (and no termination)", "seeds"], rows), ""]
    L += ["## Entrants", ""]
    rows = [[f"`{e.name}`", e.kind, e.detail, f"`{e.path}`" if e.path else ""] for e in plan.entrants]
    rows += [[f"`{n}`", "policy", f"**skipped**: {r.splitlines()[0]}", f"`{p}`"] for n, p, r in plan.skipped]
    L += [_md_table(["entrant", "kind", "details", "file"], rows), ""]
    if errors:
        L += ["**Failed jobs** (their episodes are missing below):", ""]
        L += [f"- {e['scenario']} / {e['entrant']}: {e['error'].splitlines()[0]}" for e in errors]
        L += [""]
    L += ["## Results", "", "Mean over episodes [95 % bootstrap CI]. `—`: not defined (learned policies command no "
          "attitude) or no data. Compute time (`*`) is wall clock per control step per env and varies from run to "
          "run; everything else repeats exactly.", ""]
    heads = ["entrant", "n", "terminated", "success %", "pos RMSE (m)", "max err (m)", "att RMSE (deg)", "effort",
             "saturated %", "chatter (rad/s)", "compute* (us)"]
    for s in plan.scenarios:
        L += [f"### {s}", "", f"{get_scenario(s).title}. " + _header_tail(s, plan), ""]
        rows = []
        for it in summary:
            if it["scenario"] != s:
                continue
            if it["status"] == "skipped":
                rows.append([it["entrant"], 0, "", "skipped", "", "", "", "", "", "", ""])
                continue
            term = ", ".join(f"{v} {k}" for k, v in sorted(it["terminations"].items())) or "0"
            r = [it["entrant"], it["n"] if it["status"] == "ok" else f"{it['n']} of {it['expected']}", term]
            for key in ("success", "position_rmse", "position_max", "attitude_rmse_deg", "effort", "saturation",
                        "chatter"):
                r.append(_cell(it["metrics"][key], scale[key]))
            r.append(_cell(it["timing"]["compute_us_per_step"], with_ci=False))
            if it.get("waypoints"):
                r[3] += f" ({it['waypoints'][0]}/{it['waypoints'][1]} wp)"
            rows.append(r)
        L += [_md_table(heads, rows), ""]
    if plot_note:
        L += ["## Plots", "", plot_note, ""]
    if files:
        L += ["## Plots", ""]
        for s in plan.scenarios:
            for prefix, what in (("paths", "3-D paths of episode 0 against the reference (x: episode ended early)"),
                                 ("error", "position error over time, mean and 95 % CI band across episodes")):
                f = out / f"{prefix}_{s}.png"
                if f in files:
                    L += [f"**{s}**: {what}", "", f"![{prefix} {s}]({f.name})", ""]
        for key, label, *_ in METRICS + TIMING:
            f = out / f"bars_{key}.png"
            if f in files:
                L += [f"![{label}]({f.name})", ""]
    L += ["## Definitions", "",
          "- **position RMSE / max error**: of |p - p_ref| over the window (after `skip`).",
          "- **attitude RMSE**: of the wrapped roll, pitch, yaw errors against the attitude the controller commanded "
          "to its inner loop (degrees).",
          "- **success**: no termination (crash, flip, out of bounds) and max error <= the scenario's bound; for "
          "`waypoints` also every waypoint reached: closest approach during its hold window below the tolerance.",
          "- **effort**: mean over steps of mean_i (omega_i / omega_hover)^2, omega_hover of the episode's plant "
          "(1 = hover thrust). **saturated**: fraction of steps with any rotor command within 0.1 % of a limit. "
          "**chatter**: mean |omega_i(t) - omega_i(t - dt)| (rad/s).",
          "- **compute**: controller call (or policy normalisation + forward pass, plus the reference controller for "
          "residual policies) per control step and env, microseconds, batched as the benchmark runs it.",
          "- Files: `results.jsonl` (one row per episode), `summary.csv` (these aggregates; `timing_*` columns vary "
          "run to run), `traces.jsonl` (error traces and paths for the plots).", ""]
    (out / "report.md").write_text("\n".join(L), encoding="utf-8")
    return files


def _header_tail(s, plan) -> str:
    sc = get_scenario(s)
    length = sc.length_note(plan.full)
    if plan.length_cap is not None and plan.length_cap < sc.episode_length(plan.full):
        length = f"{plan.length_cap:g} s (capped)"
    return (f"{length}; metrics {'after ' + format(sc.skip, 'g') + ' s' if sc.skip else 'over the whole episode'}; "
            f"success bound {sc.bound:g} m.")
