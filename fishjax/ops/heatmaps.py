"""Keypoint heatmaps and part affinity fields (OpenPose): targets, peaks, bilinear sampling.

Coordinates are input (network) pixels, integer = pixel centre (DESIGN.md). A map at output
stride ``s`` has cell (i, j) centred on input pixel

    x = j * s + (s - 1) / 2,    y = i * s + (s - 1) / 2

(the mean of the s x s pixel centres it covers), so a point at x px sits at cell coordinate
``(x - (s - 1) / 2) / s`` (:func:`px_to_cell`, :func:`cell_to_px`). The YOLO grids in
:mod:`fishjax.ops.boxes` use the same convention. Maps are channels-last: (..., H, W, C).

Keypoint order is head, body, tail; the limbs are head->body and body->tail (:data:`LIMBS`); PAF
channels are ``[limb0 dx, limb0 dy, limb1 dx, limb1 dy]``.

Targets are written once over an ``xp`` array module: the numpy entry points run on the host in
the input pipeline, the ``*_jnp`` ones are jittable with static shapes (``out_hw`` static) and
take any leading batch dimensions, e.g. keypoints (B, R, 3, 3) with a mask (B, R).
"""

from __future__ import annotations

from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np

__all__ = [
    "LIMBS",
    "REFINEMENTS",
    "px_to_cell",
    "cell_to_px",
    "keypoint_heatmaps",
    "keypoint_heatmaps_jnp",
    "paf_targets",
    "paf_targets_jnp",
    "near_other_robots",
    "find_peaks",
    "top_k_peaks",
    "sample_bilinear",
]

LIMBS = ((0, 1), (1, 2))  # (from, to) keypoint indices: head->body, body->tail
REFINEMENTS = ("log_parabola", "parabola", "centroid", "none")
Refinement = Literal["log_parabola", "parabola", "centroid", "none"]
_LOG_FLOOR = 1e-6  # heatmap values are floored here before the log (network maps can be <= 0)


# --------------------------------------------------------------------------------------------
# Pixel <-> cell
# --------------------------------------------------------------------------------------------
def px_to_cell(xy, stride: float):
    """Input px -> cell coordinates of a stride-``stride`` map (same shape)."""
    return (xy - (stride - 1) / 2) / stride


def cell_to_px(c, stride: float):
    """Cell coordinates -> input px (same shape); inverse of :func:`px_to_cell`."""
    return c * stride + (stride - 1) / 2


# --------------------------------------------------------------------------------------------
# Targets
# --------------------------------------------------------------------------------------------
def _keypoint_heatmaps(xp, kps, mask, out_hw, stride, sigma):
    h, w = out_hw
    kps = xp.asarray(kps, xp.float32)
    valid = xp.asarray(mask, bool)[..., None] & (kps[..., 2] > 0)  # (..., R, K)
    # Zero the coordinates of skipped points so NaN placeholders never reach exp.
    x = xp.where(valid, kps[..., 0], 0.0)[..., None]  # (..., R, K, 1)
    y = xp.where(valid, kps[..., 1], 0.0)[..., None]
    xs = cell_to_px(xp.arange(w, dtype=xp.float32), stride)  # (W,) px
    ys = cell_to_px(xp.arange(h, dtype=xp.float32), stride)  # (H,) px
    # A 2-D isotropic Gaussian is the outer product of two 1-D ones: H + W exps, not H * W.
    gx = xp.exp(-((xs - x) ** 2) / (2 * sigma**2))  # (..., R, K, W)
    gy = xp.exp(-((ys - y) ** 2) / (2 * sigma**2))  # (..., R, K, H)
    g = gy[..., :, None] * gx[..., None, :]  # (..., R, K, H, W)
    g = xp.where(valid[..., None, None], g, 0.0)
    hm = xp.max(g, axis=-4, initial=0.0)  # (..., K, H, W); initial=0 lets R be 0
    return xp.moveaxis(hm, -3, -1)


