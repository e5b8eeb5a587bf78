"""Compiling across processes (quad_gym._parallel_compile): a kernel compiles once however many
processes need it, a helper compiles an env's later kernels beside its first, and neither changes
a bit of what the env flies."""

import hashlib
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from quad_gym import _parallel_compile as PC
from quad_gym.envs import kernel

ROOT = Path(__file__).resolve().parents[1]

def _flight_digest(steps: int = 40) -> str:
    env = gym.make("QuadAGDI-v0")
    obs, _ = env.reset(seed=5)
    h = hashlib.sha256(obs.tobytes())
    for k in range(steps):
        obs, reward, *_ = env.step(np.full(4, 0.38 + 0.01 * np.sin(0.3 * k), dtype=np.float32))
        h.update(obs.tobytes())
        h.update(np.float64(reward).tobytes())
    return h.hexdigest()


_SCRIPT = textwrap.dedent("""
    import json, sys
    sys.path.insert(0, {tests!r})
    from numba.core import event
    import quad_gym
    from quad_gym import _parallel_compile as PC

    compiled = []

    class Record(event.Listener):
        def on_start(self, ev):
            d = ev.data["dispatcher"]
            name = f"{{d.py_func.__module__}}.{{d.py_func.__qualname__}}{{ev.data.get('args')}}"
            compiled.append([name, PC.lock_path(d) is not None])

        def on_end(self, ev):
            pass

    event.register("numba:compile", Record())
    from test_parallel_compile import _flight_digest
    print(json.dumps({{"compiled": compiled, "digest": _flight_digest()}}))
""")


