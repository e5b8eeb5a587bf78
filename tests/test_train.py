"""Training pipeline: config validation, smoke runs of every algorithm, save/load, residual init."""

import json
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from quad_gym.train.config import TEST_SEED_BASE, VALIDATION_SEED_BASE, TrainConfig, load_config  # noqa: E402

pytestmark = pytest.mark.slow  # trains, runs Ray or spawns Pythons: the slow tier

POLICIES = Path(__file__).resolve().parents[1] / "train" / "policies"

# A tiny, fast run: hover task, short episodes, a handful of envs, no TensorBoard.
TINY = dict(task="hover", wind="none", randomize="none", initial_noise=0.2, episode_length=0.5,
            total_timesteps=256, num_envs=4, n_steps=32, batch_size=64, n_epochs=1,
            buffer_size=2000, learning_starts=64, gradient_steps=1, eval_freq=128, eval_episodes=2,
            checkpoint_freq=128, progress_bar=False, tensorboard=False, net_arch=[16, 16])


def _tiny(tmp_path, **kw):
    return TrainConfig(**{**TINY, "output_dir": str(tmp_path), **kw})


# -- config ------------------------------------------------------------------------------
def test_config_validation_names_the_field():
    with pytest.raises(ValueError, match="algo"):
        TrainConfig(algo="dqn")
    with pytest.raises(ValueError, match="total_timesteps"):
        TrainConfig(total_timesteps=-1)
    with pytest.raises(ValueError, match="seed"):
        TrainConfig(seed=-3)
    with pytest.raises(ValueError, match="num_envs"):
        TrainConfig(num_envs=0)
    with pytest.raises(ValueError, match="net_arch"):
        TrainConfig(net_arch=[])
    with pytest.raises(ValueError, match="gamma"):
        TrainConfig(gamma=1.5)
    with pytest.raises(ValueError, match="unknown task"):
        TrainConfig(task="loop")
    with pytest.raises(ValueError, match="wind"):
        TrainConfig(wind="hurricane")
    with pytest.raises(ValueError, match="unknown field"):
        TrainConfig.from_dict({"algorithm": "ppo"})
    with pytest.raises(ValueError, match="batch_size"):
        TrainConfig(num_envs=2, n_steps=8, batch_size=64)


def test_config_takes_the_rates_action_mode_from_scratch_only():
    c = TrainConfig(action_mode="rates", env_options={"rate_gain": [10.0, 10.0, 5.0]})
    kw = c.env_kwargs_list()[0]
    assert kw["action_mode"] == "rates" and kw["rate_gain"] == [10.0, 10.0, 5.0]
    with pytest.raises(ValueError, match="action_mode.*not 'rates'"):
        TrainConfig(action_mode="rates", residual=True)
    with pytest.raises(ValueError, match="chatter_penalty.*not 'rates'"):
        TrainConfig(action_mode="rates", chatter_penalty=0.1)
    with pytest.raises(ValueError, match="rate_gain sets the rate loop"):  # the env's own check, named
        TrainConfig(action_mode="rotors", env_options={"rate_gain": 10.0})


def test_config_validates_chatter_penalty(tmp_path):
    for bad in (-0.1, float("nan"), float("inf"), True, "0.1"):
        with pytest.raises(ValueError, match="chatter_penalty"):
            TrainConfig(chatter_penalty=bad)
    with pytest.raises(ValueError, match="chatter_penalty"):  # needs rotor-speed actions
        TrainConfig(action_mode="wrench", chatter_penalty=0.1)
    assert TrainConfig().chatter_penalty == 0.0  # off by default: older config.json files load unchanged
    assert TrainConfig(action_mode="wrench").chatter_penalty == 0.0
    c = TrainConfig(residual=True, chatter_penalty=0.1)
    c.to_json(tmp_path / "c.json")
    assert load_config(tmp_path / "c.json").chatter_penalty == 0.1


def test_config_json_roundtrip_and_mix(tmp_path):
    c = TrainConfig(task="random+hover", num_envs=5, task_options={"hover": {"spread": 1.0}}, seed=3)
    c.to_json(tmp_path / "c.json")
    d = load_config(tmp_path / "c.json")
    assert d == c
    assert c.env_split() == [3, 2]
    assert [k["task"] for k in c.env_kwargs_list()] == ["random", "hover"]
    assert c.env_kwargs_list()[1]["task_options"] == {"spread": 1.0}
    assert c.eval_env_kwargs()["task"] == "random"
    assert VALIDATION_SEED_BASE > c.seed + c.total_timesteps + 5 and TEST_SEED_BASE > VALIDATION_SEED_BASE
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(ValueError, match="bad.json"):
        load_config(tmp_path / "bad.json")
    with pytest.raises(FileNotFoundError, match="missing.json"):
        load_config(tmp_path / "missing.json")


