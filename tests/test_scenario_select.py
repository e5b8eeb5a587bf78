"""``keep_evaluated_policies`` and :mod:`bench.select`: every validation evaluation's
policy kept, flown afterwards through the bench on other scenarios, one chosen per run."""

import csv
import json
import math
import shutil

import pytest

pytest.importorskip("stable_baselines3")

from quad_gym.bench.run import BrokenEntrantError, run_bench  # noqa: E402
from quad_gym.train.config import TrainConfig  # noqa: E402
from quad_gym.bench.select import _ratios, evaluated_policies, main, misses, parse_bounds, score, select  # noqa: E402
from quad_gym.train.inference.sets import SET_FILE  # noqa: E402
from quad_gym.train.train import train_set  # noqa: E402
from quad_gym.train.ship import package  # noqa: E402

pytestmark = pytest.mark.slow  # trains, runs Ray or spawns Pythons: the slow tier

# a residual on AGDI: its first evaluation (step 0) is AGDI itself
TINY = dict(task="hover", wind="none", randomize="none", initial_noise=0.2, episode_length=0.5,
            total_timesteps=256, num_envs=4, n_steps=32, batch_size=64, n_epochs=1, eval_freq=64, eval_episodes=2,
            checkpoint_freq=0, progress_bar=False, tensorboard=False, net_arch=[8], residual=True,
            action_mode="accel", log_std_init=0.0, keep_evaluated_policies=True)
TARGETS = {"hover_gusts": 1.05, "waypoints": 1.05}
CHATTER = {"hover_gusts": 2.0}
QUIET = dict(episodes=2, length_cap=1.0, progress=False, log=lambda *a: None)


@pytest.fixture(scope="module")
def kept_set(tmp_path_factory):
    d = tmp_path_factory.mktemp("kept")
    return train_set(TrainConfig(**TINY, output_dir=str(d), run_name="kept"), 2)


@pytest.fixture(scope="module")
def selected(kept_set, tmp_path_factory):
    out = tmp_path_factory.mktemp("selection_bench")
    return out, select([kept_set], TARGETS, CHATTER, seed=1_500_000_000, out=out, **QUIET)


def _runs(set_dir):
    return [set_dir / r for r in json.loads((set_dir / SET_FILE).read_text())["runs"]]


def test_every_evaluation_keeps_its_policy_and_the_best_one_is_among_them(kept_set):
    for run in _runs(kept_set):
        with open(run / "evaluations.csv") as f:
            rows = list(csv.DictReader(f))
        kept = evaluated_policies(run)
        assert [s for s, _ in kept] == [int(r["timesteps"]) for r in rows] and kept[0][0] == 0 and len(kept) >= 4
        best = (run / "best_policy.safetensors").read_bytes()
        assert sum(f.read_bytes() == best for _, f in kept) >= 1  # best_policy.* is one of the kept ones
        assert kept[-1][1].read_bytes() != kept[0][1].read_bytes()  # it learned: the kept policies differ


def test_selection_keeps_the_lowest_score_by_the_bench_aggregates(selected):
    out, chosen = selected
    agg = json.loads((out / "aggregate.json").read_text())["scenarios"]
    assert set(agg) == set(TARGETS) | set(CHATTER)
    assert (out / "selection.png").stat().st_size > 1000  # the plot of every candidate's ratios
    for name, doc in chosen.items():
        scores = {}
        for c in doc["candidates"]:
            ent = f"{name}@{c['timesteps']}"
            ratios = {s: agg[s][ent]["position_rmse"]["iqm"] / agg[s]["agdi"]["position_rmse"]["iqm"] for s in TARGETS}
            ratios.update({f"chatter:{s}": agg[s][ent]["chatter"]["iqm"] / agg[s]["agdi"]["chatter"]["iqm"]
                           for s in CHATTER})
            by_hand = max([ratios[s] / b for s, b in TARGETS.items()] + [ratios["chatter:hover_gusts"] / 2.0])
            assert c["hover_gusts"] == pytest.approx(ratios["hover_gusts"])
            terminated = sum(agg[s][ent]["terminated"]["mean"] for s in TARGETS)
            scores[c["timesteps"]] = by_hand if terminated == 0 else math.inf
            assert (c["score"] is None) == (terminated > 0)
            if c["score"] is not None:
                assert c["score"] == pytest.approx(by_hand)
        # step 0 of a residual is AGDI itself (a zero correction): every ratio is 1 to rounding
        step0 = next(c for c in doc["candidates"] if c["timesteps"] == 0)
        for key in ("hover_gusts", "waypoints", "chatter:hover_gusts"):
            assert step0[key] == pytest.approx(1.0, rel=1e-12)
        best = min(scores.values())
        assert doc["selected_timesteps"] == min(s for s, v in scores.items() if v == best)


