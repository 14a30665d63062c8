"""A keypoint refiner: a small CNN that reads a native-resolution patch around one keypoint estimate
and says where in it the keypoint is, behind `init` / `apply`.

    ref = KeypointRefiner()
    params = ref.init(key, x)["params"]          # x (B, P, P, 4) float32, see `refiner_input`
    logits = ref.apply({"params": params}, x)    # (B, P/2, P/2, 3): head, body, tail
    offsets = soft_argmax(logits)                # (B, 3, 2) px from the patch centre

TAB sees the frame letterboxed to 448x288, 0.6x native, where a robot is ~10 px wide; its 1/4 maps
are ~6.7 native px a cell.  Where two robots touch its parts come out ~2 px off (experiments/tab/
README.md).  The refiner sees the same part at native scale, with a prior channel that marks where
the first estimate is, so of two heads side by side it takes the one the estimate meant.
Soft-argmax (integral regression) over its stride-2 map gives sub-pixel offsets and is trained
with L1 on them.
"""

from __future__ import annotations

from collections.abc import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

PATCH = 32  # native px a side; the output map is PATCH / 2 a side (stride 2)
PRIOR_SIGMA = 3.0  # px, the prior channel's Gaussian around the first estimate


class KeypointRefiner(nn.Module):
    """(B, P, P, 4) patches -> (B, P/2, P/2, 3) logits of where head, body, tail are.

    The patch is folded 2x2 into channels (space-to-depth, so no pixel is skipped), then 3x3 convs at
    P/2 with dilations growing to see the whole patch: a strided or dilated form at full resolution
    costs 2-2.4x the time on XLA:CPU for the same receptive field (measured, batch 256)."""

    features: Sequence[int] = (32, 32, 32, 32)
    dilations: Sequence[int] = (1, 1, 2, 4)

    @nn.compact
    def __call__(self, x):
        b, h, w, c = x.shape
        x = x.reshape(b, h // 2, 2, w // 2, 2, c).transpose(0, 1, 3, 2, 4, 5).reshape(b, h // 2, w // 2, 4 * c)
        for f, d in zip(self.features, self.dilations):
            x = nn.relu(nn.Conv(f, (3, 3), kernel_dilation=d, padding="SAME")(x))
        return nn.Conv(3, (1, 1))(x)


def cell_offsets(size: int, stride: int = 2) -> jax.Array:
    """(size,) px from the patch centre to the centre of each output cell along one axis.

    A patch of P = size * stride px is centred at (P - 1) / 2 (pixel centres at integers, as
    cv2.getRectSubPix cuts it); cell u covers px stride*u .. stride*u + stride - 1."""
    p = size * stride
    return jnp.arange(size) * stride + (stride - 1) / 2 - (p - 1) / 2


def soft_argmax(logits: jax.Array, stride: int = 2) -> jax.Array:
    """(B, S, S, K) logits -> (B, K, 2) expected (dx, dy) in px from the patch centre."""
    b, h, w, k = logits.shape
    prob = jax.nn.softmax(logits.reshape(b, h * w, k), axis=1).reshape(b, h, w, k)
    gx, gy = cell_offsets(w, stride), cell_offsets(h, stride)
    dx = jnp.einsum("bhwk,w->bk", prob, gx)
    dy = jnp.einsum("bhwk,h->bk", prob, gy)
    return jnp.stack([dx, dy], axis=-1)


def refiner_input(patches: jax.Array) -> jax.Array:
    """(B, P, P, 3) uint8 BGR patches -> (B, P, P, 4) float32: colour in [-0.5, 0.5] and the prior
    channel, a Gaussian of PRIOR_SIGMA px at the patch centre."""
    b, p = patches.shape[0], patches.shape[1]
    c = jnp.arange(p) - (p - 1) / 2
    prior = jnp.exp(-(c[None, :] ** 2 + c[:, None] ** 2) / (2 * PRIOR_SIGMA**2))
    x = patches.astype(jnp.float32) / 255.0 - 0.5
    return jnp.concatenate([x, jnp.broadcast_to(prior[None, :, :, None], (b, p, p, 1))], axis=-1)
