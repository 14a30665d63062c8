"""Depthwise convolution written as shifted multiply-adds, fast on XLA:CPU.

On XLA:CPU a grouped convolution (`lax.conv_general_dilated(..., feature_group_count=C)`, i.e.
`nn.Conv(feature_group_count=C)`) runs 10-60x slower than the same arithmetic written as a sum of
kh*kw shifted slices, which XLA fuses into one elementwise loop
(experiments/bench_depthwise.py, experiments/results/bench_depthwise.json).  Autodiff of that sum
is slow again (the transposed slices become kh*kw padded copies, and the kh*kw weight-gradient
reductions each materialise a shifted copy of the input), so the backward pass is written by hand:

- input gradient: per output phase (stride**2 of them) a sum of shifted slices of the padded
  cotangent times the flipped kernel taps of that phase, then the phases are interleaved;
- kernel gradient: a `lax.scan` over the batch, one variadic `lax.reduce` (all kh*kw sums in one
  pass) per image, so each pass works on one image that stays in cache.

Padding is TF/flax 'SAME': out = ceil(n / s), total pad = max((out - 1) * s + k - n, 0), with
the extra pixel (odd total) after, not before.
"""

from __future__ import annotations

from functools import partial

import flax.linen as nn
import jax
import jax.numpy as jnp
from jax import lax

from fishjax.models.initializers import variance_scaling


