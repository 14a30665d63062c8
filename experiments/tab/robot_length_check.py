"""Parsing's length gates follow the model's robot length: the bundled weights scored on the
seed-7 test stills with `robot_length_px` at its default (53.0), at the value training now measures on
the labels (53.68), and run on a 1.08x larger input (448x320) with the gates left at 53 px or scaled.

    fishjax synth --out data/synth_eval --seed 7 --train-images 0 --test-images 300 --train-frames 0 --test-frames 0
    python experiments/tab/robot_length_check.py     # ~4 min here; one line per row

Printed for stage 4 (the weights bundled then; 1.5x tail gate), AP all / touching / apart: 416x288 at 53.0: 0.920 / 0.839 / 0.981; at 53.68: 0.920 /
0.838 / 0.981; 448x320 at 53.0: 0.897 / 0.819 / 0.957; 448x320 at 57.08: 0.931 / 0.857 / 0.983.
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
ROWS = [((288, 416), 53.0), ((288, 416), 53.68), ((320, 448), 53.0), ((320, 448), 53.0 * 448 / 416)]


def main() -> int:
    sys.path.insert(0, str(ROOT / "experiments" / "tab"))
    from evaluate import touching_images

    from fishjax.data import load_split
    from fishjax.eval import evaluate_pose
    from fishjax.tab.predict import Predictor
    from fishjax.tab.weights import load_weights

    coco = load_split(ROOT / "data" / "synth_eval", "testImages")
    touching = touching_images(coco)
    subsets = {"all": None, "touching": touching, "apart": {s.image_id for s in coco.samples} - touching}
    model_cfg, variables = load_weights(None)
    for hw, length in ROWS:
        predictor = Predictor(dataclasses.replace(model_cfg, input_hw=hw, robot_length_px=length), variables)
        results = predictor.predict_coco(coco, progress=False)
        ap = {name: round(evaluate_pose(coco, results, image_ids=ids)["AP"], 4) for name, ids in subsets.items()}
        print(f"input {hw[1]}x{hw[0]}, robot_length_px {length:.2f}: AP {ap}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
