"""``quad-gym record`` (bench/record.py): a video of any entrant on any scenario, named errors first."""

import importlib.util

import numpy as np
import pytest

from quad_gym import cli
from quad_gym.bench import record as R

pytest.importorskip("PIL")


def _err(capsys):
    return capsys.readouterr().err.strip()


@pytest.mark.parametrize("argv, words", [
    (["no_such_controller", "--out", "x.gif"], "unknown entrant 'no_such_controller'"),
    (["agdi", "--scenario", "loop", "--out", "x.gif"], "unknown scenario 'loop'"),
    (["agdi", "--out", "x.avi"], "cannot write a '.avi' file; allowed: .gif, .mp4"),
    (["agdi", "--out", "/no/such/folder/x.gif"], "folder /no/such/folder does not exist"),
])
def test_bad_arguments_are_one_named_line_and_write_nothing(argv, words, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert cli.main(["record", *argv]) == 2
    err = _err(capsys)
    assert err.startswith("quad-gym record: error: ") and words in err and len(err.splitlines()) == 1
    assert not list(tmp_path.iterdir())


def test_no_entrant_is_a_one_line_usage_error(capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["record"])
    err = _err(capsys)
    assert e.value.code == 2 and len(err.splitlines()) == 1
    assert err.startswith("quad-gym record: error: the following arguments are required: ENTRANT")


def test_a_missing_video_backend_names_the_extra(monkeypatch, capsys, tmp_path):
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name.startswith("imageio") else real(name, *a))
    assert cli.main(["record", "agdi", "--out", str(tmp_path / "a.mp4")]) == 2
    err = _err(capsys)
    assert "writing .mp4 needs imageio, imageio_ffmpeg: pip install 'quad_gym[video]'" in err
    assert len(err.splitlines()) == 1 and not list(tmp_path.iterdir())


def test_a_controller_gif_has_one_frame_per_every_steps(tmp_path):
    from PIL import Image

    out = tmp_path / "agdi.gif"
    res = R.record("agdi", "hover_gusts", out, seconds=0.5, every=5)
    assert res["frames"] == 10 and res["seed"] == 3_000_000_000  # the bench's episode 0
    with Image.open(out) as im:
        assert im.n_frames == 10 and im.size == (480, 240) and im.info["duration"] == 50


def test_a_controller_flies_its_own_episode_as_the_zero_residual():
    from quad_gym.baselines.rollout import rollout

    label, kw, act = R.resolve_entrant("pid")
    import gymnasium as gym

    env = gym.make("QuadAGDI-v0", task="hover", wind="gusts", randomize="none", episode_length=0.3, **kw)
    obs, info = env.reset(seed=5)
    pos = [info["position"].copy()]
    while True:
        obs, _, term, trunc, info = env.step(act(obs))
        pos.append(info["position"].copy())
        if term or trunc:
            break
    r = rollout("pid", num_envs=1, seed=[5], task="hover", wind="gusts", randomize="none", episode_length=0.3)
    flown = r.episode(0)["measured"][:, 0:3]  # measured == true without sensors
    np.testing.assert_allclose(np.array(pos)[: len(flown)], flown, rtol=0, atol=1e-12)


def test_a_shipped_set_run_resolves_and_flies(tmp_path):
    pytest.importorskip("safetensors")
    from quad_gym.bench.plan import discover_policies
    from quad_gym.train.inference.sets import is_set, load_set

    sets = [(p, n) for p, n in discover_policies() if is_set(p)]
    if not sets:
        pytest.fail("no shipped policy set found under train/policies")
    path, name = sets[0]
    run = load_set(path)[0][1]
    label, kw, act = R.resolve_entrant(f"{name}.{run}")
    assert "action_mode" in kw
    res = R.record(f"{name}.{run}", "hover_gusts", tmp_path / "p.gif", seconds=0.2, every=10)
    assert res["frames"] == 2 and res["bytes"] > 0
