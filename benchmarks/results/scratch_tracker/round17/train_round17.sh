#!/bin/sh
# Round 17: trk16's runs (copied to runs/scratch_r17/trk17 and trk17w) trained on from 4.5 M to 9 M steps, the two
# candidates at once (one process each, its runs one after the other).
# Usage: sh train_round17.sh trk17|trk17w [SET_DIR] (default runs/scratch_r17/<candidate>)
set -e
case "$1" in
    trk17) EXTRA="" ;;
    trk17w) EXTRA="--set tracking_reward=1.0" ;;
    *) echo "usage: sh train_round17.sh trk17|trk17w [SET_DIR]" >&2; exit 2 ;;
esac
SET=${2:-runs/scratch_r17/$1}
for k in 0 1 2 3 4; do
    python -m quad_gym.cli train --resume "$SET/seed$((250000000 + k * 5000000))" --timesteps 9000000 \
        $EXTRA --no-progress
done
