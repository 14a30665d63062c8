"""Template matching with a Kalman filter: the paper's traditional tracker (Figs. 9 and 10), no learning.

    python -m fishjax.baselines.template testing/testVideos.json --out tracks.csv
    fishjax eval track --gt testing/testVideos.json --tracks tracks.csv

It starts from the first frame's labels, as the paper's system starts from robots picked by hand.
Each robot gets two templates of its rigid head: square colour patches (`patch_px`) centred at the
fractions `anchors` of the way from the head keypoint to the body keypoint (the snout, and the
junction of the head and the flexible body).  Then, per frame and robot:

1. A first-order (constant-velocity) Kalman filter per template centre predicts where it is.
2. Both first-frame templates are turned by the robot's predicted change of heading (templates
   blended with the current frame instead drift off the robot within tens of frames).
3. The first is searched in a window of +-`search_px` around its prediction by normalised
   cross-correlation (cv2.TM_CCOEFF_NORMED), its peak refined to sub-pixel by a parabola.  The
   second is searched likewise, but only on the circle of the rigid head's first-frame spacing
   (+-`rigid_tol_px`) around the first's match: on a uniform body a template slides along the body
   axis, so only its direction from the first is trusted.
   The robot is detected when both scores reach `min_score`; the filters then take the matches.
   Otherwise it is a miss, and the filters coast on their prediction.
4. Head and body are the linear combination of the two centres that the anchors fix.  The tail
   is extrapolated behind the body along the head->body axis, at the first frame's body->tail
   length: the flexible body is not modelled.

A robot missed in more than `max_coast` frames in a row is lost for good: it gets no more rows and
no more search.  Nothing finds it again, as nothing found it in the first place; that is how this
kind of system fails in collisions.

Rows are the csv of `fishjax track` (`fishjax.track.pipeline.CSV_COLUMNS`, native px), so
`fishjax eval track` scores them unchanged.  A coasting robot's missed frame is written at its
prediction with score 0 (as `fishjax track` writes a hidden robot); a detected one carries the
lower of its two scores; the first frame carries its labels with score 1.

The Kalman filter is the model of `fishjax.iol.kalman` (state [x, y, vx, vy], white-acceleration
noise `q_px2`, position noise `r_px2`; tests check the two agree), in numpy and batched over all
template centres at once: this loop is host-side OpenCV, and it would spend its time dispatching
small JAX calls.
"""

from __future__ import annotations

import csv
import json
import time
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np

_P0_VEL_PX2 = 100.0  # prior velocity variance of a new track, (10 px/frame)^2, as fishjax.iol.kalman


@dataclass(frozen=True)
class TemplateConfig:
    """The baseline's few numbers (px of the native frame, frames).  patch_px, min_score and max_coast
    were picked on synthetic videos of seeds 102-105, not the test video (experiments/paper/template_tune.py)."""

    patch_px: int = 17  # template side, odd
    anchors: tuple[float, float] = (0.2, 0.8)  # template centres, fractions of the way head -> body
    search_px: int = 10  # window half-margin around a predicted centre
    min_score: float = 0.6  # NCC below this is a miss
    rigid_tol_px: float = 4.0  # the second match lies this close to the circle of the first-frame spacing
    max_coast: int = 12  # misses in a row after which a robot is lost for good
    q_px2: float = 0.5  # Kalman white-acceleration variance, px^2/frame^3
    r_px2: float = 1.0  # Kalman position variance of a match, px^2


# ---------------------------------------------------------------------------------------------
# first-order Kalman filter, batched over N points
# ---------------------------------------------------------------------------------------------
def _f_matrix() -> np.ndarray:
    f = np.eye(4)
    f[0, 2] = f[1, 3] = 1.0  # x_{t+1} = x_t + v_t, dt = 1 frame
    return f


def _q_matrix(q_px2: float) -> np.ndarray:
    i2 = np.eye(2)
    return q_px2 * np.block([[i2 / 3, i2 / 2], [i2 / 2, i2]])


def kalman_init(z_px: np.ndarray, r_px2: float) -> tuple[np.ndarray, np.ndarray]:
    """Tracks starting at positions z_px (N, 2) at rest -> state x (N, 4), covariance p (N, 4, 4)."""
    z_px = np.asarray(z_px, float)
    x = np.concatenate([z_px, np.zeros_like(z_px)], axis=1)
    p = np.tile(np.diag([r_px2, r_px2, _P0_VEL_PX2, _P0_VEL_PX2]), (len(z_px), 1, 1))
    return x, p


