"""Shared fixtures for the tests, the numba warm-up and the fast tier's time guard.

Tiers: a plain ``python -m pytest`` runs the fast tier (``addopts = -m "not slow"`` in
``pyproject.toml``); ``python -m pytest -m slow`` the rest (training, Ray, subprocess
benches, the no-borrow build, anything over the limit below on a warm cache). ``.ci/run``
runs both.

* :func:`numba_warm_up` (session, autouse) builds the kernels the tests fly, once, before
  the first test, and prints what it compiled and how long it took; no unit test pays it.
* :func:`pytest_runtest_makereport` fails an unmarked test whose call phase takes more than
  ``FAST_TEST_LIMIT_S`` (2 s, CPU time; ``QUAD_GYM_FAST_TEST_LIMIT_S`` overrides it): mark
  it ``@pytest.mark.slow`` or make it faster. Kernels a test compiled itself (the warm-up
  missed them) are listed at the end of the run.
"""

import gc
import os
import time

import numpy as np
import pytest

FAST_TEST_LIMIT_S = float(os.environ.get("QUAD_GYM_FAST_TEST_LIMIT_S", "2"))


class _CompileLog:
    """Top-level numba compilations (the kernel's qualified name, seconds), as numba
    reports them (``numba.core.event``); a nested compilation belongs to its caller."""

    def __init__(self):
        from numba.core import event

        self.events = []  # (test node id or None for the warm-up, kernel, seconds)
        self.where = None
        self.summary = ""  # the warm-up's line
        self._depth = 0
        self._t0 = 0.0
        log = self

        class Listener(event.Listener):
            def on_start(self, ev):
                log._depth += 1
                if log._depth == 1:
                    log._t0 = time.perf_counter()

            def on_end(self, ev):
                log._depth -= 1
                if log._depth == 0:
                    dispatcher = ev.data["dispatcher"]
                    name = f"{dispatcher.py_func.__module__}.{dispatcher.py_func.__qualname__}"
                    log.events.append((log.where, name, time.perf_counter() - log._t0))

        event.register("numba:compile", Listener())


_compile_log = None


