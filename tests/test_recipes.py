"""Recipes (train/recipe.py, train/recipes/*.toml), ``quad-gym train --recipe``, and the TrainConfig sections,
generated CLI and reference table (train/config.py, train/cli.py, train/config_reference.py)."""

import dataclasses
import hashlib
import json
import tomllib
from pathlib import Path

import pytest

from quad_gym import plugins
from quad_gym.train import recipe as R
from quad_gym.train.config import SECTIONS, TrainConfig, load_config

POLICIES = R.POLICIES_DIR
# fields that name folders (the recipe's output is elsewhere) or only change what is shown
_PLACE = ("output_dir", "run_name", "init_policy", "progress_bar")


def _entry_point_names() -> dict:
    """'baselines.agdi:AGDI' / 'quad_gym.baselines.agdi:AGDI' -> 'agdi': a legacy module path and the
    registered name of the same controller class are the same controller."""
    eps = plugins.entry_points(plugins.CONTROLLERS)
    return {ep.value.removeprefix("quad_gym."): name for name, ep in eps.items()}


def _comparable(config: dict) -> dict:
    d = TrainConfig.from_dict(config).to_dict()
    rc = d["reference_controller"]
    d["reference_controller"] = _entry_point_names().get(rc.removeprefix("quad_gym."), rc)
    return {k: v for k, v in d.items() if k not in _PLACE}


def _shipped_runs(name: str) -> list[Path]:
    folder = POLICIES / name
    if (folder / "set.json").exists():
        return [folder / r for r in json.loads((folder / "set.json").read_text())["runs"]]
    return [folder]  # ppo_tracking: a single run


def _lineage(run: Path) -> list[dict]:
    """The configs a shipped run was trained with, stage by stage: its stages.jsonl, then its config.json."""
    stages = run / "stages.jsonl"
    lines = stages.read_text().splitlines() if stages.exists() else []
    return [json.loads(line) for line in lines] + [{"config": json.loads((run / "config.json").read_text())}]


def test_there_is_one_recipe_per_shipped_entrant_and_its_readme_names_it():
    assert R.recipe_names() == sorted(p.name for p in POLICIES.iterdir() if p.is_dir())
    for name in R.recipe_names():
        assert f"Retrain: `quad-gym train --recipe {name}`" in (POLICIES / name / "README.md").read_text()


@pytest.mark.parametrize("name", R.recipe_names())
def test_recipe_reproduces_the_shipped_configs_stage_by_stage(name):
    recipe = R.load_recipe(name)
    runs = _shipped_runs(name)
    assert recipe.seeds == len(runs)
    planned = R.plan(recipe)
    for k, run in enumerate(runs):
        lineage = _lineage(run)
        assert len(lineage) == len(recipe.stages), run
        for stage, configs, shipped in zip(recipe.stages, planned, lineage):
            assert _comparable(configs[k].to_dict()) == _comparable(shipped["config"]), (run, stage.name)
        # which policy each stage handed on: a warm start's source entry records it (train.warm_start)
        for stage, shipped in zip(recipe.stages, lineage):
            if "warm_start_from" in shipped:
                assert shipped["run_info"]["policy_checkpoint"] == stage.policy, (run, stage.name)
        info = run / "run_info.json"
        if info.exists():
            assert json.loads(info.read_text())["policy_checkpoint"] == recipe.stages[-1].policy
    if (POLICIES / name / "set.json").exists():
        assert json.loads((POLICIES / name / "set.json").read_text())["seeds"] == [c.seed for c in planned[-1]]


def test_residual_selection_is_the_shipped_one():
    sel = R.load_recipe("ppo_residual_agdi").stages[-1].selection
    for run in _shipped_runs("ppo_residual_agdi"):
        doc = json.loads((run / "selection.json").read_text())
        assert (doc["targets"], doc["chatter"], doc["episodes"], doc["seed"], doc["reference"]) == (
            sel.targets, sel.chatter, sel.episodes, sel.seed, sel.reference)


# ---------------------------------------------------------------------------------------------------------------
# bad input: one line naming the problem, before anything is trained
# ---------------------------------------------------------------------------------------------------------------
def _doc(name="ppo_tracker") -> dict:
    return tomllib.loads((R.RECIPES_DIR / f"{name}.toml").read_text())


def _bad(doc, match):
    with pytest.raises(ValueError, match=match) as e:
        R.parse_recipe(doc, "t")
    assert "\n" not in str(e.value)
    return str(e.value)


def test_unknown_recipe_names_the_known_ones():
    with pytest.raises(ValueError, match="unknown recipe") as e:
        R.load_recipe("ppo_nope")
    assert all(n in str(e.value) for n in R.recipe_names())


