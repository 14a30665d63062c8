"""A frame source read on its own thread that keeps only its newest frame.

    cap = Capture("http://127.0.0.1:8080/stream.mjpg").start()
    grab = cap.newest(after=-1, timeout_s=1.0)   # Grab(seq, t_capture, image, stamp) or None
    cap.stats                                    # frames, dropped, corrupt, stalls, reconnects, ...
    cap.stop()

Sources (`open_reader`): a camera index (0, "1"), an http(s) URL serving MJPEG (multipart/x-mixed-replace,
what many IP cameras and `fishjax sim serve` do: read here with the standard library, so a stall is seen
within `stall_s` and a corrupt JPEG is one skipped frame), any other URL OpenCV can open (RTSP, ...), or
a video file, played at its own frame rate as if live (`realtime=False`: as fast as it decodes).

A frame the consumer did not take before the next one arrived is dropped: counted, never queued, so the
consumer always works on the newest frame.  A network stream or camera that stops delivering for
`stall_s` is counted as a stall and reopened (with a growing pause between attempts) until it delivers
again or `stop()`; a file that ends, ends the capture.  Frames that do not decode, or whose size
differs from the first frame's, are counted as corrupt and skipped; a frame the source stamps with the
index of the last one (X-Frame: a server that resends its newest frame on reconnect) is skipped.
"""

from __future__ import annotations

import threading
import time
import urllib.request
from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass
class Grab:
    seq: int  # 0-based count of the frames captured (dropped ones included): gaps are drops
    t_capture: float  # unix seconds when the frame was read
    image: np.ndarray  # (H, W, 3) uint8 BGR
    stamp: dict | None = None  # what the source said about the frame (MJPEG part headers: X-Frame, X-Time)


class StreamStalled(Exception):
    """A network source delivered nothing for `stall_s`, or closed: reopen it."""


class StreamEnded(Exception):
    """A file source has no more frames."""


def _decode_jpeg(buf: bytes):
    """JPEG bytes -> (H, W, 3) uint8 BGR, or None for a corrupt or truncated one."""
    import cv2

    b = buf.rstrip(b"\r\n")
    if len(b) < 4 or b[:2] != b"\xff\xd8" or b[-2:] != b"\xff\xd9":
        return None
    img = cv2.imdecode(np.frombuffer(b, np.uint8), cv2.IMREAD_COLOR)
    return img if img is not None and img.ndim == 3 else None


class MjpegReader:
    """An MJPEG-over-HTTP stream (multipart/x-mixed-replace), read with the standard library.

    read() -> (image or None for a corrupt part, stamp dict); raises StreamStalled on a timeout or a
    closed connection."""

    live = True

    def __init__(self, url: str, stall_s: float = 1.0):
        self.url, self.stall_s = url, stall_s
        try:
            self.resp = urllib.request.urlopen(url, timeout=stall_s)
        except (OSError, ValueError) as e:
            raise StreamStalled(f"{url}: {e}") from e
        ctype = self.resp.headers.get("Content-Type", "")
        if "multipart" not in ctype:
            self.resp.close()
            raise ValueError(f"{url}: not an MJPEG stream (Content-Type {ctype!r})")
        self.boundary = ("--" + ctype.split("boundary=", 1)[1].strip().strip('"').removeprefix("--")).encode()

    def _readline(self) -> bytes:
        try:
            line = self.resp.readline(65536)
        except (TimeoutError, OSError) as e:
            raise StreamStalled(f"{self.url}: {e or 'timed out'}") from e
        if not line:
            raise StreamStalled(f"{self.url}: connection closed")
        return line

    def read(self):
        while True:  # up to the next boundary
            line = self._readline().strip()
            if line.startswith(self.boundary):
                break
        headers = {}
        while True:
            line = self._readline().strip()
            if not line:
                break
            k, _, v = line.decode("latin-1").partition(":")
            headers[k.strip().lower()] = v.strip()
        n = int(headers.get("content-length", "-1"))
        if n < 0:
            raise ValueError(f"{self.url}: MJPEG parts without Content-Length are not supported")
        try:
            buf = self.resp.read(n)
        except (TimeoutError, OSError) as e:
            raise StreamStalled(f"{self.url}: {e or 'timed out'}") from e
        if len(buf) < n:
            raise StreamStalled(f"{self.url}: connection closed inside a frame")
        stamp = {}
        for key, name, kind in (("x-frame", "frame", int), ("x-time", "t", float)):
            if key in headers:
                try:
                    stamp[name] = kind(headers[key])
                except ValueError:
                    pass
        return _decode_jpeg(buf), stamp or None

    def close(self):
        try:
            self.resp.close()
        except OSError:
            pass


