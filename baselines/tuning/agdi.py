"""Gain search for :class:`baselines.agdi.AGDI` (and :class:`GDI`): a rerunnable script.

    python -m baselines.tuning.agdi --help
    python -m baselines.tuning.agdi                      # default search
    python -m baselines.tuning.agdi --evaluate baselines/tuned/agdi.json   # metrics only
    python -m baselines.tuning.agdi --report default     # held-out seeds, lag sweep, ablations (validation report)
    python -m baselines.tuning.agdi --bench              # compute() timing at N = 1, 64, 4096

Objective (lower is better; :mod:`.objective`), over closed-loop runs of the project's
runner that fly all in one batch (each env its own plant, wind, reference and gains; all
runs start at rest on the reference's start, so the helix begins with its 3.1 m/s
catch-up; the env ends a run early on a tilt beyond 80 deg, a position error beyond
10 m, ground contact or a non-finite state):

* **scenarios** (``SCENARIOS``; 30 s of helix, 31.75 s of waypoints, 10 s of hover):
  ``helix_B`` = scenario B (``paper`` wind preset: 3 m/s mean, 1 m/s gust, Dryden
  W20 = 3 m/s; ``paper`` randomization: -10 % on mass, inertia, b, k, arm), weight 2;
  ``helix_u15`` (+-15 % parameters, moderate turbulence); ``helix_heavy`` (the
  non-cancelling ``heavy`` plant, paper wind); ``waypoints_u15`` and ``hover_u15``
  (+-15 %, moderate turbulence; hover weight 0.5); ``helix_lag50`` and
  ``waypoints_lag50`` (+-15 % and an unmodelled 50 ms first-order rotor lag,
  ``motor_tau = 0.05`` on the plant only), ``helix_B_noise`` (scenario B with 0.2 mrad
  white noise on the Euler angles the controller sees, :class:`AttitudeNoise`).
  ``--seeds`` env seeds each (default 3: seeds 0, 1, 2; the report uses held-out seeds 100+);
* **per run** (``Weights``): position RMSE after ``t0`` = 5 s (m) plus ``w_att`` (default
  0.2 per degree) times the commanded-attitude RMSE after t0 (geodesic angle to the
  attitude the inner loop was commanded, :mod:`quad_gym.metrics`) plus ``w_chatter``
  (default 0.03 per rad/s) times the rotor-command chatter over the whole run, plus
  ``w_chatter_ss`` (default 0.1 per rad/s) times the chatter after ``--steady-after`` = 5 s
  only: the whole-run term is dominated by the start transient from rest, the
  steady-state term sees a limit cycle (docs/agdi.md, "The nu floor");
* **crash** (the run ended early): the run scores ``crash_penalty`` (default 100);
* **objective** = weighted mean of the run scores (each capped at the crash penalty).

Search (:func:`.search.random_search`): a (1+lambda) random search in log space around
the incumbent over the gains in ``SEARCH`` (x and y outer-loop gains tied), ``--iters``
rounds of ``--pop`` candidates, each round one batch. The initial incumbent is the
hand-set ``START`` below (or ``--init``, with single fields overridden by ``--set
NAME=VALUE``). A candidate's ``nu_min`` is lifted to ``NU_MIN_MARGIN`` (5) times
``agdi.nu_floor_for_stability`` of its gains. Deterministic for a given ``--rng``.
The result is written to ``baselines/tuned/<controller>.json`` (``--out``), with the
gains, the objective, the per-scenario metrics and the command line. The dataclass
defaults of :class:`AGDIGains` are a copy of that file's gains.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from quad_gym.envs import layout as L
from quad_gym.vehicle import X4_FLYER

from ..agdi import AGDI, GDI, D, AGDIGains, nu_floor_for_stability
from ..base import TUNED_DIR
from ..rollout import controller_class, run_episodes
from .objective import OBJECTIVE_KEYS, Weights, gain_set_objectives
from .search import perturb_log, random_search

__all__ = ["Scenario", "SCENARIOS", "SEARCH", "START", "AT_REST", "AttitudeNoise", "scenario_env", "fly", "evaluate",
           "summarize", "perturb", "validation_scenarios", "ABLATIONS", "report", "main"]

#: Every run starts at rest on the reference's start (position, yaw; rotors at hover).
AT_REST = {"velocity": (0.0, 0.0, 0.0)}
#: The tuners' crash tilt (deg): beyond it a run counts as lost.
MAX_TILT_DEG = 80.0


@dataclass(frozen=True)
class Scenario:
    name: str
    task: str = "helix"
    wind: str = "paper"
    randomize: str = "paper"
    motor_tau: float = 0.0
    duration: float = 30.0
    weight: float = 1.0
    att_noise: float = 0.0  # rad, white noise on the Euler angles the controller sees


SCENARIOS = {
    "helix_B": Scenario("helix_B", "helix", "paper", "paper", 0.0, 30.0, 2.0),
    "helix_u15": Scenario("helix_u15", "helix", "moderate_turbulence", "uniform15", 0.0, 30.0, 1.0),
    "helix_heavy": Scenario("helix_heavy", "helix", "paper", "heavy", 0.0, 30.0, 1.0),
    "waypoints_u15": Scenario("waypoints_u15", "waypoints", "moderate_turbulence", "uniform15", 0.0, 31.75, 1.0),
    "hover_u15": Scenario("hover_u15", "hover", "moderate_turbulence", "uniform15", 0.0, 10.0, 0.5),
    "helix_lag50": Scenario("helix_lag50", "helix", "paper", "uniform15", 0.05, 30.0, 1.0),
    "waypoints_lag50": Scenario("waypoints_lag50", "waypoints", "moderate_turbulence", "uniform15", 0.05, 31.75, 1.0),
    "helix_B_noise": Scenario("helix_B_noise", "helix", "paper", "paper", 0.0, 30.0, 1.0, 2e-4),
}


class AttitudeNoise:
    """A controller that sees its Euler angles with white noise of ``sigma[n]`` rad (env n);
    the physics uses the true state. Envs with the same ``stream[n]`` (the same scenario and
    seed: one per candidate gain set) see the same noise, so candidates are compared on it.
    Everything else is the wrapped controller's."""

    #: Steps of noise drawn at once (the same numbers as one draw per step: numpy's
    #: generator fills an array element by element).
    DRAW_BLOCK = 64

    def __init__(self, inner, sigma, stream, seed: int = 0):
        self.inner = inner
        self.sigma = np.asarray(sigma, dtype=np.float64)[:, None]
        self.stream = np.asarray(stream)
        self.n_streams = int(self.stream.max()) + 1
        self.rng = np.random.default_rng(seed)
        self._seen = np.zeros((len(self.stream), 12))
        self._noise = np.zeros((0, self.n_streams, 3))
        self._next = 0

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def reset(self, mask=None) -> None:
        self.inner.reset(mask)

    def compute(self, measured, reference):
        if self._next == len(self._noise):
            self._noise = self.rng.standard_normal((self.DRAW_BLOCK, self.n_streams, 3))
            self._next = 0
        z = self._noise[self._next]
        self._next += 1
        self._seen[:] = measured
        self._seen[:, L.MEAS_EULER] += self.sigma * z[self.stream]
        return self.inner.compute(self._seen, reference)


