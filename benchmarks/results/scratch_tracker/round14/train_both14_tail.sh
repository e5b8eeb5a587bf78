#!/bin/sh
# Round 14: runs 4 and 3 of the both14 set, trained beside `quad-gym train --config cand_both14.json --seeds 5`
# (which trains runs 0, 1, 2 and then stops at run 3's existing folder), each with the config train_set gives it.
set -e
D=benchmarks/results/scratch_tracker/round14
for k in 4 3; do
    python -m quad_gym.cli train --config $D/cand_both14.json --seed $((200000000 + k * 10000000)) \
        --output runs/scratch_r14/both14 --name seed$((200000000 + k * 10000000)) \
        --set init_policy=\"train/policies/ppo_tracker/seed$((k * 10000000))\" --no-progress
done
