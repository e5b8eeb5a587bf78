#!/bin/sh
# Retrain the shipped from-scratch tracker train/policies/ppo_tracker (round 10 of issue 14.3).
# Round 9's recipe (cand_rates_wp.json: 5 runs x 9 M steps), each run trained on to 18 M and then 27 M steps
# (each --resume reseeds its envs at seed + steps + i, as the shipped runs were), every run's checkpoint chosen
# on validation seeds by quad-gym select, packaged with those checkpoints. About 25 min per run on this 2-core
# machine with two runs at once. Usage: sh retrain_ppo_tracker.sh [OUTPUT_DIR] (default runs/retrain_r10)
set -e
OUT=${1:-runs/retrain_r10}
SET=$OUT/rates_wp
python -m quad_gym.cli train --config benchmarks/results/scratch_tracker/round9/cand_rates_wp.json --seeds 5 \
    --name rates_wp --output "$OUT" --no-progress
for s in 0 10000000 20000000 30000000 40000000; do
    for n in 18000000 27000000; do
        python -m quad_gym.cli train --resume "$SET/seed$s" --timesteps $n --set max_wall_s=3600 --no-progress
    done
done
python -m quad_gym.cli select "$SET" --targets hover_gusts=1.5,waypoints=1.5 --episodes 16 --seed 1500000000
python -m train.ship_set "$SET" ppo_tracker --checkpoint selected
