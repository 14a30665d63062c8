"""Where the pose estimator puts the parts of real robots: scores, errors along and across the body
axis, and a figure of every labelled real robot beside a synthetic one in the same pose.

    python experiments/real/diagnose.py [--weights fishjax/weights/tab.msgpack] [--no-refine] [--name NAME]

Scores the four labelled real frames of ../shared/real (samples.json) the DESIGN.md way, and splits
each matched keypoint's error into its component along the robot's axis (+ = towards the tail for the
body and tail, towards the snout for the head: a tail that lands short is negative) and across it.
Writes experiments/real/results/diagnosis_<name>.json and docs/real_diagnosis_<name>.jpg: per robot a
3x crop with the labels (circles) and the predictions (crosses; red head, green body, blue tail), and
beside it a synthetic robot of the current renderer at the same scale and pose.  ~1 min here.

The labels are for measuring only: nothing here is fitted to them.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[2]
REAL = ROOT.parent / "shared" / "real" / "samples.json"
ZOOM = 3
HALF = 56  # crop half-size, native px
COLOURS = ((60, 60, 255), (60, 220, 60), (255, 120, 40))  # BGR head, body, tail


def axis_errors(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """Errors along and across the robot axis: pred, gt (n, 3, 2) px -> (n, 3, 2) [along, across].

    Axes from the labels: head along body->head, body along head->tail, tail along body->tail; "along"
    is positive outwards for head and tail and towards the tail for the body."""

    def unit(v):
        return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-9)

    axes = np.stack([unit(gt[:, 0] - gt[:, 1]), unit(gt[:, 2] - gt[:, 0]), unit(gt[:, 2] - gt[:, 1])], axis=1)
    normals = np.stack([-axes[..., 1], axes[..., 0]], axis=-1)
    d = pred - gt
    return np.stack([(d * axes).sum(-1), (d * normals).sum(-1)], axis=-1)


def matched(coco, results) -> list[tuple[object, np.ndarray, np.ndarray]]:
    """[(sample, gt (k, 3, 2), pred (k, 3, 2))] per image, robots paired by `match_image`."""
    from fishjax.eval.pose import match_image

    by_image: dict = {}
    for r in results:
        by_image.setdefault(str(r["image_id"]), []).append(np.array(r["keypoints"], np.float64).reshape(3, 3))
    out = []
    for s in coco.samples:
        preds = np.array(by_image.get(str(s.image_id), np.zeros((0, 3, 3))))
        gi, pi = match_image(preds.reshape(-1, 3, 3), s.keypoints)
        out.append((s, s.keypoints[gi, :, :2].astype(np.float64), preds.reshape(-1, 3, 3)[pi, :, :2]))
    return out


def synthetic_like(gt: np.ndarray, seed: int) -> np.ndarray:
    """A synthetic robot of the current renderer in the labelled pose, on its own water: (2H, 2H, 3).

    The camera's scale makes the robot as long as the label (head-body-tail polyline); the head points
    along body->head and the three joints share the bend that puts the tail where it is labelled."""
    import jax.numpy as jnp

    from fishjax.render.camera import Camera
    from fishjax.render.geometry import geometry_m
    from fishjax.render.scene import draw_robots, finish, make_scene, to_pixels, water
    from fishjax.sim import kinematics as kin

    length_px = np.linalg.norm(gt[0] - gt[1]) + np.linalg.norm(gt[2] - gt[1])
    cam = Camera(px_per_m=length_px / kin.S_TAIL_M)
    body_m = np.array([1.0, 1.0], np.float32)  # mid-water on the left half of the pool
    heading = np.arctan2(*(gt[0] - gt[1])[::-1])
    tail_dir = np.arctan2(*(gt[1] - gt[2])[::-1])  # the rear links point from tail to body
    bend = (tail_dir - heading + np.pi) % (2 * np.pi) - np.pi
    q = jnp.full((1, 3), bend / 3.0)
    geom = {k: np.asarray(v) for k, v in geometry_m(jnp.asarray(body_m[None]), jnp.array([heading]), q).items()}
    scene = make_scene(np.random.default_rng(seed), 1, camera=cam)
    img = water(scene, 0)
    draw_robots(img, scene, to_pixels(geom, cam, np.ones(1, bool)))
    img = finish(img, scene, 0)
    return crop(img, cam.to_px(body_m))


def crop(img: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """(2 HALF, 2 HALF, 3) window of img around centre (px), edge-padded."""
    pad = cv2.copyMakeBorder(img, HALF, HALF, HALF, HALF, cv2.BORDER_REPLICATE)
    x, y = np.round(centre).astype(int) + HALF
    return pad[y - HALF : y + HALF, x - HALF : x + HALF].copy()


def draw_points(tile: np.ndarray, gt: np.ndarray, pred: np.ndarray | None, centre: np.ndarray) -> np.ndarray:
    """A 4x tile with labels as circles and predictions as crosses."""
    big = cv2.resize(tile, None, fx=ZOOM, fy=ZOOM, interpolation=cv2.INTER_CUBIC)

    def to_tile(p):
        return tuple(np.round((p - centre + HALF) * ZOOM + (ZOOM - 1) / 2).astype(int).tolist())

    for j in range(3):
        cv2.circle(big, to_tile(gt[j]), 6, COLOURS[j], 2, cv2.LINE_AA)
        if pred is not None:
            cv2.drawMarker(big, to_tile(pred[j]), COLOURS[j], cv2.MARKER_CROSS, 14, 2, cv2.LINE_AA)
    return big


def figure(pairs, out: Path, title: str) -> None:
    tiles = []
    for s, gts, preds in pairs:
        img = cv2.imread(str(s.path))
        for gt, pred in zip(gts, preds, strict=True):
            real = draw_points(crop(img, gt[1]), gt, pred, gt[1])
            synth = draw_points(synthetic_like(gt, seed=len(tiles)), gt, None, gt[1])  # same pose, centred
            tiles.append(np.concatenate([real, np.full((real.shape[0], 4, 3), 255, np.uint8), synth], axis=1))
    cols = 3
    blank = np.full_like(tiles[0], 255)
    tiles += [blank] * (-len(tiles) % cols)
    rows = [
        np.concatenate([np.pad(t, ((4, 4), (4, 4), (0, 0)), constant_values=255) for t in tiles[r : r + cols]], 1)
        for r in range(0, len(tiles), cols)
    ]
    sheet = np.concatenate(rows, 0)
    head = np.full((40, sheet.shape[1], 3), 255, np.uint8)
    cv2.putText(head, title, (10, 27), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (0, 0, 0), 2, cv2.LINE_AA)
    sheet = np.concatenate([head, sheet], 0)
    cv2.imwrite(
        str(out), cv2.resize(sheet, None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA), [cv2.IMWRITE_JPEG_QUALITY, 85]
    )


def diagnose(weights=None, refine=True, flip=False) -> tuple[dict, list]:
    """Score the labelled real samples; returns (summary dict, matched pairs)."""
    from fishjax.data import load_coco
    from fishjax.eval import evaluate_pose
    from fishjax.tab.predict import Predictor

    coco = load_coco(REAL)
    predictor = Predictor.from_file(
        weights, flip=flip, refine=refine, frame_wh=(coco.samples[0].width, coco.samples[0].height)
    )
    results = predictor.predict_coco(coco, progress=False)
    scores = evaluate_pose(coco, results)
    pairs = matched(coco, results)
    gt = np.concatenate([g for _, g, _ in pairs])
    pred = np.concatenate([p for _, _, p in pairs])
    err = axis_errors(pred, gt)
    names = ("head", "body", "tail")
    summary = {
        "scores": {
            k: scores.get(k)
            for k in ("AP", "AP50", "AP75", "PCK2", "PCK5", "PCK10", "rmse_head", "rmse_body", "rmse_tail")
        },
        "robots_labelled": int(sum(len(s.keypoints) for s in coco.samples)),
        "robots_predicted": len(results),
        "robots_matched": len(gt),
        "median_along_px": {n: float(np.median(err[:, j, 0])) for j, n in enumerate(names)},
        "median_across_px": {n: float(np.median(err[:, j, 1])) for j, n in enumerate(names)},
        "median_abs_across_px": {n: float(np.median(np.abs(err[:, j, 1]))) for j, n in enumerate(names)},
        "head_body_px": {
            "predicted": float(np.median(np.linalg.norm(pred[:, 0] - pred[:, 1], axis=-1))),
            "labelled": float(np.median(np.linalg.norm(gt[:, 0] - gt[:, 1], axis=-1))),
        },
        "length_px": {
            "predicted": float(
                np.median(
                    np.linalg.norm(pred[:, 0] - pred[:, 1], axis=-1) + np.linalg.norm(pred[:, 2] - pred[:, 1], axis=-1)
                )
            ),
            "labelled": float(
                np.median(np.linalg.norm(gt[:, 0] - gt[:, 1], axis=-1) + np.linalg.norm(gt[:, 2] - gt[:, 1], axis=-1))
            ),
        },
    }
    return summary, pairs


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--weights", default=None, help="TAB weights (default: the bundled ones)")
    ap.add_argument("--refiner", default=None, help="refiner weights (default: the bundled one)")
    ap.add_argument("--no-refine", action="store_true")
    ap.add_argument("--flip", action="store_true")
    ap.add_argument("--name", default="bundled")
    ap.add_argument("--no-figure", action="store_true")
    args = ap.parse_args(argv)
    refine = False if args.no_refine else (args.refiner or True)
    summary, pairs = diagnose(args.weights, refine, args.flip)
    s = summary["scores"]
    print(
        f"real samples ({summary['robots_matched']} of {summary['robots_labelled']} robots matched, "
        f"{summary['robots_predicted']} predicted): AP {s['AP']:.3f}  AP50 {s['AP50']:.3f}  "
        f"PCK@5 {s['PCK5']:.3f}  PCK@10 {s['PCK10']:.3f}"
    )
    print(
        "median error along the axis (px, + = outwards / towards the tail): "
        + "  ".join(f"{k} {v:+.1f}" for k, v in summary["median_along_px"].items())
    )
    print(
        "median |error| across the axis (px): "
        + "  ".join(f"{k} {v:.1f}" for k, v in summary["median_abs_across_px"].items())
    )
    print(
        f"head->body {summary['head_body_px']['predicted']:.1f} px predicted, "
        f"{summary['head_body_px']['labelled']:.1f} labelled; length {summary['length_px']['predicted']:.1f} "
        f"/ {summary['length_px']['labelled']:.1f}"
    )
    out = ROOT / "experiments/real/results" / f"diagnosis_{args.name}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(summary, indent=1))
    if not args.no_figure:
        fig = ROOT / "docs" / f"real_diagnosis_{args.name}.jpg"
        figure(
            pairs,
            fig,
            f"{args.name}: real robots (labels o, predictions +) | a synthetic robot in the "
            f"same pose; AP {s['AP']:.3f}",
        )
        print(f"wrote {out.relative_to(ROOT)} and {fig.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
