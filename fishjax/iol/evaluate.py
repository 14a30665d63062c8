"""`evaluate_iol`: next-frame prediction error on a labelled video, the paper's Tables II and IV.

Protocol (DESIGN.md, "Prediction"): every predictor takes the video's ground-truth keypoints frame by
frame, visible points only (a hidden keypoint, v = 0, is passed as not visible: its coordinates are
never shown), and predicts the next frame.  The error is the Euclidean distance in native pixels
between the predicted mean and the label, averaged per keypoint over the targets that are visible,
from frame `start_frame` on (default 30, so that every model has a full window of history and all
predictors are scored on the same targets), for robots the predictor is `ready` for.  Speed is
predictions per second of the per-frame call the tracker makes (update + predict of all R robots of
a frame, jitted, median after warm-up; compile time reported apart).
"""

from __future__ import annotations

import time
import warnings
from pathlib import Path

import numpy as np

KEYPOINTS = ("head", "body", "tail")
DEFAULT_MODELS = ("iol_t30", "iol_t10", "il", "ol", "kalman")


def default_weights() -> dict:
    """The bundled weights of each model (fishjax/weights; rebuilt by experiments/iol/bundled.py)."""
    from fishjax.iol.predictor import WEIGHTS_DIR

    return {
        name: WEIGHTS_DIR / f"{file}.msgpack"
        for name, file in (("iol_t30", "iol_t30"), ("iol_t10", "iol_t10"), ("il", "il_t30"), ("ol", "ol_t30"))
    }


def run_predictor(predictor, xy_px, visible):
    """Feed a whole video through a predictor in one jitted scan over frames.

    xy_px (R, F, 3, 2), visible (R, F, 3) -> (mean_px (R, F, 3, 2), ready (R, F)): entry f is the
    prediction for frame f made after frame f - 1 (entry 0: before any frame).
    """
    import jax
    import jax.numpy as jnp

    n_r = xy_px.shape[0]

    def run(p, xy, vis):
        def body(s, frame):
            mean, _ = p.predict(s)
            ok = p.ready(s)
            return p.update(s, *frame), (mean, ok)

        xy = jnp.where(vis[..., None], xy, 0.0)
        _, (mean, ok) = jax.lax.scan(body, p.init(n_r), (jnp.swapaxes(xy, 0, 1), jnp.swapaxes(vis, 0, 1)))
        return jnp.swapaxes(mean, 0, 1), jnp.swapaxes(ok, 0, 1)

    mean, ok = jax.jit(run)(predictor, jnp.asarray(xy_px, jnp.float32), jnp.asarray(visible, bool))
    return np.asarray(mean), np.asarray(ok)


def states_over_video(predictor, xy_px, visible):
    """The predictor's state after each frame: a pytree with a leading frame axis F (jitted scan)."""
    import jax
    import jax.numpy as jnp

    def run(p, xy, vis):
        def body(s, frame):
            s = p.update(s, *frame)
            return s, s

        xy = jnp.where(vis[..., None], xy, 0.0)
        return jax.lax.scan(body, p.init(xy.shape[0]), (jnp.swapaxes(xy, 0, 1), jnp.swapaxes(vis, 0, 1)))[1]

    return jax.jit(run)(predictor, jnp.asarray(xy_px, jnp.float32), jnp.asarray(visible, bool))


def kstep_errors(predictor, xy_px, visible, ks=(1, 2, 5, 10), start_frame: int = 30, every: int = 2) -> dict:
    """Error of k-step-ahead predictions (nothing observed after frame t, means fed back).

    For t = start_frame - 1, start_frame - 1 + every, ...: the predictor takes frames <= t, then
    `predict_ahead` gives frames t + 1 .. t + max(ks).  Returns {k: {"head", "body", "tail": px,
    "n": targets}} over targets that are visible, for robots ready at t.
    """
    import jax

    from fishjax.iol.predictor import predict_ahead

    k_max = max(ks)
    n_f = xy_px.shape[1]
    ts = np.arange(start_frame - 1, n_f - k_max, every)
    states = states_over_video(predictor, xy_px, visible)
    states = jax.tree.map(lambda a: a[ts], states)

    @jax.jit
    def ahead(p, s):
        means, _ = jax.vmap(lambda st: predict_ahead(p, st, k_max))(s)  # (len(ts), k, R, 3, 2)
        return means, jax.vmap(p.ready)(s)

    means, ok = (np.asarray(a) for a in ahead(predictor, states))
    out = {}
    for k in ks:
        tgt = xy_px[:, ts + k]  # (R, len(ts), 3, 2)
        pred = np.moveaxis(means[:, k - 1], 0, 1)  # (R, len(ts), 3, 2)
        mask = visible[:, ts + k] & np.moveaxis(ok, 0, 1)[..., None]
        err = np.linalg.norm(pred - tgt, axis=-1)
        out[k] = {name: float(err[..., i][mask[..., i]].mean()) for i, name in enumerate(KEYPOINTS)}
        out[k]["n"] = int(mask.sum())
    return out


