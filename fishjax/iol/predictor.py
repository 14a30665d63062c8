"""Next-frame keypoint predictors behind one interface: IOL (streaming or windowed) and the Kalman filter.

The interface the tracker uses (all pure, jittable; R robots, pixels, frames at 25 fps)::

    state = predictor.init(n_robots)                    # nothing seen yet
    state = predictor.update(state, obs_px, visible)    # take frame t: obs_px (R, 3, 2), visible (R, 3) bool
    mean_px, cov_px2 = predictor.predict(state)         # frame t + 1: (R, 3, 2), (R, 3, 2, 2)
    state = predictor.reset(state, robots)              # forget robots (R,) bool: lost or new tracks
    ok = predictor.ready(state)                         # (R,) bool: predict() means something for the robot

A robot whose keypoints are hidden is updated with visible = False: IOL then feeds its own
prediction back as the observation and the Kalman filter only advances time, so calling `update`
with nothing visible k - 1 times and then `predict` is the k-step-ahead prediction that bridges
hidden frames (`predict_ahead` does it in one scan).  Rows that are not `ready` (IOL: no frame with
all three keypoints seen yet; Kalman: some keypoint never seen) get a huge covariance (1e8 px^2), and
IOL predicts each keypoint's last seen position for them.

Predictors are pytrees (flax.struct dataclasses; params are leaves, settings static), so they can
be passed to jitted functions; `Jitted(predictor)` calls module-level jitted functions, so all
predictors of one kind and shape share one compilation.  States are pytrees too (carry them in a
tracker state, `jax.tree.map` over them, stack them).

    IOLPredictor(model, params, mode="stream")  one LSTM step per frame, the carry kept in the state
    IOLPredictor(model, params, mode="window", window=T)  the paper's form: a fresh scan over the
        last T frames for every prediction (T model steps per frame)
    KalmanPredictor()                           fishjax.iol.kalman
"""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from fishjax.iol.kalman import KalmanPredictor  # noqa: F401  (re-exported: the same interface)

BIG_PX2 = 1e8  # covariance of a prediction that means nothing
WEIGHTS_DIR = Path(__file__).resolve().parents[1] / "weights"


def _rows(mask, a):
    return mask.reshape(mask.shape + (1,) * (a.ndim - mask.ndim))


@struct.dataclass
class IOLState:
    carry: dict  # model carry, batch R (stream mode; empty in window mode)
    out: dict  # last model output, batch R: the prediction for the next frame (stream mode)
    xy: jax.Array  # (R, T, 3, 2) normalised, the last T frames (window mode; T = 0 in stream mode)
    visible: jax.Array  # (R, T, 3) bool
    last_px: jax.Array  # (R, 3, 2) last seen position of every keypoint, px
    seen: jax.Array  # (R, 3) bool


@struct.dataclass
class IOLPredictor:
    model: object = struct.field(pytree_node=False)  # fishjax.models.iol.IOL
    params: dict = None
    mode: str = struct.field(pytree_node=False, default="stream")  # "stream" | "window"
    window: int = struct.field(pytree_node=False, default=30)
    name: str = struct.field(pytree_node=False, default="iol")

    def init(self, n_robots: int) -> IOLState:
        carry = self.model.initial_carry(n_robots)
        t = self.window if self.mode == "window" else 0
        obs = {"xy": jnp.zeros((n_robots, 3, 2)), "visible": jnp.zeros((n_robots, 3), bool)}
        out = jax.eval_shape(self.model.step, self.params, carry, obs)[1]
        out = jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), out)
        return IOLState(
            carry=carry if self.mode == "stream" else {},
            out=out if self.mode == "stream" else {},
            xy=jnp.zeros((n_robots, t, 3, 2)),
            visible=jnp.zeros((n_robots, t, 3), bool),
            last_px=jnp.zeros((n_robots, 3, 2)),
            seen=jnp.zeros((n_robots, 3), bool),
        )

    def _norm(self, obs_px):
        return jnp.asarray(obs_px, jnp.float32) / jnp.asarray(self.model.image_wh, jnp.float32)

    def update(self, state: IOLState, obs_px, visible) -> IOLState:
        visible = jnp.asarray(visible, bool)
        obs_px = jnp.asarray(obs_px, jnp.float32)
        xy = jnp.where(visible[..., None], self._norm(obs_px), 0.0)
        last_px = jnp.where(visible[..., None], obs_px, state.last_px)
        state = state.replace(last_px=last_px, seen=state.seen | visible)
        if self.mode == "stream":
            carry, out = self.model.step(self.params, state.carry, {"xy": xy, "visible": visible})
            return state.replace(carry=carry, out=out)
        return state.replace(
            xy=jnp.concatenate([state.xy[:, 1:], xy[:, None]], 1),
            visible=jnp.concatenate([state.visible[:, 1:], visible[:, None]], 1),
        )

    def _output(self, state: IOLState) -> dict:
        if self.mode == "stream":
            return state.out
        out = self.model.apply(self.params, {"xy": state.xy, "visible": state.visible})
        return jax.tree.map(lambda a: a[:, -1], out)

    def ready(self, state: IOLState):
        if self.mode == "stream":
            return state.carry["started"]
        return state.visible.all(-1).any(-1)

    def predict(self, state: IOLState):
        from fishjax.models.iol import gaussian_px

        mean, cov = gaussian_px(self._output(state), self.model)
        ok = self.ready(state)
        mean = jnp.where(_rows(ok, mean), mean, state.last_px)
        cov = jnp.where(_rows(ok, cov), cov, BIG_PX2 * jnp.eye(2))
        return mean, cov

    def reset(self, state: IOLState, robots) -> IOLState:
        fresh = self.init(state.last_px.shape[0])
        m = jnp.asarray(robots, bool)
        return jax.tree.map(lambda a, b: jnp.where(_rows(m, a), b, a), state, fresh)


