"""The kernels the fast tier flies, as a list of warm-up steps (``tests/conftest.py`` runs them
before the first test).

Each step builds a few kernels: it flies something briefly (the single and vector env with and
without latency, sensors and the estimator, every registered controller through the rollout, the
metric stream) or calls a kernel the unit tests call directly (dynamics, mixer, tasks, wind,
observation, the float64 policy actor). On an empty compile cache the session runs this file as a
script as well, ``python tests/_kernel_warm_up.py --helper``: a second process compiling the
steps in another order (``HELPER_STEPS``) into the same cache, so that the two cores compile at once and the
tests' process loads what the other built (numba writes each cache file whole, then renames it).
"""

from __future__ import annotations

import sys

import numpy as np


def _entry_points():
    # The first scan of the installed distributions' metadata (entry points) reads every
    # dist-info of a fresh venv from disk: seconds, paid here rather than by a plugin test.
    import importlib.metadata

    importlib.metadata.entry_points()


def _single_env():
    import gymnasium as gym

    import quad_gym  # noqa: F401 - registers the env

    env = gym.make("QuadAGDI-v0", task="random")
    env.reset(seed=0)
    env.step(env.action_space.sample())
    from quad_gym.envs import kernel
    from quad_gym.envs import layout as L

    b = env.unwrapped.batch
    kernel.observe(b.state[0].copy(), b.task_params[0], 0.0, b.prev_action[0], np.zeros(3), b.limits, True, False,
                   np.zeros(b.obs_size, np.float32), np.zeros(L.INFO_SIZE))


def _vector_env_sensors_latency():
    import gymnasium as gym

    import quad_gym  # noqa: F401

    venv = gym.make_vec("QuadAGDI-v0", num_envs=3, vectorization_mode="vector_entry_point",
                        latency=0.02, sensors="onboard", wind="moderate_turbulence")
    venv.reset(seed=0)
    venv.step(np.zeros((3, 4), dtype=np.float32))


def _kernel_cases():
    import gymnasium as gym

    from quad_gym import with_aero
    from quad_gym.vehicle import with_battery

    # The step kernel's other cases (quad_gym.envs.kernel.STEP_KERNELS): sensors without latency,
    # and plants with the optional physics, without and with latency; a battery's start kernel.
    for kw in ({"sensors": "mocap"}, {"vehicle": with_aero("crazyflie2")},
               {"vehicle": with_aero("crazyflie2"), "latency": 0.02}, {"vehicle": with_battery("crazyflie2")}):
        venv = gym.make_vec("QuadAGDI-v0", num_envs=2, vectorization_mode="vector_entry_point", **kw)
        venv.reset(seed=0)
        venv.step(np.zeros((2, 4), dtype=np.float32))


def _estimator():
    import gymnasium as gym

    import quad_gym  # noqa: F401
    from quad_gym.sensors import IMU_PRESETS, imu_key, imu_reset, imu_sample_rate, imu_series

    ekf = gym.make_vec("QuadAGDI-v0", num_envs=2, vectorization_mode="vector_entry_point", sensors="mocap",
                       latency=0.02, estimator="ekf")  # the estimator's kernels (quad_gym.estimator)
    ekf.reset(seed=0)
    ekf.step(np.zeros((2, 4), dtype=np.float32))
    still = np.zeros((2, 3))
    imu_series(IMU_PRESETS["bmi088"].to_array(), np.uint64(0), 0.01, 9.81, still, np.array([[1.0, 0, 0, 0]] * 2),
               still, np.empty((1, 9)), np.empty((1, 6)))
    ip, bias, key = IMU_PRESETS["bmi088"].to_array(), np.zeros(6), np.uint64(imu_key(np.uint64(0)))  # at its own rate
    imu_reset(ip, bias, key)
    imu_sample_rate(ip, bias, key, 1, 0.01, 9.81, np.zeros(3), np.array([1.0, 0, 0, 0]), np.zeros((5, 10)), 5,
                    np.empty(9))


