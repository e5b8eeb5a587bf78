"""AGDI's validation report: held-out seeds, a rotor-lag sweep, ablations of the paper's
ambiguities, robustness to gain error and the steady-wind offset (markdown to stdout).

    python -m baselines.tuning.agdi --report default
"""

from __future__ import annotations

import numpy as np

from quad_gym.vehicle import X4_FLYER

from ..agdi import D, AGDIGains
from .agdi import SCENARIOS, SEARCH, Scenario, fly, perturb, summarize

__all__ = ["validation_scenarios", "ABLATIONS", "report"]


def validation_scenarios():
    scs = [
        Scenario("helix_B_100s", "helix", "paper", "paper", 0.0, 100.0),
        Scenario("helix_u15", "helix", "moderate_turbulence", "uniform15", 0.0, 100.0),
        Scenario("waypoints_u15", "waypoints", "moderate_turbulence", "uniform15", 0.0, 31.75),
        Scenario("hover_u15", "hover", "moderate_turbulence", "uniform15", 0.0, 10.0),
        Scenario("helix_heavy", "helix", "paper", "heavy", 0.0, 30.0),
        Scenario("helix_u30", "helix", "moderate_turbulence", "uniform30", 0.0, 30.0),
        Scenario("waypoints_severe", "waypoints", "severe_turbulence", "uniform15", 0.0, 31.75),
    ]
    for tau in (0.02, 0.035, 0.05, 0.065, 0.08, 0.1):
        for task, wind, dur in (("helix", "paper", 30.0), ("waypoints", "moderate_turbulence", 31.75),
                                ("hover", "moderate_turbulence", 10.0)):
            scs.append(Scenario(f"{task}_u15_lag{round(tau * 1000)}ms", task, wind, "uniform15", tau, dur))
    return scs


ABLATIONS = (
    ("tuned (scaled P, P' dropped)", "scaled", {}),
    ("no null-space control", "no_null", {}),
    ("scaled P, raw P' term", "scaled", {"pdot_weight": 1.0, "pdot_tau": 0.0}),
    ("exact P, P' dropped", "exact", {}),
    ("exact P, raw P' term", "exact", {"pdot_weight": 1.0, "pdot_tau": 0.0}),
    ("exact P, P' low-passed 50 ms", "exact", {"pdot_weight": 1.0, "pdot_tau": 0.05}),
    ("plain Moore-Penrose (nu ~ 0)", "scaled", {"gamma": 0.0, "nu0": 1e-9}),
    ("ea_guard 1e-3 rad^2", "scaled", {"ea_guard": 1e-3}),
    ("ea_guard 1e-4 rad^2", "scaled", {"ea_guard": 1e-4}),
    ("ea_guard 1e-8 rad^2", "scaled", {"ea_guard": 1e-8}),
    ("C_hat unbounded (chat_max 1e3)", "scaled", {"chat_max": 1e3}),
    ("C_hat g1 = g2 = 1, unbounded", "scaled", {"g1": 1.0, "g2": 1.0, "chat_max": 1e3}),
    ("C_hat g1 = g2 = 1, bounded", "scaled", {"g1": 1.0, "g2": 1.0}),
    ("C_hat adaptation off (g2 0)", "scaled", {"g2": 0.0}),
)


def _internals(res, cand=None, gi=0) -> dict:
    """nu range and C_hat maximum over the commanded rows of each run (AGDI's ``diag``)."""
    d = res.rollout.extras["diag"]
    rows = np.isfinite(d[..., D.NU])
    nu = np.where(rows, d[..., D.NU], np.nan)
    chat = np.where(rows, d[..., D.CHAT], np.nan)
    return {"nu_min": float(np.nanmin(nu)), "nu_max": float(np.nanmax(nu)), "chat_max": float(np.nanmax(chat))}


def _scenario_rows(gains, scenarios, seeds, controller="agdi", projector="scaled", null_space=True) -> dict:
    """summarize() of each scenario, with AGDI's internals, one scenario at a time (traces on)."""
    out = {}
    for sc in scenarios:
        res, cand, labels = fly([gains], [sc], seeds, controller, projector, null_space, traces=True)
        out[sc.name] = dict(summarize(res.records, labels)[sc.name], **_internals(res))
    return out


