"""The live tracking loop: the newest frame of a stream -> the tracker -> poses, published and recorded.

    for poses in fishjax.live("http://127.0.0.1:8080/stream.mjpg", robots=3, calib="default"):
        poses.robots        # [{"id", "head", "body", "tail", "heading_rad", "score", "pool_m"?}, ...]
        poses.latency_ms    # capture -> this poses object, ms

`LiveTracker(source, ...)` is the same loop as an object (`run()`, `summary()`, `close()`); `fishjax live`
drives it with the publisher, the status line and the files.  Per tracked frame, `Poses.message()` is
the datagram (README, "Live, closed-loop use"):

    {"t_capture": unix s, "frame": n, "latency_ms": capture to publish, "dropped": total,
     "robots": [{"id", "head": [x, y], "body": [x, y], "tail": [x, y], "heading_rad", "score",
                 "pool_m": {"head", "body", "tail"} (with a calibration)}]}

Pixels are the frame's (integer = pixel centre); heading_rad is the body->head direction (the
controller's heading: fishjax.formation.vision), in the pool frame with a calibration, else in the
image's axes (x right, y down), null when neither end is seen.  A robot hidden for a moment is reported
at its IOL prediction with score 0 (as `fishjax track` writes it).

Before capture starts the tracker is compiled (whole frame, ROI crops, IOL), so the first frames are
not dropped while XLA compiles.  A gap of several frames (drops, a stall) sends the next frame through
the whole-frame path, where lost robots are found again.
"""

from __future__ import annotations

import csv
import json
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fishjax.realtime.capture import Capture, Grab
from fishjax.realtime.publish import UdpPublisher

CSV_COLUMNS = [
    "frame",
    "t_capture",
    "track_id",
    "head_x",
    "head_y",
    "body_x",
    "body_y",
    "tail_x",
    "tail_y",
    "score",
    "latency_ms",
]


@dataclass
class Poses:
    """One tracked frame."""

    frame: int  # capture count of the frame (gaps: frames dropped)
    t_capture: float  # unix s the frame was read
    latency_ms: float  # capture -> message, ms
    dropped: int  # frames dropped so far
    robots: list  # [{"id", "head", "body", "tail", "heading_rad", "score", "pool_m"?}]
    path: str = ""  # "full" | "roi"
    stamp: dict | None = None  # what the source said about the frame (sim serve: its frame index, time)
    image: np.ndarray | None = field(default=None, repr=False)  # the frame (kept only with keep_image)

    def message(self) -> dict:
        return dict(
            t_capture=round(self.t_capture, 6),
            frame=self.frame,
            latency_ms=round(self.latency_ms, 2),
            dropped=self.dropped,
            robots=self.robots,
        )


def robots_of(res, cal=None) -> list[dict]:
    """A tracker FrameResult -> the datagram's robots (module docstring)."""
    out = []
    kps = np.asarray(res.kps, np.float64)  # (M, 3, 3) px + part score
    pool = cal.to_m(kps[..., :2]) if cal is not None and len(kps) else None
    for m, tid in enumerate(res.track_ids):
        xy = kps[m, :, :2] if pool is None else pool[m]
        seen = kps[m, :, 2] > 0
        d = xy[0] - xy[1] if seen[0] else (xy[1] - xy[2] if seen[2] else None)
        heading = float(np.arctan2(d[1], d[0])) if d is not None and np.hypot(*d) > 1e-9 else None
        r = dict(
            id=int(tid),
            head=[round(float(v), 2) for v in kps[m, 0, :2]],
            body=[round(float(v), 2) for v in kps[m, 1, :2]],
            tail=[round(float(v), 2) for v in kps[m, 2, :2]],
            heading_rad=None if heading is None else round(heading, 4),
            score=round(float(res.scores[m]), 4),
        )
        if pool is not None:
            r["pool_m"] = {k: [round(float(v), 4) for v in pool[m, i]] for i, k in enumerate(("head", "body", "tail"))}
        out.append(r)
    return out


