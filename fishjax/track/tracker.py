"""The tracking loop of the paper's Fig. 5: TAB detections, IOL predictions, identities.

The tracker's memory is a `TrackerState` (numpy arrays per track slot); one frame is
`track_step(state, detections, path, frame_wh, cfg) -> (state, StepUpdate)`, after `choose_path`
and `roi_centres` said which detections to ask the detector (a `detector.Detector`) for.
`Tracker` drives them: detector, state, and the next-frame predictor (IOL or Kalman).

Per frame t (`Tracker.step`):

1. Path.  The whole frame goes through TAB on the first frame, every `full_every` frames, when a
   track went missing in the last frame or an unexplained robot showed up in a crop, while fewer
   robots are tracked than expected (exactly-N mode) every `retry_every` frames, and when there
   are more tracks than ROI slots.  Otherwise: one crop per track around its IOL-predicted body
   point, all crops through TAB in one fixed-shape batch (`detector.TABDetector.rois`).
2. Detections from overlapping crops are deduplicated (a robot seen whole wins over a cut copy).
3. Association, Hungarian (`scipy.optimize.linear_sum_assignment`) in stages:
   a. tracks seen in the last frame: cost = mean squared Mahalanobis distance of the detected
      keypoints under the predicted Gaussians (IOL covariance + a `floor_px` detection-noise
      floor), gated on the body point (d^2 < `gate_d2` and < `max_jump_px`);
   b. tracks missing for k frames: body distance to their k-step-ahead prediction (IOL fed back
      its own means) within a radius that grows with k;
   c. exactly-N mode, all N identities issued: a confident detection nobody explains is the
      missing robot that re-entered, wherever it is (nearest last position).
   Left-over confident whole robots start new identities (up to N, or `max_tracks`).
4. Heading continuity: a detection whose head->tail direction points against the track's
   (predicted, or last seen for a missing track) is a head/tail flip: it is matched with head and
   tail swapped, and counted (`stats["flips_corrected"]`); if the swapped robot does not fit the
   prediction either, it is rejected.  No flip is accepted silently.  Whether the track itself is
   the wrong way round is a vote (`heading_vote`): each matched detection that shows an end votes
   for the track's heading (+1) or against it (-1, a flip it corrected), and so does the track's
   motion while it moves tail first (robots swim head first; -1); the sum saturates at
   `heading_cap`, and the track turns round when it reaches `-heading_turn`.  One bad frame never
   turns a track; a track that every later detection contradicts turns within a few frames.
5. One IOL step for all track slots (matched ones observe their keypoints, the others are fed
   back their prediction) gives the Gaussians for frame t + 1.

Every px figure of `TrackerConfig` (and IOL's training) is for the camera's 752x480 frames. A
frame of another size showing the same view (robots the same size in the network's input) is
tracked in 752x480-frame px: detections are divided by `detector.frame_scale(frame hw)` on the
way in, and the poses reported multiplied by it on the way out (frame px, as always).

Identities are kept through collisions (the gate and the predicted covariance), through short
occlusions (stage b) and across leaving and re-entering the view (stage b with a growing radius,
stage c in exactly-N mode; with N unknown a lost identity waits `max_lost` frames).
"""

from __future__ import annotations

import dataclasses
import time
import warnings
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment

from fishjax.track.detector import Detections, Detector, dedupe

BIG = 1e9
SWAP = np.array([2, 1, 0])  # head <-> tail


@dataclass(frozen=True)
class TrackerConfig:
    robots: int | None = None  # exactly-N mode: the number of robots when it is known
    full_every: int = 25  # K: the whole frame at least this often (frames); 0 = only when needed
    crop: int = 96  # ROI side, network px (0.553 net px per native px: 173 native px)
    max_tracks: int = 8  # track slots (IOL batch, ROI slots) when N is unknown
    floor_px: float = 3.0  # detection noise added to the predicted covariance, px std
    gate_d2: float = 16.0  # body Mahalanobis gate (chi^2, 2 dof: p = 0.9997)
    max_jump_px: float = 25.0  # body gate in px whatever the covariance says
    reacquire_px: float = 30.0  # body radius for a track missing 1 frame ...
    grow_px: float = 6.0  # ... growing by this per further missing frame ...
    max_reacquire_px: float = 150.0  # ... up to this
    bridge_frames: int = 10  # a missing track keeps its crop and its heading check this long
    retry_every: int = 5  # whole frame this often while robots are missing
    max_lost: int = 75  # N unknown: frames a missing identity waits for re-entry
    new_score: float = 0.3  # robot score to start (or re-enter) an identity
    dedupe_px: float = 12.0  # bodies closer than this are one robot
    coast_frames: int = 5  # a track missing up to this many frames is reported at its prediction (score 0)
    # heading vote (module docstring, 4): +-1 per matched detection that shows an end, -1 per frame
    # the track moves tail first; the track turns round at -heading_turn, the sum saturates at heading_cap
    heading_cap: int = 4  # a well-seen track needs heading_cap + heading_turn contrary frames to turn
    heading_turn: int = 2  # a new track (sum 0) needs 2 (one bad frame never turns a track)
    # tail first: the body moved >= back_px backwards along the track's head->tail axis over
    # back_frames frames (and mostly along it), back_checks frames running; a robot pushed in a
    # collision does that too, which is why motion is one vote, not a decision
    back_frames: int = 10
    back_px: float = 12.0  # simulated robots: at most 9.4 px backwards in 10 frames (collisions)
    back_checks: int = 3
    robot_px: float = 97.0  # robot length head to tail in 752x480-frame px (parts implying another size are hidden)
    complete_after: int = 2  # a part unseen for more frames is completed from the body (see _complete_parts)
    # two robots seen as one detection (one slides under the other): a seen track left without a
    # detection, whose predicted body is within merge_px both of a track that took a detection
    # and of that detection's body, is inside that detection: it coasts on its IOL k-step
    # prediction (reported, score 0, identity kept, no whole-frame retry) for up to merge_frames
    # frames, and takes part in the joint assignment of seen tracks when the pair separates
    merge_px: float = 30.0  # 0 = no merge rule (40 made plain misses near a neighbour "merges" under heavy noise)
    merge_frames: int = 15
    # ... and the track that holds such a detection takes only its ends (head, tail) that fit its
    # own prediction (d^2 < merge_gate_d2) better than any part of the coasting track's, and
    # keeps its body on its prediction: a merged detection mixes the two robots (one's head, a
    # body point sliding between them, seed 101) and would drag the track onto the other robot
    merge_gate_d2: float = 4.0  # 0 = take the merged detection as it is


