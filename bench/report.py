"""Aggregates, the terminal table, ``summary.csv`` and ``report.md`` of ``quad-gym bench`` (plots: :mod:`bench.plots`).

Aggregation: per (scenario, entrant), the mean and 95 % percentile-bootstrap confidence
interval of each per-episode metric (:func:`quad_gym.stats.bootstrap_ci`, 2000
resamples, seed 0, episodes ordered by seed: deterministic). Rates (success, crashes) get
the Wilson score interval (:func:`quad_gym.stats.wilson_ci`), which a bootstrap of 0/1
outcomes would collapse to a point at 0/n or n/n. NaN metrics (the
commanded-attitude RMSE of a learned policy, which commands no attitude) are left out,
and an entrant with no finite value shows "—". Compute time is a wall-clock measurement: reported (columns
``timing_*``, marked ``*`` in the table), never part of what must repeat exactly.
"""

from __future__ import annotations

import csv
import math
import platform
import time
from pathlib import Path

import numpy as np
import numba

from quad_gym import safe_io
from quad_gym.envs.kernel import REASONS
from quad_gym.flyable import FLYABLE
from quad_gym.stats import bootstrap_ci, rate_ci
import quad_gym

from .aggregate import flyable_of_rows, groups
from .colors import colors_for_groups, entrant_colors
from .html_report import write_html_report
from .scenarios import get_scenario

__all__ = ["METRICS", "TIMING", "aggregate", "termination_causes", "format_table", "write_summary_csv", "write_report",
           "entrant_colors", "group_colors"]

# key, label, unit, scale for display, log axis in bar charts
METRICS = (
    ("success", "success", "%", 100.0, False),
    ("position_rmse", "pos RMSE", "m", 1.0, True),
    ("position_max", "max err", "m", 1.0, True),
    ("attitude_rmse_deg", "att RMSE", "deg", 1.0, True),
    ("attitude_cmd_rmse_deg", "att cmd RMSE", "deg", 1.0, True),
    ("effort", "effort", "x hover", 1.0, False),
    ("saturation", "saturated", "%", 100.0, False),
    ("chatter", "chatter", "rad/s", 1.0, True),
)
TIMING = (("compute_us_per_step", "compute*", "us/step", 1.0, True),)

#: Plot colours (matplotlib's tab10 order, then two more).
def group_colors(plan) -> dict:
    """One colour per entrant of the report, the same in every plot (:func:`bench.colors.colors_for_groups`)."""
    return colors_for_groups(groups(plan))


def _f(v) -> float:
    return float("nan") if v is None else float(v)


# ---------------------------------------------------------------------------------------
# Aggregation
# ---------------------------------------------------------------------------------------
def aggregate(rows, plan, flyable=FLYABLE) -> list:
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
                if key == "success":  # a rate: Wilson interval
                    item["metrics"][key] = rate_ci([r["metrics"].get("success") for r in rs])
                    continue
                vals = [_f(r["metrics"].get(key)) for r in rs]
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
            item["termination_times"] = [float(r["metrics"]["duration"]) for r in rs
                                         if r["metrics"].get("termination", "none") != "none"]
            item["crashes"] = sum(reasons.values())
            item["flyable"] = flyable_of_rows(rs, flyable) if rs else None
            item["crash_rate"] = rate_ci([r["metrics"].get("termination", "none") != "none" for r in rs])
            if rs and "waypoints_total" in rs[0]["metrics"]:
                item["waypoints"] = (sum(int(r["metrics"]["waypoints_reached"]) for r in rs),
                                     sum(int(r["metrics"]["waypoints_total"]) for r in rs))
            out.append(item)
        for name, path, reason in plan.skipped:
            out.append({"scenario": sname, "entrant": name, "kind": "policy", "detail": "", "n": 0,
                        "expected": plan.episodes, "status": "skipped", "reason": reason, "path": path,
                        "metrics": {}, "timing": {}, "terminations": {}, "termination_times": [], "crashes": 0})
    return out


def termination_causes(summary, groups) -> list:
    """How episodes ended, per scenario and entrant group (a set's runs pooled; ``groups``:
    :func:`bench.aggregate.groups`): ``{"scenario", "entrant", "episodes", "counts": {reason: n},
    "median_s"}``, ``median_s`` the median time to termination of the terminated episodes (None if
    none). A flip is a lost attitude, out of bounds a lost position, a crash a ground contact."""
    by = {(it["scenario"], it["entrant"]): it for it in summary if it["status"] != "skipped"}
    out = []
    for sname in dict.fromkeys(it["scenario"] for it in summary):
        for g, runs in groups.items():
            items = [by[(sname, r)] for r in runs if (sname, r) in by]
            if not items:
                continue
            counts, times = {}, []
            for it in items:
                for reason, n in it["terminations"].items():
                    counts[reason] = counts.get(reason, 0) + n
                times += it["termination_times"]
            out.append({"scenario": sname, "entrant": g, "episodes": sum(it["n"] for it in items), "counts": counts,
                        "median_s": float(np.median(times)) if times else None})
    return out