def test_main_rejects_bad_config(capsys):
    from quad_gym.train.cli import main

    assert main(["--algo", "ppo", "--timesteps", "-5"]) == 2
    assert "total_timesteps" in capsys.readouterr().err


def test_validation_actions_equal_sb3_predict_bit_for_bit(tmp_path):
    """The validation callback's direct deterministic forward pass is SB3's predict(), for PPO
    (plain and gSDE, large gains pushing some actions past the box) and SAC (which goes through predict)."""
    from quad_gym.train.callbacks import deterministic_action
    from quad_gym.train.model import make_env, make_model

    obs = np.random.default_rng(0).normal(0, 3, (7, 30)).astype(np.float32)
    for kw in ({"algo": "ppo", "action_bias": "hover"}, {"algo": "ppo", "use_sde": True}, {"algo": "sac"}):
        c = _tiny(tmp_path, **kw)
        env = make_env(c)
        model = make_model(c, env)
        with __import__("torch").no_grad():
            if kw["algo"] == "ppo":
                model.policy.action_net.weight.mul_(300.0)  # some means outside [-1, 1]: clipped like predict()
        want = model.policy.predict(obs, deterministic=True)[0]
        got = deterministic_action(model.policy, obs)
        assert got.dtype == want.dtype and np.array_equal(got, want), kw
        assert kw["algo"] != "ppo" or (0 < (np.abs(got) == 1).mean() < 1)
        env.close()


# -- smoke runs -----------------------------------------------------------------------------
@pytest.mark.parametrize("algo", ["ppo", "sac", "td3"])
def test_smoke_run_writes_files_and_reloads(tmp_path, algo):
    from quad_gym.train.inference.policy import load_policy
    from quad_gym.train.train import train

    run = train(_tiny(tmp_path, algo=algo))
    for f in ("config.json", "run_info.json", ".quad_gym_run", "policy.safetensors", "policy.json", "obs_norm.json",
              "best_policy.safetensors", "best_policy.json", "best_obs_norm.json", "evaluations.csv",
              "checkpoints/last_policy.safetensors", "checkpoints/last_state.safetensors", "checkpoints/last.json"):
        assert (run / f).exists(), f
    assert not list(run.rglob("*.pkl")) and not list(run.rglob("*.zip"))  # nothing that needs unpickling
    if algo != "ppo":
        assert (run / "checkpoints/last_replay_buffer.safetensors").exists()
    info = json.loads((run / "run_info.json").read_text())
    assert info["status"] == "completed" and info["num_timesteps"] >= 256
    # where the wall clock went: every part measured, none counted twice, together within the run's wall
    split = info["time_split_s"]
    assert set(split) == {"rollouts", "updates", "validation", "checkpoints"}
    assert split["rollouts"] > 0 and split["updates"] > 0 and split["validation"] > 0 and split["checkpoints"] > 0
    assert sum(split.values()) <= info["wall_s"] + 0.05 and info["setup_s"] > 0 and info["cpu_s"] > 0
    assert load_config(run / "config.json").algo == algo
    pol = load_policy(run)
    env = pol.make_env(num_envs=3)
    obs, _ = env.reset(seed=0)
    a = pol.act(obs)
    assert a.shape == (3, 4) and a.dtype == np.float32 and np.all(np.abs(a) <= 1)
    single, state = pol.predict(obs[0])
    np.testing.assert_allclose(single, a[0], atol=1e-6)  # batched vs single matmul rounding
    assert state is None


@pytest.mark.parametrize("algo", ["ppo", "sac", "td3"])
def test_actions_identical_after_save_and_load(tmp_path, algo):
    from quad_gym.train.inference.policy import load_policy
    from quad_gym.train.checkpoints import save_policy
    from quad_gym.train.model import make_env, make_model

    cfg = _tiny(tmp_path, algo=algo)
    env = make_env(cfg)
    model = make_model(cfg, env)
    model.learn(128)
    obs = np.random.default_rng(0).normal(size=(16, 30)).astype(np.float32)
    expected = model.predict(env.normalize_obs(obs), deterministic=True)[0]
    save_policy(model, env, tmp_path / "p")
    cfg.to_json(tmp_path / "p" / "config.json")
    pol = load_policy(tmp_path / "p")
    np.testing.assert_array_equal(pol.act(obs), expected)


