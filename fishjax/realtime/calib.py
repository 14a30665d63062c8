"""Pool metres <-> image pixels as a homography, and its file (calib.json).

The pool frame is fishjax's (README, "The simulator"): metres, origin at a pool corner, x along the
long side, y along the short one, the image's axes.  A homography covers a camera that is not straight
above the pool (tilt: the far side looks shorter) as well as our camera model's similarity.

    cal = Calibration.from_corners(corners_px)      # (4, 2): pool (0,0), (W,0), (W,H), (0,H) in px
    cal = Calibration.default()                     # our camera model (fishjax.render.camera.Camera)
    cal.save("calib.json"); cal = Calibration.load("calib.json")
    cal.to_m(px)  # (..., 2) px -> metres;  cal.to_px(m)  # metres -> px

calib.json: {"homography_m_to_px": 3x3, "pool_wh_m": [w, h], "image_wh": [w, h] or null,
"corners_px": 4x2 (the pool corners in px), "source": "camera_model" | "corners"}.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

CORNER_ORDER = "pool (0, 0), (W, 0), (W, H), (0, H): x along the long side, y along the short one"


@dataclass(frozen=True)
class Calibration:
    h_m_to_px: np.ndarray  # (3, 3) homography, [u, v, 1] ~ H @ [x_m, y_m, 1]
    pool_wh_m: tuple[float, float] = (3.0, 2.0)
    image_wh: tuple[int, int] | None = None
    source: str = "corners"

    @classmethod
    def from_corners(cls, corners_px, pool_wh_m=(3.0, 2.0), image_wh=None) -> Calibration:
        """The homography taking the pool's corners (CORNER_ORDER) to corners_px (4, 2) pixels."""
        c = np.asarray(corners_px, np.float64).reshape(4, 2)
        w, h = pool_wh_m
        m = np.array([[0, 0], [w, 0], [w, h], [0, h]], np.float64)
        a = np.asarray(_polygon_area(c))
        if abs(a) < 100.0:
            raise ValueError(
                f"corners {c.tolist()}: they span {abs(a):.0f} px^2: not a pool, or not in the order {CORNER_ORDER}"
            )
        import cv2

        hm = cv2.getPerspectiveTransform(m.astype(np.float32), c.astype(np.float32)).astype(np.float64)
        cal = cls(hm / hm[2, 2], tuple(map(float, pool_wh_m)), _wh(image_wh), "corners")
        # corners given in another order make a twisted map: the pool's middle must land inside them
        mid = cal.to_px(np.array([w / 2, h / 2]))
        if not _inside(mid, c):
            raise ValueError(f"corners {c.tolist()}: expected in the order {CORNER_ORDER}")
        return cal

    @classmethod
    def default(cls, camera=None) -> Calibration:
        """Our camera model (`fishjax.render.camera.Camera()`, or the one given) as a homography."""
        from fishjax.render.camera import IMAGE_H, IMAGE_W, Camera

        cam = camera or Camera()
        a = cam.matrix()
        return cls(
            np.vstack([a, [0.0, 0.0, 1.0]]), tuple(map(float, cam.pool_wh_m)), (IMAGE_W, IMAGE_H), "camera_model"
        )

    def to_px(self, xy_m) -> np.ndarray:
        """(..., 2) metres -> (..., 2) pixels."""
        return _apply(self.h_m_to_px, xy_m)

    def to_m(self, xy_px) -> np.ndarray:
        """(..., 2) pixels -> (..., 2) metres."""
        return _apply(np.linalg.inv(self.h_m_to_px), xy_px)

    def corners_px(self) -> np.ndarray:
        w, h = self.pool_wh_m
        return self.to_px(np.array([[0, 0], [w, 0], [w, h], [0, h]], np.float64))

    def px_per_m(self) -> float:
        """Mean scale at the pool centre, px per metre."""
        w, h = self.pool_wh_m
        c = np.array([w / 2, h / 2])
        d = self.to_px(np.stack([c, c + [0.01, 0], c + [0, 0.01]]))
        return float(0.5 * (np.linalg.norm(d[1] - d[0]) + np.linalg.norm(d[2] - d[0])) / 0.01)

    def to_json(self) -> dict:
        return dict(
            homography_m_to_px=self.h_m_to_px.tolist(),
            pool_wh_m=list(self.pool_wh_m),
            image_wh=list(self.image_wh) if self.image_wh else None,
            corners_px=np.round(self.corners_px(), 3).tolist(),
            source=self.source,
        )

    def save(self, path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(self.to_json(), indent=1))
        return path

    @classmethod
    def load(cls, path) -> Calibration:
        """A calib.json, or "default" for our camera model."""
        if str(path) == "default":
            return cls.default()
        try:
            d = json.loads(Path(path).read_text())
            hm = np.asarray(d["homography_m_to_px"], np.float64)
        except (KeyError, TypeError, json.JSONDecodeError) as e:
            raise ValueError(f"{path}: not a calib.json ({e})") from e
        if hm.shape != (3, 3) or not np.all(np.isfinite(hm)) or abs(np.linalg.det(hm)) < 1e-12:
            raise ValueError(f"{path}: homography_m_to_px must be an invertible 3x3 matrix")
        return cls(hm, tuple(d.get("pool_wh_m", (3.0, 2.0))), _wh(d.get("image_wh")), d.get("source", "corners"))


def _wh(wh):
    return None if wh is None else (int(wh[0]), int(wh[1]))