def test_selected_policy_is_the_chosen_step_and_flies_as_it_did_in_the_selection(kept_set, selected, tmp_path):
    out, chosen = selected
    for run in _runs(kept_set):
        doc = json.loads((run / "selection.json").read_text())
        step = doc["selected_timesteps"]
        src = dict(evaluated_policies(run))[step]
        assert (run / "selected_policy.safetensors").read_bytes() == src.read_bytes()
        assert (run / "selected_obs_norm.json").read_text() == src.with_name(
            src.name.replace("policy.safetensors", "obs_norm.json")).read_text()
    res = run_bench(tmp_path / "b", scenarios=["waypoints"], controllers=[], policies=[(kept_set, "kept")],
                    shipped=False, base=1_500_000_000, checkpoint="selected", report=False, plots=False, **QUIET)
    sel = {(r["entrant"].split(".")[1], r["seed"]): r["metrics"]["position_rmse"] for r in res["rows"]}
    with open(out / "results.jsonl") as f:
        rows = [json.loads(line) for line in f]
    for run in _runs(kept_set):
        ent = f"{run.name}@{chosen[run.name]['selected_timesteps']}"
        then = {r["seed"]: r["metrics"]["position_rmse"] for r in rows if r["entrant"] == ent and r["scenario"] == "waypoints"}
        assert then and all(sel[(run.name, s)] == v for s, v in then.items())
    # shipped as the selected checkpoint; the packaged set flies the same
    shipped = package(kept_set, "kept_shipped", "tiny", "retrain", dest_root=tmp_path / "pol", checkpoint="selected")
    run0 = shipped / _runs(kept_set)[0].name
    assert json.loads((run0 / "run_info.json").read_text())["policy_checkpoint"] == "selected"
    assert (run0 / "policy.safetensors").read_bytes() == (_runs(kept_set)[0] / "selected_policy.safetensors").read_bytes()
    assert (run0 / "selection.json").exists() and "chosen by `quad-gym select`" in (shipped / "README.md").read_text()
    again = run_bench(tmp_path / "c", scenarios=["waypoints"], controllers=[], policies=[(shipped, "kept")],
                      shipped=False, base=1_500_000_000, checkpoint="selected", report=False, plots=False, **QUIET)
    assert {(r["entrant"].split(".")[1], r["seed"]): r["metrics"]["position_rmse"] for r in again["rows"]} == sel


def test_missing_selection_and_missing_kept_policies_are_named(tmp_path):
    plain = train_set(TrainConfig(**{**TINY, "keep_evaluated_policies": False}, output_dir=str(tmp_path),
                                  run_name="plain"), 1)
    with pytest.raises(ValueError, match=r"has no evaluated/step_\*_policy.safetensors: train it with "
                                         r"keep_evaluated_policies=true"):
        select([plain], TARGETS, **QUIET)
    with pytest.raises(BrokenEntrantError, match=r"--checkpoint selected: run folder .* has no "
                                                 r"selected_policy.safetensors \(run quad-gym select on it first\)"):
        run_bench(tmp_path / "b", scenarios=["waypoints"], controllers=[], policies=[(plain, "p")], shipped=False,
                  checkpoint="selected", report=False, plots=False, **QUIET)
    with pytest.raises(ValueError, match=r"checkpoint 'selected': .* has no selected_policy.safetensors"):
        package(plain, "p", "", "", dest_root=tmp_path / "pol", checkpoint="selected")


@pytest.mark.parametrize("text, match", [
    ("waypoints", r"--targets: expected SCENARIO=BOUND\[,...\] with each bound a number > 0, got 'waypoints'"),
    ("waypoints=0", r"got 'waypoints=0'"),
    ("waypoints=nan", r"got 'waypoints=nan'"),
    ("nowhere=1.0", r"--targets: unknown scenario 'nowhere'; allowed: .*waypoints"),
])
def test_bad_bounds_name_the_option(text, match):
    from quad_gym.bench.scenarios import SCENARIOS

    with pytest.raises(ValueError, match=match):
        parse_bounds(text, "--targets", SCENARIOS)