def _termination_section(summary, plan) -> list:

    causes = termination_causes(summary, groups(plan))
    reasons = [r for r in REASONS if r != "none" and any(c["counts"].get(r) for c in causes)]
    L = ["## Termination causes", "", "Episodes that ended early, by the env's reason, per entrant (a set's runs "
         "pooled): flip = lost attitude, out_of_bounds = lost position, crash = ground contact; median time to "
         "termination of those episodes.", ""]
    if not reasons:
        return L + ["No episode ended early.", ""]
    rows = [[c["scenario"], c["entrant"], c["episodes"], *(c["counts"].get(r, 0) for r in reasons),
             "—" if c["median_s"] is None else f"{c['median_s']:.2f}"] for c in causes]
    return L + [_md_table(["scenario", "entrant", "episodes", *reasons, "median s to termination"], rows), ""]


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
    ("attitude_cmd_rmse_deg", "att cmd deg", False),
    ("effort", "effort", False),
    ("saturation", "sat %", False),
    ("chatter", "chatter rad/s", False),
)


def format_table(summary, plan) -> str:
    """Plain aligned text, one block per scenario (means [95 % CI])."""
    scale = {k: s for k, _, _, s, _ in METRICS}
    lines = []
    heads = ["entrant", "n", "term."] + [h for _, h, _ in _TABLE_COLS] + ["hf %", "lag x", "flyable", "compute us*"]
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
            row += _flyable_cells(it.get("flyable"))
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
    lines.append("Means over episodes [95 % bootstrap CI; success: Wilson interval]. term.: episodes terminated early (crash, flip, out of "
                 "bounds). att RMSE: geodesic angle to the attitude the reference implies (thrust along a_ref + g e_z, reference yaw). att cmd: to the attitude the inner loop was commanded (learned policies command none: —). effort: mean (omega/omega_hover)^2. sat: steps with a rotor at a limit. "
                 "* compute time per control step per env, wall clock (varies run to run).")
    return "\n".join(lines)


def _flyable_cells(f) -> list:
    """The table's hf %, lag x and flyable cells of one entrant (``-``: no lag check)."""
    if f is None:
        return ["-", "-", "-"]
    lag = f["lag_sensitivity"]
    return [_num(f["high_frequency"], 100.0), "inf" if lag == math.inf else _num(lag), "yes" if f["flyable"] else "NO"]


def _g(v) -> str:
    return "" if v is None or not math.isfinite(v) else f"{v:.6g}"


def write_summary_csv(path, summary, plan) -> None:
    reasons = [r for r in REASONS if r != "none"]  # one count column per termination reason
    cols = ["scenario", "entrant", "kind", "status", "episodes"] + [f"terminations_{r}" for r in reasons]
    cols += ["crash_rate_mean", "crash_rate_lo", "crash_rate_hi"]
    for key, *_ in METRICS:
        cols += [f"{key}_mean", f"{key}_lo", f"{key}_hi"]
    cols += ["waypoints_reached", "waypoints_total"]
    for key, *_ in TIMING:
        cols += [f"timing_{key}_mean", f"timing_{key}_lo", f"timing_{key}_hi"]
    with safe_io.atomic_open(path, "w", "summary table", newline="") as f:
        w = csv.writer(f)
        w.writerow(cols)
        for it in summary:
            row = [it["scenario"], it["entrant"], it["kind"],
                   it["status"] if it["status"] != "skipped" else "skipped: " + it["reason"].splitlines()[0],
                   it["n"]] + [it["terminations"].get(r, 0) for r in reasons]
            row += [_g(v) for v in it.get("crash_rate", (None,) * 3)]
            for key, *_ in METRICS:
                row += [_g(v) for v in it["metrics"].get(key, (None,) * 3)]
            wp = it.get("waypoints")
            row += [wp[0], wp[1]] if wp else ["", ""]
            for key, *_ in TIMING:
                row += [_g(v) for v in it["timing"].get(key, (None,) * 3)]
            w.writerow(row)


# ---------------------------------------------------------------------------------------
# report.md
# ---------------------------------------------------------------------------------------
def _md_table(heads, rows) -> str:
    out = ["| " + " | ".join(heads) + " |", "|" + "|".join("---" for _ in heads) + "|"]
    out += ["| " + " | ".join(str(c).replace("|", "\\|") for c in r) + " |" for r in rows]
    return "\n".join(out)


def _versions_line() -> str:
    parts = [f"quad_gym {quad_gym.__version__}", f"numpy {np.__version__}", f"numba {numba.__version__}",
             f"python {platform.python_version()}"]
    try:
        import stable_baselines3  # SB3 (the rl extra): only when this path runs
        import torch  # torch (the rl extra): only when this path runs

        parts += [f"torch {torch.__version__}", f"stable-baselines3 {stable_baselines3.__version__}"]
    except ImportError:
        pass
    return ", ".join(parts)


