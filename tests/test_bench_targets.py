"""The bench report's research-grade checks: termination causes per entrant (a set's runs pooled)
and ``quad-gym bench --targets FILE`` (bounds on ratios to AGDI and on rates; exit 1 when unmet)."""

import json
import math
from types import SimpleNamespace

import pytest

import quad_gym.bench as B
from quad_gym.bench import report as R
from quad_gym.bench import targets as T
from quad_gym.bench.aggregate import groups
from quad_gym.bench.jobs import Entrant

SCENARIOS = ("helix_paper", "random_turbulence", "hover_gusts", "waypoints", "hard")


def _plan(entrants, sets=None, scenarios=("hard",), episodes=2):
    ents = [Entrant(name=n, kind=k) for n, k in entrants]
    return SimpleNamespace(scenarios=list(scenarios), entrants=ents, sets=sets or {}, skipped=[], episodes=episodes)


def _row(entrant, scenario, termination, duration, seed):
    return {"entrant": entrant, "scenario": scenario, "seed": seed, "timing": {},
            "metrics": {"termination": termination, "terminated": termination != "none", "duration": duration,
                        "success": termination == "none", "position_rmse": 0.1}}


# ---------------------------------------------------------------------------------------
# Termination causes
# ---------------------------------------------------------------------------------------
def test_termination_causes_pool_a_sets_runs_and_take_the_median_time_of_the_terminated():
    plan = _plan([("agdi", "controller"), ("set.seed0", "policy"), ("set.seed1", "policy")],
                 sets={"set": ["set.seed0", "set.seed1"]}, scenarios=("hard", "hover_gusts"))
    rows = [_row("agdi", "hard", "none", 20.0, 0), _row("agdi", "hard", "crash", 8.0, 1),
            _row("set.seed0", "hard", "flip", 4.0, 0), _row("set.seed0", "hard", "none", 20.0, 1),
            _row("set.seed1", "hard", "flip", 6.0, 0), _row("set.seed1", "hard", "out_of_bounds", 11.0, 1)]
    rows += [_row(e, "hover_gusts", "none", 10.0, s) for e in ("agdi", "set.seed0", "set.seed1") for s in (0, 1)]
    causes = {(c["scenario"], c["entrant"]): c for c in R.termination_causes(R.aggregate(rows, plan), groups(plan))}
    assert sorted(causes) == [("hard", "agdi"), ("hard", "set"), ("hover_gusts", "agdi"), ("hover_gusts", "set")]
    assert causes[("hard", "set")]["counts"] == {"flip": 2, "out_of_bounds": 1}
    assert causes[("hard", "set")]["episodes"] == 4 and causes[("hard", "set")]["median_s"] == 6.0
    assert causes[("hard", "agdi")]["counts"] == {"crash": 1} and causes[("hard", "agdi")]["median_s"] == 8.0
    assert causes[("hover_gusts", "set")]["counts"] == {} and causes[("hover_gusts", "set")]["median_s"] is None


def test_the_report_has_a_termination_section_with_one_column_per_reason_seen(tmp_path):
    plan = _plan([("agdi", "controller"), ("pid", "controller")])
    rows = [_row("agdi", "hard", "none", 20.0, 0), _row("agdi", "hard", "flip", 3.0, 1),
            _row("pid", "hard", "crash", 5.0, 0), _row("pid", "hard", "crash", 7.0, 1)]
    lines = R._termination_section(R.aggregate(rows, plan), plan)
    table = [ln for ln in "\n".join(lines).splitlines() if ln.startswith("|")]
    assert table[0] == "| scenario | entrant | episodes | crash | flip | median s to termination |"
    assert table[2:] == ["| hard | agdi | 2 | 0 | 1 | 3.00 |", "| hard | pid | 2 | 2 | 0 | 6.00 |"]
    calm = [_row(e, "hard", "none", 20.0, s) for e in ("agdi", "pid") for s in (0, 1)]
    assert "No episode ended early." in R._termination_section(R.aggregate(calm, plan), plan)


# ---------------------------------------------------------------------------------------
# Targets: the file
# ---------------------------------------------------------------------------------------
RESIDUAL = """
[helix_paper]
position_rmse = 0.70
chatter = 2.0
[random_turbulence]
position_rmse = 0.70
[hover_gusts]
position_rmse = 1.05
[waypoints]
position_rmse = 1.05
"""