@dataclass
class FrameResult:
    index: int
    file_name: str
    path: str  # "full" | "roi"
    track_ids: np.ndarray  # (M,) ids seen in this frame
    kps: np.ndarray  # (M, 3, 3) [x, y, score] native px (hidden parts score 0)
    scores: np.ndarray  # (M,)
    times: dict = field(default_factory=dict)  # seconds per stage


def _direction(kps_xy: np.ndarray, vis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3, 2), (N, 3) -> unit head - tail direction (N, 2), valid (N,) (both seen, apart)."""
    d = kps_xy[:, 0] - kps_xy[:, 2]
    n = np.linalg.norm(d, axis=-1)
    ok = vis[:, 0] & vis[:, 2] & (n > 1e-3)
    return d / np.maximum(n, 1e-3)[:, None], ok


def association_cost(det_xy, det_vis, mean, cov, ready, ref_dir, ref_ok, cfg: TrackerConfig, trusted=None):
    """Cost of explaining detection d by track t: flip-aware, gated, robust to a wrong part.

    det_xy (D, 3, 2), det_vis (D, 3) bool, mean (T, 3, 2) px, cov (T, 3, 2, 2) px^2, ready (T,),
    ref_dir (T, 2) unit head - tail direction, ref_ok (T,).

    Orientation: the head->tail heading decides (against the track's = head and tail swapped);
    without one (an end not seen), the better-fitting orientation.  A part whose squared
    Mahalanobis distance exceeds `gate_d2` is not used (dropped from the match); a swap whose
    swapped ends do not both fit is refused, and the match keeps the body only.  The cost is the
    mean over the detected parts of min(d^2, gate_d2) (a dropped part costs the cap), and the
    body gates the pair (d^2 < gate_d2 and < max_jump_px).
    trusted (T, 3) bool, default all: parts whose prediction rests on a recent sighting; only those
    can drop a detected part (a prediction that rests on completion must not lock itself in by
    refusing the part that would correct it).
    Returns cost (D, T) (BIG = not allowed), swap (D, T) bool, keep (D, T, 3) bool (parts to use,
    in the chosen orientation).
    """
    trusted = np.ones(mean.shape[:2], bool) if trusted is None else np.asarray(trusted, bool)
    floor = cfg.floor_px**2 * np.eye(2)
    loose = (cfg.max_jump_px / 2) ** 2 * np.eye(2)
    cov_eff = np.where(ready[:, None, None, None], cov, loose) + floor  # (T, 3, 2, 2)
    inv = np.linalg.inv(cov_eff)
    cap = cfg.gate_d2

    def d2_of(xy):  # (D, T, 3)
        diff = xy[:, None] - mean[None]  # (D, T, 3, 2)
        return np.einsum("dtki,tkij,dtkj->dtk", diff, inv, diff), np.linalg.norm(diff, axis=-1)

    vis_o, vis_s = det_vis[:, None], det_vis[:, SWAP][:, None]  # (D, 1, 3)
    d2_o, px_o = d2_of(det_xy)
    d2_s, px_s = d2_of(det_xy[:, SWAP])
    nvis = np.maximum(det_vis.sum(1), 1)[:, None]  # (D, 1)
    cost_o = np.where(vis_o, np.minimum(d2_o, cap), 0.0).sum(-1) / nvis
    cost_s = np.where(vis_s, np.minimum(d2_s, cap), 0.0).sum(-1) / nvis
    ddir, dok = _direction(det_xy, det_vis)
    cos = ddir @ ref_dir.T  # (D, T)
    dir_known = dok[:, None] & ref_ok[None]
    swap = np.where(dir_known, cos < 0, cost_s < cost_o)
    fit_s = vis_s & ((d2_s < cap) | ~trusted[None])  # (D, T, 3)
    ends_fit = np.where(vis_s[..., 0], fit_s[..., 0], True) & np.where(vis_s[..., 2], fit_s[..., 2], True)
    refused = swap & ~ends_fit  # a flip we will not take: the match keeps the body only
    swap &= ends_fit
    keep = np.where(swap[..., None], fit_s, vis_o & ((d2_o < cap) | ~trusted[None]))
    # An end found where the track's other end is (nearer that than its own, and farther than a jump
    # from its own) is not this robot's end, trusted or not: a neighbour's part, or TAB's head placed
    # at the tail (seed 101, frames 163-167, one frame after the head was missed).
    # Distances (D, T, 3) of the match's part k, in the chosen orientation, to the track's part k and
    # to its other end (px_s[..., SWAP][..., k] = |det k - mean of the other end|).
    own = np.where(swap[..., None], px_s, px_o)
    to_other = np.where(swap[..., None], px_o[..., SWAP], px_s[..., SWAP])
    keep &= ~((to_other < own) & (own > cfg.max_jump_px))  # the body (its own other end) is never dropped
    keep[..., 1] = vis_o[..., 1]  # the body is what the gate below judges
    keep[refused] = [False, True, False]
    cost = np.where(swap, cost_s, np.where(refused, cap, cost_o))
    # the body gate: the body is where head-tail swaps do not move it
    body_seen = det_vis[:, 1][:, None]
    gd2 = np.where(body_seen, d2_o[..., 1], cost)
    gpx = np.where(body_seen, px_o[..., 1], px_o.mean(-1))
    ok = (gd2 < cfg.gate_d2) & (gpx < cfg.max_jump_px) & keep.any(-1)
    return np.where(ok, cost, BIG), swap, keep


def place_unseen_parts(kp: np.ndarray, seen: np.ndarray, ref: np.ndarray, robot_px: float = 97.0) -> np.ndarray:
    """A track's reported pose with no unseen part off its robot.

    kp (3, 2) px: seen parts and the predicted or completed unseen ones; seen (3,) bool; ref (3, 2):
    each part's last seen offset from the body (0, 0 if none). An unseen head or tail farther than
    0.8 L from the body cannot be on the robot (a prediction restarted after the track was turned
    round has no history yet): it goes to the body plus its last seen offset, or onto the body.
    Returns a new (3, 2)."""
    out = np.array(kp, np.float64)
    body = out[1]
    for k in (0, 2):
        if not seen[k] and not (np.linalg.norm(out[k] - body) <= 0.8 * robot_px):  # NaN counts as off
            out[k] = body + (ref[k] if np.all(np.isfinite(ref[k])) else 0.0)
    return out


def sanitize(det: Detections, robot_px: float = 97.0) -> int:
    """Hide parts that cannot be right for a robot `robot_px` long (head to tail along the midline;
    DESIGN.md: 95-100 px in the 752x480 frames): head and tail closer than 0.45 L (one physical
    end found as both; the weaker one goes), a head not 0.35-0.8 L from the body (the body point
    is 0.55 L behind the snout), a tail not 0.25-0.7 L from it.  Edits det.kps; returns the
    number of parts hidden."""
    k = det.kps
    if not len(det):
        return 0
    hidden = 0
    vis = k[..., 2] > 0
    span = np.linalg.norm(k[:, 0, :2] - k[:, 2, :2], axis=-1)
    both = vis[:, 0] & vis[:, 2] & (span < 0.45 * robot_px)
    weaker = np.where(k[:, 0, 2] < k[:, 2, 2], 0, 2)
    for d in np.flatnonzero(both):
        k[d, weaker[d], 2] = 0.0
        hidden += 1
    for part, lo, hi in ((0, 0.35, 0.8), (2, 0.25, 0.7)):
        dist = np.linalg.norm(k[:, part, :2] - k[:, 1, :2], axis=-1)
        bad = (k[:, part, 2] > 0) & (k[:, 1, 2] > 0) & ((dist < lo * robot_px) | (dist > hi * robot_px))
        k[bad, part, 2] = 0.0
        hidden += int(bad.sum())
    return hidden


def dok_against(xy, ref_dir, ref_ok) -> bool:
    """A detection (3, 2) with head and tail pointing against a known heading (2,)."""
    d = xy[0] - xy[2]
    return bool(ref_ok and np.linalg.norm(d) > 1e-3 and float(d @ ref_dir) < 0)


def hungarian(cost: np.ndarray) -> list[tuple[int, int]]:
    """Pairs (row, col) of a minimum-cost assignment, BIG entries never paired."""
    if cost.size == 0:
        return []
    finite = np.where(cost >= BIG, BIG, cost)
    rows, cols = linear_sum_assignment(finite)
    return [(int(r), int(c)) for r, c in zip(rows, cols) if cost[r, c] < BIG]


class FusedIOL:
    """A predictor (IOL, Kalman: the `fishjax.iol.predictor` interface) with update + predict fused
    into one jitted call whose parameters are compile-time constants.

    Passing IOL's 3.8 M parameters as call arguments cost about twice the time per step here
    (56 leaves flattened and laid out on every call); baked in, XLA lays them out once.
    """

    def __init__(self, predictor):
        import jax

        self.predictor = predictor
        self.name = getattr(predictor, "name", type(predictor).__name__)

        def step(state, obs_px, visible):
            state = predictor.update(state, obs_px, visible)
            return state, predictor.predict(state)

        self._step = jax.jit(step)
        self._reset = jax.jit(predictor.reset)

    def init(self, n_robots: int):
        return self.predictor.init(n_robots)

    def step(self, state, obs_px, visible):
        return self._step(state, obs_px, visible)

    def reset(self, state, robots):
        return self._reset(state, robots)


@dataclass
class TrackerState:
    """What the tracker carries from one frame to the next, for C track slots (plain numpy).

    Positions are in 752x480-frame px (module docstring).  `mean` and `cov` are the IOL prediction
    for the coming frame; the predictor's own recurrent state stays with the predictor's caller."""

    track_id: np.ndarray  # (C,) int identity in the slot, -1 = free
    missed: np.ndarray  # (C,) int consecutive frames not seen
    merged: np.ndarray  # (C,) int consecutive frames coasting inside another track's detection
    last: np.ndarray  # (C, 3, 3) last seen keypoints [x, y, score]
    mean: np.ndarray  # (C, 3, 2) prediction for the next frame, px
    cov: np.ndarray  # (C, 3, 2, 2) its covariance, px^2 (1e8: no prediction yet)
    hist: np.ndarray  # (C, F + 1, 2) last body points, a ring (F = back_frames)
    hist_t: np.ndarray  # (C, F + 1) int their frame numbers
    hist_n: np.ndarray  # (C,) int records so far
    backwards: np.ndarray  # (C,) int consecutive checks the track moved backwards
    heading: np.ndarray  # (C,) int the heading vote's sum (`heading_vote`)
    part_gap: np.ndarray  # (C, 3) int matched frames since each part was seen
    part_ref: np.ndarray  # (C, 3, 4) [dx, dy from body, other limb's angle, has angle]
    stats: dict  # counters (`Tracker.summary`)
    next_id: int = 0  # the identity a new track gets
    frames: int = 0  # frames stepped
    last_full: int = -(10**9)  # the last whole-frame pass
    need_full: bool = True  # the next frame must go through TAB whole

    @classmethod
    def init(cls, capacity: int, cfg: TrackerConfig) -> TrackerState:
        c, f = capacity, cfg.back_frames + 1
        stats = {
            "frames": 0,
            "full_frames": 0,
            "roi_frames": 0,
            "flips_corrected": 0,
            "flips_rejected": 0,
            "track_flips": 0,
            "heading_votes_against": 0,
            "parts_dropped": 0,
            "parts_hidden": 0,
            "new_tracks": 0,
            "reacquired": 0,
            "lost_events": 0,
            "expired": 0,
            "merged_frames": 0,
            "merge_events": 0,
        }
        return cls(
            track_id=np.full(c, -1),
            missed=np.zeros(c, int),
            merged=np.zeros(c, int),
            last=np.zeros((c, 3, 3)),
            mean=np.zeros((c, 3, 2)),
            cov=np.tile(np.eye(2) * 1e8, (c, 3, 1, 1)),
            hist=np.zeros((c, f, 2)),
            hist_t=np.zeros((c, f), int),
            hist_n=np.zeros(c, int),
            backwards=np.zeros(c, int),
            heading=np.zeros(c, int),
            part_gap=np.zeros((c, 3), int),
            part_ref=np.zeros((c, 3, 4)),
            stats=stats,
        )

    def copy(self) -> TrackerState:
        """A state that shares no array (or counter) with this one."""
        return dataclasses.replace(
            self,
            **{
                f.name: np.copy(getattr(self, f.name))
                for f in dataclasses.fields(self)
                if isinstance(getattr(self, f.name), np.ndarray)
            },
            stats=dict(self.stats),
        )

    @property
    def alive(self) -> np.ndarray:
        """(C,) bool: slots holding an identity."""
        return self.track_id >= 0

    def ready(self) -> np.ndarray:
        """(C,) bool: slots with a prediction to gate on."""
        return self.cov[:, :, 0, 0].max(1) < 1e7


@dataclass
class StepUpdate:
    """What `track_step` hands on: the frame's poses and the IOL step's input (C slots)."""

    track_ids: list  # (M,) identities reported this frame (seen, or coasting), unsorted
    kps: list  # (M,) of (3, 3) [x, y, score] 752x480-frame px (unseen parts score 0)
    scores: list  # (M,) robot scores (0: coasting)
    obs: np.ndarray  # (C, 3, 2) px: observations for IOL (the prediction where nothing was seen)
    visible: np.ndarray  # (C, 3) bool: obs entries that are observations
    new_slots: np.ndarray  # (C,) bool: slots whose IOL history restarts


def choose_path(s: TrackerState, cfg: TrackerConfig, slots: int) -> str:
    """ "full" (the whole frame through TAB) or "roi" (one crop per track, `slots` of them)."""
    seen = s.alive & (s.missed == 0)
    if s.frames == 0 or s.need_full or not seen.any():
        return "full"
    if cfg.full_every and s.frames - s.last_full >= cfg.full_every:
        return "full"
    n_alive = int(s.alive.sum())
    short = (cfg.robots and n_alive < cfg.robots) or (s.alive & (s.missed > 0)).any()
    if short and s.frames - s.last_full >= cfg.retry_every:
        return "full"
    if seen.sum() > slots:
        return "full"
    return "roi"


def roi_centres(s: TrackerState, cfg: TrackerConfig, slots: int) -> np.ndarray:
    """(K, 2) px predicted body points to crop around, K <= slots: seen tracks first, then those
    missing up to `bridge_frames`."""
    order = [i for i in np.flatnonzero(s.alive) if s.missed[i] <= cfg.bridge_frames]
    order.sort(key=lambda i: s.missed[i])  # seen tracks first
    return s.mean[np.array(order[:slots], int), 1]


def track_step(
    state: TrackerState, det: Detections, path: str, frame_wh: tuple[float, float], cfg: TrackerConfig
) -> tuple[TrackerState, StepUpdate]:
    """One frame of steps 2-4 of the module docstring: detections (in 752x480-frame px) found by
    `path` in a frame of frame_wh (w, h) such px -> (the next state, `StepUpdate`).  Neither
    `state` nor `det` is modified.  The next state's mean / cov are still this frame's: the
    caller runs IOL on the update's obs / visible / new_slots and puts its prediction there."""
    s = state.copy()
    det = Detections(det.kps.copy(), det.score, det.truncated)
    if path == "full":
        s.last_full = s.frames
        s.stats["full_frames"] += 1
    else:
        s.stats["roi_frames"] += 1
    s.stats["parts_hidden"] += sanitize(det, cfg.robot_px)
    det = dedupe(det, cfg.dedupe_px)
    matches, unexplained, merged_now = _associate(s, det, path, cfg)
    merge_holders: dict[int, list[int]] = {}  # track holding a merged detection -> tracks inside it
    for inside, holder in enumerate(merged_now):
        if holder >= 0 and s.merged[inside] < cfg.merge_frames:
            merge_holders.setdefault(int(holder), []).append(inside)
    merged_now = merged_now >= 0

    # observations for the IOL step
    c = len(s.track_id)
    obs = s.mean[:, :, :].copy()
    vis = np.zeros((c, 3), bool)
    new_slots = np.zeros(c, bool)
    ids, kps_out, scores = [], [], []
    for slot, d, swap, is_new, kept in matches:
        kp = (det.kps[d][SWAP] if swap else det.kps[d]).copy()
        if kept is not None:
            kp[~kept, 2] = 0.0  # parts the match did not use
        if slot in merge_holders and cfg.merge_gate_d2 > 0:
            kp[~_fits_in_merge(s, slot, kp, merge_holders[slot], cfg), 2] = 0.0
        s.stats["flips_corrected"] += int(swap)
        v = kp[:, 2] > 0
        fill, fed = _complete_parts(s, slot, kp, v, is_new, cfg)
        full = np.where(v[:, None], kp[:, :2], fill)  # the track's whole pose this frame
        shows_end = bool(v[0] or v[2])
        vote = (-1 if swap else 1) * int(shows_end) - int(_moving_backwards(s, slot, full, bool(v[1]), is_new, cfg))
        s.stats["heading_votes_against"] += int(vote < 0)
        if heading_vote(s, slot, vote, is_new or s.missed[slot] > cfg.bridge_frames, cfg):
            # the track itself is the wrong way round: turn it, restart its IOL history
            kp, v, fill, fed = kp[SWAP], v[SWAP], fill[SWAP], fed[SWAP]
            s.part_gap[slot] = s.part_gap[slot][SWAP]
            s.part_ref[slot] = s.part_ref[slot][SWAP]
            s.part_ref[slot, :, 3] = 0.0  # the reference angles belonged to the other limbs
            s.hist_n[slot] = 0
            s.backwards[slot] = 0
            is_new = True
            s.stats["track_flips"] += 1
        obs[slot, v] = kp[v, :2]
        obs[slot, fed] = fill[fed]
        vis[slot] = v | fed
        s.last[slot, v] = kp[v]
        s.last[slot, ~v, 2] = 0.0
        s.missed[slot] = 0
        new_slots[slot] = is_new
        ids.append(int(s.track_id[slot]))
        kp = kp.copy()
        kp[~v, :2] = fill[~v]  # a part not found: predicted, or completed from the others
        kp[~v, 2] = 0.0
        kp[:, :2] = place_unseen_parts(kp[:, :2], v, s.part_ref[slot, :, :2], cfg.robot_px)
        kps_out.append(kp)
        scores.append(float(det.score[d]))
    matched = np.zeros(c, bool)
    matched[[m[0] for m in matches]] = True
    # inside another track's detection: coasting, not missing (a merge that lasts too long is)
    merged_now &= ~matched & (s.merged < cfg.merge_frames)
    s.stats["merge_events"] += int((merged_now & (s.merged == 0)).sum())
    s.stats["merged_frames"] += int(merged_now.sum())
    s.merged = np.where(merged_now, s.merged + 1, 0)
    # coasting: a robot hidden for a moment (under another, at a crop edge) is where IOL says
    w, h = frame_wh
    coast = s.alive & ~matched & (((s.missed < cfg.coast_frames) & s.ready()) | merged_now)
    for slot in np.flatnonzero(coast):
        bx, by = s.mean[slot, 1]
        if 0 <= bx <= w - 1 and 0 <= by <= h - 1:
            ids.append(int(s.track_id[slot]))
            kps_out.append(np.concatenate([s.mean[slot], np.zeros((3, 1))], axis=1))
            scores.append(0.0)
    lost_now = s.alive & ~matched & ~merged_now
    s.missed[lost_now] += 1
    s.stats["lost_events"] += int((lost_now & (s.missed == 1)).sum())
    if cfg.robots is None:  # an identity that stayed away too long is given up
        gone = s.alive & (s.missed > cfg.max_lost)
        if gone.any():
            s.track_id[gone] = -1
            s.stats["expired"] += int(gone.sum())
    # next frame's path
    s.need_full = bool((s.alive & (s.missed == 1)).any()) or unexplained
    s.frames += 1
    s.stats["frames"] += 1
    return s, StepUpdate(ids, kps_out, scores, obs, vis, new_slots)


def _associate(s: TrackerState, det: Detections, path: str, cfg: TrackerConfig):
    """-> ([(slot, detection, swap, new, kept parts)], unexplained robot in a crop?, merged (C,) int:
    for a seen track left unmatched inside a detection that another track took, that track's
    slot, else -1)."""
    det_xy, det_vis = det.kps[..., :2], det.kps[..., 2] > 0
    free_det = np.ones(len(det), bool)
    matches = []
    merged = np.full(len(s.track_id), -1)  # (C,) slot of the track whose detection holds it, -1 = none
    # a. tracks seen in the last frame (or coasting inside a merged detection)
    seen = np.flatnonzero(s.alive & (s.missed == 0))
    if len(seen) and len(det):
        ref_dir, ref_ok = _direction(s.mean[seen], np.ones((len(seen), 3), bool))
        ref_ok &= s.ready()[seen]
        last_dir, last_ok = _direction(s.last[seen, :, :2], s.last[seen, :, 2] > 0)
        ref_dir = np.where(ref_ok[:, None], ref_dir, last_dir)
        ref_ok = ref_ok | last_ok
        cost, swap, keep = association_cost(
            det_xy,
            det_vis,
            s.mean[seen],
            s.cov[seen],
            s.ready()[seen],
            ref_dir,
            ref_ok,
            cfg,
            trusted=s.part_gap[seen] == 0,
        )
        for d, j in hungarian(cost):
            kept = keep[d, j]
            dropped = det_vis[d][SWAP if swap[d, j] else slice(None)] & ~kept
            s.stats["parts_dropped"] += int(dropped.sum())
            if not kept[0] and not kept[2] and det_vis[d, 0] and det_vis[d, 2]:
                s.stats["flips_rejected"] += int(dok_against(det_xy[d], ref_dir[j], ref_ok[j]))
            matches.append((int(seen[j]), d, bool(swap[d, j]), False, kept))
            free_det[d] = False
    taken_a = {m[0]: m[1] for m in matches}
    # b. tracks missing for a few frames (or coasting in a merge and not matched above):
    # growing radius around the k-step prediction
    lost = np.flatnonzero(s.alive & ((s.missed > 0) | (s.merged > 0)))
    lost = np.array([s for s in lost if s not in taken_a], int)
    cand = np.flatnonzero(free_det)
    if len(lost) and len(cand):
        rcost, swap = _reacquire_cost(s, det, cand, lost, cfg)
        for a, j in hungarian(rcost):
            d = int(cand[a])
            matches.append((int(lost[j]), d, bool(swap[a, j]), False, None))
            free_det[d] = False
            s.stats["reacquired"] += int(s.missed[lost[j]] > 0)
    # merged: a seen track still without a detection, close to a track that took one and to
    # that detection's body, is inside it (two robots overlapping, seen as one).  Not gated on
    # the detection: the one body TAB reports is the upper robot's, ~15-25 px off the other.
    taken = {m[0] for m in matches}
    for slot in seen:
        if slot in taken:
            continue
        for other, d in taken_a.items():
            near_track = np.linalg.norm(s.mean[slot, 1] - s.mean[other, 1]) < cfg.merge_px
            near_det = np.linalg.norm(s.mean[slot, 1] - det_xy[d, 1]) < cfg.merge_px
            if near_track and near_det and det_vis[d, 1]:
                merged[slot] = other
                break
    # c. exactly N: the missing robot re-entered somewhere else
    confident = free_det & (det.score >= cfg.new_score) & ~det.truncated & (det_vis.sum(1) == 3)
    taken = {m[0] for m in matches}
    lost = np.array([s for s in np.flatnonzero(s.alive & (s.missed > 0)) if s not in taken], int)
    n_ids = int(s.alive.sum())
    if cfg.robots and n_ids >= cfg.robots and len(lost) and confident.any() and path == "full":
        cand = np.flatnonzero(confident)
        dist = np.linalg.norm(det_xy[cand, 1][:, None] - s.last[lost, 1, :2][None], axis=-1)
        for a, j in hungarian(dist):
            d = int(cand[a])
            matches.append((int(lost[j]), d, False, True, None))
            free_det[d] = False
            confident[d] = False
            s.stats["reacquired"] += 1
    # new identities
    unexplained = False
    for d in np.flatnonzero(confident):
        if path != "full":
            unexplained = True  # a robot nobody predicted: look at the whole next frame
            continue
        free_slots = np.flatnonzero(~s.alive)
        if not len(free_slots) or (cfg.robots and s.alive.sum() >= cfg.robots):
            break
        slot = int(free_slots[0])
        s.track_id[slot] = s.next_id
        s.next_id += 1
        s.missed[slot] = 0
        matches.append((slot, int(d), False, True, None))
        s.stats["new_tracks"] += 1
    return matches, unexplained, merged


def _fits_in_merge(s: TrackerState, slot: int, kp: np.ndarray, inside: list[int], cfg: TrackerConfig) -> np.ndarray:
    """(3,) bool: parts of detection kp (3, 3) that track `slot`, which holds a merged
    detection with the tracks `inside` coasting in it, may take (module docstring, merge)."""
    cov = s.cov[slot] + cfg.floor_px**2 * np.eye(2)  # (3, 2, 2)
    diff = kp[:, :2] - s.mean[slot]  # (3, 2)
    d2 = np.einsum("ki,kij,kj->k", diff, np.linalg.inv(cov), diff)
    own = np.linalg.norm(diff, axis=-1)  # (3,)
    theirs = np.linalg.norm(kp[:, None, :2] - s.mean[inside].reshape(1, -1, 2), axis=-1).min(1)  # (3,)
    end = np.array([True, False, True])  # the body point of a merged detection is never its own
    return (kp[:, 2] > 0) & (d2 < cfg.merge_gate_d2) & (own < theirs) & end


def _complete_parts(s: TrackerState, slot: int, kp: np.ndarray, v: np.ndarray, is_new: bool, cfg: TrackerConfig):
    """Positions for the parts of a matched track that were not seen (v False).

    For a gap of up to `complete_after` frames: IOL's prediction.  Longer: the part's last
    seen offset from the body, turned with the other limb (the head is rigid; a robot bends
    little over a few frames), placed on the seen body; those are also fed to IOL as
    observations, so that a long-hidden head cannot drift off the body and turn the track's
    heading round.  Returns (fill (3, 2) px, fed (3,) bool)."""
    fill = s.mean[slot].copy()
    fed = np.zeros(3, bool)
    if is_new:
        s.part_gap[slot] = 0
        s.part_ref[slot] = 0.0
    s.part_gap[slot] = np.where(v, 0, s.part_gap[slot] + 1)
    if not v[1]:
        return fill, fed
    body = kp[1, :2]
    for k, other in ((0, 2), (2, 0)):
        limb_other = (body - kp[other, :2]) if k == 0 else (kp[other, :2] - body)
        ang_now = float(np.arctan2(limb_other[1], limb_other[0]))
        if v[k]:
            if v[other]:
                s.part_ref[slot, k] = [*(kp[k, :2] - body), ang_now, 1.0]
            else:
                s.part_ref[slot, k] = [*(kp[k, :2] - body), 0.0, 0.0]
            continue
        ref = s.part_ref[slot, k]
        if s.part_gap[slot, k] <= cfg.complete_after or not np.any(ref[:2]):
            continue
        turn = ang_now - ref[2] if (v[other] and ref[3] > 0) else 0.0
        c, s_ = np.cos(turn), np.sin(turn)
        fill[k] = body + np.array([[c, -s_], [s_, c]]) @ ref[:2]
        fed[k] = True
    return fill, fed


def _moving_backwards(
    s: TrackerState, slot: int, xy: np.ndarray, body_seen: bool, is_new: bool, cfg: TrackerConfig
) -> bool:
    """Record the body point of a matched track; True while it moves tail first (back_checks
    checks running).

    xy (3, 2): the track's pose this frame (seen parts, the others as completed): its
    head->tail axis is what the track believes, whatever the detections said.  The body now
    is compared with the body about `back_frames` frames ago (frames where the track was
    missed are simply absent from the record, so misses do not restart it)."""
    f = cfg.back_frames + 1
    if is_new:
        s.hist_n[slot] = 0
        s.backwards[slot] = 0
    if not body_seen:
        return False
    n = s.hist_n[slot]
    s.hist[slot, n % f] = xy[1]
    s.hist_t[slot, n % f] = s.frames
    s.hist_n[slot] = n = n + 1
    if n < 2:
        return False
    old = n % f if n >= f else 0  # the oldest record
    if s.frames - s.hist_t[slot, old] < cfg.back_frames:
        return False
    disp = xy[1] - s.hist[slot, old]
    axis = xy[0] - xy[2]
    if np.linalg.norm(axis) < 1e-3:
        return False
    fwd = float(disp @ axis) / float(np.linalg.norm(axis))
    back = fwd < -cfg.back_px and fwd < -0.8 * float(np.linalg.norm(disp))
    s.backwards[slot] = s.backwards[slot] + 1 if back else 0
    return bool(s.backwards[slot] >= cfg.back_checks)


def heading_vote(s: TrackerState, slot: int, vote: int, restart: bool, cfg: TrackerConfig) -> bool:
    """Add this frame's vote (+1 for the track's heading, -1 against, 0 none) to the matched track's
    sum (module docstring, 4); restart: a new track, or one seen again after more than
    `bridge_frames` unseen (time for a robot to turn), starts from 0.  True when the track must turn round; its sum then starts from
    +heading_turn (the frames that turned it vote for its new heading)."""
    total = (0 if restart else int(s.heading[slot])) + vote
    if total <= -cfg.heading_turn:
        s.heading[slot] = cfg.heading_turn
        return True
    s.heading[slot] = min(total, cfg.heading_cap)
    return False


def _reacquire_cost(s: TrackerState, det: Detections, cand: np.ndarray, lost: np.ndarray, cfg: TrackerConfig):
    xy, vis = det.kps[cand, :, :2], det.kps[cand, :, 2] > 0
    gap = np.maximum(s.missed[lost], s.merged[lost])  # frames since the track was last seen
    radius = np.minimum(cfg.reacquire_px + cfg.grow_px * (gap - 1), cfg.max_reacquire_px)
    # the k-step prediction, or where it was last seen: a robot that swam out of view comes
    # back near where it left, whatever the extrapolation says
    to_pred = np.linalg.norm(xy[:, 1][:, None] - s.mean[lost, 1][None], axis=-1)  # (A, L)
    to_last = np.linalg.norm(xy[:, 1][:, None] - s.last[lost, 1, :2][None], axis=-1)
    dist = np.minimum(to_pred, to_last)
    ddir, dok = _direction(xy, vis)
    ldir, lok = _direction(s.last[lost, :, :2], s.last[lost, :, 2] > 0)
    lok &= s.missed[lost] <= cfg.bridge_frames
    swap = (ddir @ ldir.T < 0) & dok[:, None] & lok[None]
    ok = (dist < radius[None]) & vis[:, 1][:, None]
    return np.where(ok, dist / radius[None], BIG), swap


class Tracker:
    """Tracks robots through frames: `step(image, index, file_name) -> FrameResult`.

    A driver around `track_step`: it holds the `TrackerState`, asks the detector for the frame's
    detections along the path `choose_path` picks, and runs the next-frame predictor.
    detector: a `detector.Detector` (`TABDetector`, `LabelDetector`); iol: a predictor with the
    interface of `fishjax.iol.predictor` wrapped in `FusedIOL` (or `Jitted`): IOL stream mode, or
    the Kalman filter.
    """

    def __init__(self, detector: Detector, iol, cfg: TrackerConfig = TrackerConfig()):
        self.detector, self.iol, self.cfg = detector, iol, cfg
        self.capacity = cfg.robots or cfg.max_tracks
        if detector.slots < self.capacity and cfg.robots:
            raise ValueError(f"detector has {detector.slots} ROI slots for {cfg.robots} robots")
        self.track = TrackerState.init(self.capacity, cfg)
        self.state = iol.init(self.capacity)  # the predictor's recurrent state
        self._pending = None  # (mean, cov) device arrays of a dispatched IOL step
        self._scale_hw, self._scale = None, 1.0  # frame (h, w) and its frame_scale, set on the first frame

    @property
    def frames(self) -> int:
        return self.track.frames

    @property
    def stats(self) -> dict:
        return self.track.stats

    def sync(self) -> float:
        """Wait for the IOL prediction dispatched by the last step; returns the seconds waited."""
        if self._pending is None:
            return 0.0
        t0 = time.perf_counter()
        mean, cov = self._pending
        self.track.mean, self.track.cov = np.asarray(mean, np.float64), np.asarray(cov, np.float64)
        self._pending = None
        return time.perf_counter() - t0

    def _frame_scale(self, image: np.ndarray) -> float:
        """Frame px per 752x480-frame px for this image's size."""
        hw = tuple(image.shape[:2])
        if self._scale_hw != hw:
            self._scale_hw, self._scale = hw, float(self.detector.frame_scale(hw))
        return self._scale

    def step(self, image: np.ndarray, index: int | None = None, file_name: str = "") -> FrameResult:
        index = self.frames if index is None else index
        self.detector.times = {}
        self.detector.prepare(image)  # overlaps the IOL step dispatched by the last frame
        t_sync = self.sync()
        self.detector.file_name = file_name
        path = choose_path(self.track, self.cfg, self.detector.slots)
        scale = self._frame_scale(image)
        if path == "full":
            det = self.detector.whole(image)
        else:
            det = self.detector.rois(image, roi_centres(self.track, self.cfg, self.detector.slots) * scale)
        if scale != 1.0:
            det = det.scaled(1.0 / scale)  # into the px the tracker's figures are for
        t0 = time.perf_counter()
        frame_wh = (image.shape[1] / scale, image.shape[0] / scale)
        self.track, up = track_step(self.track, det, path, frame_wh, self.cfg)
        t1 = time.perf_counter()
        if up.new_slots.any():
            self.state = self.iol.reset(self.state, up.new_slots)
        # dispatched, not awaited: IOL runs while the caller reads and decodes the next frame
        self.state, self._pending = self.iol.step(self.state, up.obs.astype(np.float32), up.visible)
        t2 = time.perf_counter()
        times = dict(self.detector.times)
        times["assoc"] = t1 - t0
        times["iol"] = t_sync + (t2 - t1)  # waiting for the last prediction + dispatching the next
        order = np.argsort(up.track_ids) if up.track_ids else np.zeros(0, int)
        kps_frame = np.asarray(up.kps, np.float64).reshape(-1, 3, 3)[order]
        kps_frame[..., :2] *= scale  # back to this frame's px
        return FrameResult(
            index=index,
            file_name=file_name,
            path=path,
            track_ids=np.asarray(up.track_ids, int)[order],
            kps=kps_frame,
            scores=np.asarray(up.scores)[order],
            times=times,
        )

    def summary(self) -> dict:
        s = dict(self.stats)
        s["roi_share"] = s["roi_frames"] / max(s["frames"], 1)
        s["identities"] = self.track.next_id
        return s


def warn_flips(stats: dict) -> None:
    if stats.get("flips_corrected"):
        warnings.warn(f"{stats['flips_corrected']} head/tail flips corrected by heading continuity", stacklevel=2)