def scenario_env(sc: Scenario) -> dict:
    """``QuadAGDI-v0`` keyword arguments of a tuning scenario."""
    kw = dict(task=sc.task, wind=sc.wind, randomize=sc.randomize, episode_length=sc.duration,
              max_tilt_deg=MAX_TILT_DEG)
    if sc.motor_tau:
        kw["plant_overrides"] = {"motor_tau": sc.motor_tau}
    return kw


def fly(gains_list, scenarios, seeds, controller="agdi", projector="scaled", null_space=True, t0=5.0,
        steady_after=None, traces=False, metrics=None):
    """Every gain set on every (scenario, seed), one batch; returns ``(Episodes, candidate
    index per run, labels (scenario, seed) per run)``. Runs are ordered scenario, candidate, seed."""
    G, S = len(gains_list), len(seeds)
    cls = controller_class(controller)
    cand = np.tile(np.repeat(np.arange(G), S), len(scenarios))
    ctrl = cls(X4_FLYER, 0.01, len(cand), gains=gains_list[0], projector=projector, null_space=null_space)
    for gi in range(1, G):
        ctrl.set_env_gains(gains_list[gi], np.flatnonzero(cand == gi))
    sigma = np.repeat([sc.att_noise for sc in scenarios], G * S)
    if np.any(sigma > 0):
        stream = np.tile(np.arange(S), G * len(scenarios)) + S * np.repeat(np.arange(len(scenarios)), G * S)
        ctrl = AttitudeNoise(ctrl, sigma, stream)
    res = run_episodes(ctrl, [scenario_env(sc) for sc in scenarios], [list(seeds) * G for _ in scenarios],
                       initial_state=AT_REST, skip=t0, steady_after=steady_after, traces=traces, streaming=not traces, metrics=metrics)
    labels = [(sc.name, int(s)) for sc in scenarios for _ in range(G) for s in seeds]
    return res, cand, labels


