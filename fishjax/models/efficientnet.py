"""EfficientNet backbones (Tan & Le 2019) returning the stride-8, 16 and 32 feature maps.

Variants by name (`VARIANTS`):

- "b0".."b4": the paper's compound scaling of the B0 stages, (width, depth) = (1.0, 1.0), (1.0, 1.1),
  (1.1, 1.2), (1.2, 1.4), (1.4, 1.8); channels rounded to multiples of 8, repeats rounded up.
- "b0_lite": B0 at width 0.5 (same depth, kernels and squeeze-excitation) with hard-swish in place
  of swish, for real time on a 2-core CPU (tab.py has the timings).
- "tiny": a handful of narrow blocks for tests; still strides 8/16/32.

The classification top (1x1 conv to 1280, pooling, dense) is left out: the TAB heads read the
stage outputs, as EfficientDet does.  Random init only (no pretrained weights exist here):
convolutions He-normal over fan-out, depthwise He over their kh*kw taps, as in the reference.
BatchNorm uses the reference momentum 0.99 and epsilon 1e-3.  Depthwise convolutions go through
`DepthwiseConv` (shifted multiply-adds), not a grouped nn.Conv, which is 10-60x slower on XLA:CPU.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import flax.linen as nn
import jax.numpy as jnp

from fishjax.models.depthwise import DepthwiseConv, pad_same, strided_taps
from fishjax.models.initializers import variance_scaling

conv_init = variance_scaling(2.0, "fan_out")  # He over fan-out, as the EfficientNet reference


@dataclasses.dataclass(frozen=True)
class Stage:
    """One EfficientNet stage of identical MBConv blocks (the first one carries the stride)."""

    expand: int  # expansion ratio of the 1x1 conv
    kernel: int  # depthwise kernel size
    stride: int
    features: int  # output channels before width scaling
    repeats: int  # blocks before depth scaling


B0_STAGES = (
    Stage(1, 3, 1, 16, 1),
    Stage(6, 3, 2, 24, 2),
    Stage(6, 5, 2, 40, 2),  # ends at stride 8
    Stage(6, 3, 2, 80, 3),
    Stage(6, 5, 1, 112, 3),  # ends at stride 16
    Stage(6, 5, 2, 192, 4),
    Stage(6, 3, 1, 320, 1),  # ends at stride 32
)

TINY_STAGES = (  # five blocks: no expansion, a residual (for stochastic depth), 3x3 and 5x5
    Stage(1, 3, 2, 8, 1),
    Stage(2, 3, 2, 16, 2),  # ends at stride 8
    Stage(2, 5, 2, 16, 1),
    Stage(2, 3, 2, 24, 1),
)


@dataclasses.dataclass(frozen=True)
class BackboneSpec:
    """Stages plus compound-scaling multipliers."""

    width: float = 1.0
    depth: float = 1.0
    stem: int = 32
    stages: tuple[Stage, ...] = B0_STAGES
    se_ratio: float = 0.25  # squeeze channels = se_ratio * block input channels; 0 = no SE
    act: str = "swish"  # a key of ACTIVATIONS

    def filters(self, n: int) -> int:
        return round_filters(n, self.width)

    def repeats(self, n: int) -> int:
        return int(math.ceil(self.depth * n))


VARIANTS = {
    "b0": BackboneSpec(1.0, 1.0),
    "b1": BackboneSpec(1.0, 1.1),
    "b2": BackboneSpec(1.1, 1.2),
    "b3": BackboneSpec(1.2, 1.4),
    "b4": BackboneSpec(1.4, 1.8),
    "b0_lite": BackboneSpec(0.5, 1.0, act="hard_swish"),
    "tiny": BackboneSpec(1.0, 1.0, stem=8, stages=TINY_STAGES),
}


def round_filters(n: int, width: float, divisor: int = 8) -> int:
    """Scale a channel count by `width` and round to a multiple of `divisor`, never below 90 %."""
    n *= width
    out = max(divisor, int(n + divisor / 2) // divisor * divisor)
    return int(out + divisor if out < 0.9 * n else out)


# swish (x * sigmoid(x)) is the paper's; on XLA:CPU its exp makes an activation pass 2.5x dearer
# than a plain memory pass, which hard_swish (x * relu6(x + 3) / 6) is not.
ACTIVATIONS = {"swish": nn.swish, "hard_swish": nn.hard_swish, "relu6": nn.relu6}


class PatchConv(nn.Module):
    """'SAME' kxk conv without bias as im2col + one matmul: (B, H, W, C) -> (B, H/s, W/s, features).

    Params `kernel` (k, k, C, features), as nn.Conv.  For the stem (C = 3) XLA:CPU's convolution
    is ~2x slower than concatenating the k*k strided slices into (B, H/s, W/s, k*k*C) patches and
    multiplying them by the reshaped kernel.  The image needs no gradient, so the slices' costly
    transpose never runs.
    """

    features: int
    kernel: int = 3
    strides: int = 2
    dtype: jnp.dtype = jnp.float32

    @nn.compact
    def __call__(self, x):
        k = self.kernel
        kernel = self.param("kernel", conv_init, (k, k, x.shape[-1], self.features))
        x, kernel = nn.dtypes.promote_dtype(x, kernel, dtype=self.dtype)
        xp, ho, wo = pad_same(x, k, k, self.strides)
        patches = jnp.concatenate([t for _, t in strided_taps(xp, k, k, self.strides, ho, wo)], axis=-1)
        return patches @ kernel.reshape(-1, self.features)  # taps row-major, channels inside: kernel's order


class ConvBN(nn.Module):
    """Conv (no bias) + BatchNorm [+ activation]: (B, H, W, C) -> (B, H/s, W/s, features)."""

    features: int
    kernel: int = 1
    strides: int = 1
    act: str | None = "swish"
    dtype: jnp.dtype = jnp.float32

    @nn.compact
    def __call__(self, x, train: bool):
        if self.kernel == 1 and self.strides == 1:
            # a 1x1 conv as a matmul over the channel axis: XLA:CPU runs the dot 10-30 % faster
            x = nn.Dense(self.features, use_bias=False, kernel_init=conv_init, dtype=self.dtype)(x)
        else:
            x = PatchConv(self.features, self.kernel, self.strides, self.dtype)(x)
        x = batch_norm(train, self.dtype)(x)
        return ACTIVATIONS[self.act](x) if self.act else x


def batch_norm(train: bool, dtype, name: str | None = None) -> nn.BatchNorm:
    return nn.BatchNorm(use_running_average=not train, momentum=0.99, epsilon=1e-3, dtype=dtype, name=name)


class SqueezeExcite(nn.Module):
    """Channel gates in (0, 1) from globally pooled features: (B, H, W, C) -> (B, C)."""

    squeeze: int
    act: str = "swish"
    dtype: jnp.dtype = jnp.float32

    @nn.compact
    def __call__(self, x):
        s = jnp.mean(x, axis=(1, 2))
        s = ACTIVATIONS[self.act](nn.Dense(self.squeeze, kernel_init=conv_init, dtype=self.dtype)(s))
        return nn.sigmoid(nn.Dense(x.shape[-1], kernel_init=conv_init, dtype=self.dtype)(s))


class Project(nn.Module):
    """1x1 conv without bias, optionally after per-sample channel gates: (B, H, W, C) -> (B, H, W, features).

    (x * gate) @ W is computed as x @ (gate * W): scaling the small (C, features) kernel per
    sample instead of the large expanded activation saves a full memory pass per block.
    """

    features: int
    dtype: jnp.dtype = jnp.float32

    @nn.compact
    def __call__(self, x, gate=None):
        kernel = self.param("kernel", conv_init, (x.shape[-1], self.features))
        x, kernel, gate = nn.dtypes.promote_dtype(x, kernel, gate, dtype=self.dtype)
        if gate is None:
            return x @ kernel
        return jnp.einsum("bhwc,bcd->bhwd", x, gate[:, :, None] * kernel)


class MBConv(nn.Module):
    """Inverted residual: 1x1 expand, depthwise kxk, squeeze-excite, 1x1 project [+ residual].

    (B, H, W, C) -> (B, H/s, W/s, features).  The residual (with stochastic depth at rate
    `drop_rate` when training) is used when stride is 1 and C == features.
    """

    features: int
    expand: int = 6
    kernel: int = 3
    strides: int = 1
    se_ratio: float = 0.25
    drop_rate: float = 0.0
    act: str = "swish"
    dtype: jnp.dtype = jnp.float32

    @nn.compact
    def __call__(self, x, train: bool):
        c = x.shape[-1]
        y = ConvBN(c * self.expand, act=self.act, dtype=self.dtype)(x, train) if self.expand != 1 else x
        y = DepthwiseConv((self.kernel, self.kernel), self.strides, dtype=self.dtype)(y)
        y = ACTIVATIONS[self.act](batch_norm(train, self.dtype)(y))
        gate = SqueezeExcite(max(1, int(c * self.se_ratio)), self.act, self.dtype)(y) if self.se_ratio > 0 else None
        y = batch_norm(train, self.dtype)(Project(self.features, self.dtype)(y, gate))
        if self.strides == 1 and c == self.features:
            if self.drop_rate > 0:
                # one keep/drop decision per sample: broadcast over H, W, C
                y = nn.Dropout(self.drop_rate, broadcast_dims=(1, 2, 3), deterministic=not train)(y)
            y = y + x
        return y


class EfficientNet(nn.Module):
    """(B, H, W, C_in) normalised image -> feature maps at `strides` (default 8, 16, 32: c8, c16, c32).

    Each map is the output of the last stage at that stride, e.g. for B0 (B, H/8, W/8, 40),
    (B, H/16, W/16, 112), (B, H/32, W/32, 320); stride 4 gives (B, H/4, W/4, 24).
    `drop_path_rate` is the stochastic-depth rate of the last block (linearly less for earlier
    ones); 0 turns it off.
    """

    spec: BackboneSpec
    drop_path_rate: float = 0.0
    dtype: jnp.dtype = jnp.float32
    strides: tuple[int, ...] = (8, 16, 32)

    @nn.compact
    def __call__(self, x, train: bool) -> Sequence:
        spec = self.spec
        x = ConvBN(spec.filters(spec.stem), 3, 2, act=spec.act, dtype=self.dtype)(x, train)
        stride, taps = 2, {2: x}  # the stem's map, unless a stage runs at 1/2
        n_blocks = sum(spec.repeats(st.repeats) for st in spec.stages)
        b = 0
        for st in spec.stages:
            for r in range(spec.repeats(st.repeats)):
                s = st.stride if r == 0 else 1
                x = MBConv(
                    spec.filters(st.features),
                    st.expand,
                    st.kernel,
                    s,
                    spec.se_ratio,
                    self.drop_path_rate * b / n_blocks,
                    spec.act,
                    dtype=self.dtype,
                )(x, train)
                stride *= s
                b += 1
            taps[stride] = x  # a later stage at the same stride overwrites: keep the last
        return tuple(taps[s] for s in self.strides)
