"""``quad-gym sweep`` (train/sweep.py): space validation, Ray connect timeout, a tiny local Ray Tune sweep."""

import csv
import json
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("stable_baselines3")
pytest.importorskip("ray.tune")

from quad_gym.train.config import TrainConfig  # noqa: E402
from quad_gym.train.sweep import connect_ray, main, parse_space, trial_name, validate_space  # noqa: E402

pytestmark = pytest.mark.slow  # trains, runs Ray or spawns Pythons: the slow tier

ROOT = Path(__file__).resolve().parents[1]
TINY = dict(task="hover", wind="none", randomize="none", initial_noise=0.2, episode_length=0.5,
            total_timesteps=128, num_envs=4, n_steps=32, batch_size=64, n_epochs=1, eval_freq=128,
            eval_episodes=2, checkpoint_freq=0, progress_bar=False, tensorboard=False, net_arch=[8])


def test_space_errors_name_the_field_and_value():
    base = TrainConfig()
    with pytest.raises(ValueError, match="unknown TrainConfig field 'gama'"):
        validate_space(base, parse_space(grid=["gama=[0.9]"]))
    with pytest.raises(ValueError, match=r"invalid value gamma=1\.5 .*TrainConfig\.gamma"):
        validate_space(base, parse_space(grid=["gamma=[0.9,1.5]"]))
    with pytest.raises(ValueError, match="residual_scale=-1"):
        validate_space(base, parse_space(uniform=["residual_scale=[-1,0.1]"]))
    with pytest.raises(ValueError, match="'seed' cannot be swept"):
        validate_space(base, parse_space(grid=["seed=[1,2]"]))
    with pytest.raises(ValueError, match="--uniform lr"):
        parse_space(uniform=["lr=[0.1]"])
    with pytest.raises(ValueError, match="--grid gamma: VALUES must be a non-empty JSON list"):
        parse_space(grid=["gamma=0.9"])
    with pytest.raises(ValueError, match="given twice"):
        parse_space(grid=["gamma=[0.9]"], choice=["gamma=[0.8]"])
    assert trial_name({"seed": 0, "net_arch": [64, 64], "gamma": 0.97}) == "gamma-0.97__net_arch-64_64__seed-0"


def test_cli_errors_are_one_line(capsys):
    assert main(["--grid", "nope=[1]"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "nope" in err
    assert main(["--seeds", "0", "--grid", "gamma=[0.9]"]) == 2
    assert "--seeds" in capsys.readouterr().err


def test_unreachable_ray_address_times_out_with_a_clear_error():
    t0 = time.monotonic()
    with pytest.raises(ConnectionError, match=r"--ray-address 127\.0\.0\.1:1: no Ray cluster answered within 2 s"):
        connect_ray("127.0.0.1:1", 2.0, None, ".")  # refused: the TCP check fails at once
    assert time.monotonic() - t0 < 5
    with pytest.raises(ValueError, match="--ray-address"):
        connect_ray("not an address", 1.0, None, ".")


def test_ray_address_that_accepts_but_never_answers_does_not_hang():
    # A socket that accepts TCP connections and never speaks: ray.init would wait forever.
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(8)
    port = srv.getsockname()[1]
    try:
        t0 = time.monotonic()
        p = subprocess.run([sys.executable, "-m", "quad_gym.train.sweep", "--ray-address", f"127.0.0.1:{port}",
                            "--connect-timeout", "2", "--grid", "gamma=[0.9]"], capture_output=True, text=True,
                           timeout=120, cwd=ROOT)
        assert p.returncode == 2
        assert f"error: --ray-address 127.0.0.1:{port}: the Ray cluster did not connect within 2 s" in p.stderr
        assert time.monotonic() - t0 < 60
    finally:
        srv.close()


@pytest.mark.slow
def test_tiny_local_sweep_writes_run_folders_and_resumes(tmp_path):
    cfg = tmp_path / "base.json"
    cfg.write_text(json.dumps(TINY))
    args = ["--config", str(cfg), "--grid", "gamma=[0.95,0.99]", "--seeds", "1", "--output", str(tmp_path),
            "--name", "s", "--max-concurrent", "2"]
    assert main(args) == 0
    d = tmp_path / "s"
    runs = sorted(p.name for p in d.iterdir() if (p / "config.json").exists())
    assert runs == ["gamma-0.95__seed-0", "gamma-0.99__seed-0"]
    assert TrainConfig.from_dict(json.loads((d / runs[0] / "config.json").read_text())).gamma == 0.95
    rows = list(csv.DictReader(open(d / "sweep.csv")))
    assert len(rows) == 2 and all(r["status"] == "completed" and float(r["val_position_rmse"]) > 0 for r in rows)
    assert len(list(csv.DictReader(open(d / "sweep_summary.csv")))) == 2
    stamp = (d / runs[0] / "policy.safetensors").stat().st_mtime_ns
    assert main(args) == 0  # resumed: finished trials are not trained again
    assert (d / runs[0] / "policy.safetensors").stat().st_mtime_ns == stamp
