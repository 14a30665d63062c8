"""Training input pipeline: decode, flip, letterbox, HSV jitter, fixed-shape batches (numpy + OpenCV).

Coordinate convention everywhere: integer = pixel centre (DESIGN.md). Boxes [x, y, w, h] live in
the same frame: their corners (x, y) and (x + w, y + h) are mapped as points, so a box and the
keypoints inside it stay consistent under every transform.

Per image the steps are: decode the native 752x480 BGR frame -> optional horizontal / vertical
flip (native pixels) -> letterbox to 416x288 (one ``cv2.warpAffine`` with the exact scale, so
labels map exactly) -> optional HSV jitter (on the small image: 3x fewer pixels).

Randomness is a pure function of (seed, epoch, image index): the order comes from
``SeedSequence(seed, spawn_key=(epoch, 0))`` and each image's augmentation from
``SeedSequence(seed, spawn_key=(epoch, 1, index))``, so batches do not depend on the batch size,
the worker count or which batch is computed first.
"""

from __future__ import annotations

import json
import os
import time
import warnings
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np

from fishjax.data.coco import CocoSet, Sample, read_image

__all__ = [
    "NET_WH",
    "Letterbox",
    "letterbox_params",
    "letterbox",
    "hflip_points",
    "vflip_points",
    "hflip_boxes",
    "vflip_boxes",
    "flip",
    "hsv_lut",
    "hsv_jitter",
    "load_example",
    "make_batches",
    "benchmark",
]

NET_WH = (416, 288)  # network input (width, height), DESIGN.md
HSV_JITTER = (0.10, 0.20, 0.30)  # DESIGN.md: H +-10 %, S +-20 %, V +-30 %
PAD_VALUE = 0  # black padding: HSV jitter keeps it black (V = 0 stays 0)


# ----------------------------------------------------------------------------------------------
# Letterbox


@dataclass(frozen=True)
class Letterbox:
    """Uniform scale + padding from native to network pixels.

    ``x_net = (x + 0.5) * scale - 0.5 + pad[0]`` (same for y with pad[1]): pixel centres map to
    pixel centres' positions under the pixel-centre convention.

    Attributes:
      scale: network px per native px.
      pad: (pad_x, pad_y) network px of padding before the content (0 for "topleft").
      in_wh: native (width, height).
      out_wh: network (width, height).
    """

    scale: float
    pad: tuple[float, float]
    in_wh: tuple[int, int]
    out_wh: tuple[int, int]

    @property
    def matrix(self) -> np.ndarray:
        """float64 (2, 3) affine native -> network, in the form ``cv2.warpAffine`` takes."""
        s = self.scale
        return np.array([[s, 0.0, 0.5 * s - 0.5 + self.pad[0]], [0.0, s, 0.5 * s - 0.5 + self.pad[1]]])

    def to_net(self, xy: np.ndarray) -> np.ndarray:
        """(..., 2) native px -> (..., 2) float64 network px."""
        xy = np.asarray(xy, np.float64)
        return (xy + 0.5) * self.scale - 0.5 + np.asarray(self.pad)

    def to_native(self, xy: np.ndarray) -> np.ndarray:
        """(..., 2) network px -> (..., 2) float64 native px; inverse of :meth:`to_net`."""
        xy = np.asarray(xy, np.float64)
        return (xy - np.asarray(self.pad) + 0.5) / self.scale - 0.5

    def boxes_to_net(self, boxes: np.ndarray) -> np.ndarray:
        """(..., 4) xywh native px -> float64 network px (corner mapped as a point, size scaled)."""
        boxes = np.asarray(boxes, np.float64)
        return np.concatenate([self.to_net(boxes[..., :2]), boxes[..., 2:] * self.scale], axis=-1)

    def boxes_to_native(self, boxes: np.ndarray) -> np.ndarray:
        """(..., 4) xywh network px -> float64 native px."""
        boxes = np.asarray(boxes, np.float64)
        return np.concatenate([self.to_native(boxes[..., :2]), boxes[..., 2:] / self.scale], axis=-1)


