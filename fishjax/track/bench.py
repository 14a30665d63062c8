"""`fishjax bench track`: the tracking loop's speed on a 200-frame, 5-robot synthetic video.

    fishjax bench track --json          # bundled TAB weights, IOL T=30 (stream), exactly-N mode

The video (seed 101, a seed no training set uses) is rendered once into ~/.cache/fishjax/ (about
10 s) unless --data gives a dataset root.  Compile time (TAB whole frame, TAB ROI batch, IOL step)
is measured apart; the loop then runs over every frame, reading and decoding the JPEGs as
`fishjax track` does, and the first `warmup` frames are left out of the medians.  Reported:
per-frame median ms of decode (+ letterbox), TAB whole frame (over frames that took that path),
TAB ROI batch (over ROI frames), parsing, IOL (the loop's wait for it: its compute overlaps the next
frame's decoding; `iol_step_ms` is one step alone, awaited), association, the median per-frame total
(pipeline_ms, all frames, whichever path) and its rate, the median wall time per frame of the whole
loop (loop_ms: reading, CSV writing included), plus the tracking scores on that video (reversed
headings included: `fishjax.track.evaluate.heading_swaps`).  A minute of 8 robots:

    fishjax bench track --frames 1500 --robots 8
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

import numpy as np


def bench_video(frames: int = 200, robots: int = 5, seed: int = 101, root=None, progress: bool = False) -> Path:
    """testVideos.json of a synthetic video (rendered into the cache the first time)."""
    from fishjax.data.synth import SynthConfig, write_dataset

    root = (
        Path(root)
        if root
        else Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache"))
        / "fishjax"
        / f"bench_track_s{seed}_r{robots}_f{frames}"
    )
    json_path = root / "testing" / "testVideos.json"
    if not json_path.is_file():
        cfg = SynthConfig(train_images=0, test_images=0, train_frames=0, test_frames=frames, robots=robots)
        write_dataset(root, seed, cfg, progress=progress)
    return json_path


def _median_ms(values) -> float | None:
    values = list(values)
    return round(1e3 * float(np.median(values)), 3) if values else None


def bench_track(
    checkpoint=None,
    data=None,
    frames: int = 200,
    robots: int = 5,
    seed: int = 101,
    iol: str = "iol_t30",
    exactly_n: bool = True,
    warmup: int = 10,
    progress: bool = False,
    cfg=None,
) -> dict:
    """Time the loop (module docstring) -> one flat dict (ms, fps, s, scores)."""
    from fishjax.data.coco import find_split
    from fishjax.track.evaluate import evaluate_tracks
    from fishjax.track.pipeline import build_tracker, track_source
    from fishjax.track.tracker import TrackerConfig

    gt = find_split(data, "testVideos") if data else bench_video(frames, robots, seed, progress=progress)
    cfg = cfg or TrackerConfig(robots=robots if exactly_n else None)
    tracker = build_tracker(checkpoint, iol=iol, cfg=cfg)
    t0 = time.perf_counter()
    compile_s = tracker.detector.compile()
    t1 = time.perf_counter()
    state = tracker.iol.init(tracker.capacity)
    obs = np.zeros((tracker.capacity, 3, 2), np.float32)
    _, (mean, _) = tracker.iol.step(state, obs, np.ones((tracker.capacity, 3), bool))
    np.asarray(mean)
    compile_s["iol_s"] = time.perf_counter() - t1
    # the IOL step on its own, awaited (in the loop its compute overlaps the next frame's decoding)
    steps = []
    for _ in range(30):
        t = time.perf_counter()
        state, (mean, cov) = tracker.iol.step(state, obs, np.ones((tracker.capacity, 3), bool))
        np.asarray(mean), np.asarray(cov)
        steps.append(time.perf_counter() - t)
    compile_s["total_s"] = time.perf_counter() - t0
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "tracks.csv"
        summary = track_source(gt, out, tracker, progress=progress, max_frames=frames, keep_times=True)
        scores = evaluate_tracks(gt, out)
    per = summary["per_frame"][warmup:]
    paths = [p for _, p in summary["paths"]][warmup:]
    total = [
        t.get("decode", 0)
        + t.get("prepare", 0)
        + t.get("tab_frame", 0)
        + t.get("tab_roi", 0)
        + t.get("parse", 0)
        + t.get("refine", 0)
        + t.get("iol", 0)
        + t.get("assoc", 0)
        for t in per
    ]
    roi = [t for t, p in zip(per, paths) if p == "roi"]
    full = [t for t, p in zip(per, paths) if p == "full"]
    pipeline_ms = _median_ms(total)
    out = {
        "frames": len(per) + warmup,
        "timed_frames": len(per),
        "robots": robots,
        "seed": seed,
        "mode": "exactly-N" if cfg.robots else "N unknown",
        "iol": iol,
        "roi_slots": tracker.detector.slots,
        "crop_net_px": tracker.detector.crop,
        "pipeline_ms": pipeline_ms,
        "pipeline_fps": round(1e3 / pipeline_ms, 2) if pipeline_ms else None,
        "loop_ms": _median_ms(t["loop"] for t in per),
        "decode_ms": _median_ms(t.get("decode", 0) + t.get("prepare", 0) for t in per),
        "letterbox_ms": _median_ms(t.get("prepare", 0) for t in per),
        "tab_frame_ms": _median_ms(t["tab_frame"] for t in full),
        "roi_ms": _median_ms(t["tab_roi"] for t in roi),
        "parse_ms": _median_ms(t.get("parse", 0) for t in per),
        "parse_roi_ms": _median_ms(t.get("parse", 0) for t in roi),
        "parse_full_ms": _median_ms(t.get("parse", 0) for t in full),
        "refine_ms": _median_ms(t.get("refine", 0) for t in per),
        "iol_ms": _median_ms(t["iol"] for t in per),
        "iol_step_ms": _median_ms(steps[5:]),
        "assoc_ms": _median_ms(t["assoc"] for t in per),
        "roi_frame_ms": _median_ms(tt for tt, p in zip(total, paths) if p == "roi"),
        "full_frame_ms": _median_ms(tt for tt, p in zip(total, paths) if p == "full"),
        "mean_ms": round(1e3 * float(np.mean(total)), 3) if total else None,
        "roi_share": summary["roi_share"],
        "compile_s": {k: round(v, 2) for k, v in compile_s.items()},
        "mota": round(scores["mota"], 4),
        "idf1": round(scores["idf1"], 4),
        "id_switches": scores["id_switches"],
        "rmse_head": round(scores["rmse_head"], 3),
        "rmse_body": round(scores["rmse_body"], 3),
        "rmse_tail": round(scores["rmse_tail"], 3),
        "swapped_rows": scores["swapped_rows"],
        "swapped_share": round(scores["swapped_share"], 5),
        "longest_swapped_run": scores["longest_swapped_run"],
        "swapped_rows_after_1s": scores["swapped_rows_after_1s"],
        "cpu_count": os.cpu_count(),
        "load_avg_1min": round(os.getloadavg()[0], 2),
    }
    return out


def format_bench(r: dict) -> str:
    return "\n".join(
        [
            f"{r['timed_frames']} frames timed ({r['robots']} robots, {r['mode']}, {r['roi_slots']} ROI slots of "
            f"{r['crop_net_px']} net px, {100 * r['roi_share']:.1f} % ROI frames)",
            f"pipeline {r['pipeline_ms']:.1f} ms per frame median = {r['pipeline_fps']:.1f} fps "
            f"(ROI frames {r['roi_frame_ms']}, whole frames {r['full_frame_ms']} ms)",
            f"  decode {r['decode_ms']}  TAB whole frame {r['tab_frame_ms']}  TAB ROI batch {r['roi_ms']}  "
            f"parsing {r['parse_ms']}  IOL {r['iol_ms']} (step alone {r['iol_step_ms']})  association {r['assoc_ms']} (ms)",
            f"compile {r['compile_s']}",
            f"MOTA {r['mota']}  IDF1 {r['idf1']}  ID switches {r['id_switches']}  RMSE head/body/tail "
            f"{r['rmse_head']}/{r['rmse_body']}/{r['rmse_tail']} px; load average {r['load_avg_1min']}",
            f"reversed headings: {r['swapped_rows']} rows ({100 * r['swapped_share']:.2f} %), longest run "
            f"{r['longest_swapped_run']} frames, {r['swapped_rows_after_1s']} after a track's first second",
        ]
    )