def kalman_predict(x: np.ndarray, p: np.ndarray, q_px2: float) -> tuple[np.ndarray, np.ndarray]:
    """One frame ahead: x (N, 4), p (N, 4, 4) -> prior x (N, 4), p (N, 4, 4)."""
    f = _f_matrix()
    return x @ f.T, f @ p @ f.T + _q_matrix(q_px2)


def kalman_update(x, p, z_px, r_px2: float, mask) -> tuple[np.ndarray, np.ndarray]:
    """Take positions z_px (N, 2) where mask (N,) bool: x (N, 4), p (N, 4, 4) -> posterior x, p
    (unchanged where not mask)."""
    s = p[:, :2, :2] + r_px2 * np.eye(2)  # (N, 2, 2)
    k = p[:, :, :2] @ np.linalg.inv(s)  # (N, 4, 2)
    x_new = x + (k @ (np.asarray(z_px, float) - x[:, :2])[..., None])[..., 0]
    i_kh = np.eye(4) - k @ np.eye(2, 4)
    p_new = i_kh @ p @ i_kh.transpose(0, 2, 1) + r_px2 * k @ k.transpose(0, 2, 1)  # Joseph form
    m = np.asarray(mask, bool)
    return np.where(m[:, None], x_new, x), np.where(m[:, None, None], p_new, p)


# ---------------------------------------------------------------------------------------------
# geometry of the rigid head
# ---------------------------------------------------------------------------------------------
def template_centres(kps_px: np.ndarray, anchors) -> np.ndarray:
    """Keypoints (R, >=2, 2) px -> the two template centres (R, 2, 2): head + a * (body - head)."""
    head, body = kps_px[:, 0, :2], kps_px[:, 1, :2]
    a = np.asarray(anchors, float)[None, :, None]  # (1, 2, 1)
    return head[:, None] + a * (body - head)[:, None]


def head_body_from_centres(centres_px: np.ndarray, anchors) -> tuple[np.ndarray, np.ndarray]:
    """The inverse of `template_centres`: centres (R, 2, 2) px -> head (R, 2), body (R, 2)."""
    a0, a1 = anchors
    head_to_body = (centres_px[:, 1] - centres_px[:, 0]) / (a1 - a0)
    head = centres_px[:, 0] - a0 * head_to_body
    return head, head + head_to_body


def extrapolate_tail(head_px: np.ndarray, body_px: np.ndarray, tail_len_px: np.ndarray) -> np.ndarray:
    """Tail (R, 2): tail_len_px (R,) behind the body along the head->body axis."""
    u = body_px - head_px
    u = u / np.maximum(np.linalg.norm(u, axis=1, keepdims=True), 1e-9)
    return body_px + tail_len_px[:, None] * u


# ---------------------------------------------------------------------------------------------
# matching
# ---------------------------------------------------------------------------------------------
def cut_patch(image: np.ndarray, centre_px, side: int) -> np.ndarray:
    """(side, side, C) float32 patch of image (H, W, C) centred at centre_px (2,), sub-pixel
    (bilinear); outside the image the border pixels are repeated."""
    img = image if image.dtype in (np.uint8, np.float32) else image.astype(np.float32)
    patch = cv2.getRectSubPix(img, (side, side), (float(centre_px[0]), float(centre_px[1])))
    return patch.astype(np.float32).reshape(side, side, -1)


def subpixel_peak(score: np.ndarray, at=None) -> tuple[float, float, float]:
    """Peak of a score map (h, w) (or the cell `at` = (row, col)) -> (col, row) refined by a parabola
    through it and its neighbours on each axis (at most half a cell, not past the map's edge), and
    the peak score."""
    score = np.nan_to_num(score, nan=-1.0, posinf=-1.0, neginf=-1.0)
    row, col = np.unravel_index(int(np.argmax(score)), score.shape) if at is None else at
    peak = float(score[row, col])

    def offset(lo, mid, hi):
        curv = lo - 2 * mid + hi
        return float(np.clip(0.5 * (lo - hi) / curv, -0.5, 0.5)) if curv < 0 else 0.0

    dx = offset(score[row, col - 1], peak, score[row, col + 1]) if 0 < col < score.shape[1] - 1 else 0.0
    dy = offset(score[row - 1, col], peak, score[row + 1, col]) if 0 < row < score.shape[0] - 1 else 0.0
    return col + dx, row + dy, peak


