"""IOL: next-frame keypoint prediction with LSTMs (DESIGN.md pipeline item 2), and its ablations IL and OL.

One robot per batch row.  Per frame the cell takes the robot's three keypoints (normalised by the
image size) with a visibility flag each, and outputs, for every keypoint, a bivariate Gaussian over
its position in the next frame.

    variant "iol": per keypoint FC(128) -> LSTM(256); the three concatenated -> LSTM(512) -> FC
    variant "il":  per keypoint FC(128) -> LSTM(256); the three concatenated -> FC   (no common LSTM)
    variant "ol":  per keypoint FC(128); the three concatenated -> LSTM(512) -> FC   (no per-keypoint LSTMs)

What the cell sees per keypoint (6 numbers): the position ``2 * xy / (W, H) - 1``, its change since
the previous frame in units of `motion_px` pixels (the same coordinates, differenced: an LSTM finds
sub-pixel motion hard to read off absolute coordinates), the visibility flag, and whether the change
is defined (false on a robot's first frame).

What it predicts: for each keypoint the mean displacement from the *reference* position (the
keypoint's position in the current frame if visible, else the cell's own prediction for it, fed back:
that is how hidden frames are bridged and how k-step-ahead rollouts work), in units of `motion_px`
pixels, isotropic in pixels; a standard deviation per axis (softplus) and a correlation (tanh).
`gaussian_px` turns an output into a mean and a covariance in native pixels.

A robot row is inert (its carry passes through unchanged, its outputs are meaningless and flagged
by out["active"] = False) until a frame shows all three of its keypoints, so windows may be
left-padded with all-invisible frames and a new track starts from a complete observation.

Functional interface (flax.linen inside; the rest of fishjax sees only these):

    model = make_model("iol")                       # or "il", "ol", "tiny", "tiny_il", "tiny_ol"
    variables = model.init(key, x)                   # x = {"xy": (B, T, 3, 2), "visible": (B, T, 3)}
    out = model.apply(variables, x)                  # windowed: a fresh scan from the zero carry
    carry, out = model.scan(variables, carry, x)     # continue a scan from a carry
    carry, out_t = model.step(variables, carry, obs) # one frame: obs = {"xy": (B, 3, 2), "visible": (B, 3)}

`out` holds (B, T, ...) arrays: "delta", "std" (B, T, 3, 2) motion units, "rho" (B, T, 3), "ref",
"mean" (B, T, 3, 2) normalised image coordinates (mean = ref + delta), "active" (B, T).  Entry t is
the prediction for frame t + 1.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

IMAGE_WH = (752.0, 480.0)
MOTION_PX = 4.0  # unit of displacement features and predicted displacements (~ one frame of swimming)
VARIANTS = ("iol", "il", "ol")
N_KP = 3
_MIN_STD = 1e-3  # motion units: 0.004 px

KEYPOINTS = ("head", "body", "tail")
_GATES = ("i", "f", "g", "o")


def _stacked_orthogonal(key, shape, dtype=jnp.float32):
    """(4F, F): one orthogonal (F, F) block per gate, as flax's LSTM cells initialise the recurrent kernel."""
    f = shape[1]
    keys = jax.random.split(key, shape[0] // f)
    return jnp.concatenate([nn.initializers.orthogonal()(k, (f, f), dtype).T for k in keys], 0)


def _lecun_normal_out_major(key, shape, dtype=jnp.float32):
    """(N, D) kernel with lecun-normal statistics for fan-in D (flax's default, transposed)."""
    return nn.initializers.lecun_normal()(key, shape[::-1], dtype).T


class FusedLSTMCell(nn.Module):
    """LSTM cell with its four gates' weights stored fused: (c, h), x (B, D) -> (c', h'), h' (B, F).

    The same function as flax's `OptimizedLSTMCell` (gates i, f, g, o; c' = f c + i g, h' = o tanh c'),
    but the parameters are stored already concatenated and output-major, "wi" (4F, D), "wh" (4F, F),
    "b" (4F,).  Both for speed on XLA:CPU, where one tracking step (5 robots) is a matrix-vector product
    bound by reading the weights: `OptimizedLSTMCell` keeps eight per-gate kernels and concatenates them
    on every call, copying the cell's weights each step (the 512-wide common LSTM took 3.1 ms, against
    0.85 ms for one matmul over as many bytes), and a (4F, D) kernel contracted on its last axis ran
    1.6x faster than the (D, 4F) one (0.87 against 1.42 ms, 10 MB, interleaved medians).
    `fuse_lstm_params` converts the old layout.
    """

    features: int

    @nn.compact
    def __call__(self, carry, x):
        c, h = carry
        f = self.features
        wi = self.param("wi", _lecun_normal_out_major, (4 * f, x.shape[-1]))
        wh = self.param("wh", _stacked_orthogonal, (4 * f, f))
        b = self.param("b", nn.initializers.zeros_init(), (4 * f,))
        z = jnp.einsum("bd,nd->bn", x, wi) + jnp.einsum("bf,nf->bn", h, wh) + b  # (B, 4F)
        i, g_f, g, o = jnp.split(z, 4, -1)
        c = nn.sigmoid(g_f) * c + nn.sigmoid(i) * jnp.tanh(g)
        h = nn.sigmoid(o) * jnp.tanh(c)
        return (c, h), h


def fuse_lstm_params(params):
    """Params with flax (Optimized)LSTMCell sub-trees ("ii".."io" kernels, "hi".."ho" kernel + bias)
    rewritten in `FusedLSTMCell`'s layout; any other tree is returned unchanged (the same function)."""
    if not isinstance(params, dict):
        return params
    if all(f"i{g}" in params and f"h{g}" in params for g in _GATES):
        cat = lambda parts: jnp.concatenate([jnp.asarray(p) for p in parts], -1).T  # noqa: E731
        return {
            "wi": cat(params[f"i{g}"]["kernel"] for g in _GATES),
            "wh": cat(params[f"h{g}"]["kernel"] for g in _GATES),
            "b": jnp.concatenate([jnp.asarray(params[f"h{g}"]["bias"]) for g in _GATES]),
        }
    return {k: fuse_lstm_params(v) for k, v in params.items()}


class IOLCell(nn.Module):
    """One frame of IOL / IL / OL: (carry, obs) -> (carry, out).  See the module docstring."""

    variant: str = "iol"
    fc_features: int = 128
    kp_features: int = 256
    common_features: int = 512
    image_wh: tuple = IMAGE_WH
    motion_px: float = MOTION_PX

    @nn.compact
    def __call__(self, carry: dict, obs: dict):
        if self.variant not in VARIANTS:
            raise ValueError(f"variant must be one of {VARIANTS}, got {self.variant!r}")
        wh = jnp.asarray(self.image_wh, jnp.float32)
        xy = obs["xy"].astype(jnp.float32)  # (B, 3, 2) normalised
        vis = obs["visible"].astype(bool)  # (B, 3)
        started = carry["started"]  # (B,)
        # A row starts on its first frame with all three keypoints visible; until then it is inert.
        active = started | vis.all(-1)
        # Reference positions: observed, else fed back from the last prediction.
        ref = jnp.where(vis[..., None], xy, carry["pred"])  # (B, 3, 2)
        motion = jnp.where(started[:, None, None], (ref - carry["ref"]) * wh / self.motion_px, 0.0)
        feats = jnp.concatenate(
            [
                2.0 * ref - 1.0,
                motion,
                vis[..., None].astype(jnp.float32),
                jnp.broadcast_to(started[:, None, None], vis.shape + (1,)).astype(jnp.float32),
            ],
            -1,
        )  # (B, 3, 6)

        # Separate layers per keypoint type, called one by one: on XLA:CPU three plain matmuls run
        # about twice as fast as one batched matmul over a keypoint axis (nn.vmap).
        new = dict(carry)
        hs, kp_carry = [], []
        for k, name in enumerate(KEYPOINTS):
            h = nn.gelu(nn.Dense(self.fc_features, name=f"fc_{name}")(feats[:, k]))  # (B, 128)
            if self.variant in ("iol", "il"):
                c, h = FusedLSTMCell(self.kp_features, name=f"lstm_{name}")(carry["kp"][k], h)  # (B, 256)
                kp_carry.append(c)
            hs.append(h)
        if kp_carry:
            new["kp"] = tuple(kp_carry)
        h = jnp.concatenate(hs, -1)  # (B, 3 * 128) or (B, 3 * 256)
        if self.variant in ("iol", "ol"):
            common_carry, h = FusedLSTMCell(self.common_features, name="common_lstm")(carry["common"], h)
            new["common"] = common_carry
        raw = nn.Dense(N_KP * 5, name="head", kernel_init=nn.initializers.variance_scaling(0.1, "fan_in", "normal"))(h)
        raw = raw.reshape(-1, N_KP, 5)
        delta = raw[..., 0:2]
        std = nn.softplus(raw[..., 2:4] + 0.5) + _MIN_STD
        rho = jnp.tanh(raw[..., 4])
        mean = ref + delta * self.motion_px / wh

        new.update(ref=ref, pred=jax.lax.stop_gradient(mean), started=active)
        # An inert row (nothing seen yet) keeps its carry exactly.
        new = jax.tree.map(lambda n, o: jnp.where(active.reshape((-1,) + (1,) * (n.ndim - 1)), n, o), new, carry)
        out = dict(delta=delta, std=std, rho=rho, ref=ref, mean=mean, active=active)
        return new, out


@dataclasses.dataclass(frozen=True)
class IOL:
    """Functional wrapper: init / apply / scan / step over an `IOLCell` (time scanned with lax.scan)."""

    variant: str = "iol"
    fc_features: int = 128
    kp_features: int = 256
    common_features: int = 512
    image_wh: tuple = IMAGE_WH
    motion_px: float = MOTION_PX

    @property
    def cell(self) -> IOLCell:
        return IOLCell(**dataclasses.asdict(self))

    def initial_carry(self, batch: int) -> dict:
        """The zero carry of `batch` robots (nothing seen yet)."""
        z = lambda *s: jnp.zeros((batch, *s), jnp.float32)  # noqa: E731
        carry: dict[str, Any] = dict(ref=z(N_KP, 2), pred=z(N_KP, 2), started=jnp.zeros((batch,), bool))
        if self.variant in ("iol", "il"):
            carry["kp"] = tuple((z(self.kp_features), z(self.kp_features)) for _ in range(N_KP))
        if self.variant in ("iol", "ol"):
            carry["common"] = (z(self.common_features), z(self.common_features))
        return carry

    def init(self, key, x: dict) -> dict:
        """Variables for inputs shaped like x (only shapes matter; any (B, T) works afterwards)."""
        obs = {k: v[:, 0] for k, v in _window_inputs(x).items()}
        return self.cell.init(key, self.initial_carry(obs["xy"].shape[0]), obs)

    def step(self, variables, carry: dict, obs: dict):
        """One frame: obs {"xy": (B, 3, 2), "visible": (B, 3)} -> (carry, out with (B, ...) arrays)."""
        return self.cell.apply(variables, carry, obs)

    def scan(self, variables, carry: dict, x: dict):
        """Scan `step` over x's time axis 1: -> (carry, out with (B, T, ...) arrays)."""
        x = _window_inputs(x)
        xs = jax.tree.map(lambda a: jnp.swapaxes(a, 0, 1), x)
        carry, out = jax.lax.scan(lambda c, o: self.step(variables, c, o), carry, xs)
        return carry, jax.tree.map(lambda a: jnp.swapaxes(a, 0, 1), out)

    def apply(self, variables, x: dict) -> dict:
        """Windowed form: a fresh scan over the window x from the zero carry; out (B, T, ...)."""
        return self.scan(variables, self.initial_carry(x["xy"].shape[0]), x)[1]


def _window_inputs(x: dict) -> dict:
    return {"xy": jnp.asarray(x["xy"], jnp.float32), "visible": jnp.asarray(x["visible"], bool)}


SIZES = {
    "iol": dict(variant="iol"),
    "il": dict(variant="il"),
    "ol": dict(variant="ol"),
    # Tiny models for tests: the same code, small layers.
    "tiny": dict(variant="iol", fc_features=8, kp_features=8, common_features=16),
    "tiny_il": dict(variant="il", fc_features=8, kp_features=8, common_features=16),
    "tiny_ol": dict(variant="ol", fc_features=8, kp_features=8, common_features=16),
}


def make_model(name: str = "iol", **overrides) -> IOL:
    """An IOL by name (see SIZES); keyword overrides change single fields."""
    if name not in SIZES:
        raise ValueError(f"unknown IOL model {name!r}; expected one of {sorted(SIZES)}")
    return IOL(**{**SIZES[name], **overrides})


def normalise(xy_px, image_wh=IMAGE_WH):
    """Native pixels (..., 2) -> normalised image coordinates (..., 2)."""
    return jnp.asarray(xy_px, jnp.float32) / jnp.asarray(image_wh, jnp.float32)


def gaussian_px(out: dict, model: IOL):
    """Mean (..., 3, 2) and covariance (..., 3, 2, 2) in native pixels from a model output."""
    wh = jnp.asarray(model.image_wh, jnp.float32)
    mean = out["mean"] * wh
    s = out["std"] * model.motion_px
    sx, sy, r = s[..., 0], s[..., 1], out["rho"]
    cov = jnp.stack([jnp.stack([sx * sx, r * sx * sy], -1), jnp.stack([r * sx * sy, sy * sy], -1)], -2)
    return mean, cov


def param_count(variables) -> int:
    return int(sum(np.prod(a.shape) for a in jax.tree.leaves(variables)))
