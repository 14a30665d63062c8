"""The template baseline's defaults (fishjax.baselines.template.TemplateConfig), picked on tuning videos.

    for s in 102 103 104 105; do python -m fishjax synth --out data/paper/seed$s --seed $s --train-images 0 \
        --test-images 0 --train-frames 0 --test-frames 200 --robots 5 --quiet; done
    python experiments/paper/template_tune.py

Seeds 102-105 (200 frames, 5 robots; 103 and 105 with collisions) are not the test video of
fig_9_10.py (seed 101).  A small grid over the template side, the score threshold and the misses
allowed before a robot is lost; the pick is the highest mean MOTA over the four videos (ties: mean
IDF1).  About 3 minutes on this machine.  Writes results/template_tune.json: every cell's mean
MOTA, IDF1 and body RMSE, and the pick, which TemplateConfig's defaults must equal.
"""

from __future__ import annotations

import itertools
import json
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

from fishjax.baselines.template import TemplateConfig, track_template
from fishjax.track.evaluate import evaluate_tracks

ROOT = Path(__file__).resolve().parents[2]
SEEDS = (102, 103, 104, 105)
GRID = {"patch_px": (15, 17, 21), "min_score": (0.4, 0.5, 0.6), "max_coast": (5, 12)}


def main() -> None:
    cells = []
    with tempfile.TemporaryDirectory() as tmp:
        for values in itertools.product(*GRID.values()):
            cfg = replace(TemplateConfig(), **dict(zip(GRID, values)))
            scores = []
            for s in SEEDS:
                gt = ROOT / f"data/paper/seed{s}/testing/testVideos.json"
                out = Path(tmp) / f"s{s}.csv"
                track_template(gt, out, cfg)
                scores.append(evaluate_tracks(gt, out))
            cell = dict(zip(GRID, values))
            for k in ("mota", "idf1", "rmse_body"):
                cell[k] = round(float(np.mean([r[k] for r in scores])), 4)
            cells.append(cell)
            print(json.dumps(cell), flush=True)
    pick = max(cells, key=lambda c: (c["mota"], c["idf1"]))
    out = {"seeds": SEEDS, "grid": GRID, "cells": cells, "pick": pick}
    path = Path(__file__).with_name("results") / "template_tune.json"
    path.parent.mkdir(exist_ok=True)
    path.write_text(json.dumps(out, indent=1))
    print("pick", json.dumps(pick), "->", path)


if __name__ == "__main__":
    main()
