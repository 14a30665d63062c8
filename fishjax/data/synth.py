"""Synthetic datasets in the real Robotic-Fish-Pose-Dataset layout, with exact labels and identities.

    fishjax synth --out DIR --seed S [--train-images N] [--test-images N] [--train-frames N]
                  [--test-frames N] [--robots N]

writes DIR/training/{trainImages,trainVideos}.json + folders and DIR/testing/{testImages,
testVideos}.json + folders (DESIGN.md).  Still images come from many independent worlds (1-7 robots
each, several stills per world 2 s apart, each world with its own camera, light and colours); a
video is one world filmed at 25 fps.  What only a simulator knows is added to the COCO records:
`track_id` and silhouette `area` per annotation, `frame_index` and `video` per image.  Keypoints
are [x, y, v] with v = 2 when visible and v = 0 when outside the image or under another robot (the
true position is kept in x, y).  The same seed gives the same files, byte for byte.
"""

from __future__ import annotations

import functools
import json
import math
import os
from collections import deque
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from fishjax.render.camera import IMAGE_H, IMAGE_W

# This module is imported by the render worker processes: it must not import JAX at module level.
KEYPOINT_NAMES = ("head", "body", "tail")  # == fishjax.sim.kinematics.KEYPOINT_NAMES (tested)
SKELETON = ((1, 2), (2, 3))

BOX_MARGIN_PX = 4
SPLITS = (  # (folder, name, kind); the order fixes each split's random stream
    ("training", "trainImages", "images"),
    ("testing", "testImages", "images"),
    ("training", "trainVideos", "video"),
    ("testing", "testVideos", "video"),
)
CATEGORY = {
    "id": 1,
    "name": "fish",
    "supercategory": "robot",
    "keypoints": list(KEYPOINT_NAMES),
    "skeleton": [list(s) for s in SKELETON],
}


@dataclass(frozen=True)
class SynthConfig:
    """How much to write.  A count of 0 skips that split."""

    train_images: int = 800
    test_images: int = 300
    train_frames: int = 300
    test_frames: int = 200
    robots: int = 5  # robots in the videos
    image_robots: tuple[int, int] = (1, 7)  # robot count range of the still images
    stills_per_world: int = 8
    still_every_steps: int = 50  # 2 s between stills of one world
    warmup_steps: int = 100  # let robots get going before the first frame
    workers: int = 0  # render processes; 0 = one per core, 1 = render in this process

    def count(self, name: str) -> int:
        return {
            "trainImages": self.train_images,
            "testImages": self.test_images,
            "trainVideos": self.train_frames,
            "testVideos": self.test_frames,
        }[name]


# --------------------------------------------------------------------------------------------
# Simulation: many worlds in one vmapped scan, in fixed-shape chunks so JAX compiles once.
# --------------------------------------------------------------------------------------------
_CHUNK_STEPS = 50
_WORLD_BATCH = 16


def _geometry(traj, params):
    """Drawing geometry (metres) of every step of a trajectory."""
    import jax

    from fishjax.render.geometry import geometry_m
    from fishjax.sim import world

    pos, head, q = jax.vmap(lambda st: world.pose(st, params))(traj)
    return geometry_m(pos, head, q)


def _simulator(n_robots: int):
    """Jitted (init, advance) for worlds of n_robots slots; advance returns drawing geometry."""
    from fishjax.sim.behaviour import scripted_simulator

    return scripted_simulator(n_robots, _CHUNK_STEPS, _geometry)


