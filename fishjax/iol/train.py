"""Training IOL / IL / OL on simulated keypoint tracks: `train_iol(config, workdir)`.

Data: `fishjax.iol.data.simulate_tracks` (the simulator that `fishjax synth` renders, seen through a
random camera per world), cached in the workdir.  Every step draws a batch of windows of T + 1
frames on the device (random track, random start), flips coordinates (x and/or y, each with
`flip_prob`), hides keypoints (each with `drop_prob`, plus with `occlusion_prob` a run of up to
`occlusion_max_frames` frames on some keypoints: the hidden ones are bridged by the model's fed-back
predictions), and scores the next-frame Gaussian of every step of the window (negative
log-likelihood against the true next position, which the simulator always knows).

The train state is a plain pytree {"step", "params", "opt_state"}; `train_step` is jitted with the
state donated; per-step keys are `fold_in(key, step)`, so a resumed run draws the same batches.
Adam (lr 4e-3), global-norm clipping, and the update halved whenever the training loss (averaged
over `plateau_accumulation` steps) has not improved for `plateau_patience` such averages
(optax.contrib.reduce_on_plateau).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import numpy as np

from fishjax.iol.data import IMAGE_WH


@dataclasses.dataclass(frozen=True)
class IOLConfig:
    """Everything a run depends on.  Experiment files under experiments/iol/ build one."""

    name: str = "iol_t30"
    model: str = "iol"  # fishjax.models.iol.SIZES: iol, il, ol, tiny, tiny_il, tiny_ol
    window: int = 30  # T: frames of history per prediction
    batch_size: int = 128
    steps: int = 3000
    lr: float = 4e-3
    clip_norm: float = 1.0
    plateau_factor: float = 0.5
    plateau_patience: int = 4  # in units of plateau_accumulation steps
    plateau_accumulation: int = 50
    plateau_atol: float = 1e-3  # nats: smaller changes of the averaged loss are no improvement
    plateau_min_scale: float = 1 / 64
    # Augmentation
    flip_prob: float = 0.5  # per axis
    drop_prob: float = 0.03  # each keypoint of each frame hidden independently
    occlusion_prob: float = 0.3  # a window gets one hidden run ...
    occlusion_max_frames: int = 10  # ... of 1..this many frames, on each keypoint with prob 0.6
    # Simulated data
    data_seed: int = 0
    data_worlds: int = 512
    data_frames: int = 1000
    val_seed: int = 10_000  # validation tracks: other worlds, other cameras
    val_worlds: int = 32
    val_windows: int = 2048
    # Start from these weights (a weights.msgpack or a run folder holding one) instead of random ones;
    # the optimiser starts fresh.  Used to train T = 30 on top of T = 10.
    init_from: str = ""
    # Bookkeeping
    seed: int = 0
    log_every: int = 25
    eval_every: int = 250
    checkpoint_every: int = 250


# ---------------------------------------------------------------------------------------------
# Batches and loss (pure, jittable)
# ---------------------------------------------------------------------------------------------
def sample_batch(key, tracks_px, cfg: IOLConfig, augment: bool = True) -> dict:
    """A training batch of windows from tracks_px (N, F, 3, 2) pixels.

    Returns {"x": {"xy": (B, T, 3, 2) normalised, "visible": (B, T, 3) bool},
             "target": (B, T, 3, 2) normalised next-frame positions}.
    """
    import jax
    import jax.numpy as jnp

    b, t = cfg.batch_size, cfg.window
    n, f = tracks_px.shape[:2]
    key_idx, key_t0, key_flip, key_drop, key_occ = jax.random.split(key, 5)
    idx = jax.random.randint(key_idx, (b,), 0, n)
    t0 = jax.random.randint(key_t0, (b,), 0, f - t)
    win = tracks_px[idx[:, None], t0[:, None] + jnp.arange(t + 1)]  # (B, T+1, 3, 2)
    win = win / jnp.asarray(IMAGE_WH, jnp.float32)
    visible = jnp.ones((b, t, 3), bool)
    if augment:
        flip = jax.random.bernoulli(key_flip, cfg.flip_prob, (b, 1, 1, 2))
        win = jnp.where(flip, 1.0 - win, win)
        drop = jax.random.bernoulli(key_drop, cfg.drop_prob, (b, t, 3))
        k_on, k_kp, k_len, k_start = jax.random.split(key_occ, 4)
        on = jax.random.bernoulli(k_on, cfg.occlusion_prob, (b, 1, 1))
        kp = jax.random.bernoulli(k_kp, 0.6, (b, 1, 3))
        length = jax.random.randint(k_len, (b, 1, 1), 1, cfg.occlusion_max_frames + 1)
        start = jax.random.randint(k_start, (b, 1, 1), 0, t)
        tt = jnp.arange(t)[None, :, None]
        run = on & kp & (tt >= start) & (tt < start + length)
        visible = ~(drop | run) | (tt == 0)  # the first frame is complete: rows start there
    xy = jnp.where(visible[..., None], win[:, :t], 0.0)  # the model must not see hidden points
    return {"x": {"xy": xy, "visible": visible}, "target": win[:, 1:]}


def loss_fn(params, model, batch: dict):
    """Mean next-frame NLL over every active step and keypoint, and metrics (last-step error in px)."""
    import jax.numpy as jnp

    from fishjax.iol.loss import bivariate_nll

    out = model.apply(params, batch["x"])
    wh = jnp.asarray(model.image_wh, jnp.float32)
    d = (batch["target"] - out["ref"]) * wh / model.motion_px - out["delta"]  # motion units
    nll = bivariate_nll(d, out["std"], out["rho"])  # (B, T, 3)
    mask = out["active"][..., None].astype(jnp.float32)
    loss = jnp.sum(nll * mask) / jnp.maximum(jnp.sum(mask) * 1.0, 1.0)
    err_px = jnp.linalg.norm((batch["target"][:, -1] - out["mean"][:, -1]) * wh, axis=-1)  # (B, 3)
    return loss, {"loss": loss, "err_px": err_px.mean(0)}


def make_optimizer(cfg: IOLConfig):
    import optax
    from optax import contrib

    return optax.chain(
        optax.clip_by_global_norm(cfg.clip_norm),
        optax.adam(cfg.lr),
        contrib.reduce_on_plateau(
            factor=cfg.plateau_factor,
            patience=cfg.plateau_patience,
            rtol=0.0,
            atol=cfg.plateau_atol,
            accumulation_size=cfg.plateau_accumulation,
            min_scale=cfg.plateau_min_scale,
        ),
    )


def lr_scale(opt_state) -> float:
    """Current reduce-on-plateau scale of the learning rate."""
    return float(opt_state[-1].scale)


class Trainer(NamedTuple):
    model: object  # fishjax.models.iol.IOL
    init_state: Callable  # key -> state
    train_step: Callable  # (state, tracks_px, key) -> (state, metrics): draws its batch, then `update`
    update: Callable  # (state, batch) -> (state, metrics): one step on a given batch
    sample: Callable  # (step, tracks_px, key) -> the batch of that step


def make_train(cfg: IOLConfig) -> Trainer:
    """The model and the pure, jitted (state donated) step functions of a run.

    tracks_px (N, F, 3, 2) pixels stays on the device; the batch of step s is drawn with
    fold_in(key, s), so a resumed run sees the batches it would have seen.  Runs that differ only
    in bookkeeping (steps, logging, name) share one Trainer, hence one compilation.
    """
    return _make_train(dataclasses.replace(cfg, name="", steps=0, log_every=0, eval_every=0, checkpoint_every=0))


@functools.lru_cache(maxsize=8)
def _make_train(cfg: IOLConfig) -> Trainer:
    import jax
    import jax.numpy as jnp
    import optax

    from fishjax.models.iol import make_model

    model = make_model(cfg.model)
    tx = make_optimizer(cfg)

    def init_state(key):
        x = {"xy": jnp.zeros((1, 2, 3, 2)), "visible": jnp.ones((1, 2, 3), bool)}
        params = model.init(key, x)
        return {"step": jnp.zeros((), jnp.int32), "params": params, "opt_state": tx.init(params)}

    @functools.partial(jax.jit, donate_argnums=(0,))
    def update(state, batch):
        (loss, metrics), grads = jax.value_and_grad(loss_fn, has_aux=True)(state["params"], model, batch)
        updates, opt_state = tx.update(grads, state["opt_state"], state["params"], value=loss)
        params = optax.apply_updates(state["params"], updates)
        metrics["grad_norm"] = optax.tree.norm(grads)
        return {"step": state["step"] + 1, "params": params, "opt_state": opt_state}, metrics

    sample = jax.jit(lambda step, tracks_px, key: sample_batch(jax.random.fold_in(key, step), tracks_px, cfg))

    def train_step(state, tracks_px, key):
        return update(state, sample(state["step"], tracks_px, key))

    return Trainer(model, jax.jit(init_state), train_step, update, sample)


def validation_windows(cfg: IOLConfig, tracks_px: np.ndarray) -> dict:
    """Fixed, un-augmented windows of the validation tracks (all keypoints visible)."""
    import jax

    vcfg = dataclasses.replace(cfg, batch_size=cfg.val_windows)
    return jax.device_get(sample_batch(jax.random.key(cfg.val_seed), tracks_px, vcfg, augment=False))


def make_eval(model, chunk: int = 512):
    """eval(params, windows) -> mean next-frame error per keypoint (3,) px at the windows' last step."""
    import jax
    import jax.numpy as jnp

    @jax.jit
    def err_chunk(params, x, target):
        out = model.apply(params, x)
        wh = jnp.asarray(model.image_wh, jnp.float32)
        return jnp.linalg.norm((target[:, -1] - out["mean"][:, -1]) * wh, axis=-1).sum(0)

    def evaluate(params, windows):
        n = windows["target"].shape[0]
        total = np.zeros(3)
        for i in range(0, n, chunk):
            sl = slice(i, min(i + chunk, n))
            total += np.asarray(
                err_chunk(params, jax.tree.map(lambda a, sl=sl: a[sl], windows["x"]), windows["target"][sl])
            )
        return total / n

    return evaluate


