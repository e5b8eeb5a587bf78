"""scripts/scratch_targets.py: the item-3 target check on a hand-made bench aggregate."""

import json
import math

import pytest


def _entry(rmse, terminated=0.0):
    return {"position_rmse": {"iqm": rmse}, "terminated": {"mean": terminated}}


def test_ratios_terminations_and_hard_survival_against_agdi_of_the_same_folder(tmp_path, load_script):
    st = load_script("scratch_targets")
    doc = {"groups": {"agdi": ["agdi"], "a": ["a.seed0", "a.seed1"], "b": ["b"]},
           "scenarios": {
               "hover_gusts": {"agdi": _entry(0.02), "a": _entry(0.03), "b": _entry(0.031)},    # 1.5 (met), 1.55
               "waypoints": {"agdi": _entry(0.01), "a": _entry(0.02, 0.125), "b": _entry(0.012)},  # 2.0, 1.2 (met)
               "hard": {"agdi": _entry(0.2, 0.0), "a": _entry(0.3, 0.25), "b": _entry(0.3, 0.26)}}}  # 75 % (met), 74 %
    (tmp_path / "aggregate.json").write_text(json.dumps(doc))
    a, b = st.rows(tmp_path)
    assert (a["entrant"], b["entrant"]) == ("a", "b")
    assert a["hover_gusts"] == pytest.approx(1.5) and a["waypoints"] == pytest.approx(2.0)
    assert a["waypoints_terminated"] == pytest.approx(0.125) and a["hard_survived"] == pytest.approx(0.75)
    assert sorted(a["met"]) == ["hard_survived", "hover_gusts", "hover_gusts_no_term"]
    assert sorted(b["met"]) == ["hover_gusts_no_term", "waypoints", "waypoints_no_term"]
    assert a["mean_ratio"] == pytest.approx(1.75) and b["mean_ratio"] == pytest.approx((1.55 + 1.2) / 2)
    # shortfall: log misses of the graded targets; a: waypoints 2.0 / 1.5 only; b: hover 1.55 / 1.5 and 0.75 / 0.74
    assert a["shortfall"] == pytest.approx(math.log(2.0 / 1.5))
    assert b["shortfall"] == pytest.approx(math.log(1.55 / 1.5) + math.log(0.75 / 0.74))


def test_shortfall_is_zero_when_every_graded_target_is_met_and_infinite_when_hard_is_never_survived(load_script):
    st = load_script("scratch_targets")
    assert st.shortfall({"hover_gusts": 1.2, "waypoints": 1.5, "hard_survived": 0.9}) == 0.0
    assert st.shortfall({"hover_gusts": 1.2, "waypoints": 1.5, "hard_survived": 0.0}) == math.inf
