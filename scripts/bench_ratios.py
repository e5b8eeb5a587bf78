"""What the target scripts (``residual_targets.py``, ``scratch_targets.py``) read from a
``quad-gym bench`` folder: each learned entrant's aggregates beside AGDI's, flown on the same episodes."""

from __future__ import annotations

import json
from pathlib import Path


def learned_entrants(folder):
    """``(entrant, scenarios)`` for every entrant of ``folder/aggregate.json`` but ``agdi``
    (``scenarios``: the file's per-scenario aggregates, AGDI's included)."""
    agg = json.loads((Path(folder) / "aggregate.json").read_text())
    return [(ent, agg["scenarios"]) for ent in agg["groups"] if ent != "agdi"]


def ratio_to_agdi(scenarios, scenario, entrant, metric="position_rmse") -> float:
    """The entrant's IQM of ``metric`` on ``scenario`` over AGDI's."""
    sc = scenarios[scenario]
    return sc[entrant][metric]["iqm"] / sc["agdi"][metric]["iqm"]