# ---------------------------------------------------------------------------------------------
# The run
# ---------------------------------------------------------------------------------------------
def train_iol(config: IOLConfig, workdir, progress: bool = True, tracks=None, val_tracks=None) -> dict:
    """Train (or resume) a run in workdir; returns the final metrics.

    workdir gets: config.json, log.jsonl (train and eval records), loss.png, checkpoints/ (orbax,
    the full train state), tracks_*.npy (the cached simulated tracks) and, at the end,
    weights.msgpack (the params, float16, with the model name and window: fishjax.iol.predictor
    .load_predictor reads it).  `tracks` / `val_tracks` (N, F, 3, 2) px replace the simulated ones.
    """
    import jax

    from fishjax.iol.data import cached_tracks
    from fishjax.iol.predictor import save_weights
    from fishjax.training.checkpoint import Checkpointer
    from fishjax.training.metrics import RunLog, plot_curves
    from fishjax.training.metrics import progress as progress_bar

    cfg = config
    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    (workdir / "config.json").write_text(json.dumps(dataclasses.asdict(cfg), indent=1))
    log = RunLog(workdir)

    t0 = time.perf_counter()
    if tracks is None:
        tracks = cached_tracks(
            workdir / f"tracks_s{cfg.data_seed}_w{cfg.data_worlds}_f{cfg.data_frames}.npy",
            seed=cfg.data_seed,
            n_worlds=cfg.data_worlds,
            n_frames=cfg.data_frames,
        )
    if val_tracks is None:
        val_tracks = cached_tracks(
            workdir / f"tracks_s{cfg.val_seed}_w{cfg.val_worlds}_f{cfg.window + 201}.npy",
            seed=cfg.val_seed,
            n_worlds=cfg.val_worlds,
            n_frames=cfg.window + 201,
        )
    data_s = time.perf_counter() - t0
    tracks_dev = jax.device_put(tracks)
    val = validation_windows(cfg, val_tracks)

    model, init_state, train_step, _, _ = make_train(cfg)
    evaluate = make_eval(model)
    key_init, key_train = jax.random.split(jax.random.key(cfg.seed))
    ckpt = Checkpointer(workdir, every=cfg.checkpoint_every)
    fresh = init_state(key_init)
    if cfg.init_from:
        fresh = _warm_start(fresh, cfg.init_from, trainer_tx=make_optimizer(cfg))
    state, start = ckpt.restore_or(fresh)
    # Restored arrays come back committed to a device, fresh ones are not; jit keys its cache on
    # that, so without this a resumed run would compile the train step twice.
    state = jax.tree.map(lambda a: jax.numpy.asarray(np.asarray(a)), state) if start else state
    dropped = log.drop_after(start)  # steps logged after the last checkpoint are run (and logged) again
    if start == 0:
        log.write(
            kind="start",
            tracks=int(tracks.shape[0]),
            frames=int(tracks.shape[1]),
            data_s=round(data_s, 1),
            init_from=cfg.init_from,
        )
    else:
        log.write(kind="resume", step=start, dropped_records=dropped)

    bar = progress_bar(cfg.steps, start, desc=cfg.name, disable=not progress)
    acc, n_acc, t_last = None, 0, time.perf_counter()
    metrics = {}
    for step in range(start, cfg.steps):
        state, m = train_step(state, tracks_dev, key_train)
        acc = m if acc is None else jax.tree.map(lambda a, b: a + b, acc, m)
        n_acc += 1
        done = step + 1
        if done % cfg.log_every == 0 or done == cfg.steps:
            m_host = jax.device_get(jax.tree.map(lambda a, n=n_acc: a / n, acc))
            now = time.perf_counter()
            rec = dict(
                kind="train",
                step=done,
                loss=float(m_host["loss"]),
                grad_norm=float(m_host["grad_norm"]),
                lr=cfg.lr * lr_scale(state["opt_state"]),
                s_per_step=round((now - t_last) / n_acc, 3),
                **{f"train_{k}_px": float(v) for k, v in zip(("head", "body", "tail"), m_host["err_px"])},
            )
            log.write(**rec)
            bar.set_postfix(loss=f"{rec['loss']:.3f}", lr=f"{rec['lr']:.1e}")
            acc, n_acc, t_last = None, 0, now
        if done % cfg.eval_every == 0 or done == cfg.steps:
            err = evaluate(state["params"], val)
            metrics = {f"val_{k}_px": float(v) for k, v in zip(("head", "body", "tail"), err)}
            log.write(kind="eval", step=done, **metrics)
            save_weights(
                workdir / "weights.msgpack",
                state["params"],
                {"name": cfg.name, "model": cfg.model, "window": cfg.window, "step": done},
            )
            plot_curves(log, workdir / "loss.png", title=f"{cfg.name}: next-frame NLL")
            t_last = time.perf_counter()
        ckpt.save(done, state, force=done == cfg.steps)
        bar.update(1)
    bar.close()
    ckpt.close()
    save_weights(
        workdir / "weights.msgpack",
        state["params"],
        {"name": cfg.name, "model": cfg.model, "window": cfg.window, "step": int(state["step"])},
    )
    plot_curves(log, workdir / "loss.png", title=f"{cfg.name}: next-frame NLL")
    return metrics


