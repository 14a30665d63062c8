#!/usr/bin/env bash
# The tracking results of experiments/track/README.md, in order (about 10 minutes on this machine
# with the CPU free; the TAB run dominates).  Usage: bash experiments/track/run_all.sh [TAB_WEIGHTS]
set -euo pipefail
cd "$(dirname "$0")/../.."
CKPT=${1:-}
CK=${CKPT:+--checkpoint $CKPT}
R=experiments/track/results
RUNS=experiments/track/runs
mkdir -p $R $RUNS
# 1. the test video: 200 frames, 5 robots, seed 101 (no training set uses it)
[ -f data/track/seed101/testing/testVideos.json ] || \
  fishjax synth --out data/track/seed101 --seed 101 --train-images 0 --test-images 0 --train-frames 0 --test-frames 200 --robots 5
GT=data/track/seed101/testing/testVideos.json
# 2. association alone (label-fed detector)
python experiments/track/label_driven.py --gt $GT --out $R/label_driven.json
# 3. the full loop with TAB, exactly-N and N unknown; scores
python -m fishjax.track.cli track $GT --out $RUNS/seed101_n5/tracks.csv --robots 5 --render $RUNS/seed101_n5/overlay.mp4 $CK --quiet
python -m fishjax.track.cli eval track --gt $GT --tracks $RUNS/seed101_n5/tracks.csv --json > $R/eval_seed101_n5.json
python -m fishjax.track.cli track $GT --out $RUNS/seed101_free/tracks.csv $CK --quiet
python -m fishjax.track.cli eval track --gt $GT --tracks $RUNS/seed101_free/tracks.csv --json > $R/eval_seed101_free.json
# 4. speed
python -m fishjax.track.cli bench track $CK --json > $R/bench_track.json
cat $R/eval_seed101_n5.json $R/eval_seed101_free.json $R/bench_track.json
