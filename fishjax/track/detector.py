"""Detectors the tracker calls: TAB on the whole frame or on a fixed batch of ROI crops, and a
label-driven stand-in that tests and ground-truth evaluations use to drive the same tracker.

Both answer two questions about one frame, in native pixels::

    det = detector.whole(frame)              # every robot of the frame
    det = detector.rois(frame, centres_px)   # robots seen in crops around (S, 2) body points

`det` is a `Detections`: kps (D, 3, 3) [x, y, score] per head/body/tail (score 0 = part not
found; its x, y are then meaningless), score (D,), truncated (D,) bool (some part touches a crop
edge that is not the frame's edge: the robot may be cut, and a whole copy from another crop is
preferred).  `detector.times` accumulates the seconds of the frame's stages (prepare, tab_frame,
tab_roi, parse); the tracker reads and clears it.

ROI geometry: the frame is letterboxed once to the network image (the model's input size: 448x288
for 752x480 with the bundled weights, 0.596 net px per native px), and S fixed-size crops (`crop`
net px square, default 96: a robot is ~57 net px long and its body point ~31 net px from the snout,
so a 96 crop centred on a predicted body point holds the whole robot with ~17 net px (~28 native px)
to spare for prediction error) are cut from it inside one jitted call (`vmap` of `lax.dynamic_slice`) and
go through TAB as one (S, crop, crop, 3) batch.  S is fixed (`slots`), unused slots are padding,
so the call compiles once.  The slots are split into near-equal groups of at most `group_size`
(5 -> 3 + 2, 8 -> 3 + 3 + 2) run as concurrent calls from as many threads: XLA:CPU keeps only ~1.5
of 2 cores busy on one 5-crop batch of this small network, and 3 + 2 crops on two threads took
12.5 ms against 15.7 ms for one call (interleaved medians); a group whose slots are all unused is
not run, so 5 robots in 8 slots (N unknown) cost two groups of 3, not 8 crops.  A crop's start is clamped into the network image on the host exactly
as `dynamic_slice` clamps it, so detections map back to frame pixels through a `Letterbox` whose
pad is minus the crop's offset.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from fishjax.ops.grouping import ROBOT_LENGTH_PX as _ROBOT_LENGTH_PX

EDGE_NET_PX = 2.5  # a part this close to a crop edge may belong to a robot cut by the crop


@dataclass
class Detections:
    kps: np.ndarray  # (D, 3, 3) [x, y, score] native px
    score: np.ndarray  # (D,)
    truncated: np.ndarray  # (D,) bool

    @staticmethod
    def empty() -> Detections:
        return Detections(np.zeros((0, 3, 3)), np.zeros(0), np.zeros(0, bool))

    def __len__(self) -> int:
        return len(self.score)

    def select(self, idx) -> Detections:
        return Detections(self.kps[idx], self.score[idx], self.truncated[idx])

    def scaled(self, factor: float) -> Detections:
        """The same detections with their coordinates multiplied by `factor` (scores unchanged)."""
        kps = self.kps.copy()
        kps[..., :2] *= factor
        return Detections(kps, self.score, self.truncated)

    @staticmethod
    def concat(parts: list[Detections]) -> Detections:
        parts = [p for p in parts if len(p)]
        if not parts:
            return Detections.empty()
        return Detections(
            np.concatenate([p.kps for p in parts]),
            np.concatenate([p.score for p in parts]),
            np.concatenate([p.truncated for p in parts]),
        )


class Detector(Protocol):
    """What the tracker asks of a detector, once per frame, in this order: prepare, then whole or rois."""

    slots: int  # ROI crops per `rois` call (at most this many centres)
    times: dict[str, float]  # seconds per stage of the current frame; the tracker clears it each frame
    file_name: str | None  # the frame's file name, set by the tracker before each frame (labels are found by it)

    def frame_scale(self, image_hw: tuple[int, int]) -> float:
        """Frame px per px of the tracker's figures (752x480-frame px) for frames of image_hw (h, w)."""
        ...

    def prepare(self, image: np.ndarray) -> None:
        """Work on the frame that may start while the last frame's IOL step runs (may do nothing)."""
        ...

    def whole(self, image: np.ndarray) -> Detections:
        """Every robot of the frame (H, W, 3), native px."""
        ...

    def rois(self, image: np.ndarray, centres_px: np.ndarray) -> Detections:
        """Robots seen in crops around the (S, 2) body points centres_px (S <= slots), native px."""
        ...


