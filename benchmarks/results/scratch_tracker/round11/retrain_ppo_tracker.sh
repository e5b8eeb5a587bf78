#!/bin/sh
# Retrain the shipped from-scratch tracker train/policies/ppo_tracker (round 11 of issue 14.3).
# Round 10's runs (round 9's cand_rates_wp.json: 5 runs x 9 M steps, each trained on to 18 M and 27 M steps),
# then each run trained on to 36 M steps with the random-trajectory part of the mix under the hard scenario's
# conditions (its wind and +-30 % parameter errors); each run's checkpoint chosen within that last stage on
# validation seeds by quad-gym select, with hard survival as a third target; packaged with those checkpoints.
# About 30 min per run on this 2-core machine with two runs at once.
# Usage: sh retrain_ppo_tracker.sh [OUTPUT_DIR] (default runs/retrain_r11)
set -e
OUT=${1:-runs/retrain_r11}
SET=$OUT/rates_wp
HARD='{"waypoints": {"episode_length": 31.75, "initial_noise": 0.1, "randomize": "none", "wind": "none"}, "random": {"randomize": "uniform30", "wind": {"preset": "severe_turbulence", "speed": 8.0, "random_direction": true, "gust_amplitude": 3.0, "gust_period": 6.0}}}'
# round 10's runs, trained by its own script (which also selects and packages round 10's set on the way)
sh benchmarks/results/scratch_tracker/round10/retrain_ppo_tracker.sh "$OUT"
for s in 0 10000000 20000000 30000000 40000000; do
    python -m quad_gym.cli train --resume "$SET/seed$s" --timesteps 36000000 --set max_wall_s=3600 \
        --set "task_env=$HARD" --no-progress
done
python -m quad_gym.cli select "$SET" --targets hover_gusts=1.5,waypoints=1.5 --survival hard=0.75 --since 27000000 \
    --episodes 16 --seed 1500000000
python -m train.ship_set "$SET" ppo_tracker --checkpoint selected
