#!/bin/sh
# Retrain the shipped from-scratch tracker train/policies/ppo_tracker (round 17 of issue 14.3):
# 1. round 16's runs (its own script: round 15's set, then trk16's five warm-started runs, 4.5 M steps each; it
#    packages round 16's set as train/policies/ppo_tracker on the way);
# 2. those five runs trained on from 4.5 M to 9 M steps with the centimetre tracking reward's weight doubled
#    (tracking_reward 1.0; round 17's trk17w, which trained copies of them: runs/scratch_r17/trk17w);
# 3. each run's final policy packaged as train/policies/ppo_tracker.
# About 6 h for step 1 and 40 min for step 2 on this 2-core machine.
# Usage: sh retrain_ppo_tracker.sh [OUTPUT_DIR] (default runs/retrain_r17)
set -e
OUT=${1:-runs/retrain_r17}
sh benchmarks/results/scratch_tracker/round16/retrain_ppo_tracker.sh "$OUT"
sh benchmarks/results/scratch_tracker/round17/train_round17.sh trk17w "$OUT/trk16"
python -m train.ship_set "$OUT/trk16" ppo_tracker --checkpoint final
