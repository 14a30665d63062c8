"""YOLO anchor boxes: the defaults for fish robots and a k-means fit to a dataset's boxes (numpy only)."""

from __future__ import annotations

import numpy as np

# (w, h) in 416x288 network pixels, sorted by area, three per scale (strides 8, 16, 32).  A robot is
# ~53 x 11 px there (95-100 x 20 px in a 752x480 frame, times 416/752) at any heading, and its box
# holds the bent body, the fins and a 4 px native margin, so boxes run from ~19 x 63 (axis-aligned)
# to ~48 x 49 (diagonal).  These are fit_anchors(seed=0) on the 992 boxes of
# `fishjax synth --seed 3 --train-images 300` (median box 48 x 48; mean best IoU 0.91), rounded.
DEFAULT_ANCHORS = ((63, 19), (19, 63), (25, 61), (62, 25), (32, 60), (59, 33), (40, 55), (54, 42), (48, 49))


def iou_wh(a, b) -> np.ndarray:
    """IoU of boxes sharing a centre: a (N, 2), b (M, 2) widths, heights -> (N, M)."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    inter = np.minimum(a[:, None, 0], b[None, :, 0]) * np.minimum(a[:, None, 1], b[None, :, 1])
    return inter / (a[:, None].prod(-1) + b[None].prod(-1) - inter)


def fit_anchors(boxes_wh, k: int = 9, seed: int = 0, iters: int = 300) -> np.ndarray:
    """k-means of box sizes with the 1 - IoU distance (boxes compared centred on each other).

    boxes_wh (N, 2) widths and heights (px), at least k distinct positive sizes -> (k, 2) float32
    anchors sorted by area, smallest first.  k-means++ seeding from `seed`; a cluster's centre is
    the median of its members.  The same boxes and seed give the same anchors.
    """
    boxes = np.asarray(boxes_wh, np.float64).reshape(-1, 2)
    boxes = boxes[(boxes > 0).all(1)]
    distinct = len(np.unique(boxes, axis=0))
    if distinct < k:
        raise ValueError(f"need at least {k} distinct positive box sizes, got {distinct}")
    rng = np.random.default_rng(seed)
    centres = boxes[rng.integers(len(boxes))][None]
    while len(centres) < k:  # k-means++: the next centre drawn with probability ~ distance^2
        d2 = (1 - iou_wh(boxes, centres)).min(1) ** 2
        centres = np.concatenate([centres, boxes[rng.choice(len(boxes), p=d2 / d2.sum())][None]])
    for _ in range(iters):
        dist = 1 - iou_wh(boxes, centres)
        assign = dist.argmin(1)
        new = np.stack(
            [
                np.median(boxes[assign == j], axis=0)
                if np.any(assign == j)
                else boxes[dist.min(1).argmax()]  # an empty cluster takes the worst-served box
                for j in range(k)
            ]
        )
        if np.allclose(new, centres):
            break
        centres = new
    return centres[np.argsort(centres.prod(1), kind="stable")].astype(np.float32)
