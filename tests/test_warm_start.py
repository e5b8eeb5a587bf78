"""Warm starts (train/warm_start.py) and labelled task parts (train/config.py)."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from quad_gym.envs import kernel as K  # noqa: E402
from quad_gym.train.config import TrainConfig, load_config  # noqa: E402
from quad_gym.train.evaluate import evaluate_episodes  # noqa: E402
from quad_gym.train.inference.policy import load_policy  # noqa: E402
from quad_gym.train.train import train_set  # noqa: E402
from quad_gym.train.train import train  # noqa: E402

pytestmark = pytest.mark.slow  # trains, runs Ray or spawns Pythons: the slow tier

ROOT = Path(__file__).resolve().parent.parent
TINY = dict(task="hover", wind="none", randomize="none", initial_noise=0.2, episode_length=0.5,
            total_timesteps=256, num_envs=4, n_steps=32, batch_size=64, n_epochs=1, eval_freq=128,
            eval_episodes=2, checkpoint_freq=0, progress_bar=False, tensorboard=False, net_arch=[16, 16],
            obs_error_integral=0.5)


@pytest.fixture(scope="module")
def source(tmp_path_factory):
    d = tmp_path_factory.mktemp("src")
    return train(TrainConfig(**TINY, output_dir=str(d), run_name="src"))


def _fly(pol, seeds=(5, 6)):
    return evaluate_episodes(pol.actor(), pol.env_kwargs(), list(seeds))


def test_warm_start_flies_as_its_source_then_learns(source, tmp_path):
    src = load_policy(source)
    # 0 steps: the copy; with the fine-error entries added its first layers are zero-padded
    for fine in (0.0, 0.05):
        c = TrainConfig(**dict(TINY, total_timesteps=0, eval_freq=0), obs_fine_error=fine, output_dir=str(tmp_path),
                        run_name=f"copy{fine}", init_policy=str(source))
        pol = load_policy(train(c))
        assert pol.observation_size == src.observation_size + (6 if fine else 0)
        np.testing.assert_allclose(_fly(pol)["return"], _fly(src)["return"], rtol=1e-6)
        w = np.asarray(pol.weights["mlp_extractor.policy_net.0.weight"])
        assert np.all(w[:, src.observation_size:] == 0)
        np.testing.assert_array_equal(w[:, :src.observation_size], src.weights["mlp_extractor.policy_net.0.weight"])
        np.testing.assert_array_equal(pol.obs_mean[:src.observation_size], src.obs_mean)
        assert np.all(pol.obs_var[src.observation_size:] == 1)
    # trained on: the weights move from the source's, and the run records where it started
    c = TrainConfig(**TINY, obs_fine_error=0.05, output_dir=str(tmp_path), run_name="on", init_policy=str(source))
    run = train(c)
    pol = load_policy(run)
    assert not np.array_equal(pol.weights["action_net.weight"], src.weights["action_net.weight"])
    assert load_config(run / "config.json").init_policy == str(source)
    # its lineage: the source's stage first, marked, and the packaged README names the warm start
    from quad_gym.train.ship import _training_line

    (stage,) = [json.loads(line) for line in (run / "stages.jsonl").read_text().splitlines()]
    src_info = json.loads((source / "run_info.json").read_text())
    assert stage["warm_start_from"] == str(source) and stage["run_info"] == src_info
    assert stage["warm_start_steps"] == src_info["num_timesteps"] == 256
    info = json.loads((run / "run_info.json").read_text())
    assert _training_line(run, "on", info) == (
        f"on: 2 stages to 256 (warm start from its policy at 256 steps), then {info['num_timesteps']} steps, "
        f"{src_info['wall_s']} + {info['wall_s']} s (completed)")


@pytest.mark.parametrize("shipped", ["ppo_tracking", "ppo_tracker"])
def test_warm_start_from_a_shipped_policy_keeps_its_actions(shipped, tmp_path):
    """With the fine-error entries added (zero-padded) or already there, the copy acts as its source."""
    from quad_gym.train.inference.sets import is_set, load_set

    shipped = ROOT / "train/policies" / shipped
    if is_set(shipped):
        shipped = load_set(shipped)[0][0]
    src = load_policy(shipped)
    c = load_config(shipped / "config.json").replace(
        total_timesteps=0, eval_freq=0, num_envs=10, batch_size=64, output_dir=str(tmp_path), run_name="w",
        obs_fine_error=src.config.obs_fine_error or 0.05, init_policy=str(shipped), progress_bar=False)
    pol = load_policy(train(c))
    n = src.observation_size
    assert pol.observation_size == n + (0 if src.config.obs_fine_error else 6)
    obs = np.random.default_rng(0).normal(0, 0.2, size=(16, pol.observation_size)).astype(np.float32)
    obs[:, n:] = np.tanh(obs[:, n:] * 5)
    np.testing.assert_allclose(pol.act(obs), src.act(obs[:, :n]), atol=1e-6)


def test_bad_init_policy_is_a_one_line_error_before_any_folder(source, tmp_path):
    cases = [(dict(net_arch=[8, 8]), "net_arch"), (dict(obs_error_integral=0.2), "observes"),
             (dict(action_mode="wrench"), "action_mode")]
    for change, match in cases:
        c = TrainConfig(**dict(TINY, **change), output_dir=str(tmp_path), run_name="bad", init_policy=str(source))
        with pytest.raises(ValueError, match=f"init_policy.*{match}"):
            train(c)
        assert not (tmp_path / "bad").exists()
    with pytest.raises(ValueError, match="init_policy: cannot load"):
        train(TrainConfig(**TINY, output_dir=str(tmp_path), run_name="bad", init_policy=str(tmp_path / "nothing")))
    with pytest.raises(ValueError, match="init_policy"):
        TrainConfig(init_policy="")


def test_a_set_warm_starts_run_k_from_run_k(source, tmp_path):
    src_set = tmp_path / "srcset"
    src_set.mkdir()
    for k in range(2):  # copies: a set's runs are real folders inside it (issue 27, N7)
        shutil.copytree(source, src_set / f"seed{k}")
    (src_set / "set.json").write_text(json.dumps({"name": "srcset", "config": {}, "seeds": [0, 1],
                                                  "runs": ["seed0", "seed1"]}))
    calls = []
    c = TrainConfig(**TINY, output_dir=str(tmp_path), run_name="s", init_policy=str(src_set))
    train_set(c, 2, train_fn=lambda cfg, resume=False, overwrite=False: calls.append(cfg.init_policy))
    assert calls == [str(src_set / "seed0"), str(src_set / "seed1")]
    with pytest.raises(ValueError, match="2 runs, fewer than the 3"):
        train_set(c, 3, train_fn=lambda *a, **k: None)
    with pytest.raises(ValueError, match="is a policy set"):
        train(c)


def test_labelled_parts_let_one_task_appear_twice():
    hard = {"wind": "severe_turbulence", "randomize": "uniform30"}
    c = TrainConfig(task="random+random@hard+hover", num_envs=9, task_env={"random@hard": hard},
                    task_options={"random": {"max_speed": 2.0}}, wind="paper", randomize="uniform15")
    parts = c.env_kwargs_list()
    assert [kw["task"] for kw in parts] == ["random", "random", "hover"] and c.env_split() == [3, 3, 3]
    assert (parts[0]["wind"], parts[0]["randomize"]) == ("paper", "uniform15")
    assert (parts[1]["wind"], parts[1]["randomize"]) == ("severe_turbulence", "uniform30")
    assert parts[0]["task_options"] == parts[1]["task_options"] == {"max_speed": 2.0}  # by task name
    assert "@" not in TrainConfig(task="random+random@hard").name
    for bad in ("random+random", "random@+hover", "random@x-y", "@hard"):
        with pytest.raises(ValueError, match="TrainConfig.task"):
            TrainConfig(task=bad)
    with pytest.raises(ValueError, match="task_env"):
        TrainConfig(task="random+random@hard", task_env={"random@calm": hard})
    with pytest.raises(ValueError, match="part 'waypoints@2': .*not starting with a digit"):
        TrainConfig(task="waypoints+waypoints@2")


def test_a_part_of_a_mix_may_fly_sensors_and_latency_alone():
    real = {"sensors": "mocap", "latency": {"measurement": [0.008, 0.024], "actuation": [0.0, 0.008]}}
    c = TrainConfig(task="helix+helix@real", num_envs=4, task_env={"helix@real": real})
    clean, sensed = c.env_kwargs_list()
    assert "sensors" not in clean and "latency" not in clean
    assert sensed["sensors"] == "mocap" and sensed["latency"] == real["latency"]
    with pytest.raises(ValueError, match="sensors"):  # the env's own check, per part
        TrainConfig(task="helix+helix@real", num_envs=4, task_env={"helix@real": {"sensors": "radar"}})
    with pytest.raises(ValueError, match="task_env"):
        TrainConfig(task="helix+helix@real", num_envs=4, task_env={"helix@real": {"gravity": 9.0}})


def test_a_part_of_a_mix_may_fly_another_vehicle_through_the_estimator():
    cf = {"vehicle": "crazyflie2", "sensors": "onboard", "latency": {"measurement": 0.03}, "estimator": "ekf"}
    c = TrainConfig(task="hover+hover@cf", num_envs=4, task_env={"hover@cf": cf})
    plain, onboard = c.env_kwargs_list()
    assert "vehicle" not in plain and "estimator" not in plain
    assert (onboard["vehicle"], onboard["estimator"]) == ("crazyflie2", "ekf")
    with pytest.raises(ValueError, match="estimator"):  # the env's own check: an EKF needs sensors to fuse
        TrainConfig(task="hover+hover@cf", num_envs=4, task_env={"hover@cf": {"estimator": "ekf"}})


def test_cli_init_policy_flag(source, tmp_path):
    from quad_gym.train.cli import main

    assert main(["--task", "hover", "--timesteps", "0", "--num-envs", "4", "--set", "n_steps=32",
                 "--set", "batch_size=64", "--set", "net_arch=[16,16]", "--set", "obs_error_integral=0.5",
                 "--set", "obs_fine_error=0.05", "--set", "initial_noise=0.2", "--set", "episode_length=0.5",
                 "--eval-freq", "0", "--output", str(tmp_path), "--name", "w", "--init-policy", str(source),
                 "--no-progress"]) == 0
    assert load_config(tmp_path / "w" / "config.json").init_policy == str(source)
    assert load_policy(tmp_path / "w").observation_size == K.OBS_SIZE + 9
