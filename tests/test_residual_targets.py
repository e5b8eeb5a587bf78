"""scripts/residual_targets.py: the item-4 target check on a hand-made bench aggregate."""

import json

import pytest


def _entry(rmse, chatter, terminated=0.0):
    return {"position_rmse": {"iqm": rmse}, "chatter": {"iqm": chatter}, "terminated": {"mean": terminated}}


def test_ratios_and_targets_against_agdi_of_the_same_folder(tmp_path, load_script):
    rt = load_script("residual_targets")
    agdi = {"helix_paper": (0.04, 0.05), "random_turbulence": (0.05, 0.5), "hover_gusts": (0.02, 0.01),
            "waypoints": (0.01, 0.1)}
    pol = {"helix_paper": (0.028, 0.10), "random_turbulence": (0.036, 0.6), "hover_gusts": (0.021, 0.3),
           "waypoints": (0.0106, 0.2)}  # 0.70 (met, at the bound), 0.72, 1.05 (met), 1.06; chatter 2.0x (met)
    doc = {"groups": {"agdi": ["agdi"], "res": ["res.seed0", "res.seed1"]},
           "scenarios": {s: {"agdi": _entry(*agdi[s]), "res": _entry(*pol[s], terminated=0.25 * (s == "waypoints"))}
                         for s in agdi}}
    (tmp_path / "aggregate.json").write_text(json.dumps(doc))
    (r,) = rt.rows(tmp_path)
    assert r["entrant"] == "res"
    assert r["helix_paper"] == pytest.approx(0.70) and r["random_turbulence"] == pytest.approx(0.72)
    assert r["hover_gusts"] == pytest.approx(1.05) and r["waypoints"] == pytest.approx(1.06)
    assert r["chatter_ratio"] == pytest.approx(2.0)
    assert sorted(r["met"]) == ["chatter", "helix_paper", "hover_gusts"]
    assert r["terminated"] == pytest.approx(0.25)
    assert r["mean_ratio"] == pytest.approx((0.70 + 0.72 + 1.05 + 1.06) / 4)