def keypoint_heatmaps(kps, mask, out_hw: tuple[int, int], stride: float = 4, sigma: float = 4.0) -> np.ndarray:
    """Keypoint heatmap targets: per channel the max over robots of 2-D Gaussians.

    Args:
      kps: (..., R, K, 3) [x, y, v] input px; points with v = 0 are skipped (K = 3 here).
      mask: (..., R) bool, True where a robot is.
      out_hw: (H, W) of the map (input size / stride).
      stride: input px per cell.
      sigma: Gaussian standard deviation in input px (4 px = 1 cell at stride 4; a robot is
        ~10 px wide, so the peaks of two touching robots stay apart).
    Returns:
      float32 (..., H, W, K): exp(-d^2 / (2 sigma^2)) with d the distance from the cell centre to
      the point, so the continuous peak is 1 exactly at the (sub-pixel) keypoint.
    """
    return _keypoint_heatmaps(np, kps, mask, out_hw, stride, sigma)


def keypoint_heatmaps_jnp(kps, mask, out_hw: tuple[int, int], stride: float = 4, sigma: float = 4.0) -> jax.Array:
    """:func:`keypoint_heatmaps` in jax.numpy (jittable; ``out_hw`` static), e.g. (B, R, 3, 3)."""
    return _keypoint_heatmaps(jnp, kps, mask, out_hw, stride, sigma)


def near_other_robots(kps, mask, radius: float) -> jax.Array:
    """Which keypoints lie within ``radius`` px of another robot's labelled midline.

    The midline is the polyline head -> body -> tail of the labels (segments with a hidden end
    are skipped), so a snout pressed against, over or under another robot's side is "near".
    Jittable, any leading batch dimensions.

    Args:
      kps: (..., R, K, 3) [x, y, v] input px; points with v = 0 are never near (NaN allowed there).
      mask: (..., R) bool, True where a robot is.
      radius: px.
    Returns:
      bool (..., R, K).
    """
    kps = jnp.asarray(kps, jnp.float32)
    pt_ok = jnp.asarray(mask, bool)[..., None] & (kps[..., 2] > 0)  # (..., R, K)
    xy = jnp.where(pt_ok[..., None], kps[..., :2], 0.0)
    a, b = xy[..., :-1, :], xy[..., 1:, :]  # (..., R, J, 2) segments, J = K - 1
    seg_ok = pt_ok[..., :-1] & pt_ok[..., 1:]
    d = b - a
    p = xy[..., :, :, None, None, :]  # (..., R, K, 1, 1, 2) against every robot's segments
    a_, d_ = a[..., None, None, :, :, :], d[..., None, None, :, :, :]  # (..., 1, 1, R', J, 2)
    t = jnp.sum((p - a_) * d_, -1) / jnp.maximum(jnp.sum(d_**2, -1), 1e-6)
    dist2 = jnp.sum((p - a_ - jnp.clip(t, 0.0, 1.0)[..., None] * d_) ** 2, -1)  # (..., R, K, R', J)
    n = kps.shape[-3]
    other = ~jnp.eye(n, dtype=bool)[:, None, :, None]  # (R, 1, R', 1): not the robot itself
    ok = other & seg_ok[..., None, None, :, :]
    near = jnp.any(ok & (dist2 <= radius**2), axis=(-2, -1))
    return near & pt_ok


