"""The tuners' objective: a score per run from the runner's records, a weighted mean per gain set.

A run scores ``sum_k weights[k] * record[TERMS[k]]`` (capped at ``crash_penalty``), or
``crash_penalty`` when it ended early (the env terminated it: crash, flip, out of bounds,
non-finite state) or a term is not finite. Adding a term is one entry in ``TERMS`` and one
weight. The steady-state chatter (``chatter_steady``: chatter after
``Weights.steady_after`` = 5 s, without the start transient from rest, which dominates the
whole-run term) is one: a limit cycle shows there.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

__all__ = ["TERMS", "OBJECTIVE_KEYS", "Weights", "run_score", "gain_set_objectives"]

#: Objective term -> the record key it weighs (:func:`baselines.rollout.episode_record`).
TERMS = {
    "position": "position_rmse",  # m, after the scenario's skip
    "attitude": "attitude_cmd_rmse_deg",  # deg: the inner loop against its own command
    "chatter": "chatter",  # rad/s per step, whole run
    "chatter_steady": "chatter_steady",  # rad/s per step after steady_after
}

#: The record keys the objective reads (what the runner is asked to compute while searching).
OBJECTIVE_KEYS = ("position_rmse", "terminated", *TERMS.values())


@dataclass(frozen=True)
class Weights:
    """Weights of the objective's terms (per unit of the record's value), the crash penalty,
    and the start of the steady-state window of ``chatter_steady`` (s)."""

    position: float = 1.0
    attitude: float = 0.2
    chatter: float = 0.03
    chatter_steady: float = 0.1
    crash_penalty: float = 100.0
    steady_after: float = 5.0

    def as_dict(self) -> dict:
        return asdict(self)


def run_score(record: dict, w: Weights) -> float:
    """Score of one run (lower is better). A non-finite position RMSE counts as a crash; a
    term a run does not define (e.g. ``chatter_steady`` of a run shorter than
    ``steady_after``) adds nothing."""
    if record["terminated"] or not math.isfinite(record["position_rmse"]):
        return w.crash_penalty
    total = 0.0
    for term, key in TERMS.items():
        weight = getattr(w, term)
        v = record.get(key, math.nan)
        if weight and math.isfinite(v):
            total += weight * v
    return min(w.crash_penalty, total)


def gain_set_objectives(records, candidate, run_weight, w: Weights, n_candidates: int) -> np.ndarray:
    """Weighted mean run score per candidate: ``records[i]`` belongs to candidate
    ``candidate[i]`` and weighs ``run_weight[i]``."""
    score = np.array([run_score(r, w) for r in records])
    cand = np.asarray(candidate)
    wt = np.asarray(run_weight, dtype=np.float64)
    out = np.zeros(n_candidates)
    for c in range(n_candidates):
        sel = cand == c
        out[c] = float((wt[sel] * score[sel]).sum() / wt[sel].sum())
    return out
