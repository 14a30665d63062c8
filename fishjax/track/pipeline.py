"""`fishjax track` as a library call: source -> tracker -> tracks.csv (+ summary json, + overlay mp4).

    tracker = build_tracker(checkpoint=None, robots=5)
    summary = track_source("testing/testVideos.json", "tracks.csv", tracker, render="overlay.mp4")

tracks.csv: one row per robot tracked in a frame, columns `CSV_COLUMNS`, native px, frame = 0-based
position in the source; a robot hidden for a moment is written at its IOL prediction with score 0,
and a part TAB did not find at its prediction, or completed from the body when it stays unseen.  Beside it,
`<stem>.summary.json`: the counts (frames, skipped and why, ROI share, identities, flips) and the
path ("full" / "roi") of every frame, which `fishjax eval track` reads for the ROI share.
"""

from __future__ import annotations

import contextlib
import csv
import json
import signal
import sys
import threading
import time
from pathlib import Path

import numpy as np

CSV_COLUMNS = ["frame", "file_name", "track_id", "head_x", "head_y", "body_x", "body_y", "tail_x", "tail_y", "score"]
STAGES = ("decode", "prepare", "tab_frame", "tab_roi", "parse", "refine", "iol", "assoc")


class TrackingInterrupted(KeyboardInterrupt):
    """Ctrl-C during `track_source`, raised after the csv, the overlay and the summary of the
    frames tracked so far were written; `.summary` is that summary."""

    def __init__(self, summary: dict):
        super().__init__(f"stopped after {summary['frames']} frames; their tracks and summary are written")
        self.summary = summary


def summary_path(tracks_csv) -> Path:
    p = Path(tracks_csv)
    return p.with_name(p.stem + ".summary.json")


def build_tracker(
    checkpoint=None,
    iol: str = "iol_t30",
    cfg=None,
    detector=None,
    robot_length: float | None = None,
    frame_wh: tuple[int, int] = (752, 480),
    refine=False,
):
    """A Tracker with TAB weights `checkpoint` (None = bundled) and IOL weights `iol` (a bundled
    name, a file, or "kalman").  robot_length: the robots' head-body-tail length in px of frames of
    size frame_wh, when they look larger or smaller than ours (`tab.predict.at_robot_length`): TAB's
    input is resized so they look as trained, and the tracker's px figures follow them.  refine:
    the keypoint refiner on every detection (False, True for the bundled one, or a file)."""
    from fishjax.iol.predictor import KalmanPredictor, load_predictor
    from fishjax.track.detector import TABDetector
    from fishjax.track.tracker import FusedIOL, Tracker, TrackerConfig

    cfg = cfg or TrackerConfig()
    if detector is None:
        from fishjax.tab.predict import Predictor

        detector = TABDetector(
            Predictor.from_file(checkpoint, robot_length=robot_length, frame_wh=frame_wh, refine=refine),
            slots=cfg.robots or cfg.max_tracks,
            crop=cfg.crop,
        )
    predictor = KalmanPredictor() if iol == "kalman" else load_predictor(iol, mode="stream")
    return Tracker(detector, FusedIOL(predictor), cfg)


def _row(frame: int, name: str, tid: int, kp: np.ndarray, score: float) -> list:
    xy = [f"{v:.2f}" for v in kp[:, :2].reshape(-1)]
    return [frame, name, tid, *xy, f"{score:.4f}"]


def track_source(
    source,
    out_csv,
    tracker,
    render=None,
    progress: bool = True,
    max_frames: int | None = None,
    keep_times: bool = False,
    video: str | None = None,
) -> dict:
    """Track every frame of `source` (a path / camera index, or a FrameSource) into `out_csv`.

    Returns the summary (also written to `<stem>.summary.json`): frames, skipped, roi_share,
    identities, per-stage median ms, fps; with keep_times the per-frame stage seconds too.
    Stopped early (Ctrl-C: the way a camera run ends), it still closes the csv and the overlay
    and writes the summary of the frames tracked, with "interrupted": true, then re-raises.
    `video` picks one video of a COCO json that holds several.
    """
    from fishjax.runtime import stop_requested
    from fishjax.track.sources import FrameSource, open_source
    from fishjax.training.metrics import progress as progress_bar

    src = source if isinstance(source, FrameSource) else open_source(source, max_frames=max_frames, video=video)
    out_csv = Path(out_csv)
    out_csv.parent.mkdir(parents=True, exist_ok=True)
    renderer = None
    paths, per_frame = [], []
    bar = progress_bar(src.total or 0, 0, "track", unit="frame", disable=not progress)
    t_start = time.perf_counter()
    n_rows, no_robot = 0, 0
    stats = tracker.summary()  # the counts of the frames written so far (a frame cut short is not one)
    interrupted = False
    with out_csv.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(CSV_COLUMNS)
        t_loop = time.perf_counter()
        try:
            for frame in src:
                if stop_requested():  # a Ctrl-C Python dropped (it landed in a gc callback) still stops
                    raise KeyboardInterrupt
                res = tracker.step(frame.image, frame.index, frame.file_name)
                rows = [
                    _row(frame.index, frame.file_name, int(tid), kp, float(sc))
                    for tid, kp, sc in zip(res.track_ids, res.kps, res.scores)
                ]
                with _deferred_sigint():  # a frame is written whole, with its counts, or not at all
                    writer.writerows(rows)
                    n_rows += len(rows)
                    no_robot += int(not any(sc > 0 for sc in res.scores))
                    times = dict(res.times)
                    times["decode"] = frame.decode_s
                    now = time.perf_counter()
                    times["loop"] = (
                        now - t_loop
                    )  # wall time since the previous frame's end: reading and writing included
                    t_loop = now
                    per_frame.append(times)
                    paths.append([frame.index, res.path])
                    stats = tracker.summary()
                if render:
                    if renderer is None:
                        from fishjax.track.render import OverlayWriter

                        renderer = OverlayWriter(
                            render, (frame.image.shape[1], frame.image.shape[0]), fps=src.fps or 25.0
                        )
                    renderer.write(frame.image, res)
                if progress:
                    bar.update(1)
                    bar.set_postfix_str(f"{res.path} {len(res.track_ids)} robots")
        except KeyboardInterrupt:
            interrupted = True
    with _deferred_sigint(
        reraise=False
    ) as late:  # Ctrl-C while the files are closed and written: they are still written
        summary = _finish(src, out_csv, stats, paths, per_frame, n_rows, no_robot, bar, renderer, t_start, interrupted)
    if interrupted or late:
        summary["interrupted"] = True
        summary_path(out_csv).write_text(json.dumps(summary))
        raise TrackingInterrupted(summary)
    if keep_times:
        summary["per_frame"] = per_frame
    return summary