def letterbox_params(
    in_wh: tuple[int, int], out_wh: tuple[int, int] = NET_WH, align: Literal["topleft", "center"] = "topleft"
) -> Letterbox:
    """The :class:`Letterbox` fitting an ``in_wh`` image into ``out_wh`` with its aspect ratio kept.

    For 752x480 -> 416x288: scale = 416/752 = 0.5532, the content is 416 x 265.5 px.
    "topleft" (default) puts the content at the origin and pads right/bottom: the map is then the
    pure scale and the pad never moves under flips (those happen before the letterbox).
    "center" pads both sides by a whole number of pixels (floor of half the slack) so the content
    is not resampled off the pixel grid.
    """
    (w, h), (ow, oh) = in_wh, out_wh
    scale = min(ow / w, oh / h)
    if align == "topleft":
        pad = (0.0, 0.0)
    elif align == "center":
        pad = (float((ow - w * scale) // 2), float((oh - h * scale) // 2))
    else:
        raise ValueError(f"align must be 'topleft' or 'center', got {align!r}")
    return Letterbox(scale=float(scale), pad=pad, in_wh=(int(w), int(h)), out_wh=(int(ow), int(oh)))


def letterbox(
    img: np.ndarray, out_wh: tuple[int, int] = NET_WH, *, align: Literal["topleft", "center"] = "topleft"
) -> tuple[np.ndarray, Letterbox]:
    """Resize ``img`` (H, W, C) uint8 into ``out_wh`` keeping the aspect ratio; pad with black.

    Uses one ``cv2.warpAffine`` with :attr:`Letterbox.matrix`, whose pixel-centre convention is the
    labels' one, so ``Letterbox.to_net`` is exactly where the content went (a ``cv2.resize`` to
    whole-pixel sizes would stretch y by 266/265.5).
    Returns:
      (out (out_h, out_w, C) uint8, Letterbox).
    """
    lb = letterbox_params((img.shape[1], img.shape[0]), out_wh, align)
    out = cv2.warpAffine(
        img, lb.matrix, lb.out_wh, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=(PAD_VALUE,) * 3
    )
    return out, lb


# ----------------------------------------------------------------------------------------------
# Flips (exact: the arithmetic is float64, so flipping float32 labels twice gives them back bit
# for bit). Identities are not swapped: a flipped head is still the head.


def hflip_points(xy: np.ndarray, width: int) -> np.ndarray:
    """(..., 2) px -> float64 (..., 2) mirrored left-right: x' = W - 1 - x."""
    out = np.array(xy, np.float64)
    out[..., 0] = (width - 1) - out[..., 0]
    return out


def vflip_points(xy: np.ndarray, height: int) -> np.ndarray:
    """(..., 2) px -> float64 (..., 2) mirrored top-bottom: y' = H - 1 - y."""
    out = np.array(xy, np.float64)
    out[..., 1] = (height - 1) - out[..., 1]
    return out


def hflip_boxes(boxes: np.ndarray, width: int) -> np.ndarray:
    """(..., 4) xywh -> float64 (..., 4): the right edge becomes the left, x' = W - 1 - (x + w)."""
    out = np.array(boxes, np.float64)
    out[..., 0] = (width - 1) - (out[..., 0] + out[..., 2])
    return out


def vflip_boxes(boxes: np.ndarray, height: int) -> np.ndarray:
    """(..., 4) xywh -> float64 (..., 4): y' = H - 1 - (y + h)."""
    out = np.array(boxes, np.float64)
    out[..., 1] = (height - 1) - (out[..., 1] + out[..., 3])
    return out


def flip(
    img: np.ndarray, keypoints: np.ndarray, boxes: np.ndarray, *, horizontal: bool, vertical: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Flip an image (H, W, C) with its keypoints (n, 3, 3) [x, y, v] and boxes (n, 4) xywh.

    Returns (img, keypoints float64, boxes float64); v is unchanged; ``img`` is not copied when
    no flip is asked for.
    """
    h, w = img.shape[:2]
    kps = np.array(keypoints, np.float64)
    boxes = np.array(boxes, np.float64)
    if horizontal:
        kps[..., :2] = hflip_points(kps[..., :2], w)
        boxes = hflip_boxes(boxes, w)
    if vertical:
        kps[..., :2] = vflip_points(kps[..., :2], h)
        boxes = vflip_boxes(boxes, h)
    if horizontal or vertical:
        img = cv2.flip(img, -1 if (horizontal and vertical) else (1 if horizontal else 0))
    return img, kps, boxes


# ----------------------------------------------------------------------------------------------
# HSV jitter


def hsv_lut(hue_shift: float, sat_gain: float, val_gain: float) -> np.ndarray:
    """uint8 (256, 1, 3) table for ``cv2.LUT`` on an OpenCV HSV image (H in 0..179).

    Args:
      hue_shift: fraction of the hue circle added (0.1 = 36 degrees), wrapping around.
      sat_gain, val_gain: multiplicative gains, results clipped to 0..255.
    """
    x = np.arange(256, dtype=np.float64)
    hue = np.mod(np.round(x + hue_shift * 180.0), 180.0)
    sat = np.clip(np.round(x * sat_gain), 0, 255)
    val = np.clip(np.round(x * val_gain), 0, 255)
    return np.stack([hue, sat, val], axis=-1).astype(np.uint8)[:, None, :]


def hsv_jitter(
    img: np.ndarray, rng: np.random.Generator, amount: tuple[float, float, float] = HSV_JITTER
) -> np.ndarray:
    """Random colour jitter of a BGR uint8 (H, W, 3) image; returns a new (H, W, 3) uint8 image.

    The paper's "H +-10 %, S +-20 %, V +-30 %" read as in the Keras YOLOv3 code of its time:
    hue shifted by up to +-10 % of the circle, saturation and value scaled by 1 +- 20 % / 30 %,
    each uniform. Draws exactly 3 numbers from ``rng``.
    """
    dh, ds, dv = (rng.uniform(-1.0, 1.0, 3) * np.asarray(amount)).tolist()
    hsv = cv2.cvtColor(img, cv2.COLOR_BGR2HSV)
    cv2.LUT(hsv, hsv_lut(dh, 1.0 + ds, 1.0 + dv), dst=hsv)
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)


# ----------------------------------------------------------------------------------------------
# Examples and batches


def _example_rng(seed: int, epoch: int, index: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(epoch, 1, index)))


def load_example(
    sample: Sample,
    rng: np.random.Generator | None,
    *,
    out_wh: tuple[int, int] = NET_WH,
    align: Literal["topleft", "center"] = "topleft",
    crop_wh: tuple[int, int] | None = None,
    scale_range: tuple[float, float] = (1.0, 1.0),
) -> dict:
    """One image through the pipeline; ``rng=None`` means no augmentation.

    With ``crop_wh`` (and an rng) the image is a ``crop_wh`` window of the ``out_wh`` letterbox
    zoomed by a factor drawn from ``scale_range``, centred near a random robot (p = 0.9) or
    anywhere: one warp from native pixels, so labels map exactly. Keypoints outside the window get
    v = 0, boxes are clipped to it, and a robot keeps its row only if a keypoint or 30 % of its box
    is inside. Training on crops costs 2-3x less per robot than on whole frames.

    Returns dict:
      image: uint8 (out_h, out_w, 3) BGR.
      keypoints: float64 (n, 3, 3) [x, y, v], network px.
      boxes: float64 (n, 4) xywh, network px.
      areas: float64 (n,), network px^2 (native area * scale^2).
      letterbox: the :class:`Letterbox` (native <-> network, after the flips).
      flip: (horizontal, vertical) bools.
    Raises:
      DatasetError: the image file is missing, unreadable or of the wrong size.
    """
    img = read_image(sample)
    # Draw everything up front so the stream of numbers does not depend on which steps run.
    if rng is not None:
        hflip, vflip = (rng.random(2) < 0.5).tolist()
    else:
        hflip = vflip = False
    img, kps, boxes = flip(img, sample.keypoints, sample.boxes, horizontal=hflip, vertical=vflip)
    areas = np.asarray(sample.areas, np.float64)
    if rng is not None and crop_wh is not None:
        lb = _crop_letterbox(
            letterbox_params((img.shape[1], img.shape[0]), out_wh, align), kps, crop_wh, scale_range, rng
        )
        img = cv2.warpAffine(
            img,
            lb.matrix,
            lb.out_wh,
            flags=cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=(PAD_VALUE,) * 3,
        )
    else:
        img, lb = letterbox(img, out_wh, align=align)
    if rng is not None:
        img = hsv_jitter(img, rng)
    kps[..., :2] = lb.to_net(kps[..., :2])
    boxes = lb.boxes_to_net(boxes)
    if rng is not None and crop_wh is not None:
        kps, boxes, keep = _clip_to_window(kps, boxes, crop_wh)
        kps, boxes, areas = kps[keep], boxes[keep], areas[keep]
    return dict(
        image=img,
        keypoints=kps,
        boxes=boxes,
        areas=areas * lb.scale**2,
        letterbox=lb,
        flip=(hflip, vflip),
    )


def _crop_letterbox(lb0: Letterbox, kps: np.ndarray, crop_wh, scale_range, rng: np.random.Generator) -> Letterbox:
    """The Letterbox of a zoomed ``crop_wh`` window of ``lb0``'s network image (see load_example)."""
    u = rng.random(6)  # drawn up front: the stream does not depend on the image's labels
    scale = lb0.scale * (scale_range[0] + u[0] * (scale_range[1] - scale_range[0]))
    (w, h), (cw, ch) = lb0.in_wh, crop_wh
    seen = kps[..., 2] > 0
    robots = np.flatnonzero(seen.any(axis=1))
    if len(robots) and u[1] < 0.9:
        r = robots[min(int(u[2] * len(robots)), len(robots) - 1)]
        centre = kps[r, seen[r], :2].mean(axis=0) + (np.array(u[3:5]) - 0.5) * np.array([cw, ch]) / scale / 2
    else:
        centre = np.array([u[3] * w, u[4] * h])
    pad = []
    for c, size, win in ((centre[0], w, cw), (centre[1], h, ch)):
        p = win / 2 - (c + 0.5) * scale + 0.5
        span = size * scale
        pad.append(float(np.clip(p, win - span, 0.0)) if span >= win else float((win - span) / 2))
    return Letterbox(scale=float(scale), pad=(pad[0], pad[1]), in_wh=lb0.in_wh, out_wh=(int(cw), int(ch)))


def _clip_to_window(kps: np.ndarray, boxes: np.ndarray, wh) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Hide keypoints outside [0, w) x [0, h), clip boxes (n, 4) xywh to it; keep mask (n,)."""
    w, h = wh
    kps = kps.copy()
    inside = (kps[..., 0] >= 0) & (kps[..., 0] <= w - 1) & (kps[..., 1] >= 0) & (kps[..., 1] <= h - 1)
    kps[..., 2] = np.where(inside, kps[..., 2], 0)
    x0, y0 = np.clip(boxes[:, 0], 0, w), np.clip(boxes[:, 1], 0, h)
    x1, y1 = np.clip(boxes[:, 0] + boxes[:, 2], 0, w), np.clip(boxes[:, 1] + boxes[:, 3], 0, h)
    clipped = np.stack([x0, y0, x1 - x0, y1 - y0], axis=-1)
    kept_area = clipped[:, 2] * clipped[:, 3] >= 0.3 * boxes[:, 2] * boxes[:, 3]
    keep = (kps[..., 2] > 0).any(axis=1) | kept_area
    return kps, clipped, keep


def _empty_batch(batch_size: int, max_robots: int, out_wh: tuple[int, int]) -> dict:
    b, r = batch_size, max_robots
    return dict(
        image=np.zeros((b, out_wh[1], out_wh[0], 3), np.uint8),
        keypoints=np.zeros((b, r, 3, 3), np.float32),
        boxes=np.zeros((b, r, 4), np.float32),
        areas=np.zeros((b, r), np.float32),
        mask=np.zeros((b, r), bool),
        image_index=np.full((b,), -1, np.int64),
        scale=np.zeros((b,), np.float32),
        pad=np.zeros((b, 2), np.float32),
        flip=np.zeros((b, 2), bool),
    )


def make_batches(
    coco_set: CocoSet,
    batch_size: int,
    *,
    seed: int,
    epoch: int,
    max_robots: int = 8,
    out_wh: tuple[int, int] = NET_WH,
    augment: bool = True,
    shuffle: bool | None = None,
    drop_last: bool | None = None,
    align: Literal["topleft", "center"] = "topleft",
    num_workers: int | None = None,
    start_batch: int = 0,
    crop_wh: tuple[int, int] | None = None,
    scale_range: tuple[float, float] = (1.0, 1.0),
) -> Iterator[dict]:
    """One epoch of fixed-shape batches (B = batch_size, R = max_robots, H, W = out_wh[::-1]).

    Yields dict:
      image: uint8 (B, H, W, 3) BGR.
      keypoints: float32 (B, R, 3, 3) [x, y, v], network px; v = 0 in unused slots.
      boxes: float32 (B, R, 4) xywh, network px.
      areas: float32 (B, R), network px^2 (for OKS in network pixels).
      mask: bool (B, R), True where a robot is.
      image_index: int64 (B,), index into ``coco_set.samples``; -1 for padding rows.
      scale: float32 (B,), pad: float32 (B, 2): each row's letterbox (native = to_native(net)).
      flip: bool (B, 2), (horizontal, vertical) flip applied to each row.

    Args:
      seed, epoch: the order and every augmentation are a function of these alone.
      augment: random flips (each p = 0.5) and HSV jitter.
      shuffle: permute the images; default = augment.
      drop_last: drop the last partial batch (training: every step sees B real images); default =
        augment. When False the last batch is padded with empty rows (image_index -1, mask False).
      num_workers: decode threads (OpenCV releases the GIL); default min(4, cpu count). One batch
        is prepared ahead while the caller uses the current one.
      start_batch: skip the epoch's first batches without loading them (a resumed run continues
        the same epoch with the same order and augmentations).
      crop_wh, scale_range: with augment, train on zoomed windows (see :func:`load_example`);
        the batch's H, W are then crop_wh[::-1].
    Images with more than ``max_robots`` robots keep the first ``max_robots`` (one warning per call).
    Raises DatasetError (from :func:`read_image`) for an image that cannot be read.
    """
    if batch_size <= 0:
        raise ValueError(f"batch_size must be positive, got {batch_size}")
    shuffle = augment if shuffle is None else shuffle
    drop_last = augment if drop_last is None else drop_last
    n = len(coco_set.samples)
    if shuffle:
        order = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(epoch, 0))).permutation(n)
    else:
        order = np.arange(n)
    n_batches = n // batch_size if drop_last else -(-n // batch_size)
    warned = False

    def work(idx: int) -> dict:
        rng = _example_rng(seed, epoch, idx) if augment else None
        return load_example(
            coco_set.samples[idx], rng, out_wh=out_wh, align=align, crop_wh=crop_wh, scale_range=scale_range
        )

    def assemble(indices: np.ndarray, examples: list[dict]) -> dict:
        nonlocal warned
        batch = _empty_batch(batch_size, max_robots, crop_wh if (augment and crop_wh) else out_wh)
        for row, (idx, ex) in enumerate(zip(indices, examples)):
            k = ex["keypoints"].shape[0]
            if k > max_robots and not warned:
                warned = True
                warnings.warn(
                    f"image {coco_set.samples[idx].file_name} has {k} robots > max_robots={max_robots}; "
                    f"keeping the first {max_robots} (warned once per epoch)",
                    stacklevel=3,
                )
            k = min(k, max_robots)
            batch["image"][row] = ex["image"]
            batch["keypoints"][row, :k] = ex["keypoints"][:k]
            batch["boxes"][row, :k] = ex["boxes"][:k]
            batch["areas"][row, :k] = ex["areas"][:k]
            batch["mask"][row, :k] = True
            batch["image_index"][row] = idx
            batch["scale"][row] = ex["letterbox"].scale
            batch["pad"][row] = ex["letterbox"].pad
            batch["flip"][row] = ex["flip"]
        return batch

    workers = num_workers if num_workers is not None else min(4, os.cpu_count() or 1)
    with ThreadPoolExecutor(max_workers=max(1, workers)) as pool:

        def submit(b: int):
            indices = order[b * batch_size : (b + 1) * batch_size]
            return indices, [pool.submit(work, int(i)) for i in indices]

        pending = submit(start_batch) if start_batch < n_batches else None
        for b in range(start_batch, n_batches):
            indices, futures = pending
            pending = submit(b + 1) if b + 1 < n_batches else None  # prefetch
            yield assemble(indices, [f.result() for f in futures])


def benchmark(coco_set: CocoSet, batch_size: int = 16, n_batches: int = 10, **kwargs) -> float:
    """Steady-state throughput of :func:`make_batches` with augmentation, images per second.

    One batch is drawn first as warm-up (thread start, first decodes); then ``n_batches`` batches
    are timed, cycling epochs if the set is small. Prints one JSON line with the numbers.
    """

    def stream():
        epoch = 0
        while True:
            got = False
            for batch in make_batches(coco_set, batch_size, seed=0, epoch=epoch, **kwargs):
                got = True
                yield batch
            if not got:
                raise ValueError(f"the set has {len(coco_set)} images, fewer than batch_size={batch_size}")
            epoch += 1

    it = stream()
    next(it)  # warm-up
    times = []
    for _ in range(n_batches):
        t0 = time.perf_counter()
        next(it)
        times.append(time.perf_counter() - t0)
    it.close()
    ips = batch_size * n_batches / sum(times)
    print(
        json.dumps(
            {
                "images_per_s": round(ips, 1),
                "batch_size": batch_size,
                "n_batches": n_batches,
                "median_batch_ms": round(1e3 * float(np.median(times)), 2),
            }
        )
    )
    return ips