def _paf_targets(xp, kps, mask, out_hw, stride, limb_width, limbs):
    h, w = out_hw
    kps = xp.asarray(kps, xp.float32)
    ia = np.array([a for a, _ in limbs])
    ib = np.array([b for _, b in limbs])
    a, b = kps[..., ia, :], kps[..., ib, :]  # (..., R, L, 3)
    valid = xp.asarray(mask, bool)[..., None] & (a[..., 2] > 0) & (b[..., 2] > 0)  # (..., R, L)
    a_xy = xp.where(valid[..., None], a[..., :2], 0.0)
    d = xp.where(valid[..., None], b[..., :2], 1.0) - a_xy
    length = xp.sqrt(xp.sum(d**2, axis=-1))  # (..., R, L) px
    valid = valid & (length > 1e-3)  # a limb of zero length has no direction
    u = d / xp.maximum(length, 1e-3)[..., None]  # (..., R, L, 2) unit
    xs = cell_to_px(xp.arange(w, dtype=xp.float32), stride)
    ys = cell_to_px(xp.arange(h, dtype=xp.float32), stride)

    def ex(v):  # (..., R, L) -> (..., R, L, 1, 1)
        return v[..., None, None]

    rx = xs[None, :] - ex(a_xy[..., 0])  # (..., R, L, 1, W)
    ry = ys[:, None] - ex(a_xy[..., 1])  # (..., R, L, H, 1)
    along = rx * ex(u[..., 0]) + ry * ex(u[..., 1])  # (..., R, L, H, W) px along the limb
    perp = rx * ex(u[..., 1]) - ry * ex(u[..., 0])  # signed px across it
    # Distance to the segment (a capsule): the field reaches the keypoints themselves, so a
    # line integral sampled at its end points sees full support.
    past = along - xp.clip(along, 0.0, ex(length))
    on = ex(valid) & (past**2 + perp**2 <= limb_width**2)  # (..., R, L, H, W)
    onf = on.astype(xp.float32)
    count = xp.sum(onf, axis=-4)  # (..., L, H, W)
    vx = xp.sum(onf * ex(u[..., 0]), axis=-4) / xp.maximum(count, 1.0)
    vy = xp.sum(onf * ex(u[..., 1]), axis=-4) / xp.maximum(count, 1.0)
    paf = xp.stack([vx, vy], axis=-1)  # (..., L, H, W, 2)
    paf = xp.moveaxis(paf, -4, -2)  # (..., H, W, L, 2)
    paf = paf.reshape(paf.shape[:-2] + (2 * len(limbs),))
    return paf, xp.moveaxis(count, -3, -1)


def paf_targets(
    kps,
    mask,
    out_hw: tuple[int, int],
    stride: float = 4,
    limb_width: float = 4.0,
    *,
    limbs=LIMBS,
    return_count: bool = False,
):
    """Part affinity field targets (OpenPose): unit vectors along each limb near its segment.

    A cell gets limb l of robot r when its centre is within ``limb_width`` px of the segment
    from keypoint ``limbs[l][0]`` to ``limbs[l][1]`` (both with v > 0). Where several robots'
    limbs cover a cell their unit vectors are averaged (OpenPose), so at an X crossing the field
    points between the two directions and the line integrals of both limbs stay positive.

    Args:
      kps: (..., R, K, 3) [x, y, v] input px.
      mask: (..., R) bool.
      out_hw: (H, W) of the map; stride: input px per cell.
      limb_width: half-width of the field in input px (a robot is ~10 px wide).
      return_count: also return how many limbs cover each cell. The count is 0 where the target
        is "no limb" and > 1 where limbs overlap (the averaged vector is shorter than 1 there):
        a loss may use it to weight or ignore those cells; the plain OpenPose L2 does not need it.
    Returns:
      float32 (..., H, W, 2L) [dx, dy] per limb, or (paf, count (..., H, W, L) float32).
    """
    paf, count = _paf_targets(np, kps, mask, out_hw, stride, limb_width, limbs)
    return (paf, count) if return_count else paf


def paf_targets_jnp(
    kps,
    mask,
    out_hw: tuple[int, int],
    stride: float = 4,
    limb_width: float = 4.0,
    *,
    limbs=LIMBS,
    return_count: bool = False,
):
    """:func:`paf_targets` in jax.numpy (jittable; ``out_hw``, ``limbs``, ``return_count`` static)."""
    paf, count = _paf_targets(jnp, kps, mask, out_hw, stride, limb_width, limbs)
    return (paf, count) if return_count else paf


# --------------------------------------------------------------------------------------------
# Peaks
# --------------------------------------------------------------------------------------------
def _peak_mask(xp, h, radius: int):
    """(..., H, W) bool: strict local maxima in a (2r+1)^2 window.

    Ties are broken by raster order (the earlier cell wins), so a point exactly between two cell
    centres, whose two cells hold equal values, gives one peak and not two.
    """
    r = int(radius)
    hh, ww = h.shape[-2:]
    pad = [(0, 0)] * (h.ndim - 2) + [(r, r), (r, r)]
    hp = xp.pad(h, pad, constant_values=-xp.inf)
    peak = xp.isfinite(h)
    for di in range(-r, r + 1):
        for dj in range(-r, r + 1):
            if di == 0 and dj == 0:
                continue
            nb = hp[..., r + di : r + di + hh, r + dj : r + dj + ww]
            earlier = di < 0 or (di == 0 and dj < 0)
            peak = peak & ((h > nb) if earlier else (h >= nb))
    return peak