def evaluate(gains_list, scenarios, seeds, controller="agdi", projector="scaled", weights: Weights = Weights(),
             t0=5.0, null_space=True, metrics=OBJECTIVE_KEYS):
    """Objective per gain set (G,), the runs' records and labels (candidate-major per scenario).
    The records hold what the objective reads (``metrics``; None: every metric, for
    :func:`summarize`)."""
    res, cand, labels = fly(gains_list, scenarios, seeds, controller, projector, null_space, t0,
                            steady_after=weights.steady_after, metrics=metrics)
    w_of = {sc.name: sc.weight for sc in scenarios}
    obj = gain_set_objectives(res.records, cand, [w_of[lab[0]] for lab in labels], weights, len(gains_list))
    return obj, res.records, labels, cand


def summarize(records, labels, cand=None, gi=0) -> dict:
    """Per scenario: runs, crashes, and over the runs that did not crash the mean position,
    commanded-attitude and reference-attitude RMSE, chatter, and the largest position error."""
    rows = {}
    for i, (name, _) in enumerate(labels):
        if cand is None or cand[i] == gi:
            rows.setdefault(name, []).append(records[i])
    out = {}
    for name, rs in rows.items():
        ok = [r for r in rs if not r["terminated"]]

        def mean(key, ok=ok):  # NaN for a metric the records do not hold (evaluate's ``metrics``)
            return float(np.mean([r.get(key, math.nan) for r in ok])) if ok else float("nan")

        out[name] = {
            "runs": len(rs), "crashes": len(rs) - len(ok),
            "pos_rmse_m": mean("position_rmse"),
            "pos_max_m": float(np.max([r.get("position_max", math.nan) for r in ok])) if ok else float("nan"),
            "att_cmd_rmse_deg": mean("attitude_cmd_rmse_deg"),
            "att_rmse_deg": mean("attitude_rmse_deg"),
            "chatter_rad_s": mean("chatter"),
            "chatter_steady_rad_s": mean("chatter_steady") if ok and "chatter_steady" in ok[0] else float("nan"),
        }
    return out


# Hand-set starting point of the search (fixed here so that a rerun reproduces the
# result whatever the current AGDIGains defaults are; ``--init`` overrides it).
START = {
    "c1": 5.0,
    "c2": 9.0,
    "c3": 5.0,
    "c4": 9.0,
    "c5": 6.0,
    "c6": 9.0,
    "acc_xy_max": 6.0,
    "tilt_max_deg": 30.0,
    "thrust_min_ratio": 0.2,
    "thrust_max_ratio": 0.85,
    "filt_wn": 25.0,
    "filt_zeta": 1.0,
    "kappa1": 1.0,
    "kappa2": 1.0,
    "kappa3": 1.0,
    "a1": 20.0,
    "a2": 100.0,
    "gamma": 0.001,
    "nu0": 1.0,
    "ea_guard": 1e-06,
    "q_rp": 40.0,
    "q_yaw": 10.0,
    "eps": 0.1,
    "pdot_weight": 0.0,
    "pdot_tau": 0.05,
    "eta": 0.05,
    "g1": 1.0,
    "g2": 0.05,
    "eps0": 1.0,
    "phi_bl": 0.1,
    "chat0": 0.0,
    "chat_max": 0.1,
}