def test_same_seed_same_result(tmp_path):
    from quad_gym.train.inference.policy import load_policy
    from quad_gym.train.train import train

    a = load_policy(train(_tiny(tmp_path / "a", eval_freq=0)))
    b = load_policy(train(_tiny(tmp_path / "b", eval_freq=0)))
    for pa, pb in zip(a.torch_policy.parameters(), b.torch_policy.parameters()):
        np.testing.assert_array_equal(pa.detach().numpy(), pb.detach().numpy())
    np.testing.assert_array_equal(a.obs_mean, b.obs_mean)


def test_resume_continues_from_last_checkpoint(tmp_path):
    from quad_gym.train.cli import main
    from quad_gym.train.train import train

    run = train(_tiny(tmp_path))
    assert main(["--resume", str(run), "--timesteps", "512", "--no-progress"]) == 0
    info = json.loads((run / "run_info.json").read_text())
    assert info["resumed_from"] >= 256 and info["num_timesteps"] >= 512
    rows = (run / "evaluations.csv").read_text().strip().splitlines()
    assert len(rows) >= 4  # header + evaluations of both segments
    with pytest.raises(FileExistsError):
        train(_tiny(tmp_path))  # the folder exists: resume or overwrite


def test_a_resume_keeps_each_earlier_stage_in_stages_jsonl(tmp_path):
    from quad_gym.train.cli import main
    from quad_gym.train.train import STAGES_FILE, train

    run = train(_tiny(tmp_path))
    first = {f: (run / f).read_text() for f in ("config.json", "run_info.json")}
    # a refused resume (another algorithm than the checkpoint's) leaves every file as it was
    assert main(["--resume", str(run), "--algo", "sac", "--timesteps", "512", "--no-progress"]) != 0
    assert not (run / STAGES_FILE).exists() and (run / "config.json").read_text() == first["config.json"]
    assert main(["--resume", str(run), "--timesteps", "512", "--set", "ent_coef=0.01", "--no-progress"]) == 0
    assert main(["--resume", str(run), "--timesteps", "768", "--no-progress"]) == 0
    stages = [json.loads(line) for line in (run / STAGES_FILE).read_text().splitlines()]
    assert len(stages) == 2
    assert stages[0] == {"config": json.loads(first["config.json"]), "run_info": json.loads(first["run_info.json"])}
    assert stages[0]["config"]["ent_coef"] == 0.0 and stages[1]["config"]["ent_coef"] == 0.01
    assert stages[1]["config"]["total_timesteps"] == 512 and stages[1]["run_info"]["num_timesteps"] >= 512
    now = json.loads((run / "config.json").read_text())
    assert now["total_timesteps"] == 768 and now["ent_coef"] == 0.01
    assert json.loads((run / "run_info.json").read_text())["resumed_from"] == stages[1]["run_info"]["num_timesteps"]


def test_interrupt_saves_what_was_learned(tmp_path, monkeypatch):
    import quad_gym.train.train as T

    original = T._callback_class

    def interrupting():
        cls = original()

        class Boom(cls):
            def evaluate(self):
                if self.model.num_timesteps > 0:  # the first evaluation after some learning
                    raise KeyboardInterrupt
                return super().evaluate()

        return Boom

    monkeypatch.setattr(T, "_callback_class", interrupting)
    cfg = _tiny(tmp_path, total_timesteps=2048)
    from quad_gym.train.cli import main

    assert main(["--config", _write(cfg, tmp_path / "cfg.json"), "--no-progress"]) == 130
    run = tmp_path / cfg.name
    info = json.loads((run / "run_info.json").read_text())
    assert info["status"] == "interrupted" and 0 < info["num_timesteps"] < 2048
    assert (run / "policy.safetensors").exists() and (run / "obs_norm.json").exists()


def _write(cfg, path):
    cfg.to_json(path)
    return str(path)


def test_load_policy_errors_name_the_file(tmp_path):
    from quad_gym.train.inference.policy import UnsafeLoadWarning, load_policy

    with pytest.raises(FileNotFoundError, match="policy.safetensors"):
        load_policy(tmp_path)
    (tmp_path / "policy.safetensors").write_bytes(b"not a safetensors file")
    (tmp_path / "policy.json").write_text("{}")
    _tiny(tmp_path).to_json(tmp_path / "config.json")
    with pytest.raises(ValueError, match="policy.safetensors"):
        load_policy(tmp_path)
    (tmp_path / "model.zip").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="model.zip"), pytest.warns(UnsafeLoadWarning, match="runs any code"):
        load_policy(tmp_path / "model.zip", trust_pickle=True)


