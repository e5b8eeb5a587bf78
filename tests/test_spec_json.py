"""``gym.make(env.spec)`` and ``spec.to_json()`` round trips for every kind of argument."""

import dataclasses
import json

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.envs.registration import EnvSpec
from gymnasium.utils.env_checker import data_equivalence

import quad_gym
from quad_gym.vehicle import CRAZYFLIE2, make_vehicle, vehicle_to_json
from tests.conftest import StubReferenceController

CASES = {
    "vehicle-object": dict(vehicle=quad_gym.X4_FLYER.replace(motor_tau=0.02, mass=4.2)),
    "vehicle-preset": dict(vehicle="crazyflie2", task="hover"),
    "vehicle-preset-object": dict(vehicle=CRAZYFLIE2, task="hover"),
    "vehicle-dict": dict(vehicle={"preset": "hummingbird", "motor_tau": 0.01}, task="hover"),
    "wind-spec": dict(wind=quad_gym.make_wind("moderate_turbulence")),
    "wind-dict": dict(wind={"speed": 3.0, "gust_amplitude": 1.0}),
    "task-spec": dict(task=quad_gym.make_task("waypoints"), task_options={"hold": 2.0}),
    "task-random-spec": dict(task=quad_gym.make_task("random", max_speed=2.0)),
    "task-name-options": dict(task="waypoints", task_options={"waypoints": [[0, 0, 2, 0], [1, 1, 2, 0]]}),
    "randomize-spec": dict(randomize=quad_gym.make_randomization({"mass": (-0.1, 0.1), "b": 0.05})),
    "randomize-numpy": dict(randomize=np.float32(0.1)),
    "rates-numpy": dict(control_rate=np.float32(50), physics_rate=np.int64(500)),
    "world-box": dict(world_box=(100.0, 50.0), initial_noise=0.1, plant_overrides={"motor_tau": 0.03}),
    "residual-class": dict(action_mode="residual", reference_controller=StubReferenceController),
    "residual-name": dict(action_mode="residual", reference_controller="pid"),
    "info-numeric": dict(info_format="numeric", task="hover"),
}


def _same_config(a, b):
    for f in dataclasses.fields(a):
        if f.name in ("task_options", "reference_controller"):  # folded into task / given by path
            continue
        assert getattr(a, f.name) == getattr(b, f.name), f.name


def _same_behaviour(e1, e2):
    assert data_equivalence(e1.reset(seed=3), e2.reset(seed=3))
    for k in range(5):
        a = np.full(4, 0.01 * k)
        assert data_equivalence(e1.step(a), e2.step(a))


@pytest.mark.parametrize("kw", CASES.values(), ids=CASES.keys())
def test_make_from_the_spec_and_from_its_json_gives_the_same_env(kw):
    env = gym.make("QuadAGDI-v0", **kw)
    text = env.spec.to_json()
    json.loads(text)
    for twin in (gym.make(env.spec), gym.make(EnvSpec.from_json(text))):
        _same_config(env.unwrapped.config, twin.unwrapped.config)
        _same_behaviour(env, twin)


def test_vector_env_spec_round_trips_through_json():
    venv = gym.make_vec("QuadAGDI-v0", num_envs=3, vectorization_mode="vector_entry_point",
                        vehicle=quad_gym.X4_FLYER.replace(mass=4.1), task=quad_gym.make_task("hover"),
                        autoreset_mode=gym.vector.AutoresetMode.SAME_STEP, max_episode_steps=5,
                        info_format="numeric")
    twin = gym.make_vec(EnvSpec.from_json(venv.spec.to_json()))
    assert twin.unwrapped.config.info_format == "numeric"
    assert twin.num_envs == 3 and twin.unwrapped.max_episode_steps == 5
    assert twin.unwrapped.autoreset_mode == gym.vector.AutoresetMode.SAME_STEP
    _same_config(venv.unwrapped.config, twin.unwrapped.config)
    assert data_equivalence(venv.reset(seed=1), twin.reset(seed=1))


@pytest.mark.parametrize("v", [quad_gym.X4_FLYER, CRAZYFLIE2, CRAZYFLIE2.replace(Jz=3e-5, drag_quad=0.001),
                               quad_gym.X4_FLYER.replace(rotor_xy=((1.0, 0.1), (0.0, -1.0), (-1.0, 0.0), (0.0, 1.0)))])
def test_vehicle_json_form_is_a_preset_name_or_its_changes(v):
    form = vehicle_to_json(v)
    assert make_vehicle(json.loads(json.dumps(form))) == v
    assert isinstance(form, str) or len(form) <= 3


def test_bad_vehicle_dicts_are_named_value_errors():
    with pytest.raises(ValueError, match="weight"):
        make_vehicle({"weight": 3})
    with pytest.raises(ValueError, match="preset"):
        make_vehicle({"preset": "x5"})
