"""The vector env's ``threads`` (quad_gym.envs.env_threads): the step kernel and the estimator over
env ranges side by side give every env exactly its one-thread episode."""

import gymnasium as gym
import numpy as np
import pytest

import quad_gym  # noqa: F401
from quad_gym.envs import kernel
from quad_gym.envs.env_threads import LANES, MIN_ENVS_PER_THREAD, check_threads, env_ranges
from quad_gym.envs.vector_env import QuadAGDIVectorEnv
from quad_gym.estimator import ESTIMATOR_STEPS

N = 2 * MIN_ENVS_PER_THREAD + 40  # two ranges, the second with a short SIMD block


@pytest.mark.parametrize("n", [1, 15, 255, 256, 511, 512, 513, 1000, 4096, 4100])
@pytest.mark.parametrize("threads", [1, 2, 3, 8])
def test_ranges_cover_the_envs_in_whole_blocks(n, threads):
    ranges = env_ranges(n, threads)
    assert ranges[0][0] == 0 and ranges[-1][1] == n
    assert all(hi == lo2 for (_, hi), (lo2, _) in zip(ranges, ranges[1:]))  # contiguous, in order
    assert all(hi % LANES == 0 for _, hi in ranges[:-1])  # no SIMD block split between threads
    assert len(ranges) <= threads
    if len(ranges) > 1:
        assert min(hi - lo for lo, hi in ranges) >= MIN_ENVS_PER_THREAD - LANES
    else:
        assert n < 2 * MIN_ENVS_PER_THREAD or threads == 1
    sizes = [hi - lo for lo, hi in ranges]
    assert max(sizes) - min(sizes) <= LANES + n % LANES  # nearly equal shares


def _episodes(threads, steps=40, **kw):
    env = QuadAGDIVectorEnv(num_envs=N, threads=threads, autoreset_mode="SameStep", **kw)
    obs, _ = env.reset(seed=11)
    rng = np.random.default_rng(3)
    out, ended = [obs.copy()], 0
    for _ in range(steps):
        obs, r, term, trunc, info = env.step(rng.uniform(-1.0, 1.0, (N, 4)).astype(np.float32))
        out += [obs.copy(), r.copy(), term.copy(), trunc.copy(), info["position"].copy()]
        if "estimate" in info:
            out.append(info["estimate"].copy())
        ended += int(np.count_nonzero(term | trunc))
    return out, ended, env


@pytest.mark.parametrize("kw", [
    {},
    {"sensors": "mocap", "latency": {"measurement": 0.016, "actuation": 0.004}, "estimator": "ekf",
     "wind": "paper", "randomize": "uniform15"},
], ids=["defaults", "ekf_latency"])
def test_two_threads_give_every_env_its_one_thread_episode_bit_for_bit(kw):
    one, ended, env1 = _episodes(1, **kw)
    two, _, env2 = _episodes(2, **kw)
    assert env2.unwrapped.batch._threads.parallel and not env1.unwrapped.batch._threads.parallel
    if "estimator" in kw:
        assert env2.unwrapped.batch.estimator._threads.parallel
    for a, b in zip(one, two, strict=True):
        assert np.array_equal(a, b, equal_nan=True)
    assert np.array_equal(env1.unwrapped.batch.state, env2.unwrapped.batch.state)
    assert ended > 0  # random actions: episodes end and autoreset inside the run


def test_a_non_finite_action_moves_no_range():
    env = QuadAGDIVectorEnv(num_envs=N, threads=2)
    env.reset(seed=0)
    b = env.unwrapped.batch
    before = {k: getattr(b, k).copy() for k in ("state", "t", "steps", "obs", "info")}
    a = np.full((N, 4), 0.384, dtype=np.float32)
    a[N - 3, 2] = np.nan  # in the second range
    with pytest.raises(ValueError, match=rf"actions\[{N - 3}\]"):
        env.step(a)
    for k, v in before.items():
        assert np.array_equal(getattr(b, k), v), k


def test_the_kernels_release_the_gil():
    for step in (*kernel.STEP_KERNELS.values(), *ESTIMATOR_STEPS.values()):
        assert step.targetoptions.get("nogil") is True


def test_make_vec_passes_threads_and_bad_counts_are_named():
    env = gym.make_vec("QuadAGDI-v0", num_envs=N, vectorization_mode="vector_entry_point", threads=2)
    assert env.unwrapped.threads == 2
    for bad in (0, 65, 1.5, True, "2", None):
        with pytest.raises(ValueError, match=r"threads must be an integer in \[1, 64\]"):
            check_threads(bad)
        with pytest.raises(ValueError, match="threads"):
            QuadAGDIVectorEnv(num_envs=4, threads=bad)


@pytest.mark.parametrize("how", ["deepcopy", "pickle"])
def test_a_copied_threaded_env_steps_its_own_arrays(how):
    import copy
    import pickle

    kw = {"sensors": "mocap", "latency": {"measurement": 0.016, "actuation": 0.004}, "estimator": "ekf"}
    env = QuadAGDIVectorEnv(num_envs=N, threads=2, **kw)
    env.reset(seed=5)
    twin = copy.deepcopy(env) if how == "deepcopy" else pickle.loads(pickle.dumps(env))
    rng = np.random.default_rng(8)
    for _ in range(10):
        a = rng.uniform(-1.0, 1.0, (N, 4)).astype(np.float32)
        o1, o2 = env.step(a)[0], twin.step(a)[0]
        assert np.array_equal(o1, o2)
    b1, b2 = env.unwrapped.batch, twin.unwrapped.batch
    assert np.array_equal(b1.state, b2.state) and b1.state is not b2.state
    assert np.array_equal(b1.estimator.arrays.cov, b2.estimator.arrays.cov)
    assert b2.steps[0] == 10  # the copy's own arrays moved, through its rebuilt views