def simulate(seed_seq: np.random.SeedSequence, n_alive: np.ndarray, n_steps: int, keep, n_robots: int):
    """Run len(n_alive) worlds for n_steps and return drawing geometry at the kept steps.

    n_alive: (worlds,) robots per world; keep(step) -> bool chooses recorded steps (0-based, after
    the step).  Returns a list over worlds of dicts {step: geometry dict of (R, k, 2) metres}.
    """
    import jax

    init, advance = _simulator(n_robots)
    n_worlds = len(n_alive)
    out = [dict() for _ in range(n_worlds)]
    key = jax.random.key(int(seed_seq.generate_state(1)[0]))
    for w0 in range(0, n_worlds, _WORLD_BATCH):
        idx = np.arange(w0, w0 + _WORLD_BATCH)
        alive = np.where(idx < n_worlds, n_alive[np.minimum(idx, n_worlds - 1)], 1).astype(np.int32)
        key, key_init = jax.random.split(key)
        s, b = init(jax.random.split(key_init, _WORLD_BATCH), alive)
        for t0 in range(0, n_steps, _CHUNK_STEPS):
            key, key_chunk = jax.random.split(key)
            s, b, geom = advance(jax.random.split(key_chunk, _WORLD_BATCH), s, b)
            steps = [t for t in range(t0, t0 + _CHUNK_STEPS) if t < n_steps and keep(t)]
            if not steps:
                continue
            geom = {k: np.asarray(v) for k, v in geom.items()}  # (worlds, chunk, R, k, 2)
            for wi, w in enumerate(idx):
                if w < n_worlds:
                    for t in steps:
                        out[w][t] = {k: v[wi, t - t0] for k, v in geom.items()}
    return out


# --------------------------------------------------------------------------------------------
# Labels from a rendered frame.
# --------------------------------------------------------------------------------------------
def silhouette(body_px, fin_px) -> tuple[int, list[float] | None]:
    """Amodal silhouette of one robot inside the image: (area px, COCO bbox with margin or None).

    body_px (P, 2), fin_px (7, 2): the robot's hull and fin as drawn (`render.scene.robot_shapes`)."""
    pts = np.concatenate([body_px, fin_px], axis=0)
    x0, y0 = np.maximum(np.floor(pts.min(0)).astype(int) - 1, 0)
    x1, y1 = np.minimum(np.ceil(pts.max(0)).astype(int) + 2, [IMAGE_W, IMAGE_H])
    if x1 <= x0 or y1 <= y0:
        return 0, None
    mask = np.zeros((y1 - y0, x1 - x0), np.uint8)
    o = np.array([x0, y0], np.float32)
    polys = [np.round((p - o) * 16).astype(np.int32) for p in (body_px, fin_px)]
    cv2.fillPoly(mask, polys, 1, cv2.LINE_8, 4)
    area = cv2.countNonZero(mask)
    if area == 0:
        return 0, None
    bx, by, bw, bh = cv2.boundingRect(mask)
    bx0 = max(x0 + bx - BOX_MARGIN_PX, 0)
    by0 = max(y0 + by - BOX_MARGIN_PX, 0)
    bx1 = min(x0 + bx + bw - 1 + BOX_MARGIN_PX, IMAGE_W - 1)
    by1 = min(y0 + by + bh - 1 + BOX_MARGIN_PX, IMAGE_H - 1)
    return area, [float(bx0), float(by0), float(bx1 - bx0 + 1), float(by1 - by0 + 1)]


def frame_annotations(geom_px, ids: np.ndarray, z_rank: np.ndarray, track_ids, style=None) -> list[dict]:
    """COCO annotations (without ids) for one frame.

    style: the scene's `RobotStyle` (the shapes the robots were drawn with); None = the prototype's.
    ids: (H, W) uint8 from `draw_robots` (k + 1 = robot k on top); z_rank[k] = drawing position of
    robot k.  A keypoint is hidden (v = 0) when it is outside the image or the pixel under it
    belongs to a robot drawn later; the snout and fork tips, thinner than a pixel, are visible on
    water.
    """
    if style is None:
        body_px, fin_px = geom_px.body, geom_px.fin
    else:
        from fishjax.render.scene import robot_shapes

        body_px, _, fin_px = robot_shapes(geom_px, style)
    anns = []
    for k in range(len(geom_px.alive)):
        if not geom_px.alive[k]:
            continue
        area, bbox = silhouette(body_px[k], fin_px[k])
        if bbox is None:
            continue
        kps = []
        for x, y in geom_px.keypoints[k]:
            xi, yi = int(round(float(x))), int(round(float(y)))
            inside = 0 <= xi < IMAGE_W and 0 <= yi < IMAGE_H
            owner = int(ids[yi, xi]) - 1 if inside else -1
            hidden = owner >= 0 and owner != k and z_rank[owner] > z_rank[k]
            v = 2 if inside and not hidden else 0
            kps += [round(float(x), 2), round(float(y), 2), v]
        anns.append(
            {
                "category_id": 1,
                "keypoints": kps,
                "num_keypoints": sum(v > 0 for v in kps[2::3]),
                "bbox": [round(b, 2) for b in bbox],
                "area": float(area),
                "iscrowd": 0,
                "segmentation": [],
                "track_id": int(track_ids[k]),
            }
        )
    return anns