def _score_map(image, template, centre_px, search_px):
    """(integer window centre (2,), NCC map (2m+1, 2m+1) or None in a window without contrast)."""
    s = template.shape[0]
    c = np.round(np.asarray(centre_px, float))  # an integer centre keeps the score map on the pixel grid
    window = cut_patch(image, c, s + 2 * search_px)
    if float(window.std()) < 1e-3:  # a flat window: NCC is undefined there, and nothing is found
        return c, None
    return c, cv2.matchTemplate(window, template.astype(np.float32), cv2.TM_CCOEFF_NORMED)


def match_template(image: np.ndarray, template: np.ndarray, centre_px, search_px: int) -> tuple[np.ndarray, float]:
    """Search template (S, S, C) in image (H, W, C) within +-search_px of centre_px (2,) ->
    (the best centre (2,) px, its NCC score in [-1, 1]; 0 in a window without contrast)."""
    c, score = _score_map(image, template, centre_px, search_px)
    if score is None:
        return c, 0.0
    col, row, peak = subpixel_peak(score)
    return c + np.array([col - search_px, row - search_px]), float(np.clip(peak, -1.0, 1.0))


def match_on_ring(
    image: np.ndarray, template: np.ndarray, centre_px, search_px: int, ring_centre_px, radius_px: float, tol_px: float
) -> tuple[np.ndarray, float]:
    """As `match_template`, but only at centres within tol_px of the circle of radius_px around
    ring_centre_px (2,), and the answer put on that circle: the rigid head's second template, whose
    distance to the first is known.  Its along-the-body position is ill-defined (a uniform body
    slides along itself); its direction from the first is what it gives.  -> (centre (2,), score)."""
    c, score = _score_map(image, template, centre_px, search_px)
    if score is None:
        return c, 0.0
    m = np.arange(-search_px, search_px + 1, dtype=float)
    dx, dy = np.meshgrid(c[0] + m - ring_centre_px[0], c[1] + m - ring_centre_px[1])
    ring = np.abs(np.hypot(dx, dy) - radius_px) <= tol_px  # (2m+1, 2m+1), rows = y
    if not ring.any():
        return c, 0.0
    masked = np.where(ring, np.nan_to_num(score, nan=-1.0), -np.inf)
    at = np.unravel_index(int(np.argmax(masked)), masked.shape)
    col, row, peak = subpixel_peak(score, at)
    d = c + np.array([col - search_px, row - search_px]) - ring_centre_px
    on_ring = ring_centre_px + radius_px * d / max(float(np.linalg.norm(d)), 1e-9)
    return on_ring, float(np.clip(peak, -1.0, 1.0))


# ---------------------------------------------------------------------------------------------
# the tracker: a state and one step
# ---------------------------------------------------------------------------------------------
def heading(centres_px: np.ndarray) -> np.ndarray:
    """(R,) angle of the head -> body direction, radians, atan2 in image axes (y down), from the
    two template centres (R, 2, 2)."""
    d = centres_px[:, 1] - centres_px[:, 0]
    return np.arctan2(d[:, 1], d[:, 0])