class Recorder:
    """--record DIR: the frames tracked (frames.mp4, at the source's rate) and every datagram
    (poses.jsonl), written on a thread so the loop never waits for the encoder; frames it had no time
    for are counted (`skipped`), not queued without bound."""

    def __init__(self, folder, fps: float = 25.0):
        import queue

        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.fps = fps
        self.q = queue.Queue(maxsize=8)
        self.skipped = 0
        self.written = 0
        self.jsonl = (self.folder / "poses.jsonl").open("w")
        self._writer = None
        self._thread = threading.Thread(target=self._run, name="fishjax-record", daemon=True)
        self._thread.start()

    def _run(self):
        import cv2

        while (item := self.q.get()) is not None:
            if self._writer is None:
                h, w = item.shape[:2]
                self._writer = cv2.VideoWriter(
                    str(self.folder / "frames.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), self.fps, (w, h)
                )
            self._writer.write(item)
            self.written += 1

    def add(self, image, message_bytes: bytes):
        import queue

        self.jsonl.write(message_bytes.decode() + "\n")
        try:
            self.q.put_nowait(image)
        except queue.Full:
            self.skipped += 1

    def close(self):
        self.q.put(None)
        self._thread.join(timeout=30)
        if self._writer is not None:
            self._writer.release()
        self.jsonl.close()


def _pct(values, q):
    return round(float(np.percentile(values, q)), 2) if len(values) else None


class LiveTracker:
    """The live loop (module docstring).

    source: camera index, URL or video file (`capture.open_reader`); robots: exactly-N mode; calib: a
    `calib.Calibration`, a calib.json path or "default" (our camera model), None: no pool metres;
    tracker: a ready `fishjax.track.tracker.Tracker` (else built from checkpoint / iol); publish:
    udp://HOST:PORT targets; out: tracks.csv path (a <stem>.summary.json beside it); record: a folder
    (frames.mp4 + poses.jsonl); realtime: play a video file at its frame rate; max_frames /
    max_seconds: stop after so many tracked frames / seconds; stall_s: a live source silent this long
    is reopened; gap_full: a gap of more frames than this (dropped, or of more than gap_full * 40 ms: a
    stall) sends the next frame through the whole-frame path.
    """

    def __init__(
        self,
        source,
        robots: int | None = None,
        calib=None,
        tracker=None,
        checkpoint=None,
        iol: str = "iol_t30",
        publish=(),
        out=None,
        record=None,
        realtime: bool = True,
        max_frames: int | None = None,
        max_seconds: float | None = None,
        stall_s: float = 1.0,
        gap_full: int = 8,
        keep_image: bool = False,
        compile: bool = True,
    ):
        from fishjax.realtime.calib import Calibration

        self.source = str(source)
        self.cal = calib if (calib is None or isinstance(calib, Calibration)) else Calibration.load(calib)
        if tracker is None:
            from fishjax.track.pipeline import build_tracker
            from fishjax.track.tracker import TrackerConfig

            tracker = build_tracker(checkpoint, iol=iol, cfg=TrackerConfig(robots=robots))
        self.tracker = tracker
        self.compile_s = self._compile() if compile else {}
        self.publisher = UdpPublisher(publish)
        self.max_frames, self.max_seconds = max_frames, max_seconds
        self.gap_full, self.keep_image = gap_full, keep_image
        self.out = Path(out) if out else None
        self._csv_file = self._csv = None
        if self.out:
            self.out.parent.mkdir(parents=True, exist_ok=True)
            self._csv_file = self.out.open("w", newline="")
            self._csv = csv.writer(self._csv_file)
            self._csv.writerow(CSV_COLUMNS)
        self.capture = Capture(source, stall_s=stall_s, realtime=realtime)  # opens it: a bad source fails here
        self.recorder = Recorder(record, fps=getattr(self.capture.reader, "fps", 25.0)) if record else None
        self.latency_ms: list[float] = []  # capture -> publish, per tracked frame
        self.track_ms: list[float] = []
        self.t_publish: list[float] = []
        self.tracked = 0
        self.rows = 0
        self.full_after_gap = 0
        self.interrupted = False
        self.t_start = None
        self._last_seq = -1
        self._last_t = None  # t_capture of the last frame tracked
        self._closed = False
        self._stopping = False
        self._summary = None

    def _compile(self) -> dict:
        """Compile the tracker's calls on a blank frame, then start it afresh (the compiled calls stay)."""
        t0 = time.perf_counter()
        det = self.tracker.detector
        out = det.compile() if hasattr(det, "compile") else {}
        iol = self.tracker.iol
        state = iol.init(self.tracker.capacity)
        obs = np.zeros((self.tracker.capacity, 3, 2), np.float32)
        _, (mean, _) = iol.step(state, obs, np.ones((self.tracker.capacity, 3), bool))
        np.asarray(mean)
        from fishjax.track.tracker import Tracker

        self.tracker = Tracker(det, iol, self.tracker.cfg)
        out["total_s"] = round(time.perf_counter() - t0, 2)
        return out

    def __iter__(self):
        return self.run()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    def run(self, idle_s: float | None = None):
        """Yield a `Poses` per tracked frame until the stream ends, max_frames / max_seconds, or close();
        with idle_s, also None whenever no frame came for idle_s (a caller with a clock of its own)."""
        from fishjax.runtime import stop_requested

        if self.t_start is None:
            self.t_start = time.time()
            self.capture.start()
        while not (self._closed or self._stopping):
            if stop_requested():  # a Ctrl-C Python dropped (it landed in a gc callback) still ends the run
                self.interrupted = True
                return
            if self.max_frames is not None and self.tracked >= self.max_frames:
                return
            if self.max_seconds is not None and time.time() - self.t_start >= self.max_seconds:
                return
            grab = self.capture.newest(self._last_seq, timeout_s=0.2 if idle_s is None else idle_s)
            if grab is None:
                if self.capture.ended:
                    return
                if idle_s is not None:
                    yield None
                continue
            yield self.step(grab)

    def step(self, grab: Grab) -> Poses:
        """Track one grabbed frame, publish and record it."""
        gap = grab.seq - self._last_seq
        late = self._last_t is not None and grab.t_capture - self._last_t > self.gap_full * 0.04
        if self._last_seq >= 0 and (gap > self.gap_full or late) and self.tracker.frames:
            self.tracker.track.need_full = True  # robots moved more than the one-frame prediction says
            self.full_after_gap += 1
        self._last_seq, self._last_t = grab.seq, grab.t_capture
        t0 = time.perf_counter()
        res = self.tracker.step(grab.image, grab.seq, f"{grab.seq}")
        self.track_ms.append(1e3 * (time.perf_counter() - t0))
        robots = robots_of(res, self.cal)
        now = time.time()
        poses = Poses(
            frame=grab.seq,
            t_capture=grab.t_capture,
            latency_ms=1e3 * (now - grab.t_capture),
            dropped=self.capture.stats["dropped"],
            robots=robots,
            path=res.path,
            stamp=grab.stamp,
            image=grab.image if self.keep_image else None,
        )
        data = self.publisher.send(poses.message()) if self.publisher.targets else None
        if self.publisher.targets:
            poses.latency_ms = 1e3 * (time.time() - grab.t_capture)  # capture -> publish, sent included
        self.latency_ms.append(poses.latency_ms)
        self.t_publish.append(time.time())
        self.tracked += 1
        if self._csv is not None:
            for r, kp in zip(robots, np.asarray(res.kps)):
                xy = [f"{v:.2f}" for v in kp[:, :2].reshape(-1)]
                self._csv.writerow(
                    [grab.seq, f"{grab.t_capture:.6f}", r["id"], *xy, f"{r['score']:.4f}", f"{poses.latency_ms:.2f}"]
                )
                self.rows += 1
        if self.recorder is not None:
            from fishjax.realtime.publish import encode

            self.recorder.add(grab.image, data if data is not None else encode(poses.message()))
        return poses

    def stop(self):
        """Ask `run()` to return after the frame in hand (safe from another thread; then close())."""
        self._stopping = True

    def fps(self, window_s: float = 2.0) -> float:
        """Poses per second over the last window_s."""
        t = self.t_publish
        if len(t) < 2:
            return 0.0
        now = time.time()
        recent = [x for x in t[-200:] if now - x <= window_s]
        return (len(recent) - 1) / max(recent[-1] - recent[0], 1e-9) if len(recent) >= 2 else 0.0

    def status(self) -> str:
        """The one-line status: fps, drops, latency."""
        c = self.capture.stats
        lat = self.latency_ms[-50:]
        n = c["frames"]
        return (
            f"live: {self.fps():5.1f} poses/s, {self.tracked} tracked of {n} frames, dropped {c['dropped']} "
            f"({100 * c['dropped'] / max(n, 1):.1f} %), latency {np.median(lat) if lat else float('nan'):5.1f} ms "
            f"median (last 50), stalls {c['stalls']}, corrupt {c['corrupt']}, "
            f"send errors {self.publisher.stats['send_errors']}"
        )

    def summary(self) -> dict:
        """Counts and medians of the run (written beside the csv by close())."""
        if self._summary is not None:
            return self._summary
        c = dict(self.capture.stats)
        wall = (time.time() - self.t_start) if self.t_start else 0.0
        t = self.t_publish
        stats = self.tracker.summary()
        return dict(
            source=self.source,
            frames_captured=c["frames"],
            frames_tracked=self.tracked,
            dropped=c["dropped"],
            dropped_frac=round(c["dropped"] / max(c["frames"], 1), 4),
            corrupt=c["corrupt"],
            stalls=c["stalls"],
            reconnects=c["reconnects"],
            longest_gap_s=c["longest_gap_s"],
            full_after_gap=self.full_after_gap,
            latency_ms_median=_pct(self.latency_ms, 50),
            latency_ms_p90=_pct(self.latency_ms, 90),
            latency_ms_max=_pct(self.latency_ms, 100),
            track_ms_median=_pct(self.track_ms, 50),
            poses_per_s=round((len(t) - 1) / max(t[-1] - t[0], 1e-9), 2) if len(t) > 1 else 0.0,
            sent=self.publisher.stats["sent"],
            send_errors=self.publisher.stats["send_errors"],
            receiver_gone=self.publisher.stats["receiver_gone"],
            datagram_bytes_max=self.publisher.stats["largest"],
            rows=self.rows,
            identities=stats["identities"],
            roi_share=round(stats["roi_share"], 4),
            lost_events=stats["lost_events"],
            reacquired=stats["reacquired"],
            record_skipped=self.recorder.skipped if self.recorder else None,
            compile_s=self.compile_s,
            wall_s=round(wall, 2),
            interrupted=self.interrupted,
            capture_error=self.capture.error,
            calibration=None if self.cal is None else self.cal.source,
        )

    def close(self) -> dict:
        """Stop capture, close the csv and the recording, write the summary; returns it."""
        if self._closed:
            return self._summary
        self._closed = True
        self.capture.stop()
        s = self.summary()
        if self.recorder is not None:
            self.recorder.close()
            s["record_skipped"] = self.recorder.skipped
            s["record_frames"] = self.recorder.written
        if self._csv_file is not None:
            self._csv_file.close()
            self.out.with_name(self.out.stem + ".summary.json").write_text(json.dumps(s, indent=1))
        self.publisher.close()
        self._summary = s
        return s


def live(source, robots: int | None = None, calib=None, **kw):
    """Poses of every tracked frame of a live source, newest frame first (module docstring):
    `for poses in live(source, robots=3): ...`.  Keywords as `LiveTracker`'s; closing the generator
    (break, or the end of the stream) stops the capture."""
    lt = LiveTracker(source, robots=robots, calib=calib, **kw)
    try:
        yield from lt.run()
    finally:
        lt.close()