def _controllers():
    from quad_gym.baselines import rollout as R

    for name in R.controller_names():
        R.rollout(name, num_envs=2, seed=0, episode_length=0.05)
        R.rollout(name, num_envs=2, seed=0, episode_length=0.05, record=False)
    short = {"task": "hover", "wind": "gusts", "randomize": "none", "vehicle": "crazyflie2", "episode_length": 0.05}
    for name in ("agdi", "se3"):
        R.run_episodes(name, short, [0, 1], streaming=True)
    R.policy_rollout(lambda obs: np.zeros((obs.shape[0], 4)), [0], {"episode_length": 0.05, "action_mode": "rates"})


def _dynamics_and_mixer():
    import quad_gym
    from quad_gym import dynamics, mixer

    vehicle = quad_gym.X4_FLYER
    p = vehicle.to_array()
    state = dynamics.make_state(position=(0, 0, 1), rotors=(vehicle.hover_omega,) * 4)
    dynamics.simulate(state[None].copy(), np.full((1, 4), vehicle.hover_omega), np.zeros((1, 3)), p[None], 0.002, 1,
                      np.zeros(1, dtype=np.bool_))
    dynamics.derivative(state, np.full(4, vehicle.hover_omega), np.zeros(3), p)
    dynamics.states_to_measured(state[None].copy(), np.empty((1, 12)))
    mixer.mix(np.zeros((1, 4)), p[None], np.empty((1, 4)), np.zeros(1, dtype=np.bool_))
    mixer.mix_numpy(np.zeros(4), p)  # (its parameters are a read-only view: another signature)


def _metrics_tasks_wind():
    from quad_gym import tasks, wind
    from quad_gym.envs import layout as L
    from quad_gym.metrics import MetricStream

    stream = MetricStream(2, 0.01, (np.full(2, 100.0), np.full(2, 1200.0)), np.full(2, 600.0), np.full(2, 9.81),
                          block=64, skip=0.5, steady_after=0.2, bound=2.0)
    xyz = np.zeros((1, 2, 3))  # rows of (T, N, .) series, as the tests feed it
    stream.add_row(0, np.ones((1, 2), dtype=np.bool_)[0], xyz[0], np.zeros((1, 2, 12))[0], xyz[0], xyz[0],
                   np.full((1, 2, 4), 600.0)[0], np.zeros((1, 2))[0])
    task = tasks.make_task("helix").sample_params(0)
    tasks.reference_batch(np.stack([task, task]), np.zeros(2), np.empty((2, L.REF_SIZE)))
    wind.wind_series("moderate_turbulence", 0, 0.01, 4)


def _policy_actor():
    try:
        from quad_gym.train.inference.actor import mlp_forward
    except ImportError:  # the rl extra is not installed: no policy tests either
        return
    mlp_forward(np.zeros((1, 2)), np.zeros(6), np.array([[0, 2, 2, 1]], dtype=np.int64), np.empty((1, 2)))


def _matplotlib():
    # Not a kernel, but seconds on a first import (pyplot, the font cache): paid here, not by the
    # first plotting test.
    try:
        from quad_gym.bench.plots import _plt
    except ImportError:  # the plot extra is not installed: no plotting tests either
        return
    _plt()


#: In the order the tests' process runs them.
STEPS = (_entry_points, _single_env, _vector_env_sensors_latency, _estimator, _controllers, _dynamics_and_mixer,
         _metrics_tasks_wind, _policy_actor, _kernel_cases, _matplotlib)
#: The helper's order on a cold cache: the vector env's step kernel first (the tests' process
#: compiles the single env's meanwhile, the other large one), then the rest from the other end,
#: so that the two processes meet with about half the compile time each.
HELPER_STEPS = (_vector_env_sensors_latency, _kernel_cases, _policy_actor, _metrics_tasks_wind, _dynamics_and_mixer,
                _controllers, _estimator, _single_env, _entry_points, _matplotlib)


def warm_up(helper: bool = False) -> None:
    for step in HELPER_STEPS if helper else STEPS:
        step()


if __name__ == "__main__":
    warm_up(helper="--helper" in sys.argv[1:])