def test_unknown_fields_are_named():
    d = _doc()
    d["steps"] = 5
    _bad(d, "unknown field 'steps'")
    d = _doc()
    d["stages"][1]["stepz"] = 5
    _bad(d, "stage to18m: field: unknown field 'stepz'")
    d = _doc()
    d["stages"][0]["config"]["learning_rat"] = 1e-3
    _bad(d, "stage rates_wp: config: unknown TrainConfig field 'learning_rat'")
    d = _doc()
    d["stages"][3]["selection"]["target"] = {}
    _bad(d, "stage hard36: selection: unknown field 'target'")


@pytest.mark.parametrize("edit, match", [
    (lambda d: d["stages"][0].update(steps=0), "stage rates_wp: steps: must be an integer >= 1"),
    (lambda d: d.update(seeds=0), "seeds: must be an integer >= 1"),
    (lambda d: d["stages"][0].update(policy="newest"), "policy: must be one of final, best, selected"),
    (lambda d: d["stages"][0]["config"].update(gamma=2.0), r"TrainConfig.gamma: must be in \(0, 1\]"),
    (lambda d: d["stages"][1]["config"].update(n_epochs=0), "stage to18m: config: TrainConfig.n_epochs: must be an"),
    (lambda d: d["stages"][0]["config"].update(seed=3), "'seed' is set by the stage's seed"),
    (lambda d: d["stages"][1].update(seed=3), "stage to18m: seed: a resumed stage keeps its runs' seeds"),
    (lambda d: d["stages"][2].update(steps=18_000_000), "continues the counter of to18m"),
    (lambda d: d["stages"][3]["selection"]["targets"].update(helixx=1.0), "unknown scenario 'helixx'"),
    (lambda d: d["stages"][3]["selection"]["survival"].update(hard=1.5), "bound must be a number > 0 and <= 1"),
    (lambda d: d["stages"][3]["selection"].update(seed=2_000_000_000), "selection.seed: must be a validation seed"),
    (lambda d: d["stages"][3].pop("selection"), "'selected' and a \\[stages.selection\\] table go together"),
    (lambda d: d["stages"][0]["config"].update(reference_controller="quad_gym.baselines.agdi:AGDI"),
     "reference_controller must be a registered controller name"),
    (lambda d: d["stages"][0].update(preset="hover-slow"), "unknown preset 'hover-slow'"),
])
def test_bad_values_are_named(edit, match):
    d = _doc()
    edit(d)
    _bad(d, match)


def test_warm_start_must_name_an_earlier_stage():
    d = _doc()
    d["stages"][4]["warm_start"] = "hard37"
    assert "'hard37' is a missing stage" in _bad(d, "stage both14: warm_start")
    d["stages"][4]["warm_start"] = "trk16"
    assert "'trk16' is a later stage" in _bad(d, "stage both14: warm_start")
    d["stages"][4]["warm_start"] = "both14"
    _bad(d, "'both14' is this stage itself")
    d = _doc()
    d["stages"][1]["resume"] = "to27m"
    _bad(d, "stage to18m: resume: 'to27m' is a later stage")
    d = _doc()
    d["stages"][0]["resume"] = "to18m"
    _bad(d, "stage rates_wp: resume: 'to18m' is a later stage")
    d = _doc()
    del d["stages"][1]["resume"]
    _bad(d, "a later stage must start from an earlier one")


def test_a_stage_that_would_reach_the_validation_seeds_is_refused_at_load():
    d = _doc()
    d["stages"][4]["seed"] = 990_000_000
    _bad(d, "stage both14: --seeds 5: the runs' training seeds would reach the validation seeds")


def test_cli_bad_recipe_input_exits_2_and_writes_nothing(tmp_path, capsys):
    from quad_gym.train.cli import main

    out = tmp_path / "out"
    for argv, match in ([["--recipe", "nope"], "--recipe 'nope': unknown recipe; known: ppo_hover_fast"],
                        [["--recipe", "ppo_tracker", "--seeds", "0"], "--seeds: the number of runs must be an integer"],
                        [["--recipe", "ppo_tracker", "--timesteps", "5"], "--timesteps would be ignored"],
                        [["--recipe", "ppo_tracker", "--resume", "x"], "--resume would be ignored"],
                        [["--dry-run"], "--dry-run goes with --recipe"]):
        assert main([*argv, "--out", str(out)] if "--recipe" in argv else argv) == 2
        err = capsys.readouterr().err
        assert match in err and err.count("\n") == 1, err
    assert not out.exists()


