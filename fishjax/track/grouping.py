"""ROI-path parsing with the PAF line integrals computed inside the jitted crop call.

`fishjax.ops.grouping.group_robots` samples the part affinity fields on the host, pair by pair
(numpy: ~2 ms per crop, most of it in `limb_scores` / `sample_bilinear`, on few peaks).  On the
ROI path the peaks are the fixed top-k of each crop, so every candidate limb of every crop is
known inside the jitted call: `limb_stats` samples them all there (S crops x 2 limbs x k x k
pairs x n samples, a few thousand bilinear reads), and `group_scored` runs the rest of
`group_robots` (matching, completion, boxes, scores) on the host from those numbers.  Same
rules, same defaults: `tests/test_track.py` checks that the two give the same robots.
"""

from __future__ import annotations

import numpy as np

from fishjax.ops.grouping import LIMBS, MAX_LIMB_PX, MIN_LIMB_PX, group_by_limb_scores


def limb_stats(peaks, pafs, stride: float = 4, n_samples: int = 10, sample_threshold: float = 0.05):
    """PAF support of every candidate limb, jnp (inside jit).

    peaks (S, 3, k, 3) [x, y, score] input px (`top_k_peaks`), pafs (S, H, W, 4) ->
    (mean (S, 2, k, k), frac (S, 2, k, k)) per limb (head->body, body->tail) and pair (from
    peak i, to peak j): the mean of PAF . unit(a -> b) over `n_samples` points of the segment
    and the share of samples above `sample_threshold` (`limb_scores` without its length terms,
    which the host adds in float64).
    """
    import jax.numpy as jnp

    hh, ww = pafs.shape[1:3]
    t = jnp.linspace(0.0, 1.0, n_samples)

    def one_crop(pk, paf):  # (3, k, 3), (H, W, 4)
        out_m, out_f = [], []
        for li, (ka, kb) in enumerate(LIMBS):
            a, b = pk[ka, :, :2], pk[kb, :, :2]  # (k, 2)
            d = b[None] - a[:, None]  # (k, k, 2)
            u = d / jnp.maximum(jnp.linalg.norm(d, axis=-1), 1e-9)[..., None]
            pts = a[:, None, None] + t[:, None] * d[:, :, None]  # (k, k, n, 2)
            c = (pts - (stride - 1) / 2) / stride  # px_to_cell
            cx, cy = jnp.clip(c[..., 0], 0, ww - 1), jnp.clip(c[..., 1], 0, hh - 1)
            x0 = jnp.minimum(jnp.floor(cx).astype(jnp.int32), max(ww - 2, 0))
            y0 = jnp.minimum(jnp.floor(cy).astype(jnp.int32), max(hh - 2, 0))
            x1, y1 = jnp.minimum(x0 + 1, ww - 1), jnp.minimum(y0 + 1, hh - 1)
            fx, fy = (cx - x0)[..., None], (cy - y0)[..., None]
            g = paf[..., 2 * li : 2 * li + 2]
            top = g[y0, x0] * (1 - fx) + g[y0, x1] * fx
            bottom = g[y1, x0] * (1 - fx) + g[y1, x1] * fx
            val = top * (1 - fy) + bottom * fy  # (k, k, n, 2)
            dots = jnp.sum(val * u[:, :, None], axis=-1)  # (k, k, n)
            out_m.append(dots.mean(-1))
            out_f.append(jnp.mean(dots > sample_threshold, axis=-1))
        return jnp.stack(out_m), jnp.stack(out_f)

    import jax

    return jax.vmap(one_crop)(jnp.asarray(peaks, jnp.float32), jnp.asarray(pafs, jnp.float32))


def _scores(mean, frac, a, b, max_length, min_length, min_fraction):
    """`limb_scores` from precomputed (Na, Nb) mean / frac: + length prior, -inf where not a limb."""
    d = b[None, :, :] - a[:, None, :]
    length = np.linalg.norm(d, axis=-1)
    with np.errstate(divide="ignore"):
        prior = np.minimum(max_length / length - 1.0, 0.0)
    ok = (length > 1e-6) & (length >= min_length) & (frac >= min_fraction)
    return np.where(ok, mean + prior, -np.inf)


def group_scored(
    peaks,
    mean,
    frac,
    boxes,
    *,
    max_lengths=MAX_LIMB_PX,
    min_lengths=MIN_LIMB_PX,
    min_limb_score: float = 0.2,
    min_fraction: float = 0.8,
    part_weight: float = 0.1,
    box_margin: float = 5.0,
    min_parts: int = 2,
    keep_unboxed: bool = False,
    unboxed_score: float = 0.5,
    matching="greedy",
    complete_limbs: bool = True,
    complete_fraction: float = 0.2,
    max_bend_deg: float = 75.0,
) -> list[dict]:
    """`group_robots` with the PAF sampling done: peaks = 3 arrays (N_k, 3) (each the first N_k
    of the k slots that `limb_stats` saw), mean / frac (2, k, k) from `limb_stats`, boxes (M, 5)
    after NMS.  Returns the robots as `group_robots` does (same keyword defaults)."""
    parts = [np.asarray(p, np.float64).reshape(-1, 3) for p in peaks]

    def score(l: int, fraction: float) -> np.ndarray:
        pa, pb = parts[LIMBS[l][0]], parts[LIMBS[l][1]]
        m = np.asarray(mean[l][: len(pa), : len(pb)], np.float64)
        f = np.asarray(frac[l][: len(pa), : len(pb)], np.float64)
        return _scores(m, f, pa[:, :2], pb[:, :2], max_lengths[l], min_lengths[l], fraction)

    return group_by_limb_scores(
        parts,
        boxes,
        score,
        max_lengths=max_lengths,
        min_lengths=min_lengths,
        min_limb_score=min_limb_score,
        min_fraction=min_fraction,
        part_weight=part_weight,
        box_margin=box_margin,
        min_parts=min_parts,
        keep_unboxed=keep_unboxed,
        unboxed_score=unboxed_score,
        matching=matching,
        complete_limbs=complete_limbs,
        complete_fraction=complete_fraction,
        max_bend_deg=max_bend_deg,
    )
