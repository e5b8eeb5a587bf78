"""QuadAGDI-v0 against its documented contract (the docstring of quad_gym.envs.quad_env)."""

import math
import os
import subprocess
import sys
import textwrap
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import quad_gym
from quad_gym.dynamics import quat_to_euler, quat_to_rotmat
from quad_gym.envs.quad_env import QuadAGDIEnv
from quad_gym.randomization import RANDOMIZATION_PRESETS
from quad_gym.envs import layout as L
from quad_gym.tasks import TASK_NAMES, reference
from quad_gym.vehicle import PARAM_NAMES, X4_FLYER, Vehicle
from quad_gym.wind import WIND_PRESETS

CALM = dict(task="hover", wind="none", randomize="none")
VEC3 = ("position", "velocity", "euler", "body_rates", "wind")
REASONS = {"none", "crash", "flip", "out_of_bounds", "non_finite"}


def _make(**kw):
    return gym.make("QuadAGDI-v0", **kw)


def _hover_action(vehicle=X4_FLYER):
    return np.full(4, 2.0 * (vehicle.hover_omega - vehicle.omega_min) / (vehicle.omega_max - vehicle.omega_min) - 1.0)


def _assert_same(a, b, path="info"):
    """Recursive bit-for-bit equality of obs/info structures."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and set(a) == set(b), path
        for k in a:
            _assert_same(a[k], b[k], f"{path}[{k!r}]")
    elif isinstance(a, (tuple, list)):
        assert isinstance(b, (tuple, list)) and len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            _assert_same(x, y, f"{path}[{i}]")
    elif isinstance(a, str):
        assert a == b, path
    else:
        a, b = np.asarray(a), np.asarray(b)
        assert a.shape == b.shape and a.dtype == b.dtype, path
        assert np.array_equal(a, b, equal_nan=True), path


def _finite_values(info, path="info"):
    """Yield (path, value) of every numeric leaf of an info dict."""
    for k, v in info.items():
        if isinstance(v, dict):
            yield from _finite_values(v, f"{path}[{k!r}]")
        elif not isinstance(v, str):
            yield f"{path}[{k!r}]", np.asarray(v, dtype=np.float64)


# --- checkers and registration ------------------------------------------------------------


def _check_without_warnings(env):
    from gymnasium.utils.env_checker import check_env as gym_check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        gym_check_env(env.unwrapped)
        sb3_check_env(env.unwrapped, warn=True)


@pytest.mark.parametrize("mode", ["rotors", "wrench", "rates"])
def test_gymnasium_and_sb3_env_checkers_pass_without_warnings(mode):
    _check_without_warnings(_make(action_mode=mode))


def test_env_checkers_pass_without_warnings_residual_with_a_given_controller(stub_controller):
    _check_without_warnings(_make(action_mode="residual", reference_controller=stub_controller))


def test_env_checkers_pass_without_warnings_residual_default_agdi():
    # The one importorskip of the suite: runs as soon as baselines/agdi.py exists.
    pytest.importorskip("baselines.agdi")
    _check_without_warnings(_make(action_mode="residual"))


def test_sb3_env_checker_passes_without_warnings():
    """The SB3 checker alone (the gymnasium one is covered above)."""
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    for mode in ("rotors", "wrench"):
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            sb3_check_env(_make(action_mode=mode).unwrapped, warn=True)


def test_make_after_import():
    env = gym.make("QuadAGDI-v0")
    assert isinstance(env.unwrapped, QuadAGDIEnv)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # gymnasium's passive checker must stay silent
        obs, info = env.reset(seed=0)
        assert env.observation_space.contains(obs)
        for _ in range(3):
            obs, r, term, trunc, info = env.step(env.action_space.sample())
        assert isinstance(r, float) and isinstance(term, bool) and isinstance(trunc, bool)


@pytest.mark.slow
def test_make_with_module_prefix_in_a_fresh_interpreter(tmp_path):
    code = textwrap.dedent(
        """
        import sys
        import gymnasium as gym
        assert "quad_gym" not in sys.modules
        env = gym.make("quad_gym:QuadAGDI-v0")
        obs, info = env.reset(seed=3)
        assert obs.shape == (30,), obs.shape
        print(type(env.unwrapped).__name__)
        """
    )
    root = str(Path(quad_gym.__file__).resolve().parents[1])
    env = dict(os.environ)
    env["PYTHONPATH"] = root + os.pathsep + env.get("PYTHONPATH", "")
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "QuadAGDIEnv"


# --- spaces, defaults, info -------------------------------------------------------------


def test_spaces(stub_controller):
    env = _make()
    assert env.action_space == gym.spaces.Box(-1.0, 1.0, (4,), np.float32)
    assert env.observation_space.shape == (30,) and env.observation_space.dtype == np.float32
    env = _make(action_mode="residual", reference_controller=stub_controller)
    assert env.observation_space.shape == (34,)


def test_defaults_are_scenario_b():
    env = _make()
    cfg = env.unwrapped.config
    assert cfg.task.name == "helix"
    assert cfg.wind == WIND_PRESETS["paper"]
    assert cfg.randomize == RANDOMIZATION_PRESETS["paper"]
    assert cfg.action_mode == "rotors" and cfg.control_rate == 100 and cfg.physics_rate == 500
    _, info = env.reset(seed=0)
    true, nominal = info["params"]["true"], info["params"]["nominal"]
    assert nominal == X4_FLYER.as_dict()
    for name in ("mass", "Jx", "Jy", "Jz", "b", "k", "arm"):
        assert true[name] == 0.9 * nominal[name], name
    for name in ("drag_lin", "drag_quad", "omega_min", "omega_max", "motor_tau", "g"):
        assert true[name] == nominal[name], name
    # The helix of the paper starts at (0, R, z0) moving at (2 pi f R, 0, climb).
    assert np.allclose(info["position"], [0.0, 10.0, 2.0], atol=1e-12)
    assert np.allclose(info["velocity"], [2 * math.pi * 0.05 * 10, 0.0, 2.0], atol=1e-12)
    # Wind of the "paper" preset: 3 m/s mean towards 45 deg plus gust and turbulence.
    assert 0.5 < np.linalg.norm(info["wind"][:2]) < 8.0


def test_info_keys_shapes_and_consistency_with_the_state():
    env = _make(randomize="uniform15", wind="moderate_turbulence", task="random")
    obs, info = env.reset(seed=11)
    assert set(info["params"]) == {"true", "nominal"}
    assert set(info["params"]["true"]) == set(PARAM_NAMES)
    batch = env.unwrapped.batch
    rng = np.random.default_rng(0)
    for k in range(60):
        if k:
            obs, r, term, trunc, info = env.step(rng.uniform(-0.2, 0.9, 4).astype(np.float32))
            assert "params" not in info
        for key in VEC3:
            assert info[key].shape == (3,), key
        assert info["rotor_speeds"].shape == (4,)
        assert info["measured"].shape == (12,) and info["reference_vector"].shape == (12,)
        ref = info["reference"]
        assert set(ref) == {"position", "velocity", "acceleration", "yaw", "yaw_rate", "yaw_acc"}
        for key in ("position", "velocity", "acceleration"):
            assert ref[key].shape == (3,)
        for key in ("time", "tilt", "yaw", "yaw_rate", "yaw_acc"):
            value = info[key] if key in info else ref[key]
            assert np.ndim(value) == 0
        assert info["termination"] in REASONS
        # SI, and the same numbers as the simulator's state.
        x = batch.state[0]
        assert np.array_equal(info["position"], x[L.STATE_POS])
        assert np.array_equal(info["velocity"], x[L.STATE_VEL])
        assert np.allclose(info["euler"], quat_to_euler(*x[L.STATE_QUAT]), rtol=0, atol=1e-15)
        assert np.array_equal(info["body_rates"], x[L.STATE_RATES])
        assert np.array_equal(info["rotor_speeds"], x[L.STATE_ROTORS])
        assert np.array_equal(info["measured"], np.concatenate([x[L.STATE_POS], x[L.STATE_VEL], info["euler"],
                                                                x[L.STATE_RATES]]))
        assert info["time"] == pytest.approx(k * 0.01, abs=1e-12)
        R = quat_to_rotmat(x[L.STATE_QUAT])
        assert info["tilt"] == pytest.approx(math.acos(np.clip(R[2, 2], -1, 1)), abs=1e-12)
        expected_ref = np.empty(L.REF_SIZE)
        reference(batch.task_params[0], info["time"], expected_ref)
        assert np.allclose(info["reference_vector"], expected_ref, rtol=0, atol=1e-12)
        assert np.array_equal(ref["position"], info["reference_vector"][L.REF_POS])
        assert ref["yaw"] == info["reference_vector"][L.REF_YAW]
        # Observation layout of the docstring (tests/test_layout.py pins it), from the same numbers.
        e_p = (x[L.STATE_POS] - expected_ref[L.REF_POS]) / 2
        e_v = (x[L.STATE_VEL] - expected_ref[L.REF_VEL]) / 2
        assert np.allclose(obs[L.OBS_POS_ERR], e_p, rtol=1e-6, atol=1e-6)
        assert np.allclose(obs[L.OBS_VEL_ERR], e_v, rtol=1e-6, atol=1e-6)
        assert np.allclose(obs[L.OBS_ROTATION], R.ravel(), atol=1e-6)
        assert np.allclose(obs[L.OBS_RATES], x[L.STATE_RATES] / 5, rtol=1e-6, atol=1e-6)
        assert np.allclose(obs[L.OBS_REF_VEL], expected_ref[L.REF_VEL] / 5, rtol=1e-6, atol=1e-6)
        assert np.allclose(obs[L.OBS_REF_ACC], expected_ref[L.REF_ACC] / 5, rtol=1e-6, atol=1e-6)
        dpsi = info["euler"][2] - expected_ref[L.REF_YAW]
        assert np.allclose(obs[L.OBS_YAW_ERR], [math.sin(dpsi), math.cos(dpsi)], atol=1e-6)
        if k:
            assert trunc is False and term is False


def test_plant_property_and_true_params_are_the_batch_params():
    env = _make(randomize="uniform30")
    _, info = env.reset(seed=5)
    plant = env.unwrapped.plant
    assert plant.as_dict() == info["params"]["true"]
    assert np.array_equal(plant.to_array(), env.unwrapped.batch.params[0])
    assert plant != X4_FLYER
    # Rotors start at the plant's hover speed.
    assert np.allclose(info["rotor_speeds"], plant.hover_omega, rtol=1e-15)


def test_observations_saturate_at_the_box_and_info_keeps_true_values():
    env = _make(**CALM)
    limit = float(env.observation_space.high[0])
    assert np.all(env.observation_space.high == limit) and np.all(env.observation_space.low == -limit)
    assert np.isfinite(limit)
    # The largest accepted initial body rates (250 rad/s) sit exactly on the box.
    rates = [250.0, -250.0, 0.5]
    obs, info = env.reset(seed=0, options={"initial_state": {"rates": rates}})
    rates_obs = obs[L.OBS_RATES]
    assert rates_obs[0] == limit and rates_obs[1] == -limit and rates_obs[2] == pytest.approx(0.1)
    assert np.array_equal(info["body_rates"], rates)
    assert env.observation_space.contains(obs)
    # A state beyond the box (reached in flight) saturates; info keeps the true values.
    from quad_gym.envs import kernel as K

    b = env.unwrapped.batch
    state = b.state[0].copy()
    state[L.STATE_RATES] = [6.0 * limit * 5.0, -7.0 * limit * 5.0, 0.5]
    obs2 = np.zeros(b.obs_size, np.float32)
    info2 = np.zeros(L.INFO_SIZE)
    K.observe(state, b.task_params[0], 0.0, b.prev_action[0], np.zeros(3), b.limits, True, False, obs2, info2)
    assert obs2[L.OBS_RATES][0] == limit and obs2[L.OBS_RATES][1] == -limit
    assert np.array_equal(info2[L.INFO_RATES], state[L.STATE_RATES])


# --- determinism ---------------------------------------------------------------------------


def _episode(seed, steps=150, **kw):
    env = _make(**kw)
    obs, info = env.reset(seed=seed)
    rng = np.random.default_rng(1234)
    out = [(obs, info)]
    for _ in range(steps):
        a = (_hover_action() + rng.normal(0, 0.05, 4)).astype(np.float32)
        obs, r, term, trunc, info = env.step(a)
        out.append((obs, r, term, trunc, info))
        if term or trunc:
            break
    return out


@pytest.mark.parametrize("kw", [{}, dict(task="random", wind="severe_turbulence", randomize="uniform30", initial_noise=0.5)])
def test_same_seed_same_episode_bit_for_bit(kw):
    a, b = _episode(42, **kw), _episode(42, **kw)
    assert len(a) == len(b)
    for x, y in zip(a, b):
        for u, v in zip(x, y):
            _assert_same(u, v)


@pytest.mark.parametrize("kw", [{}, dict(task="random", wind="none", randomize="uniform15")])
def test_different_seeds_give_different_episodes(kw):
    a, b = _episode(1, steps=30, **kw), _episode(2, steps=30, **kw)
    assert not np.array_equal(a[-1][0], b[-1][0])
    assert not np.array_equal(a[-1][-1]["position"], b[-1][-1]["position"])
    if "randomize" in kw:
        assert a[0][1]["params"]["true"] != b[0][1]["params"]["true"]
    else:
        assert not np.array_equal(a[0][1]["wind"], b[0][1]["wind"])


def test_reset_without_seed_continues_the_generator():
    env = _make(randomize="uniform30")
    _, i1 = env.reset(seed=9)
    _, i2 = env.reset()
    _, i3 = env.reset(seed=9)
    assert i1["params"] == i3["params"]
    assert i1["params"]["true"] != i2["params"]["true"]


# --- flight ----------------------------------------------------------------------------------


def test_hover_action_keeps_the_nominal_vehicle_in_place():
    env = _make(**CALM)
    obs, info = env.reset(seed=0)
    p0 = info["position"].copy()
    assert np.array_equal(p0, [0.0, 0.0, 5.0])
    a = _hover_action()
    assert a[0] == pytest.approx(0.384, abs=1e-3)  # documented value
    for _ in range(200):  # 2 s
        obs, r, term, trunc, info = env.step(a)
        assert not term and not trunc
    assert np.linalg.norm(info["position"] - p0) < 1e-6
    assert np.linalg.norm(info["velocity"]) < 1e-6
    assert r == pytest.approx(1.2, abs=1e-5)  # the best possible reward


def test_wrench_hover_action_keeps_the_nominal_vehicle_in_place():
    env = _make(action_mode="wrench", **CALM)
    _, info = env.reset(seed=0)
    v = X4_FLYER
    a = np.array([2.0 * v.mass * v.g / v.max_thrust - 1.0, 0.0, 0.0, 0.0])
    for _ in range(200):
        _, _, term, trunc, info = env.step(a)
        assert not term and not trunc
    assert np.linalg.norm(info["position"] - [0, 0, 5]) < 1e-6
    assert np.allclose(info["rotor_speeds"], v.hover_omega, rtol=1e-9)


def test_wrench_roll_pitch_yaw_actions_rotate_the_right_way():
    for axis in range(3):
        env = _make(action_mode="wrench", **CALM)
        env.reset(seed=0)
        v = X4_FLYER
        a = np.array([2.0 * v.mass * v.g / v.max_thrust - 1.0, 0.0, 0.0, 0.0])
        a[1 + axis] = 0.05
        for _ in range(10):
            _, _, _, _, info = env.step(a)
        rates = info["body_rates"]
        assert rates[axis] > 0.01, (axis, rates)
        assert np.all(np.abs(np.delete(rates, axis)) < 1e-6 * abs(rates[axis]) + 1e-12)


def test_rates_hover_action_keeps_the_nominal_vehicle_in_place():
    env = _make(action_mode="rates", **CALM)
    _, info = env.reset(seed=0)
    v = X4_FLYER
    a = np.array([2.0 * v.mass * v.g / v.max_thrust - 1.0, 0.0, 0.0, 0.0])
    assert np.array_equal(env.unwrapped.batch.hover_action, a)
    for _ in range(200):
        _, _, term, trunc, info = env.step(a)
        assert not term and not trunc
    assert np.linalg.norm(info["position"] - [0, 0, 5]) < 1e-6
    assert np.allclose(info["rotor_speeds"], v.hover_omega, rtol=1e-9)


@pytest.mark.parametrize("axis, command", [(0, 0.1), (1, 0.1), (2, 0.01)])
def test_rates_mode_tracks_a_body_rate_command_like_its_proportional_loop(axis, command):
    """One axis commanded from hover: the torque J K (w_cmd - w) is held over each 10 ms step,
    so the rate follows the discrete first-order loop w_k = w_cmd (1 - (1 - K dt)^k) exactly
    (no gyroscopic coupling with one axis turning, the plant being the nominal vehicle). The
    yaw command is small: the X-4's yaw authority (~0.3 N m) saturates the loop above ~0.1 rad/s
    of error, and the mixer then clips the yaw torque."""
    env = _make(action_mode="rates", **CALM)
    RATE_COMMAND_MAX, RATE_GAIN = env.unwrapped.config.rate_limits, env.unwrapped.config.rate_gain[axis]
    env.reset(seed=0)
    a = env.unwrapped.batch.hover_action.copy()
    a[1 + axis] = command
    target = command * RATE_COMMAND_MAX[axis]
    pole = 1.0 - RATE_GAIN * 0.01
    for k in range(1, 31):
        _, _, term, _, info = env.step(a)
        assert not term
        rates = info["body_rates"]
        assert rates[axis] == pytest.approx(target * (1.0 - pole ** k), rel=1e-6), (k, rates)
        assert np.all(np.abs(np.delete(rates, axis)) < 1e-9)


def test_rates_mode_gain_and_limits_are_the_env_settings():
    """Per-axis gain and command limit: the first step of a command is K dt w_cmd, and after
    k steps the rate is w_cmd (1 - (1 - K dt)^k)."""
    env = _make(action_mode="rates", rate_gain=(10.0, 40.0, 5.0), rate_limits=[2.0, 1.0, 0.5], **CALM)
    assert env.unwrapped.config.rate_gain == (10.0, 40.0, 5.0) and env.unwrapped.config.rate_limits == (2.0, 1.0, 0.5)
    for axis, (gain, limit) in enumerate(((10.0, 2.0), (40.0, 1.0), (5.0, 0.5))):
        env.reset(seed=0)
        a = env.unwrapped.batch.hover_action.copy()
        a[1 + axis] = 0.1
        _, _, _, _, info = env.step(a)
        assert info["body_rates"][axis] == pytest.approx(gain * 0.01 * 0.1 * limit, rel=1e-6)
        for _ in range(200):
            _, _, _, _, info = env.step(a)
        assert info["body_rates"][axis] == pytest.approx(0.1 * limit * (1 - (1 - gain * 0.01) ** 201), rel=1e-6)


def test_rate_loop_settings_belong_to_rates_mode():
    # The default gain is no error at a control rate below it while the loop does not run ...
    assert _make(action_mode="rotors", control_rate=10, physics_rate=500).unwrapped.config.rate_gain == (20.0,) * 3
    # ... and a setting another mode would ignore is a named error.
    for kwargs in ({"rate_gain": 10.0}, {"rate_limits": (3.0, 3.0, 1.0)}):
        with pytest.raises(ValueError, match=f"{next(iter(kwargs))} sets the rate loop of action_mode='rates'"):
            _make(action_mode="wrench", **kwargs)


@pytest.mark.parametrize("kwargs, name, allowed", [
    ({"rate_gain": 0.0}, "rate_gain", "(0, 100] 1/s"),
    ({"rate_gain": 150.0}, "rate_gain", "(0, 100] 1/s"),
    ({"rate_gain": 150.0, "control_rate": 250}, None, None),  # the bound is the control rate
    ({"rate_gain": (10.0, 10.0)}, "rate_gain", "3 numbers"),
    ({"rate_gain": float("nan")}, "rate_gain", "(0, 100] 1/s"),
    ({"rate_limits": (6.0, 6.0, 60.0)}, "rate_limits", "(0, 50] rad/s"),
    ({"rate_limits": (6.0, -1.0, 3.0)}, "rate_limits", "(0, 50] rad/s"),
    ({"rate_limits": "fast"}, "rate_limits", "3 numbers"),
])
def test_bad_rate_loop_settings_are_named_errors_at_make(kwargs, name, allowed):
    if name is None:
        assert _make(action_mode="rates", **kwargs).unwrapped.config.rate_gain == (150.0,) * 3
        return
    with pytest.raises(ValueError) as e:
        _make(action_mode="rates", **kwargs)
    assert name in str(e.value) and allowed in str(e.value)


def test_rates_mode_reads_the_measured_rates_through_the_sensors():
    """The rate loop closes on what the gyro measures (the observation), not on the true
    rates: with a gyro bias the same hover action turns the vehicle; without, it does not."""
    env = _make(action_mode="rates", sensors={"rate_bias": 0.05}, **CALM)  # rad/s turn-on bias (std) per axis
    env.reset(seed=0)
    a = env.unwrapped.batch.hover_action
    for _ in range(30):
        _, _, _, _, info = env.step(a)
    measured, true = info["measured"][9:12], info["body_rates"]
    # The loop drives the *measured* rate to the 0 command; the true rate is then minus the bias.
    assert np.allclose(measured, 0.0, atol=0.01 * np.linalg.norm(true)), (measured, true)
    assert np.linalg.norm(true) > 0.01, true


def test_wrench_action_mapping_endpoints():
    v = X4_FLYER
    for a0, omega in ((1.0, v.omega_max), (-1.0, v.omega_min), (0.0, math.sqrt(0.5) * v.omega_max)):
        env = _make(action_mode="wrench", **CALM)
        env.reset(seed=0)
        _, _, _, _, info = env.step(np.array([a0, 0.0, 0.0, 0.0]))
        assert np.allclose(info["rotor_speeds"], omega, rtol=1e-12), a0


def test_steady_wind_pushes_the_vehicle_downwind():
    env = _make(task="hover", wind="steady", randomize="none")  # 5 m/s towards +x
    _, info = env.reset(seed=0)
    assert np.allclose(info["wind"], [5.0, 0.0, 0.0], atol=1e-12)
    for _ in range(50):
        _, _, _, _, info = env.step(_hover_action())
    assert info["velocity"][0] > 0.2 and abs(info["velocity"][1]) < 1e-9
    assert info["position"][0] > 0.05


def test_reward_follows_the_documented_formula(stub_controller):
    for mode in ("rotors", "residual"):
        kw = dict(randomize="uniform15", task="random", action_mode=mode)
        if mode == "residual":
            kw["reference_controller"] = stub_controller
        env = _make(**kw)
        env.reset(seed=2)
        b = env.unwrapped.batch
        rng = np.random.default_rng(1)
        centre = _hover_action() if mode == "rotors" else np.zeros(4)
        for k in range(500):
            a_prev = b.prev_action[0].copy()
            # Noisy flight, then a sustained roll command that ends the episode (-10).
            a = centre + rng.normal(0, 0.4, 4) if k < 100 else centre + np.array([0.0, -1.0, 0.0, 1.0])
            _, r, term, trunc, info = env.step(a)
            ac = np.clip(a, -1, 1)
            ep = np.linalg.norm(info["position"] - info["reference"]["position"])
            ev = np.linalg.norm(info["velocity"] - info["reference"]["velocity"])
            expected = (math.exp(-ep / 0.5) + 0.2 * math.exp(-ev) - 0.02 * np.linalg.norm(info["body_rates"])
                        - 0.1 * np.mean((ac - a_prev) ** 2))
            if mode == "residual":
                expected -= 0.05 * np.mean(ac**2)
            if term:
                expected -= 10.0
            assert r == pytest.approx(expected, rel=1e-12, abs=1e-12), (mode, k)
            if term or trunc:
                break
        assert term and k > 100, (mode, k)


def test_rotors_action_mapping_endpoints():
    env = _make(**CALM)
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([-1.0, 1.0, 0.0, 0.5]))
    lo, hi = X4_FLYER.omega_min, X4_FLYER.omega_max
    assert np.allclose(info["rotor_speeds"], [lo, hi, (lo + hi) / 2, lo + 0.75 * (hi - lo)], rtol=1e-14)


def test_residual_zero_action_flies_the_reference_controller(stub_controller):
    env = _make(action_mode="residual", reference_controller=stub_controller, **CALM)
    obs, info = env.reset(seed=0)
    batch = env.unwrapped.batch
    ctrl = batch.controller
    assert isinstance(ctrl, stub_controller)
    for _ in range(5):
        base = batch.base_cmd[0].copy()
        # OBS_REFERENCE_COMMAND is the controller's command as a rotors action.
        lo, hi = X4_FLYER.omega_min, X4_FLYER.omega_max
        assert np.allclose(obs[L.OBS_REFERENCE_COMMAND], 2 * (base - lo) / (hi - lo) - 1, atol=1e-6)
        obs, r, term, trunc, info = env.step(np.zeros(4))
        assert np.allclose(info["rotor_speeds"], base, rtol=1e-14)
    # A residual of +1 adds residual_scale * (omega_max - omega_min) / 2 to every rotor.
    base = batch.base_cmd[0].copy()
    _, _, _, _, info = env.step(np.ones(4))
    assert np.allclose(info["rotor_speeds"], base + 0.1 * (hi - lo) / 2, rtol=1e-14)
    # The controller's internal state resets with the episode.
    assert ctrl.steps[0] > 0
    env.reset(seed=1)
    assert ctrl.steps[0] == 1


# --- validation --------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "kwargs, name",
    [
        (dict(task="loop"), "task"),
        (dict(wind="hurricane"), "wind"),
        (dict(randomize="extreme"), "randomize"),
        (dict(action_mode="thrust"), "action_mode"),
        (dict(physics_rate=250.0), "physics_rate"),
        (dict(control_rate=300.0, physics_rate=500.0), "physics_rate"),
        (dict(control_rate=1000.0, physics_rate=500.0), "physics_rate"),
        (dict(control_rate=0.0), "control_rate"),
        (dict(control_rate=-100.0), "control_rate"),
        (dict(physics_rate=0.0), "physics_rate"),
        (dict(physics_rate=-500.0), "physics_rate"),
        (dict(control_rate=float("nan")), "control_rate"),
        (dict(episode_length=0.0), "episode_length"),
        (dict(episode_length=-1.0), "episode_length"),
        (dict(vehicle="x4"), "vehicle"),
        (dict(max_tilt_deg=0.0), "max_tilt_deg"),
        (dict(max_tilt_deg=200.0), "max_tilt_deg"),
        (dict(initial_noise=-0.1), "initial_noise"),
        (dict(residual_scale=2.0), "residual_scale"),
        (dict(render_mode="ascii"), "render_mode"),
        (dict(action_mode="residual", reference_controller="nonexistent_module:Foo"), "reference_controller"),
    ],
)
def test_bad_constructor_arguments_raise_value_error_naming_them(kwargs, name):
    with pytest.raises(ValueError, match=name):
        QuadAGDIEnv(**kwargs)


@pytest.mark.parametrize("kwargs, name", [(dict(mass=-1), "mass"), (dict(Jx=0.0), "Jx"), (dict(Jz=0.0), "Jz"),
                                          (dict(b=float("nan")), "b"), (dict(omega_max=50.0), "omega_max"),
                                          (dict(drag_quad=-0.1), "drag_quad"), (dict(motor_tau=float("inf")), "motor_tau")])
def test_bad_vehicle_raises_value_error_naming_the_parameter(kwargs, name):
    with pytest.raises(ValueError, match=rf"\b{name}\b"):
        Vehicle(**kwargs)


@pytest.mark.parametrize("kwargs, name", [(dict(drag_lin="0.1"), "drag_lin"), (dict(motor_tau=None), "motor_tau"),
                                          (dict(omega_min="100"), "omega_min"), (dict(omega_max="1200"), "omega_max"),
                                          (dict(mass=True), "mass")])
def test_non_numeric_vehicle_parameter_raises_value_error_naming_it(kwargs, name):
    """Every Vehicle field is validated the same way (a bool or a string is not a number,
    as in EnvConfig and WindSpec): ValueError naming the field, not a bare TypeError."""
    with pytest.raises(ValueError, match=rf"\b{name}\b"):
        Vehicle(**kwargs)


@pytest.mark.parametrize(
    "action, what",
    [
        (np.array([0.1, np.nan, 0.0, 0.0]), "finite"),
        (np.array([0.1, 0.0, np.inf, 0.0]), "finite"),
        (np.array([-np.inf, 0.0, 0.0, 0.0]), "finite"),
        (np.zeros(3), "shape"),
        (np.zeros((2, 4)), "shape"),
        (np.zeros((1, 4)), "shape"),
        (0.5, "shape"),
        (["a", "b", "c", "d"], "action"),
    ],
)
def test_bad_actions_raise_value_error_and_leave_the_state_unchanged(action, what):
    env = _make()
    env.reset(seed=0)
    env.step(_hover_action())
    b = env.unwrapped.batch
    before = {k: getattr(b, k).copy() for k in ("state", "t", "steps", "wind_state", "prev_action", "obs", "info", "airborne")}
    with pytest.raises(ValueError, match=what):
        env.step(action)
    for k, v in before.items():
        assert np.array_equal(getattr(b, k), v), k
    # Still usable afterwards.
    env.step(_hover_action())


@pytest.mark.parametrize(
    "init, key",
    [
        ({"position": [0.0, np.nan, 3.0]}, "position"),
        ({"position": [0.0, 0.0, -0.1]}, "position"),
        ({"position": [0.0, 0.0]}, "position"),
        ({"velocity": [np.inf, 0.0, 0.0]}, "velocity"),
        ({"euler": [0.0, 1.6, 0.0]}, "euler"),
        ({"euler": [0.0, -1.6, 0.0]}, "euler"),
        ({"euler": [3.5, 0.0, 0.0]}, "euler"),
        ({"rates": [0.0, 0.0]}, "rates"),
        ({"rotors": [-1.0, 0.0, 0.0, 0.0]}, "rotors"),
        ({"rotors": [2000.0, 0.0, 0.0, 0.0]}, "rotors"),
        ({"attitude": [1, 0, 0, 0]}, "attitude"),
        ([0.0, 0.0, 1.0], "initial_state"),
    ],
)
def test_invalid_initial_state_raises_value_error_naming_it(init, key):
    env = _make()
    with pytest.raises(ValueError, match=key):
        env.reset(seed=0, options={"initial_state": init})


@pytest.mark.parametrize("init", [{"velocity": [1e5, 0.0, 0.0]}, {"rates": [1.0, -2.0, 1e5]}],
                         ids=["velocity_1e5", "yaw_rate_1e5"])
def test_an_accepted_initial_state_never_gives_nan_observations(init):
    """``initial_state`` is validated; whatever it accepts must not make ``step`` return
    observations outside the observation space (NaN) or a non-finite info. Either the value
    is rejected (ValueError naming the key) or the episode ends with finite outputs."""
    env = _make(**CALM).unwrapped
    key = next(iter(init))
    try:
        obs, info = env.reset(seed=0, options={"initial_state": init})
    except ValueError as e:
        assert key in str(e)
        return
    assert env.observation_space.contains(obs)
    obs, r, term, trunc, info = env.step(_hover_action())
    assert env.observation_space.contains(obs), (info["termination"], obs[:6])
    assert math.isfinite(r)
    for path, value in _finite_values(info):
        assert np.all(np.isfinite(value)), path


def test_invalid_initial_state_leaves_the_running_episode_untouched():
    """A reset rejected by validation must not half-reset the env: the running episode's
    plant, task, wind and generator stay as they were, so it goes on as if the call never
    happened (like a rejected action)."""
    kw = dict(task="random", wind="moderate_turbulence", randomize="uniform30")
    env, ref = _make(**kw), _make(**kw)
    env.reset(seed=4)
    ref.reset(seed=4)
    b = env.unwrapped.batch
    names = ("state", "params", "task_params", "wind_params", "wind_state", "noise_keys", "t", "steps", "obs", "info")
    before = {k: getattr(b, k).copy() for k in names}
    with pytest.raises(ValueError, match="euler"):
        env.reset(options={"initial_state": {"euler": [0.0, 2.0, 0.0]}})
    changed = [k for k in names if not np.array_equal(getattr(b, k), before[k])]
    assert changed == [], f"a rejected reset changed {changed}"
    for _ in range(5):
        _assert_same(env.step(np.full(4, 0.4)), ref.step(np.full(4, 0.4)))
    # And the next (valid) reset draws the same episode as in an env that never saw it.
    _assert_same(env.reset(), ref.reset())


def test_unknown_reset_option_raises():
    env = _make()
    with pytest.raises(ValueError, match="start"):
        env.reset(seed=0, options={"start": 1})


def test_initial_state_is_applied():
    env = _make(**CALM)
    init = {"position": [1.0, -2.0, 3.0], "velocity": [0.5, 0.0, -0.2], "euler": [0.1, -0.2, 0.3],
            "rates": [0.01, 0.02, 0.03], "rotors": [500.0, 600.0, 700.0, 800.0]}
    _, info = env.reset(seed=0, options={"initial_state": init})
    assert np.allclose(info["position"], init["position"], atol=1e-15)
    assert np.allclose(info["velocity"], init["velocity"], atol=1e-15)
    assert np.allclose(info["euler"], init["euler"], atol=1e-12)
    assert np.allclose(info["body_rates"], init["rates"], atol=1e-15)
    assert np.allclose(info["rotor_speeds"], init["rotors"], atol=1e-12)
    # |theta| = pi/2 exactly is allowed (finite, documented closed range).
    _, info = env.reset(seed=0, options={"initial_state": {"euler": [0.0, math.pi / 2, 0.0]}})
    assert np.all(np.isfinite(info["euler"]))


@pytest.mark.parametrize("mode", ["rotors", "wrench", "rates"])
def test_actions_outside_the_box_behave_exactly_like_clipped_actions(mode):
    e1, e2 = _make(action_mode=mode), _make(action_mode=mode)
    o1, _ = e1.reset(seed=3)
    o2, _ = e2.reset(seed=3)
    rng = np.random.default_rng(5)
    outside = 0
    for _ in range(40):
        a = rng.uniform(-3.0, 3.0, 4) + np.array([0.6, 0, 0, 0])
        r1 = e1.step(a)
        r2 = e2.step(np.clip(a, -1.0, 1.0))
        for u, v in zip(r1, r2):
            _assert_same(u, v)
        assert np.all(np.abs(r1[0][26:30]) <= 1.0)  # previous action is the clipped one
        outside += np.any(np.abs(a) > 1)
        if r1[2] or r1[3]:
            break
    assert outside >= 5


# --- episode end ----------------------------------------------------------------------------------


def _run_until_done(env, action, max_steps=2000):
    for k in range(max_steps):
        obs, r, term, trunc, info = env.step(action)
        if term or trunc:
            return k + 1, obs, r, term, trunc, info
    raise AssertionError("episode did not end")


def test_flying_into_the_ground_is_a_crash():
    env = _make(**CALM)
    env.reset(seed=0)
    k, obs, r, term, trunc, info = _run_until_done(env, -np.ones(4))
    assert term and not trunc
    assert info["termination"] == "crash"
    assert info["position"][2] == 0.0
    # Falling 5 m takes about 1 s.
    assert 90 <= k <= 130
    assert r < -8.0


def test_an_impact_inside_a_control_step_is_a_crash_even_after_lifting_off():
    """Airborne at 6 cm, falling at 12 m/s under full thrust: the ground is hit in the 3rd of
    the 5 physics substeps and the vehicle has lifted off again by the end of the step."""
    omega_max = X4_FLYER.omega_max
    for make in (lambda: _make(**CALM), lambda: gym.make_vec("QuadAGDI-v0", num_envs=3, **CALM,
                                                                vectorization_mode="vector_entry_point")):
        env = make()
        init = {"position": [0.0, 0.0, 0.06], "velocity": [0.0, 0.0, -12.0], "rotors": [omega_max] * 4}
        env.reset(seed=0, options={"initial_state": init})
        batch = env.unwrapped.batch
        assert batch.airborne.all()
        single = batch.n == 1
        _, _, term, _, info = env.step(np.ones(4) if single else np.ones((3, 4)))
        z = info["position"][2] if single else info["position"][:, 2]  # NEXT_STEP: this step's info
        assert np.all(np.asarray(z) > 0.0)  # lifted off again: the end state alone shows no contact
        assert np.all(term)
        assert np.all(info["termination"] == "crash")


def test_flip_terminates():
    env = _make(**CALM)
    env.reset(seed=0)
    h = _hover_action()[0]
    k, obs, r, term, trunc, info = _run_until_done(env, np.array([h, -1.0, h, 1.0]))
    assert term and not trunc and info["termination"] == "flip"
    assert info["tilt"] > math.pi / 2
    assert info["position"][2] > 0.0


def test_max_tilt_deg_sets_the_flip_angle():
    env = _make(max_tilt_deg=30.0, **CALM)
    env.reset(seed=0)
    h = _hover_action()[0]
    *_, term, trunc, info = _run_until_done(env, np.array([h, h - 0.1, h, h + 0.1]))
    assert info["termination"] == "flip"
    assert math.radians(30) < info["tilt"] < math.radians(40)


def test_leaving_the_reference_is_out_of_bounds():
    env = _make(max_position_error=1.0, **CALM)
    env.reset(seed=0)
    *_, term, trunc, info = _run_until_done(env, np.full(4, 0.6))
    assert term and info["termination"] == "out_of_bounds"
    assert np.linalg.norm(info["position"] - info["reference"]["position"]) > 1.0


def test_start_on_the_ground_is_not_a_crash_and_can_take_off():
    env = _make(**CALM)
    env.reset(seed=0, options={"initial_state": {"position": [0.0, 0.0, 0.0]}})
    for _ in range(50):
        _, _, term, _, info = env.step(-np.ones(4))
        assert not term and info["position"][2] == 0.0
    for _ in range(50):
        _, _, term, _, info = env.step(np.full(4, 0.7))
        assert not term
    assert info["position"][2] > 0.3
    # Once airborne, touching the ground again is a crash.
    *_, term, trunc, info = _run_until_done(env, -np.ones(4))
    assert term and info["termination"] == "crash"


def test_truncation_at_episode_length():
    env = _make(episode_length=0.5, **CALM)
    env.reset(seed=0)
    k, obs, r, term, trunc, info = _run_until_done(env, _hover_action())
    assert k == 50 and trunc and not term
    assert info["termination"] == "none"
    assert info["time"] == pytest.approx(0.5)


def test_default_episode_length_is_the_task_duration():
    env = _make(task="hover", wind="none", randomize="none", control_rate=50.0, physics_rate=500.0)
    env.reset(seed=0)
    k, *_, trunc, info = _run_until_done(env, _hover_action(), max_steps=1000)
    assert k == 500 and trunc  # hover task: 10 s at 50 Hz


# --- fuzz -----------------------------------------------------------------------------------------

RAND_PRESETS = list(RANDOMIZATION_PRESETS) + [0.2, {"mass": (-0.3, 0.3), "motor_tau": (0.0, 0.0)}]


def _random_initial_state(rng):
    init = {}
    if rng.random() < 0.6:
        init["position"] = [rng.uniform(-5, 5), rng.uniform(-5, 5), rng.choice([0.0, rng.uniform(0, 15)])]
    if rng.random() < 0.5:
        init["velocity"] = rng.uniform(-8, 8, 3).tolist()
    if rng.random() < 0.5:
        init["euler"] = [rng.uniform(-math.pi, math.pi), rng.uniform(-math.pi / 2, math.pi / 2), rng.uniform(-math.pi, math.pi)]
    if rng.random() < 0.4:
        init["rates"] = rng.uniform(-10, 10, 3).tolist()
    if rng.random() < 0.4:
        init["rotors"] = rng.uniform(0, 1100, 4).tolist()
    return init


def _random_action(rng, kind):
    if kind == 0:
        return rng.uniform(-1.5, 1.5, 4)
    if kind == 1:
        return rng.choice([-1.0, 1.0], 4) * rng.choice([1.0, 10.0, 1e6])
    return np.clip(_hover_action() + rng.normal(0, 0.1, 4), -1, 1).astype(np.float32)


def test_fuzz_random_configs_states_and_actions_stay_finite(stub_controller):
    rng = np.random.default_rng(20240601)
    ends = {r: 0 for r in REASONS}
    value_errors = 0
    for episode in range(48):
        mode = ["rotors", "wrench", "residual"][episode % 3]
        kw = dict(
            task=str(rng.choice(TASK_NAMES)),
            wind=str(rng.choice(list(WIND_PRESETS))),
            randomize=RAND_PRESETS[rng.integers(len(RAND_PRESETS))],
            action_mode=mode,
            episode_length=float(rng.uniform(0.2, 1.5)),
            initial_noise=float(rng.choice([0.0, 0.3, 1.0])),
            vehicle=X4_FLYER.replace(motor_tau=float(rng.choice([0.0, 0.02]))),
            control_rate=float(rng.choice([50.0, 100.0])),
        )
        if mode == "residual":
            kw["reference_controller"] = stub_controller
        env = _make(**kw)
        obs, info = env.reset(seed=int(rng.integers(2**31)), options={"initial_state": _random_initial_state(rng)})
        assert np.all(np.isfinite(obs)), kw
        for path, value in _finite_values(info):
            assert np.all(np.isfinite(value)), (path, kw)
        kind = int(rng.integers(3))
        while True:
            if rng.random() < 0.02:
                bad = rng.uniform(-1, 1, 4)
                bad[rng.integers(4)] = rng.choice([np.nan, np.inf, -np.inf])
                with pytest.raises(ValueError):
                    env.step(bad)
                value_errors += 1
            obs, r, term, trunc, info = env.step(_random_action(rng, kind))
            assert np.all(np.isfinite(obs)), kw
            assert math.isfinite(r)
            for path, value in _finite_values(info):
                assert np.all(np.isfinite(value)), (path, kw)
            # Documented reward: at most 1.2; the penalties are bounded given the rates.
            assert r <= 1.2 + 1e-12
            assert r >= -10.45 - 0.02 * np.linalg.norm(info["body_rates"]) - 1e-9
            assert obs.dtype == np.float32 and env.observation_space.contains(obs)
            if term or trunc:
                ends[info["termination"]] += 1
                assert term == (info["termination"] != "none")
                break
    assert ends["non_finite"] == 0
    assert sum(ends.values()) == 48
    assert value_errors > 0


# --- rendering ------------------------------------------------------------------------------------


def test_rgb_array_render_returns_an_image():
    # Runs as soon as quad_gym/render.py exists (the only other importorskip of the suite).
    pytest.importorskip("quad_gym.render")
    env = _make(render_mode="rgb_array", **CALM)
    env.reset(seed=0)
    env.step(_hover_action())
    frame = env.render()
    assert isinstance(frame, np.ndarray) and frame.dtype == np.uint8
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.shape[0] > 0 and frame.shape[1] > 0
    assert frame.min() < frame.max()  # something is drawn
    h = _hover_action()[0]
    for _ in range(30):
        env.step(np.array([h, h - 0.2, h, h + 0.2]))  # roll away: the picture must change
    frame2 = env.render()
    assert frame2.shape == frame.shape and frame2.dtype == np.uint8
    assert not np.array_equal(frame, frame2)
    # Without a render mode, render() returns None (with a gymnasium warning).
    plain = _make(**CALM)
    plain.reset(seed=0)
    with pytest.warns(UserWarning, match="render"):
        assert plain.unwrapped.render() is None


def test_task_options_apply_to_a_task_spec_too():
    from quad_gym.tasks import HelixTask

    env = gym.make("QuadAGDI-v0", task=HelixTask(), task_options={"radius": 4.0, "climb_rate": 0.0})
    task = env.unwrapped.config.task
    assert task.radius == 4.0 and task.climb_rate == 0.0 and isinstance(task, HelixTask)
    _, info = env.reset(seed=0)
    assert np.allclose(info["position"], [0.0, 4.0, 2.0])
    with pytest.raises(ValueError, match="bogus"):
        gym.make("QuadAGDI-v0", task=HelixTask(), task_options={"bogus": 1.0})
    with pytest.raises(ValueError, match="radius"):
        gym.make("QuadAGDI-v0", task=HelixTask(), task_options={"radius": -1.0})
