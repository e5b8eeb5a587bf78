"""Policy sets (train/inference/sets.py), presets (train/presets.py) and the early stop at a validation RMSE."""

import json

import pytest

pytest.importorskip("stable_baselines3")

from quad_gym.train.config import VALIDATION_SEED_BASE, TrainConfig, load_config  # noqa: E402
from quad_gym.train.inference.sets import SET_FILE, load_set  # noqa: E402
from quad_gym.train.set_folder import refresh_set_config, run_seeds  # noqa: E402
from quad_gym.train.train import train_set  # noqa: E402

pytestmark = pytest.mark.slow  # trains, runs Ray or spawns Pythons: the slow tier

TINY = dict(task="hover", wind="none", randomize="none", initial_noise=0.2, episode_length=0.5,
            total_timesteps=256, num_envs=4, n_steps=32, batch_size=64, n_epochs=1, eval_freq=128,
            eval_episodes=2, checkpoint_freq=0, progress_bar=False, tensorboard=False, net_arch=[16, 16])


def test_run_seeds_are_disjoint_and_validated():
    c = TrainConfig(total_timesteps=2_500_000, num_envs=128, seed=3)
    seeds = run_seeds(c, 5)
    assert seeds == [3, 3_000_003, 6_000_003, 9_000_003, 12_000_003]
    span = c.total_timesteps + 128
    assert all(b - a >= span for a, b in zip(seeds, seeds[1:]))  # training episodes never shared
    for bad in (0, -2, 1.5, True):
        with pytest.raises(ValueError, match="--seeds"):
            run_seeds(c, bad)
    with pytest.raises(ValueError, match="validation seeds"):
        run_seeds(TrainConfig(total_timesteps=300_000_000), 5)
    assert seeds[-1] + span < VALIDATION_SEED_BASE


def test_train_set_writes_one_folder_per_seed(tmp_path):
    calls = []

    def fake_train(c, resume=False, overwrite=False):
        calls.append((c.seed, c.run_name, resume, overwrite))
        (tmp_path / "s" / c.run_name).mkdir(parents=True)
        c.to_json(tmp_path / "s" / c.run_name / "config.json")

    c = TrainConfig(**TINY, output_dir=str(tmp_path), run_name="s")
    d = train_set(c, 3, train_fn=fake_train)
    meta = json.loads((d / SET_FILE).read_text())
    assert meta["seeds"] == [0, 1_000_000, 2_000_000] and meta["runs"] == ["seed0", "seed1000000", "seed2000000"]
    assert [x[0] for x in calls] == meta["seeds"] and all(not r for _, _, r, _ in calls)
    assert TrainConfig.from_dict(meta["config"]).replace(output_dir=str(tmp_path), run_name="s") == c
    runs = load_set(d)
    assert [n for _, n in runs] == meta["runs"]
    assert load_config(runs[1][0] / "config.json").seed == 1_000_000


def test_set_json_follows_its_runs_after_a_per_run_resume_with_a_changed_config(tmp_path):
    def fake_train(c, resume=False, overwrite=False):
        (tmp_path / "s" / c.run_name).mkdir(parents=True)
        c.to_json(tmp_path / "s" / c.run_name / "config.json")

    d = train_set(TrainConfig(**TINY, output_dir=str(tmp_path), run_name="s"), 2, train_fn=fake_train)
    runs = json.loads((d / SET_FILE).read_text())["runs"]

    def resume(run, **change):  # what `train --resume SET/RUN --timesteps N --set F=V` writes, then refreshes
        load_config(d / run / "config.json").replace(**change).to_json(d / run / "config.json")
        assert refresh_set_config(d, run)
        return json.loads((d / SET_FILE).read_text())

    meta = resume(runs[0], total_timesteps=512, tracking_reward=0.5)
    assert meta["config"]["tracking_reward"] == 0.0 and meta["config"]["total_timesteps"] == 256  # not yet shared
    assert meta["run_config_differs"] == {"total_timesteps": {runs[0]: 512, runs[1]: 256},
                                          "tracking_reward": {runs[0]: 0.5, runs[1]: 0.0}}
    meta = resume(runs[1], total_timesteps=512, tracking_reward=0.5)
    assert "run_config_differs" not in meta  # the runs agree again: it is the set's config
    assert meta["config"]["tracking_reward"] == 0.5 and meta["config"]["total_timesteps"] == 512
    assert meta["config"]["seed"] == 0 and meta["runs"] == runs  # per-run fields untouched
    assert not refresh_set_config(d, "seed42") and not refresh_set_config(tmp_path, runs[0])  # not its run / no set