def test_dry_run_prints_stages_steps_and_the_estimate_from_measured_throughput(tmp_path, capsys):
    from quad_gym.train.cli import main

    assert main(["--recipe", "ppo_tracker", "--dry-run", "--seeds", "2", "--out", str(tmp_path / "o")]) == 0
    text = capsys.readouterr().out
    for name in ("rates_wp", "to18m", "to27m", "hard36", "both14", "trk16", "trk17w"):
        assert name in text
    assert "36,000,000" in text and "warm start hard36" in text and "200000000, 210000000" in text
    assert not (tmp_path / "o").exists()
    # the estimate: per stage, the env steps it trains / the shipped runs' median measured steps/s of that stage
    recipe = R.load_recipe("ppo_tracker")
    seconds, _ = R.estimate(recipe, 2)
    rates = [[json.loads(line)["run_info"]["steps_per_s"] for line in (run / "stages.jsonl").read_text().splitlines()]
             + [json.loads((run / "run_info.json").read_text())["steps_per_s"]] for run in _shipped_runs("ppo_tracker")]
    trained = [9e6, 9e6, 9e6, 9e6, 9e6, 4.5e6, 4.5e6]
    for k, s in enumerate(seconds):
        r = sorted(run[k] for run in rates)[2]  # the median of five
        assert s == pytest.approx(2 * trained[k] / r)


# ---------------------------------------------------------------------------------------------------------------
# TrainConfig sections, the generated CLI and the reference table
# ---------------------------------------------------------------------------------------------------------------
def test_every_field_has_a_section_help_and_unit():
    for f in dataclasses.fields(TrainConfig):
        assert f.metadata["section"] in SECTIONS and f.metadata["help"].strip() and "unit" in f.metadata, f.name
    assert {f.metadata["section"] for f in dataclasses.fields(TrainConfig)} == set(SECTIONS)


def test_sections_partition_the_flat_fields():
    c = TrainConfig(tracking_reward=0.5, task="hover")
    parts = [c.section(s) for s in SECTIONS]
    assert sum(len(p) for p in parts) == len(dataclasses.fields(TrainConfig))
    assert {k: v for p in parts for k, v in p.items()} == c.to_dict()
    assert c.section("reward")["tracking_reward"] == 0.5 and c.section("env")["task"] == "hover"
    with pytest.raises(ValueError, match="section 'rewards': unknown"):
        c.section("rewards")


def test_every_shipped_config_still_loads_flat():
    files = sorted(POLICIES.glob("**/config.json"))
    assert len(files) == 16
    for f in files:
        c = load_config(f)
        assert set(json.loads(f.read_text())) <= set(c.to_dict())


def test_help_lists_every_field_with_its_default_and_unit():
    from quad_gym.train.cli import build_parser, field_help, flags_of

    text = " ".join(build_parser().format_help().split())
    for f in dataclasses.fields(TrainConfig):
        assert flags_of(f)[0] in text and " ".join(field_help(f).split()) in text, f.name
    assert "[m/s^2] (default 2.0)" in text and "(default off)" in text and "(default 2000000)" in text


def test_generated_flags_parse_into_the_config():
    from quad_gym.train.cli import build_parser, config_from_args

    args = build_parser().parse_args(["--timesteps", "2e4", "--no-norm-obs", "--residual", "--net-arch", "[32,16]",
                                      "--learning-rate", "none", "--wind", "paper", "--task-options",
                                      '{"random": {"max_speed": 2.0}}', "--tracking-sigma", "0.03", "--name", "r1",
                                      "--output-dir", "o", "--eval-task", "helix", "--set", "gamma=0.9"])
    c = config_from_args(args)
    assert (c.total_timesteps, c.norm_obs, c.residual, c.net_arch, c.learning_rate, c.wind, c.task_options,
            c.tracking_sigma, c.run_name, c.output_dir, c.eval_task, c.gamma) == (
        20_000, False, True, [32, 16], None, "paper", {"random": {"max_speed": 2.0}}, 0.03, "r1", "o", "helix", 0.9)
    assert config_from_args(build_parser().parse_args([])) == TrainConfig()
    with pytest.raises(SystemExit):
        build_parser().parse_args(["--timesteps", "2.5"])


def test_the_readme_reference_table_is_current():
    from quad_gym.train import config_reference as C

    text = C.README.read_text()
    assert C.updated(text) == text, "run python -m quad_gym.train.config_reference"
    table = C.reference_table()
    assert all(f"| `{f.name}` |" in table for f in dataclasses.fields(TrainConfig))
    assert C.updated(f"a\n{C.BEGIN}\nold\n{C.END}\nb\n") == f"a\n{C.BEGIN}\n{table}{C.END}\nb\n"
    with pytest.raises(ValueError, match="config-reference:end"):
        C.updated(f"a\n{C.BEGIN}\n")