def _axis_offset(xp, values_at, pos, n: int, method: str):
    """Sub-cell offset along one axis from 3 samples; ``values_at(d)`` reads at pos + d.

    The 3 samples are at pos-1, pos, pos+1, or pos, pos+1, pos+2 (pos-2, pos-1, pos) on the
    first (last) cell, where the missing neighbour is off the map: the log of a Gaussian is a
    quadratic everywhere, so a one-sided fit is still exact for Gaussian peaks at the border.
    The offset is clipped to half a cell.

    Returns:
      (offset, gain): offset in cells; gain = fitted value at the offset minus the value at pos
      (in the fitted space: log for "log_parabola"), so the peak's height is refined too.
    """
    zeros = xp.zeros(pos.shape, xp.float32)
    if n < 3 or method == "none":
        return zeros, zeros
    o = xp.where(pos == 0, 0, xp.where(pos == n - 1, -2, -1))
    v = [values_at(o + k) for k in range(3)]
    if method == "log_parabola":
        v = [xp.log(xp.maximum(vk, _LOG_FLOOR)) for vk in v]
    m = o + 1  # the middle sample, relative to pos
    slope = (v[2] - v[0]) / 2  # derivative at m
    curv = v[2] - 2 * v[1] + v[0]  # second derivative; < 0 at a maximum
    safe = xp.where(curv < 0, curv, -1.0)
    t = xp.clip(m - slope / safe, -0.5, 0.5)

    def fit(tt):  # quadratic through v, up to v[1]
        return slope * (tt - m) + curv / 2 * (tt - m) ** 2

    ok = curv < 0
    return (
        xp.where(ok, t, 0.0).astype(xp.float32),
        xp.where(ok, fit(t) - fit(xp.zeros_like(t)), 0.0).astype(xp.float32),
    )


def _refine(xp, h, i, j, method: str):
    """Refine peaks at integer cells (i, j): h (..., H, W), i, j (..., N) -> (dy, dx, height).

    dy, dx: sub-cell offsets; height: the fitted peak value (the cell's value for "centroid" and
    "none").
    """
    if method not in REFINEMENTS:
        raise ValueError(f"refine must be one of {REFINEMENTS}, got {method!r}")
    hh, ww = h.shape[-2:]
    flat = h.reshape(h.shape[:-2] + (hh * ww,))

    def at(ii, jj):  # values at cells (ii, jj), clamped onto the map
        ii, jj = xp.minimum(xp.maximum(ii, 0), hh - 1), xp.minimum(xp.maximum(jj, 0), ww - 1)
        return xp.take_along_axis(flat, ii * ww + jj, axis=-1)

    if method == "centroid":
        # 3x3 centre of mass of the non-negative values; off-map neighbours weigh nothing.
        sw = sy = sx = 0.0
        for di in (-1, 0, 1):
            for dj in (-1, 0, 1):
                inside = (i + di >= 0) & (i + di < hh) & (j + dj >= 0) & (j + dj < ww)
                wgt = xp.where(inside, xp.maximum(at(i + di, j + dj), 0.0), 0.0)
                sw, sy, sx = sw + wgt, sy + wgt * di, sx + wgt * dj
        sw = xp.maximum(sw, 1e-12)
        return (sy / sw).astype(xp.float32), (sx / sw).astype(xp.float32), at(i, j)
    dy, gy = _axis_offset(xp, lambda d: at(i + d, j), i, hh, method)
    dx, gx = _axis_offset(xp, lambda d: at(i, j + d), j, ww, method)
    # The two axes' gains add: exact for a separable (log-)quadratic, i.e. an isotropic or
    # axis-aligned Gaussian.
    peak = at(i, j)
    if method == "log_parabola":
        return dy, dx, peak * xp.exp(gy + gx)
    return dy, dx, peak + gy + gx


