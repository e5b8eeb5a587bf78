"""Gain tuning of the controllers on the project's one runner (:mod:`baselines.rollout`).

* :mod:`.objective`: the score of a run and of a gain set, from the runner's per-episode
  records (:mod:`quad_gym.metrics` definitions), with named weights;
* :mod:`.search`: the two search engines, a (1+lambda) random search and a (mu, lambda)
  evolution strategy, both on log-gains within bounds;
* :mod:`.agdi`: AGDI / GDI (``python -m baselines.tuning.agdi --help``) and its validation report
  (``--report``: held-out seeds, rotor-lag sweep, ablations);
* :mod:`.pid_se3`: PID and SE(3) (``python -m baselines.tuning.pid_se3 --help``);

Every candidate of a round is flown in one batch: one controller with per-env gain rows
(``set_env_gains``) over the episodes of every scenario, side by side
(:func:`baselines.rollout.run_episodes` with a list of scenarios), traces off.
"""
