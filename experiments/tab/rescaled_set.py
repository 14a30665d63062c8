"""A dataset seen by a camera farther away (or nearer): every image shrunk (or enlarged) by --scale about
its centre, labels with it.

Stands in for a lab whose camera hangs higher than ours (robots smaller in the frame), to measure what
fine-tuning the bundled weights on such labels buys (experiments/tab/README.md, "Fine-tuning on your
labels"):

    python experiments/tab/rescaled_set.py --src data/synth_tab --out data/synth_tab_s070 --scale 0.7
    python experiments/tab/rescaled_set.py --src data/synth_eval --out data/synth_eval_s070 --scale 0.7
    python experiments/tab/rescaled_set.py --src data/track/seed101 --out data/track/seed101_s070 --scale 0.7

Each image keeps its size (752x480): the shrunk frame sits in the middle and the band around it is
filled with the mean colour of the frame's outer 8 px (the floor beyond the pool), so no unlabelled
robot appears there.  Keypoints and boxes are mapped, `area` scaled by scale^2; visibility is kept.
Enlarged (scale > 1): the frame's centre 1/scale is resized to the whole frame; a point that falls
outside it is no longer visible (v = 0), a robot with no point left inside is dropped, and a robot cut
by the edge keeps its whole area.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import cv2
import numpy as np

SPLITS = (
    ("training", "trainImages"),
    ("testing", "testImages"),
    ("training", "trainVideos"),
    ("testing", "testVideos"),
)


def shrink(img: np.ndarray, scale: float) -> tuple[np.ndarray, tuple, tuple]:
    """(H, W, 3) uint8 -> the same size with the frame shrunk by ~scale about its centre, and (sx, dx),
    (sy, dy): a native point (x, y) (integer = pixel centre) lands at (x * sx + dx, y * sy + dy)."""
    h, w = img.shape[:2]
    sw, sh = round(w * scale), round(h * scale)
    small = cv2.resize(img, (sw, sh), interpolation=cv2.INTER_AREA)
    band = np.concatenate(
        [img[:8].reshape(-1, 3), img[-8:].reshape(-1, 3), img[:, :8].reshape(-1, 3), img[:, -8:].reshape(-1, 3)]
    )
    out = np.empty_like(img)
    out[:] = band.mean(0).round().astype(np.uint8)
    x0, y0 = (w - sw) // 2, (h - sh) // 2
    out[y0 : y0 + sh, x0 : x0 + sw] = small
    # cv2.resize maps pixel centres: native x lands at (x + 0.5) * sw / w - 0.5, then shifted by x0
    sx, sy = sw / w, sh / h
    return out, (sx, x0 + 0.5 * sx - 0.5), (sy, y0 + 0.5 * sy - 0.5)


def enlarge(img: np.ndarray, scale: float) -> tuple[np.ndarray, tuple, tuple]:
    """(H, W, 3) uint8 -> the same size showing the frame's centre 1/scale of it, enlarged (a lower
    camera), and (sx, dx), (sy, dy) as `shrink` gives them."""
    h, w = img.shape[:2]
    cw, ch = round(w / scale), round(h / scale)
    x0, y0 = (w - cw) // 2, (h - ch) // 2
    big = cv2.resize(img[y0 : y0 + ch, x0 : x0 + cw], (w, h), interpolation=cv2.INTER_LINEAR)
    sx, sy = w / cw, h / ch
    return big, (sx, (0.5 - x0) * sx - 0.5), (sy, (0.5 - y0) * sy - 0.5)


def rescale_split(src: Path, out: Path, folder: str, split: str, scale: float) -> int:
    ann_path = src / folder / f"{split}.json"
    if not ann_path.is_file():
        return 0
    coco = json.loads(ann_path.read_text())
    (out / folder / split).mkdir(parents=True, exist_ok=True)
    offsets = {}
    for im in coco["images"]:
        img = cv2.imread(str(src / folder / split / im["file_name"]))
        if img is None:
            raise ValueError(f"{src / folder / split / im['file_name']}: unreadable")
        small, mx, my = (shrink if scale <= 1 else enlarge)(img, scale)
        cv2.imwrite(str(out / folder / split / im["file_name"]), small, [cv2.IMWRITE_JPEG_QUALITY, 95])
        offsets[im["id"]] = (mx, my, img.shape[1], img.shape[0])
    kept = []
    for a in coco["annotations"]:
        (sx, dx), (sy, dy), W, H = offsets[a["image_id"]]
        kp = np.asarray(a["keypoints"], float).reshape(-1, 3)
        kp[:, 0], kp[:, 1] = kp[:, 0] * sx + dx, kp[:, 1] * sy + dy
        outside = (kp[:, 0] < -0.5) | (kp[:, 1] < -0.5) | (kp[:, 0] > W - 0.5) | (kp[:, 1] > H - 0.5)
        kp[outside, 2] = 0  # a point outside the image is not visible (the dataset's rule)
        if not (kp[:, 2] > 0).any():
            continue  # enlarged out of the frame
        kept.append(a)
        a["num_keypoints"] = int((kp[:, 2] > 0).sum())
        a["keypoints"] = [round(float(v), 2) if i % 3 < 2 else int(v) for i, v in enumerate(kp.reshape(-1))]
        x, y, bw, bh = a["bbox"]
        x0, y0 = max(0.0, x * sx + dx), max(0.0, y * sy + dy)  # enlarged: the part in the frame
        x1, y1 = min(float(W), (x + bw) * sx + dx), min(float(H), (y + bh) * sy + dy)
        a["bbox"] = [round(x0, 2), round(y0, 2), round(x1 - x0, 2), round(y1 - y0, 2)]
        a["area"] = round(a["area"] * sx * sy, 1)  # (enlarged: a robot cut by the edge keeps its whole area)
    coco["annotations"] = kept
    coco.setdefault("info", {})["rescaled"] = dict(src=str(src), scale=scale)
    (out / folder / f"{split}.json").write_text(json.dumps(coco))
    return len(coco["images"])


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--src", required=True, help="dataset root (training/, testing/)")
    p.add_argument("--out", required=True)
    p.add_argument(
        "--scale",
        type=float,
        required=True,
        help="robots' size factor: < 1 shrinks the frame into a band of floor, > 1 enlarges its centre",
    )
    args = p.parse_args()
    if not 0 < args.scale <= 2:
        p.error(f"--scale must be in (0, 2], got {args.scale}")
    for folder, split in SPLITS:
        n = rescale_split(Path(args.src), Path(args.out), folder, split, args.scale)
        if n:
            print(f"{folder}/{split}: {n} images -> {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
