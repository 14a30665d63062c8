"""Figure: the bundled TAB on robots 0.7x ours, as it is and with `--robot-length auto`.

    python experiments/figures/robot_length.py [--data data/synth_eval_s070] [--out docs/robot_length.jpg]

The data: `python experiments/tab/rescaled_set.py --src data/synth_eval --out data/synth_eval_s070
--scale 0.7` (the seed-7 test stills shrunk about the frame's centre, a higher camera).  Takes ~30 s
(the length is measured on the first 8 stills, one compile per round).  Each tile crops the pool and
enlarges it 1.5x; labels are drawn as small white rings under the predictions.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[2]


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", default=str(ROOT / "data" / "synth_eval_s070"))
    p.add_argument("--out", default=str(ROOT / "docs" / "robot_length.jpg"))
    p.add_argument("--images", type=int, nargs="+", default=[0, 3], help="which test stills to show")
    args = p.parse_args()
    sys.path.insert(0, str(ROOT / "experiments" / "tab"))
    from evaluate import draw

    from fishjax.data import load_split
    from fishjax.data.coco import read_image
    from fishjax.tab.predict import Predictor, estimate_robot_length

    coco = load_split(args.data, "testImages")
    length, _ = estimate_robot_length([read_image(s) for s in coco.samples[:8]])
    runs = (
        ("as it is (448x288)", Predictor.from_file()),
        (f"--robot-length auto: {length:.1f} px", Predictor.from_file(robot_length=length)),
    )
    rows = []
    for i in args.images:
        s = coco.samples[i]
        img = read_image(s)
        tiles = []
        for title, predictor in runs:
            tile = img.copy()
            for k in s.keypoints:
                for x, y, v in k:
                    if v > 0:
                        cv2.circle(tile, (int(round(x)), int(round(y))), 6, (255, 255, 255), 1, cv2.LINE_AA)
            tile = draw(tile, predictor.predict_images([img])[0])[72:408, 113:639]  # the pool
            tile = cv2.resize(tile, None, fx=1.5, fy=1.5, interpolation=cv2.INTER_CUBIC)
            cv2.putText(tile, title, (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.65, (255, 255, 255), 2, cv2.LINE_AA)
            tiles.append(tile)
        rows.append(np.hstack(tiles))
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(args.out, np.vstack(rows), [cv2.IMWRITE_JPEG_QUALITY, 85])
    print(f"robot length {length:.1f} px -> {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
