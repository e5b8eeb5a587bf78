"""Rendering: frames at the control rate, bounded path memory, Pillow optional."""

import pickle
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest

import quad_gym  # noqa: F401

pytest.importorskip("PIL")


@pytest.mark.parametrize("control_rate, fps", [(100.0, 100), (50.0, 50), (250.0, 250)])
def test_render_fps_is_the_control_rate_per_instance(control_rate, fps):
    env = gym.make("QuadAGDI-v0", control_rate=control_rate, render_mode="rgb_array")
    assert env.metadata["render_fps"] == fps
    assert gym.make("QuadAGDI-v0").metadata["render_fps"] == 100  # another instance keeps its own


def test_the_drawn_path_is_capped_and_frames_keep_their_size():
    env = gym.make("QuadAGDI-v0", task="helix", action_mode="residual",  # zero residual: AGDI flies
                   render_mode="rgb_array", episode_length=30.0)
    env.reset(seed=0)
    renderer = env.unwrapped._renderer
    buffers = (renderer._path, renderer._ref_path)
    first = env.render()
    positions = []
    for _ in range(800):
        _, _, term, trunc, info = env.step(np.zeros(4))
        positions.append(info["position"])
        assert not (term or trunc)
    frame = env.render()
    assert frame.shape == first.shape == (480, 960, 3) and frame.dtype == np.uint8
    path, ref = renderer.paths()
    assert len(path) == len(ref) == renderer.history == 600
    assert np.array_equal(path, np.array(positions[-600:]))  # the last 600 steps, oldest first
    assert renderer._path is buffers[0] and renderer._ref_path is buffers[1]  # no growth
    env.reset(seed=1)
    assert len(renderer.paths()[0]) == 1


def test_a_rendering_env_pickles_and_draws_the_same_frame():
    env = gym.make("QuadAGDI-v0", render_mode="rgb_array")
    env.reset(seed=0)
    for _ in range(5):
        env.step(np.zeros(4))
    twin = pickle.loads(pickle.dumps(env))
    assert np.array_equal(env.render(), twin.render())


@pytest.mark.slow
def test_quad_gym_imports_without_pillow_and_rendering_says_what_to_install():
    code = (
        "import sys; sys.modules['PIL'] = None\n"
        "import gymnasium as gym, quad_gym\n"
        "env = gym.make('QuadAGDI-v0'); env.reset(seed=0)\n"
        "try:\n"
        "    gym.make('QuadAGDI-v0', render_mode='rgb_array')\n"
        "except ImportError as e:\n"
        "    print('ImportError:', e)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "quad_gym[render]" in out.stdout
