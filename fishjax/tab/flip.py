"""Horizontal-flip test-time averaging of TAB's estimator maps.

The network sees the frame and its mirror image in one batch; the mirror's heatmaps and part
affinity fields are mirrored back (a PAF's x component changes sign) and averaged with the frame's
own.  The boxes are the frame's alone: parsing uses them only to say which peaks may be grouped into
one robot, not where the parts are.  The head/body/tail parts have no left and right, so no channels
swap.

A map's cell j is centred on input pixel j*s + (s-1)/2 (`fishjax.ops.heatmaps.cell_to_px`); the
mirror of pixel x is W-1-x, which is the centre of cell W/s-1-j: mirroring a map's columns is
exact, with no sub-cell shift, when W is a multiple of the stride s (TAB inputs are multiples of 32).

Measured (experiments/tab/README.md, "Flip averaging at test time"): +0.010 touching AP on the
seed-7 stills for the bundled model (gap 0.066 -> 0.056), at 1.56x the time per frame.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

ESTIMATOR_MAPS = ("heatmaps", "pafs")
_X_SIGNED = ("pafs",)  # (dx, dy) pairs: channels 0, 2, 4, ... are x components


def mirror_map(m: jax.Array, name: str) -> jax.Array:
    """(B, H, W, C) map of the mirrored image -> the same map in the frame's orientation."""
    m = m[:, :, ::-1]
    if name in _X_SIGNED:
        sign = jnp.where(jnp.arange(m.shape[-1]) % 2 == 0, -1.0, 1.0).astype(m.dtype)
        m = m * sign
    return m


def flip_averaged(apply_fn, variables, x: jax.Array) -> dict:
    """TAB outputs for x (B, H, W, 3) float with the estimator maps averaged over x and its mirror.

    apply_fn(variables, x) -> the model's output dict (as `TAB.apply(..., train=False)[0]`); the
    result has the same keys and shapes, "yolo" (if any) from x alone.
    """
    b = x.shape[0]
    out = apply_fn(variables, jnp.concatenate([x, x[:, :, ::-1]]))
    res = {k: jax.tree_util.tree_map(lambda a: a[:b], v) for k, v in out.items()}
    for name in ESTIMATOR_MAPS:
        if name in out:
            res[name] = 0.5 * (out[name][:b] + mirror_map(out[name][b:], name))
    return res
