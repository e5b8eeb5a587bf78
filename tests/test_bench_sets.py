"""``quad-gym bench`` with policy sets: every run on the same episodes, aggregates over runs x episodes."""

import json

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from quad_gym.bench.run import run_bench  # noqa: E402
from quad_gym import stats as A  # noqa: E402
from quad_gym.train.config import TrainConfig  # noqa: E402
from quad_gym.train.inference.sets import SET_FILE  # noqa: E402
from quad_gym.train.train import train_set  # noqa: E402

pytestmark = pytest.mark.slow  # trains, runs Ray or spawns Pythons: the slow tier

TINY = dict(task="hover", wind="none", randomize="none", initial_noise=0.2, episode_length=0.5,
            total_timesteps=128, num_envs=4, n_steps=32, batch_size=64, n_epochs=1, eval_freq=0,
            checkpoint_freq=0, progress_bar=False, tensorboard=False, net_arch=[8])


@pytest.fixture(scope="module")
def tiny_set(tmp_path_factory):
    d = tmp_path_factory.mktemp("sets")
    return train_set(TrainConfig(**TINY, obs_error_integral=0.5, output_dir=str(d), run_name="tiny"), 2)


def test_bench_evaluates_every_run_of_a_set_and_aggregates(tiny_set, tmp_path):
    res = run_bench(tmp_path, scenarios=["hover_gusts"], controllers=["agdi"], policies=[(tiny_set, "tiny")],
                    shipped=False, episodes=4, length_cap=1.0, progress=False, report=False, log=lambda *a: None)
    plan = res["plan"]
    assert plan.sets == {"tiny": ["tiny.seed0", "tiny.seed1000000"]}
    runs = plan.sets["tiny"]
    seeds = {r: sorted(x["seed"] for x in res["rows"] if x["entrant"] == r) for r in runs + ["agdi"]}
    assert seeds[runs[0]] == seeds[runs[1]] == seeds["agdi"] and len(seeds["agdi"]) == 4  # the same episodes
    doc = json.loads((tmp_path / "aggregate.json").read_text())
    assert doc["groups"] == {"agdi": ["agdi"], "tiny": runs}
    item = doc["scenarios"]["hover_gusts"]["tiny"]
    m, _ = A.score_matrix(res["rows"], "position_rmse", runs, "hover_gusts")
    assert m.shape == (2, 4)
    assert item["position_rmse"]["iqm"] == pytest.approx(A.iqm(m))
    assert item["position_rmse"]["mean"] == pytest.approx(m.mean())
    assert item["position_rmse"]["spread"]["per_run_mean"] == pytest.approx(m.mean(axis=1).tolist())
    assert doc["scenarios"]["hover_gusts"]["agdi"]["position_rmse"]["runs"] == 1
    prof = item["profile"]
    assert prof["fraction"][-1] == pytest.approx(1 - np.mean([r["metrics"]["terminated"] for r in res["rows"]
                                                              if r["entrant"] in runs]))
    assert "tiny" in res["aggregate_table"] and (tmp_path / "aggregate.txt").exists()


def test_set_with_mixed_observation_spaces_is_skipped_with_one_line(tiny_set, tmp_path):
    meta = json.loads((tiny_set / SET_FILE).read_text())
    cfg = json.loads((tiny_set / meta["runs"][1] / "config.json").read_text())
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / SET_FILE).write_text(json.dumps(meta))
    for run, integral in zip(meta["runs"], (0.5, 0.0)):
        (bad / run).mkdir()
        (bad / run / "config.json").write_text(json.dumps(dict(cfg, obs_error_integral=integral)))
    from quad_gym.bench.run import BrokenEntrantError

    kw = dict(scenarios=["hover_gusts"], controllers=["agdi"], policies=[(bad, "bad")], shipped=False, episodes=2,
              length_cap=0.5, progress=False, report=False)
    with pytest.raises(BrokenEntrantError, match=r"policy set .*bad: its runs have different observation spaces") as e:
        run_bench(tmp_path / "out", log=lambda *a: None, **kw)
    assert "\n" not in str(e.value)
    msgs = []
    res = run_bench(tmp_path / "out", log=msgs.append, skip_broken=True, **kw)
    assert [s[0] for s in res["plan"].skipped] == ["bad"]
    (msg,) = [m for m in msgs if "bad" in m]
    assert "different observation spaces" in msg and "\n" not in msg


def test_ship_set_packages_weights_and_json_only(tiny_set, tmp_path):
    from quad_gym.train.inference.policy import load_policy
    from quad_gym.train.inference.sets import load_set
    from quad_gym.train.ship import package

    out = package(tiny_set, "tiny_shipped", "a tiny set", "quad-gym train --seeds 2", dest_root=tmp_path)
    runs = load_set(out)
    assert len(runs) == 2 and (out / "README.md").read_text().startswith("# tiny_shipped")
    suffixes = {f.suffix for f in out.rglob("*") if f.is_file()}
    assert suffixes <= {".json", ".safetensors", ".csv", ".md"}  # no pickle, nothing regenerable
    assert load_policy(runs[0][0]).observation_size == 33


def test_ship_packages_a_single_run_as_a_set_of_one(tiny_set, tmp_path):
    from quad_gym.train.inference.sets import load_set
    from quad_gym.train.ship import package

    (run, name), _ = load_set(tiny_set)
    out = package(run, "one", "a single run", "retrain", dest_root=tmp_path)
    (shipped, shipped_name), = load_set(out)
    assert shipped_name == name and json.loads((out / "set.json").read_text())["runs"] == [name]
    best = run / "best_policy.safetensors"
    assert (shipped / "policy.safetensors").read_bytes() == (best if best.exists() else run / "policy.safetensors").read_bytes()
    assert "Policy set: 1 independently seeded training runs" in (out / "README.md").read_text()