def _start_flight(cache: Path, ahead: bool) -> subprocess.Popen:
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache), QUAD_GYM_COMPILE_AHEAD="1" if ahead else "0")
    script = _SCRIPT.format(tests=str(ROOT / "tests"))
    return subprocess.Popen([sys.executable, "-c", script], cwd=ROOT, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def _finish(process: subprocess.Popen) -> dict:
    out, err = process.communicate(timeout=600)
    assert process.returncode == 0, err[-3000:]
    return {**json.loads(out.strip().splitlines()[-1]), "stderr": err.splitlines()}


def _default_env_kernels(env):
    """The (module, name, key, args) of the default env's reset and step kernels."""
    b = env.unwrapped.batch
    d = b._draws
    reset_args = (np.zeros(1, dtype=np.int64), tuple(a[:1] for a in d), b._no_overrides, *b._args, b.hover_action)
    return [("quad_gym.envs.kernel", "START_EPISODES", False, reset_args),
            ("quad_gym.envs.kernel", "STEP_KERNELS", b.kernel_case, (*b._args, np.zeros((1, 4))))]


def test_the_compile_estimate_is_the_sum_alone_and_the_longer_of_the_longest_and_0_65_of_it_with_the_helper():
    default, ekf = ["start_episodes", "step_kernel"], ["start_episodes", "estimator_reset", "step_kernel",
                                                       "estimator_step"]
    assert PC.compile_seconds(default, helper=False) == 22.0
    assert PC.compile_seconds(default, helper=True) == pytest.approx(0.65 * 22.0)  # 14.3: "about 15 s"
    assert PC.compile_seconds(ekf, helper=False) == 42.0
    assert PC.compile_seconds(ekf, helper=True) == pytest.approx(0.65 * 42.0)  # 27.3 (measured 27 s)
    # the estimator alone (the physics cached): the helper compiles its step while this process its reset
    assert PC.compile_seconds(["estimator_reset", "estimator_step"], helper=True) == 18.0
    assert PC.compile_seconds(["imu_series"], helper=True) == 2.0  # not an env kernel


def test_an_env_whose_kernels_are_cached_starts_no_helper(monkeypatch):
    monkeypatch.setenv(PC.SWITCH, "1")  # (the test session turns it off: conftest.py)
    env = gym.make("QuadAGDI-v0")
    env.reset(seed=0)
    env.step(np.zeros(4, dtype=np.float32))
    kernels = _default_env_kernels(env)
    for module, name, key, args in kernels:
        dispatcher = PC._find(module, name, key)
        assert PC.is_cached(dispatcher, PC.signature(dispatcher, args))
    assert PC.compile_ahead(kernels) == ()
    # Integer actions: a signature nothing compiles, so not cached.
    module, name, key, args = kernels[1]
    step = kernel.STEP_KERNELS[key]
    odd = (*args[:-1], np.zeros((1, 4), dtype=np.int64))
    assert not PC.is_cached(step, PC.signature(step, odd))


def test_the_switch_starts_no_helper_even_for_kernels_nobody_compiled(monkeypatch):
    env = gym.make("QuadAGDI-v0")
    env.reset(seed=0)
    module, name, key, args = _default_env_kernels(env)[1]
    odd = [(module, name, key, (*args[:-1], np.zeros((1, 4), dtype=dt))) for dt in (np.int64, np.int32)]
    monkeypatch.setenv(PC.SWITCH, "0")
    assert not PC.enabled()
    helpers = len(PC._helpers)
    assert PC.compile_ahead(odd) == ()
    assert len(PC._helpers) == helpers


_TRY_LOCK = "import fcntl, os, sys; fd = os.open(sys.argv[1], os.O_WRONLY)\n" \
            "try:\n    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB); print('free')\n" \
            "except BlockingIOError:\n    print('held')\n"


def _seen_from_another_process(path) -> str:
    return subprocess.run([sys.executable, "-c", _TRY_LOCK, str(path)], capture_output=True, text=True,
                          check=True).stdout.strip()


def test_the_compile_lock_is_exclusive_across_processes_and_reentrant_within_one(tmp_path):
    path = str(tmp_path / "kernel.nbi.lock")
    assert PC._acquire(path)
    assert PC._acquire(path, wait=False)  # a kernel's callee of the same function: no self-deadlock
    assert _seen_from_another_process(path) == "held"
    PC._release(path)
    assert _seen_from_another_process(path) == "held"  # still one level deep
    PC._release(path)
    assert _seen_from_another_process(path) == "free"
    assert path not in PC._held


def test_a_lock_is_only_taken_for_cached_quad_gym_kernels():
    assert PC.lock_path(kernel.omega_to_rotor_action).endswith(".nbi.lock")
    from numba import njit

    @njit
    def uncached(x):
        return x

    assert PC.lock_path(uncached) is None


@pytest.mark.slow
def test_on_an_empty_cache_a_helper_compiles_the_step_kernel_and_the_env_flies_the_same_bits(tmp_path):
    result = _finish(_start_flight(tmp_path / "cache", ahead=True))
    names = [name for name, _ in result["compiled"]]
    assert any(".start_episodes(" in n for n in names), names
    assert not any(".step_kernel(" in n for n in names), names  # the helper's, loaded from the cache
    assert result["digest"] == _flight_digest()  # this process's kernels, compiled however the cache had them
    # one line first, naming the env's kernels and their estimate with the helper
    notices = [line for line in result["stderr"] if line.startswith("quad_gym: compiling numba kernels")]
    assert notices == ["quad_gym: compiling numba kernels (start_episodes, step_kernel, ...) for this machine, once "
                       "(later runs load them from the cache); the first env step takes about 15 s"], result["stderr"]


@pytest.mark.slow
def test_two_processes_starting_together_compile_each_cached_kernel_once(tmp_path):
    cache = tmp_path / "cache"
    first, second = (_start_flight(cache, ahead=False) for _ in range(2))
    a, b = _finish(first), _finish(second)
    # (a function compiles once per signature: each name carries its argument types)
    cached_a = [name for name, locked in a["compiled"] if locked]
    cached_b = [name for name, locked in b["compiled"] if locked]
    assert any(".step_kernel(" in n for n in cached_a + cached_b)
    assert len(set(cached_a) | set(cached_b)) == len(cached_a) + len(cached_b), (cached_a, cached_b)
    assert a["digest"] == b["digest"] == _flight_digest()
