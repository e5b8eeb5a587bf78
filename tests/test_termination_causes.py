"""scripts/termination_causes.py on a hand-made results file."""

import json


def _row(entrant, scenario, termination, duration):
    return {"entrant": entrant, "scenario": scenario,
            "metrics": {"termination": termination, "terminated": termination != "none", "duration": duration}}


def test_counts_reasons_per_entrant_pooling_a_sets_runs(tmp_path, load_script):
    tc = load_script("termination_causes")
    rows = [_row("agdi", "hard", "none", 20.0), _row("agdi", "hard", "crash", 8.0),
            _row("set.seed0", "hard", "flip", 4.0), _row("set.seed1", "hard", "flip", 6.0),
            _row("set.seed1", "hard", "out_of_bounds", 11.0), _row("set.seed0", "hover_gusts", "none", 10.0)]
    (tmp_path / "results.jsonl").write_text("\n".join(json.dumps(r) for r in rows) + "\n")
    res = tc.causes(tmp_path, "hard")
    assert sorted(res) == [("agdi", "hard"), ("set", "hard")]
    assert dict(res[("set", "hard")]["counts"]) == {"flip": 2, "out_of_bounds": 1}
    assert res[("set", "hard")]["median_s"] == 6.0 and res[("agdi", "hard")]["median_s"] == 8.0
    every = tc.causes(tmp_path)
    assert dict(every[("set", "hover_gusts")]["counts"]) == {"none": 1} and every[("set", "hover_gusts")]["median_s"] is None