# Gains searched (log-space multiplicative steps) and their bounds.
SEARCH = {
    "c1": (1.0, 15.0), "c2": (1.0, 40.0), "c5": (1.0, 15.0), "c6": (1.0, 40.0),
    "filt_wn": (5.0, 60.0), "a1": (2.0, 80.0), "a2": (1.0, 2000.0),
    "gamma": (1e-7, 10.0), "nu0": (1e-3, 100.0), "q_rp": (2.0, 200.0), "q_yaw": (1.0, 100.0),
    "eta": (1e-4, 10.0), "phi_bl": (1e-4, 10.0), "kappa3": (0.05, 10.0), "g2": (1e-4, 10.0),
    "chat_max": (1e-3, 10.0), "g1": (0.05, 20.0), "eps": (1e-3, 10.0), "ea_guard": (1e-10, 1e-4),
    "nu_min": (1e-3, 1.0),
}
# nu_min is kept at or above this multiple of the sampled loop's limit (agdi.nu_floor_for_stability):
# at most a fifth of the stiffness at which eq (40)'s nu settles on the limit cycle.
NU_MIN_MARGIN = 5.0
TIED = {"c3": "c1", "c4": "c2"}  # x and y share gains (the vehicle is symmetric)


def perturb(g: AGDIGains, rng, step, names) -> AGDIGains:
    d = perturb_log(g.as_dict(), SEARCH, names, rng, step)
    for k, src in TIED.items():
        d[k] = d[src]
    if "nu_min" in names:
        d["nu_min"] = max(d["nu_min"], nu_floor_for_stability(AGDIGains.from_dict(d), X4_FLYER, 0.01, NU_MIN_MARGIN))
    return AGDIGains.from_dict(d)


def bench(log=print, repeats=5):
    """Time ``compute()`` end to end from Python (best of ``repeats``) at N = 1, 64, 4096."""
    res = {}
    for cls in (AGDI, GDI):
        for n in (1, 64, 4096):
            c = cls(X4_FLYER, 0.01, n)
            rng = np.random.default_rng(0)
            meas = rng.normal(size=(n, 12)) * 0.1
            meas[:, 2] += 5.0
            ref = np.zeros((n, 12))
            ref[:, 2] = 5.0
            c.compute(meas, ref)
            reps = {1: 20000, 64: 2000, 4096: 100}[n]
            best = math.inf
            for _ in range(repeats):
                t = time.perf_counter()
                for _ in range(reps):
                    c.compute(meas, ref)
                best = min(best, (time.perf_counter() - t) / reps)
            res[f"{cls.name}_N{n}"] = best
            log(f"{cls.__name__:4s} N={n:5d}: {best * 1e6:9.2f} us/call  {n / best / 1e6:6.2f} M env-calls/s")
    return res


def _gains_arg(path) -> AGDIGains:
    return AGDIGains() if str(path) == "default" else AGDIGains.from_json(path)