def _finish(src, out_csv, stats, paths, per_frame, n_rows, no_robot, bar, renderer, t_start, interrupted) -> dict:
    """Close the bar and the overlay, write `<stem>.summary.json` and return the summary: the
    counts of the frames written (`stats`: the tracker's after the last of them)."""
    bar.close()
    if renderer is not None:
        renderer.close()
    wall_s = time.perf_counter() - t_start
    skips = src.skips
    summary = {
        "source": str(src.name),
        "frames": stats["frames"],
        "rows": n_rows,
        "frames_without_robots": no_robot,
        "colourless_frames": len(src.colourless),
        "skipped": len(src.skipped),
        "skipped_reasons": skips.counts()["image_reasons"],
        "skipped_frames": [[i, n, r] for i, n, r in src.skipped[:100]],
        "other_files": len(src.others),
        **{k: v for k, v in stats.items() if k != "frames"},
        "median_ms": stage_medians(per_frame),
        "wall_s": round(wall_s, 2),
        "fps_wall": round(stats["frames"] / max(wall_s, 1e-9), 2),
        "paths": paths,
    }
    if interrupted:
        summary["interrupted"] = True
    summary_path(out_csv).write_text(json.dumps(summary))
    return summary


@contextlib.contextmanager
def _deferred_sigint(reraise: bool = True):
    """Hold a Ctrl-C (SIGINT) until the block is done, then raise KeyboardInterrupt (reraise) or
    not; yields a list that is non-empty after the block if one came.  Outside the main thread (no
    signal handlers there) it holds nothing."""
    got: list = []
    if threading.current_thread() is not threading.main_thread():
        yield got
        return
    previous = signal.signal(signal.SIGINT, lambda *_: got.append(True))
    try:
        yield got
    finally:
        signal.signal(signal.SIGINT, previous)
    if got and reraise:
        raise KeyboardInterrupt


def stage_medians(per_frame: list[dict]) -> dict:
    """Median ms per stage over frames (a stage absent from a frame counts 0 there) + the median
    of the frames' totals."""
    if not per_frame:
        return {}
    out = {}
    for s in STAGES:
        out[s] = round(1e3 * float(np.median([t.get(s, 0.0) for t in per_frame])), 3)
    out["total"] = round(1e3 * float(np.median([sum(t.get(s, 0.0) for s in STAGES) for t in per_frame])), 3)
    return out


def format_summary(summary: dict, out_csv) -> str:
    m = summary.get("median_ms", {})
    lines = [
        f"{summary['frames']} frames tracked ({summary['full_frames']} whole, {summary['roi_frames']} ROI: "
        f"{100 * summary['roi_share']:.1f} % ROI), {summary['identities']} identities, {summary['rows']} rows "
        f"-> {out_csv}",
        f"skipped {summary['skipped']} frames"
        + (f": {summary['skipped_reasons']}" if summary["skipped"] else "")
        + (f"; {summary['other_files']} other files (not images)" if summary.get("other_files") else ""),
        f"head/tail flips corrected {summary['flips_corrected']}, rejected {summary['flips_rejected']}; "
        f"lost {summary['lost_events']} times, reacquired {summary['reacquired']}",
    ]
    if summary.get("frames_without_robots"):
        lines.append(
            f"{summary['frames_without_robots']} of the {summary['frames']} frames without any robot seen"
            + (
                f" ({summary['colourless_frames']} without colour, or blank)"
                if summary.get("colourless_frames")
                else ""
            )
        )
    if m:
        lines.append(
            f"median ms per frame {m['total']:.1f} ({', '.join(f'{k} {v:.1f}' for k, v in m.items() if k != 'total')}); "
            f"{summary['fps_wall']:.1f} frames/s wall (compile included)"
        )
    else:
        lines.append("no frame tracked, so no times")
    return "\n".join(lines)


def main_print(summary: dict, out_csv) -> None:
    print(format_summary(summary, out_csv), file=sys.stdout)