def _warm_up_kernels():
    """Fly what the fast tier flies, briefly: the single and vector env (their step and
    reset kernels, with and without latency and sensors, the random task's draws), every
    registered controller through the rollout (its kernel, the rollout's and the metric
    stream's), and the kernels unit tests call directly (dynamics, mixer, tasks, wind,
    observation, the float64 policy actor)."""
    import importlib.metadata

    import gymnasium as gym

    import quad_gym
    from quad_gym import dynamics, mixer, tasks, wind

    # The first scan of the installed distributions' metadata (entry points) reads every
    # dist-info of a fresh venv from disk: seconds, paid here rather than by a plugin test.
    importlib.metadata.entry_points()
    from quad_gym.baselines import rollout as R
    from quad_gym.envs import kernel
    from quad_gym.envs import layout as L
    from quad_gym.metrics import MetricStream

    env = gym.make("QuadAGDI-v0", task="random")
    env.reset(seed=0)
    env.step(env.action_space.sample())
    venv = gym.make_vec("QuadAGDI-v0", num_envs=3, vectorization_mode="vector_entry_point",
                        latency=0.02, sensors="onboard", wind="moderate_turbulence")
    venv.reset(seed=0)
    venv.step(np.zeros((3, 4), dtype=np.float32))
    ekf = gym.make_vec("QuadAGDI-v0", num_envs=2, vectorization_mode="vector_entry_point", sensors="mocap",
                       latency=0.02, estimator="ekf")  # the estimator's kernels (quad_gym.estimator)
    ekf.reset(seed=0)
    ekf.step(np.zeros((2, 4), dtype=np.float32))
    from quad_gym.sensors import IMU_PRESETS, imu_series

    still = np.zeros((2, 3))
    imu_series(IMU_PRESETS["bmi088"].to_array(), np.uint64(0), 0.01, 9.81, still, np.array([[1.0, 0, 0, 0]] * 2),
               still, np.empty((1, 9)), np.empty((1, 6)))
    for name in R.controller_names():
        R.rollout(name, num_envs=2, seed=0, episode_length=0.05)
        R.rollout(name, num_envs=2, seed=0, episode_length=0.05, record=False)
    short = {"task": "hover", "wind": "gusts", "randomize": "none", "vehicle": "crazyflie2", "episode_length": 0.05}
    for name in ("agdi", "se3"):
        R.run_episodes(name, short, [0, 1], streaming=True)
    R.policy_rollout(lambda obs: np.zeros((obs.shape[0], 4)), [0], {"episode_length": 0.05, "action_mode": "rates"})
    vehicle = quad_gym.X4_FLYER
    p = vehicle.to_array()
    state = dynamics.make_state(position=(0, 0, 1), rotors=(vehicle.hover_omega,) * 4)
    dynamics.simulate(state[None].copy(), np.full((1, 4), vehicle.hover_omega), np.zeros((1, 3)), p[None], 0.002, 1,
                      np.zeros(1, dtype=np.bool_))
    dynamics.derivative(state, np.full(4, vehicle.hover_omega), np.zeros(3), p)
    dynamics.states_to_measured(state[None].copy(), np.empty((1, 12)))
    mixer.mix(np.zeros((1, 4)), p[None], np.empty((1, 4)), np.zeros(1, dtype=np.bool_))
    mixer.mix_numpy(np.zeros(4), p)  # (its parameters are a read-only view: another signature)
    stream = MetricStream(2, 0.01, (np.full(2, 100.0), np.full(2, 1200.0)), np.full(2, 600.0), np.full(2, 9.81),
                          block=64, skip=0.5, steady_after=0.2, bound=2.0)
    xyz = np.zeros((1, 2, 3))  # rows of (T, N, .) series, as the tests feed it
    stream.add_row(0, np.ones((1, 2), dtype=np.bool_)[0], xyz[0], np.zeros((1, 2, 12))[0], xyz[0], xyz[0],
                   np.full((1, 2, 4), 600.0)[0], np.zeros((1, 2))[0])
    task = tasks.make_task("helix").sample_params(0)
    tasks.reference_batch(np.stack([task, task]), np.zeros(2), np.empty((2, L.REF_SIZE)))
    wind.wind_series("moderate_turbulence", 0, 0.01, 4)
    b = env.unwrapped.batch
    kernel.observe(b.state[0].copy(), b.task_params[0], 0.0, b.prev_action[0], np.zeros(3), b.limits, True, False,
                   np.zeros(b.obs_size, np.float32), np.zeros(L.INFO_SIZE))
    try:
        from quad_gym.train.inference.actor import mlp_forward
    except ImportError:  # the rl extra is not installed: no policy tests either
        return
    mlp_forward(np.zeros((1, 2)), np.zeros(6), np.array([[0, 2, 2, 1]], dtype=np.int64), np.empty((1, 2)))


@pytest.fixture(scope="session", autouse=True)
def numba_warm_up(request):
    """Compile (or load from the cache) the kernels the tests need, once, and say so."""
    global _compile_log
    if _compile_log is None:
        _compile_log = _CompileLog()
    _compile_log.where = None
    t0 = time.perf_counter()
    _warm_up_kernels()
    gc.collect()
    gc.freeze()  # what the warm-up built stays: later full collections need not walk it
    total = time.perf_counter() - t0
    compiled = [(name, s) for where, name, s in _compile_log.events if where is None]
    spent = sum(s for _, s in compiled)
    detail = ", ".join(f"{name.rsplit('.', 1)[-1]} {s:.1f} s" for name, s in sorted(compiled, key=lambda e: -e[1]))
    line = (f"numba warm-up: {total:.1f} s; compiled {len(compiled)} kernels in {spent:.1f} s"
            + (f" ({detail})" if compiled else " (everything else came from the cache)"))
    _compile_log.summary = line
    reporter = request.config.pluginmanager.get_plugin("terminalreporter")
    capture = request.config.pluginmanager.get_plugin("capturemanager")
    if reporter is not None and capture is not None:
        with capture.global_and_fixture_disabled():
            reporter.write_line(line)
    _compile_log.where = "tests"


def pytest_runtest_logstart(nodeid, location):
    if _compile_log is not None:
        _compile_log.where = nodeid  # compilations from here on belong to this test