def find_peaks(
    heatmap,
    threshold: float = 0.1,
    nms_radius: int = 1,
    stride: float = 4,
    refine: Refinement = "log_parabola",
) -> np.ndarray:
    """Peaks of one heatmap channel with sub-pixel refinement (numpy, host side).

    Args:
      heatmap: (H, W) map at output stride ``stride``.
      threshold: a peak's value must exceed it.
      nms_radius: in cells; a peak is the strict maximum of its (2r+1)^2 window (ties go to the
        earlier cell in raster order).
      refine: "log_parabola" (default: a parabola through the log of the 3 samples on each axis,
        exact for a Gaussian), "parabola" (same on the raw values), "centroid" (3x3 weighted
        centroid), or "none". tests/test_ops_heatmaps.py compares them.
    Returns:
      float64 (N, 3) [x, y, score] in input px, sorted by score (descending); score is the
      height of the fitted peak (1 for a clean target Gaussian wherever it sits between cells;
      the cell's own value for "centroid" and "none"). The threshold applies to the cell value.
    """
    h = np.asarray(heatmap, np.float32)
    if h.ndim != 2:
        raise ValueError(f"heatmap must be (H, W), got shape {h.shape}")
    peak = _peak_mask(np, h, nms_radius) & (h > threshold)
    i, j = np.nonzero(peak)
    dy, dx, height = _refine(np, h, i, j, refine)
    score = height.astype(np.float64)
    out = np.stack(
        [cell_to_px(j + dx.astype(np.float64), stride), cell_to_px(i + dy.astype(np.float64), stride), score], axis=-1
    ).reshape(-1, 3)
    return out[np.argsort(-score, kind="stable")]


def top_k_peaks(
    heatmaps,
    k: int,
    stride: float = 4,
    nms_radius: int = 1,
    refine: Refinement = "log_parabola",
) -> jax.Array:
    """The k peaks with the highest cell values in every channel, fixed shape, for jitted inference.

    Args:
      heatmaps: (..., H, W, K) maps (e.g. (B, H, W, 3)); k: peaks per channel (<= H * W).
      stride, nms_radius, refine: as in :func:`find_peaks` (``k``, ``nms_radius``, ``refine``
        static).
    Returns:
      float32 (..., K, k, 3) [x, y, score] in input px, by score (the refined height, as in
      :func:`find_peaks`) descending. Slots beyond the channel's last peak have score -inf, so
      ``score > threshold`` is the validity mask.
    """
    h = jnp.moveaxis(jnp.asarray(heatmaps, jnp.float32), -1, -3)  # (..., K, H, W)
    hh, ww = h.shape[-2:]
    peak = _peak_mask(jnp, h, nms_radius)
    masked = jnp.where(peak, h, -jnp.inf).reshape(h.shape[:-2] + (hh * ww,))
    score, idx = jax.lax.top_k(masked, k)  # (..., K, k)
    i, j = idx // ww, idx % ww
    dy, dx, height = _refine(jnp, h, i, j, refine)
    score = jnp.where(jnp.isfinite(score), height, -jnp.inf)
    out = jnp.stack([cell_to_px(j + dx, stride), cell_to_px(i + dy, stride), score], axis=-1)
    order = jnp.argsort(-score, axis=-1, stable=True)  # refined heights may swap neighbours
    return jnp.take_along_axis(out, order[..., None], axis=-2)


# --------------------------------------------------------------------------------------------
# Sampling
# --------------------------------------------------------------------------------------------
def sample_bilinear(grid, xy_px, stride: float = 4) -> np.ndarray:
    """Bilinear read of a map at input-pixel positions (numpy).

    Args:
      grid: (H, W, C) map at output stride ``stride``.
      xy_px: (..., 2) [x, y] input px; positions off the map read the nearest edge cell.
    Returns:
      (..., C) float64.
    """
    grid = np.asarray(grid, np.float64)
    hh, ww = grid.shape[:2]
    c = px_to_cell(np.asarray(xy_px, np.float64), stride)
    cx, cy = np.clip(c[..., 0], 0, ww - 1), np.clip(c[..., 1], 0, hh - 1)
    x0 = np.minimum(np.floor(cx).astype(np.int64), max(ww - 2, 0))
    y0 = np.minimum(np.floor(cy).astype(np.int64), max(hh - 2, 0))
    x1, y1 = np.minimum(x0 + 1, ww - 1), np.minimum(y0 + 1, hh - 1)
    fx, fy = (cx - x0)[..., None], (cy - y0)[..., None]
    top = grid[y0, x0] * (1 - fx) + grid[y0, x1] * fx
    bottom = grid[y1, x0] * (1 - fx) + grid[y1, x1] * fx
    return top * (1 - fy) + bottom * fy
