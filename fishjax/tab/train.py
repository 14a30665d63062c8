"""Train TAB: `train_and_evaluate(config, workdir)`.

A jitted pure step with the state donated; optax Adam at the base lr, halved when the loss stops
falling (optax.contrib.reduce_on_plateau); parts of the network frozen by optax.multi_transform
(the paper's TAB-f-D / TAB-f-E); orbax checkpoints every `checkpoint_every` steps, and a rerun in
the same workdir resumes at the same step with the same data order; JSON-lines log, a loss-curve
PNG and a progress bar; data-parallel over every visible device (fishjax.training.parallel).
"""

from __future__ import annotations

import dataclasses
import json
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fishjax.models.tab import TABConfig
from fishjax.tab.loss import LossConfig
from fishjax.tab.weights import (
    check_variables,
    export_weights,
    load_weights,
    model_config_from_json,
    model_config_to_json,
)


@dataclass(frozen=True)
class TrainConfig:
    """Everything a TAB run depends on.  Experiment files under experiments/tab/ build one."""

    model: TABConfig | None = field(default_factory=TABConfig)  # None: the init_from weights' (fine-tuning)
    loss: LossConfig = field(default_factory=LossConfig)
    data: str = "data/synth"  # dataset root in the Robotic-Fish-Pose-Dataset layout
    train_split: str = "trainImages"
    val_split: str | None = "testImages"
    batch_size: int = 8
    steps: int = 20000
    lr: float = 8e-3  # the paper's base lr
    warmup_steps: int = 200
    decay_steps: tuple[int, ...] = ()  # at each of these steps the lr is multiplied by decay_factor
    decay_factor: float = 0.25
    plateau_every: int = 200  # steps averaged into one plateau check
    plateau_patience: int = 5  # checks without improvement before the lr halves
    grad_clip: float = 10.0
    freeze: tuple[str, ...] = ()  # subset of ("backbone", "detector", "estimator")
    max_robots: int = 8
    crop_hw: tuple[int, int] | None = None  # train on (h, w) windows of the input (multiples of 32)
    scale_range: tuple[float, float] = (1.0, 1.0)  # zoom drawn per training image
    seed: int = 0
    log_every: int = 20
    checkpoint_every: int = 250
    eval_every: int = 2000
    eval_images: int = 100
    fit_anchors: bool = True  # k-means the 9 anchors on the training boxes before step 0
    fit_robot_length: bool = True  # measure model.robot_length_px on the training keypoints before step 0
    init_from: str | None = None  # start from these weights (tab.weights file or "bundled"; anchors kept from it)
    # with init_from: run at the input size where these labels' robots look as the weights' did, with the
    # parsing gates set to them (`tab.predict.at_robot_length`): a camera that shows the robots smaller
    match_robot_length: bool = False
    # learn the flip-averaged heatmaps and PAFs of these weights too (a weights file or "bundled"; the
    # teacher runs in inference mode on each training window and its mirror, `tab.flip`): loss.w_distill
    distill_from: str | None = None

    def replace(self, **kw) -> TrainConfig:
        return dataclasses.replace(self, **kw)


