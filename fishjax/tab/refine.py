"""Keypoint refinement at native resolution (`fishjax.models.refiner`): patches, training, use.

TAB places parts ~0.5 px from their labels when a robot is alone and ~2 px off where robots touch
(experiments/tab/README.md).  The refiner is a second look: for each part TAB found, a PATCH x PATCH
patch of the native frame centred on it goes through a small CNN, which returns where in the patch
the part is.  It is trained on patches cut around labelled parts moved by random errors like TAB's.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from fishjax.models.refiner import PATCH

BUNDLED = Path(__file__).resolve().parents[1] / "weights" / "refiner.msgpack"


def extract_patches(img: np.ndarray, centres: np.ndarray, size: int = PATCH, scale: float = 1.0) -> np.ndarray:
    """(H, W, 3) uint8 image, (N, 2) float [x, y] native px -> (N, size, size, 3) uint8 patches,
    each centred on its point at sub-pixel precision (bilinear, edges replicated), so patch pixel
    (i, j) is image point centre + scale * ((j, i) - (size - 1) / 2).  scale > 1 shrinks a larger
    neighbourhood into the patch (robots that look larger than the refiner was trained on)."""
    out = np.empty((len(centres), size, size, 3), np.uint8)
    half = (size - 1) / 2
    for n, (x, y) in enumerate(np.asarray(centres, np.float32)):
        if scale == 1.0:
            out[n] = cv2.getRectSubPix(img, (size, size), (float(x), float(y)))
        else:
            m = np.array([[scale, 0, x - scale * half], [0, scale, y - scale * half]], np.float64)
            out[n] = cv2.warpAffine(
                img, m, (size, size), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REPLICATE
            )
    return out


@dataclass(frozen=True)
class PatchSampling:
    """How training patches are cut: each visible labelled part, `per_part` times, centred on the
    label moved by a random error, (dx, dy) ~ N(0, sigma^2) each, sigma drawn from `sigmas` with
    probabilities `probs`, its length clipped to `max_px` (TAB's errors: median ~0.5 px apart,
    ~2 px where robots touch, a few 4-8 px)."""

    per_part: int = 3
    sigmas: tuple = (1.0, 2.5, 5.0)
    probs: tuple = (0.4, 0.4, 0.2)
    max_px: float = 10.0


def sample_patches(samples, sampling: PatchSampling, seed: int, progress: bool = True) -> dict:
    """Training patches from labelled images (fishjax.data Samples).

    Returns {"patches": (N, P, P, 3) uint8, "kind": (N,) int32 0/1/2 head/body/tail,
    "target": (N, 2) float32 (dx, dy) px from the patch centre to the label}."""
    from tqdm import tqdm

    from fishjax.data import read_image

    rng = np.random.default_rng(seed)
    patches, kinds, targets = [], [], []
    for s in tqdm(samples, desc="patches", unit="img", disable=not progress):
        vis = s.keypoints[..., 2] > 0  # (n, 3)
        if not vis.any():
            continue
        img = read_image(s)
        r_idx, k_idx = np.nonzero(vis)
        labels = np.repeat(s.keypoints[r_idx, k_idx, :2], sampling.per_part, axis=0)
        kind = np.repeat(k_idx, sampling.per_part)
        sig = rng.choice(np.asarray(sampling.sigmas), size=len(labels), p=np.asarray(sampling.probs))
        err = rng.normal(size=(len(labels), 2)) * sig[:, None]
        norm = np.linalg.norm(err, axis=1, keepdims=True)
        err *= np.minimum(1.0, sampling.max_px / np.maximum(norm, 1e-9))
        centres = labels + err
        patches.append(extract_patches(img, centres))
        kinds.append(kind)
        targets.append(-err)
    if not patches:
        raise ValueError("no visible labelled part in these images: nothing to train the refiner on")
    return {
        "patches": np.concatenate(patches),
        "kind": np.concatenate(kinds).astype(np.int32),
        "target": np.concatenate(targets).astype(np.float32),
    }


def dihedral(patches: np.ndarray, target: np.ndarray, code: np.ndarray):
    """Apply one of the 8 symmetries of the square to each patch and its (dx, dy) target.

    code (N,) in 0..7: bit 0 transposes (dx <-> dy), bit 1 mirrors x (dx -> -dx), bit 2 mirrors y.
    Exact: the patch centre (P - 1) / 2 is fixed by each."""
    p, t = patches.copy(), target.copy()
    tr = (code & 1) > 0
    p[tr] = p[tr].transpose(0, 2, 1, 3)
    t[tr] = t[tr][:, ::-1]
    mx = (code & 2) > 0
    p[mx] = p[mx][:, :, ::-1]
    t[mx, 0] *= -1
    my = (code & 4) > 0
    p[my] = p[my][:, ::-1]
    t[my, 1] *= -1
    return p, t


# --------------------------------------------------------------------------------------------
# Training.
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RefinerTrainConfig:
    steps: int = 8000
    batch: int = 256
    lr: float = 2e-3
    warmup: int = 200
    seed: int = 0


def refiner_loss(params, model, patches, kind, target):
    """Mean L1 (px) between the soft-argmax of the labelled kind and the target offset."""
    import jax.numpy as jnp

    from fishjax.models.refiner import refiner_input, soft_argmax

    off = soft_argmax(model.apply({"params": params}, refiner_input(patches)))  # (B, 3, 2)
    pred = jnp.take_along_axis(off, kind[:, None, None], axis=1)[:, 0]
    return jnp.abs(pred - target).sum(-1).mean()


def train_refiner(
    data: dict,
    cfg: RefinerTrainConfig,
    workdir=None,
    progress: bool = True,
    ckpt_every: int = 250,
    until: int | None = None,
):
    """Train a KeypointRefiner on `sample_patches` output -> params.

    Batch i is drawn from a generator seeded with (cfg.seed, i), so the data order depends on the
    step alone.  With a workdir, the state is saved every ckpt_every steps (workdir/state.msgpack)
    and a rerun resumes from it at the same step with the same batches; losses go to
    workdir/log.jsonl.  until: stop after this step (default cfg.steps), as a kill would; the
    rerun goes on from there."""
    import jax
    import jax.numpy as jnp
    import optax
    from flax import serialization
    from tqdm import tqdm

    from fishjax.models.refiner import KeypointRefiner, refiner_input

    model = KeypointRefiner()
    params = model.init(jax.random.key(cfg.seed), refiner_input(jnp.zeros((1, PATCH, PATCH, 3), jnp.uint8)))["params"]
    warmup = min(cfg.warmup, cfg.steps // 4)  # short runs (tests, smoke) keep most steps for the decay
    sched = optax.warmup_cosine_decay_schedule(0.0, cfg.lr, warmup, cfg.steps, cfg.lr * 0.01)
    tx = optax.adam(sched)
    state = {"params": params, "opt": tx.init(params), "step": 0}
    ckpt = log_path = None
    if workdir is not None:
        workdir = Path(workdir)
        workdir.mkdir(parents=True, exist_ok=True)
        ckpt, log_path = workdir / "state.msgpack", workdir / "log.jsonl"
        if ckpt.exists():
            state = serialization.from_bytes(state, ckpt.read_bytes())
            state["step"] = int(state["step"])

    @jax.jit
    def step(params, opt, patches, kind, target):
        loss, g = jax.value_and_grad(refiner_loss)(params, model, patches, kind, target)
        upd, opt = tx.update(g, opt, params)
        return optax.apply_updates(params, upd), opt, loss

    params, opt, start = state["params"], state["opt"], state["step"]
    n = len(data["kind"])
    stop = cfg.steps if until is None else min(int(until), cfg.steps)
    bar = tqdm(range(start, stop), desc="refiner", initial=start, total=cfg.steps, disable=not progress)
    losses = []
    for i in bar:
        rng = np.random.default_rng((cfg.seed, i))
        idx = rng.integers(0, n, cfg.batch)
        p, t = dihedral(data["patches"][idx], data["target"][idx], rng.integers(0, 8, cfg.batch))
        params, opt, loss = step(params, opt, p, data["kind"][idx], t)
        losses.append(loss)
        done = i + 1
        if done % 50 == 0 or done == stop:
            mean = float(np.mean(jax.device_get(losses)))
            losses = []
            bar.set_postfix(l1_px=f"{mean:.3f}")
            if log_path is not None:
                with open(log_path, "a") as f:
                    f.write(json.dumps({"step": done, "l1_px": round(mean, 4), "lr": float(sched(done))}) + "\n")
        if ckpt is not None and (done % ckpt_every == 0 or done == stop):
            tmp = ckpt.with_suffix(".tmp")
            tmp.write_bytes(serialization.to_bytes({"params": params, "opt": opt, "step": done}))
            tmp.replace(ckpt)  # atomic: a kill mid-write leaves the last checkpoint whole
    return params


def save_refiner(params, path, meta: dict | None = None) -> None:
    from flax import serialization

    path = Path(path)
    path.write_bytes(serialization.msgpack_serialize({"params": params, "meta": json.dumps(meta or {})}))


def load_refiner(path):
    """(params, meta) of a `save_refiner` file; ValueError if it is not one for `KeypointRefiner`."""
    import jax
    import jax.numpy as jnp
    from flax import serialization

    from fishjax.models.refiner import KeypointRefiner, refiner_input

    try:
        raw = serialization.msgpack_restore(Path(path).read_bytes())
        params, meta = raw["params"], json.loads(raw.get("meta", "{}"))
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise ValueError(f"{path}: not a keypoint refiner file ({type(e).__name__}: {e})") from None
    from fishjax.tab.weights import first_shape_mismatch

    want = jax.eval_shape(
        KeypointRefiner().init, jax.random.key(0), refiner_input(jnp.zeros((1, PATCH, PATCH, 3), jnp.uint8))
    )["params"]
    problem = first_shape_mismatch(want, params)
    if problem:
        raise ValueError(f"{path}: not weights of this keypoint refiner ({problem})")
    return params, meta


# --------------------------------------------------------------------------------------------
# Use.
# --------------------------------------------------------------------------------------------
class Refiner:
    """Moves parts found by TAB to where the refiner sees them, in native px."""

    def __init__(self, params, max_shift_px: float = 8.0, near_px: float | None = None, scale: float = 1.0):
        """max_shift_px: a larger correction is not applied (the part stays).  near_px: refine only
        parts within this distance of another robot's midline (None: every part).  scale: frame px
        per px of the stills it was trained on (robots that look `scale` times larger); patches
        cover scale x PATCH px and the offsets and both distances are scaled to match."""
        import jax

        from fishjax.models.refiner import KeypointRefiner, refiner_input, soft_argmax

        model = KeypointRefiner()
        self.max_shift_px = max_shift_px
        self.near_px = near_px
        self.scale = float(scale)
        # the weights baked into the compiled call as constants: 2.6 ms for 16 patches here, against
        # 6.3 ms with them passed as arguments (measured, median of 50)
        consts = jax.tree.map(np.asarray, params)
        self._fn = jax.jit(lambda x: soft_argmax(model.apply({"params": consts}, refiner_input(x))))

    @classmethod
    def from_file(cls, path=None, robot_length: float | None = None, **kw) -> Refiner:
        """Load `save_refiner` output (default: the bundled refiner).  robot_length: the robots'
        head-body-tail length in the frames' px, if not that of the training stills."""
        params, meta = load_refiner(path or BUNDLED)
        if robot_length is not None and meta.get("robot_length_px"):
            kw["scale"] = robot_length / meta["robot_length_px"]
        return cls(params, **kw)

    def offsets(self, img: np.ndarray, points: np.ndarray, kinds: np.ndarray) -> np.ndarray:
        """(N, 2) native px points of kinds (N,) -> (N, 2) corrections (px)."""
        import jax

        n = len(points)
        size = 1 << max(int(np.ceil(np.log2(max(n, 1)))), 3)  # pad to a power of two: few compiles
        patches = np.zeros((size, PATCH, PATCH, 3), np.uint8)
        patches[:n] = extract_patches(img, points, scale=self.scale)
        off = np.asarray(jax.device_get(self._fn(patches)))[:n]
        return off[np.arange(n), kinds] * self.scale

    def __call__(self, img: np.ndarray, robots: list[dict]) -> list[dict]:
        """robots as `Predictor.parse` returns them (native px); parts with score 0 (placed, not
        found) are left as they are."""
        if not robots:
            return robots
        kps = np.stack([r["keypoints"] for r in robots])  # (R, 3, 3) [x, y, score]
        take = kps[..., 2] > 0
        if self.near_px is not None:
            from fishjax.ops.heatmaps import near_other_robots

            take &= np.asarray(near_other_robots(kps, np.ones(len(robots), bool), self.near_px * self.scale))
        r_idx, k_idx = np.nonzero(take)
        if not len(r_idx):
            return robots
        off = self.offsets(img, kps[r_idx, k_idx, :2].astype(np.float32), k_idx)
        out = [{**r, "keypoints": r["keypoints"].copy()} for r in robots]
        for r_i, k, d in zip(r_idx, k_idx, off):
            if np.linalg.norm(d) <= self.max_shift_px * self.scale:
                out[r_i]["keypoints"][k, :2] += d
        return out
