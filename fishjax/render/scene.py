"""The pool as the overhead camera sees it, and the robots drawn into it.

A `Scene` holds everything that stays fixed over one video (or one still image): camera, the static
background (floor tiles, grey wall band, blue floor under uneven light, dark divider, debris), the
caustic noise fields that animate, glare, the robots' colours, sensor noise, blur and JPEG quality.
`render(scene, t, geom)` draws frame t: moving caustic glints, the robots in z-order with shading,
eye spot, translucent fins and highlights, the timestamp, noise and blur; it also returns the
per-pixel robot index needed for exact labels (who is on top where).

Everything is numpy + OpenCV and sized for >= 50 frames/s on two cores (see tests/test_render.py).
All randomness comes from the `np.random.Generator` given to `make_scene`.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from fishjax.render.camera import IMAGE_H, IMAGE_W, Camera, random_camera

WALL_BAND_M = 0.085  # width of the inclined pool wall seen through the water, as in the real frames
_PAD = 48  # caustic fields are larger than the frame so they can drift

# Base robot colours (BGR): red, pink-red, orange, yellow, pale yellow, as on the platform.  The hulls
# measured on ../shared/real (experiments/real/profiles.py) run from red (100, 65, 220) through pink
# (135, 105, 250) to pale yellow (150, 235, 250), often near saturation.
ROBOT_COLOURS = np.array([[105, 80, 235], [135, 105, 248], [60, 135, 245], [85, 200, 240], [145, 232, 250]], np.float32)


@dataclass
class RobotStyle:
    """How each of R robots looks, drawn per scene so that no one look decides where a keypoint is.

    Shapes are blends of the two outlines of `fishjax.render.geometry.geometry_m`; all arrays (R,).
    """

    slim: np.ndarray  # 0 = the prototype's hull, 1 = the real robots' slimmer width profile
    taper: np.ndarray  # 0 = a forked fin, 1 = a thin taper with no visible fork
    fin_alpha: np.ndarray  # opacity of the caudal fin
    pectoral_alpha: np.ndarray  # opacity of the pectoral fins (0: not seen, as on most real robots)
    spot_dark: np.ndarray  # eye-spot colour as a fraction of the hull's (1 = no spot)
    spot_r_px: np.ndarray  # eye-spot radius
    snout_white: np.ndarray  # how far the snout's colour goes to white (the real snouts are pale)
    shine: np.ndarray  # strength of the specular stripe along the back
    edge_soft_px: np.ndarray  # blur of the robot's outline (motion, focus): sigma in px
    gain: np.ndarray  # exposure of the hull (> 1 saturates, as the real yellow hulls do)


def random_style(rng: np.random.Generator, n_robots: int) -> RobotStyle:
    """Per-robot looks spanning the synthetic prototype and the real robots (experiments/real)."""

    def u(lo, hi):
        return rng.uniform(lo, hi, n_robots).astype(np.float32)

    def sometimes(p, values):
        return np.where(rng.random(n_robots) < p, values, 0.0).astype(np.float32)

    return RobotStyle(
        slim=u(0.0, 1.0),
        taper=u(0.0, 1.0),
        fin_alpha=u(0.45, 0.95),
        pectoral_alpha=sometimes(0.35, u(0.15, 0.6)),
        spot_dark=1.0 - sometimes(0.8, u(0.1, 0.5)),
        spot_r_px=u(0.9, 2.0),
        snout_white=sometimes(0.6, u(0.2, 0.8)),
        shine=u(0.0, 0.45),
        edge_soft_px=u(0.0, 1.4),
        gain=u(0.9, 1.25),
    )


@dataclass
class Scene:
    camera: Camera
    background: np.ndarray  # (H, W, 3) uint8, static part of the frame
    light: np.ndarray  # (H, W) float32 illumination gain (also applied to the robots)
    haze: np.ndarray  # (H, W) float32 0..1 milky glare over everything (robots too)
    haze_colour: np.ndarray  # (3,) BGR
    caustic_a: np.ndarray  # (H/2 + 2 PAD, W/2 + 2 PAD) float32 zero-mean noise, half resolution
    caustic_b: np.ndarray
    caustic_vel: np.ndarray  # (2, 2) half-res px per frame drift of fields a and b
    glint_mask: np.ndarray  # (H/2, W/2) float32 where glints gather, 0..1 (0 outside the water)
    glint_colour: tuple  # BGR light a full glint adds
    sparkle: np.ndarray  # (H/2, W/2) float32 0..1 static speckle that breaks glints into sparkles
    glint_sharpness: float
    noise: np.ndarray  # (2, H + 2 PAD, W + 2 PAD, 3) uint8 sensor noise (+, -), cropped at random offsets
    blur_sigma: float
    resample: float  # the camera's effective resolution: frames are shrunk by it and enlarged back (1 = sharp)
    hull_texture: np.ndarray  # (H + 2 PAD, W + 2 PAD) float32 zero-mean mottling and glare on the hulls
    jpeg_quality: int
    timestamp: str
    robot_colours: np.ndarray  # (R, 3) BGR per robot
    z_order: np.ndarray  # (R,) drawing order, later = on top
    seed: int
    style: RobotStyle  # per-robot shape and look


def _smooth_noise(rng, h, w, cell):
    """Zero-mean, unit-std noise with features of ~`cell` pixels: (h, w) float32."""
    small = rng.standard_normal((h // cell + 3, w // cell + 3), dtype=np.float32)
    big = cv2.resize(small, ((w // cell + 3) * cell, (h // cell + 3) * cell), interpolation=cv2.INTER_CUBIC)
    big = big[cell : cell + h, cell : cell + w]
    return (big - big.mean()) / (big.std() + 1e-6)


def _pool_masks(camera: Camera, step: int = 1):
    """Per pixel: signed distance to the pool rim (m, > 0 on the water) and pool coordinates x, y (m)."""
    w_m, h_m = camera.pool_wh_m
    a = camera.matrix()
    inv = cv2.invertAffineTransform(a.astype(np.float64))
    # Centres of step x step pixel blocks, in full-resolution pixel coordinates.
    ys, xs = np.mgrid[0 : IMAGE_H // step, 0 : IMAGE_W // step].astype(np.float32) * step + (step - 1) / 2
    inv = inv.astype(np.float32)
    xm = inv[0, 0] * xs + inv[0, 1] * ys + inv[0, 2]
    ym = inv[1, 0] * xs + inv[1, 1] * ys + inv[1, 2]
    edge = np.minimum(np.minimum(xm, np.float32(w_m) - xm), np.minimum(ym, np.float32(h_m) - ym))
    return edge, xm, ym  # metres to the pool rim (negative outside), pool coordinates


def make_scene(rng: np.random.Generator, n_robots: int, camera: Camera | None = None) -> Scene:
    """Draw a random scene: camera, lighting, textures and colours all from `rng`."""
    cam = camera or random_camera(rng)
    # The static background is smooth at the camera's blur, so it is built at half resolution and
    # upsampled: 4x less work per scene, which matters for image sets (one scene per world).
    px = cam.px_per_m / 2  # pixels per metre on the half-resolution grid
    edge_m, xm, ym = _pool_masks(cam, step=2)
    H, W = IMAGE_H // 2, IMAGE_W // 2

    # Uneven illumination: a broad tilt plus a few soft bright and dark patches, and vignetting.
    tilt = rng.uniform(-0.25, 0.25, 2)
    tilt = tilt.astype(np.float32)
    light = 1.0 + tilt[0] * (xm / 3.0 - 0.5) + tilt[1] * (ym / 2.0 - 0.5)
    light += 0.12 * _smooth_noise(rng, H, W, 80)
    r2 = ((xm - 1.5) / 1.8) ** 2 + ((ym - 1.0) / 1.4) ** 2
    light *= 1.0 - rng.uniform(0.05, 0.2) * r2
    light = np.clip(light * rng.uniform(0.9, 1.1), 0.55, 1.35).astype(np.float32)

    # Floor: deep blue with mottling; the real floor is BGR ~ (190-230, 90-130, 55-75).
    floor_col = np.array([rng.uniform(175, 235), rng.uniform(70, 125), rng.uniform(35, 80)], np.float32)
    mottle = _smooth_noise(rng, H, W, 12) * rng.uniform(3, 8) + _smooth_noise(rng, H, W, 2) * rng.uniform(4, 9)
    img = floor_col + mottle[..., None] * np.array([1.0, 0.7, 0.5], np.float32)

    # Wall band: grey-green, brighter towards the rim, a dark seam where it meets the floor.
    wall_col = np.array([rng.uniform(150, 200), rng.uniform(150, 190), rng.uniform(125, 160)], np.float32)
    band = np.clip(1 - edge_m / WALL_BAND_M, 0, 1)[..., None]
    wall = wall_col * (0.8 + 0.35 * band**2) + 8 * _smooth_noise(rng, H, W, 6)[..., None]
    in_band = ((edge_m >= 0) & (edge_m < WALL_BAND_M))[..., None]
    img = np.where(in_band, wall, img)
    seam = np.exp(-(((edge_m - WALL_BAND_M) * px / 1.6) ** 2))[..., None]
    img = img * (1 - 0.45 * seam)

    # Outside the water: cream rim and floor tiles with dark grout lines.
    rim_col = np.array([rng.uniform(175, 215), rng.uniform(185, 220), rng.uniform(185, 225)], np.float32)
    tile = rng.uniform(0.28, 0.4)
    grout = (np.abs(((xm + 0.05) / tile) % 1 - 0.5) > 0.49) | (np.abs(((ym + 0.05) / tile) % 1 - 0.5) > 0.49)
    outside = rim_col * (0.9 + 0.05 * _smooth_noise(rng, H, W, 15)[..., None])
    outside = np.where(grout[..., None], outside * 0.75, outside)
    rim_line = (edge_m < 0) & (edge_m > -0.03)
    outside = np.where(rim_line[..., None], outside * 0.8, outside)
    img = np.where((edge_m < 0)[..., None], outside, img)

    # Divider down the middle of the floor: a dark bar with lighter edges.
    div_x = 1.5 + rng.uniform(-0.02, 0.02)
    d = np.abs(xm - div_x) * px
    on_floor = edge_m > WALL_BAND_M
    # In the real frames it is a ~8 px grey-green band, paler than the water, with darker edges.
    half_w = rng.uniform(1.5, 2.2)  # half-res px
    div_band = np.exp(-((d / half_w) ** 4))[..., None] * on_floor[..., None]
    div_edge = np.exp(-(((d - half_w) / 0.6) ** 2))[..., None] * on_floor[..., None]
    div_col = np.array([rng.uniform(150, 180), rng.uniform(120, 150), rng.uniform(85, 110)], np.float32)
    img = img * (1 - 0.6 * div_band) + 0.6 * div_band * div_col
    img = img * (1 - 0.3 * div_edge)

    img = img * light[..., None]
    # Haze: the bright milky glare of the ceiling lights on the surface, in a few broad patches.
    haze = np.clip(_smooth_noise(rng, H, W, 70) * 0.5 + rng.uniform(-0.7, 0.0), 0, 1) * rng.uniform(0.15, 0.4)
    haze = haze.astype(np.float32)
    haze_col = np.array([rng.uniform(225, 250), rng.uniform(200, 235), rng.uniform(120, 180)], np.float32)
    img = img * (1 - haze[..., None]) + haze[..., None] * haze_col
    full = (IMAGE_W, IMAGE_H)
    background = cv2.resize(np.clip(img, 0, 255).astype(np.uint8), full, interpolation=cv2.INTER_LINEAR)
    light = cv2.resize(light, full, interpolation=cv2.INTER_LINEAR)
    haze = cv2.resize(haze, full, interpolation=cv2.INTER_LINEAR)
    edge_m = cv2.resize(edge_m, full, interpolation=cv2.INTER_LINEAR)
    H, W = IMAGE_H, IMAGE_W

    # Debris and bubbles on the floor: small pale specks, drawn at full resolution.
    speck_col = (235, 225, 200)
    specks = background.copy()
    for _ in range(int(rng.integers(40, 160))):
        c = (int(rng.integers(0, W)), int(rng.integers(0, H)))
        if edge_m[c[1], c[0]] > 0.02:
            cv2.ellipse(
                specks,
                c,
                (int(rng.integers(1, 4)), int(rng.integers(1, 3))),
                float(rng.uniform(0, 180)),
                0,
                360,
                speck_col,
                -1,
                cv2.LINE_AA,
            )
    background = cv2.addWeighted(specks, 0.55, background, 0.45, 0.0)

    # Caustic glints: zero crossings of a sum of two drifting noise fields make bright filaments;
    # a low-frequency mask gathers them in patches like the real reflections of the ceiling lights.
    # They are computed at half resolution (4x cheaper per frame) and upsampled; the optics blur
    # hides the difference.
    h2, w2 = H // 2, W // 2
    ch, cw = h2 + 2 * _PAD, w2 + 2 * _PAD
    cell = int(rng.integers(4, 8))
    ca = _smooth_noise(rng, ch, cw, cell) + 0.5 * _smooth_noise(rng, ch, cw, max(cell // 2, 2))
    cb = _smooth_noise(rng, ch, cw, cell + 2)
    mask = _smooth_noise(rng, h2, w2, 55)
    density = rng.uniform(0.0, 1.0)
    edge_half = cv2.resize(edge_m, (w2, h2), interpolation=cv2.INTER_AREA)
    glint_mask = np.clip((mask + density) * 1.2, 0, 1) * np.clip(edge_half / 0.05, 0, 1)
    glint_mask = (glint_mask * rng.uniform(0.7, 1.0)).astype(np.float32)
    vel = rng.uniform(-0.3, 0.3, (2, 2)).astype(np.float32)
    # Fine sparkle: the real glints are speckled clusters rather than smooth lines.
    sparkle = np.clip(_smooth_noise(rng, h2, w2, 2) * 0.6 + 0.7, 0.0, 1.0).astype(np.float32)
    glint_colour = (235.0, float(rng.uniform(210, 235)), float(rng.uniform(140, 200)))

    noise = np.empty((H + 2 * _PAD, W + 2 * _PAD, 3), np.int16)
    cv2.setRNGSeed(int(rng.integers(1 << 31)))  # cv2's generator: 10x faster than numpy's here
    cv2.randn(noise, 0.0, float(rng.uniform(3.0, 7.0)))
    # Stored as its positive and negative parts so a frame adds noise with two saturating uint8 ops.
    noise = np.stack([np.clip(noise, 0, 255), np.clip(-noise, 0, 255)]).astype(np.uint8)

    # The real frames are softer than their 752x480 (a camera of lower effective resolution, strong
    # JPEG): half of the scenes lose detail by a shrink-and-enlarge of up to 1.7x.
    resample = float(rng.uniform(1.0, 1.7)) if rng.random() < 0.5 else 1.0
    # Hull mottling and glare blotches (the real hulls are anything but flat): fine and coarse noise.
    tex_h, tex_w = H + 2 * _PAD, W + 2 * _PAD
    hull_texture = (
        _smooth_noise(rng, tex_h, tex_w, 3) * rng.uniform(4, 14)
        + np.maximum(_smooth_noise(rng, tex_h, tex_w, 9) - 1.0, 0) * rng.uniform(20, 60)
    ).astype(np.float32)

    palette = rng.integers(0, len(ROBOT_COLOURS), n_robots)
    colours = ROBOT_COLOURS[palette] + rng.uniform(-18, 18, (n_robots, 3)).astype(np.float32)
    return Scene(
        camera=cam,
        background=background,
        light=light,
        haze=haze,
        haze_colour=haze_col,
        caustic_a=ca.astype(np.float32),
        caustic_b=cb.astype(np.float32),
        caustic_vel=vel,
        glint_mask=glint_mask,
        glint_colour=glint_colour,
        sparkle=sparkle,
        glint_sharpness=float(rng.uniform(1.6, 3.0)),
        noise=noise,
        blur_sigma=float(rng.uniform(0.8, 1.5)),
        resample=resample,
        hull_texture=hull_texture,
        jpeg_quality=int(rng.integers(45, 93)),
        timestamp=f"{int(rng.choice([40, 60, 80]))} ms",
        robot_colours=np.clip(colours, 0, 255),
        z_order=rng.permutation(n_robots),
        seed=int(rng.integers(1 << 31)),
        style=random_style(np.random.default_rng(rng.integers(1 << 31)), n_robots),
    )


def _crop(field, offset):
    """Crop the unpadded-size window from a padded field at a (dx, dy) offset, wrapping in the pad."""
    dx = int(np.floor(offset[0])) % (2 * _PAD)
    dy = int(np.floor(offset[1])) % (2 * _PAD)
    h, w = field.shape[0] - 2 * _PAD, field.shape[1] - 2 * _PAD
    return field[dy : dy + h, dx : dx + w]


def water(scene: Scene, t: int) -> np.ndarray:
    """Background with the caustic glints of frame t: (H, W, 3) uint8."""
    a = _crop(scene.caustic_a, scene.caustic_vel[0] * t + _PAD)
    b = _crop(scene.caustic_b, scene.caustic_vel[1] * t + _PAD)
    f = cv2.addWeighted(a, 1.0, b, 0.8, 0.0)
    g = np.clip(1.6 - np.abs(f) * (1.6 * scene.glint_sharpness), 0.0, 1.0)
    # Break the filaments into blotches with the fine part of the other field, as in the real pool.
    breaker = np.clip(b * 1.5 + 0.3, 0.0, 1.0) * scene.sparkle[: g.shape[0], : g.shape[1]]
    g = cv2.multiply(cv2.multiply(cv2.multiply(g, g), breaker), scene.glint_mask)
    # Glints add light: saturating uint8 addition at full size is the cheap way to composite them.
    glints = cv2.merge([g * c for c in scene.glint_colour]).astype(np.uint8)
    return cv2.add(scene.background, cv2.resize(glints, (IMAGE_W, IMAGE_H), interpolation=cv2.INTER_LINEAR))


@dataclass
class RobotGeometry:
    """Pixel geometry of the robots in one frame (from `fishjax.render.geometry`); R robots."""

    body: np.ndarray  # (R, P, 2) outline polygon, px: the prototype's hull
    core: np.ndarray  # (R, P, 2) thinner outline for the lit centre of the hull
    fin: np.ndarray  # (R, 7, 2) caudal fin, forked
    body_slim: np.ndarray  # (R, P, 2) the real robots' slimmer hull, same vertices as `body`
    core_slim: np.ndarray  # (R, P, 2)
    fin_taper: np.ndarray  # (R, 7, 2) a thin tapered fin, same vertices as `fin`
    pectoral: np.ndarray  # (R, 2, 3, 2) the two pectoral fins
    highlight: np.ndarray  # (R, K, 2) specular stripe along the back
    eye: np.ndarray  # (R, 1, 2) dark spot on the head
    keypoints: np.ndarray  # (R, 3, 2) head, body, tail, px
    alive: np.ndarray  # (R,) bool


def to_pixels(geom_m: dict, camera: Camera, alive) -> RobotGeometry:
    """One frame's geometry (arrays (R, k, 2) in metres, from `geometry.geometry_m`) -> pixels."""
    g = {k: camera.to_px(np.asarray(v)) for k, v in geom_m.items()}
    return RobotGeometry(alive=np.asarray(alive, bool), **g)


