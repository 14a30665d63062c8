"""Pool metres -> image pixels for the overhead camera.

Calibrated on ../shared/real/sample*.jpg and DESIGN.md: the pool's 3 m water surface spans about
700-715 of the 752 pixels and a robot's head->tail keypoint polyline (0.408 m straight) is 95-100 px,
so 238 px/m (97 px straight, ~95 px swimming); its hull is ~20 px wide.
Pixel convention: integer = pixel centre (OpenCV / COCO).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

IMAGE_W, IMAGE_H = 752, 480
PX_PER_M = 238.0


@dataclass(frozen=True)
class Camera:
    """A top-down pinhole at fixed height: a similarity transform from pool metres to pixels."""

    px_per_m: float = PX_PER_M
    centre_px: tuple[float, float] = (IMAGE_W / 2 - 8.0, IMAGE_H / 2 - 3.0)  # pool centre in the image
    rotation_rad: float = 0.0
    pool_wh_m: tuple[float, float] = (3.0, 2.0)

    def matrix(self) -> np.ndarray:
        """2x3 affine matrix A with px = A @ [x_m, y_m, 1]."""
        c, s = np.cos(self.rotation_rad), np.sin(self.rotation_rad)
        r = self.px_per_m * np.array([[c, -s], [s, c]])
        t = np.asarray(self.centre_px) - r @ (np.asarray(self.pool_wh_m) / 2)
        return np.concatenate([r, t[:, None]], axis=1)

    def to_px(self, xy_m) -> np.ndarray:
        """(..., 2) metres -> (..., 2) float pixels."""
        a = self.matrix()
        xy_m = np.asarray(xy_m, dtype=np.float64)
        return (xy_m @ a[:, :2].T + a[:, 2]).astype(np.float32)

    def to_m(self, xy_px) -> np.ndarray:
        """(..., 2) pixels -> (..., 2) metres (inverse of `to_px`)."""
        a = self.matrix()
        return ((np.asarray(xy_px, np.float64) - a[:, 2]) @ np.linalg.inv(a[:, :2]).T).astype(np.float32)


def random_camera(rng: np.random.Generator) -> Camera:
    """Camera placement: scale 0.85-1.06x (recordings of the pool differ in camera height: robots of
    ~82-103 px head to tail), shift +-12 px, roll +-1 degree."""
    return Camera(
        px_per_m=PX_PER_M * rng.uniform(0.85, 1.06),
        centre_px=(IMAGE_W / 2 - 8.0 + rng.uniform(-12, 12), IMAGE_H / 2 - 3.0 + rng.uniform(-8, 8)),
        rotation_rad=np.deg2rad(rng.uniform(-1.0, 1.0)),
    )
