"""Frame sources for the tracker: a video file, a folder of frames (sorted by name), a COCO video
json (frames in frame_index order) or a camera index.

    source = open_source("testing/testVideos.json")
    for frame in source:              # Frame(index, file_name, image (H, W, 3) uint8 BGR, decode_s)
        ...
    source.skipped                    # [(index, name, reason)] frames passed over, with a warning

`index` is the 0-based position in the source (skipped frames keep their positions).  A frame
that cannot be read (missing, truncated JPEG, undecodable), or whose size differs from the first
good frame's (or `expect_wh`), is skipped with a warning and tracking goes on; a video that ends
before the frame count in its header is reported as truncated.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fishjax.data.inputs import IMAGE_SUFFIXES, Skips, colour_problem, decode_image, folder_images

VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv", ".m4v", ".mpg", ".mpeg", ".wmv")


@dataclass
class Frame:
    index: int  # 0-based position in the source
    file_name: str  # the frame's file name (json / folder), or "<video name>#<index>"
    image: np.ndarray  # (H, W, 3) uint8 BGR
    decode_s: float  # seconds spent reading and decoding it


class FrameSource:
    """Iterable of `Frame`s; subclasses yield (index, name, image or reason string, seconds)."""

    kind = "frames"

    def __init__(self, name: str, expect_wh: tuple[int, int] | None = None, max_frames: int | None = None):
        self.name = name
        self.expect_wh = tuple(expect_wh) if expect_wh else None
        self.max_frames = max_frames
        self.skipped: list[tuple[int, str, str]] = []
        self.total: int | None = None  # frames the source announces, when it knows
        self.fps: float | None = None  # frames per second, when the source says (a video file's header)
        self.others: list[tuple[str, str]] = []  # folder entries that are not images, and why
        self.colourless: list[tuple[int, str, str]] = []  # frames tracked that TAB will likely find empty

    def _raw(self) -> Iterator[tuple[int, str, object, float]]:
        raise NotImplementedError

    def _skip(self, index: int, name: str, reason: str) -> None:
        warnings.warn(f"skipping frame {index} ({name}): {reason}", stacklevel=3)
        self.skipped.append((index, name, reason))

    def __iter__(self) -> Iterator[Frame]:
        for index, name, img, dt in self._raw():
            if self.max_frames is not None and index >= self.max_frames:
                break
            if isinstance(img, str):
                self._skip(index, name, img)
                continue
            if img is None or img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
                self._skip(index, name, "not a colour 8-bit image")
                continue
            wh = (img.shape[1], img.shape[0])
            if self.expect_wh is None:
                self.expect_wh = wh
            elif wh != self.expect_wh:
                self._skip(index, name, f"size {wh[0]}x{wh[1]}, expected {self.expect_wh[0]}x{self.expect_wh[1]}")
                continue
            self._check_colour(index, name, img)
            yield Frame(index, name, img, dt)

    def _check_colour(self, index: int, name: str, img: np.ndarray, warn_first: int = 3) -> None:
        """Note a frame in which TAB will likely find nothing (`colour_problem`); the first few are
        warned about, all are counted."""
        problem = colour_problem(img)
        if problem is None:
            return
        self.colourless.append((index, name, problem))
        if len(self.colourless) <= warn_first:
            more = "; further such frames are counted, not warned about" if len(self.colourless) == warn_first else ""
            warnings.warn(f"frame {index} ({name}): {problem}: expect no robot found there{more}", stacklevel=3)

    @property
    def skips(self) -> Skips:
        """The frames skipped as `fishjax.data.inputs.Skips` (images: (name, reason)) and the
        folder entries that are not images: the counts `fishjax predict` gives for the same input."""
        return Skips(images=[(n, r) for _, n, r in self.skipped], others=list(self.others))

    def summary(self) -> str:
        return f"{self.kind} {self.name}: {len(self.skipped)} frames skipped"


class FolderSource(FrameSource):
    kind = "folder"

    def __init__(self, folder, **kw):
        super().__init__(str(folder), **kw)
        self.files, skips = folder_images(folder)
        self.others = skips.others
        if not self.files:
            raise ValueError(f"{folder}: no images ({', '.join(IMAGE_SUFFIXES)}) in the folder")
        if self.others:
            names = ", ".join(n for n, _ in self.others[:5]) + (", ..." if len(self.others) > 5 else "")
            warnings.warn(f"{folder}: {len(self.others)} entries are not images, passed over: {names}", stacklevel=2)
        self.total = len(self.files)

    def _raw(self):

        for i, p in enumerate(self.files):
            t0 = time.perf_counter()
            img = decode_image(p)  # checks truncated JPEGs before decoding
            yield i, p.name, img, time.perf_counter() - t0


class CocoVideoSource(FrameSource):
    """A COCO video json's frames in frame_index order; records the json itself could not use are
    reported too (index -1: they have no position).  A json holding several videos (their `video`
    fields differ) needs `video` to name the one to track: one tracker run is one sequence."""

    kind = "coco"

    def __init__(self, json_path, video: str | None = None, **kw):
        from fishjax.data.coco import load_coco, video_frames

        super().__init__(str(json_path), **kw)
        self.coco = load_coco(json_path, on_error="skip", labels=False)  # tracking needs no labels
        for record, reason in self.coco.skipped:
            warnings.warn(f"{json_path}: skipped {record}: {reason}", stacklevel=2)
            self.skipped.append((-1, str(record), reason))
        samples = video_frames(self.coco)
        videos = sorted({s.video for s in samples if s.video is not None})
        if video is not None:
            if video not in videos:
                raise ValueError(f"{json_path}: no video {video!r}; it holds {', '.join(videos) or 'no named videos'}")
            samples = [s for s in samples if s.video == video]
        elif len(videos) > 1:
            shown = ", ".join(videos[:8]) + (", ..." if len(videos) > 8 else "")
            raise ValueError(f"{json_path}: {len(videos)} videos ({shown}); name the one to track (--video NAME)")
        if not samples:
            raise ValueError(f"{json_path}: no usable frames ({len(self.coco.skipped)} records skipped)")
        self.samples = samples
        self.total = len(self.samples)

    def _raw(self):
        from fishjax.data.coco import DatasetError, read_image

        for i, s in enumerate(self.samples):
            t0 = time.perf_counter()
            try:
                img = read_image(s)
            except DatasetError as e:
                img = e.reason
            yield i, s.file_name, img, time.perf_counter() - t0


class VideoSource(FrameSource):
    """A video file or a camera (an int index)."""

    kind = "video"

    def __init__(self, spec, **kw):
        import cv2

        super().__init__(str(spec), **kw)
        self.camera = isinstance(spec, int)
        self.cap = cv2.VideoCapture(spec)
        if not self.cap.isOpened():
            what = f"camera {spec}" if self.camera else f"{spec}"
            raise ValueError(f"{what}: OpenCV cannot open it")
        fps = float(self.cap.get(cv2.CAP_PROP_FPS))
        self.fps = fps if 0 < fps < 1000 else None  # the header's rate, for the overlay video
        n = int(self.cap.get(cv2.CAP_PROP_FRAME_COUNT))
        self.total = n if (n > 0 and not self.camera) else None
        self.stem = "camera" if self.camera else Path(str(spec)).name
        if self.camera:
            self.kind = "camera"

    def _raw(self):
        i = 0
        failures = 0
        try:
            while True:
                if self.max_frames is not None and i >= self.max_frames:
                    break
                t0 = time.perf_counter()
                ok, img = self.cap.read()
                dt = time.perf_counter() - t0
                if not ok:
                    if self.camera and failures < 10:  # a camera may drop a frame
                        failures += 1
                        yield i, f"{self.stem}#{i}", "camera returned no frame", dt
                        i += 1
                        continue
                    break
                failures = 0
                yield i, f"{self.stem}#{i}", img, dt
                i += 1
        finally:
            self.cap.release()
        end = self.total if self.max_frames is None or self.total is None else min(self.total, self.max_frames)
        if end is not None and i < end:  # frames the header promised, within --max-frames
            warnings.warn(f"{self.name}: truncated video: it ended after {i} of {self.total} frames", stacklevel=2)
            self.skipped.extend((j, f"{self.stem}#{j}", "truncated video") for j in range(i, end))


def open_source(spec, expect_wh=None, max_frames: int | None = None, video: str | None = None) -> FrameSource:
    """The `FrameSource` for a path or a camera index (an int, or a string of digits); `video` picks
    one video of a COCO json that holds several."""
    kw = dict(expect_wh=expect_wh, max_frames=max_frames)
    if isinstance(spec, int) or (isinstance(spec, str) and spec.isdigit() and not Path(spec).exists()):
        return VideoSource(int(spec), **kw)
    path = Path(spec)
    if path.is_dir():
        return FolderSource(path, **kw)
    if not path.exists():
        raise FileNotFoundError(f"{spec}: no such file, folder or camera")
    if video is not None and path.suffix.lower() != ".json":
        raise ValueError(f"{spec}: --video picks a video of a COCO json, and this is not one")
    if path.suffix.lower() == ".json":
        return CocoVideoSource(path, video=video, **kw)
    if path.suffix.lower() in VIDEO_SUFFIXES or path.suffix.lower() not in IMAGE_SUFFIXES:
        return VideoSource(str(path), **kw)
    raise ValueError(f"{spec}: a single image is not a video; give its folder")