def render_labelled(scene, t: int, geom_m: dict, alive, track_ids):
    """Render frame t of a scene: (image (H, W, 3) uint8 BGR, annotations list)."""
    from fishjax.render import scene as sc

    g = sc.to_pixels(geom_m, scene.camera, alive)
    img = sc.water(scene, t)
    ids = sc.draw_robots(img, scene, g)
    img = sc.finish(img, scene, t)
    z_rank = np.argsort(scene.z_order)
    return img, frame_annotations(g, ids, z_rank, track_ids, scene.style)


# --------------------------------------------------------------------------------------------
# Writing a split.
# --------------------------------------------------------------------------------------------
@dataclass
class _Task:
    """Frames that share one scene, rendered by one worker: the unit of parallel work."""

    scene_seed: int  # the worker builds the scene from it (in parallel, and nothing big to send)
    n_robots: int
    frames: list  # [(index in split, t, geom, alive, track_ids, video, frame_index)]


@functools.lru_cache(maxsize=2)
def _scene(seed: int, n_robots: int):
    from fishjax.render.scene import make_scene

    return make_scene(np.random.default_rng(seed), n_robots)


def _render_task(img_dir: Path, task: _Task) -> list:
    """Worker: render and write a task's frames; returns [(image record, annotations)]."""
    scene = _scene(task.scene_seed, task.n_robots)
    out = []
    for i, t, geom, alive, track_ids, video, frame_index in task.frames:
        img, anns = render_labelled(scene, t, geom, alive, track_ids)
        file_name = f"{i + 1:06d}.jpg"
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, scene.jpeg_quality])
        (img_dir / file_name).write_bytes(buf.tobytes())
        out.append(
            (
                {
                    "id": i + 1,
                    "file_name": file_name,
                    "width": IMAGE_W,
                    "height": IMAGE_H,
                    "frame_index": int(frame_index),
                    "video": video,
                },
                anns,
            )
        )
    return out


def _tasks_images(seed_seq, n_images, cfg: SynthConfig, n_robots: int):
    """One task per world: its scene and its stills, 2 s apart."""
    rng = np.random.default_rng(seed_seq.spawn(1)[0])
    n_worlds = math.ceil(n_images / cfg.stills_per_world)
    lo, hi = cfg.image_robots
    n_alive = rng.integers(lo, hi + 1, n_worlds)
    scene_seeds = rng.integers(0, 2**63 - 1, n_worlds)
    stills = [cfg.warmup_steps + i * cfg.still_every_steps for i in range(cfg.stills_per_world)]
    sim = simulate(seed_seq.spawn(1)[0], n_alive, stills[-1] + 1, lambda t: t in stills, n_robots)
    index = 0
    for w in range(n_worlds):
        alive = np.arange(n_robots) < n_alive[w]
        frames = []
        for t in stills[: n_images - index]:
            frames.append((index, t, sim[w][t], alive, np.arange(n_robots), f"world{w:04d}", t))
            index += 1
        yield _Task(int(scene_seeds[w]), n_robots, frames)


