"""scripts/termination_causes.py on a hand-made bench folder (rows written as the bench writes them)."""

import json

from quad_gym.bench.results import row_checksum


def _row(entrant, scenario, termination, duration, seed):
    row = {"entrant": entrant, "entrant_id": entrant, "scenario": scenario, "scenario_id": scenario, "code_id": "c",
           "seed": seed, "episode": seed,
           "metrics": {"termination": termination, "terminated": termination != "none", "duration": duration}}
    row["checksum"] = row_checksum(row)
    return row


def test_counts_reasons_per_entrant_pooling_a_sets_runs(tmp_path, load_script):
    tc = load_script("termination_causes")
    rows = [_row("agdi", "hard", "none", 20.0, 0), _row("agdi", "hard", "crash", 8.0, 1),
            _row("set.seed0", "hard", "flip", 4.0, 0), _row("set.seed1", "hard", "flip", 6.0, 0),
            _row("set.seed1", "hard", "out_of_bounds", 11.0, 1), _row("set.seed0", "hover_gusts", "none", 10.0, 0)]
    torn = dict(rows[2], metrics={"termination": "none", "terminated": False, "duration": 4.0})  # checksum no longer matches
    (tmp_path / "results.jsonl").write_text("\n".join(json.dumps(r) for r in rows + [torn]) + "\n")
    (tmp_path / "aggregate.json").write_text(json.dumps({"groups": {"agdi": ["agdi"], "set": ["set.seed0", "set.seed1"]}}))
    res = tc.causes(tmp_path, "hard")
    assert sorted(res) == [("agdi", "hard"), ("set", "hard")]
    assert dict(res[("set", "hard")]["counts"]) == {"flip": 2, "out_of_bounds": 1}  # the torn line is not counted
    assert res[("set", "hard")]["median_s"] == 6.0 and res[("agdi", "hard")]["median_s"] == 8.0
    every = tc.causes(tmp_path)
    assert dict(every[("set", "hover_gusts")]["counts"]) == {"none": 1} and every[("set", "hover_gusts")]["median_s"] is None