def _fmt_row(name, x):
    return (f"| {name} | {x['crashes']}/{x['runs']} | {x['pos_rmse_m']:.3f} | {x['pos_max_m']:.3f} | "
            f"{x['att_rmse_deg']:.3f} | {x['att_cmd_rmse_deg']:.4f} | {x['chatter_rad_s']:.2f} | "
            f"{x['nu_min']:.2g} .. {x['nu_max']:.3g} | {x['chat_max']:.3g} |")


_HEAD = ("| scenario | crashes | pos RMSE m | pos max m | att RMSE deg (vs reference) | att vs cmd deg | "
         "chatter rad/s | nu min .. max | C_hat max |\n|---|---|---|---|---|---|---|---|---|")


def report(gains: AGDIGains, seeds=8, ablation_seeds=3, log=print):
    """Markdown tables: AGDI and GDI on held-out seeds and a rotor-lag sweep, then
    ablations of the paper's ambiguities on helix B, hover and helix with 50 ms lag."""
    out = {}
    scs = validation_scenarios()
    held_out = list(range(100, 100 + seeds))
    for ctl in ("agdi", "gdi"):
        summ = _scenario_rows(gains, scs, held_out, ctl)
        out[ctl] = summ
        log(f"\n### {ctl.upper()} ({seeds} held-out seeds per scenario; metrics after t = 5 s)\n")
        log(_HEAD)
        for name, x in summ.items():
            log(_fmt_row(name, x))
    abl_sc = [SCENARIOS["helix_B"], SCENARIOS["hover_u15"], SCENARIOS["helix_lag50"]]
    log(f"\n### AGDI ablations ({ablation_seeds} seeds; helix B / hover u15 / helix u15 + 50 ms lag)\n")
    log(_HEAD)
    out["ablations"] = {}
    for label, proj, change in ABLATIONS:
        summ = _scenario_rows(gains.replace(**change), abl_sc, list(range(100, 100 + ablation_seeds)), "agdi",
                              "scaled" if proj == "no_null" else proj, null_space=proj != "no_null")
        out["ablations"][label] = summ
        for name, x in summ.items():
            log(_fmt_row(f"{label}: {name}", x))
    # Robustness to gain error: every searched gain multiplied by exp(0.5 N(0, 1)).
    rng = np.random.default_rng(1234)
    sets = [perturb(gains, rng, 0.5, list(SEARCH)) for _ in range(64)]
    rob_sc = [SCENARIOS["helix_B"], SCENARIOS["hover_u15"]]
    log("\n### Robustness to gain error (64 random gain sets, each searched gain x exp(0.5 N(0,1)); "
        "helix B and hover u15, 1 seed each)\n")
    out["gain_error"] = {}
    for ctl in ("agdi", "gdi"):
        res, cand, _ = fly(sets, rob_sc, [100], ctl)
        crashed = np.zeros(len(sets), dtype=bool)
        for r, c in zip(res.records, cand):
            crashed[c] |= r["terminated"]
        out["gain_error"][ctl] = int(crashed.sum())
        log(f"- {ctl.upper()}: {int(crashed.sum())}/64 gain sets crash at least one of the two runs")
    # Steady wind: the PD outer loop leaves an offset ~ F / (m c2).
    sc = Scenario("hover_steady5", "hover", "steady", "none", 0.0, 10.0)
    res, _, _ = fly([gains], [sc], [0], traces=True)
    r = res.rollout
    last = int(np.flatnonzero(r.alive[:, 0]).max())
    v = 5.0
    drag = (X4_FLYER.drag_lin + X4_FLYER.drag_quad * v) * v
    off = r.measured[last, 0, 0] - r.reference[last, 0, 0]
    pred = drag / (X4_FLYER.mass * gains.c2)
    out["steady_wind_offset_m"] = {"measured": float(off), "predicted_F_over_m_c2": float(pred)}
    log(f"\n### Steady 5 m/s wind, hover, nominal plant\n\n- x offset at t = {r.t[last]:.2f} s: "
        f"{off:.4f} m; F/(m c2) with F = drag at 5 m/s = {drag:.2f} N: {pred:.4f} m")
    return out