def _tasks_video(seed_seq, n_frames, cfg: SynthConfig, name: str, n_robots: int, chunk: int = 25):
    """One world filmed for n_frames; tasks are chunks of consecutive frames sharing the scene."""
    rng = np.random.default_rng(seed_seq.spawn(1)[0])
    n_steps = cfg.warmup_steps + n_frames
    keep = lambda t: t >= cfg.warmup_steps  # noqa: E731
    sim = simulate(seed_seq.spawn(1)[0], np.array([cfg.robots]), n_steps, keep, n_robots)[0]
    scene_seed = int(rng.integers(0, 2**63 - 1))
    alive = np.arange(n_robots) < cfg.robots
    for i0 in range(0, n_frames, chunk):
        frames = [
            (i, cfg.warmup_steps + i, sim[cfg.warmup_steps + i], alive, np.arange(n_robots), name, i)
            for i in range(i0, min(i0 + chunk, n_frames))
        ]
        yield _Task(scene_seed, n_robots, frames)


class _Inline:
    """A stand-in for an executor that runs tasks in the calling thread (workers=1)."""

    def submit(self, fn, *args):
        from concurrent.futures import Future

        f = Future()
        f.set_result(fn(*args))
        return f

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


def render_pool(workers: int):
    """Render workers: processes, since drawing is part Python and threads would share one GIL.

    Spawned (not forked): the parent runs JAX, whose threads make fork unsafe.  A worker imports
    numpy and OpenCV only.
    """
    if workers <= 1:
        return _Inline()
    import multiprocessing

    return ProcessPoolExecutor(
        max_workers=workers, mp_context=multiprocessing.get_context("spawn"), initializer=_worker_init
    )


def _worker_init():
    # One OpenCV thread per worker: the workers already fill the cores, more threads only contend.
    cv2.setNumThreads(1)


def write_split(out_dir: Path, folder: str, name: str, tasks, pool, in_flight: int, progress=None) -> Path:
    """Render tasks on the pool, in order, and write the split's json."""
    img_dir = out_dir / folder / name
    img_dir.mkdir(parents=True, exist_ok=True)
    images, annotations = [], []

    def collect(future):
        for image, anns in future.result():
            images.append(image)
            for a in anns:
                annotations.append({"id": len(annotations) + 1, "image_id": image["id"], **a})
            if progress is not None:
                progress.update(1)

    # A bounded queue of tasks in flight: results come back in order.
    pending = deque()
    for task in tasks:
        pending.append(pool.submit(_render_task, img_dir, task))
        if len(pending) >= in_flight:
            collect(pending.popleft())
    while pending:
        collect(pending.popleft())
    coco = {
        "info": {"description": f"fishjax synthetic {name}", "version": "1"},
        "images": images,
        "annotations": annotations,
        "categories": [CATEGORY],
    }
    json_path = out_dir / folder / f"{name}.json"
    json_path.write_text(json.dumps(coco, separators=(",", ":")))
    return json_path


def write_dataset(out_dir, seed: int, cfg: SynthConfig = SynthConfig(), progress: bool = True) -> dict:
    """Write every split with a non-zero count; returns {split name: json path}."""
    from tqdm import tqdm

    if cfg.robots < 1 and (cfg.train_frames or cfg.test_frames):
        raise ValueError(f"--robots must be >= 1 for videos, got {cfg.robots}")
    if cfg.robots > 10:
        raise ValueError(f"--robots must be <= 10 (a 3 x 2 m pool), got {cfg.robots}")
    out_dir = Path(out_dir)
    n_robots = max(cfg.image_robots[1], cfg.robots)
    workers = cfg.workers or os.cpu_count() or 1
    total = sum(cfg.count(name) for _, name, _ in SPLITS)
    written = {}
    root = np.random.SeedSequence(seed)
    streams = root.spawn(len(SPLITS))
    with tqdm(total=total, unit="frame", desc="synth", disable=not progress) as bar, render_pool(workers) as pool:
        for (folder, name, kind), ss in zip(SPLITS, streams):
            n = cfg.count(name)
            if n <= 0:
                continue
            bar.set_postfix_str(name)
            # (Simulating the next split in a thread while this one renders was measured: no gain on
            # 2 cores, which the render workers already fill.)
            tasks = (
                _tasks_images(ss, n, cfg, n_robots) if kind == "images" else _tasks_video(ss, n, cfg, name, n_robots)
            )
            written[name] = write_split(out_dir, folder, name, tasks, pool, 2 * workers, bar)
    return written
