"""TAB: EfficientNet backbone + YOLOv3 detector + OpenPose estimator, behind `init` / `apply`.

    tab = make_tab(TABConfig(backbone="b0"))
    variables = tab.init(key, x)                      # x (B, H, W, 3) float32 in [0, 1]
    outputs, aux = tab.apply(variables, x, train=False)

H and W must be multiples of 32.  `outputs` (all float32, raw: no sigmoid / exp / activation):

- "yolo": (p8, p16, p32), p_s (B, H/s, W/s, 3, 5): per anchor (tx, ty, tw, th, objectness logit),
  YOLOv3 convention: centre = (cell + sigmoid(t_xy)) * s, size = anchor_wh * exp(t_wh), anchors
  `config.anchors[3*i : 3*i+3]` for scale i (strides 8, 16, 32), in input pixels.
- "heatmaps": (B, H/hs, W/hs, 3) head, body, tail (hs = config.heatmap_stride), regressed to
  Gaussian peaks with squared error, so no activation.
- "pafs": (B, H/hs, W/hs, 4): limbs head->body, body->tail, each (dx, dy).

Ablations: `detector=False` (TAB-w/o-D) drops "yolo" and the detector params, `estimator=False`
(TAB-w/o-E) drops "heatmaps" / "pafs" and the estimator params.  Params (and batch stats) sit under
the top-level names "backbone", "detector", "estimator"; freezing a part (TAB-f-D, TAB-f-E) is
`optax.multi_transform({...}, param_groups(params))` with `optax.set_to_zero()` for it.

Speed on this 2-core XLA:CPU (jit, batch 1 after warm-up, float32; see the module end for how it
was measured):  TIMINGS
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from fishjax.models.anchors import DEFAULT_ANCHORS
from fishjax.models.efficientnet import ACTIVATIONS, VARIANTS, ConvBN, EfficientNet, MBConv, batch_norm, conv_init
from fishjax.models.initializers import shared_noise_init, truncated_normal, variance_scaling

lecun = variance_scaling(1.0, "fan_in")  # flax's default conv init, drawn flat (initializers.py)

STRIDES = (8, 16, 32)
ANCHORS_PER_SCALE = 3
BOX_CHANNELS = 5  # tx, ty, tw, th, objectness; one class, so no class channels
OBJECTNESS_PRIOR = 0.01  # initial objectness probability: few cells hold a robot


@dataclasses.dataclass(frozen=True)
class TABConfig:
    """What to build.  `backbone` is a key of efficientnet.VARIANTS ("b0".."b4", "b0_lite", "tiny").

    detector_features are the widths of the 1/32, 1/16, 1/8 paths; estimator_features the widths
    of the upsampling stages, log2(32 / heatmap_stride) of them (the last width repeats when
    heatmap_stride asks for more stages than listed).
    """

    backbone: str = "b0"
    input_hw: tuple[int, int] = (288, 416)
    anchors: tuple[tuple[float, float], ...] = DEFAULT_ANCHORS  # 9 x (w, h) input px, small to large
    # A typical robot's length in input px (parsing's limb and head-length gates scale with it);
    # training fits it to the labels with the anchors (`ops.grouping.fit_robot_length`).
    robot_length_px: float = 53.0
    num_keypoints: int = 3
    num_limbs: int = 2
    detector: bool = True
    estimator: bool = True
    heatmap_stride: int = 4
    dtype: jnp.dtype = jnp.float32
    detector_features: tuple[int, int, int] = (256, 128, 64)
    detector_blocks: int = 2  # MBConv blocks per detector path
    detector_expand: int = 2
    estimator_features: tuple[int, ...] = (256, 128, 64)
    # Beyond the paper: the strides (of 16, 8, 4) whose backbone map is added to the estimator's
    # stage at that stride (a 1x1 projection, zero at init), so heatmaps see more than the 1/32
    # map, whose cells are ~54 native px at 448x288 (two touching heads share one).  () is the
    # paper's head.
    estimator_skips: tuple[int, ...] = ()
    drop_path_rate: float = 0.0  # stochastic depth in the backbone; needs `key` in apply when > 0

    def __post_init__(self):
        if self.backbone not in VARIANTS:
            raise ValueError(f"unknown backbone {self.backbone!r}; choose from {sorted(VARIANTS)}")
        if len(self.anchors) != ANCHORS_PER_SCALE * len(STRIDES):
            raise ValueError(f"need {ANCHORS_PER_SCALE * len(STRIDES)} anchors, got {len(self.anchors)}")
        if not self.robot_length_px > 0:
            raise ValueError(f"robot_length_px must be > 0, got {self.robot_length_px}")
        if self.heatmap_stride not in (1, 2, 4, 8, 16):
            raise ValueError(f"heatmap_stride must be a power of 2 below 32, got {self.heatmap_stride}")
        skips = (self.estimator_skips,) if isinstance(self.estimator_skips, int) else self.estimator_skips
        if not all(isinstance(s, int) for s in skips):
            raise ValueError(f"estimator_skips must be strides (ints), got {self.estimator_skips!r}")
        object.__setattr__(self, "estimator_skips", tuple(sorted(set(skips), reverse=True)))  # one spelling
        if self.estimator_skips and not self.estimator:
            raise ValueError("estimator_skips need the estimator")
        if not set(self.estimator_skips) <= {s for s in (16, 8, 4, 2) if s >= self.heatmap_stride}:
            raise ValueError(
                f"estimator_skips must be strides of the estimator's stages (16, 8, 4, 2 down to "
                f"heatmap_stride {self.heatmap_stride}), got {self.estimator_skips}"
            )
        if not (self.detector or self.estimator):
            raise ValueError("TAB needs the detector, the estimator or both")

    @property
    def upsampling_stages(self) -> int:
        return int(math.log2(32 // self.heatmap_stride))

    @property
    def estimator_widths(self) -> tuple[int, ...]:
        """The width of each upsampling stage: estimator_features, its last repeated to fill them."""
        n = self.upsampling_stages
        return (tuple(self.estimator_features) + (self.estimator_features[-1],) * n)[:n]


PRESETS = {
    "paper": TABConfig(backbone="b4"),  # the paper's network (input, heads and widths as in DESIGN.md)
    "b0": TABConfig(),
    # for the CPU budget (module docstring): the half-width hard-swish backbone, half-width detector
    # paths of one MBConv block, quarter-width estimator stages (the paper's cost 4x the backbone's)
    "cpu": TABConfig(
        backbone="b0_lite", detector_features=(128, 64, 32), detector_blocks=1, estimator_features=(64, 32, 32)
    ),
}


class DetectorPath(nn.Module):
    """1x1 ConvBN to `features`, then `blocks` 3x3 MBConv blocks: (B, h, w, C) -> (B, h, w, features)."""

    features: int
    blocks: int
    expand: int
    act: str = "swish"
    dtype: jnp.dtype = jnp.float32

    @nn.compact
    def __call__(self, x, train: bool):
        x = ConvBN(self.features, act=self.act, dtype=self.dtype)(x, train)
        for _ in range(self.blocks):
            x = MBConv(self.features, self.expand, 3, act=self.act, dtype=self.dtype)(x, train)
        return x


def upsample2(x):
    """Nearest-neighbour 2x: (B, h, w, C) -> (B, 2h, 2w, C)."""
    b, h, w, c = x.shape
    return jnp.broadcast_to(x[:, :, None, :, None], (b, h, 2, w, 2, c)).reshape(b, 2 * h, 2 * w, c)


class BoxPredictor(nn.Module):
    """1x1 conv to anchors x (tx, ty, tw, th, obj): (B, h, w, C) -> (B, h, w, A, 5)."""

    anchors: int = ANCHORS_PER_SCALE
    dtype: jnp.dtype = jnp.float32

    @nn.compact
    def __call__(self, x):
        bias = np.zeros((self.anchors, BOX_CHANNELS), np.float32)
        # objectness starts at the prior, so the loss of the many empty cells does not dominate
        bias[:, 4] = math.log(OBJECTNESS_PRIOR / (1 - OBJECTNESS_PRIOR))
        y = nn.Conv(
            self.anchors * BOX_CHANNELS,
            (1, 1),
            kernel_init=truncated_normal(0.01),
            bias_init=lambda key, shape, dtype=jnp.float32: jnp.asarray(bias.reshape(shape), dtype),
            dtype=self.dtype,
        )(x)
        return y.reshape(*y.shape[:3], self.anchors, BOX_CHANNELS)


class Detector(nn.Module):
    """YOLOv3 head with its top-down path: (c8, c16, c32) -> (p8, p16, p32), p_s (B, H/s, W/s, 3, 5).

    The 1/32 path runs first; its output, reduced by a 1x1 conv to the next path's width and
    upsampled 2x, is concatenated with c16 for the 1/16 path, and likewise down to 1/8.
    """

    features: tuple[int, int, int] = (256, 128, 64)  # 1/32, 1/16, 1/8
    blocks: int = 2
    expand: int = 2
    act: str = "swish"
    dtype: jnp.dtype = jnp.float32

    @nn.compact
    def __call__(self, feats, train: bool):
        c8, c16, c32 = feats
        preds, x = [], None
        for i, (c, f) in enumerate(zip((c32, c16, c8), self.features)):
            if x is not None:
                lateral = ConvBN(f, act=self.act, dtype=self.dtype, name=f"lateral{i}")(x, train)
                c = jnp.concatenate([upsample2(lateral), c], -1)
            x = DetectorPath(f, self.blocks, self.expand, self.act, self.dtype, name=f"path{i}")(c, train)
            preds.append(BoxPredictor(dtype=self.dtype, name=f"pred{i}")(x))
        return tuple(preds[::-1])  # stride 8 first


class Estimator(nn.Module):
    """OpenPose-style head on the 1/32 map: (B, H/32, W/32, C) -> heatmaps, pafs at 1/heatmap_stride.

    Each stage is a 4x4 stride-2 transposed conv + BatchNorm + activation; then two 1x1 convs give
    (B, h, w, num_keypoints) heatmaps and (B, h, w, 2 * num_limbs) part affinity fields.
    `lateral` {stride: backbone map (B, H/stride, W/stride, C_s)}: the stage at that stride adds a
    1x1 projection of it before its BatchNorm.  The projection starts at zero, so weights trained
    without it load unchanged; it is an nn.Dense on the channels, since as a 1x1 nn.Conv the 1/16
    and 1/8 ones cost the 448x288 `cpu` network +15 % here (27.8 -> 31.9 ms), as a Dense +1 %.
    """

    features: tuple[int, ...]
    num_keypoints: int = 3
    num_limbs: int = 2
    act: str = "swish"
    dtype: jnp.dtype = jnp.float32

    def _stage(self, x, f, stride, lateral, train):
        """One 4x4 stride-2 transposed conv (+ the skip at the new stride) + BN + activation."""
        x = nn.ConvTranspose(
            f, (4, 4), (2, 2), padding="SAME", use_bias=False, kernel_init=conv_init, dtype=self.dtype
        )(x)
        if stride in lateral:
            x = x + nn.Dense(
                f, use_bias=False, kernel_init=nn.initializers.zeros, dtype=self.dtype, name=f"skip{stride}"
            )(lateral[stride])
        return ACTIVATIONS[self.act](batch_norm(train, self.dtype)(x))

    @nn.compact
    def __call__(self, x, lateral: dict, train: bool):
        stride = 32
        for f in self.features:
            stride //= 2
            x = self._stage(x, f, stride, lateral, train)
        heatmaps = nn.Conv(self.num_keypoints, (1, 1), kernel_init=lecun, dtype=self.dtype, name="heatmaps")(x)
        pafs = nn.Conv(2 * self.num_limbs, (1, 1), kernel_init=lecun, dtype=self.dtype, name="pafs")(x)
        return heatmaps, pafs


# Inputs in [0, 1] are centred and scaled to unit-ish range.  One constant for all channels: there
# are no pretrained weights to match, and it leaves the channel order (the pipeline's BGR) free.
INPUT_MEAN, INPUT_STD = 0.5, 0.25


class TAB(nn.Module):
    """(B, H, W, 3) in [0, 1] -> dict of raw outputs (module docstring)."""

    config: TABConfig

    @nn.compact
    def __call__(self, x, train: bool):
        cfg = self.config
        x = ((x - INPUT_MEAN) / INPUT_STD).astype(cfg.dtype)
        spec = VARIANTS[cfg.backbone]
        strides = tuple(sorted({*cfg.estimator_skips, *STRIDES}))
        feats = dict(
            zip(strides, EfficientNet(spec, cfg.drop_path_rate, cfg.dtype, strides, name="backbone")(x, train))
        )
        out = {}
        if cfg.detector:
            out["yolo"] = Detector(
                cfg.detector_features, cfg.detector_blocks, cfg.detector_expand, spec.act, cfg.dtype, name="detector"
            )(tuple(feats[s] for s in STRIDES), train)
        if cfg.estimator:
            out["heatmaps"], out["pafs"] = Estimator(
                cfg.estimator_widths, cfg.num_keypoints, cfg.num_limbs, spec.act, cfg.dtype, name="estimator"
            )(feats[32], {s: feats[s] for s in cfg.estimator_skips}, train)
        return jax.tree.map(lambda a: a.astype(jnp.float32), out)


class TABModel(NamedTuple):
    """The functional face of TAB: everything outside fishjax.models sees only this."""

    config: TABConfig
    module: TAB
    init: Callable  # (key, x) -> variables {"params", "batch_stats"}; x only gives shapes
    apply: Callable  # (variables, x, train=False, key=None) -> (outputs, aux)


def make_tab(config: TABConfig = TABConfig()) -> TABModel:
    """Build TAB for `config`; `init` and `apply` are pure and jit-able (nothing is compiled here).

    apply(variables, x, train, key): x (B, H, W, 3) float32 in [0, 1], H and W multiples of 32.
    With train=True BatchNorm uses batch statistics and aux = {"batch_stats": updated stats};
    otherwise it uses the running averages and aux = {}.  `key` feeds stochastic depth
    (config.drop_path_rate > 0, train=True) and is ignored otherwise.
    """
    module = TAB(config)

    def init(key, x):
        _check_input(x)
        # one noise draw for all kernels: a jitted init compiles in seconds (initializers.py)
        return shared_noise_init(module.init, key, x, train=False)

    def apply(variables, x, train: bool = False, key=None):
        _check_input(x)
        if not train:
            return module.apply(variables, x, train=False), {}
        rngs = {"dropout": key} if key is not None else {}
        out, updates = module.apply(variables, x, train=True, rngs=rngs, mutable=["batch_stats"])
        return out, {"batch_stats": updates["batch_stats"]}

    return TABModel(config, module, init, apply)


def _check_input(x):
    if x.ndim != 4 or x.shape[-1] != 3 or x.shape[1] % 32 or x.shape[2] % 32:
        raise ValueError(f"TAB takes (B, H, W, 3) with H, W multiples of 32, got {x.shape}")


def param_groups(params) -> dict:
    """Label every leaf of a params (or batch_stats) tree by its top-level part.

    {"backbone": {...}, "detector": {...}, "estimator": {...}} -> same structure with the leaves
    replaced by "backbone" / "detector" / "estimator": the `param_labels` of optax.multi_transform.
    """
    return {name: jax.tree.map(lambda _, n=name: n, sub) for name, sub in params.items()}