def _cpu_seconds() -> float:
    """CPU time of this process and of its children that ended (threads included)."""
    import resource

    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time() + children.ru_utime + children.ru_stime


# CPU seconds the interpreter spent in garbage collection: a full collection walks the whole
# session's heap (numba's compiled kernels, torch once imported) and lands on whichever test
# happens to allocate then, so the guard leaves it out of that test's time.
_gc = {"cpu": 0.0, "start": None}


def _gc_clock(phase, info):
    if phase == "start":
        _gc["start"] = time.process_time()
    elif _gc["start"] is not None:
        _gc["cpu"] += time.process_time() - _gc["start"]
        _gc["start"] = None


gc.callbacks.append(_gc_clock)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_call(item):
    t0, g0 = _cpu_seconds(), _gc["cpu"]
    yield
    item._quad_gym_cpu_s = _cpu_seconds() - t0 - (_gc["cpu"] - g0)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    """The fast tier's guard: an unmarked test whose call phase takes more than
    ``FAST_TEST_LIMIT_S`` fails. It counts CPU seconds (this process and the children it
    waited for), which other jobs on a shared machine do not inflate, so the split holds
    on a loaded machine too; the wall time is in the message."""
    outcome = yield
    report = outcome.get_result()
    if call.when != "call" or not report.passed or item.get_closest_marker("slow") is not None:
        return
    cpu = getattr(item, "_quad_gym_cpu_s", 0.0)
    if cpu > FAST_TEST_LIMIT_S:
        compiled = [f"{name} ({s:.1f} s)" for where, name, s in (_compile_log.events if _compile_log else ())
                    if where == item.nodeid]
        report.outcome = "failed"
        report.longrepr = (f"{item.nodeid} took {cpu:.1f} CPU s ({call.duration:.1f} s wall), over the fast "
                           f"tier's {FAST_TEST_LIMIT_S:g} s: mark it @pytest.mark.slow or make it faster"
                           + (f"; it compiled {', '.join(compiled)}, which the warm-up in tests/conftest.py "
                              "should build" if compiled else ""))


def pytest_terminal_summary(terminalreporter):
    """Kernels compiled inside tests: the warm-up missed them (their cost lands on a test)."""
    if _compile_log is None:
        return
    if _compile_log.summary:
        terminalreporter.write_line(_compile_log.summary)
    inside = [(where, name, s) for where, name, s in _compile_log.events if where not in (None, "tests")]
    if inside:
        terminalreporter.write_line(f"numba compiled {len(inside)} kernels inside tests "
                                    f"({sum(s for *_, s in inside):.1f} s; add them to the warm-up):")
        for where, name, s in inside:
            terminalreporter.write_line(f"  {where}: {name} {s:.1f} s")


class StubReferenceController:
    """A minimal reference controller for ``action_mode="residual"`` (the real default,
    ``baselines.agdi:AGDI``, is tested separately once it exists).

    It follows the :class:`baselines.base.Controller` protocol the env relies on
    (``factory(vehicle=, dt=, num_envs=)``, ``reset(mask)``, ``compute(measured, ref)``
    -> rotor speeds (N, 4) in rad/s): hover speed plus a small altitude P-D term, and an
    internal step counter per env so that a missed ``reset`` would show.
    """

    def __init__(self, vehicle, dt, num_envs):
        self.vehicle = vehicle
        self.dt = dt
        self.num_envs = num_envs
        self.steps = np.zeros(num_envs, dtype=np.int64)
        self.resets = 0

    def reset(self, mask=None):
        self.resets += 1
        if mask is None:
            self.steps[:] = 0
        else:
            self.steps[np.asarray(mask, dtype=bool)] = 0

    def compute(self, measured, reference):
        measured = np.asarray(measured)
        reference = np.asarray(reference)
        ez = reference[:, 2] - measured[:, 2]
        evz = reference[:, 5] - measured[:, 5]
        h = self.vehicle.hover_omega
        w = h * (1.0 + 0.05 * np.tanh(ez + 0.5 * evz)) + 0.01 * np.minimum(self.steps, 10)
        self.steps += 1
        return np.repeat(w[:, None], 4, axis=1)


@pytest.fixture
def stub_controller():
    return StubReferenceController
