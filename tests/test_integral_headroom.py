"""scripts/integral_headroom.py: its hand-made outer-loop correction is AGDI at ki = 0, and
exactly what ``action_mode="residual_accel"`` flies for the same correction as an action."""

import numpy as np

from quad_gym.envs import layout as L
from quad_gym.envs.vector_env import QuadAGDIVectorEnv

SCENE = dict(task="helix", wind="paper", randomize="paper", episode_length=1.0)


def _states(ki=None, mod=None, accel_by_hand=None, n=2, steps=100):
    if accel_by_hand is not None:
        env = QuadAGDIVectorEnv(num_envs=n, action_mode="residual_accel", **SCENE)
    else:
        make = lambda vehicle, dt, num_envs: mod.IntegralAGDI(vehicle, dt, num_envs, ki)  # noqa: E731
        env = QuadAGDIVectorEnv(num_envs=n, action_mode="residual", reference_controller=make, **SCENE)
    env.reset(seed=4)
    integral = np.zeros((n, 3))
    out = []
    for _ in range(steps):
        a = np.zeros((n, 4))
        if accel_by_hand is not None:  # the probe's correction, as the residual's action (scale 2 m/s^2)
            e = env.batch.info[:, L.INFO_MEASURED][:, L.MEAS_POS] - env.batch.info[:, L.INFO_REF][:, L.REF_POS]
            integral = np.clip(integral + e * env.batch.dt, -2.0, 2.0)
            a[:, :3] = -accel_by_hand * integral / 2.0
        env.step(a)
        out.append(env.batch.state.copy())
    return np.array(out)


def test_ki_zero_is_agdi_and_the_correction_is_what_the_acceleration_residual_flies(load_script):
    mod = load_script("integral_headroom")
    agdi = _states(accel_by_hand=0.0)
    assert np.array_equal(_states(0.0, mod), agdi)
    by_hand = _states(accel_by_hand=3.0)
    np.testing.assert_allclose(_states(3.0, mod), by_hand, rtol=0, atol=1e-9)
    assert np.abs(by_hand[:, :, 0:3] - agdi[:, :, 0:3]).max() > 1e-4  # the correction does act


def test_the_integral_resets_with_the_episode(load_script):
    mod = load_script("integral_headroom")
    from quad_gym import X4_FLYER

    c = mod.IntegralAGDI(X4_FLYER, 0.01, 3, 2.0)
    meas, ref = np.zeros((3, 12)), np.zeros((3, 12))
    meas[:, 0] = 1.0
    for _ in range(5):
        c.compute(meas, ref)
    np.testing.assert_allclose(c.integral[:, 0], 0.05)
    c.reset(np.array([True, False, True]))
    np.testing.assert_array_equal(c.integral[:, 0], [0.0, 0.05, 0.0])