def same_padding(n: int, k: int, s: int) -> tuple[int, tuple[int, int]]:
    """TF 'SAME' for one axis of length n, kernel k, stride s -> (out_len, (pad_before, pad_after))."""
    out = -(-n // s)
    total = max((out - 1) * s + k - n, 0)
    return out, (total // 2, total - total // 2)


def strided_taps(xp, kh: int, kw: int, s: int, ho: int, wo: int):
    """Yield ((i, j), xp[:, i::s, j::s][:, :ho, :wo]) for every tap of a kh x kw kernel."""
    b, _, _, c = xp.shape
    for i in range(kh):
        for j in range(kw):
            yield (i, j), lax.slice(xp, (0, i, j, 0), (b, i + (ho - 1) * s + 1, j + (wo - 1) * s + 1, c), (1, s, s, 1))


def pad_same(x, kh: int, kw: int, s: int):
    """x (B, H, W, C) -> (padded x, out_h, out_w)."""
    ho, ph = same_padding(x.shape[1], kh, s)
    wo, pw = same_padding(x.shape[2], kw, s)
    return jnp.pad(x, ((0, 0), ph, pw, (0, 0))), ho, wo


def _forward(x, kernel, s: int):
    kh, kw = kernel.shape[:2]
    xp, ho, wo = pad_same(x, kh, kw, s)
    out = None
    for (i, j), tap in strided_taps(xp, kh, kw, s, ho, wo):
        term = tap * kernel[i, j, 0]
        out = term if out is None else out + term
    return out


def _input_grad(g, kernel, s: int, in_hw: tuple[int, int]):
    """Cotangent g (B, Ho, Wo, C) -> input gradient (B, H, W, C).

    Input row h = s*m + r (phase r) was read by output row o through tap i when
    h + pad_before = s*o + i, i.e. o = m + (r + pad_before - i) / s for the taps i of the right parity.
    """
    kh, kw = kernel.shape[:2]
    b, ho, wo, c = g.shape
    h, w = in_hw
    hs, ws = -(-h // s), -(-w // s)  # rows / columns per phase

    def phase_taps(n, k):  # {phase r: [(tap i, output offset d)]}
        pad0 = same_padding(n, k, s)[1][0]
        return {r: [(i, (r + pad0 - i) // s) for i in range(k) if (r + pad0 - i) % s == 0] for r in range(s)}

    th, tw = phase_taps(h, kh), phase_taps(w, kw)
    dh = [d for taps in th.values() for _, d in taps]
    dw = [d for taps in tw.values() for _, d in taps]
    bh, bw = max(0, -min(dh)), max(0, -min(dw))
    gp = jnp.pad(g, ((0, 0), (bh, max(0, hs + max(dh) - ho)), (bw, max(0, ws + max(dw) - wo)), (0, 0)))
    phases = []
    for rh in range(s):
        row = []
        for rw in range(s):
            acc = jnp.zeros((b, hs, ws, c), g.dtype)  # a phase with no taps (k < s) stays zero
            for i, di in th[rh]:
                for j, dj in tw[rw]:
                    acc = acc + gp[:, bh + di : bh + di + hs, bw + dj : bw + dj + ws] * kernel[i, j, 0]
            row.append(acc)
        phases.append(row)
    if s == 1:
        return phases[0][0]
    out = jnp.stack([jnp.stack(row, axis=3) for row in phases], axis=2)  # (B, hs, s, ws, s, C)
    return out.reshape(b, s * hs, s * ws, c)[:, :h, :w]


def _kernel_grad(x, g, kh: int, kw: int, s: int):
    """Input x (B, H, W, C), cotangent g (B, Ho, Wo, C) -> kernel gradient (kh, kw, 1, C)."""

    def one_image(acc, xg):
        xi, gi = xg[0][None], xg[1][None]
        xp, ho, wo = pad_same(xi, kh, kw, s)
        prods = tuple(tap * gi for _, tap in strided_taps(xp, kh, kw, s, ho, wo))
        zeros = tuple(jnp.zeros((), acc.dtype) for _ in prods)
        sums = lax.reduce(prods, zeros, lambda a, b: tuple(u + v for u, v in zip(a, b)), (0, 1, 2))
        return acc + jnp.stack(sums).reshape(kh, kw, 1, -1).astype(acc.dtype), None

    acc0 = jnp.zeros((kh, kw, 1, x.shape[-1]), jnp.result_type(x.dtype, g.dtype))
    return lax.scan(one_image, acc0, (x, g))[0]


@partial(jax.custom_vjp, nondiff_argnums=(2,))
def depthwise_conv(x, kernel, stride: int = 1):
    """Depthwise 'SAME' convolution (cross-correlation, like lax.conv).

    x (B, H, W, C), kernel (kh, kw, 1, C) (nn.Conv's grouped layout) -> (B, ceil(H/s), ceil(W/s), C).
    Equals `lax.conv_general_dilated(x, kernel, (s, s), 'SAME', feature_group_count=C)` with NHWC/HWIO.
    """
    return _forward(x, kernel, stride)


def _fwd(x, kernel, stride):
    return _forward(x, kernel, stride), (x, kernel)


def _bwd(stride, res, g):
    x, kernel = res
    dx = _input_grad(g, kernel, stride, x.shape[1:3]).astype(x.dtype)
    dk = _kernel_grad(x, g, kernel.shape[0], kernel.shape[1], stride).astype(kernel.dtype)
    return dx, dk


depthwise_conv.defvjp(_fwd, _bwd)


class DepthwiseConv(nn.Module):
    """Drop-in for `nn.Conv(C, kernel_size, strides, 'SAME', feature_group_count=C)` on NHWC input.

    Params: `kernel` (kh, kw, 1, C) and, with use_bias, `bias` (C,), the shapes nn.Conv would make.
    The default init is He (variance 2 / (kh*kw), truncated normal): the fan of a depthwise filter is
    its kh*kw taps, as in the EfficientNet reference.
    """

    kernel_size: tuple[int, int] = (3, 3)
    strides: int = 1
    use_bias: bool = False
    dtype: jnp.dtype | None = None
    param_dtype: jnp.dtype = jnp.float32
    kernel_init: nn.initializers.Initializer = variance_scaling(2.0, "fan_in")

    @nn.compact
    def __call__(self, x):
        """x (B, H, W, C) -> (B, ceil(H/s), ceil(W/s), C)."""
        c = x.shape[-1]
        kernel = self.param("kernel", self.kernel_init, (*self.kernel_size, 1, c), self.param_dtype)
        bias = self.param("bias", nn.initializers.zeros, (c,), self.param_dtype) if self.use_bias else None
        x, kernel, bias = nn.dtypes.promote_dtype(x, kernel, bias, dtype=self.dtype)
        y = depthwise_conv(x, kernel, self.strides)
        return y if bias is None else y + bias
