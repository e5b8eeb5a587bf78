"""Learned policies for quad_gym (stable-baselines3); the benchmark that compares them is ``bench/``.

Training side: :mod:`train.vec_env` (SB3 adapter over the batched env), :mod:`train.config`
(run configuration, in sections), :mod:`train.train` (``train(config)``), :mod:`train.cli` (``quad-gym train``,
generated from the config), :mod:`train.recipe` (the shipped entrants' recipes, ``train/recipes/*.toml``),
:mod:`train.inference.policy` (``load_policy``), :mod:`train.inference.actor` (exact float64 actor inference),
:mod:`train.evaluate` (held-out evaluation), :mod:`train.ppo_throughput` (PPO env-steps/s).
Shipped policies: ``train/policies/<name>/``.
Nothing here is imported by ``quad_gym`` itself, and importing this package imports
neither torch nor stable-baselines3.
"""
