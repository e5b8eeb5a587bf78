"""Which validation evaluation's model a run keeps as its best (``TrainConfig.select_by``).

This is the choice made *during* training, on the one validation task (``eval_task``). To choose
after training among every evaluation's policy on several bench scenarios at once, see
:mod:`train.scenario_select` (``quad-gym select``).

One rule, shared by the training-time validation callback (:mod:`train.train`, which saves
``best_policy.*``) and the sweep summary (:mod:`train.sweep`), so both name the same evaluation.
:func:`selection_score` maps one ``evaluations.csv`` row to a key; lower is better, and a new
evaluation replaces the best only when its key is strictly lower (ties keep the earlier model).

* ``"return"``: the highest mean return.
* ``"rmse"``: the fewest crashes, then the lowest position RMSE. A residual's return falls with
  its action penalties even while it tracks better, so return would keep the earliest model.
* ``"rmse_chatter"``: the fewest crashes, then the evaluations whose mean rotor chatter
  (rad/s, :func:`quad_gym.metrics.chatter`, the bench's metric) is at most ``select_chatter_max``,
  among them the lowest position RMSE; an evaluation over the bound ranks behind every one within
  it, by how far it is over. An RMSE-only choice keeps a run's lowest-error checkpoint even where
  it chatters several times more than the controller it corrects; with this rule it keeps the
  lowest-error checkpoint that stays quiet enough. (A residual run's first evaluation, at step 0,
  is the reference controller itself, so a bound above its chatter always leaves a candidate.)
"""

from __future__ import annotations

import math

SELECT_BY = ("return", "rmse", "rmse_chatter")

__all__ = ["SELECT_BY", "best_row", "selection_score"]


def _finite_or_inf(x) -> float:
    x = float(x)
    return x if math.isfinite(x) else math.inf


def selection_score(row: dict, select_by: str, chatter_max: float | None = None) -> tuple:
    """Key of one validation row (``mean_return``, ``crash_rate``, ``position_rmse`` and, for
    ``"rmse_chatter"``, ``chatter``); lower is better. A missing or non-finite chatter counts
    as over the bound (a row written before this column existed is never preferred for it)."""
    if select_by == "rmse":
        return (row["crash_rate"], 0.0, _finite_or_inf(row["position_rmse"]))
    if select_by == "rmse_chatter":
        if chatter_max is None:
            raise ValueError("selection_score: select_by='rmse_chatter' needs chatter_max (rad/s > 0)")
        over = max(0.0, _finite_or_inf(row.get("chatter", math.nan)) - chatter_max)
        return (row["crash_rate"], over, _finite_or_inf(row["position_rmse"]))
    if select_by == "return":
        return (-row["mean_return"], 0.0, 0.0)
    raise ValueError(f"selection_score: select_by must be one of {list(SELECT_BY)}, got {select_by!r}")


def best_row(rows, select_by: str, chatter_max: float | None = None):
    """The row a run keeps (the first of equally scored ones, as the callback keeps it); None if no rows."""
    best, best_key = None, None
    for r in rows:
        k = selection_score(r, select_by, chatter_max)
        if best_key is None or k < best_key:
            best, best_key = r, k
    return best
