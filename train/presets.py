"""Named training presets: ``quad-gym train --preset NAME`` starts from these TrainConfig fields.

``hover-fast`` -- time to a flying policy (benchmarks/time_to_hover.py measures it)
    PPO from scratch on the hover task under the paper's wind (``"paper"``: 3 m/s mean,
    1 m/s gust, Dryden turbulence), nominal plant with a random motor lag, random start offsets
    up to 0.1 m (``initial_noise=0.1``, as validation's and the test's). Learning stops at the
    first validation evaluation (16 episodes of 10 s on the validation seeds) with no crash and
    position RMSE <= 0.095 m (``stop_rmse``; the target on the test seeds is <= 0.10 m, with
    0 crashes in 100). Those two (docs/experiments.md, "Hover-fast starts and stop bound") took
    the median steps to the stop from 0.45 M to 0.35 M on the study's seeds; the shipped
    ``ppo_hover_fast`` set was trained before them (its recipe keeps 0.3 and 0.08).
    What it combines (train/README.md "Presets" has the A/B runs, validation seeds only):
    collective-thrust + body-torque actions (``action_mode="wrench"``, allocated by the
    mixer) instead of four rotor speeds; gSDE exploration (``use_sde``, noise resampled
    every 4 steps, ``log_std_init=-2``) instead of white Gaussian noise; learning rate
    3e-3; the hover action prior (``action_bias="hover"``); the error-integral
    observation (``obs_error_integral``) that removes the steady offset the mean wind
    pushes a memoryless policy into; short 5 s episodes; many small PPO iterations
    (128 envs x 32 steps, 4 epochs of 1024-minibatches); and an 80 ms low-pass on the
    actions (``action_time_constant=0.08``), without which the learned thrust and
    torques switch bang-bang (~150 rad/s of rotor chatter per step, against ~1 with it); and
    motors that lag by 0 to 40 ms per episode (``randomize={"motor_tau": ("abs", 0, 0.04)}``),
    without which the policies lean on thrust that appears at once and lose 1.7-3x their
    accuracy when the motors lag 30 ms (not flyable, :mod:`quad_gym.flyable`; docs/experiments.md).
"""

from __future__ import annotations

__all__ = ["PRESETS", "preset"]

PRESETS: dict[str, dict] = {
    "hover-fast": dict(
        algo="ppo", task="hover", wind="paper", randomize={"motor_tau": ["abs", 0.0, 0.04]}, initial_noise=0.1,
        episode_length=5.0,
        action_mode="wrench", total_timesteps=3_000_000, num_envs=128, n_steps=32, batch_size=1024, n_epochs=4,
        learning_rate=3e-3, gamma=0.98, use_sde=True, sde_sample_freq=4, log_std_init=-2.0, action_bias="hover",
        obs_error_integral=0.5, action_time_constant=0.08,
        eval_freq=50_000, eval_episodes=16, eval_episode_length=10.0, eval_initial_noise=0.1, select_by="rmse",
        stop_rmse=0.095,
        checkpoint_freq=0, max_wall_s=600.0, tensorboard=False,
    ),
}


def preset(name: str) -> dict:
    """A copy of the preset's TrainConfig fields; an unknown name raises ``ValueError`` naming it."""
    if name not in PRESETS:
        raise ValueError(f"--preset {name!r}: unknown preset; allowed: {sorted(PRESETS)}")
    return dict(PRESETS[name])