def prediction_errors(mean_px, ready, xy_px, visible, start_frame: int = 30) -> dict:
    """Mean Euclidean error per keypoint (px) over visible targets of frames >= start_frame."""
    err = np.linalg.norm(mean_px - xy_px, axis=-1)  # (R, F, 3)
    mask = visible.copy()
    mask[:, :start_frame] = False
    mask &= ready[..., None]
    res = {
        k: float(err[..., i][mask[..., i]].mean()) if mask[..., i].any() else float("nan")
        for i, k in enumerate(KEYPOINTS)
    }
    res["n"] = int(mask.sum())
    skipped = (visible[:, start_frame:] & ~ready[:, start_frame:, None]).sum()
    if skipped:
        res["not_ready"] = int(skipped)
    return res


def time_predictor(predictor, xy_px, visible, n_frames: int = 60, warmup: int = 5) -> dict:
    """Per-frame update+predict of all robots (the tracker's call): compile s and median fps."""
    import jax

    from fishjax.iol.predictor import Jitted

    p = Jitted(predictor)
    n_r, n_f = xy_px.shape[:2]
    state = p.init(n_r)
    frames = [
        (np.where(visible[:, f, :, None], xy_px[:, f], 0.0).astype(np.float32), visible[:, f]) for f in range(n_f)
    ]
    t0 = time.perf_counter()
    jax.block_until_ready(p.step(state, *frames[0]))
    compile_s = time.perf_counter() - t0
    times = []
    for i in range(warmup + n_frames):
        obs, vis = frames[i % n_f]
        t = time.perf_counter()
        state, (mean, cov) = p.step(state, obs, vis)
        jax.block_until_ready(mean)
        if i >= warmup:
            times.append(time.perf_counter() - t)
    ms = 1e3 * float(np.median(times))
    return {"fps": 1e3 / ms, "ms": ms, "compile_s": compile_s}


def make_predictors(weights: dict | None = None, models=DEFAULT_MODELS, mode: str = "window") -> dict:
    """name -> predictor for the models whose weights exist (a warning for the others)."""
    from fishjax.iol.predictor import KalmanPredictor, load_predictor

    paths = {**default_weights(), **(weights or {})}
    out = {}
    for name in models:
        if name == "kalman":
            out[name] = KalmanPredictor()
            continue
        path = Path(paths.get(name, ""))
        if not path.is_file():
            warnings.warn(f"eval iol: no weights for {name} at {path}; skipped", stacklevel=2)
            continue
        out[name] = load_predictor(path, mode=mode)
    return out


def evaluate_iol(
    gt_video_json,
    weights: dict | None = None,
    models=DEFAULT_MODELS,
    mode: str = "window",
    start_frame: int = 30,
    timing: bool = True,
    streaming: bool = False,
) -> dict:
    """Next-frame error (px per keypoint) and speed of each predictor on one labelled video.

    Args:
      gt_video_json: a COCO video file (fishjax synthetic testVideos.json, or the real one).
      weights: name -> weights file, overriding `default_weights()` (the bundled files).
      models: which of "iol_t30", "iol_t10", "il", "ol", "kalman".
      mode: "window" (the paper's: a fresh scan over the last T frames) or "stream" for the IOLs.
      start_frame: first scored target frame.
      streaming: also score every IOL in the other mode, as "<name>_stream" (or "_window").
    Returns:
      {name: {"head": px, "body": px, "tail": px, "mean": px, "fps": f, "ms": per-frame ms,
              "compile_s": s, "n": scored points}} for every model found.
    """
    from fishjax.iol.data import tracks_from_coco
    from fishjax.iol.predictor import IOLPredictor

    tracks = tracks_from_coco(gt_video_json)
    xy, vis = tracks["xy_px"], tracks["visible"] & tracks["present"][..., None]
    preds = make_predictors(weights, models, mode)
    if streaming:
        other = "stream" if mode == "window" else "window"
        for name, p in list(preds.items()):
            if isinstance(p, IOLPredictor):
                preds[f"{name}_{other}"] = p.replace(mode=other)
    result = {}
    for name, p in preds.items():
        mean, ok = run_predictor(p, xy, vis)
        r = prediction_errors(mean, ok, xy, vis, start_frame)
        r["mean"] = float(np.mean([r[k] for k in KEYPOINTS]))
        if timing:
            r.update(time_predictor(p, xy, vis))
        result[name] = r
    return result


def format_table(result: dict) -> str:
    """The result of evaluate_iol as a small text table (px, fps)."""
    lines = [f"{'model':16s} {'head':>7s} {'body':>7s} {'tail':>7s} {'mean':>7s} {'fps':>8s}"]
    for name, r in result.items():
        fps = f"{r['fps']:8.1f}" if "fps" in r else f"{'':8s}"
        lines.append(f"{name:16s} {r['head']:7.3f} {r['body']:7.3f} {r['tail']:7.3f} {r['mean']:7.3f} {fps}")
    return "\n".join(lines)
