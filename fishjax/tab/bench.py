"""`fishjax bench tab`: what one 752x480 camera frame costs through TAB on this machine.

Stages, each timed per frame on JPEG frames of a synthetic video (5 robots, drawn here with a
fixed seed, so no dataset is needed):

    decode   cv2.imdecode of the JPEG bytes                -> (480, 752, 3) uint8 BGR
    resize   letterbox to the network input (416x288)       -> uint8
    network  the jitted TAB forward pass, batch 1 (2 with --flip: the frame and its mirror), results on the host
    parse    boxes + NMS, keypoint peaks, PAF grouping       -> robots in native px

`tab_full_ms` is the median over frames of the sum of the stages, after warm-up; the network's
trace + compile time is reported apart as `compile_s` (the persistent XLA cache makes a second
run compile faster; FISHJAX_CACHE=off turns it off).  Other jobs on the machine stretch wall
times: `load_avg_1min` is printed beside the figures.
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

import numpy as np


def synthetic_jpegs(n: int = 20, seed: int = 9090) -> list[bytes]:
    """n JPEG frames (bytes) of a synthetic 5-robot video."""
    from fishjax.data.synth import SynthConfig, write_dataset

    with tempfile.TemporaryDirectory() as tmp:
        write_dataset(
            tmp,
            seed,
            SynthConfig(train_images=0, test_images=0, train_frames=0, test_frames=n, workers=1),
            progress=False,
        )
        files = sorted((Path(tmp) / "testing" / "testVideos").glob("*.jpg"))
        return [f.read_bytes() for f in files]


def bench_tab(
    weights=None,
    n_frames: int = 20,
    reps: int = 3,
    frames: list[bytes] | None = None,
    flip: bool = False,
    robot_length: float | None = None,
    refine=False,
) -> dict:
    """Median ms per frame of each stage and of their sum; compile time apart.

    weights: a TAB weights file or training workdir (default: the bundled model).
    Every frame is run `reps` times (after one warm-up pass over all frames).  flip: with flip
    averaging (`fishjax.tab.flip`), the frame and its mirror in one batch of 2.  robot_length: at the
    input size `fishjax predict --robot-length` would use for robots that long in 752x480 frames.
    refine: with the keypoint refiner (`fishjax predict --refine`; True: the bundled one).
    """
    import cv2
    import jax

    from fishjax.tab.predict import Predictor

    predictor = Predictor.from_file(weights, flip=flip, robot_length=robot_length, refine=refine)
    frames = frames or synthetic_jpegs(n_frames)
    h, w = predictor.model_cfg.input_hw
    t0 = time.perf_counter()
    compiled = jax.jit(predictor._forward).lower(predictor.variables, np.zeros((1, h, w, 3), np.uint8)).compile()
    compile_s = time.perf_counter() - t0

    def one(jpeg: bytes) -> tuple[dict, int]:
        t = [time.perf_counter()]
        img = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
        t.append(time.perf_counter())
        x, lb = predictor.preprocess(img)
        t.append(time.perf_counter())
        out = jax.device_get(compiled(predictor.variables, x[None]))
        t.append(time.perf_counter())
        robots = predictor.parse(out, 0, lb)
        t.append(time.perf_counter())
        if predictor.refiner is not None:
            robots = predictor.refiner(img, robots)
            t.append(time.perf_counter())
        ms = 1e3 * np.diff(t)
        return dict(zip(("decode", "resize", "network", "parse", "refine"), ms)), len(robots)

    for jpeg in frames:  # warm-up: first-call allocations, parsing code paths
        one(jpeg)
    rows, found = [], []
    for _ in range(reps):
        for jpeg in frames:
            r, n = one(jpeg)
            rows.append(r)
            found.append(n)
    med = {f"{k}_ms": round(float(np.median([r[k] for r in rows])), 2) for k in rows[0]}
    full = [sum(r.values()) for r in rows]
    return {
        "tab_full_ms": round(float(np.median(full)), 2),
        "tab_full_ms_p90": round(float(np.percentile(full, 90)), 2),
        **med,
        "fps": round(1e3 / float(np.median(full)), 1),
        "compile_s": round(compile_s, 2),
        "frames": len(frames),
        "reps": reps,
        "robots_found_median": float(np.median(found)),
        "backbone": predictor.model_cfg.backbone,
        "flip": flip,
        "refine": bool(refine),
        "input_hw": list(predictor.model_cfg.input_hw),
        "devices": len(jax.devices()),
        "cpu_count": os.cpu_count(),
        "load_avg_1min": round(os.getloadavg()[0], 2),
    }


def format_bench(r: dict) -> str:
    flip = ", flip-averaged: batch 2" if r.get("flip") else ""
    refine = f" + refine {r['refine_ms']:.1f}" if r.get("refine") else ""
    return (
        f"TAB ({r['backbone']}, input {r['input_hw'][1]}x{r['input_hw'][0]}{flip}) per 752x480 frame, median of "
        f"{r['frames']} frames x {r['reps']}: {r['tab_full_ms']:.1f} ms ({r['fps']:.1f} fps) = decode "
        f"{r['decode_ms']:.1f} + resize {r['resize_ms']:.1f} + network {r['network_ms']:.1f} + parse "
        f"{r['parse_ms']:.1f}{refine} ms; compile {r['compile_s']:.1f} s; load average {r['load_avg_1min']}"
    )
