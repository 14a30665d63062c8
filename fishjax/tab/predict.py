"""TAB inference: letterbox -> jitted network -> parsing (boxes + NMS, peaks, PAF grouping in boxes)
-> robots in native image pixels, and COCO keypoint results for a dataset or a folder of images.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np

from fishjax.data.inputs import IMAGE_SUFFIXES, Skips  # noqa: F401  (IMAGE_SUFFIXES: re-exported)
from fishjax.tab.weights import check_variables, load_weights


@dataclass(frozen=True)
class ParseConfig:
    box_score: float = 0.3  # objectness to keep a box
    nms_iou: float = 0.6  # chosen on the validation stills (seed 100): AP50 0.95 -> 0.96 over 0.45
    max_boxes: int = 20
    peak_threshold: float = 0.15  # heatmap value of a keypoint peak
    min_robot_score: float = 0.05
    fill_missing: bool = True  # place a missing head/tail at limb length along the PAF (grouping.fill_missing_parts)
    # hold the rigid head's length to the body, at the frame's own typical head length
    # (grouping.clip_head_length); the current renderer's validation stills (seed 201): AP 0.880 -> 0.884
    clip_head: bool = True


class Predictor:
    """Runs a TAB model on images.  variables = {"params", "batch_stats"}."""

    def __init__(self, model_cfg, variables, parse: ParseConfig = ParseConfig(), flip: bool = False, refiner=None):
        """flip: average the estimator maps over the frame and its mirror image (`fishjax.tab.flip`;
        more precise where robots touch, ~1.56x the time per frame).  refiner: a
        `fishjax.tab.refine.Refiner` that moves each part found to where it sees it at native
        resolution (predict_images; None: the parts as parsed)."""
        import jax

        from fishjax.models.tab import make_tab
        from fishjax.tab.flip import flip_averaged

        self.model_cfg = model_cfg
        self.model = make_tab(model_cfg)
        check_variables(self.model, model_cfg, variables)
        self.variables = variables
        self.parse_cfg = parse
        self.flip = flip
        self.refiner = refiner
        self.skips, self.skipped, self.without_robots, self.images_read = Skips(), [], [], 0  # of the last run
        apply = lambda v, x: self.model.apply(v, x, train=False)[0]  # noqa: E731
        net = (lambda v, x: flip_averaged(apply, v, x)) if flip else apply
        self._forward = jax.jit(lambda v, x: net(v, x.astype("float32") / 255.0))

    @classmethod
    def from_file(
        cls,
        path=None,
        parse: ParseConfig = ParseConfig(),
        flip: bool = False,
        robot_length: float | None = None,
        frame_wh: tuple[int, int] = (752, 480),
        refine=False,
    ) -> Predictor:
        """Load weights written by `fishjax.tab.weights.export_weights` (default: the bundled ones).  robot_length: the
        robots' head-body-tail length in px of frames of size frame_wh, when they look larger or
        smaller than the weights were trained on (`at_robot_length`).  refine: False, True (the
        bundled refiner) or a refiner file (`fishjax.tab.refine`)."""
        from fishjax.tab.refine import Refiner

        model_cfg, variables = load_weights(path)
        if robot_length is not None:
            model_cfg = at_robot_length(model_cfg, robot_length, frame_wh)
        refiner = None
        if refine:
            refiner = Refiner.from_file(None if refine is True else refine, robot_length=robot_length)
        return cls(model_cfg, variables, parse, flip, refiner)

    # -- stages -------------------------------------------------------------------------------
    def preprocess(self, img: np.ndarray):
        """(H, W, 3) uint8 BGR native -> ((h, w, 3) uint8 network image, Letterbox)."""
        from fishjax.data.pipeline import letterbox

        h, w = self.model_cfg.input_hw
        return letterbox(img, (w, h))

    def forward(self, batch: np.ndarray) -> dict:
        """(B, h, w, 3) uint8 -> network outputs as numpy arrays."""
        import jax

        return jax.device_get(self._forward(self.variables, batch))

    def parse(self, outputs: dict, b: int, lb) -> list[dict]:
        """Robots of image b of a forward pass, in native px: [{"keypoints" (3, 3) [x, y, score],
        "score", "bbox" [x, y, w, h]}], best first."""
        from fishjax.ops import boxes as box_ops
        from fishjax.ops import heatmaps as hm_ops
        from fishjax.ops.grouping import clip_head_length, fill_missing_parts, group_robots, limb_length_bounds

        pc, mc = self.parse_cfg, self.model_cfg
        boxes = np.zeros((0, 5))
        if "yolo" in outputs:
            dec = box_ops.decode_yolo([o[b] for o in outputs["yolo"]], np.asarray(mc.anchors), box_ops.STRIDES)
            dec = dec[dec[:, 4] > pc.box_score]
            boxes = dec[box_ops.nms(dec[:, :4], dec[:, 4], pc.nms_iou, pc.max_boxes)]
        if "heatmaps" not in outputs:
            raise ValueError("this TAB has no estimator (TAB-w/o-E): it finds boxes, not keypoints")
        hm, paf = outputs["heatmaps"][b], outputs["pafs"][b]
        peaks = [hm_ops.find_peaks(hm[..., k], pc.peak_threshold, 1, mc.heatmap_stride) for k in range(3)]
        length = mc.robot_length_px
        robots = group_robots(
            peaks, paf, boxes, mc.heatmap_stride, keep_unboxed="yolo" not in outputs, **limb_length_bounds(length)
        )
        if pc.fill_missing:
            robots = fill_missing_parts(robots, hm, paf, mc.heatmap_stride, robot_length=length)
        if pc.clip_head:
            robots = clip_head_length(robots)
        out = []
        for r in robots:
            if r["score"] < pc.min_robot_score:
                continue
            kp = native_keypoints(r["keypoints"], lb)
            if r["box"] >= 0:
                x0y0 = lb.to_native(boxes[r["box"], :2])
                x1y1 = lb.to_native(boxes[r["box"], 2:4])
            else:
                x0y0, x1y1 = kp[:, :2].min(0) - 5, kp[:, :2].max(0) + 5
            out.append(
                {
                    "keypoints": kp,
                    "score": float(r["score"]),
                    "bbox": [float(x0y0[0]), float(x0y0[1]), float(x1y1[0] - x0y0[0]), float(x1y1[1] - x0y0[1])],
                }
            )
        return out

    def predict_images(self, images: list[np.ndarray]) -> list[list[dict]]:
        """Native BGR images (any size) -> robots per image, in native px."""
        pre = [self.preprocess(im) for im in images]
        out = self.forward(np.stack([p[0] for p in pre]))
        robots = [self.parse(out, b, pre[b][1]) for b in range(len(images))]
        if self.refiner is not None:
            robots = [self.refiner(img, r) for img, r in zip(images, robots)]
        return robots

    # -- datasets -----------------------------------------------------------------------------
    def predict_coco(self, coco, batch_size: int = 4, progress: bool = True) -> list[dict]:
        """COCO keypoint results for every readable image of a CocoSet; unreadable ones are
        skipped with a warning.  After it, `self.skips` holds what the json's loading and the
        reading passed over (`fishjax.data.inputs.Skips`), `self.skipped` the images unread and
        `self.without_robots` the names of the images read in which no robot was found."""
        from fishjax.data import DatasetError, read_image

        items = []
        for s in coco.samples:
            items.append((s.image_id, lambda s=s: read_image(s), str(s.path)))
        results = self._predict_items(items, batch_size, progress, DatasetError)
        self.skips = coco.skips
        self.skips.images += self.skipped
        return results

    def predict_folder(self, folder, batch_size: int = 4, progress: bool = True) -> list[dict]:
        """Results for the images of a folder (`fishjax.data.inputs.folder_images`: natural name
        order; other entries are no images and listed in `self.skips.others`); image_id = file
        stem.  Unreadable ones (truncated JPEGs too, which OpenCV would half-decode) are skipped
        as in predict_coco."""
        from fishjax.data.inputs import decode_image, folder_images

        def read(p):
            img = decode_image(p)
            if isinstance(img, str):
                raise OSError(img)
            return img

        files, skips = folder_images(folder)
        if skips.others:
            names = ", ".join(n for n, _ in skips.others[:5]) + (", ..." if len(skips.others) > 5 else "")
            warnings.warn(f"{folder}: {len(skips.others)} entries are not images, passed over: {names}", stacklevel=2)
        items = [(p.stem, lambda p=p: read(p), str(p)) for p in files]
        results = self._predict_items(items, batch_size, progress, OSError)
        skips.images += self.skipped
        self.skips = skips
        return results

    def _predict_items(self, items, batch_size, progress, read_error) -> list[dict]:
        from tqdm import tqdm

        from fishjax.data.inputs import colour_problem
        from fishjax.runtime import stop_requested

        self.skipped, self.without_robots, self.images_read = [], [], 0
        results = []
        bar = tqdm(total=len(items), unit="img", desc="predict", disable=not progress)
        for i0 in range(0, len(items), batch_size):
            if stop_requested():  # a Ctrl-C Python dropped (it landed in a gc callback) still stops
                raise KeyboardInterrupt
            ids, imgs, names = [], [], []
            for image_id, read, name in items[i0 : i0 + batch_size]:
                try:
                    img = read()
                except read_error as e:
                    img, reason = None, str(e)
                else:
                    reason = "unreadable image"
                if img is None or img.ndim != 3 or img.shape[2] != 3:
                    warnings.warn(f"skipping {name}: {reason}", stacklevel=2)
                    self.skipped.append((name, reason))
                    continue
                problem = colour_problem(img)
                if problem:
                    warnings.warn(f"{name}: {problem}: expect no robot found there", stacklevel=2)
                ids.append(image_id)
                imgs.append(img)
                names.append(name)
            if imgs:
                for image_id, name, robots in zip(ids, names, self.predict_images(imgs)):
                    results.extend(to_coco_results(image_id, robots))
                    if not robots:
                        self.without_robots.append(name)
                self.images_read += len(imgs)
            bar.update(len(items[i0 : i0 + batch_size]))
        bar.close()
        return results

    def report(self, results: list[dict], out) -> str:
        """The line `fishjax predict` ends with: robots, images read, what was skipped and why,
        images without any robot (after predict_coco / predict_folder)."""
        text = f"{len(results)} robots in {self.images_read} images -> {out} ({self.skips.summary()})"
        if self.without_robots:
            text += f"; {len(self.without_robots)} of the {self.images_read} images without any robot"
        return text


def native_keypoints(kp_net: np.ndarray, lb) -> np.ndarray:
    """A grouped robot's (3, 3) [x, y, score] in network px -> native px; a missing part (NaN) is
    reported at the body, with score 0."""
    kp = kp_net.copy()
    missing = ~np.isfinite(kp[:, 0])
    kp[missing, :2] = kp[1, :2]
    kp[:, :2] = lb.to_native(kp[:, :2])
    return kp


def to_coco_results(image_id, robots: list[dict]) -> list[dict]:
    return [
        {
            "image_id": image_id,
            "category_id": 1,
            "keypoints": [round(float(v), 2) for v in r["keypoints"].reshape(-1)],
            "score": round(r["score"], 5),
            "bbox": [round(v, 2) for v in r["bbox"]],
        }
        for r in robots
    ]


def at_input_size(model_cfg, input_hw, native_wh: tuple[int, int] = (752, 480)):
    """The same network run on letterboxed inputs of another size (h, w), each a multiple of 32.

    The network is fully convolutional, so only what is measured in input pixels changes: the
    anchors and the typical robot length (parsing's limb and head-length gates) scale with the
    letterbox's zoom of a `native_wh` frame.  Stage 5 was trained on 416x288 crops zoomed 0.85-1.2x
    and runs at 448x288 (1.077x): on the seed-7 test stills touching-frame AP rose 0.846 -> 0.865
    at that size (experiments/tab/README.md, "Inference input size").
    """
    import dataclasses

    from fishjax.data.pipeline import letterbox_params

    h, w = (int(v) for v in input_hw)
    if h % 32 or w % 32 or h <= 0 or w <= 0:
        raise ValueError(f"input size {h}x{w}: both must be positive multiples of 32 (the 1/32 feature map)")
    zoom = (
        letterbox_params(native_wh, (w, h)).scale / letterbox_params(native_wh, tuple(model_cfg.input_hw[::-1])).scale
    )
    return dataclasses.replace(
        model_cfg,
        input_hw=(h, w),
        anchors=tuple(tuple(float(v) * zoom for v in a) for a in model_cfg.anchors),
        robot_length_px=float(model_cfg.robot_length_px) * zoom,
    )


def at_robot_length(model_cfg, robot_length_px: float, frame_wh: tuple[int, int] = (752, 480)):
    """The same network for frames (w, h) = frame_wh in which a robot is robot_length_px long.

    robot_length_px: the median head-body-tail length of a robot in those frames' pixels, as
    `fishjax check` prints it for a labelled set (ours: ~96 px in a 752x480 frame).  A camera that
    hangs higher, or a smaller frame, shows the robots smaller, and a network trained on one size
    finds little at another (the bundled weights on our stills shrunk 0.7x: AP 0.001; README of
    experiments/tab, "Robots of another size").  So the input is resized (multiples of 32, the frame's
    letterbox as before) until the robots appear at the size the network was trained on, and the
    anchors and parsing gates follow what the robots then measure in input px.
    """
    import dataclasses

    from fishjax.data.pipeline import letterbox_params

    h, w = model_cfg.input_hw
    scale = letterbox_params(frame_wh, (w, h)).scale
    trained = model_cfg.robot_length_px / scale  # in frame px
    if not (math.isfinite(robot_length_px) and 0.25 <= robot_length_px / trained <= 4.0):
        raise ValueError(
            f"robot length {robot_length_px!r} px: expected 0.25-4x the {trained:.0f} px these weights "
            f"were trained on in {frame_wh[0]}x{frame_wh[1]} frames (--robot-length)"
        )
    want = scale * trained / robot_length_px  # the letterbox scale that shows the robots as trained
    # The side whose multiple of 32 comes nearest sets the scale; the other is the smallest that holds it.
    chosen = min((max(32, 32 * round(v * want / 32)) / v for v in frame_wh), key=lambda s: abs(s - want))
    hw = tuple(max(32, 32 * math.ceil(v * chosen / 32 - 1e-6)) for v in frame_wh[::-1])
    cfg = at_input_size(model_cfg, hw, frame_wh)  # robots of the trained length, measured at this input
    g = robot_length_px / trained  # ... and those of this camera
    return dataclasses.replace(
        cfg,
        anchors=tuple(tuple(float(v) * g for v in a) for a in cfg.anchors),
        robot_length_px=float(cfg.robot_length_px) * g,
    )


def estimate_robot_length(
    images, path=None, frames: int = 8, max_rounds: int = 4, tol: float = 0.01, min_robots: int = 3
) -> tuple[float, list[dict]]:
    """The robots' head-body-tail length (px) in `images` (a list of (H, W, 3) frames of one size),
    measured by the network itself, for `at_robot_length` (`--robot-length auto`).

    Round by round on the first `frames` images: run TAB at the current guess (first: as trained),
    without the parse steps that hold a head to the expected length (clip_head, fill_missing), and
    take the median head->body distance of the robots whose head and body peaks are sure (> 0.5) over
    the rigid head's share of the length; repeat at that length until it moves by less than `tol`.
    A network sees robots far from its size poorly, so the first rounds only approach the length
    (robots 0.7x ours, 8 stills: 58.8 -> 66.0 -> 65.9 px, labels 67.9 by the same rule).  If the
    first guess finds fewer than `min_robots` robots, 0.7x, 1.4x, 0.5x and 2x the trained length are
    tried as first guesses.
    Returns (length, rounds: [{"run_at", "estimate", "robots"}]); raises ValueError if no guess finds
    `min_robots` robots.
    """
    from fishjax.data.pipeline import letterbox_params
    from fishjax.ops.grouping import LIMB_FRACTIONS

    images = list(images)[:frames]
    if not images:
        raise ValueError("no image to measure the robot length on")
    frame_wh = (images[0].shape[1], images[0].shape[0])
    model_cfg, variables = load_weights(path)
    parse = ParseConfig(clip_head=False, fill_missing=False)

    def measure(length):
        cfg = model_cfg if length is None else at_robot_length(model_cfg, length, frame_wh)
        heads = []
        for robots in Predictor(cfg, variables, parse).predict_images(images):
            for r in robots:
                k = np.asarray(r["keypoints"])
                if r["score"] > 0.3 and k[0, 2] > 0.5 and k[1, 2] > 0.5:
                    heads.append(np.linalg.norm(k[0, :2] - k[1, :2]))
        return (float(np.median(heads)) / LIMB_FRACTIONS[0] if heads else float("nan")), len(heads)

    trained = model_cfg.robot_length_px / letterbox_params(frame_wh, tuple(model_cfg.input_hw[::-1])).scale
    rounds, guess = [], None
    for first in (None, 0.7, 1.4, 0.5, 2.0):
        guess = None if first is None else first * trained
        est, n = measure(guess)
        rounds.append(dict(run_at=guess, estimate=est, robots=n))
        if n >= min_robots:
            break
    else:
        raise ValueError(
            f"found fewer than {min_robots} robots with a sure head and body at any robot length "
            f"from 0.5x to 2x {trained:.0f} px: cannot measure it; pass --robot-length PX"
        )
    for _ in range(max_rounds - 1):
        if abs(est / (trained if guess is None else guess) - 1) < tol:
            break
        guess = est
        est, n = measure(guess)
        rounds.append(dict(run_at=guess, estimate=est, robots=n))
        if n < min_robots:
            est = guess
            break
    return est, rounds
