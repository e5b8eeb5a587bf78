"""The PNG plots of ``quad-gym bench``'s report: 3-D paths, position error over time, metric bars."""

from __future__ import annotations

import dataclasses
import multiprocessing as mp
import warnings
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from quad_gym.safe_io import save_figure
from quad_gym.envs import layout as L

from quad_gym import stats as A

from .aggregate import RATES, _rate_ci, groups, plot_profiles
from .backends import _pool_worker_init  # Ctrl-C to the parent; exits with it
from .report import METRICS, TIMING, group_colors
from .scenarios import get_scenario

__all__ = ["make_plots", "draw_plots", "plot_paths", "plot_errors", "plot_bars"]


def _plt():
    import matplotlib  # matplotlib (the plot extra): only when plotting

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # matplotlib (the plot extra): only when plotting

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
                lim = max(lim, float(np.max(np.abs(e[:, L.HORIZONTAL]))))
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
    save_figure(fig, path)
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
        lo, hi = np.full((2, means.shape[1]), np.nan)
        full = np.isfinite(means).all(axis=0)  # np.quantile is vectorised; nanquantile loops over columns
        lo[full], hi[full] = np.quantile(means[:, full], [a, 1 - a], axis=0)
        if not full.all():
            lo[~full], hi[~full] = np.nanquantile(means[:, ~full], [a, 1 - a], axis=0)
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
    save_figure(fig, path)
    plt.close(fig)


def _group_values(rows, runs, scenario, key, timing):
    """``(value, (lo, hi), per-run values)`` of one entrant group: the IQM (rates: the mean) over
    runs x episodes with its 95 % stratified-bootstrap CI (:mod:`bench.aggregate`'s estimators, seed
    0: deterministic), and each run's own statistic over its episodes; None without a finite value."""
    if timing:  # wall-clock columns live under "timing"; score_matrix reads "metrics"
        rows = [dict(r, metrics=r.get("timing") or {}) for r in rows if r.get("scenario") == scenario]
    try:
        m, _ = A.score_matrix(rows, key, runs, scenario)
    except ValueError:  # not flown by every run (skipped or partial)
        return None
    if not np.isfinite(m).any():
        return None  # e.g. the commanded attitude of a learned policy
    stat = "mean" if key in RATES or key == "success" else "iqm"
    value, lo, hi = A.interval_estimate(m, stat)  # as A.aggregate computes it, the one statistic drawn
    if key == "success":
        lo, hi = _rate_ci(m, (lo, hi))
    per_run = [float(np.nanmean(r)) if stat == "mean" else A.iqm(r) for r in m]
    if not np.isfinite(value):
        return None
    return value, (lo, hi), per_run


#: Entrant bar plots' layout, inches: axes height, room for the rotated names below, title.
AXES_IN, LABEL_IN, TITLE_IN = 1.9, 1.25, 0.7