def rotated_template(patch0: np.ndarray, turn_rad: float, side: int) -> np.ndarray:
    """The central (side, side, C) float32 square of patch0 (B, B, C) (B odd, >= side * sqrt 2)
    turned by turn_rad about its centre (positive: from +x toward +y in image axes)."""
    b = patch0.shape[0]
    c = (b - 1) / 2
    # cv2's positive angle turns from +x toward -y (counter-clockwise on screen): hence the minus
    m = cv2.getRotationMatrix2D((c, c), -np.degrees(turn_rad), 1.0)
    turned = cv2.warpAffine(patch0, m, (b, b), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    lo = (b - side) // 2
    return turned.reshape(b, b, -1)[lo : lo + side, lo : lo + side]


@dataclass(frozen=True)
class TemplateState:
    patches0: np.ndarray  # (R, 2, B, B, C) float32: first-frame patches around each template centre
    heading0_rad: np.ndarray  # (R,) the robots' first-frame headings
    x: np.ndarray  # (R * 2, 4) Kalman state of each template centre [x, y, vx, vy], px, px/frame
    p: np.ndarray  # (R * 2, 4, 4) its covariance
    spacing_px: np.ndarray  # (R,) distance between a robot's two template centres in the first frame
    tail_len_px: np.ndarray  # (R,) body->tail length in the first frame
    misses: np.ndarray  # (R,) int: frames missed in a row
    lost: np.ndarray  # (R,) bool: lost for good
    track_ids: np.ndarray  # (R,) int


@dataclass(frozen=True)
class TemplateResult:
    kps: np.ndarray  # (R, 3, 2) head, body, tail px
    scores: np.ndarray  # (R,) match score when detected, 0 when missed (coasting) or lost
    detected: np.ndarray  # (R,) bool
    reported: np.ndarray  # (R,) bool: not lost (a row is written)


def _big_side(side: int) -> int:
    """An odd side whose central side x side square stays inside the patch at any turn."""
    k = int(np.ceil((np.sqrt(2) - 1) * side / 2)) + 1
    return side + 2 * k


def init_state(image: np.ndarray, kps_px: np.ndarray, track_ids, cfg: TemplateConfig) -> TemplateState:
    """Templates and filters from the first frame image (H, W, C) and its labels kps_px (R, 3, >=2)."""
    kps_px = np.asarray(kps_px, float)[..., :2]
    centres = template_centres(kps_px, cfg.anchors)  # (R, 2, 2)
    big = _big_side(cfg.patch_px)
    x, p = kalman_init(centres.reshape(-1, 2), cfg.r_px2)
    n = len(kps_px)
    return TemplateState(
        patches0=np.stack([[cut_patch(image, c, big) for c in pair] for pair in centres]),
        heading0_rad=heading(centres),
        x=x,
        p=p,
        spacing_px=np.linalg.norm(centres[:, 1] - centres[:, 0], axis=1),
        tail_len_px=np.linalg.norm(kps_px[:, 2] - kps_px[:, 1], axis=1),
        misses=np.zeros(n, int),
        lost=np.zeros(n, bool),
        track_ids=np.asarray(track_ids, int),
    )


def _keypoints(centres_px: np.ndarray, state: TemplateState, cfg: TemplateConfig) -> np.ndarray:
    head, body = head_body_from_centres(centres_px, cfg.anchors)
    return np.stack([head, body, extrapolate_tail(head, body, state.tail_len_px)], axis=1)


def template_step(state: TemplateState, image: np.ndarray, cfg: TemplateConfig) -> tuple[TemplateState, TemplateResult]:
    """One frame: predict, match both templates of every robot not lost, update (module docstring)."""
    n = len(state.lost)
    xp, pp = kalman_predict(state.x, state.p, cfg.q_px2)
    pred = xp[:, :2].reshape(n, 2, 2)
    turn = heading(pred) - state.heading0_rad  # (R,) the templates are turned to the predicted heading
    found = pred.copy()  # (R, 2, 2) matched centres
    score = np.zeros((n, 2))
    for r in np.flatnonzero(~state.lost):
        t0, t1 = (rotated_template(state.patches0[r, k], turn[r], cfg.patch_px) for k in range(2))
        found[r, 0], score[r, 0] = match_template(image, t0, pred[r, 0], cfg.search_px)
        found[r, 1], score[r, 1] = match_on_ring(
            image, t1, pred[r, 1], cfg.search_px, found[r, 0], state.spacing_px[r], cfg.rigid_tol_px
        )
    hit = ~state.lost & (score.min(axis=1) >= cfg.min_score)
    x, p = kalman_update(xp, pp, found.reshape(-1, 2), cfg.r_px2, np.repeat(hit, 2))
    centres = x[:, :2].reshape(n, 2, 2)
    misses = np.where(hit, 0, state.misses + 1)
    lost = state.lost | (misses > cfg.max_coast)
    result = TemplateResult(
        kps=_keypoints(centres, state, cfg),
        scores=np.where(hit, score.min(axis=1), 0.0),
        detected=hit,
        reported=~lost,
    )
    return replace(state, x=x, p=p, misses=misses, lost=lost), result


# ---------------------------------------------------------------------------------------------
# a whole video -> tracks.csv
# ---------------------------------------------------------------------------------------------
def first_frame_labels(gt_json) -> tuple[np.ndarray, np.ndarray, str]:
    """The labels the tracker starts from: keypoints (R, 3, 2) px, track ids (R,) and the file
    name of the video's first frame (playback order)."""
    from fishjax.data.coco import load_coco, video_frames

    frames = video_frames(load_coco(gt_json, on_error="skip"))
    if not frames:
        raise ValueError(f"{gt_json}: no usable frames")
    first = frames[0]
    if not len(first.keypoints):
        raise ValueError(f"{gt_json}: the first frame ({first.file_name}) has no robots to start from")
    ids = first.track_ids if (first.track_ids >= 0).all() else np.arange(len(first.keypoints))
    return first.keypoints[..., :2].astype(float), ids, first.file_name


def _row(frame: int, name: str, tid: int, kp: np.ndarray, score: float) -> list:
    return [frame, name, tid, *(f"{v:.2f}" for v in kp.reshape(-1)), f"{score:.4f}"]


def track_template(
    gt_json, out_csv, cfg: TemplateConfig = TemplateConfig(), max_frames: int | None = None, source=None
) -> dict:
    """Track the video of gt_json (its frames, or `source`'s, starting from gt_json's first frame's
    labels) into out_csv; write `<stem>.summary.json` beside it and return that summary: frames,
    rows, when each robot was lost, per-frame median ms (decode, match, total), fps."""
    from fishjax.track.pipeline import CSV_COLUMNS, summary_path
    from fishjax.track.sources import open_source

    kps0, ids, first_name = first_frame_labels(gt_json)
    src = open_source(source if source is not None else gt_json, max_frames=max_frames)
    out_csv = Path(out_csv)
    out_csv.parent.mkdir(parents=True, exist_ok=True)
    state, times, lost_at, n_rows, n_frames = None, [], {}, 0, 0
    t_start = time.perf_counter()
    with out_csv.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(CSV_COLUMNS)
        for frame in src:
            t0 = time.perf_counter()
            if state is None:
                if frame.file_name != first_name:
                    raise ValueError(f"the source starts at {frame.file_name}, the labels at {first_name}")
                state = init_state(frame.image, kps0, ids, cfg)
                ones = np.ones(len(ids), bool)
                result = TemplateResult(kps0, ones.astype(float), ones, ones)
            else:
                was_lost = state.lost
                state, result = template_step(state, frame.image, cfg)
                for r in np.flatnonzero(state.lost & ~was_lost):
                    lost_at[int(ids[r])] = frame.index
            times.append((frame.decode_s, time.perf_counter() - t0))
            rows = [
                _row(frame.index, frame.file_name, int(ids[r]), result.kps[r], float(result.scores[r]))
                for r in np.flatnonzero(result.reported)
            ]
            writer.writerows(rows)
            n_rows += len(rows)
            n_frames += 1
    wall_s = time.perf_counter() - t_start
    t = np.array(times).reshape(-1, 2)
    total_ms = 1e3 * float(np.median(t.sum(axis=1))) if len(t) else float("nan")
    summary = {
        "source": str(src.name),
        "frames": n_frames,
        "rows": n_rows,
        "robots": len(ids),
        "lost_at_frame": {str(k): v for k, v in sorted(lost_at.items())},
        "median_ms": {
            "decode": round(1e3 * float(np.median(t[:, 0])), 3) if len(t) else None,
            "match": round(1e3 * float(np.median(t[:, 1])), 3) if len(t) else None,
            "total": round(total_ms, 3),
        },
        "fps": round(1e3 / total_ms, 2) if total_ms > 0 else None,
        "wall_s": round(wall_s, 2),
        "fps_wall": round(n_frames / max(wall_s, 1e-9), 2),
        "config": {k: v for k, v in cfg.__dict__.items()},
    }
    summary_path(out_csv).write_text(json.dumps(summary))
    return summary


def main(argv=None) -> int:
    import argparse

    ap = argparse.ArgumentParser(
        prog="python -m fishjax.baselines.template",
        description="Double-template matching of the rigid head with a first-order Kalman filter, started from "
        "the first frame's labels (no learning) -> tracks.csv in the format of `fishjax track`.",
    )
    ap.add_argument("gt", help="COCO video json: its frames are tracked, its first frame's labels start the tracks")
    ap.add_argument("--out", required=True, help="tracks.csv; a <stem>.summary.json goes beside it")
    ap.add_argument("--max-frames", type=int, default=None)
    defaults = TemplateConfig()
    for name in ("min_score", "search_px", "max_coast", "patch_px"):
        kind = type(getattr(defaults, name))
        ap.add_argument("--" + name.replace("_", "-"), type=kind, default=getattr(defaults, name))
    ap.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    args = ap.parse_args(argv)
    cfg = replace(defaults, **{k: getattr(args, k) for k in ("min_score", "search_px", "max_coast", "patch_px")})
    s = track_template(args.gt, args.out, cfg, max_frames=args.max_frames)
    if args.json:
        print(json.dumps(s))
    else:
        lost = ", ".join(f"robot {k} at frame {v}" for k, v in s["lost_at_frame"].items()) or "none"
        print(f"{s['frames']} frames, {s['rows']} rows -> {args.out}; lost: {lost}")
        print(
            f"median ms per frame {s['median_ms']['total']:.2f} (decode {s['median_ms']['decode']:.2f}); {s['fps']:.0f} fps"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