class CvReader:
    """A camera, a URL or a video file through cv2.VideoCapture.  A file is paced to its frame rate
    when realtime (as a camera would deliver it)."""

    def __init__(self, spec, stall_s: float = 1.0, realtime: bool = True):
        import cv2

        self.spec = spec
        self.live = isinstance(spec, int) or "://" in str(spec)
        params = []
        if self.live and not isinstance(spec, int):  # network: bounded waits instead of ffmpeg's 30 s
            ms = int(1000 * stall_s)
            params = [cv2.CAP_PROP_OPEN_TIMEOUT_MSEC, max(ms, 2000), cv2.CAP_PROP_READ_TIMEOUT_MSEC, ms]
        self.cap = cv2.VideoCapture(spec, cv2.CAP_ANY, params) if params else cv2.VideoCapture(spec)
        if not self.cap.isOpened():
            if self.live:
                raise StreamStalled(f"{spec}: OpenCV cannot open it")
            raise ValueError(f"{spec}: OpenCV cannot open it")
        if isinstance(spec, int):
            self.cap.set(cv2.CAP_PROP_BUFFERSIZE, 1)  # the driver's queue would add latency
        fps = float(self.cap.get(cv2.CAP_PROP_FPS))
        self.fps = fps if 0 < fps < 1000 else 25.0
        self.period_s = 1.0 / self.fps if (realtime and not self.live) else 0.0
        self._next = None

    def read(self):
        if self.period_s:  # a file, played as if live
            now = time.perf_counter()
            if self._next is None:
                self._next = now
            if self._next > now:
                time.sleep(self._next - now)
            self._next = max(self._next + self.period_s, time.perf_counter() - self.period_s)
        ok, img = self.cap.read()
        if not ok:
            if self.live:
                raise StreamStalled(f"{self.spec}: no frame")
            raise StreamEnded(str(self.spec))
        return img, None

    def close(self):
        self.cap.release()


def open_reader(spec, stall_s: float = 1.0, realtime: bool = True):
    """The reader of a camera index, URL or video file (module docstring); an object with read() and
    close() (read() -> (image or None, stamp or None), raising StreamStalled / StreamEnded) is its own."""
    if hasattr(spec, "read") and hasattr(spec, "close"):
        return spec
    if isinstance(spec, int) or (isinstance(spec, str) and spec.isdigit() and not Path(spec).exists()):
        return CvReader(int(spec), stall_s)
    spec = str(spec)
    if spec.startswith(("http://", "https://")):
        try:
            return MjpegReader(spec, stall_s)
        except ValueError:  # not multipart: let OpenCV (ffmpeg) try
            return CvReader(spec, stall_s)
    if "://" in spec:
        return CvReader(spec, stall_s)
    if not Path(spec).is_file():
        raise FileNotFoundError(f"{spec}: no such file, URL or camera")
    return CvReader(spec, stall_s, realtime)