def _apply(hm, xy) -> np.ndarray:
    xy = np.asarray(xy, np.float64)
    p = xy @ hm[:2, :2].T + hm[:2, 2]
    w = xy @ hm[2, :2] + hm[2, 2]
    return p / w[..., None]


def _polygon_area(c) -> float:
    x, y = c[:, 0], c[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def _inside(p, poly) -> bool:
    import cv2

    return cv2.pointPolygonTest(poly.astype(np.float32).reshape(-1, 1, 2), (float(p[0]), float(p[1])), False) > 0


def parse_corners(text: str) -> np.ndarray:
    """'x0,y0 x1,y1 x2,y2 x3,y3' (or 8 numbers separated by commas / spaces) -> (4, 2)."""
    nums = [float(v) for v in text.replace(",", " ").split()]
    if len(nums) != 8:
        raise ValueError(f"--corners {text!r}: expected 8 numbers, the four corners' x, y in px ({CORNER_ORDER})")
    return np.asarray(nums).reshape(4, 2)


def find_corners(image: np.ndarray, wall_band_m: float = 0.085, pool_wh_m=(3.0, 2.0)) -> np.ndarray:
    """The pool's corners (4, 2) px (CORNER_ORDER) in a frame where the water is the largest blue
    region: the water's outline as a quadrilateral, pushed out by the inclined wall's band (seen through
    the water, grey: `fishjax.render.scene.WALL_BAND_M` in our pool).  Raises ValueError when no
    quadrilateral of water is found."""
    import cv2

    hsv = cv2.cvtColor(cv2.GaussianBlur(image, (5, 5), 0), cv2.COLOR_BGR2HSV)
    # the water is the saturated part of what is blue: the wall band, blue-grey, is less saturated (S ~85
    # rendered, ~50 real, against 140-200), so the saturation threshold is Otsu's over the blue pixels
    blue = cv2.inRange(hsv, (95, 0, 40), (130, 255, 255))
    if cv2.countNonZero(blue) < 0.2 * image.shape[0] * image.shape[1]:
        raise ValueError("no water (a large blue region) in the frame")
    s_thr, _ = cv2.threshold(hsv[..., 1][blue > 0].reshape(-1, 1), 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    water = cv2.inRange(hsv, (95, max(90, int(s_thr)), 40), (130, 255, 255))
    water = cv2.morphologyEx(water, cv2.MORPH_CLOSE, np.ones((25, 25), np.uint8))  # robots, glints, divider
    contours, _ = cv2.findContours(water, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not contours:
        raise ValueError("no water (a large blue region) in the frame")
    hull = cv2.convexHull(max(contours, key=cv2.contourArea))
    if cv2.contourArea(hull) < 0.2 * image.shape[0] * image.shape[1]:
        raise ValueError("the largest blue region is under a fifth of the frame: not the pool")
    quad = None
    for eps in (0.01, 0.02, 0.03, 0.05, 0.08):
        approx = cv2.approxPolyDP(hull, eps * cv2.arcLength(hull, True), True)
        if len(approx) == 4:
            quad = approx.reshape(4, 2).astype(np.float64)
            break
    if quad is None:
        raise ValueError("the water's outline is not a quadrilateral; give the corners (--corners)")
    # order: the pool's (0, 0) is the corner nearest the image's top left, then clockwise in the image
    centre = quad.mean(0)
    order = np.argsort(np.arctan2(quad[:, 1] - centre[1], quad[:, 0] - centre[0]))  # clockwise on screen
    order = np.roll(order, -int(np.nonzero(order == int(np.argmin(quad.sum(1))))[0][0]))
    quad = quad[order]
    # each side a line fitted to the outline's points along its middle (the corners are rounded by the
    # closing, cut by the frame's edge or the timestamp), the corners where the lines meet
    pts = max(contours, key=cv2.contourArea).reshape(-1, 2).astype(np.float64)
    hgt, wid = image.shape[:2]
    pts = pts[(pts[:, 0] > 1) & (pts[:, 1] > 1) & (pts[:, 0] < wid - 2) & (pts[:, 1] < hgt - 2)]  # not the frame's edge
    lines = []
    for k in range(4):
        a, b = quad[k], quad[(k + 1) % 4]
        ab = b - a
        t = (pts - a) @ ab / (ab @ ab)
        off = np.abs((pts - a) @ np.array([-ab[1], ab[0]])) / np.linalg.norm(ab)
        sel = pts[(t > 0.15) & (t < 0.85) & (off < 6.0)]
        if len(sel) < 10:
            raise ValueError("a side of the water's outline is not seen; give the corners (--corners)")
        vx, vy, x0, y0 = cv2.fitLine(sel.astype(np.float32), cv2.DIST_HUBER, 0, 0.01, 0.01).ravel()
        lines.append(np.cross([x0, y0, 1.0], [x0 + vx, y0 + vy, 1.0]))
    quad = np.array([np.cross(lines[(k - 1) % 4], lines[k]) for k in range(4)])
    quad = quad[:, :2] / quad[:, 2:]
    # the pool's rim is one wall band further out than the water's outline (the band's inner edge is
    # bluish and partly taken for water: on rendered frames the corners come out 1-3 px outside)
    w, h = pool_wh_m
    b = wall_band_m
    inner = Calibration.from_corners(quad, (w - 2 * b, h - 2 * b))
    lo, hx, hy = -b, w - b, h - b
    return inner.to_px(np.array([[lo, lo], [hx, lo], [hx, hy], [lo, hy]], np.float64))