def _warm_start(state, init_from, trainer_tx):
    """state with params from a weights file (or a run folder's weights.msgpack) and a fresh optimiser."""
    import jax
    import jax.numpy as jnp

    from fishjax.iol.predictor import load_weights

    path = Path(init_from)
    if path.is_dir():
        path = path / "weights.msgpack"
    params, _ = load_weights(path)
    if jax.tree.structure(params) != jax.tree.structure(state["params"]):
        raise ValueError(f"init_from {path}: its params do not fit this model")
    params = jax.tree.map(lambda a, b: jnp.asarray(a, b.dtype), params, state["params"])
    return {"step": state["step"], "params": params, "opt_state": trainer_tx.init(params)}


def main(argv=None) -> int:
    """python -m fishjax.iol.train --config experiments/iol/iol_t30.py --workdir DIR [field=value ...]

    The same as `fishjax train iol --config ... --workdir ... --set field=value ...`.
    """
    import argparse

    from fishjax.config import load_config

    p = argparse.ArgumentParser(description=main.__doc__)
    p.add_argument("--config", required=True)
    p.add_argument("--workdir", required=True)
    p.add_argument("overrides", nargs="*", help="config field=value")
    args = p.parse_args(argv)
    from fishjax.runtime import enable_compilation_cache

    enable_compilation_cache()
    metrics = train_iol(load_config(args.config, args.overrides), args.workdir)
    print(json.dumps(metrics))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