def _write(tmp_path, text, name="targets.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_a_toml_and_the_same_json_give_the_same_targets(tmp_path):
    toml = T.load_targets(_write(tmp_path, 'entrants = ["res"]\n' + RESIDUAL), SCENARIOS)
    doc = {"entrants": ["res"], "helix_paper": {"position_rmse": 0.7, "chatter": 2}, "random_turbulence":
           {"position_rmse": 0.7}, "hover_gusts": {"position_rmse": 1.05}, "waypoints": {"position_rmse": 1.05}}
    js = T.load_targets(_write(tmp_path, json.dumps(doc), "targets.json"), SCENARIOS)
    assert toml.targets == js.targets and toml.entrants == js.entrants == ("res",)
    assert toml.reference == "agdi" and len(toml.targets) == 5
    assert toml.scenarios == ["helix_paper", "random_turbulence", "hover_gusts", "waypoints"]


@pytest.mark.parametrize("text, name, message", [
    ("[nope]\nposition_rmse = 1.0\n", "t.toml", "unknown scenario 'nope'"),
    ("[hard]\nrmse = 1.0\n", "t.toml", "unknown key 'hard.rmse'"),
    ("[hard]\nposition_rmse = 0\n", "t.toml", "hard.position_rmse is a ratio"),
    ("[hard]\nposition_rmse = inf\n", "t.toml", "hard.position_rmse must be a finite number"),
    ("[hard]\nmax_terminated = 1.5\n", "t.toml", "hard.max_terminated is a fraction"),
    ("[hard]\nmin_success = true\n", "t.toml", "hard.min_success must be a finite number"),
    ("reference = 3\n[hard]\nchatter = 1.0\n", "t.toml", "'reference' must be"),
    ("entrants = []\n[hard]\nchatter = 1.0\n", "t.toml", "'entrants' must be"),
    ("entrants = ['x']\n", "t.toml", "no targets"),
    ("[hard\n", "t.toml", "is not valid TOML"),
    ("{", "t.json", "is not valid JSON"),
    ("[1, 2]", "t.json", "must hold a table"),
    ("a: 1", "t.yaml", "must end in .toml or .json"),
])
def test_a_bad_targets_file_is_one_line_naming_the_file_and_the_key(tmp_path, text, name, message):
    path = _write(tmp_path, text, name)
    with pytest.raises(T.TargetsError) as e:
        T.load_targets(path, SCENARIOS)
    assert message in str(e.value) and str(path) in str(e.value) and "\n" not in str(e.value)
    with pytest.raises(T.TargetsError, match="is not a file"):
        T.load_targets(tmp_path / "missing.toml", SCENARIOS)


def test_the_file_is_checked_against_the_run_before_it_flies(tmp_path):
    plan = _plan([("agdi", "controller"), ("pid", "controller"), ("res", "policy")], scenarios=("hard",))
    grp = groups(plan)
    ok = T.load_targets(_write(tmp_path, "[hard]\nchatter = 2.0\n"), SCENARIOS)
    T.check_against_plan(ok, plan, grp)  # the learned 'res' is checked
    assert T.checked_entrants(ok, grp, T.learned_groups(plan, grp)) == ["res"]
    for text, message in (("[waypoints]\nchatter = 2.0\n", "not in this run's --scenarios"),
                          ("reference = 'se3'\n[hard]\nchatter = 2.0\n", "reference 'se3' is not an entrant"),
                          ("entrants = ['ppo']\n[hard]\nchatter = 2.0\n", "entrant 'ppo' is not an entrant"),
                          ("entrants = ['agdi']\n[hard]\nchatter = 2.0\n", "is the reference itself")):
        with pytest.raises(T.TargetsError, match=message):
            T.check_against_plan(T.load_targets(_write(tmp_path, text), SCENARIOS), plan, grp)
    controllers_only = _plan([("agdi", "controller"), ("pid", "controller")])
    with pytest.raises(T.TargetsError, match="no learned entrant"):
        T.check_against_plan(ok, controllers_only, groups(controllers_only))


# ---------------------------------------------------------------------------------------
# Targets: the check (the residual's and the from-scratch tracker's targets)
# ---------------------------------------------------------------------------------------
def _agg(values):
    """``{scenario: {entrant: (rmse IQM, chatter IQM, terminated mean, success mean)}}`` as aggregate_rows gives it."""
    return {s: {e: {"position_rmse": {"iqm": v[0]}, "chatter": {"iqm": v[1]}, "terminated": {"mean": v[2]},
                    "success": {"mean": v[3]}} for e, v in per.items()} for s, per in values.items()}


def test_ratio_bounds_against_agdi_are_inclusive_and_each_entrant_is_judged_alone(tmp_path):
    agg = _agg({"helix_paper": {"agdi": (0.04, 0.05, 0, 1), "res": (0.028, 0.10, 0, 1), "pid": (0.06, 0.05, 0, 1)},
                "random_turbulence": {"agdi": (0.05, 0.5, 0, 1), "res": (0.036, 0.6, 0, 1), "pid": (0.07, 1, 0, 1)},
                "hover_gusts": {"agdi": (0.02, 0.01, 0, 1), "res": (0.021, 0.3, 0, 1), "pid": (0.03, 1, 0, 1)},
                "waypoints": {"agdi": (0.01, 0.1, 0, 1), "res": (0.0106, 0.2, 0.25, 1), "pid": (0.01, 1, 0, 1)}})
    tg = T.load_targets(_write(tmp_path, 'entrants = ["res", "pid"]\n' + RESIDUAL), SCENARIOS)
    res = T.evaluate(tg, agg, {"agdi": ["agdi"], "res": ["res.seed0"], "pid": ["pid"]}, learned=["res"])
    mine = {(r["scenario"], r["key"]): r for r in res if r["entrant"] == "res"}
    assert mine[("helix_paper", "position_rmse")]["value"] == pytest.approx(0.70)  # at the bound: met
    assert mine[("helix_paper", "chatter")]["value"] == pytest.approx(2.0)
    assert mine[("random_turbulence", "position_rmse")]["value"] == pytest.approx(0.72)
    assert mine[("waypoints", "position_rmse")]["value"] == pytest.approx(1.06)
    assert sorted(k for k, r in mine.items() if r["met"]) == [("helix_paper", "chatter"),
                                                             ("helix_paper", "position_rmse"),
                                                             ("hover_gusts", "position_rmse")]
    assert [r["met"] for r in res if r["entrant"] == "pid"] == [False, True, False, False, True]
    table = T.format_targets(tg, res)
    assert "res: 3 of 5 targets met" in table and "pid: 2 of 5 targets met" in table


def test_rate_bounds_are_absolute_and_a_missing_value_is_unmet(tmp_path):
    text = ("[hover_gusts]\nposition_rmse = 1.5\nmax_terminated = 0.0\n[waypoints]\nposition_rmse = 1.5\n"
            "max_terminated = 0.0\n[hard]\nmin_success = 0.75\n")
    tg = T.load_targets(_write(tmp_path, text), SCENARIOS)
    agg = _agg({"hover_gusts": {"agdi": (0.02, 0, 0, 1), "a": (0.03, 0, 0, 1)},        # 1.5: met; 0 terminated
                "waypoints": {"agdi": (0.01, 0, 0, 1), "a": (0.02, 0, 0.125, 0.875)},  # 2.0; 12.5 % terminated
                "hard": {"agdi": (0.2, 0, 0, 1), "a": (0.3, 0, 0.25, 0.75)}})          # 75 % succeeded: met
    grp = {"agdi": ["agdi"], "a": ["a.seed0", "a.seed1"]}
    assert [r["met"] for r in T.evaluate(tg, agg, grp, ["a"])] == [True, True, False, False, True]
    del agg["hard"]["a"]
    agg["hover_gusts"]["agdi"]["position_rmse"]["iqm"] = 0.0  # a ratio to 0 is undefined
    last = T.evaluate(tg, agg, grp, ["a"])
    assert math.isnan(last[0]["value"]) and not last[0]["met"] and not last[-1]["met"]
    assert "—" in T.format_targets(tg, last)


@pytest.mark.slow  # flies a small bench
def test_cli_targets_exit_1_when_unmet_0_when_met_and_2_on_a_bad_file(tmp_path, capsys):
    args = ["--out", str(tmp_path / "out"), "--controllers", "agdi,pid", "--no-shipped", "--scenarios", "hover_gusts",
            "--episodes", "2", "--episode-length", "0.5", "--no-plots", "--no-progress", "--workers", "1"]
    met = _write(tmp_path, 'entrants = ["pid"]\n[hover_gusts]\nposition_rmse = 100.0\nmax_terminated = 0.0\n')
    unmet = _write(tmp_path, 'entrants = ["pid"]\n[hover_gusts]\nposition_rmse = 0.01\n', "unmet.json")
    unmet.write_text(json.dumps({"entrants": ["pid"], "hover_gusts": {"position_rmse": 0.01}}))
    assert B.main(args + ["--targets", str(met)]) == 0
    assert "pid: 2 of 2 targets met" in (tmp_path / "out" / "targets.txt").read_text()
    assert B.main(args + ["--targets", str(unmet)]) == 1  # the same episodes, resumed: no new flight
    assert "pid: 0 of 1 targets met" in capsys.readouterr().out
    with pytest.raises(SystemExit) as e:
        B.main(args + ["--targets", str(_write(tmp_path, "[waypoints]\nchatter = 1\n"))])  # not in --scenarios
    assert e.value.code == 2
    assert "unknown scenario 'waypoints'" in capsys.readouterr().err


@pytest.mark.parametrize("name, entrant, count", [("ppo_residual_agdi", "ppo_residual_agdi", 16),
                                                  ("ppo_tracker", "ppo_tracker", 5)])
def test_the_example_targets_files_load_and_name_a_shipped_entrant(name, entrant, count):
    from pathlib import Path

    from quad_gym.bench.plan import SHIPPED_DIR
    from quad_gym.bench.scenarios import SCENARIOS as BENCH_SCENARIOS

    tg = T.load_targets(Path(__file__).resolve().parents[1] / "examples" / "targets" / f"{name}.toml",
                        tuple(BENCH_SCENARIOS))
    assert tg.entrants == (entrant,) and tg.reference == "agdi" and len(tg.targets) == count
    assert (SHIPPED_DIR / entrant).is_dir()
