#!/bin/sh
# Retrain the shipped from-scratch tracker train/policies/ppo_tracker (round 16 of issue 14.3):
# 1. round 15's set (its own script; it packages itself as train/policies/ppo_tracker, the source set here);
# 2. its five runs warm-started (run k from run k) and trained 4.5 M steps on round 14's mix at learning rate 1e-4
#    with the centimetre tracking reward 0.5 exp(-|e|^2 / (2 cm)^2) (cand_trk16.json: seed base 2.5e8);
# 3. each run's checkpoint chosen on validation seeds, as in round 11; packaged as train/policies/ppo_tracker.
# About 5.5 h for step 1 and 40 min for step 2 (its runs one after the other) on this 2-core machine.
# Usage: sh retrain_ppo_tracker.sh [OUTPUT_DIR] (default runs/retrain_r16)
set -e
OUT=${1:-runs/retrain_r16}
D=benchmarks/results/scratch_tracker
sh $D/round15/retrain_ppo_tracker.sh "$OUT"
python -m quad_gym.cli train --config $D/round16/cand_trk16.json --seeds 5 --init-policy train/policies/ppo_tracker \
    --output "$OUT" --no-progress
python -m quad_gym.cli select "$OUT/trk16" --targets hover_gusts=1.5,waypoints=1.5 --survival hard=0.75 \
    --episodes 16 --seed 1500000000
python -m train.ship_set "$OUT/trk16" ppo_tracker --checkpoint selected