def predict_ahead(predictor, state, k: int):
    """k-step-ahead prediction with nothing observed: means fed back as observations.

    Returns (mean (k, R, 3, 2) px, cov (k, R, 3, 2, 2) px^2) for frames t+1 .. t+k after `state`
    (which has taken frame t).  k is static.
    """

    def body(s, _):
        mean, cov = predictor.predict(s)
        hidden = jnp.zeros(mean.shape[:-1], bool)  # (R, 3): nothing observed
        return predictor.update(s, mean, hidden), (mean, cov)

    _, (means, covs) = jax.lax.scan(body, state, None, length=k)
    return means, covs


def _step(p, s, o, v):
    s = p.update(s, o, v)
    return s, p.predict(s)


# Module-level jits: every Jitted predictor with the same settings and shapes shares one compilation
# (the predictor is an argument; its static fields are part of the cache key).
_jit_update = jax.jit(lambda p, s, o, v: p.update(s, o, v))
_jit_predict = jax.jit(lambda p, s: p.predict(s))
_jit_reset = jax.jit(lambda p, s, r: p.reset(s, r))
_jit_ready = jax.jit(lambda p, s: p.ready(s))
_jit_step = jax.jit(_step)
_jit_ahead = jax.jit(predict_ahead, static_argnums=(2,))


class Jitted:
    """A predictor with jitted methods (same interface) plus `step` = update then predict, one call."""

    def __init__(self, predictor):
        self.predictor = predictor
        self.name = getattr(predictor, "name", type(predictor).__name__)

    def init(self, n_robots: int):
        return self.predictor.init(n_robots)

    def update(self, state, obs_px, visible):
        return _jit_update(self.predictor, state, obs_px, visible)

    def predict(self, state):
        return _jit_predict(self.predictor, state)

    def reset(self, state, robots):
        return _jit_reset(self.predictor, state, robots)

    def ready(self, state):
        return _jit_ready(self.predictor, state)

    def step(self, state, obs_px, visible):
        """(state, (mean_px, cov_px2)) after taking frame t: the prediction for t + 1."""
        return _jit_step(self.predictor, state, obs_px, visible)

    def predict_ahead(self, state, k: int):
        return _jit_ahead(self.predictor, state, k)


# ---------------------------------------------------------------------------------------------
# Weights
# ---------------------------------------------------------------------------------------------
def save_weights(path, params, meta: dict, dtype=np.float16) -> Path:
    """Model variables (cast to `dtype`; float16 halves the file at ~1e-3 relative error) + meta, msgpack."""
    from flax import serialization

    tree = {
        "meta": {k: str(v) for k, v in meta.items()},
        "params": jax.tree.map(lambda a: np.asarray(a, dtype), jax.device_get(params)),
    }
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(serialization.msgpack_serialize(tree))
    return path


def load_weights(path) -> tuple[dict, dict]:
    """(params as float32 arrays, meta) from `save_weights`; also reads bare params msgpack files, and
    files written before the LSTM weights were stored fused (`fuse_lstm_params`)."""
    from flax import serialization

    from fishjax.models.iol import fuse_lstm_params

    try:
        tree = serialization.msgpack_restore(Path(path).read_bytes())
        if not isinstance(tree, dict):
            raise TypeError(f"its content is a {type(tree).__name__}, not a tree of arrays")
        if "config" in tree and "batch_stats" in tree:
            raise TypeError("it holds TAB weights (those go to --checkpoint)")
        meta, params = (tree["meta"], tree["params"]) if "meta" in tree else ({}, tree)
        params = fuse_lstm_params(jax.tree.map(lambda a: np.asarray(a, np.float32), params))
    except Exception as e:  # msgpack's, numpy's and flax's errors alike: the file is not one of ours
        detail = str(e) if len(str(e)) <= 120 else str(e)[:117] + "..."
        raise ValueError(f"{path}: not a fishjax IOL weights file ({type(e).__name__}: {detail})") from None
    return jax.tree.map(jnp.asarray, params), dict(meta)


def check_iol_params(model, params, path) -> None:
    """Raise ValueError, naming `path`, when `params` do not fit `model` (a `fishjax.models.iol.IOL`):
    a TAB or formation weights file, or an IOL file of another size."""
    from fishjax.tab.weights import first_shape_mismatch

    x = {"xy": jnp.zeros((1, 1, 3, 2)), "visible": jnp.zeros((1, 1, 3), bool)}
    problem = first_shape_mismatch(jax.eval_shape(model.init, jax.random.key(0), x), params)
    if problem:
        raise ValueError(f"{path}: not a fishjax IOL weights file for model {model.variant!r} ({problem})")


def load_predictor(path_or_name="iol_t30", mode: str = "stream", window: int | None = None) -> IOLPredictor:
    """An IOLPredictor from a weights file or a bundled name ("iol_t30", "iol_t10": fishjax/weights/).

    The file's meta gives the model ("iol" / "il" / "ol") and its training window T (the default
    window in mode "window").
    """
    from fishjax.models.iol import make_model

    path = Path(path_or_name)
    if not path.suffix:
        path = WEIGHTS_DIR / f"{path_or_name}.msgpack"
    if not path.is_file():
        raise FileNotFoundError(f"no IOL weights at {path}")
    params, meta = load_weights(path)
    model = make_model(meta.get("model", "iol"))
    check_iol_params(model, params, path)
    window = window or int(meta.get("window", 30))
    return IOLPredictor(model=model, params=params, mode=mode, window=window, name=meta.get("name", path.stem))
