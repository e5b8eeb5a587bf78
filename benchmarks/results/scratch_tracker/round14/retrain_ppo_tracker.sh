#!/bin/sh
# Retrain round 14 of issue 14.3's from-scratch tracker (shipped as train/policies/ppo_tracker by round 14, then
# replaced by round 15's final policies of the same runs: round15/retrain_ppo_tracker.sh).
# 1. round 11's set (its own script; it packages itself as train/policies/ppo_tracker, the source set here);
# 2. its five runs warm-started (run k from run k) with the fine-error observation, 9 M steps on the five-part mix
#    that keeps the calm random part and adds the hard one beside it (cand_both14.json: seed base 2e8);
# 3. each run's checkpoint chosen on validation seeds, as in round 11; packaged as train/policies/ppo_tracker.
# About 4 h for step 1 and 90 min for step 2 (its runs one after the other) on this 2-core machine.
# Usage: sh retrain_ppo_tracker.sh [OUTPUT_DIR] (default runs/retrain_r14)
set -e
OUT=${1:-runs/retrain_r14}
D=benchmarks/results/scratch_tracker
sh $D/round11/retrain_ppo_tracker.sh "$OUT/r11"
python -m quad_gym.cli train --config $D/round14/cand_both14.json --seeds 5 --init-policy train/policies/ppo_tracker \
    --output "$OUT" --no-progress
python -m quad_gym.cli select "$OUT/both14" --targets hover_gusts=1.5,waypoints=1.5 --survival hard=0.75 \
    --episodes 16 --seed 1500000000
python -m train.ship_set "$OUT/both14" ppo_tracker --checkpoint selected