# ---------------------------------------------------------------------------------------
# The validation report (--report): held-out seeds, a rotor-lag sweep, ablations of the paper's
# ambiguities, robustness to gain error and the steady-wind offset (markdown to stdout)
# ---------------------------------------------------------------------------------------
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


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    ap.add_argument("--controller", choices=("agdi", "gdi", "agdi_paper"), default="agdi")
    ap.add_argument("--projector", choices=("scaled", "exact"), default="scaled")
    ap.add_argument("--iters", type=int, default=100, help="search rounds (default 100)")
    ap.add_argument("--pop", type=int, default=8, help="candidates per round (default 8)")
    ap.add_argument("--step", type=float, default=0.3, help="initial log-space step (default 0.3)")
    ap.add_argument("--seeds", type=int, default=3, help="seeds per scenario (default 3)")
    ap.add_argument("--scenarios", default=",".join(SCENARIOS), help="comma-separated subset of " + ",".join(SCENARIOS))
    ap.add_argument("--params", default=",".join(SEARCH), help="comma-separated gains to search")
    ap.add_argument("--init", type=Path, default=None,
                    help="JSON with initial gains, or 'default' for AGDIGains() (default: the fixed START)")
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                    help="override one field of the initial gains (repeatable), e.g. --set nu_min=0.3")
    ap.add_argument("--out", type=Path, default=None, help="output JSON (default baselines/tuned/<controller>.json)")
    ap.add_argument("--evaluate", type=Path, default=None, metavar="JSON",
                    help="only evaluate the gains in JSON (or 'default') and print the metrics")
    ap.add_argument("--report", type=Path, default=None, metavar="JSON",
                    help="validation report (held-out seeds, lag sweep, ablations) of the gains in JSON "
                         "(or 'default'); markdown to stdout")
    ap.add_argument("--bench", action="store_true", help="time compute() at N = 1, 64, 4096 and exit")
    ap.add_argument("--rng", type=int, default=0, help="search RNG seed")
    ap.add_argument("--w-att", type=float, default=0.2, help="objective weight per degree of attitude RMSE (0.2)")
    ap.add_argument("--w-chatter", type=float, default=0.03,
                    help="objective weight per rad/s of mean |delta omega| per step, whole run (0.03)")
    ap.add_argument("--w-chatter-ss", type=float, default=0.1,
                    help="objective weight per rad/s of mean |delta omega| per step after --steady-after s (0.1; the "
                         "steady state, where a limit cycle shows; the whole-run term is dominated by the start)")
    ap.add_argument("--steady-after", type=float, default=5.0, help="start of the steady-state window, s (5)")
    ap.add_argument("--crash-penalty", type=float, default=100.0, help="score of a crashed run (100)")
    args = ap.parse_args(argv)

    for s in args.scenarios.split(","):
        if s and s not in SCENARIOS:
            ap.error(f"unknown scenario {s!r}; allowed {list(SCENARIOS)}")
    scenarios = [SCENARIOS[s] for s in args.scenarios.split(",") if s]
    seeds = list(range(args.seeds))
    log = lambda s: print(s, flush=True)  # noqa: E731
    weights = Weights(attitude=args.w_att, chatter=args.w_chatter, chatter_steady=args.w_chatter_ss,
                      crash_penalty=args.crash_penalty, steady_after=args.steady_after)
    if args.bench:
        bench()
        return 0
    if args.report is not None:
        report(_gains_arg(args.report), seeds=max(args.seeds, 8))
        return 0
    if args.evaluate is not None:
        obj, records, labels, cand = evaluate([_gains_arg(args.evaluate)], scenarios, seeds, args.controller,
                                              args.projector, weights, metrics=None)
        print(json.dumps({"objective": float(obj[0]), "scenarios": summarize(records, labels, cand)}, indent=2))
        return 0
    if args.init is None:
        init = AGDIGains.from_dict(START)
    elif str(args.init) == "default":
        init = AGDIGains()
    else:
        init = AGDIGains.from_json(args.init)
    for item in args.set:
        key, sep, value = item.partition("=")
        if not sep:
            ap.error(f"--set needs NAME=VALUE, got {item!r}")
        try:
            init = init.replace(**{key: float(value)})
        except (TypeError, ValueError) as e:
            ap.error(f"--set {item}: {e}")
    names = [s for s in args.params.split(",") if s]
    for k in names:
        if k not in SEARCH:
            ap.error(f"unknown search parameter {k!r}; allowed {list(SEARCH)}")
    t = time.time()

    def objective(cands):
        return evaluate(cands, scenarios, seeds, args.controller, args.projector, weights)[0]

    best, _ = random_search(init, objective, lambda g, rng, step: perturb(g, rng, step, names), args.iters,
                            args.pop, args.step, np.random.default_rng(args.rng), log)
    obj, records, labels, cand = evaluate([best], scenarios, seeds, args.controller, args.projector, weights,
                                          metrics=None)
    out = args.out or (TUNED_DIR / f"{args.controller}.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    result = {
        "controller": args.controller,
        "projector": args.projector,
        "objective": float(obj[0]),
        "gains": best.as_dict(),
        "scenarios": summarize(records, labels, cand),
        "weights": weights.as_dict(),
        "command": "python -m baselines.tuning.agdi " + " ".join(argv if argv is not None else sys.argv[1:]),
        "seconds": round(time.time() - t, 1),
    }
    out.write_text(json.dumps(result, indent=2) + "\n")
    log(json.dumps(result["scenarios"], indent=2))
    log(f"wrote {out} (objective {obj[0]:.4f}, {time.time() - t:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
