"""Score TAB weights the DESIGN.md way on a synthetic test set, apart for frames with touching robots,
and draw its predictions on the real frames of ../shared/real.

    fishjax synth --out data/synth_eval --seed 7 --train-images 0 --test-images 300 --train-frames 0 --test-frames 0
    python experiments/tab/evaluate.py [--weights fishjax/weights/tab.msgpack] [--data data/synth_eval]

Writes experiments/tab/results/eval_<name>.json ({"all", "touching", "apart"}: the `fishjax eval
pose --json` keys + image counts) and docs/real_overlays.jpg (the four real samples with boxes,
head (red) - body (yellow) - tail (blue) skeletons and scores).  A frame is "touching" when the
midlines (head-body-tail polylines) of two of its robots come within 14 px, i.e. their outlines
meet (a robot is ~13 px wide at its widest).  ~2 min here.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[2]
TOUCH_PX = 14.0


def segment_distance(p0, p1, q0, q1) -> float:
    """Shortest distance between 2D segments p0-p1 and q0-q1 (no intersection test needed for
    touching: crossing midlines are < TOUCH_PX apart at their ends' projections or cross)."""

    def point_seg(p, a, b):
        ab = b - a
        t = np.clip(np.dot(p - a, ab) / max(np.dot(ab, ab), 1e-9), 0, 1)
        return float(np.linalg.norm(p - (a + t * ab)))

    d = min(point_seg(p0, q0, q1), point_seg(p1, q0, q1), point_seg(q0, p0, p1), point_seg(q1, p0, p1))

    # proper crossing
    def orient(a, b, c):
        return np.sign((b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]))

    if orient(p0, p1, q0) * orient(p0, p1, q1) < 0 and orient(q0, q1, p0) * orient(q0, q1, p1) < 0:
        return 0.0
    return d


def touching_images(coco) -> set:
    """image_ids with two robots whose labelled midlines come within TOUCH_PX."""
    out = set()
    for s in coco.samples:
        kps = s.keypoints
        for i in range(len(kps)):
            for j in range(i + 1, len(kps)):
                segs_i = [
                    (kps[i, a, :2], kps[i, a + 1, :2]) for a in range(2) if kps[i, a, 2] > 0 and kps[i, a + 1, 2] > 0
                ]
                segs_j = [
                    (kps[j, a, :2], kps[j, a + 1, :2]) for a in range(2) if kps[j, a, 2] > 0 and kps[j, a + 1, 2] > 0
                ]
                if any(segment_distance(*a, *b) < TOUCH_PX for a in segs_i for b in segs_j):
                    out.add(s.image_id)
    return out


def score(weights, data, flip: bool = False, robot_length: float | None = None, refine=False) -> dict:
    from fishjax.data import load_split
    from fishjax.eval import evaluate_pose
    from fishjax.tab.predict import Predictor

    coco = load_split(data, "testImages")
    frame_wh = (coco.samples[0].width, coco.samples[0].height)
    predictor = Predictor.from_file(weights, flip=flip, robot_length=robot_length, frame_wh=frame_wh, refine=refine)
    results = predictor.predict_coco(coco)
    touching = touching_images(coco)
    apart = {s.image_id for s in coco.samples} - touching
    keys = ("AP", "AP50", "AP75", "PCK2", "PCK5", "PCK10", "rmse_head", "rmse_body", "rmse_tail")
    out = {}
    for name, ids in (("all", None), ("touching", touching), ("apart", apart)):
        r = evaluate_pose(coco, results, image_ids=ids)
        out[name] = {k: r.get(k) for k in keys}
        out[name]["images"] = len(coco.samples) if ids is None else len(ids)
    out["input_hw"] = list(predictor.model_cfg.input_hw)
    out["robots_predicted"] = len(results)
    out["robots_labelled"] = int(sum(len(s.keypoints) for s in coco.samples))
    return out