@dataclass
class _Batches:
    """Endless stream of training batches, epoch by epoch, resumable at any step."""

    coco: object
    cfg: TrainConfig
    model_cfg: TABConfig

    @property
    def per_epoch(self) -> int:
        return len(self.coco.samples) // self.cfg.batch_size

    def from_step(self, step: int):
        from fishjax.data.pipeline import make_batches
        from fishjax.ops.boxes import STRIDES, yolo_targets_batch

        h, w = self.model_cfg.input_hw
        th, tw = self.cfg.crop_hw or (h, w)
        if th % 32 or tw % 32:
            raise ValueError(f"crop_hw must be multiples of 32, got {self.cfg.crop_hw}")
        grids = tuple((th // s, tw // s) for s in STRIDES)
        crop = (tw, th) if self.cfg.crop_hw else None
        epoch, start = divmod(step, self.per_epoch)
        while True:
            for batch in make_batches(
                self.coco,
                self.cfg.batch_size,
                seed=self.cfg.seed,
                epoch=epoch,
                max_robots=self.cfg.max_robots,
                out_wh=(w, h),
                augment=True,
                start_batch=start,
                crop_wh=crop,
                scale_range=self.cfg.scale_range,
            ):
                out = {k: batch[k] for k in ("image", "keypoints", "boxes", "mask")}
                if self.model_cfg.detector:
                    for s, t in enumerate(
                        yolo_targets_batch(batch["boxes"], batch["mask"], self.model_cfg.anchors, STRIDES, grids)
                    ):
                        out[f"yolo{s}"] = t
                yield out
            epoch, start = epoch + 1, 0


def lr_schedule(cfg: TrainConfig):
    """step -> lr before the plateau factor: linear warm-up, then cfg.lr cut at cfg.decay_steps."""
    import optax

    warmup = max(cfg.warmup_steps, 1)
    return optax.join_schedules(
        [
            optax.linear_schedule(cfg.lr * 0.01, cfg.lr, warmup),
            optax.piecewise_constant_schedule(cfg.lr, {int(s) - warmup: cfg.decay_factor for s in cfg.decay_steps}),
        ],
        [warmup],
    )  # the step count lives in adam's state either way: checkpoints stay compatible


def make_optimizer(cfg: TrainConfig, params):
    import optax

    from fishjax.models.tab import param_groups

    schedule = lr_schedule(cfg)
    adam = optax.chain(optax.clip_by_global_norm(cfg.grad_clip), optax.adam(schedule))
    if cfg.freeze:
        labels = {
            k: jax_tree_labels(v, "frozen" if k in cfg.freeze else "train") for k, v in param_groups(params).items()
        }
        adam = optax.multi_transform({"train": adam, "frozen": optax.set_to_zero()}, labels)
    plateau = optax.contrib.reduce_on_plateau(
        factor=0.5, patience=cfg.plateau_patience, accumulation_size=cfg.plateau_every, rtol=1e-3, cooldown=1
    )
    return optax.chain(adam, plateau)


def jax_tree_labels(tree, label):
    import jax

    return jax.tree.map(lambda _: label, tree)


def make_state_and_step(cfg: TrainConfig, model_cfg: TABConfig):
    """(init_state(key) -> state, train_step(state, batch) -> (state, metrics), model)."""
    import jax
    import jax.numpy as jnp
    from flax import struct

    from fishjax.models.tab import make_tab
    from fishjax.tab.loss import tab_loss

    model = make_tab(model_cfg)
    h, w = model_cfg.input_hw
    teacher = None
    if cfg.distill_from:
        from fishjax.tab.flip import flip_averaged

        teacher_cfg, teacher_vars = load_weights(cfg.distill_from)
        if teacher_cfg.heatmap_stride != model_cfg.heatmap_stride or not teacher_cfg.estimator:
            raise ValueError(
                f"distill_from {cfg.distill_from}: its maps (stride {teacher_cfg.heatmap_stride}, "
                f"estimator {teacher_cfg.estimator}) are not this model's (stride {model_cfg.heatmap_stride})"
            )
        teacher_net = make_tab(teacher_cfg)

        def teacher(x):  # (B, h, w, 3) -> the teacher's flip-averaged maps, no gradient
            out = flip_averaged(lambda v, y: teacher_net.apply(v, y, train=False)[0], teacher_vars, x)
            return jax.lax.stop_gradient({"heatmaps": out["heatmaps"], "pafs": out["pafs"]})

    @struct.dataclass
    class State:
        step: jax.Array
        params: dict
        batch_stats: dict
        opt_state: tuple

    def init_state(key):
        variables = model.init(key, jnp.zeros((1, h, w, 3), jnp.float32))
        tx = make_optimizer(cfg, variables["params"])
        return State(
            step=jnp.zeros((), jnp.int32),
            params=variables["params"],
            batch_stats=variables.get("batch_stats", {}),
            opt_state=tx.init(variables["params"]),
        )

    def train_step(state, batch):
        import optax

        tx = make_optimizer(cfg, state.params)
        x = batch["image"].astype(jnp.float32) / 255.0
        targets = {
            "keypoints": batch["keypoints"],
            "boxes": batch["boxes"],
            "mask": batch["mask"],
            "yolo": [batch[f"yolo{s}"] for s in range(3)] if model_cfg.detector else None,
        }
        if teacher is not None:
            targets["teacher"] = teacher(x)
        key = jax.random.fold_in(jax.random.key(cfg.seed), state.step)

        def loss_fn(params):
            out, aux = model.apply({"params": params, "batch_stats": state.batch_stats}, x, train=True, key=key)
            loss, parts = tab_loss(out, targets, model_cfg, cfg.loss)
            return loss, (parts, aux)

        (loss, (parts, aux)), grads = jax.value_and_grad(loss_fn, has_aux=True)(state.params)
        updates, opt_state = tx.update(grads, state.opt_state, state.params, value=loss)
        params = optax.apply_updates(state.params, updates)
        lr_scale = opt_state[-1].scale  # reduce_on_plateau is the last link of the chain
        metrics = {"loss": loss, "grad_norm": optax.tree.norm(grads), "lr_scale": lr_scale, **parts}
        return State(
            step=state.step + 1,
            params=params,
            batch_stats=aux.get("batch_stats", state.batch_stats),
            opt_state=opt_state,
        ), metrics

    # init jitted: run op by op it took 27 s for the tiny test model (one compile: 6 s), same values.
    return jax.jit(init_state), jax.jit(train_step, donate_argnums=(0,)), model


def _fit_to_labels(coco, model_cfg: TABConfig, anchors: bool, robot_length: bool) -> TABConfig:
    """model_cfg with the 9 anchors k-means-fitted to the training boxes and/or the robot length
    measured on the training keypoints, both in input px (letterbox scale applied)."""
    from fishjax.data.pipeline import letterbox_params
    from fishjax.models.anchors import fit_anchors
    from fishjax.ops.grouping import fit_robot_length

    h, w = model_cfg.input_hw
    wh, kp, vis = [], [], []
    for s in coco.samples:
        lb = letterbox_params((s.width, s.height), (w, h))
        if len(s.boxes):
            wh.append(s.boxes[:, 2:4] * lb.scale)
            kp.append(s.keypoints[:, :, :2] * lb.scale)
            vis.append(s.keypoints[:, :, 2] > 0)
    if not wh and (anchors or robot_length):
        raise ValueError("the training set has no labelled robot to fit the anchors and robot length to")
    if anchors:
        fitted = fit_anchors(np.concatenate(wh), k=9)
        model_cfg = dataclasses.replace(model_cfg, anchors=tuple(tuple(round(float(v), 2) for v in a) for a in fitted))
    if robot_length:
        length = fit_robot_length(np.concatenate(kp), np.concatenate(vis))
        model_cfg = dataclasses.replace(model_cfg, robot_length_px=round(length, 2))
    return model_cfg


def train_and_evaluate(cfg: TrainConfig, workdir, progress: bool = True) -> dict:
    """Train (or resume) in `workdir`; returns the last logged metrics and eval scores."""
    import jax

    from fishjax.data import load_split
    from fishjax.training import parallel
    from fishjax.training.checkpoint import Checkpointer
    from fishjax.training.metrics import RunLog, plot_curves
    from fishjax.training.metrics import progress as progress_bar

    workdir = Path(workdir)
    coco = load_split(cfg.data, cfg.train_split, on_error="skip")  # refused data leaves no workdir behind
    if len(coco.samples) < cfg.batch_size:
        raise ValueError(f"{coco.json_path}: {len(coco.samples)} usable images, fewer than batch_size {cfg.batch_size}")
    _warn_skipped(coco)
    workdir.mkdir(parents=True, exist_ok=True)
    if cfg.val_split and cfg.eval_every:
        from fishjax.data.coco import DatasetError, find_split

        try:
            find_split(cfg.data, cfg.val_split)
        except DatasetError as e:  # found now, not at the first evaluation step
            warnings.warn(
                f"no {cfg.val_split} split to evaluate on, so no evaluation during training ({e})", stacklevel=2
            )
            cfg = cfg.replace(eval_every=0)
    model_cfg = _resolve_model_config(cfg, coco, workdir)
    init_state, train_step, model = make_state_and_step(cfg, model_cfg)
    mesh = parallel.data_mesh()
    ckpt = Checkpointer(workdir, cfg.checkpoint_every)
    abstract = jax.eval_shape(init_state, jax.random.key(cfg.seed))
    if ckpt.latest_step() is None:
        state = init_state(jax.random.key(cfg.seed))
        if cfg.init_from:
            state = _load_initial_weights(state, model, model_cfg, cfg.init_from)
        state = parallel.replicate(state, mesh)
        start = 0
    else:
        state, start = ckpt.restore_or(
            jax.tree.map(lambda a: jax.ShapeDtypeStruct(a.shape, a.dtype, sharding=parallel.replicated(mesh)), abstract)
        )
    log = RunLog(workdir)
    dropped = log.drop_after(start)  # steps a killed run logged after its last checkpoint: run again below
    skips = coco.skips
    log.write(
        kind="start",
        step=start,
        config=_jsonable(cfg.replace(model=model_cfg)),
        devices=len(jax.devices()),
        train_images=len(coco.samples),
        skipped=len(skips.images),
        skipped_images=[[str(r), why] for r, why in skips.images],
        skipped_annotations=[[str(r), why] for r, why in skips.annotations],
        dropped_records=dropped,
    )
    batches = _Batches(coco, cfg, model_cfg).from_step(start)
    last, t_last, n_last = {}, time.perf_counter(), 0
    bar = progress_bar(cfg.steps, start, "train tab", disable=not progress)
    schedule = lr_schedule(cfg)
    try:
        for step in range(start, cfg.steps):
            batch = parallel.shard_batch(next(batches), mesh)
            state, metrics = train_step(state, batch)
            n_last += cfg.batch_size
            if (step + 1) % cfg.log_every == 0 or step + 1 == cfg.steps:
                metrics = {k: float(v) for k, v in jax.device_get(metrics).items()}
                now = time.perf_counter()
                rate = n_last / (now - t_last)
                t_last, n_last = now, 0
                last = {"step": step + 1, **metrics, "images_per_s": rate}
                log.write(kind="train", **last)
                bar.set_postfix(
                    loss=f"{metrics['loss']:.3f}",
                    img_s=f"{rate:.1f}",
                    lr=f"{float(schedule(step)) * metrics['lr_scale']:.1e}",
                )
            bar.update(1)
            if ckpt.save(step + 1, state):
                plot_curves(log, workdir / "loss.png", keys=("loss", "heatmap", "paf", "obj"), title="TAB")
            if cfg.val_split and cfg.eval_every and (step + 1) % cfg.eval_every == 0:
                scores = evaluate_checkpoint(model, state, cfg, model_cfg)
                log.write(kind="eval", step=step + 1, **scores)
                last["eval"] = scores
    finally:
        bar.close()
    ckpt.save(cfg.steps, state, force=True)
    export_weights(state, model_cfg, workdir / "tab_weights.msgpack")
    plot_curves(log, workdir / "loss.png", keys=("loss", "heatmap", "paf", "obj"), title="TAB")
    ckpt.close()
    return last


def _warn_skipped(coco, limit: int = 5) -> None:
    """One warning before step 0 naming the training images (and annotations) left out, and why."""
    skips = coco.skips
    if not skips.images and not skips.annotations:
        return
    items = [*skips.images, *skips.annotations]
    named = "; ".join(f"{r}: {why}" for r, why in items[:limit]) + ("; ..." if len(items) > limit else "")
    warnings.warn(
        f"{coco.json_path}: training on {len(coco.samples)} images; {skips.summary()}: {named} "
        "(all of them in log.jsonl)",
        stacklevel=3,
    )


def _resolve_model_config(cfg: TrainConfig, coco, workdir: Path) -> TABConfig:
    """The model config of this run, fixed at step 0 (anchors and robot length fitted) and reused when resuming."""
    path = workdir / "model_config.json"
    if path.exists():
        return model_config_from_json(json.loads(path.read_text()))
    if cfg.init_from:
        file_cfg, _ = load_weights(cfg.init_from)
        model_cfg = file_cfg
        run_cfg = file_cfg if cfg.model is None else cfg.model
        fitted = dict(anchors=None, robot_length_px=None)
        if _grown(file_cfg, run_cfg):  # new skips start at zero
            model_cfg = dataclasses.replace(file_cfg, **{f: getattr(run_cfg, f) for f in _GROWN_FIELDS})
        mine, theirs = (dict(model_config_to_json(m), **fitted) for m in (run_cfg, model_cfg))
        if mine != theirs:
            raise ValueError(
                f"init_from {cfg.init_from}: its model config differs from this run's beyond the "
                f"anchors, robot length and added estimator skips:\n  file: {file_cfg}\n  run:  {run_cfg}"
            )
        if cfg.match_robot_length:
            model_cfg = _match_robot_length(coco, model_cfg)
    elif cfg.model is None or cfg.match_robot_length:
        raise ValueError(
            "model=None and match_robot_length work from the init_from weights: set init_from "
            "(a weights file, or 'bundled')"
        )
    else:
        model_cfg = _fit_to_labels(
            coco, cfg.model, anchors=cfg.fit_anchors and cfg.model.detector, robot_length=cfg.fit_robot_length
        )
    path.write_text(json.dumps(model_config_to_json(model_cfg), indent=1))
    return model_cfg


def _load_initial_weights(state, model, model_cfg: TABConfig, path):
    """state with params and batch stats from an exported weights file (optimizer state fresh)."""
    file_cfg, variables = load_weights(path)
    if _grown(file_cfg, model_cfg):
        variables = _grow(variables, {"params": state.params, "batch_stats": state.batch_stats})
    check_variables(model, model_cfg, variables)
    return state.replace(params=variables["params"], batch_stats=variables.get("batch_stats", {}))


def _match_robot_length(coco, model_cfg: TABConfig) -> TABConfig:
    """model_cfg at the input size where the robots of coco look as model_cfg's did (`at_robot_length`,
    measured on the labels as `_fit_to_labels` does, in the frame size of the first image)."""
    from fishjax.data.pipeline import letterbox_params
    from fishjax.tab.predict import at_robot_length

    frame = (coco.samples[0].width, coco.samples[0].height)
    measured = _fit_to_labels(coco, model_cfg, anchors=False, robot_length=True).robot_length_px  # input px
    return at_robot_length(model_cfg, measured / letterbox_params(frame, model_cfg.input_hw[::-1]).scale, frame)


# The model config fields a run may change from its init_from weights' (when `_grown` says it grows them).
_GROWN_FIELDS = ("estimator_skips",)


def _grown(file_cfg: TABConfig, run_cfg: TABConfig) -> bool:
    """Whether a run of run_cfg grows weights of file_cfg: all their estimator skips and more (a run
    that drops a skip is another model)."""
    return set(run_cfg.estimator_skips) > set(file_cfg.estimator_skips)


def _grow(loaded: dict, fresh: dict) -> dict:
    """fresh variables with every leaf of `loaded` put in, so the grown network computes what the
    loaded one did: the leaves only `fresh` has must be the estimator's skip convs (zero at init), and
    the others of the same shapes."""
    from flax import traverse_util

    flat_loaded = traverse_util.flatten_dict(loaded)
    flat = dict(traverse_util.flatten_dict(fresh))
    new = [k for k in flat if k not in flat_loaded]
    if any(k[0] not in ("params", "batch_stats") or k[1] != "estimator" or not k[2].startswith("skip") for k in new):
        raise ValueError(f"cannot grow these weights: the run has parameters beyond the estimator skips: {new}")
    for key, leaf in flat_loaded.items():
        target = flat.get(key)
        if target is not None and np.shape(target) != np.shape(leaf):
            raise ValueError(
                f"cannot grow these weights: {'/'.join(key)} is {np.shape(leaf)}, the run's {np.shape(target)}"
            )
    flat.update(flat_loaded)
    return traverse_util.unflatten_dict(flat)


def evaluate_checkpoint(model, state, cfg: TrainConfig, model_cfg: TABConfig) -> dict:
    """OKS AP etc. (fishjax.eval) of the current state on the first `eval_images` of the val split."""
    from fishjax.data import load_split
    from fishjax.eval import evaluate_pose
    from fishjax.tab.predict import Predictor

    coco = load_split(cfg.data, cfg.val_split, on_error="skip")
    coco.samples = coco.samples[: cfg.eval_images]
    pred = Predictor(model_cfg, {"params": state.params, "batch_stats": state.batch_stats})
    results = pred.predict_coco(coco, progress=False)
    keep = {s.image_id for s in coco.samples}
    report = evaluate_pose(coco, [r for r in results if r["image_id"] in keep])
    return {k: report[k] for k in ("AP", "AP50", "AP75", "PCK2", "PCK5", "rmse_body") if report.get(k) is not None}


def _jsonable(cfg) -> dict:
    def conv(x):
        if dataclasses.is_dataclass(x):
            return {k: conv(v) for k, v in dataclasses.asdict(x).items()}
        if isinstance(x, dict):
            return {k: conv(v) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return [conv(v) for v in x]
        if isinstance(x, (str, int, float, bool)) or x is None:
            return x
        return str(x)

    return conv(cfg)
