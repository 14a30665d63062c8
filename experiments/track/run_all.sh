#!/usr/bin/env bash
# The tracking results of experiments/track/README.md, in order (about 10 minutes here: the videos'
# tracking took 7 min beside a training run, the two benches 3 min).  Usage: bash experiments/track/run_all.sh [TAB_WEIGHTS]
set -euo pipefail
cd "$(dirname "$0")/../.."
CKPT=${1:-}
CK=${CKPT:+--checkpoint $CKPT}
R=experiments/track/results
RUNS=experiments/track/runs
mkdir -p $R $RUNS
fj() { python -m fishjax "$@"; }
video() {  # video NAME SEED FRAMES ROBOTS: a synthetic test video (no training set uses these seeds)
  [ -f data/track/$1/testing/testVideos.json ] || \
    fj synth --out data/track/$1 --seed $2 --train-images 0 --test-images 0 --train-frames 0 --test-frames $3 --robots $4 --quiet
}
track() {  # track NAME ROBOTS [more track options]: tracks and scores -> $R/eval_NAME.json
  local name=$1 robots=$2; shift 2
  fj track data/track/$name/testing/testVideos.json --out $RUNS/$name/tracks.csv --robots $robots $CK --quiet "$@"
  fj eval track --gt data/track/$name/testing/testVideos.json --tracks $RUNS/$name/tracks.csv --json > $R/eval_$name.json
}
# 1. association alone (label-fed detector) on seed 101's 200 frames
video seed101 101 200 5
python experiments/track/label_driven.py --gt data/track/seed101/testing/testVideos.json --out $R/label_driven.json
# 2. the loop with TAB on four 200-frame, 5-robot videos (exactly-N), and seed 101 with N unknown
for s in 101 201 202 203; do video seed$s $s 200 5; track seed$s 5; done
fj track data/track/seed101/testing/testVideos.json --out $RUNS/seed101_free/tracks.csv $CK --quiet
fj eval track --gt data/track/seed101/testing/testVideos.json --tracks $RUNS/seed101_free/tracks.csv --json > $R/eval_seed101_free.json
# 3. a minute of video (1500 frames) with 5 and with 8 robots
video long5_s301 301 1500 5; track long5_s301 5
video long8_s302 302 1500 8; track long8_s302 8
# 4. speed: 200 frames of 5 robots, and a minute of 8 robots (with its scores)
fj bench track $CK --json > $R/bench_track.json
fj bench track --frames 1500 --robots 8 $CK --json > $R/bench_track_1500_r8.json
for f in $R/eval_seed*.json $R/eval_long*.json $R/bench_track*.json; do echo "$f"; cat "$f"; echo; done