def dedupe(det: Detections, radius_px: float, max_keep: int = 64) -> Detections:
    """One detection per robot: of detections whose body points lie within `radius_px`, or whose
    heads and tails both lie within half of it (crops that place one robot's body a little apart,
    where robots pile up), keep the untruncated one with the highest score (robots seen by several crops); at most
    `max_keep` (the best), so a badly trained network's hundreds of candidates cost nothing
    downstream."""
    if len(det) < 2:
        return det
    order = np.lexsort((-det.score, det.truncated))  # untruncated first, then by score
    kps = det.kps[order]

    def close(k: int):  # (D, D): part k of one detection within half radius_px of another's
        seen = (kps[:, k, 2] > 0)[:, None] & (kps[:, k, 2] > 0)[None]
        return seen & (np.linalg.norm(kps[:, None, k, :2] - kps[None, :, k, :2], axis=-1) <= radius_px / 2)

    near = np.linalg.norm(kps[:, None, 1, :2] - kps[None, :, 1, :2], axis=-1) <= radius_px  # (D, D), in order
    near |= close(0) & close(2)
    alive = np.ones(len(order), bool)
    keep: list[int] = []
    for i in range(len(order)):
        if alive[i]:
            keep.append(int(order[i]))
            if len(keep) >= max_keep:
                break
            alive &= ~near[i]
    return det.select(np.array(sorted(keep), int))


def _robots_to_detections(robots: list[dict], truncated: list[bool] | None = None) -> Detections:
    if not robots:
        return Detections.empty()
    kps = np.stack([r["keypoints"] for r in robots]).astype(np.float64)
    score = np.array([r["score"] for r in robots], np.float64)
    trunc = np.array(truncated if truncated is not None else [False] * len(robots), bool)
    return Detections(kps, score, trunc)


REFERENCE_WH = (752, 480)  # the camera's frame size: the one every px figure of TrackerConfig is for
# ... and the robots' length (px) in it the figures are for: the default robot length (`ops.grouping.
# ROBOT_LENGTH_PX`, 53.0 input px at 416 px wide, the bundled weights' own) in a 752x480 frame, 95.8 px.
# (Our stills measure 97.0 px by TAB's rule, head->body / 0.55; stage 1 kept the default.)
REFERENCE_ROBOT_PX = _ROBOT_LENGTH_PX * REFERENCE_WH[0] / 416


def frame_scale(
    image_hw: tuple[int, int], input_hw: tuple[int, int], reference_wh: tuple[int, int] = REFERENCE_WH
) -> float:
    """Frame px per px of a `reference_wh` frame of the same view, for a network of input `input_hw`.

    Both frames are letterboxed into the network's input, where TAB sees robots at the size it was
    trained on; so a robot `L` px long in a 752x480 frame is `L * frame_scale` px long in an
    (h, w) frame (1280x720 into 448x288: 1.70; 752x480: exactly 1).
    """
    from fishjax.data.pipeline import letterbox_params

    (h, w), (in_h, in_w) = image_hw, input_hw
    ref = letterbox_params(reference_wh, (in_w, in_h)).scale
    return ref / letterbox_params((w, h), (in_w, in_h)).scale


def crop_offsets(centres_net: np.ndarray, crop: int, net_wh: tuple[int, int]) -> np.ndarray:
    """(S, 2) crop centres in network px -> (S, 2) int top-left [x, y] of `crop`-square crops,
    clamped into the network image as `lax.dynamic_slice` clamps them."""
    w, h = net_wh
    start = np.rint(np.asarray(centres_net, np.float64) - crop / 2).astype(np.int64)
    return np.stack([np.clip(start[:, 0], 0, w - crop), np.clip(start[:, 1], 0, h - crop)], axis=1)