class Capture:
    """Reads `spec` on a daemon thread; `newest()` hands out the newest frame (module docstring)."""

    def __init__(
        self, spec, stall_s: float = 1.0, realtime: bool = True, retry_max_s: float = 2.0, open_timeout_s: float = 60.0
    ):
        self.spec, self.stall_s, self.realtime, self.retry_max_s = spec, stall_s, realtime, retry_max_s
        try:
            self.reader = open_reader(spec, stall_s, realtime)  # a missing file or a bad URL fails here
        except StreamStalled:  # a live source not up yet: the thread keeps trying (`open_timeout_s`)
            self.reader = None
        self.open_timeout_s = open_timeout_s
        self._cond = threading.Condition()
        self._slot: Grab | None = None  # the newest frame, not yet taken
        self._taken = -1
        self._stop = threading.Event()
        self.ended = False
        self.error: str | None = None
        self.wh: tuple[int, int] | None = None
        self.stats = dict(frames=0, dropped=0, corrupt=0, stalls=0, reconnects=0, longest_gap_s=0.0)
        self._thread = threading.Thread(target=self._run, name="fishjax-capture", daemon=True)

    def start(self) -> Capture:
        self._thread.start()
        return self

    def _put(self, img, stamp, t_capture):
        if img is None or img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
            self.stats["corrupt"] += 1
            return
        wh = (img.shape[1], img.shape[0])
        if self.wh is None:
            self.wh = wh
        elif wh != self.wh:
            self.stats["corrupt"] += 1
            return
        with self._cond:
            seq = self.stats["frames"]
            if self._slot is not None:  # the consumer had no time for it: dropped, not queued
                self.stats["dropped"] += 1
            self._slot = Grab(seq, t_capture, img, stamp)
            self.stats["frames"] += 1
            self._cond.notify_all()

    def _reopen(self, deadline: float | None = None, count: bool = True) -> bool:
        """Reopen a stalled live source until it opens, stop() or the deadline (monotonic s); False if not."""
        pause = 0.1
        while not self._stop.is_set() and (deadline is None or time.monotonic() < deadline):
            self.stats["reconnects"] += int(count)
            try:
                self.reader = open_reader(self.spec, self.stall_s, self.realtime)
                return True
            except StreamStalled:
                self._stop.wait(pause)
                pause = min(2 * pause, self.retry_max_s)
        return False

    def _run(self):
        last = time.time()
        last_frame = None  # the source's index of the last frame (X-Frame), when it gives one
        stalled = False
        try:
            if self.reader is None and not self._reopen(time.monotonic() + self.open_timeout_s, count=False):
                if not self._stop.is_set():
                    self.error = f"{self.spec}: could not open it in {self.open_timeout_s:.0f} s"
                return
            while not self._stop.is_set():
                try:
                    img, stamp = self.reader.read()
                except StreamEnded:
                    break
                except StreamStalled:
                    if not stalled:
                        self.stats["stalls"] += 1
                        stalled = True
                    self.reader.close()
                    if not self._reopen():
                        break
                    continue
                if stamp and img is not None and "frame" in stamp:
                    if stamp["frame"] == last_frame:  # sent again (a server's newest frame on reconnect)
                        continue
                    last_frame = stamp["frame"]
                now = time.time()
                self.stats["longest_gap_s"] = max(self.stats["longest_gap_s"], round(now - last, 3))
                last = now
                if img is not None:
                    stalled = False
                self._put(img, stamp, now)
        except Exception as e:  # noqa: BLE001  (told to the consumer, not lost on a thread)
            self.error = f"{type(e).__name__}: {e}"
        finally:
            if self.reader is not None:
                self.reader.close()
            with self._cond:
                self.ended = True
                self._cond.notify_all()

    def newest(self, after: int = -1, timeout_s: float | None = None) -> Grab | None:
        """The newest frame with seq > after, waiting up to timeout_s; None on a timeout or at the end."""
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        with self._cond:
            while self._slot is None or self._slot.seq <= after:
                if self.ended:
                    return None
                left = None if deadline is None else deadline - time.monotonic()
                if left is not None and left <= 0:
                    return None
                self._cond.wait(left)
            grab, self._slot = self._slot, None
            return grab

    def stop(self):
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=self.stall_s + 1.0)