def test_ship_set_final_ships_each_runs_last_policy(tiny_set, tmp_path):
    from quad_gym.train.inference.sets import load_set
    from quad_gym.train.ship import package

    out = package(tiny_set, "fin", "final policies", "retrain", dest_root=tmp_path, checkpoint="final")
    for (src, _name), (dst, _) in zip(load_set(tiny_set), load_set(out)):
        assert (dst / "policy.safetensors").read_bytes() == (src / "policy.safetensors").read_bytes()
        assert json.loads((dst / "run_info.json").read_text())["policy_checkpoint"] == "final"
    assert "each run's policy is its final policy" in (out / "README.md").read_text()


def test_ship_set_keeps_a_resumed_runs_stages_and_names_them(tiny_set, tmp_path):
    import shutil

    from quad_gym.train.ship import package
    from quad_gym.train.cli import main
    from quad_gym.train.train import STAGES_FILE

    s = shutil.copytree(tiny_set, tmp_path / "tiny")
    run0 = s / json.loads((s / "set.json").read_text())["runs"][0]
    before = json.loads((run0 / "run_info.json").read_text())
    more = before["num_timesteps"] + 128
    assert main(["--resume", str(run0), "--timesteps", str(more), "--no-progress"]) == 0
    after = json.loads((run0 / "run_info.json").read_text())
    differs = json.loads((s / "set.json").read_text())["run_config_differs"]  # the resume refreshed set.json
    assert list(differs) == ["total_timesteps"] and differs["total_timesteps"][run0.name] == more
    out = package(s, "resumed", "a resumed set", "retrain", dest_root=tmp_path / "pol")
    assert (out / run0.name / STAGES_FILE).read_text() == (run0 / STAGES_FILE).read_text()
    line = (f"{run0.name}: 2 stages to {before['num_timesteps']}, {after['num_timesteps']} steps, "
            f"{before['wall_s']} + {after['wall_s']} s (completed)")
    assert line in (out / "README.md").read_text()


def test_rate_ci_never_collapses_at_all_or_nothing():
    """32/32 successes: the bootstrap of 0/1 outcomes gives [1, 1]; the aggregate's rate CI is
    the wider of it and Wilson's, so it reads [0.89, 1] (and [0, 0.11] for 0/32)."""
    from quad_gym.bench.aggregate import _rate_ci
    from quad_gym.stats import wilson_ci

    ones = np.ones((1, 32))
    lo, hi = _rate_ci(ones, (1.0, 1.0))
    assert (lo, hi) == (wilson_ci(32, 32)[0], 1.0) and 0.88 < lo < 0.90
    lo, hi = _rate_ci(np.zeros((5, 32)), (0.0, 0.0))
    assert lo == 0.0 and abs(hi - wilson_ci(0, 160)[1]) < 1e-15
    # a wide bootstrap CI (spread across runs) is kept
    mixed = np.array([[1.0] * 16 + [0.0] * 16, [1.0] * 32])
    assert _rate_ci(mixed, (0.2, 1.0)) == (0.2, 1.0)


def test_checkpoint_best_flies_each_runs_validation_best_policy(tiny_set, tmp_path):
    import shutil

    from quad_gym.bench.run import BrokenEntrantError

    s = tmp_path / "set"
    shutil.copytree(tiny_set, s)
    meta = json.loads((s / SET_FILE).read_text())
    run0, run1 = (s / r for r in meta["runs"])
    for run in (run0, run1):  # both runs' "best" = run 1's final policy
        for src, dst in (("policy.safetensors", "best_policy.safetensors"), ("policy.json", "best_policy.json"),
                         ("obs_norm.json", "best_obs_norm.json")):
            shutil.copy(run1 / src, run / dst)
    kw = dict(scenarios=["hover_gusts"], controllers=[], policies=[(s, "tiny")], shipped=False, episodes=3,
              length_cap=0.5, progress=False, report=False, plots=False, log=lambda *a: None)

    def metrics(res, entrant):
        return {r["seed"]: r["metrics"] for r in res["rows"] if r["entrant"] == entrant}

    final = run_bench(tmp_path / "final", **kw)
    best = run_bench(tmp_path / "best", checkpoint="best", **kw)
    assert metrics(final, "tiny.seed0") != metrics(final, "tiny.seed1000000")  # two different policies
    assert metrics(best, "tiny.seed0") == metrics(best, "tiny.seed1000000") == metrics(final, "tiny.seed1000000")
    from quad_gym.train.ship import package

    shipped = package(s, "tiny_shipped", "a tiny set", "quad-gym train --seeds 2", dest_root=tmp_path / "pol")
    assert json.loads((shipped / meta["runs"][0] / "run_info.json").read_text())["policy_checkpoint"] == "best"
    packaged = run_bench(tmp_path / "packaged", checkpoint="best", **{**kw, "policies": [(shipped, "tiny")]})
    assert metrics(packaged, "tiny.seed0") == metrics(final, "tiny.seed1000000")  # its policy.* is the best
    (run1 / "best_policy.safetensors").unlink()
    with pytest.raises(BrokenEntrantError, match=r"--checkpoint best: run folder .*seed1000000 has no "
                                                 r"best_policy.safetensors"):
        run_bench(tmp_path / "missing", checkpoint="best", **kw)
    with pytest.raises(ValueError, match=r"checkpoint must be one of \['final', 'best', 'selected'\]"):
        run_bench(tmp_path / "bad", checkpoint="last", **kw)