# ---------------------------------------------------------------------------------------------------------------
# every shipped recipe end to end at a tiny scale: parsing, stages, warm starts, selection, packaging, resuming
# ---------------------------------------------------------------------------------------------------------------
TINY = dict(num_envs=8, n_steps=32, batch_size=128, n_epochs=1, eval_freq=256, eval_episodes=1,
            eval_episode_length=0.5, checkpoint_freq=256, net_arch=[16, 16], tensorboard=False, progress_bar=False)


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.mark.slow
@pytest.mark.parametrize("name", R.recipe_names())
def test_every_recipe_runs_end_to_end_at_tiny_scale(name, tmp_path):
    pytest.importorskip("stable_baselines3")
    from quad_gym.train.inference.policy import load_policy

    small = R.shrink(R.load_recipe(name), 512, length_cap=0.5, **TINY)
    out = tmp_path / name
    set_dir = R.run_recipe(small, 1, out, log=lambda s: None)
    assert set_dir == out / name and json.loads((set_dir / "set.json").read_text())["name"] == name
    (run,) = R.plan(small, 1, out)[-1]
    shipped = set_dir / run.name
    load_policy(shipped)  # flies
    last = small.stages[-1]
    stage_run = out / "stages" / last.name / run.name
    src = {"final": "policy", "best": "best_policy", "selected": "selected_policy"}[last.policy]
    if not (stage_run / f"{src}.safetensors").exists():  # no validation-best written: ship_set ships the final one
        src = "policy"
    assert _sha(shipped / "policy.safetensors") == _sha(stage_run / f"{src}.safetensors")
    for st in small.stages:
        st_run = out / "stages" / st.name / R.plan(small, 1, out)[small.stages.index(st)][0].name
        assert json.loads((st_run / "config.json").read_text())["total_timesteps"] == st.steps
        if st.selection:
            doc = json.loads((st_run / "selection.json").read_text())
            assert doc["since"] == st.selection.since and doc["targets"] == st.selection.targets
        if st.start == "warm":  # its lineage starts with its source's, as a shipped set's does
            lineage = [json.loads(x) for x in (st_run / "stages.jsonl").read_text().splitlines()]
            assert lineage[-1]["warm_start_from"].endswith(f"handoff/{st.source}/{lineage[-1]['config']['run_name']}")
            assert lineage[-1]["run_info"]["policy_checkpoint"] == small.stage(st.source).policy
    # run again: everything is done, nothing is trained or selected again
    calls = []
    R.run_recipe(small, 1, out, log=lambda s: None, train_fn=lambda *a, **k: calls.append(a))
    assert calls == []


@pytest.mark.slow
def test_an_interrupted_recipe_resumes_stage_by_stage_and_run_by_run(tmp_path):
    pytest.importorskip("stable_baselines3")
    from quad_gym.train.train import train

    small = R.shrink(R.load_recipe("ppo_tracker"), 256, length_cap=0.5, **TINY)
    small = R.Recipe(small.name, small.description, 2, small.stages[:3])  # rates_wp, to18m, to27m; two runs
    seen = []

    def stop_at_the_third_run(c, resume=False, overwrite=False):
        seen.append((Path(c.output_dir).name, c.name, resume))
        if len(seen) == 3:
            raise KeyboardInterrupt
        return train(c, resume=resume, overwrite=overwrite)

    with pytest.raises(KeyboardInterrupt):
        R.run_recipe(small, 2, tmp_path, log=lambda s: None, train_fn=stop_at_the_third_run)
    seen.clear()
    R.run_recipe(small, 2, tmp_path, log=lambda s: None, train_fn=lambda c, **k: (seen.append(
        (Path(c.output_dir).name, c.name, k["resume"])), train(c, **k)))
    # the finished stage and run are not redone; the rest continue from the copies of their sources' checkpoints
    assert seen == [("to18m", "seed0", True), ("to18m", "seed1000000", True), ("to27m", "seed0", True),
                    ("to27m", "seed1000000", True)]
    first = tmp_path / "stages" / "rates_wp" / "seed0" / "config.json"
    assert json.loads(first.read_text())["total_timesteps"] == 256
    assert json.loads((tmp_path / "ppo_tracker" / "seed0" / "config.json").read_text())["total_timesteps"] == 768