# -- residual -----------------------------------------------------------------------------
@pytest.mark.parametrize("algo,sde", [("ppo", False), ("ppo", True), ("sac", False), ("td3", False)])
def test_residual_policy_at_init_reproduces_agdi(tmp_path, algo, sde):
    from quad_gym.train.evaluate import evaluate_episodes
    from quad_gym.train.inference.policy import load_policy
    from quad_gym.train.checkpoints import save_policy
    from quad_gym.train.model import make_env, make_model

    cfg = _tiny(tmp_path, algo=algo, residual=True, task="helix", wind="moderate_turbulence",
                randomize="uniform15", initial_noise=0.0, episode_length=1.0, use_sde=sde)
    env = make_env(cfg)
    model = make_model(cfg, env)
    env.reset()  # some normalisation statistics, so the check is not trivial
    for _ in range(5):
        env.step(np.zeros((4, 4), dtype=np.float32))
    save_policy(model, env, tmp_path / "p")
    cfg.to_json(tmp_path / "p" / "config.json")
    pol = load_policy(tmp_path / "p")
    kw = pol.env_kwargs()
    assert kw["action_mode"] == "residual" and kw["reference_controller"] == "agdi"
    seeds = [7, 8, 9]
    a = pol.act(np.random.default_rng(0).normal(size=(5, 34)).astype(np.float32))
    assert np.all(a == 0.0)
    learned = evaluate_episodes(pol.act, kw, seeds, record=True)
    agdi = evaluate_episodes(None, kw, seeds, record=True)
    np.testing.assert_array_equal(learned["return"], agdi["return"])
    np.testing.assert_array_equal(learned["positions"], agdi["positions"])
    assert not learned["terminated"].any()


# -- shipped policies ----------------------------------------------------------------------------
SHIPPED = sorted(p for p in POLICIES.iterdir() if (p / "policy.safetensors").exists()) if POLICIES.exists() else []


@pytest.mark.parametrize("folder", SHIPPED, ids=[p.name for p in SHIPPED])
def test_shipped_policy_loads_and_flies(folder):
    from quad_gym.train.evaluate import evaluate_episodes
    from quad_gym.train.inference.policy import load_policy

    pol = load_policy(folder)
    for f in ("policy.json", "obs_norm.json", "config.json", "README.md", "curve.png"):
        assert (folder / f).exists(), f
    res = evaluate_episodes(pol.act, pol.env_kwargs(episode_length=5.0), [TEST_SEED_BASE])
    assert not res["terminated"].any(), res["termination"]
    assert res["length"][0] == 500 and res["position_max"][0] < 3.0


def test_shipped_policies_are_small():
    total = sum(f.stat().st_size for f in POLICIES.rglob("*") if f.is_file()) if POLICIES.exists() else 0
    assert total < 5 * 2**20


# -- logging --------------------------------------------------------------------------------------
def test_tensorboard_eval_points_are_at_their_timesteps_and_include_the_final_one(tmp_path):
    pytest.importorskip("tensorboard")
    import csv

    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from quad_gym.train.train import train

    run = train(_tiny(tmp_path, tensorboard=True, total_timesteps=300, checkpoint_freq=0))
    with open(run / "evaluations.csv") as f:
        csv_steps = [int(r["timesteps"]) for r in csv.DictReader(f)]
    assert csv_steps == [0, 128, 256, 384]  # initial, every eval_freq, and the final policy
    acc = EventAccumulator(str(next((run / "tb").iterdir())))
    acc.Reload()
    for key in ("eval/mean_return", "eval/crash_rate", "eval/position_rmse"):
        assert [e.step for e in acc.Scalars(key)] == csv_steps, key
    with open(run / "evaluations.csv") as f:
        returns = [float(r["mean_return"]) for r in csv.DictReader(f)]
    np.testing.assert_allclose([e.value for e in acc.Scalars("eval/mean_return")], returns, rtol=1e-6)


