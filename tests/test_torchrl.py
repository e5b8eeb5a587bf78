"""TorchRL clients (tested with torchrl 0.15.0, tensordict 0.15.7 on torch 2.13.0)."""

import multiprocessing

import gymnasium as gym
import numpy as np
import pytest

import quad_gym  # noqa: F401
from quad_gym.envs.layout import REASONS
from quad_gym.envs.numeric_info import NumericInfo

_start_method = multiprocessing.get_start_method(allow_none=True)
torchrl_gym = pytest.importorskip("torchrl.envs.libs.gym")
# Importing torchrl sets the 'spawn' start method process-wide (at collection, for every
# test): spawned AsyncVectorEnv workers elsewhere in the suite then miss QuadAGDI-v0.
multiprocessing.set_start_method(_start_method, force=True)


def _native(n, mode="SameStep"):
    return gym.make_vec("QuadAGDI-v0", num_envs=n, vectorization_mode="vector_entry_point", autoreset_mode=mode)


def test_numeric_info_keeps_the_numeric_twins_of_what_it_drops():
    env = _native(3)
    _, infos = env.reset(seed=0)
    _, numeric = NumericInfo(_native(3)).reset(seed=0)
    assert set(numeric) == set(infos) - {"reference", "_reference", "termination", "_termination"}
    assert np.array_equal(numeric["reference_vector"], infos["reference_vector"])
    assert [REASONS[c] for c in numeric["termination_code"]] == list(infos["termination"])


def test_torchrl_gym_wrapper_rolls_out_the_native_vector_env():
    env = torchrl_gym.GymWrapper(NumericInfo(_native(4)))
    td = env.rollout(50, break_when_any_done=False)
    assert td.batch_size == (4, 50)
    assert np.isfinite(td["next", "reward"].numpy()).all()
    # the info schema rides along: position is the first block of the true state
    assert td["next", "position"].shape == (4, 50, 3)