def slot_groups(slots: int, group_size: int) -> list[tuple[int, int]]:
    """[start, stop) slot ranges of the fewest near-equal groups of at most `group_size` slots, larger
    first: (5, 3) -> [(0, 3), (3, 5)]; (8, 3) -> [(0, 3), (3, 6), (6, 8)]."""
    n = max(1, -(-int(slots) // max(1, int(group_size))))
    sizes = [slots // n + (i < slots % n) for i in range(n)]
    stops = np.cumsum(sizes)
    return [(int(b - z), int(b)) for b, z in zip(stops, sizes)]


class TABDetector:
    """TAB (a `fishjax.tab.predict.Predictor`) on whole frames and on `slots` ROI crops per call."""

    def __init__(
        self,
        predictor,
        slots: int = 5,
        crop: int = 96,
        device_limbs: bool = True,
        bake: bool = True,
        group_size: int = 3,
    ):
        import jax

        if crop % 32:
            raise ValueError(f"crop must be a multiple of 32 (TAB's stride), got {crop}")
        if predictor.flip:
            raise ValueError(
                "the tracker runs TAB in one pass (its ROI crops are not flip-averaged): "
                "pass a Predictor built with flip=False"
            )
        self.predictor = predictor
        self.slots, self.crop = int(slots), int(crop)
        self.groups = slot_groups(self.slots, group_size)
        self._pool = None
        if len(self.groups) > 1:
            from concurrent.futures import ThreadPoolExecutor

            self._pool = ThreadPoolExecutor(len(self.groups) - 1, thread_name_prefix="tab-roi")
        self.net_hw = tuple(predictor.model_cfg.input_hw)
        if crop > min(self.net_hw):
            raise ValueError(f"crop {crop} is larger than the network image {self.net_hw}")
        self.times: dict[str, float] = {}
        self.file_name: str | None = None  # not read: TAB sees the pixels
        self._prepared = None  # (image, network image, Letterbox) of the last `prepare`
        self.device_limbs = bool(device_limbs)  # PAF line integrals in the jitted call (track/grouping.py)
        model = predictor.model
        c = self.crop

        reduce = self._make_reduce()

        def roi_forward(variables, image_net, offsets):  # (h, w, 3) uint8, (S, 2) int32 [x, y]
            cut = lambda o: jax.lax.dynamic_slice(image_net, (o[1], o[0], 0), (c, c, 3))  # noqa: E731
            crops = jax.vmap(cut)(offsets)  # (S, c, c, 3)
            return reduce(model.apply(variables, crops.astype("float32") / 255.0, train=False)[0])

        self._roi_forward = jax.jit(roi_forward)
        self._reduce = jax.jit(reduce)
        # bake: the weights are compile-time constants of both calls (as tracker.FusedIOL does
        # for IOL).  Passed as arguments, TAB's few hundred leaves are flattened and laid out on
        # every call: ~3 ms of a ~21 ms 5-crop batch here, for ~5 s more compile per path.
        self.bake = bool(bake)
        if self.bake:
            consts = jax.tree.map(np.asarray, predictor.variables)
            self._roi_baked = jax.jit(lambda image_net, offsets: roi_forward(consts, image_net, offsets))
            self._whole_baked = jax.jit(lambda x: model.apply(consts, x.astype("float32") / 255.0, train=False)[0])

    def _make_reduce(self, k_peaks: int = 6, k_boxes: int = 16):
        """Network outputs of a crop batch -> what parsing needs, computed inside the jitted call:
        the top `k_peaks` sub-pixel peaks per keypoint (S, 3, k, 3), the `k_boxes` best decoded
        boxes (S, k_boxes, 5) [x0, y0, x1, y1, score], the PAFs (S, h, w, 4) and (device_limbs)
        the PAF support of every candidate limb, "limb_mean" / "limb_frac" (S, 2, k, k)
        (`grouping.limb_stats`).  On the host that leaves NMS over a few boxes and matching a
        few peaks per crop (parsing the raw maps on the host cost ~2x the network's time for 5
        crops; sampling the PAFs there, ~2 ms per crop, was most of what remained)."""
        import jax

        from fishjax.ops import boxes as box_ops
        from fishjax.ops.heatmaps import top_k_peaks
        from fishjax.track.grouping import limb_stats

        mc = self.predictor.model_cfg
        anchors = np.asarray(mc.anchors, np.float32)

        def reduce(out):
            red = {"peaks": top_k_peaks(out["heatmaps"], k_peaks, mc.heatmap_stride), "pafs": out["pafs"]}
            if self.device_limbs:
                red["limb_mean"], red["limb_frac"] = limb_stats(red["peaks"], out["pafs"], mc.heatmap_stride)
            if "yolo" in out:
                dec = box_ops.decode_yolo(list(out["yolo"]), anchors, box_ops.STRIDES)  # (S, N, 5)
                _, idx = jax.lax.top_k(dec[..., 4], k_boxes)
                red["boxes"] = jax.numpy.take_along_axis(dec, idx[..., None], axis=1)
                if self.device_limbs:  # NMS of those boxes here too (same greedy rule as boxes.nms)
                    pc = self.predictor.parse_cfg

                    def nms(b, pc=pc):
                        return box_ops.nms_fixed(
                            b[:, :4], b[:, 4], pc.nms_iou, min(pc.max_boxes, k_boxes), score_threshold=pc.box_score
                        )

                    red["nms_idx"], red["nms_valid"] = jax.vmap(nms)(red["boxes"])
            return red

        return reduce

    def _parse_crop(self, red: dict, b: int, lb) -> list[dict]:
        """Robots of crop b of a reduced ROI batch, in native px (as `Predictor.parse`)."""
        from fishjax.ops import boxes as box_ops
        from fishjax.ops.grouping import clip_head_length, group_robots, limb_length_bounds
        from fishjax.tab.predict import native_keypoints
        from fishjax.track.grouping import group_scored

        pc, mc = self.predictor.parse_cfg, self.predictor.model_cfg
        boxes = np.zeros((0, 5))
        if "nms_idx" in red:
            boxes = np.asarray(red["boxes"][b], np.float64)[red["nms_idx"][b][red["nms_valid"][b]]]
        elif "boxes" in red:
            dec = np.asarray(red["boxes"][b], np.float64)
            dec = dec[dec[:, 4] > pc.box_score]
            boxes = dec[box_ops.nms(dec[:, :4], dec[:, 4], pc.nms_iou, pc.max_boxes)] if len(dec) else dec
        # top_k_peaks sorts by score, so the peaks above threshold are a prefix of the k slots
        peaks = [
            np.asarray(p, np.float64)[: int(np.sum(np.asarray(p)[:, 2] > pc.peak_threshold))] for p in red["peaks"][b]
        ]
        bounds = limb_length_bounds(mc.robot_length_px)
        if "limb_mean" in red:
            robots = group_scored(
                peaks, red["limb_mean"][b], red["limb_frac"][b], boxes, keep_unboxed="boxes" not in red, **bounds
            )
        else:
            robots = group_robots(
                peaks, red["pafs"][b], boxes, mc.heatmap_stride, keep_unboxed="boxes" not in red, **bounds
            )
        if pc.clip_head:
            robots = clip_head_length(robots)
        out = []
        for r in robots:
            if r["score"] < pc.min_robot_score:
                continue
            out.append({"keypoints": native_keypoints(r["keypoints"], lb), "score": float(r["score"])})
        return out

    def _tick(self, stage: str, t0: float) -> float:
        t1 = time.perf_counter()
        self.times[stage] = self.times.get(stage, 0.0) + t1 - t0
        return t1

    def compile(self, native_wh: tuple[int, int] = (752, 480)) -> dict:
        """Compile both paths now; returns seconds per path (what the first frames would pay)."""
        w, h = native_wh
        img = np.zeros((h, w, 3), np.uint8)
        out = {}
        t0 = time.perf_counter()
        self.whole(img)
        out["tab_frame_s"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        self.rois(img, np.full((self.slots, 2), (w / 2, h / 2)))  # every slot group compiles
        out["tab_roi_s"] = time.perf_counter() - t0
        self.times = {}
        return out

    def _forward_whole(self, net: np.ndarray) -> dict:
        """(h, w, 3) uint8 network image -> outputs of batch 1 (numpy)."""
        import jax

        if self.bake:
            return jax.device_get(self._whole_baked(net[None]))
        return self.predictor.forward(net[None])

    def _forward_group(self, net: np.ndarray, offsets: np.ndarray) -> dict:
        """Network image, (G, 2) int32 crop offsets -> reduced outputs of batch G (numpy)."""
        import jax

        if self.bake:
            return jax.device_get(self._roi_baked(net, offsets))
        return jax.device_get(self._roi_forward(self.predictor.variables, net, offsets))

    def _forward_rois(self, net: np.ndarray, offsets: np.ndarray, n_used: int | None = None) -> dict:
        """Network image, (slots, 2) int32 crop offsets -> reduced outputs of the first slots (numpy),
        at least `n_used` of them (default all): one call per slot group, concurrently."""
        n_used = self.slots if n_used is None else n_used
        groups = [(a, b) for a, b in self.groups if a < max(n_used, 1)]
        futures = [self._pool.submit(self._forward_group, net, offsets[a:b]) for a, b in groups[1:]]
        outs = [self._forward_group(net, offsets[slice(*groups[0])])] + [f.result() for f in futures]
        if len(outs) == 1:
            return outs[0]
        return {k: np.concatenate([o[k] for o in outs]) for k in outs[0]}

    def frame_scale(self, image_hw: tuple[int, int]) -> float:
        """Frame px per px of the tracker's figures for frames of `image_hw`: how long the network's robots
        are in this frame's px over the length those figures are for (`REFERENCE_ROBOT_PX`).  For a
        network of our robots' length this is :func:`frame_scale`; for one told another robot length
        (`tab.predict.at_robot_length`, `fishjax track --robot-length`) the gates follow the robots."""
        from fishjax.data.pipeline import letterbox_params

        mc = self.predictor.model_cfg
        in_h, in_w = mc.input_hw
        length = mc.robot_length_px / letterbox_params((image_hw[1], image_hw[0]), (in_w, in_h)).scale
        return round(length / REFERENCE_ROBOT_PX, 6)

    def prepare(self, image: np.ndarray) -> None:
        """Letterbox `image` now (the tracker calls this while IOL's last step is still running);
        the next whole() / rois() call on the same image object reuses it."""
        t0 = time.perf_counter()
        self._prepared = (image, *self.predictor.preprocess(image))
        self._tick("prepare", t0)

    def _preprocess(self, image: np.ndarray):
        p = self._prepared
        if p is not None and p[0] is image:
            return p[1], p[2]
        return self.predictor.preprocess(image)

    def whole(self, image: np.ndarray) -> Detections:

        t0 = time.perf_counter()
        net, lb = self._preprocess(image)
        t0 = self._tick("prepare", t0)
        out = self._forward_whole(net)
        t0 = self._tick("tab_frame", t0)
        robots = self.predictor.parse(out, 0, lb)
        t0 = self._tick("parse", t0)
        if self.predictor.refiner is not None:
            robots = self.predictor.refiner(image, robots)
            self._tick("refine", t0)
        return _robots_to_detections(robots)

    def rois(self, image: np.ndarray, centres_px: np.ndarray) -> Detections:
        """Robots in crops centred on `centres_px` (S' <= slots, 2) native px (pooled, deduplicated
        by the caller)."""
        from fishjax.data.pipeline import Letterbox

        n = len(centres_px)
        if n == 0:
            return Detections.empty()
        if n > self.slots:
            raise ValueError(f"{n} crops for {self.slots} slots")
        t0 = time.perf_counter()
        net, lb = self._preprocess(image)
        h, w = net.shape[:2]
        offsets = crop_offsets(lb.to_net(centres_px), self.crop, (w, h))
        padded = np.zeros((self.slots, 2), np.int32)
        padded[:n] = offsets
        t0 = self._tick("prepare", t0)
        out = self._forward_rois(net, padded, n)
        t0 = self._tick("tab_roi", t0)
        found, truncs = [], []
        c, e = self.crop, EDGE_NET_PX
        for b in range(n):
            ox, oy = offsets[b]
            lb_crop = Letterbox(scale=lb.scale, pad=(lb.pad[0] - ox, lb.pad[1] - oy), in_wh=lb.in_wh, out_wh=(c, c))
            robots = self._parse_crop(out, b, lb_crop)
            trunc = []
            for r in robots:
                xy = lb_crop.to_net(r["keypoints"][:, :2])[r["keypoints"][:, 2] > 0]  # crop px
                # an edge of the crop that is also the network image's edge cuts nothing new
                cut_l, cut_t = ox > 0, oy > 0
                cut_r, cut_b = ox + c < w, oy + c < h
                near = (
                    (cut_l & (xy[:, 0] < e))
                    | (cut_t & (xy[:, 1] < e))
                    | (cut_r & (xy[:, 0] > c - 1 - e))
                    | (cut_b & (xy[:, 1] > c - 1 - e))
                )
                trunc.append(bool(near.any()))
            found += robots
            truncs += trunc
        t0 = self._tick("parse", t0)
        if self.predictor.refiner is not None and found:
            found = self.predictor.refiner(image, found)  # every crop's robots in one batch
            self._tick("refine", t0)
        return _robots_to_detections(found, truncs)


class LabelDetector:
    """Detections read from ground-truth labels (a CocoSet with the frames' file names), with
    optional noise, head/tail flips and misses drawn from a seeded generator: drives the tracker's
    association and identity logic deterministically, without a network.

    ROI mode sees what a crop would: robots whose body lies in the (crop / scale)-square window
    around a centre, parts outside the window hidden.

    merge_px > 0 imitates TAB on two overlapping robots: when two bodies are within merge_px,
    only one detection comes back for the pair (the robot listed first, its body moved
    `merge_pull` of the way towards the other's: what a detector sees of the pair), the other
    is not detected at all.  merge_drift > 0 instead keeps the first robot's head and tail and
    slides the body point this share of the way further towards the other's body on every
    frame of the merge (TAB on seed 101: the one detection drifts from the upper robot to the
    lower).  `merged_frames` counts the frames where that happened.
    """

    def __init__(
        self,
        coco_set,
        noise_px: float = 0.0,
        flip_prob: float = 0.0,
        miss_prob: float = 0.0,
        seed: int = 0,
        crop_native_px: float = 96 / 0.5532,
        slots: int = 64,
        merge_px: float = 0.0,
        merge_pull: float = 0.3,
        merge_drift: float = 0.0,
    ):
        self.by_name = {s.file_name: s for s in coco_set.samples}
        self.by_name.update({str(s.path.name): s for s in coco_set.samples})
        self.noise_px, self.flip_prob, self.miss_prob = noise_px, flip_prob, miss_prob
        self.rng = np.random.default_rng(seed)
        self.half = crop_native_px / 2
        self.slots = slots
        self.times: dict[str, float] = {}
        self.file_name: str | None = None  # set by the tracker before each frame
        self.flips_injected = 0
        self.merge_px, self.merge_pull, self.merge_drift = float(merge_px), float(merge_pull), float(merge_drift)
        self.merged_frames: set[str] = set()
        self._merge_age: dict[tuple[int, int], int] = {}  # (i, j) -> frames merged so far

    def compile(self, native_wh=(752, 480)) -> dict:
        return {}

    def frame_scale(self, image_hw: tuple[int, int]) -> float:
        """1: the labels are in the frame's own px, taken to be the camera's 752x480 view."""
        return 1.0

    def prepare(self, image) -> None:
        """Nothing to prepare: the labels are looked up by file name."""

    def _robots(self, image) -> tuple[np.ndarray, np.ndarray]:
        s = self.by_name.get(self.file_name)
        if s is None:
            return np.zeros((0, 3, 3)), np.zeros(0)
        kps = s.keypoints.astype(np.float64).copy()
        h, w = image.shape[:2]
        vis = (
            (kps[..., 2] > 0)
            & (kps[..., 0] >= 0)
            & (kps[..., 0] <= w - 1)
            & (kps[..., 1] >= 0)
            & (kps[..., 1] <= h - 1)
        )
        kps[..., 2] = vis.astype(np.float64)
        if self.merge_px > 0 and len(kps) > 1:
            body = kps[:, 1, :2]
            dist = np.linalg.norm(body[:, None] - body[None], axis=-1)
            keep = np.ones(len(kps), bool)
            for i in range(len(kps)):
                for j in range(i + 1, len(kps)):
                    if keep[i] and keep[j] and dist[i, j] < self.merge_px:
                        if self.merge_drift > 0:
                            if self.file_name not in self.merged_frames:
                                self._merge_age[i, j] = self._merge_age.get((i, j), 0) + 1
                            pull = min(1.0, self.merge_drift * self._merge_age[i, j])
                            kps[i, 1, :2] += pull * (body[j] - body[i])
                        else:
                            kps[i, :, :2] += self.merge_pull * (body[j] - body[i])
                        keep[j] = False
                        self.merged_frames.add(self.file_name)
            kps = kps[keep]
        return kps, np.ones(len(kps))

    def _perturb(self, kps: np.ndarray) -> Detections:
        n = len(kps)
        kps = kps.copy()
        if n:
            kps[..., :2] += self.rng.normal(0.0, self.noise_px, (n, 3, 2)) if self.noise_px else 0.0
            keep = self.rng.random(n) >= self.miss_prob
            flip = self.rng.random(n) < self.flip_prob
            kps[flip] = kps[flip][:, ::-1]
            self.flips_injected += int(flip[keep].sum())
            kps = kps[keep]
        kps = kps[(kps[..., 2] > 0).sum(1) >= 2]  # a robot shows at least two parts (TAB's min_parts)
        kps[..., 2] = np.where(kps[..., 2] > 0, 1.0, 0.0)
        kps[kps[..., 2] == 0, :2] = kps[kps[..., 2] == 0][:, :2] * 0  # hidden parts carry no position
        return Detections(kps, np.ones(len(kps)), np.zeros(len(kps), bool))

    def whole(self, image) -> Detections:
        return self._perturb(self._robots(image)[0])

    def rois(self, image, centres_px) -> Detections:
        kps, _ = self._robots(image)
        parts = []
        for c in np.asarray(centres_px).reshape(-1, 2):
            inside = (np.abs(kps[..., 0] - c[0]) <= self.half) & (np.abs(kps[..., 1] - c[1]) <= self.half)
            k = kps.copy()
            k[..., 2] = np.where(inside & (k[..., 2] > 0), 1.0, 0.0)
            seen = inside[:, 1] & (kps[:, 1, 2] > 0)
            det = self._perturb(k[seen])
            det.truncated = (det.kps[..., 2] == 0).any(1)
            parts.append(det)
        return Detections.concat(parts)


class OracleTABDetector(TABDetector):
    """TABDetector whose network is replaced by the ideal outputs for the frame's labels (the
    training targets: keypoint Gaussians and part affinity fields; no boxes, so parsing keeps
    unboxed robots): the real crop geometry and parsing, without a trained network.  Used to
    check the ROI mapping and to time parsing with a network that finds every robot."""

    def __init__(self, predictor, coco_set, slots: int = 5, crop: int = 96, sigma_px: float = 3.0):
        super().__init__(predictor, slots, crop, bake=False)
        self.by_name = {s.file_name: s for s in coco_set.samples}
        self.sigma_px = sigma_px
        self.file_name = None
        self._lb = None

    def _targets(self, offset_xy, hw) -> dict:
        from fishjax.ops import heatmaps as hm_ops

        s = self.by_name.get(self.file_name)
        stride = self.predictor.model_cfg.heatmap_stride
        out_hw = (hw[0] // stride, hw[1] // stride)
        if s is None or not len(s.keypoints):
            return {"heatmaps": np.zeros(out_hw + (3,), np.float32), "pafs": np.zeros(out_hw + (4,), np.float32)}
        kps = s.keypoints.astype(np.float64).copy()
        kps[..., :2] = self._lb.to_net(kps[..., :2]) - np.asarray(offset_xy, np.float64)
        mask = np.ones(len(kps), bool)
        return {
            "heatmaps": hm_ops.keypoint_heatmaps(kps, mask, out_hw, stride, self.sigma_px),
            "pafs": hm_ops.paf_targets(kps, mask, out_hw, stride),
        }

    @staticmethod
    def _stack(outs: list[dict]) -> dict:
        return {k: np.stack([o[k] for o in outs]) for k in outs[0]}

    def _forward_whole(self, net):
        return self._stack([self._targets((0, 0), net.shape[:2])])

    def _forward_rois(self, net, offsets, n_used=None):
        import jax

        return jax.device_get(self._reduce(self._stack([self._targets(o, (self.crop, self.crop)) for o in offsets])))

    def whole(self, image):
        self._lb = self.predictor.preprocess(image)[1]
        return super().whole(image)

    def rois(self, image, centres_px):
        self._lb = self.predictor.preprocess(image)[1]
        return super().rois(image, centres_px)