@pytest.mark.parametrize("kw, match", [
    ({"seed": 2_000_000_000}, r"seed: the bench seed base must be a validation seed in \[1000000000, "),
    ({"seed": 12}, r"seed: the bench seed base must be a validation seed"),
    ({"episodes": 0}, r"episodes: must be an integer >= 1, got 0"),
    ({"workers": 0}, r"workers: must be an integer >= 1, got 0"),
    ({"length_cap": -1.0}, r"length_cap: must be None or a number of seconds > 0, got -1.0"),
    ({"reference": "pid9"}, r"reference: unknown controller 'pid9'; allowed: .*agdi"),
    ({"since": -1}, r"since: must be an integer number of env steps >= 0, got -1"),
    ({"since": 10**9}, r"since: run .*seed0 has no kept policy at or after step 1000000000 \(its last is at step "),
])
def test_bad_selection_settings_are_refused_before_flying(kept_set, kw, match):
    with pytest.raises(ValueError, match=match):
        select([kept_set], TARGETS, **{**QUIET, **kw})


def test_since_chooses_only_among_the_later_policies(kept_set, selected, tmp_path):
    out, chosen = selected
    run0 = shutil.copytree(_runs(kept_set)[0], tmp_path / "seed0")  # a copy: the fixture's selection stays
    steps = [s for s, _ in evaluated_policies(run0)]
    since = steps[len(steps) // 2]
    later = select([run0], TARGETS, CHATTER, seed=1_500_000_000, out=tmp_path / "b", since=since, **QUIET)[run0.name]
    assert [c["timesteps"] for c in later["candidates"]] == [s for s in steps if s >= since]
    assert later["since"] == since and later["selected_timesteps"] >= since
    # the same episodes as the full selection: each later candidate's ratios are the same
    full = {c["timesteps"]: c for c in chosen[run0.name]["candidates"]}
    for c in later["candidates"]:
        assert c["hover_gusts"] == full[c["timesteps"]]["hover_gusts"]


def test_two_runs_of_one_name_are_refused(kept_set):
    run0 = _runs(kept_set)[0]
    with pytest.raises(ValueError, match=r"runs: two runs are named 'seed0'; select them in separate calls"):
        select([kept_set, run0], TARGETS, **QUIET)


def test_score_is_the_worst_ratio_over_its_bound():
    r = {"helix_paper": 0.63, "waypoints": 1.26, "chatter:helix_paper": 1.5}
    assert score(r, {"helix_paper": 0.70, "waypoints": 1.05}, {"helix_paper": 2.0}) == pytest.approx(1.2)
    assert score({"waypoints": 0.9}, {"waypoints": 1.05}, {}) == pytest.approx(0.9 / 1.05)
    # a survival target scores rate / survived: 0.75 / 0.5 = 1.5 is the worst part here, 0.75 / 0.9 is not
    assert score({"waypoints": 0.9, "survival:hard": 0.5}, {"waypoints": 1.05}, {}, {"hard": 0.75}) == 1.5
    assert score({"waypoints": 1.26, "survival:hard": 0.9}, {"waypoints": 1.05}, {}, {"hard": 0.75}) == \
        pytest.approx(1.2)
    assert score({"waypoints": 0.9, "survival:hard": 0.0}, {"waypoints": 1.05}, {}, {"hard": 0.75}) == math.inf


def test_misses_count_the_missed_targets_and_sum_their_log_misses():
    assert misses([0.9, 1.0, 0.2]) == (0, 0.0)  # a part of exactly 1 is met
    n, shortfall = misses([2.0, 0.5, 1.5])
    assert n == 2 and shortfall == pytest.approx(math.log(2.0) + math.log(1.5))
    assert misses([math.inf, 0.3]) == (1, math.inf)


def test_rank_misses_prefers_fewer_missed_targets_over_a_lower_worst_part(kept_set, tmp_path):
    """On the same bench episodes, ``rank="misses"`` keeps the candidate the rule's order puts first, computed
    here from each candidate's parts; ``rank="worst"`` the lowest worst part."""
    run0 = shutil.copytree(_runs(kept_set)[0], tmp_path / "seed0")
    kw = dict(seed=1_500_000_000, out=tmp_path / "b", survival={"hard": 0.75}, **QUIET)
    worst = select([run0], TARGETS, **kw)["seed0"]
    by_misses = select([run0], TARGETS, rank="misses", **kw)["seed0"]  # the same bench folder: no episode reflown
    assert worst["rank"] == "worst" and by_misses["rank"] == "misses"
    assert [c["score"] for c in worst["candidates"]] == [c["score"] for c in by_misses["candidates"]]
    rows = [c for c in by_misses["candidates"] if c["score"] is not None]
    for c in rows:
        parts = [c[s] / b for s, b in TARGETS.items()] + [0.75 / c["survival:hard"]]
        assert (c["missed"], c["shortfall"]) == pytest.approx(misses(parts))
    first = min(rows, key=lambda c: (c["missed"], c["shortfall"], c["score"], c["timesteps"]))
    assert by_misses["selected_timesteps"] == first["timesteps"]
    assert worst["selected_timesteps"] == min(rows, key=lambda c: (c["score"], c["timesteps"]))["timesteps"]
    with pytest.raises(ValueError, match=r"rank: must be one of \['worst', 'misses'\], got 'best'"):
        select([run0], TARGETS, rank="best", **QUIET)


def test_survival_target_scores_terminations_instead_of_disqualifying(kept_set, tmp_path):
    """A residual's first kept policy is AGDI itself; on ``hard`` under a 1 s cap every policy's episodes are
    flown, and each candidate's survival and score follow from the bench aggregate by hand."""
    run0 = shutil.copytree(_runs(kept_set)[0], tmp_path / "seed0")
    out = tmp_path / "b"
    doc = select([run0], {"waypoints": 1.05}, seed=1_500_000_000, out=out, survival={"hard": 0.75}, **QUIET)["seed0"]
    agg = json.loads((out / "aggregate.json").read_text())["scenarios"]
    assert set(agg) == {"waypoints", "hard"} and doc["survival"] == {"hard": 0.75}
    for c in doc["candidates"]:
        ent = f"seed0@{c['timesteps']}"
        survived = 1.0 - agg["hard"][ent]["terminated"]["mean"]
        assert c["survival:hard"] == pytest.approx(survived)
        assert c["terminated"] == agg["waypoints"][ent]["terminated"]["mean"]  # hard's do not count here
        if c["score"] is not None:
            ratio = agg["waypoints"][ent]["position_rmse"]["iqm"] / agg["waypoints"]["agdi"]["position_rmse"]["iqm"]
            assert c["score"] == pytest.approx(max(ratio / 1.05, 0.75 / survived if survived else math.inf))
    # the eligibility rule on a synthetic aggregate: half the hard episodes lost is scored, one waypoint one is not
    def ent(rmse, terminated):
        return {"position_rmse": {"iqm": rmse}, "chatter": {"iqm": 1.0}, "terminated": {"mean": terminated}}

    fake = {"waypoints": {"p": ent(0.02, 0.0), "q": ent(0.01, 0.0625), "agdi": ent(0.01, 0.0)},
            "hard": {"p": ent(0.5, 0.5), "q": ent(0.3, 0.0), "agdi": ent(0.2, 0.0)}}
    p_, q_ = (_ratios(fake, e, "agdi", {"waypoints": 1.05}, {}, {"hard": 0.75}) for e in ("p", "q"))
    assert p_ == {"waypoints": 2.0, "survival:hard": 0.5, "terminated": 0.0, "unflyable": []}
    assert score(p_, {"waypoints": 1.05}, {}, {"hard": 0.75}) == pytest.approx(2.0 / 1.05)
    assert q_["terminated"] == 0.0625  # select() gives q an infinite score: not eligible
    with pytest.raises(ValueError, match=r"survival: 'waypoints' is also a --targets or --chatter scenario"):
        select([run0], {"waypoints": 1.05}, survival={"waypoints": 0.75}, **QUIET)
    with pytest.raises(ValueError, match=r"survival: hard's rate must be a fraction in \(0, 1\], got 1.5"):
        select([run0], {"waypoints": 1.05}, survival={"hard": 1.5}, **QUIET)


def test_cli_reports_a_bad_option_in_one_line(capsys):
    assert main(["nowhere", "--targets", "waypoints=-1"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("quad-gym select: error: --targets:") and err.count("\n") == 1
    assert main(["nowhere", "--targets", "waypoints=1", "--survival", "hard=0"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("quad-gym select: error: --survival: expected SCENARIO=BOUND") and err.count("\n") == 1