def test_progress_bar_total_is_the_steps_really_run_and_off_without_a_terminal(tmp_path, monkeypatch, capsys):
    import io

    import quad_gym.train.train as T

    cfg = _tiny(tmp_path, total_timesteps=300, eval_freq=0, checkpoint_freq=0, progress_bar=True)
    monkeypatch.setattr(sys, "stdout", io.StringIO())
    assert not T.progress_enabled(cfg)  # redirected: no bar in the log
    monkeypatch.undo()
    monkeypatch.setattr(T, "progress_enabled", lambda c: c.progress_bar)
    run = T.train(cfg)
    ran = json.loads((run / "run_info.json").read_text())["num_timesteps"]
    assert ran == T.steps_to_run(cfg, 300) == 384
    err = capsys.readouterr().err
    assert "384/384" in err and "/300" not in err


def test_config_rejects_randomization_that_cannot_hover_at_construction():
    # The env's corner check (EnvConfig), named, when the config is built, not thousands of steps later.
    for kw, names in ((dict(randomize=0.45), "mass"), (dict(randomize={"mass": (0.9, 0.95)}), "mass"),
                      (dict(randomize="uniform30", env_options={"plant_overrides": {"omega_max": 950}}), "omega_max"),
                      (dict(randomize="uniform15", eval_randomize=0.45), "eval_task")):
        with pytest.raises(ValueError, match="randomize") as e:
            TrainConfig(**kw)
        assert "cannot hover" in str(e.value) and names in str(e.value), str(e.value)
    TrainConfig(randomize="uniform15")  # the shipped policies' settings are fine


def test_residual_penalty_subtracts_w_mean_square_of_the_applied_residual():
    """Same seeds, same actions: the wrapped reward is the env's minus w mean_i a_i^2 of the
    applied (clipped) residual action, including the step that ends an episode."""
    from quad_gym.train.vec_env import QuadSB3VecEnv, ResidualPenaltyWrapper

    kw = dict(task="hover", action_mode="residual", residual_scale=0.05, episode_length=0.05, wind="moderate_turbulence")
    plain, wrapped = QuadSB3VecEnv.make(2, **kw), ResidualPenaltyWrapper(QuadSB3VecEnv.make(2, **kw), 0.7)
    plain.seed(4), wrapped.seed(4)
    plain.reset(), wrapped.reset()
    acts = np.array([[0.5, -0.25, 0.0, 2.0], [-1.0, 0.1, 0.2, -0.3]], dtype=np.float32)  # 2.0 is clipped to 1
    applied = np.clip(acts, -1, 1)
    saw_done = False
    for _ in range(8):  # 0.05 s episodes: autoresets happen within these steps
        _, r0, d0, _ = plain.step(acts)
        _, r1, d1, _ = wrapped.step(acts)
        np.testing.assert_array_equal(d0, d1)
        np.testing.assert_allclose(r0 - r1, 0.7 * np.mean(applied ** 2, axis=1), rtol=1e-5, atol=1e-6)
        saw_done |= bool(d0.any())
    assert saw_done
    with pytest.raises(ValueError, match="residual"):
        ResidualPenaltyWrapper(QuadSB3VecEnv.make(1, task="hover"), 0.7)
    with pytest.raises(ValueError, match="residual_penalty"):
        TrainConfig(residual_penalty=0.1)  # needs residual=True
    with pytest.raises(ValueError, match="residual_penalty"):
        TrainConfig(residual=True, residual_penalty=-1.0)
    assert TrainConfig().residual_penalty == 0.0  # off by default: older config.json files load unchanged


def test_a_rates_run_with_its_own_rate_loop_trains_and_validates(tmp_path):
    """The training-time validation flies the policy through the run's own rate loop (a
    custom rate_gain / rate_limits must not trip the task lookup, which validates the env
    settings without the action mode)."""
    pytest.importorskip("stable_baselines3")
    from quad_gym.train.train import train

    cfg = TrainConfig(algo="ppo", total_timesteps=512, num_envs=8, n_steps=32, batch_size=64, n_epochs=1,
                      eval_freq=256, eval_episodes=2, eval_episode_length=0.5, checkpoint_freq=0, tensorboard=False,
                      progress_bar=False, action_mode="rates", action_bias="hover", task="waypoints",
                      env_options={"rate_gain": [15.0, 15.0, 8.0], "rate_limits": [4.5, 4.5, 2.0]},
                      output_dir=str(tmp_path), run_name="rates")
    run = Path(train(cfg, overwrite=True))
    rows = (run / "evaluations.csv").read_text().strip().splitlines()
    assert len(rows) >= 3  # header, step 0 and at least one later evaluation
