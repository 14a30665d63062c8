"""Boxes for the YOLOv3 detector: IoU, training targets, decoding, NMS.

Boxes are in input (network) pixels, as continuous rectangles in the keypoints' frame (integer =
pixel centre): ``xyxy`` = (x0, y0, x1, y1), ``xywh`` = (x0, y0, w, h) with (x0, y0) the top-left
corner (COCO ``bbox``), so ``x1 = x0 + w`` and the area is ``w * h``. Nothing here shifts boxes
by half a pixel; the data's boxes (a whole number of pixels from the first covered pixel) are
taken as they come.

YOLO grid at stride s: cell (i, j) covers input pixel centres ``j*s .. j*s + s - 1``, i.e. the
continuous span ``[j*s - 0.5, (j+1)*s - 0.5)``; its centre is ``j*s + (s-1)/2``, as for the heatmap
cells in :mod:`fishjax.ops.heatmaps`. A raw prediction [tx, ty, tw, th, obj] at cell (i, j) with
anchor (aw, ah) decodes to

    cx = (j + sigmoid(tx)) * s - 0.5,   w = aw * exp(tw),   score = sigmoid(obj)

(same for y with i, th, ah). Anchors are (9, 2) (w, h) input px, small to large; stride
``strides[k]`` uses anchors ``3k .. 3k+2``.

IoU, decoding and the ignore mask work on numpy or jax arrays (whichever they are given, jittable);
:func:`yolo_targets` and :func:`nms` are numpy (host); :func:`nms_fixed` is the jittable NMS.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from fishjax.ops._array import array_module

__all__ = [
    "STRIDES",
    "GRID_SHAPES",
    "ANCHORS_PER_SCALE",
    "xywh_to_xyxy",
    "xyxy_to_xywh",
    "iou",
    "shape_iou",
    "yolo_targets",
    "yolo_targets_batch",
    "decode_yolo_scale",
    "decode_yolo",
    "yolo_ignore_mask",
    "nms",
    "nms_fixed",
]

STRIDES = (8, 16, 32)
GRID_SHAPES = ((36, 52), (18, 26), (9, 13))  # (H, W) per stride for the 288 x 416 input
ANCHORS_PER_SCALE = 3


def xywh_to_xyxy(b):
    """(..., 4) [x0, y0, w, h] -> (..., 4) [x0, y0, x1, y1] (numpy or jax)."""
    xp = array_module(b)
    b = xp.asarray(b)
    return xp.concatenate([b[..., :2], b[..., :2] + b[..., 2:4]], axis=-1)


def xyxy_to_xywh(b):
    """(..., 4) [x0, y0, x1, y1] -> (..., 4) [x0, y0, w, h] (numpy or jax)."""
    xp = array_module(b)
    b = xp.asarray(b)
    return xp.concatenate([b[..., :2], b[..., 2:4] - b[..., :2]], axis=-1)


def iou(a, b, fmt: str = "xyxy"):
    """Pairwise intersection over union.

    Args:
      a: (..., N, 4), b: (..., M, 4) boxes in ``fmt`` ("xyxy" or "xywh"); leading dims broadcast.
    Returns:
      (..., N, M); 0 where the union is empty.
    """
    xp = array_module(a, b)
    if fmt == "xywh":
        a, b = xywh_to_xyxy(a), xywh_to_xyxy(b)
    elif fmt != "xyxy":
        raise ValueError(f"fmt must be 'xyxy' or 'xywh', got {fmt!r}")
    a, b = xp.asarray(a)[..., :, None, :4], xp.asarray(b)[..., None, :, :4]
    iw = xp.maximum(xp.minimum(a[..., 2], b[..., 2]) - xp.maximum(a[..., 0], b[..., 0]), 0)
    ih = xp.maximum(xp.minimum(a[..., 3], b[..., 3]) - xp.maximum(a[..., 1], b[..., 1]), 0)
    inter = iw * ih
    area_a = xp.maximum(a[..., 2] - a[..., 0], 0) * xp.maximum(a[..., 3] - a[..., 1], 0)
    area_b = xp.maximum(b[..., 2] - b[..., 0], 0) * xp.maximum(b[..., 3] - b[..., 1], 0)
    union = area_a + area_b - inter
    return xp.where(union > 0, inter / xp.where(union > 0, union, 1), 0)


def shape_iou(wh_a, wh_b):
    """IoU of boxes by shape alone (both centred on the same point): (N, 2), (M, 2) -> (N, M)."""
    xp = array_module(wh_a, wh_b)
    a, b = xp.asarray(wh_a)[:, None, :], xp.asarray(wh_b)[None, :, :]
    inter = xp.minimum(a[..., 0], b[..., 0]) * xp.minimum(a[..., 1], b[..., 1])
    union = a[..., 0] * a[..., 1] + b[..., 0] * b[..., 1] - inter
    return xp.where(union > 0, inter / xp.where(union > 0, union, 1), 0)


# --------------------------------------------------------------------------------------------
# Targets (host)
# --------------------------------------------------------------------------------------------
def yolo_targets(
    boxes,
    mask,
    anchors,
    strides: Sequence[int] = STRIDES,
    grid_shapes: Sequence[tuple[int, int]] = GRID_SHAPES,
) -> list[np.ndarray]:
    """YOLOv3 training targets for one image.

    Each box goes to the one anchor (of all 9) with the best IoU by shape, at the cell of that
    anchor's stride holding the box centre. No other anchor is positive (YOLOv3; not the multi-
    anchor rule of later YOLOs). If two boxes claim the same (cell, anchor), the larger box wins
    (independent of order): two robots crossing in an X have almost the same box, and the
    detector is meant to give one box holding both, which the parser splits.

    Ignoring negatives that overlap a GT (YOLOv3's "IoU > 0.5, no objectness loss") needs the
    predictions, so it is not here: the loss calls :func:`yolo_ignore_mask` on the decoded,
    stop-gradient predictions.

    Args:
      boxes: (R, 4) xywh input px; mask: (R,) bool; boxes with w or h <= 0 are skipped.
      anchors: (3 * S, 2) (w, h) input px, ordered by stride; strides: (S,) input px per cell.
      grid_shapes: (S,) of (H_s, W_s). The image size for the loss weight is H_0*s_0 x W_0*s_0.
    Returns:
      S float32 arrays (H_s, W_s, 3, 6): [tx, ty, tw, th, obj, weight] where at a positive
      tx, ty in [0, 1] are the centre's offsets in its cell (targets for sigmoid + BCE),
      tw, th = log(w / anchor_w), log(h / anchor_h) (squared error), obj = 1 and
      weight = 2 - w*h / (W*H) (YOLOv3's larger weight for small boxes); zeros elsewhere.
    """
    anchors = np.asarray(anchors, np.float64).reshape(-1, 2)
    if len(anchors) != ANCHORS_PER_SCALE * len(strides) or len(grid_shapes) != len(strides):
        raise ValueError(
            f"need {ANCHORS_PER_SCALE} anchors per stride and one grid per stride: "
            f"{len(anchors)} anchors, {len(strides)} strides, {len(grid_shapes)} grids"
        )
    out = [np.zeros((gh, gw, ANCHORS_PER_SCALE, 6), np.float32) for gh, gw in grid_shapes]
    boxes = np.asarray(boxes, np.float64).reshape(-1, 4)
    keep = np.asarray(mask, bool).reshape(-1) & (boxes[:, 2] > 0) & (boxes[:, 3] > 0)
    boxes = boxes[keep]
    if len(boxes) == 0:
        return out
    img_h, img_w = grid_shapes[0][0] * strides[0], grid_shapes[0][1] * strides[0]
    best = np.argmax(shape_iou(boxes[:, 2:], anchors), axis=1)  # (R,) first max on ties
    # Smallest first, so a larger box written later overwrites it on a shared slot.
    for r in np.argsort(boxes[:, 2] * boxes[:, 3], kind="stable"):
        x0, y0, w, h = boxes[r]
        scale, a = divmod(int(best[r]), ANCHORS_PER_SCALE)
        s, (gh, gw) = strides[scale], grid_shapes[scale]
        u, v = (x0 + w / 2 + 0.5) / s, (y0 + h / 2 + 0.5) / s  # continuous cell coordinates
        j, i = int(np.clip(np.floor(u), 0, gw - 1)), int(np.clip(np.floor(v), 0, gh - 1))
        aw, ah = anchors[best[r]]
        out[scale][i, j, a] = [
            np.clip(u - j, 0, 1),
            np.clip(v - i, 0, 1),
            np.log(w / aw),
            np.log(h / ah),
            1.0,
            2.0 - w * h / (img_w * img_h),
        ]
    return out


def yolo_targets_batch(boxes, mask, anchors, strides=STRIDES, grid_shapes=GRID_SHAPES) -> list[np.ndarray]:
    """:func:`yolo_targets` over a batch: boxes (B, R, 4), mask (B, R) -> S arrays (B, H_s, W_s, 3, 6)."""
    per_image = [yolo_targets(b, m, anchors, strides, grid_shapes) for b, m in zip(boxes, mask)]
    return [np.stack([t[k] for t in per_image]) for k in range(len(strides))]


# --------------------------------------------------------------------------------------------
# Decoding (numpy or jax)
# --------------------------------------------------------------------------------------------
def _sigmoid(xp, x):
    return 0.5 * (xp.tanh(0.5 * x) + 1.0)  # stable for large |x| in numpy too


def decode_yolo_scale(raw, anchors, stride: float):
    """One scale's raw outputs to boxes (numpy or jax).

    Args:
      raw: (..., H, W, 3, 5) [tx, ty, tw, th, obj_logit]; anchors: (3, 2) (w, h) input px.
    Returns:
      (..., H, W, 3, 5) [x0, y0, x1, y1, score] input px, score = sigmoid(obj_logit).
    """
    xp = array_module(raw)
    raw = xp.asarray(raw)
    gh, gw = raw.shape[-4], raw.shape[-3]
    anchors = xp.asarray(anchors, raw.dtype).reshape(-1, 2)
    j = xp.arange(gw, dtype=raw.dtype)[None, :, None]  # (1, W, 1)
    i = xp.arange(gh, dtype=raw.dtype)[:, None, None]  # (H, 1, 1)
    cx = (j + _sigmoid(xp, raw[..., 0])) * stride - 0.5
    cy = (i + _sigmoid(xp, raw[..., 1])) * stride - 0.5
    # Clip the log-size so a wild logit cannot overflow exp (e^10 anchors is far past the image).
    w = anchors[:, 0] * xp.exp(xp.clip(raw[..., 2], -10.0, 10.0))
    h = anchors[:, 1] * xp.exp(xp.clip(raw[..., 3], -10.0, 10.0))
    return xp.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2, _sigmoid(xp, raw[..., 4])], axis=-1)


def decode_yolo(outputs: Sequence, anchors, strides: Sequence[int] = STRIDES):
    """All scales' raw outputs to one list of scored boxes (numpy or jax).

    Args:
      outputs: per stride (..., H_s, W_s, 3, 5) raw; anchors: (3 * S, 2); strides: (S,).
    Returns:
      (..., N, 5) [x0, y0, x1, y1, score], N = sum_s H_s * W_s * 3, in the order stride, row,
      column, anchor.
    """
    xp = array_module(*outputs)
    anchors = xp.asarray(anchors).reshape(-1, ANCHORS_PER_SCALE, 2)
    parts = []
    for k, (raw, s) in enumerate(zip(outputs, strides)):
        d = decode_yolo_scale(raw, anchors[k], s)
        parts.append(d.reshape(d.shape[:-4] + (-1, 5)))
    return xp.concatenate(parts, axis=-2)


def yolo_ignore_mask(pred_xyxy, gt_xyxy, gt_mask, threshold: float = 0.5):
    """YOLOv3's ignore rule: predictions overlapping some GT by IoU > threshold (numpy or jax).

    The loss drops the objectness term of negatives where this is True (pass stop-gradient
    decoded predictions).

    Args:
      pred_xyxy: (..., P, 4) (flatten the grid and anchors into P); gt_xyxy: (..., R, 4);
      gt_mask: (..., R) bool.
    Returns:
      (..., P) bool.
    """
    xp = array_module(pred_xyxy, gt_xyxy, gt_mask)
    ious = iou(pred_xyxy, gt_xyxy)  # (..., P, R)
    ious = xp.where(xp.asarray(gt_mask, bool)[..., None, :], ious, 0)
    return xp.max(ious, axis=-1, initial=0) > threshold


# --------------------------------------------------------------------------------------------
# NMS
# --------------------------------------------------------------------------------------------
def nms(boxes, scores, iou_threshold: float = 0.5, max_out: int | None = None) -> np.ndarray:
    """Greedy non-maximum suppression (numpy).

    Args:
      boxes: (N, 4) xyxy; scores: (N,); a box is dropped when its IoU with a kept, higher-scored
        box is > iou_threshold.
    Returns:
      int64 (K,) indices into boxes, by score descending (ties: lower index first), K <= max_out.
    """
    boxes = np.asarray(boxes, np.float64).reshape(-1, 4)
    scores = np.asarray(scores, np.float64).reshape(-1)
    order = np.argsort(-scores, kind="stable")
    ious = iou(boxes[order], boxes[order])
    limit = len(order) if max_out is None else max_out
    alive = np.ones(len(order), bool)
    keep = []
    for k in range(len(order)):
        if len(keep) >= limit:
            break
        if alive[k]:
            keep.append(order[k])
            alive &= ious[k] <= iou_threshold
    return np.asarray(keep, np.int64)


# Jitted here because an eager fori_loop compiles op by op (seconds); inside a caller's jit this
# nests for free.
@partial(jax.jit, static_argnames=("max_out", "pre_nms_top_k"))
def nms_fixed(
    boxes,
    scores,
    iou_threshold: float,
    max_out: int,
    *,
    score_threshold: float = -np.inf,
    pre_nms_top_k: int | None = None,
) -> tuple[jax.Array, jax.Array]:
    """Greedy NMS with fixed shapes (jax; jittable, vmappable over images).

    Args:
      boxes: (N, 4) xyxy; scores: (N,).
      max_out: kept boxes returned (static).
      score_threshold: boxes scoring <= it are never kept.
      pre_nms_top_k: only the top-k boxes by score take part (static). The IoU matrix is k x k,
        so for the 7371 raw YOLO boxes of a 288 x 416 input pass e.g. 256, not None.
    Returns:
      (indices int32 (max_out,), valid bool (max_out,)): kept boxes by score descending, the
      same as :func:`nms` where valid; invalid slots hold index 0.
    """
    boxes, scores = jnp.asarray(boxes, jnp.float32), jnp.asarray(scores, jnp.float32)
    n = scores.shape[0]
    k = n if pre_nms_top_k is None else min(pre_nms_top_k, n)
    top, order = jax.lax.top_k(scores, k)  # ties: lower index first, as in nms
    ious = iou(boxes[order], boxes[order])  # (k, k)
    later = jnp.arange(k)[None, :] > jnp.arange(k)[:, None]
    suppresses = (ious > iou_threshold) & later

    def body(m, alive):
        return alive & ~(alive[m] & suppresses[m])

    alive = jax.lax.fori_loop(0, k, body, top > score_threshold)
    (pos,) = jnp.nonzero(alive, size=max_out, fill_value=0)
    valid = jnp.arange(max_out) < jnp.sum(alive)
    return jnp.where(valid, order[pos], 0).astype(jnp.int32), valid
