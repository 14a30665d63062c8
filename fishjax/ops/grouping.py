"""Parsing robots from keypoint peaks, part affinity fields and detected boxes (host, numpy).

OpenPose's bottom-up grouping, restricted by YOLO's top-down boxes (DESIGN.md, TAB parsing):

1. A candidate limb (head->body or body->tail) is a pair of peaks that both lie in one common
   detected box (boxes grown by ``box_margin`` px so a snout just outside a tight box still
   counts). Its score is the line integral of the PAF along the pair (:func:`limb_scores`),
   with OpenPose's penalty for long limbs; pairs shorter than a minimum length are no limbs.
2. Each limb type is a one-to-one matching of peaks, global over the image (not per box, so a
   body gets at most one head and one tail even when boxes overlap). Default: greedy by score,
   as OpenPose. Option: Hungarian (``scipy.optimize.linear_sum_assignment``, largest total
   score). On synthetic scenes greedy was as good as Hungarian on crossings and touching
   robots, and better with spurious peaks: the largest total trades one strong true limb for
   two weaker false ones (tests/test_ops_grouping.py has such a scene).
3. Completion: a body with one limb whose other limb failed (two robots overlapping nearly
   head to head average their fields to ~0 over a long stretch) gets the missing part on weaker
   PAF support plus length and bend (:func:`_complete_limbs`). A lone body never starts a
   robot this way.
4. A robot is a body peak (the anchor: every robot has a body) with its matched head and tail.
   It belongs to one box: the box holding most of its parts (margin included); ties go to a box
   holding the body, then to the higher box score. Its parts are never split between boxes:
   they all stay with the robot even if some lie outside that box. One box may hold several
   robots.
5. Robots with no part in any box are dropped (top-down corrects bottom-up) unless
   ``keep_unboxed``; then pairs of peaks outside every box may be limbs too, and such robots get
   ``box = -1``.

Robot score = box score x pose score, pose score = (sum of the 3 part scores + sum of the 2 limb
scores) / 5, each clipped to [0, 1], a missing part or limb counting 0 (1 for a perfect, whole,
confirmed robot).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import numpy as np

from fishjax.ops.heatmaps import LIMBS, sample_bilinear

__all__ = [
    "ROBOT_LENGTH_PX",
    "LIMB_FRACTIONS",
    "MAX_LIMB_PX",
    "MIN_LIMB_PX",
    "limb_scores",
    "points_in_boxes",
    "match_pairs",
    "group_robots",
    "group_by_limb_scores",
    "fill_missing_parts",
    "HEAD_LENGTH_RANGE",
    "clip_head_length",
    "limb_length_bounds",
    "fit_robot_length",
]

# A robot's length in network px: the default is the platform's at the bundled input scale (95-100
# native px x 416/752); a model trained on other labels carries its own (`TABConfig.robot_length_px`,
# fitted by `fit_robot_length`), and every length gate below scales with it.
ROBOT_LENGTH_PX = 53.0
LIMB_FRACTIONS = (0.55, 0.45)  # head->body, body->tail shares of the length (DESIGN.md)
# How far past its typical length a limb may reach before it is penalised, per limb.  Bending only
# shortens the chords (synthetic labels: body->tail 0.86-1.04x) and robots differ by a few % in
# apparent size.  Head->body 1.5x (a parsed head is held to the rigid range anyway,
# :func:`clip_head_length`); body->tail 1.15x: where two bodies overlap, the other robot's tail
# 1.3-1.45x away on a field that supports it was taken for a robot's own (1.15 vs
# 1.5 on the bundled model: tracking tails' RMSE 4.73 -> 2.38 px on the seed-101 video, touching
# AP50 on the seed-100 stills 0.938 -> 0.948, nothing lower on either test set).
MAX_LIMB_FACTORS = (1.5, 1.15)
# ... and below 0.6x it is no limb: the head is rigid, and a strong bend shortens the body->tail
# chord by well under 40 % (synthetic labels: head->body 0.98-1.04x, body->tail 0.86-1.04x).
MIN_LIMB_FACTOR = 0.6


def limb_length_bounds(robot_length: float = ROBOT_LENGTH_PX) -> dict:
    """{"max_lengths", "min_lengths"}: (2,) px each, the limb-length gates of `group_robots` (and
    `track.grouping.group_scored`) for robots `robot_length` px long."""
    return dict(
        max_lengths=tuple(m * f * robot_length for m, f in zip(MAX_LIMB_FACTORS, LIMB_FRACTIONS)),
        min_lengths=tuple(MIN_LIMB_FACTOR * f * robot_length for f in LIMB_FRACTIONS),
    )


def fit_robot_length(keypoints, visible) -> float:
    """Typical robot length (px) from labels: keypoints (N, 3, 2) head, body, tail and visible (N, 3)
    bool.  The head is rigid, so its median head->body distance / LIMB_FRACTIONS[0] measures the
    length however the bodies bend (synthetic stills: 53.7 network px, 1-99 % of robots 52.1-55.2).
    Raises ValueError without a robot whose head and body are both labelled."""
    keypoints, visible = np.asarray(keypoints, float), np.asarray(visible, bool)
    ok = visible[:, 0] & visible[:, 1]
    if not ok.any():
        raise ValueError("no labelled robot with both head and body visible: cannot measure the robot length")
    return float(np.median(np.linalg.norm(keypoints[ok, 0] - keypoints[ok, 1], axis=-1)) / LIMB_FRACTIONS[0])


MAX_LIMB_PX = limb_length_bounds()["max_lengths"]  # (43.7, 27.4)
MIN_LIMB_PX = limb_length_bounds()["min_lengths"]  # (17.5, 14.3)
# The head is rigid: on the synthetic validation stills (seed 100, 776 robots) head->body is
# 0.98-1.04x its typical length LIMB_FRACTIONS[0] x ROBOT_LENGTH_PX (0.5 and 99.5 percentiles; robots
# differ a little in apparent size between scenes, in one video it is 0.999x throughout). A parsed
# head is held to a slightly wider range of its frame's typical head length (:func:`clip_head_length`).
HEAD_LENGTH_RANGE = (0.96, 1.06)


def limb_scores(
    paf,
    a,
    b,
    stride: float = 4,
    n_samples: int = 10,
    max_length: float = np.inf,
    *,
    min_length: float = 0.0,
    min_fraction: float = 0.0,
    sample_threshold: float = 0.05,
) -> np.ndarray:
    """OpenPose limb scores: mean of PAF . unit(a -> b) at points on the segment a -> b.

    score = mean_t paf(a + t (b - a)) . u  +  min(max_length / |b - a| - 1, 0),
    t = linspace(0, 1, n_samples). The second term (OpenPose's distance prior) penalises limbs
    longer than ``max_length`` (-0.5 at twice the length). Limbs shorter than ``min_length`` are
    no limbs at all (ours): seen from overhead at a fixed height every robot has nearly the same
    limb lengths, and where two robots overlap head to head, a short pair made of one robot's
    body and the other's tail sits on the other robot's field and would otherwise score well.

    Args:
      paf: (H, W, 2) one limb's field at output stride ``stride``.
      a, b: (Na, 2), (Nb, 2) [x, y] input px of the limb's start and end candidates.
      max_length, min_length: input px.
      min_fraction: at least this share of the samples must have a dot product above
        ``sample_threshold`` (OpenPose uses 0.8), else the score is -inf: a line that is strong
        on one half only is not a limb.
    Returns:
      float64 (Na, Nb); -inf for pairs shorter than ``min_length`` (or coincident) and for pairs
      failing ``min_fraction``.
    """
    a = np.asarray(a, np.float64).reshape(-1, 2)
    b = np.asarray(b, np.float64).reshape(-1, 2)
    d = b[None, :, :] - a[:, None, :]  # (Na, Nb, 2)
    length = np.linalg.norm(d, axis=-1)
    u = d / np.maximum(length, 1e-9)[..., None]
    t = np.linspace(0.0, 1.0, n_samples)
    pts = a[:, None, None, :] + t[:, None] * d[:, :, None, :]  # (Na, Nb, n, 2)
    dots = np.sum(sample_bilinear(paf, pts, stride) * u[:, :, None, :], axis=-1)  # (Na, Nb, n)
    with np.errstate(divide="ignore"):
        prior = np.minimum(max_length / length - 1.0, 0.0)
    score = dots.mean(axis=-1) + prior
    ok = (length > 1e-6) & (length >= min_length) & (np.mean(dots > sample_threshold, axis=-1) >= min_fraction)
    return np.where(ok, score, -np.inf)


def points_in_boxes(xy, boxes, margin: float = 0.0) -> np.ndarray:
    """(N, 2) px points inside (M, >=4) xyxy boxes grown by ``margin`` px: bool (N, M)."""
    xy = np.asarray(xy, np.float64).reshape(-1, 2)
    bx = np.asarray(boxes, np.float64)
    bx = bx.reshape(-1, bx.shape[-1] if bx.size else 4)
    x, y = xy[:, None, 0], xy[:, None, 1]
    return (x >= bx[:, 0] - margin) & (x <= bx[:, 2] + margin) & (y >= bx[:, 1] - margin) & (y <= bx[:, 3] + margin)


def match_pairs(weights, allowed, method: Literal["hungarian", "greedy"] = "greedy") -> list[tuple[int, int]]:
    """One-to-one matching of rows to columns over allowed pairs with positive weight.

    "hungarian" maximises the total weight (not the number of pairs: a disallowed pair costs 0,
    the same as leaving both ends unmatched). "greedy" takes pairs by weight, descending, while
    both ends are free (OpenPose).

    Args:
      weights: (Na, Nb) float; allowed: (Na, Nb) bool.
    Returns:
      [(row, col), ...] sorted by row.
    """
    weights = np.asarray(weights, np.float64)
    ok = np.asarray(allowed, bool) & np.isfinite(weights) & (weights > 0)
    if not ok.any():
        return []
    if method == "hungarian":
        from scipy.optimize import linear_sum_assignment  # the one scipy use; imported on need

        rows, cols = linear_sum_assignment(np.where(ok, -weights, 0.0))
        pairs = [(int(r), int(c)) for r, c in zip(rows, cols) if ok[r, c]]
    elif method == "greedy":
        ra, cb = np.nonzero(ok)
        used_a, used_b, pairs = set(), set(), []
        for k in np.argsort(-weights[ra, cb], kind="stable"):
            r, c = int(ra[k]), int(cb[k])
            if r not in used_a and c not in used_b:
                used_a.add(r)
                used_b.add(c)
                pairs.append((r, c))
    else:
        raise ValueError(f"method must be 'hungarian' or 'greedy', got {method!r}")
    return sorted(pairs)


def group_robots(
    peaks: Sequence[np.ndarray],
    pafs,
    boxes,
    stride: float = 4,
    *,
    n_samples: int = 10,
    max_lengths: Sequence[float] = MAX_LIMB_PX,
    min_lengths: Sequence[float] = MIN_LIMB_PX,
    min_limb_score: float = 0.2,
    min_fraction: float = 0.8,
    part_weight: float = 0.1,
    box_margin: float = 5.0,
    min_parts: int = 2,
    keep_unboxed: bool = False,
    unboxed_score: float = 0.5,
    matching: Literal["hungarian", "greedy"] = "greedy",
    complete_limbs: bool = True,
    complete_fraction: float = 0.2,
    max_bend_deg: float = 75.0,
) -> list[dict]:
    """Group keypoint peaks into robots with the PAFs, inside detected boxes (module docstring).

    Args:
      peaks: 3 arrays (N_k, 3) [x, y, score] input px, for head, body, tail (e.g. from
        :func:`fishjax.ops.heatmaps.find_peaks`).
      pafs: (H, W, 4) at output stride ``stride``, channels [head->body dx, dy, body->tail dx, dy].
      boxes: (M, 5) [x0, y0, x1, y1, score] input px, after NMS.
      max_lengths: (2,) px, per limb, beyond which the limb score is penalised; min_lengths: (2,)
        px, below which a pair is no limb (:func:`limb_scores`). Scale both with the robots'
        apparent size if it changes (resized ROI crops, another camera height).
      min_limb_score: a limb's PAF score must reach it.
      min_fraction: share of the PAF samples that must support a limb (:func:`limb_scores`).
      part_weight: the matching weight of a limb is its score + part_weight x the mean of its two
        peaks' scores, so of two equally supported candidates the stronger peak wins (a spurious
        weak peak lying on a real limb does not steal it).
      box_margin: px by which boxes are grown for "lies in the box".
      min_parts: fewer parts than this (a lone body peak by default) is not a robot.
      keep_unboxed: keep robots outside every box (bottom-up only there), with box score
        ``unboxed_score``.
      matching: "greedy" (default) or "hungarian" (:func:`match_pairs`; needs scipy).
      complete_limbs: give a robot that has one confirmed limb its other part on weaker PAF
        evidence plus geometry (:func:`_complete_limbs`). Where two robots cross or overlap
        nearly head to head the averaged PAF cancels over a long stretch, and the limbs there
        fail ``min_fraction``.
      complete_fraction: the share of supporting samples such a completing limb needs.
      max_bend_deg: largest angle between head->body and body->tail for that completion (the
        synthetic labels reach 64 degrees).
    Returns:
      Robots sorted by score (descending), each a dict: "keypoints" float64 (3, 3) [x, y, score]
      (NaN, NaN, 0 for a missing part), "score" float, "box" int index into ``boxes`` (-1 if none).
    """
    parts = [np.asarray(p, np.float64).reshape(-1, 3) for p in peaks]
    if len(parts) != 3:
        raise ValueError(f"need peaks for head, body and tail, got {len(parts)} arrays")
    pafs = np.asarray(pafs)

    def score(l: int, fraction: float) -> np.ndarray:
        pa, pb = parts[LIMBS[l][0]], parts[LIMBS[l][1]]
        return limb_scores(
            pafs[..., 2 * l : 2 * l + 2],
            pa[:, :2],
            pb[:, :2],
            stride,
            n_samples,
            max_lengths[l],
            min_length=min_lengths[l],
            min_fraction=fraction,
        )

    return group_by_limb_scores(
        parts,
        boxes,
        score,
        max_lengths=max_lengths,
        min_lengths=min_lengths,
        min_limb_score=min_limb_score,
        min_fraction=min_fraction,
        part_weight=part_weight,
        box_margin=box_margin,
        min_parts=min_parts,
        keep_unboxed=keep_unboxed,
        unboxed_score=unboxed_score,
        matching=matching,
        complete_limbs=complete_limbs,
        complete_fraction=complete_fraction,
        max_bend_deg=max_bend_deg,
    )


def group_by_limb_scores(
    parts: Sequence[np.ndarray],
    boxes,
    score,
    *,
    max_lengths: Sequence[float],
    min_lengths: Sequence[float],
    min_limb_score: float,
    min_fraction: float,
    part_weight: float,
    box_margin: float,
    min_parts: int,
    keep_unboxed: bool,
    unboxed_score: float,
    matching: Literal["hungarian", "greedy"],
    complete_limbs: bool,
    complete_fraction: float,
    max_bend_deg: float,
) -> list[dict]:
    """Steps 1-5 of the module docstring given a limb scorer: `group_robots` scores limbs by PAF line
    integrals on the host, the tracker's crop path by integrals computed inside its jitted call.

    parts: 3 float64 arrays (N_k, 3) [x, y, score]; boxes (M, 5); score(l, fraction) -> (Na, Nb)
    limb scores of limb l (-inf where no limb) when ``fraction`` of the samples must support it.
    Keywords as in :func:`group_robots`.
    """
    boxes = np.asarray(boxes, np.float64).reshape(-1, 5)
    inside = [points_in_boxes(p[:, :2], boxes, box_margin) for p in parts]  # (N_k, M) each
    outside = [~ins.any(axis=1) for ins in inside]  # (N_k,) in no box

    # links[l][i_from] = (i_to, limb score) for limb l.
    links: list[dict[int, tuple[int, float]]] = []
    weak = []  # per limb (Na, Nb): score under complete_fraction, -inf where not allowed
    for l, (ka, kb) in enumerate(LIMBS):
        pa, pb = parts[ka], parts[kb]
        common = (inside[ka].astype(np.int64) @ inside[kb].T.astype(np.int64)) > 0  # (Na, Nb)
        if keep_unboxed:
            common |= outside[ka][:, None] & outside[kb][None, :]
        s = score(l, min_fraction)
        allowed = common & (s >= min_limb_score)
        w = s + part_weight * (pa[:, None, 2] + pb[None, :, 2]) / 2
        links.append({i: (j, float(s[i, j])) for i, j in match_pairs(w, allowed, matching)})
        if complete_limbs:
            weak.append(np.where(common, score(l, complete_fraction), -np.inf))

    if complete_limbs:
        _complete_limbs(links, parts, weak, min_lengths, max_lengths, max_bend_deg)
    head_of = {j: (i, sc) for i, (j, sc) in links[0].items()}  # body -> (head, score)
    tail_of = links[1]  # body -> (tail, score)
    robots = []
    for j in range(len(parts[1])):
        members = {1: j}  # keypoint type -> peak index
        limb_sc = []
        if j in head_of:
            members[0], sc = head_of[j]
            limb_sc.append(sc)
        if j in tail_of:
            members[2], sc = tail_of[j]
            limb_sc.append(sc)
        if len(members) < min_parts:
            continue
        box, box_score = _choose_box(members, inside, boxes)
        if box < 0:
            if not keep_unboxed:
                continue
            box_score = unboxed_score
        kps = np.full((3, 3), np.nan)
        kps[:, 2] = 0.0
        for k, i in members.items():
            kps[k] = parts[k][i]
        pose = (np.clip(kps[:, 2], 0, 1).sum() + np.clip(limb_sc, 0, 1).sum()) / 5
        robots.append({"keypoints": kps, "score": float(box_score * pose), "box": int(box)})
    robots.sort(key=lambda r: -r["score"])
    return robots


def fill_missing_parts(
    robots: list[dict],
    heatmaps,
    pafs,
    stride: float = 4,
    *,
    robot_length: float = ROBOT_LENGTH_PX,
    search_px: float = 8.0,
    min_peak: float = 0.02,
    min_field: float = 0.2,
    min_support: float = 0.2,
) -> list[dict]:
    """Place the missing head or tail of grouped robots instead of leaving it unknown.

    Where a robot touches another its head or tail peak is often weak (under the peak threshold)
    or its limb fails, so grouping leaves the part out. Every robot has both, and each limb's
    length is nearly fixed (synthetic labels: 0.98-1.04x), so the part is estimated at
    ``LIMB_FRACTIONS[l] * robot_length`` from the body, along the robot's own PAF there (the mean
    field of that limb in the 3x3 cells around the body), or, with no field (``< min_field``),
    straight on from the robot's other limb. The nearest heatmap maximum of at least ``min_peak``
    within ``search_px`` of the estimate, not held by another robot, replaces the estimate. The
    part is left out when the limb's field along the middle of the estimated segment is on
    average below ``min_support`` (on the real frames, out-of-distribution robots otherwise got
    parts far off their bodies; on the synthetic validation stills 0.2 costs 0.002 AP).

    Args:
      robots: from :func:`group_robots` (keypoints in input px, NaN for a missing part).
      heatmaps: (H, W, 3), pafs: (H, W, 4) at output stride ``stride``.
    Returns:
      The robots, each with a new "keypoints" (3, 3) where a part was filled (its score: the
      peak's height if one was found, else 0) and "filled" (list of filled keypoint types).
      Robot scores are unchanged; robots without a body are left alone.
    """
    from fishjax.ops.heatmaps import find_peaks

    hm = np.asarray(heatmaps)
    taken = [
        np.array([r["keypoints"][k, :2] for r in robots if np.isfinite(r["keypoints"][k, 0])]).reshape(-1, 2)
        for k in range(3)
    ]
    cands: dict[int, np.ndarray] = {}
    out = []
    for r in robots:
        kp = r["keypoints"].copy()
        filled = []
        body = kp[1, :2]
        for k, limb, sign in ((0, 0, -1.0), (2, 1, 1.0)):  # head = body - L u(head->body); tail = body + L u
            if np.isfinite(kp[k, 0]) or not np.isfinite(body[0]):
                continue
            other = kp[2 - k, :2]
            ring = body + stride * np.array([(dx, dy) for dx in (-1, 0, 1) for dy in (-1, 0, 1)], np.float64)
            field = sample_bilinear(pafs[..., 2 * limb : 2 * limb + 2], ring, stride).mean(axis=0)
            if np.linalg.norm(field) >= min_field:
                u = sign * _unit(field)
            elif np.isfinite(other[0]):
                u = _unit(body - other)
            else:
                continue
            est = body + LIMB_FRACTIONS[limb] * robot_length * u
            if min_support > 0:
                seg = body + np.linspace(0.2, 0.8, 7)[:, None] * (est - body)
                along = sample_bilinear(pafs[..., 2 * limb : 2 * limb + 2], seg, stride) @ (
                    sign * u
                )  # the field points head->body, body->tail
                if along.mean() < min_support:
                    continue
            if k not in cands:
                cands[k] = find_peaks(hm[..., k], min_peak, 1, stride)
            c = cands[k]
            d = np.linalg.norm(c[:, :2] - est, axis=1) if len(c) else np.zeros(0)
            free = (
                np.all(np.linalg.norm(c[:, None, :2] - taken[k][None], axis=-1) > 2.0, axis=1)
                if len(taken[k])
                else np.ones(len(c), bool)
            )
            ok = np.flatnonzero((d <= search_px) & free)
            if len(ok):
                i = ok[np.argmin(d[ok])]
                kp[k] = c[i]
                taken[k] = np.vstack([taken[k], c[i, :2]])
            else:
                kp[k] = (est[0], est[1], 0.0)
            filled.append(k)
        out.append({**r, "keypoints": kp, "filled": filled})
    return out


def clip_head_length(
    robots: list[dict],
    robot_length: float | None = None,
    length_range: tuple[float, float] = HEAD_LENGTH_RANGE,
    min_robots: int = 3,
) -> list[dict]:
    """Hold each robot's head within the rigid head's length of its body point.

    Where a robot touches another, its head peak often sits short of the true snout, pulled
    towards the body (synthetic validation stills: heads within 6 px of another robot's midline
    have a 5.6 px median error, ~2 px of it along the head's own axis). Such a head is moved along
    the body->head direction to the nearest length in ``length_range x`` the typical head length;
    a head already in range is left exactly as it is, and so is a robot without a body or a head.
    Tails are not touched: the body->tail chord shortens with the bend, and holding it
    (0.88-1.035x) raised the tracked tails' error on a video.

    The typical head length is the median head->body distance of the robots given (one frame's),
    when at least ``min_robots`` have both: every robot of a frame is seen at the same camera scale,
    and that scale varies between recordings. With fewer, nothing is moved. ``robot_length`` given
    instead fixes it at ``LIMB_FRACTIONS[0] x robot_length``. (A fixed length from the weights
    pushed the heads of robots seen 0.85x smaller 2 px out: the current renderer's validation
    stills, seed 201, AP 0.761 with it, 0.880 without the hold, 0.884 with the frame's length.)

    Args:
      robots: dicts with "keypoints" (3, 3) [x, y, score] in input px (NaN for a missing part).
    Returns:
      The robots, with new "keypoints" arrays (scores unchanged).
    """
    heads = [np.asarray(r["keypoints"], np.float64)[:2, :2] for r in robots]
    lengths = np.array([np.linalg.norm(h[0] - h[1]) for h in heads])  # NaN without head or body
    if robot_length is not None:
        typical = LIMB_FRACTIONS[0] * robot_length
    else:
        seen = lengths[np.isfinite(lengths) & (lengths > 1e-6)]
        if len(seen) < min_robots:
            return [{**r, "keypoints": np.array(r["keypoints"], np.float64, copy=True)} for r in robots]
        typical = float(np.median(seen))
    lo, hi = length_range[0] * typical, length_range[1] * typical
    out = []
    for r, length in zip(robots, lengths, strict=True):
        kp = np.array(r["keypoints"], np.float64, copy=True)
        if length > 1e-6 and not lo <= length <= hi:  # False for NaN
            kp[0, :2] = kp[1, :2] + (kp[0, :2] - kp[1, :2]) * (min(max(length, lo), hi) / length)
        out.append({**r, "keypoints": kp})
    return out


def _complete_limbs(links, parts, weak, min_lengths, max_lengths, max_bend_deg: float) -> None:
    """Give bodies with exactly one limb their missing part on weaker evidence; edits ``links``.

    A candidate is a part no robot holds, with a finite ``weak`` score (a common box, length at
    least the minimum, ``complete_fraction`` of the PAF samples supporting it), at most the
    maximum length, bending by at most ``max_bend_deg`` from the robot's other limb. Weight:
    weak score + cos(bend) - |log(length / typical)|, typical = sqrt(min * max); taken greedily.
    The limb keeps its weak score, clipped at 0, so such a robot scores lower than a fully
    confirmed one. Only robots that already have a confirmed limb are completed: a lone body,
    or a spurious one, never starts a robot this way, and a part with no field towards the body
    (a spurious peak, with the real part hidden) is not attached.
    """
    heads, bodies, tails = (p[:, :2] for p in parts)
    head_of = {j: i for i, (j, _) in links[0].items()}
    tail_of = {j: t for j, (t, _) in links[1].items()}
    free = [set(range(len(heads))) - set(links[0]), None, set(range(len(tails))) - set(tail_of.values())]
    cos_min = np.cos(np.deg2rad(max_bend_deg))
    cands = []  # (weight, limb, from index, to index)
    for j in sorted(set(head_of) ^ set(tail_of)):  # bodies with exactly one limb
        if j in tail_of:  # a head is missing: head -> body must continue body -> tail
            ref = _unit(tails[tail_of[j]] - bodies[j])
            pool, limb = [(bodies[j] - heads[i], i, j) for i in free[0] if np.isfinite(weak[0][i, j])], 0
        else:
            ref = _unit(bodies[j] - heads[head_of[j]])
            pool, limb = [(tails[t] - bodies[j], j, t) for t in free[2] if np.isfinite(weak[1][j, t])], 1
        typical = np.sqrt(min_lengths[limb] * max_lengths[limb])
        for d, a, b in pool:
            length = np.linalg.norm(d)
            cos = float(np.dot(d / length, ref))
            if length <= max_lengths[limb] and cos >= cos_min:
                cands.append((weak[limb][a, b] + cos - abs(np.log(length / typical)), limb, a, b))
    done = set()  # (limb, body) pairs completed
    for _, limb, a, b in sorted(cands, key=lambda c: -c[0]):
        part, body = (a, b) if limb == 0 else (b, a)
        if part in free[2 * limb] and (limb, body) not in done:
            free[2 * limb].discard(part)
            done.add((limb, body))
            links[limb][a] = (b, max(float(weak[limb][a, b]), 0.0))


def _unit(v: np.ndarray) -> np.ndarray:
    return v / max(float(np.linalg.norm(v)), 1e-9)


def _choose_box(members: dict[int, int], inside: list[np.ndarray], boxes: np.ndarray) -> tuple[int, float]:
    """The box holding most of a robot's parts (ties: holds the body, then higher score), or -1."""
    if len(boxes) == 0:
        return -1, 0.0
    counts = sum(inside[k][i].astype(np.int64) for k, i in members.items())  # (M,)
    if counts.max() == 0:
        return -1, 0.0
    body_in = inside[1][members[1]].astype(np.int64)
    best = int(np.lexsort((boxes[:, 4], body_in, counts))[-1])
    return best, float(boxes[best, 4])
