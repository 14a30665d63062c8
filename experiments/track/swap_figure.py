"""A figure per swapped run: how a track came to report its head at the robot's tail.

    python experiments/track/swap_figure.py --gt data/track/long8_s302/testing/testVideos.json --robots 8 \
        --eval experiments/track/results/eval_long8_s302.json --out docs/swaps_long8_s302.jpg --runs 3 --before 8 --panels 10

Runs the tracker again over the video (the bundled weights, or --checkpoint) up to the last frame
needed, recording each frame's detections (TAB's parts, before the tracker's choices), its output
and the counters the tracker moved.  For each swapped run of the eval file (`fishjax eval track
--json`: `swapped_runs`, the longest --runs of them) it draws one row of zoomed crops around the
track, from --before frames ahead of the run's first swapped frame on: every labelled robot (white
midline, red head dot), TAB's detections (head cyan, tail magenta, line grey), the swapped track's
output (yellow midline, a yellow ring at its head), and under each crop the frame, the path (ROI or
whole frame) and the counters that moved (flip = a detection taken the other way round; turn = the
track itself turned by the heading vote; merge, lost).  Also writes the rows' data as JSON beside the
figure.  ~1 min for 1200 frames here.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import cv2
import numpy as np

CROP, ZOOM = 120, 2  # native px around the track, and the drawing scale
EVENTS = {"flips_corrected": "flip", "track_flips": "turn", "merge_events": "merge", "lost_events": "lost"}


def record(gt: str, frames: set[int], checkpoint=None, robots=None) -> dict:
    """frame -> {path, dets (D, 3, 3), ids, kps (M, 3, 3), events} for each frame in `frames`."""
    from fishjax.track.pipeline import build_tracker
    from fishjax.track.sources import open_source
    from fishjax.track.tracker import TrackerConfig

    tracker = build_tracker(checkpoint, cfg=TrackerConfig(robots=robots))
    det_of = {}
    for name in ("whole", "rois"):
        fn = getattr(tracker.detector, name)

        def wrapped(*a, _fn=fn, **k):
            det_of["last"] = d = _fn(*a, **k)
            return d

        setattr(tracker.detector, name, wrapped)
    out, last = {}, max(frames)
    for frame in open_source(gt, max_frames=last + 1):
        before = dict(tracker.stats)
        res = tracker.step(frame.image, frame.index, frame.file_name)
        if frame.index in frames:
            moved = {v: tracker.stats[k] - before[k] for k, v in EVENTS.items() if tracker.stats[k] != before[k]}
            out[frame.index] = dict(
                path=res.path,
                dets=np.round(np.asarray(det_of["last"].kps, float), 2).tolist(),
                ids=res.track_ids.tolist(),
                kps=np.round(np.asarray(res.kps, float), 2).tolist(),
                events=moved,
                image=frame.image,
            )
    return out


def labels_by_frame(gt: str) -> dict[int, np.ndarray]:
    """frame index (playback order, as the tracker numbers frames) -> (R, 3, 3) labelled keypoints."""
    from fishjax.data.coco import load_coco, video_frames

    return {i: np.asarray(s.keypoints, float) for i, s in enumerate(video_frames(load_coco(gt)))}


def panel(rec: dict, labels: np.ndarray, track: int, centre: np.ndarray, frame: int) -> np.ndarray:
    """One zoomed crop (CROP*ZOOM square, with a caption band)."""
    x0, y0 = (centre - CROP / 2).astype(int)
    big = cv2.copyMakeBorder(rec["image"], CROP, CROP, CROP, CROP, cv2.BORDER_CONSTANT)
    img = cv2.resize(big[y0 + CROP : y0 + 2 * CROP, x0 + CROP : x0 + 2 * CROP], None, fx=ZOOM, fy=ZOOM)

    def p(xy):
        return tuple(int(round(v)) for v in ((np.asarray(xy) - [x0, y0]) * ZOOM))

    for g in labels:
        cv2.polylines(img, [np.array([p(q[:2]) for q in g])], False, (255, 255, 255), 1, cv2.LINE_AA)
        cv2.circle(img, p(g[0, :2]), 4, (0, 0, 255), -1, cv2.LINE_AA)
    for d in np.asarray(rec["dets"]):
        cv2.polylines(img, [np.array([p(q[:2]) for q in d])], False, (160, 160, 160), 1, cv2.LINE_AA)
        cv2.drawMarker(img, p(d[0, :2]), (255, 255, 0), cv2.MARKER_CROSS, 9, 2)
        cv2.drawMarker(img, p(d[2, :2]), (255, 0, 255), cv2.MARKER_CROSS, 9, 2)
    if track in rec["ids"]:
        k = np.asarray(rec["kps"])[rec["ids"].index(track)]
        cv2.polylines(img, [np.array([p(q[:2]) for q in k])], False, (0, 255, 255), 2, cv2.LINE_AA)
        cv2.circle(img, p(k[0, :2]), 7, (0, 255, 255), 2, cv2.LINE_AA)
    band = np.zeros((34, img.shape[1], 3), np.uint8)
    cv2.putText(band, f"{frame} {rec['path']}", (4, 13), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (255, 255, 255), 1)
    ev = " ".join(f"{k}{'' if v == 1 else v}" for k, v in rec["events"].items())
    cv2.putText(band, ev, (4, 29), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (0, 255, 255), 1)
    return np.vstack([img, band])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--gt", required=True)
    ap.add_argument("--eval", required=True, help="`fishjax eval track --json` output with swapped_runs")
    ap.add_argument("--out", required=True)
    ap.add_argument("--checkpoint", default=None)
    ap.add_argument("--robots", type=int, default=None)
    ap.add_argument("--runs", type=int, default=3, help="the longest this many runs")
    ap.add_argument("--before", type=int, default=6)
    ap.add_argument("--panels", type=int, default=8)
    ap.add_argument("--every", type=int, default=2, help="frames between panels")
    args = ap.parse_args()
    from fishjax.runtime import enable_compilation_cache

    enable_compilation_cache()
    runs = sorted(json.loads(Path(args.eval).read_text())["swapped_runs"], key=lambda r: r[1] - r[2])[: args.runs]
    if not runs:
        print("no swapped runs")
        return 0
    wanted = {a for _, a, _ in runs} | {
        max(a - args.before, 0) + i * args.every for _, a, _ in runs for i in range(args.panels)
    }
    recs = record(args.gt, wanted, args.checkpoint, args.robots)
    labels = labels_by_frame(args.gt)
    rows, data = [], []
    for tid, a, b in runs:
        frames = [max(a - args.before, 0) + i * args.every for i in range(args.panels)]
        at = recs[a]
        centre = np.asarray(at["kps"])[at["ids"].index(tid), 1, :2] if tid in at["ids"] else np.array([376, 240])
        rows.append(np.hstack([panel(recs[f], labels.get(f, np.zeros((0, 3, 3))), tid, centre, f) for f in frames]))
        data.append(
            dict(
                track=tid,
                first=a,
                last=b,
                frames={f: {k: v for k, v in recs[f].items() if k != "image"} for f in frames},
            )
        )
        print(f"track {tid}: swapped frames {a}-{b} ({b - a + 1})")
    sep = np.full((6, rows[0].shape[1], 3), 80, np.uint8)
    fig = np.vstack([r for row in rows for r in (row, sep)][:-1])
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(args.out, fig, [cv2.IMWRITE_JPEG_QUALITY, 88])
    Path(args.out).with_suffix(".json").write_text(json.dumps(data, indent=1))
    print(f"figure -> {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