def plot_bars(plt, key, label, unit, scale, log, rows, plan, colors, path, timing=False):
    """Per scenario (one panel each) one bar per entrant (a controller, a policy or a policy set): its
    IQM over runs x episodes (success: the mean rate), the 95 % CI as an error bar and each of its
    runs as a dot; an entrant's colour is the same in every plot (:func:`bench.report.group_colors`)."""
    grp = groups(plan)
    names = list(grp)
    S = len(plan.scenarios)
    ncol = min(S, 4)
    nrow = -(-S // ncol)
    height = nrow * (AXES_IN + LABEL_IN) + TITLE_IN
    fig, axes = plt.subplots(nrow, ncol, figsize=(max(8.0, ncol * (0.45 * len(names) + 1.4)), height), squeeze=False)
    stat = "mean" if key == "success" else "IQM"
    x = np.arange(len(names))
    for ax, sname in zip(axes.flat, plan.scenarios):
        # one bar, one error-bar and one scatter call per panel (a call per entrant costs more
        # than drawing them)
        at, heights, lows, highs, fills, dots_x, dots_y = [], [], [], [], [], [], []
        for i, g in enumerate(names):
            got = _group_values(rows, grp[g], sname, key, timing)
            if got is None:
                continue
            v, (lo, hi), per_run = got
            v, lo, hi = v * scale, lo * scale, hi * scale
            if log and v <= 0:
                continue
            at.append(i)
            heights.append(v)
            lows.append(max(v - lo, 0.0))
            highs.append(max(hi - v, 0.0) if np.isfinite(hi) else 0.0)
            fills.append(colors[g])
            pts = np.asarray(per_run, dtype=np.float64) * scale
            pts = pts[np.isfinite(pts) & ((pts > 0) if log else True)]
            if len(pts):
                dots_x.append(i + (np.linspace(-0.18, 0.18, len(pts)) if len(pts) > 1 else np.zeros(1)))
                dots_y.append(pts)
        drawn = bool(at)
        if drawn:
            ax.bar(at, heights, 0.7, color=fills, alpha=0.85, yerr=[lows, highs], capsize=3,
                   error_kw={"lw": 1.0, "ecolor": "0.15"})
        if dots_x:
            ax.scatter(np.concatenate(dots_x), np.concatenate(dots_y), s=12, color="white", edgecolors="0.1",
                       linewidths=0.7, zorder=3)
        ax.set_title(sname, fontsize=9)
        ax.set_xticks(x)
        ax.set_xticklabels(names, rotation=60, ha="right", fontsize=7)
        if log and drawn:
            ax.set_yscale("log")
        if key in ("success", "saturation"):
            ax.set_ylim(0, 105)
        ax.tick_params(axis="y", labelsize=7)
    for ax in list(axes.flat)[S:]:
        ax.set_visible(False)
    for r in range(nrow):
        axes[r, 0].set_ylabel(f"{label} ({unit})", fontsize=8)
    note = " (wall clock; varies)" if timing else ""
    fig.suptitle(f"{label}{note}: {stat} per entrant over runs x episodes (bar), 95 % CI (line), each run (dot)",
                 fontsize=10)
    # fixed margins (tight_layout measures every tick label, costlier than drawing the figure):
    # per row the axes and LABEL_IN inches below them for the rotated entrant names
    fig.subplots_adjust(left=0.07, right=0.99, top=1 - TITLE_IN / height, bottom=LABEL_IN / height,
                        hspace=LABEL_IN / AXES_IN, wspace=0.28)
    save_figure(fig, path)
    plt.close(fig)


def make_plots(out, summary, plan, traces, progress=False, rows=None, workers=1, aggregate=None) -> list:
    """The report's PNGs; the bars need the result ``rows`` (none drawn without them), the
    performance profiles ``aggregate`` (:func:`bench.aggregate.aggregate_rows`; none without it).

    ``workers=2`` (the bench's ``--workers``) draws every other plot in one helper process
    (spawned: matplotlib is not fork-safe) while this one draws the rest: drawing is most of
    the report's time. The files are the same either way."""
    tasks = [(kind, s) for s in plan.scenarios for kind in ("paths", "error")]
    if rows is not None:
        tasks += [("bars", m) for m in METRICS] + [("timing", m) for m in TIMING]
    if aggregate is not None:
        tasks += [("profile", (s, {g: it["profile"] for g, it in aggregate.get(s, {}).items() if "profile" in it}))
                  for s in plan.scenarios]
    light = dataclasses.replace(plan, policy_info={}, jobs=[], expected=set())  # what drawing needs, cheap to send
    tasks = list(enumerate(tasks))  # (place in the report, task)
    mine, helper = (tasks[0::2], tasks[1::2]) if workers > 1 and len(tasks) > 1 else (tasks, [])
    bar = None
    if progress:
        try:
            from tqdm.auto import tqdm  # tqdm (optional): only for a progress bar

            bar = tqdm(total=len(tasks), desc="plots", unit="plot", dynamic_ncols=True)
        except ImportError:
            bar = None
    pool = future = None
    if helper:
        pool = ProcessPoolExecutor(max_workers=1, mp_context=mp.get_context("spawn"), initializer=_pool_worker_init)
        future = pool.submit(draw_plots, Path(out), helper, summary, light, traces, rows)
    try:
        files = draw_plots(Path(out), mine, summary, light, traces, rows, bar=bar)
        if future is not None:
            files += future.result()
            if bar is not None:
                bar.update(len(helper))
    finally:
        if pool is not None:
            pool.shutdown(cancel_futures=True)
        if bar is not None:
            bar.close()
    return [f for _, f in sorted(files)]


def draw_plots(out, tasks, summary, plan, traces, rows, bar=None) -> list:
    """Draw ``tasks``, ``(i, ("paths" | "error", scenario))`` or ``(i, ("bars" | "timing", metric))``;
    returns ``[(i, file)]``."""
    plt = _plt()
    names = [e.name for e in plan.entrants]
    colors = group_colors(plan)
    styles = {e.name: ("--" if e.kind == "policy" else "-") for e in plan.entrants}
    by_scen = {}
    for t in traces:
        by_scen.setdefault(t["scenario"], {}).setdefault(t["entrant"], []).append(t)
    files = []
    for i, (kind, what) in tasks:
        if kind == "paths":  # one path per entrant: a set's first run (its runs fly the same episode)
            firsts = [runs[0] for runs in groups(plan).values()]
            per = {n: next((t for t in by_scen.get(what, {}).get(n, []) if "path" in t), None) for n in firsts}
            per = {n: t for n, t in per.items() if t is not None}
            if per:
                f = out / f"paths_{what}.png"
                plot_paths(plt, what, per, names, colors, f, styles)
                files.append((i, f))
        elif kind == "error":
            per = {n: sorted(by_scen.get(what, {}).get(n, []), key=lambda t: t["seed"]) for n in names}
            if any(per.values()):
                f = out / f"error_{what}.png"
                plot_errors(plt, what, per, names, colors, f, get_scenario(what).skip, styles)
                files.append((i, f))
        elif kind == "profile":
            sname, profiles = what
            if profiles:
                f = out / f"profile_{sname}.png"
                plot_profiles(sname, profiles, f, colors)
                files.append((i, f))
        else:
            key, label, unit, scale, log = what
            f = out / f"bars_{key}.png"
            plot_bars(plt, key, label, unit, scale, log, rows, plan, colors, f, timing=(kind == "timing"))
            files.append((i, f))
        if bar is not None:
            bar.update(1)
    return files