def test_set_with_different_observation_spaces_is_a_one_line_error(tmp_path):
    d = tmp_path / "mixed"
    for run, extra in (("a", {}), ("b", {"obs_error_integral": 0.5})):
        (d / run).mkdir(parents=True)
        TrainConfig(**TINY, **extra).to_json(d / run / "config.json")
    (d / SET_FILE).write_text(json.dumps({"runs": ["a", "b"]}))
    with pytest.raises(ValueError, match=r"policy set .*mixed: its runs have different observation spaces \(a: 30, b: 33\)"):
        load_set(d)
    (d / SET_FILE).write_text("{}")
    with pytest.raises(ValueError, match="mixed: unreadable set.json"):
        load_set(d)


def test_cli_seeds_trains_a_set_and_rejects_bad_counts(tmp_path, capsys):
    from quad_gym.train.cli import main

    assert main(["--seeds", "0", "--output", str(tmp_path)]) == 2
    assert "--seeds" in capsys.readouterr().err
    args = ["--seeds", "2", "--output", str(tmp_path), "--name", "tiny", "--no-progress"]
    for k, v in TINY.items():
        if k != "progress_bar":
            args += ["--set", f"{k}={json.dumps(v)}"]
    assert main(args) == 0
    runs = load_set(tmp_path / "tiny")
    assert len(runs) == 2 and all((r / "policy.safetensors").exists() for r, _ in runs)
    assert main(["--resume", str(tmp_path / "tiny"), "--no-progress"]) == 0  # a finished set: nothing left to do
    capsys.readouterr()
    # a flag that would change the set's stored config is refused by name, not silently ignored
    before = (tmp_path / "tiny" / SET_FILE).read_text()
    assert main(["--resume", str(tmp_path / "tiny"), "--timesteps", "2048", "--set", "max_wall_s=60"]) == 2
    err = capsys.readouterr().err
    assert "policy set" in err and "--timesteps, --set would be ignored" in err and "seedS" in err
    assert (tmp_path / "tiny" / SET_FILE).read_text() == before


def test_preset_and_stop_rmse(tmp_path):
    from quad_gym.train.presets import PRESETS, preset
    from quad_gym.train.train import train

    for name in PRESETS:
        TrainConfig(**preset(name))  # every preset is a valid config
    with pytest.raises(ValueError, match="--preset 'x'"):
        preset("x")
    with pytest.raises(ValueError, match="stop_rmse"):
        TrainConfig(stop_rmse=0.0)
    with pytest.raises(ValueError, match="stop_rmse"):
        TrainConfig(stop_rmse=0.1, eval_freq=0)
    # a bound every validation passes (no crash in 0.5 s episodes, RMSE < 10 m): stops at the first evaluation
    c = TrainConfig(**{**TINY, "total_timesteps": 100_000}, stop_rmse=10.0, output_dir=str(tmp_path))
    run = train(c)
    info = json.loads((run / "run_info.json").read_text())
    assert info["status"] == "reached_stop_rmse" and info["num_timesteps"] < 1000


POLICIES = __import__("pathlib").Path(__file__).resolve().parents[1] / "train" / "policies"
SHIPPED_SETS = sorted(p for p in POLICIES.iterdir() if (p / SET_FILE).exists()) if POLICIES.exists() else []


@pytest.mark.parametrize("folder", SHIPPED_SETS, ids=[p.name for p in SHIPPED_SETS])
def test_shipped_sets_load_and_every_run_flies(folder):
    from quad_gym.train.config import TEST_SEED_BASE
    from quad_gym.train.evaluate import evaluate_episodes
    from quad_gym.train.inference.policy import load_policy

    runs = load_set(folder)
    assert len(runs) >= 5 and (folder / "README.md").exists()
    for run, _ in runs:
        pol = load_policy(run)
        res = evaluate_episodes(pol.actor(), pol.env_kwargs(episode_length=2.0), [TEST_SEED_BASE])
        assert not res["terminated"].any(), (run, res["termination"])