def draw(img, robots) -> np.ndarray:
    img = img.copy()
    colours = [(0, 0, 255), (0, 255, 255), (255, 0, 0)]
    for r in robots:
        x, y, w, h = (int(round(v)) for v in r["bbox"])
        cv2.rectangle(img, (x, y), (x + w, y + h), (0, 255, 0), 1)
        kp = r["keypoints"]
        pts = [tuple(int(round(v)) for v in kp[k, :2]) for k in range(3)]
        cv2.polylines(img, [np.array(pts)], False, (255, 255, 255), 1, cv2.LINE_AA)
        for k in range(3):
            if kp[k, 2] > 0:
                cv2.circle(img, pts[k], 4, colours[k], -1, cv2.LINE_AA)
        cv2.putText(img, f"{r['score']:.2f}", (x, max(10, y - 3)), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 255, 0), 1)
    return img


def real_overlays(weights, out_path, flip: bool = False, robot_length: float | None = None, refine=False) -> list[dict]:
    from fishjax.tab.predict import Predictor

    predictor = Predictor.from_file(weights, flip=flip, robot_length=robot_length, frame_wh=(750, 480), refine=refine)
    files = sorted((ROOT.parent / "shared" / "real").glob("sample*.jpg"))
    tiles, found = [], []
    for f in files:
        img = cv2.imread(str(f))
        robots = predictor.predict_images([img])[0]
        found.append({"file": f.name, "robots": len(robots), "scores": [round(r["score"], 2) for r in robots]})
        tile = draw(img, robots)
        cv2.putText(tile, f"{f.name}: {len(robots)} robots", (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 2)
        tiles.append(cv2.resize(tile, (752, 480)))
    if tiles:
        while len(tiles) % 2:
            tiles.append(np.zeros_like(tiles[0]))
        grid = np.vstack([np.hstack(tiles[i : i + 2]) for i in range(0, len(tiles), 2)])
        Path(out_path).parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(out_path), grid, [cv2.IMWRITE_JPEG_QUALITY, 85])
    return found


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--weights", default=str(ROOT / "fishjax" / "weights" / "tab.msgpack"))
    p.add_argument("--data", default=str(ROOT / "data" / "synth_eval"))
    p.add_argument("--name", default=None, help="results name (default: the weights file's stem)")
    p.add_argument("--no-real", action="store_true")
    p.add_argument("--flip", action="store_true", help="flip averaging (fishjax predict --flip)")
    p.add_argument(
        "--robot-length",
        type=float,
        default=None,
        metavar="PX",
        help="the robots' head-body-tail length in the test frames (fishjax predict --robot-length)",
    )
    p.add_argument(
        "--refine",
        nargs="?",
        const=True,
        default=False,
        metavar="REFINER",
        help="move the parts with the keypoint refiner (fishjax predict --refine): the bundled one, or the file given",
    )
    p.add_argument(
        "--real-out",
        default=None,
        help="the real frames' overlay image (default docs/real_overlays.jpg, _flip.jpg with --flip)",
    )
    args = p.parse_args()
    from fishjax.runtime import enable_compilation_cache

    enable_compilation_cache()
    suffix = ("_flip" if args.flip else "") + ("_refiner" if args.refine else "")
    name = args.name or Path(args.weights).stem + suffix
    result = score(
        args.weights,
        args.data,
        flip=args.flip,
        robot_length=args.robot_length,
        refine=args.refine,
    )
    result["flip"] = args.flip
    result["refine"] = args.refine
    result["robot_length"] = args.robot_length
    if not args.no_real:
        real_out = args.real_out or ROOT / "docs" / f"real_overlays{suffix}.jpg"
        result["real"] = real_overlays(
            args.weights, real_out, flip=args.flip, robot_length=args.robot_length, refine=args.refine
        )
    out = ROOT / "experiments" / "tab" / "results" / f"eval_{name}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1))
    print(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
