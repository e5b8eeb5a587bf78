#!/bin/sh
# Retrain the shipped from-scratch tracker train/policies/ppo_tracker (round 15 of issue 14.3): round 14's recipe
# (round 11's set, then each run warm-started with the fine-error observation and trained 9 M steps on the
# five-part mix), shipped with each run's final policy instead of round 14's selected checkpoints.
# About 4 h for round 11's set and 90 min for round 14's stage on this 2-core machine.
# Usage: sh retrain_ppo_tracker.sh [OUTPUT_DIR] (default runs/retrain_r15)
set -e
OUT=${1:-runs/retrain_r15}
sh benchmarks/results/scratch_tracker/round14/retrain_ppo_tracker.sh "$OUT"
python -m train.ship_set "$OUT/both14" ppo_tracker --checkpoint final