def robot_shapes(geom: RobotGeometry, style: RobotStyle) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each robot's hull, lit core and fin as its style blends them: (R, P, 2), (R, P, 2), (R, 7, 2) px.

    The silhouette labels (area, box) and the drawing both use these, so they agree."""
    slim = style.slim[:, None, None]
    taper = style.taper[:, None, None]
    body = geom.body + slim * (geom.body_slim - geom.body)
    core = geom.core + slim * (geom.core_slim - geom.core)
    fin = geom.fin + taper * (geom.fin_taper - geom.fin)
    return body, core, fin


_SHIFT = 4  # sub-pixel bits for cv2 drawing
_S = float(1 << _SHIFT)
_SNOUT_VERTICES = 4  # outline samples from the snout back (s <= 3.5 cm) painted by `snout_white`


def _ipts(p):
    return np.round((np.asarray(p) + 0.0) * _S).astype(np.int32)


def draw_robots(img: np.ndarray, scene: Scene, geom: RobotGeometry):
    """Draw robots in the scene's z-order onto img (in place).

    Returns ids (H, W) uint8: 0 = water, k + 1 = robot k on top at that pixel.  The id map covers the
    hull and caudal fin (the pectoral fins are thin and see-through, as in the real frames).
    """
    ids = np.zeros(img.shape[:2], np.uint8)
    H, W = img.shape[:2]
    st = scene.style
    body_px, core_px, fin_px = robot_shapes(geom, st)
    # Everything that can be done for all robots at once is, outside the drawing loop.
    outline = np.concatenate([body_px, fin_px, geom.pectoral.reshape(len(body_px), -1, 2)], axis=1)
    lo = np.maximum(np.floor(outline.min(1)).astype(int) - 5, 0)
    hi = np.minimum(np.ceil(outline.max(1)).astype(int) + 6, [W, H])
    c = np.clip(np.round(geom.keypoints[:, 1]).astype(int), 0, [W - 1, H - 1])
    gain = np.clip(scene.light[c[:, 1], c[:, 0]], 0.8, 1.2)[:, None] * st.gain[:, None]
    haze = 0.7 * scene.haze[c[:, 1], c[:, 0]][:, None]
    col = np.clip(scene.robot_colours * gain, 0, 255) * (1 - haze) + haze * scene.haze_colour
    snout = col + st.snout_white[:, None] * (248.0 - col)
    colours = {
        "col": col,
        "edge": col * 0.88,
        "lit": np.clip(col * 1.04 + 10, 0, 255),
        "shine": col + st.shine[:, None] * (255 - col),
        "spot": col * st.spot_dark[:, None],
        "snout": snout,
    }
    colours = {k: v.tolist() for k, v in colours.items()}
    body_i, core_i, fin_i = _ipts(body_px), _ipts(core_px), _ipts(fin_px)
    fixed = {k: _ipts(getattr(geom, k)) for k in ("pectoral", "highlight", "eye")}
    n_half = body_px.shape[1] // 2
    for k in scene.z_order:
        (x0, y0), (x1, y1) = lo[k], hi[k]
        if not geom.alive[k] or x1 <= x0 or y1 <= y0:
            continue
        roi = img[y0:y1, x0:x1]
        layer = roi.copy()
        o = np.array([x0, y0]) * int(_S)
        body, core, fin = body_i[k] - o, core_i[k] - o, fin_i[k] - o
        # Translucent fins first (the hull covers their roots).
        over = layer.copy()
        cv2.fillPoly(over, [fin], colours["col"][k], cv2.LINE_AA, _SHIFT)
        cv2.addWeighted(over, float(st.fin_alpha[k]), layer, 1.0 - float(st.fin_alpha[k]), 0.0, dst=layer)
        if st.pectoral_alpha[k] > 0:
            over = layer.copy()
            cv2.fillPoly(over, list(fixed["pectoral"][k] - o), colours["col"][k], cv2.LINE_AA, _SHIFT)
            cv2.addWeighted(over, float(st.pectoral_alpha[k]), layer, 1.0 - float(st.pectoral_alpha[k]), 0.0, dst=layer)
        # Hull: slightly darker rim, lit core, a pale snout, a specular stripe on the back, the dark spot.
        cv2.fillPoly(layer, [body], colours["edge"][k], cv2.LINE_AA, _SHIFT)
        cv2.fillPoly(layer, [core], colours["lit"][k], cv2.LINE_AA, _SHIFT)
        if st.snout_white[k] > 0:
            tip = np.concatenate([body[:_SNOUT_VERTICES], body[2 * n_half - _SNOUT_VERTICES :]])
            cv2.fillPoly(layer, [tip], colours["snout"][k], cv2.LINE_AA, _SHIFT)
        cv2.polylines(layer, [fixed["highlight"][k] - o], False, colours["shine"][k], 1, cv2.LINE_AA, _SHIFT)
        if st.spot_dark[k] < 1:
            cv2.circle(
                layer,
                tuple((fixed["eye"][k, 0] - o).tolist()),
                int(st.spot_r_px[k] * _S),
                colours["spot"][k],
                -1,
                cv2.LINE_AA,
                _SHIFT,
            )
        # The robot's pixels replace the water's through a mask whose edge is as soft as its style says.
        mask = np.zeros(roi.shape[:2], np.float32)
        cv2.fillPoly(mask, [body, fin, *(fixed["pectoral"][k] - o)], 1.0, cv2.LINE_AA, _SHIFT)
        if st.edge_soft_px[k] > 0.3:
            mask = cv2.GaussianBlur(mask, (0, 0), float(st.edge_soft_px[k]))
        tex = scene.hull_texture[_PAD + y0 : _PAD + y1, _PAD + x0 : _PAD + x1]
        mask = mask[..., None]
        roi[:] = np.clip((layer + tex[..., None]) * mask + roi * (1.0 - mask) + 0.5, 0, 255).astype(np.uint8)
        # Label map: this robot now owns its hull and fin pixels.
        cv2.fillPoly(ids[y0:y1, x0:x1], [body, fin], int(k) + 1, cv2.LINE_8, _SHIFT)
    return ids


def finish(img: np.ndarray, scene: Scene, t: int) -> np.ndarray:
    """Timestamp, optics blur and sensor noise: (H, W, 3) uint8 -> (H, W, 3) uint8."""
    cv2.putText(img, scene.timestamp, (6, 13), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (40, 40, 215), 1, cv2.LINE_AA)
    img = cv2.GaussianBlur(img, (5, 5), scene.blur_sigma)
    if scene.resample > 1.0:
        small = (round(IMAGE_W / scene.resample), round(IMAGE_H / scene.resample))
        img = cv2.resize(
            cv2.resize(img, small, interpolation=cv2.INTER_AREA), (IMAGE_W, IMAGE_H), interpolation=cv2.INTER_LINEAR
        )
    # Per-frame offsets into the noise bank, from (seed, t): the same frame always gets the same noise.
    dx, dy = (np.random.SeedSequence([scene.seed, t]).generate_state(2) % (2 * _PAD)).tolist()
    plus = scene.noise[0, dy : dy + IMAGE_H, dx : dx + IMAGE_W]
    minus = scene.noise[1, dy : dy + IMAGE_H, dx : dx + IMAGE_W]
    return cv2.subtract(cv2.add(img, plus), minus)
