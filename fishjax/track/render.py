"""The overlay video of `fishjax track --render`: skeletons, ids, short body-point trails, the path."""

from __future__ import annotations

from collections import deque
from pathlib import Path

import numpy as np

TRAIL = 15  # frames of body-point trail
# distinct BGR colours; id k gets PALETTE[k % len]
PALETTE = [
    (255, 255, 255),
    (0, 255, 0),
    (255, 0, 255),
    (0, 255, 255),
    (255, 128, 0),
    (0, 128, 255),
    (128, 255, 128),
    (255, 0, 0),
    (128, 0, 255),
    (0, 0, 255),
]


def draw_tracks(img: np.ndarray, result, trails: dict | None = None) -> np.ndarray:
    """A copy of `img` (H, W, 3) BGR with the robots of `result` (a FrameResult) drawn on it."""
    import cv2

    out = img.copy()
    trails = trails if trails is not None else {}
    for tid, kp in zip(result.track_ids, result.kps):
        col = PALETTE[int(tid) % len(PALETTE)]
        pts = [tuple(int(round(v)) for v in p[:2]) for p in kp]
        trail = trails.setdefault(int(tid), deque(maxlen=TRAIL))
        trail.append(pts[1])
        if len(trail) > 1:
            cv2.polylines(out, [np.array(trail, np.int32)], False, col, 1, cv2.LINE_AA)
        cv2.line(out, pts[0], pts[1], col, 2, cv2.LINE_AA)
        cv2.line(out, pts[1], pts[2], col, 2, cv2.LINE_AA)
        for k, p in enumerate(pts):
            filled = -1 if kp[k, 2] > 0 else 1  # a predicted (unseen) part: an open circle
            cv2.circle(out, p, 4 if k == 0 else 3, (0, 0, 255) if k == 0 else col, filled, cv2.LINE_AA)
        cv2.putText(
            out, str(int(tid)), (pts[1][0] + 6, pts[1][1] - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.6, col, 2, cv2.LINE_AA
        )
    label = f"{result.index}  {result.path}"
    cv2.putText(out, label, (8, img.shape[0] - 10), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    return out


class OverlayWriter:
    """mp4 (OpenCV's mp4v codec) of frames with their tracks drawn."""

    def __init__(self, path, wh: tuple[int, int], fps: float = 25.0):
        import cv2

        Path(path).parent.mkdir(parents=True, exist_ok=True)
        self.path = str(path)
        self.wh = tuple(wh)
        self.writer = cv2.VideoWriter(self.path, cv2.VideoWriter_fourcc(*"mp4v"), fps, self.wh)
        if not self.writer.isOpened():
            raise ValueError(f"{path}: OpenCV cannot write an mp4 here")
        self.trails: dict = {}
        self.frames = 0

    def write(self, img: np.ndarray, result) -> None:
        self.writer.write(draw_tracks(img, result, self.trails))
        self.frames += 1

    def close(self) -> None:
        self.writer.release()