def write_report(out, summary, plan, traces, errors=(), plots=True, command=None, phases=None,
                 progress=False, make_plots=None, rows=None, workers=1, aggregate=None) -> list:
    """``report.md`` and ``report.html`` (+ the PNG plots by ``make_plots``, :func:`bench.plots.make_plots`, unless
    ``plots=False``; passed in because the plots module reads this one's metric table); returns the plot files.
    ``phases`` (seconds of the run so far) gets ``report_s`` added."""
    t0 = time.perf_counter()
    out = Path(out)
    files = []
    plot_note = None
    if plots and make_plots is not None:
        try:
            files = make_plots(out, summary, plan, traces, progress=progress, rows=rows, workers=workers, aggregate=aggregate)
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
    L += ["## Scenarios", "", "Definitions: `bench/scenarios.py`." + ("" if plan.full else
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
    L += ["## Results", "", "Mean over episodes [95 % bootstrap CI; success: Wilson interval]. `—`: not defined (learned policies command no "
          "attitude) or no data. Compute time (`*`) is wall clock per control step per env and varies from run to "
          "run; everything else repeats exactly.", ""]
    heads = ["entrant", "n", "terminated", "success %", "pos RMSE (m)", "max err (m)", "att RMSE (deg)", "att cmd RMSE (deg)",
             "effort",
             "saturated %", "chatter (rad/s)", "compute* (us)"]
    for s in plan.scenarios:
        L += [f"### {s}", "", f"{get_scenario(s).title}. " + _header_tail(s, plan), ""]
        rows = []
        for it in summary:
            if it["scenario"] != s:
                continue
            if it["status"] == "skipped":
                rows.append([it["entrant"], 0, "", "skipped", "", "", "", "", "", "", "", ""])
                continue
            term = ", ".join(f"{v} {k}" for k, v in sorted(it["terminations"].items())) or "0"
            r = [it["entrant"], it["n"] if it["status"] == "ok" else f"{it['n']} of {it['expected']}", term]
            for key in ("success", "position_rmse", "position_max", "attitude_rmse_deg", "attitude_cmd_rmse_deg",
                        "effort", "saturation", "chatter"):
                r.append(_cell(it["metrics"][key], scale[key]))
            r.append(_cell(it["timing"]["compute_us_per_step"], with_ci=False))
            if it.get("waypoints"):
                r[3] += f" ({it['waypoints'][0]}/{it['waypoints'][1]} wp)"
            rows.append(r)
        L += [_md_table(heads, rows), ""]
    L += _termination_section(summary, plan)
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
    L += aggregate_section(out, plan, plots=bool(files))
    L += ["## Definitions", "",
          "- **position RMSE / max error**: of |p - p_ref| over the window (after `skip`).",
          "- **attitude RMSE**: of the geodesic angle (degrees) between the vehicle's attitude and the attitude the "
          "reference implies by differential flatness (thrust axis along a_ref + g e_z, heading psi_ref): the same "
          "target for every entrant. **att cmd RMSE**: the same angle against the attitude each controller's inner "
          "loop was commanded after its filters (learned policies command none).",
          "- **success**: no termination (crash, flip, out of bounds) and max error <= the scenario's bound; for "
          "`waypoints` also every waypoint reached: closest approach during its hold window below the tolerance.",
          "- **effort**: mean over steps of mean_i (omega_i / omega_hover)^2, omega_hover of the episode's plant "
          "(1 = hover thrust). **saturated**: fraction of steps with any rotor command within 0.1 % of a limit. "
          "**chatter**: mean |omega_i(t) - omega_i(t - dt)| (rad/s).",
          "- **compute**: controller call (or policy normalisation + forward pass, plus the reference controller for "
          "residual policies) per control step and env, microseconds, batched as the benchmark runs it.",
          "- Files: `results.jsonl` (one row per episode), `summary.csv` (these aggregates; `timing_*` columns vary "
          "run to run), `traces.jsonl` (error traces and paths for the plots).", ""]
    safe_io.write_text(out / "report.md", "\n".join(L), "bench report")
    write_html_report(out)  # report.html: the same page, images inlined
    return files


def aggregate_section(out, plan, plots: bool = True) -> list:
    """report.md lines: the per-entrant aggregates (``aggregate.txt``, written by :mod:`bench.aggregate`
    before the report) and the performance profiles, one per scenario."""
    out = Path(out)
    table = out / "aggregate.txt"
    if not table.exists():
        return []
    L = ["## Per entrant: IQM over runs x episodes", "",
         "A policy set's runs pooled (`aggregate.json` has everything); the bars above show the same IQMs.", "",
         "```", table.read_text(encoding="utf-8").rstrip("\n"), "```", ""]
    if plots:
        for s in plan.scenarios:
            f = out / f"profile_{s}.png"
            if f.exists():
                L += [f"**{s}**: performance profile (fraction of episodes with position RMSE <= tau)", "",
                      f"![profile {s}]({f.name})", ""]
    return L


def _header_tail(s, plan) -> str:
    sc = get_scenario(s)
    length = sc.length_note(plan.full)
    if plan.length_cap is not None and plan.length_cap < sc.episode_length(plan.full):
        length = f"{plan.length_cap:g} s (capped)"
    return (f"{length}; metrics {'after ' + format(sc.skip, 'g') + ' s' if sc.skip else 'over the whole episode'}; "
            f"success bound {sc.bound:g} m.")
