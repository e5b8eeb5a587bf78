"""Per-task env IDs (issue 29 item 5): ``QuadAGDI-Hover-v0`` & co. beside ``QuadAGDI-v0``, each with
``max_episode_steps`` in its spec, so Gymnasium's spec-reading wrappers work on them."""

import pickle

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.wrappers import TimeAwareObservation

import quad_gym  # noqa: F401  (registers the IDs)
from quad_gym.envs import DEFAULT_CONTROL_RATE, TASK_IDS
from quad_gym.tasks import make_task

HOVER = "QuadAGDI-Hover-v0"


def test_every_task_has_an_id_with_its_episode_length_in_steps():
    assert set(TASK_IDS.values()) == {"hover", "waypoints", "helix", "random"}
    for env_id, task in TASK_IDS.items():
        spec = gym.spec(env_id)
        assert spec.kwargs == {"task": task}
        assert spec.max_episode_steps == round(make_task(task).duration * DEFAULT_CONTROL_RATE)
    assert gym.spec(HOVER).max_episode_steps == 1000 and gym.spec("QuadAGDI-Helix-v0").max_episode_steps == 10_000
    assert gym.spec("QuadAGDI-Waypoints-v0").max_episode_steps == 3175


def test_the_general_id_is_unchanged():
    spec = gym.spec("QuadAGDI-v0")
    assert spec.max_episode_steps is None and spec.kwargs == {}
    assert spec.entry_point == "quad_gym.envs.quad_env:QuadAGDIEnv"


def test_a_per_task_id_flies_the_same_episode_as_the_general_id_with_that_task():
    a = gym.make(HOVER, wind="gusts")
    b = gym.make("QuadAGDI-v0", task="hover", wind="gusts")
    oa, _ = a.reset(seed=7)
    ob, _ = b.reset(seed=7)
    np.testing.assert_array_equal(oa, ob)
    act = np.full(4, 0.384, dtype=np.float32)
    for _ in range(50):
        ra, rb = a.step(act), b.step(act)
        np.testing.assert_array_equal(ra[0], rb[0])
        assert ra[1:4] == rb[1:4]


@pytest.mark.parametrize("task", ["helix", "random", object()])
def test_a_conflicting_task_is_an_error_naming_the_id(task):
    with pytest.raises(ValueError, match=r"QuadAGDI-Hover-v0 flies task 'hover'"):
        gym.make(HOVER, task=task)
    with pytest.raises(ValueError, match=r"QuadAGDI-Hover-v0 flies task 'hover'"):
        gym.make_vec(HOVER, num_envs=2, vectorization_mode="vector_entry_point", task=task)


def test_repeating_the_task_is_allowed_by_name_or_spec():
    assert gym.make(HOVER, task="hover").unwrapped.config.task.name == "hover"
    assert gym.make(HOVER, task=make_task("hover")).unwrapped.config.task.name == "hover"


def test_time_limit_ends_the_episode_at_the_step_the_env_would():
    env = gym.make(HOVER, wind="none", randomize="none")
    assert env.spec.max_episode_steps == 1000
    env.reset(seed=0)
    hover = np.full(4, 0.384, dtype=np.float32)
    for k in range(1, 1001):  # noqa: B007 - k is checked after the loop
        _, _, terminated, truncated, info = env.step(hover)
        assert not terminated
        if truncated:
            break
    assert k == 1000 and info["time"] == pytest.approx(10.0)


def test_time_aware_observation_reads_the_spec():
    env = TimeAwareObservation(gym.make(HOVER))
    obs, _ = env.reset(seed=0)
    assert obs.shape == (env.unwrapped.observation_space.shape[0] + 1,) and obs[-1] == 0
    obs, *_ = env.step(env.action_space.sample())
    assert obs[-1] == 1  # the step count, up to spec.max_episode_steps
    with pytest.raises(ValueError):  # what the issue saw on the general ID (no max_episode_steps)
        TimeAwareObservation(gym.make("QuadAGDI-v0"))


def test_vector_entry_point_honours_the_registered_max_episode_steps():
    env = gym.make_vec("QuadAGDI-Random-v0", num_envs=2, vectorization_mode="vector_entry_point")
    assert env.unwrapped.max_episode_steps == 2000 and env.unwrapped.config.task.name == "random"
    env.reset(seed=1)
    env.close()


def test_per_task_envs_pickle_and_remake_from_their_spec():
    env = gym.make("QuadAGDI-Waypoints-v0")
    env.reset(seed=3)
    twin = pickle.loads(pickle.dumps(env))
    a = np.zeros(4, dtype=np.float32)
    np.testing.assert_array_equal(env.step(a)[0], twin.step(a)[0])
    again = gym.make(env.spec)
    assert again.spec.max_episode_steps == 3175 and again.unwrapped.config.task.name == "waypoints"
    from gymnasium.envs.registration import EnvSpec

    assert gym.make(EnvSpec.from_json(env.spec.to_json())).unwrapped.config.task.name == "waypoints"


def test_params_true_is_the_one_key_in_both_envs_and_params_its_alias():
    from quad_gym.envs import QuadAGDIVectorEnv
    from quad_gym.vehicle import PARAM_NAMES

    single = gym.make("QuadAGDI-v0", randomize="uniform15")
    _, info = single.reset(seed=11)
    vec = QuadAGDIVectorEnv(2, randomize="uniform15")
    _, infos = vec.reset(seed=[11, 12])
    np.testing.assert_array_equal(info["params_true"], infos["params_true"][0])
    assert infos["_params_true"].all()
    assert info["params"]["true"] == dict(zip(PARAM_NAMES, info["params_true"].tolist()))
    assert "params" not in infos


def test_the_compiled_kernel_entry_steps_exactly_as_the_dispatcher():
    fast, slow = gym.make("QuadAGDI-v0", wind="paper"), gym.make("QuadAGDI-v0", wind="paper")
    fast.reset(seed=4)
    slow.reset(seed=4)
    acts = np.random.default_rng(0).uniform(-1, 1, (300, 4)).astype(np.float32)
    for k, a in enumerate(acts):
        if k == 1:
            assert fast.unwrapped._kernel  # found at the first step
            slow.unwrapped._kernel = False  # the dispatcher, through QuadBatch.step
        rf, rs = fast.step(a), slow.step(a)
        np.testing.assert_array_equal(rf[0], rs[0])
        assert rf[1:4] == rs[1:4]
        np.testing.assert_array_equal(rf[4]["position"], rs[4]["position"])
        if rf[2] or rf[3]:
            break
    with pytest.raises(ValueError, match="finite"):
        fast.step(np.array([np.nan, 0, 0, 0], dtype=np.float32))
    twin = pickle.loads(pickle.dumps(fast))
    assert twin.unwrapped._kernel is None
    np.testing.assert_array_equal(twin.step(acts[0])[0], fast.step(acts[0])[0])
