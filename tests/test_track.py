"""Tracking: association arrays, identities through noise / flips / misses / leaving the view
(ground-truth-driven detector), sources that skip bad frames, the three commands end to end on a
few frames (a tiny random TAB), and ROI-vs-whole-frame agreement with the bundled TAB weights."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from fishjax.data.coco import Sample, load_coco
from fishjax.iol.predictor import KalmanPredictor
from fishjax.track.detector import Detections, LabelDetector, crop_offsets, dedupe
from fishjax.track.tracker import BIG, FusedIOL, Tracker, TrackerConfig, association_cost, hungarian, place_unseen_parts

BUNDLED_TAB = Path(__file__).resolve().parents[1] / "fishjax" / "weights" / "tab.msgpack"
CSV_HEADER = ["frame", "file_name", "track_id", "head_x", "head_y", "body_x", "body_y", "tail_x", "tail_y", "score"]


# ---------------------------------------------------------------------------------------------
# array code
# ---------------------------------------------------------------------------------------------
def _robot(x, y, heading=(1.0, 0.0)):
    """(3, 2) head, body, tail of a straight robot with its body at (x, y) pointing along heading."""
    u = np.asarray(heading, float) / np.linalg.norm(heading)
    return np.array([[x, y] + 53 * u, [x, y], [x, y] - 44 * u])


def test_association_cost_gates_and_swaps_flips():
    mean = np.stack([_robot(100, 100), _robot(300, 100)])  # (2, 3, 2) two tracks heading +x
    cov = np.tile(np.eye(2), (2, 3, 1, 1))
    ready, cfg = np.ones(2, bool), TrackerConfig()
    ref = np.array([[1.0, 0.0], [1.0, 0.0]])
    det = np.stack([_robot(302, 101), _robot(101, 99)[::-1], _robot(200, 300)])  # near t1, flipped t0, far
    cost, swap, keep = association_cost(det, np.ones((3, 3), bool), mean, cov, ready, ref, np.ones(2, bool), cfg)
    assert cost[0, 1] < 1 and cost[0, 0] >= BIG  # near track 1 only
    assert swap[1, 0] and cost[1, 0] < 1 and keep[1, 0].all()  # flipped: matched with head and tail swapped
    assert (cost[2] >= BIG).all()  # nobody is 200 px away
    assert hungarian(cost) == [(0, 1), (1, 0)]
    # a "flip" whose head and tail do not fit the prediction when swapped is not taken: the
    # match keeps the body only (never the flipped ends)
    bent = _robot(100, 100, (-1.0, 0.2))
    bent[0] = [60, 160]
    cost2, swap2, keep2 = association_cost(
        bent[None], np.ones((1, 3), bool), mean[:1], cov[:1], ready[:1], ref[:1], np.ones(1, bool), cfg
    )
    assert not swap2[0, 0] and keep2[0, 0].tolist() == [False, True, False] and cost2[0, 0] < BIG
    # a wrong head (20 px off) is dropped from the match, the rest kept
    wrong = _robot(100, 100)
    wrong[0] += [0, 20]
    _, _, keep3 = association_cost(
        wrong[None], np.ones((1, 3), bool), mean[:1], cov[:1], ready[:1], ref[:1], np.ones(1, bool), cfg
    )
    assert keep3[0, 0].tolist() == [False, True, True]


def test_association_drops_an_end_found_at_the_tracks_other_end_even_when_untrusted():
    """seed 101, frame 164: one frame after its head was missed (an untrusted head prediction, which
    may not drop a part that misfits it), TAB put a robot's head at its tail end, tail unseen.  The
    head must not be taken (it turned the track round for 4 frames); a head near its own end is."""
    mean = _robot(100, 100)[None]  # head at x=153, tail at x=56
    cov, ready, cfg = np.tile(np.eye(2), (1, 3, 1, 1)), np.ones(1, bool), TrackerConfig()
    untrusted = np.array([[False, True, True]])
    ref, ref_ok = np.array([[1.0, 0.0]]), np.ones(1, bool)
    vis = np.array([[True, True, False]])  # tail not seen: the orientation comes from the fit
    at_tail = _robot(101, 100)
    at_tail[0] = [56 + 15, 100 + 20]  # 25 px from the predicted tail: no better fit swapped than as it is
    _, swap, keep = association_cost(at_tail[None], vis, mean, cov, ready, ref, ref_ok, cfg, trusted=untrusted)
    assert not swap[0, 0] and keep[0, 0].tolist() == [False, True, False]
    near_own = _robot(101, 100)
    near_own[0] += [0, 18]  # off its prediction, but at the right end: the untrusted head takes it
    _, _, keep2 = association_cost(near_own[None], vis, mean, cov, ready, ref, ref_ok, cfg, trusted=untrusted)
    assert keep2[0, 0].tolist() == [True, True, False]


def test_heading_swaps_counts_rows_runs_and_late_swaps():
    """One track reversed on frames 30-32 (and 5), one never: 4 swapped rows, a run of 3, 3 late."""
    from fishjax.track.evaluate import heading_swaps

    g = np.c_[_robot(100, 100), np.full(3, 2.0)]
    pairs, matched = [], []
    for fid in range(40):
        for tid in (1, 2):
            h = _robot(100, 100)
            if tid == 1 and (fid in (5, 30, 31, 32)):
                h = h[::-1]
            pairs.append((g, h))
            matched.append((fid, tid))
    r = heading_swaps(pairs, matched, {1: 0, 2: 0})
    assert r["swapped_rows"] == 4 and r["longest_swapped_run"] == 3 and r["swapped_rows_after_1s"] == 3
    assert r["swapped_share"] == pytest.approx(4 / 80)
    hidden_tail = np.array(g)
    hidden_tail[2, 2] = 0  # unlabelled tail: the row is not judged
    assert heading_swaps([(hidden_tail, _robot(0, 0)[::-1])], [(0, 1)], {1: 0})["swapped_rows"] == 0


def test_eval_track_median_and_rmse_of_known_offsets(video, tmp_path):
    """Tracks = the labels with every part moved 2 px right and one robot's head 40 px off in one
    frame: the medians are 2 px, the head RMSE carries the one far head, identities are perfect."""
    import csv

    from fishjax.data.coco import load_coco, video_frames
    from fishjax.track.evaluate import evaluate_tracks

    frames = video_frames(load_coco(video))
    out = tmp_path / "shifted.csv"
    with out.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["frame", "file_name", "track_id", "head_x", "head_y", "body_x", "body_y", "tail_x", "tail_y"])
        for i, s in enumerate(frames):
            for kps, tid in zip(s.keypoints, s.track_ids, strict=True):
                xy = kps[:, :2] + [2.0, 0.0]
                if i == 5 and tid == s.track_ids[0]:
                    xy[0, 0] += 38.0  # this head 40 px off
                w.writerow([i, s.file_name, int(tid), *np.ravel(xy)])
    r = evaluate_tracks(video, out)
    assert (r["mota"], r["idf1"], r["id_switches"]) == (1.0, 1.0, 0)
    assert r["median_head"] == pytest.approx(2.0) and r["median_body"] == pytest.approx(2.0)
    assert r["median_tail"] == pytest.approx(2.0) and r["rmse_body"] == pytest.approx(2.0)
    n_heads = sum(int((s.keypoints[:, 0, 2] > 0).sum()) for s in frames)
    assert r["rmse_head"] == pytest.approx(np.sqrt((4.0 * (n_heads - 1) + 1600.0) / n_heads))


def test_sanitize_hides_impossible_parts():
    from fishjax.track.tracker import sanitize

    k = np.ones((2, 3, 3))
    k[0, :, :2] = _robot(100, 100)
    k[1, :, :2] = [[150, 100], [100, 100], [146, 104]]  # head and tail on one spot
    k[1, 0, 2], k[1, 2, 2] = 0.6, 0.4
    assert sanitize(Detections(k, np.ones(2), np.zeros(2, bool))) == 1
    assert k[0, :, 2].tolist() == [1, 1, 1] and k[1, :, 2].tolist() == [0.6, 1, 0]
    k[0, 0, :2] = [101, 100]  # a head on the body
    assert sanitize(Detections(k, np.ones(2), np.zeros(2, bool))) == 1 and k[0, 0, 2] == 0


def test_crop_offsets_clamp_like_dynamic_slice_and_dedupe():
    off = crop_offsets(np.array([[10.0, 10.0], [200.0, 150.0], [410.0, 280.0]]), 96, (416, 288))
    assert off.tolist() == [[0, 0], [152, 102], [320, 192]]
    kps = np.zeros((3, 3, 3))
    kps[:, 1, :2] = [[100, 100], [105, 100], [300, 300]]
    kps[:, 0, :2] = kps[:, 1, :2] + [50, 0]
    kps[:, 2, :2] = kps[:, 1, :2] - [40, 0]
    kps[..., 2] = 1
    det = dedupe(Detections(kps, np.array([0.9, 0.5, 0.7]), np.array([True, False, False])), 12)
    assert len(det) == 2 and det.kps[0, 1, 0] == 105  # the whole copy wins over the cut one


def test_dedupe_joins_copies_whose_ends_agree_and_keeps_robots_side_by_side():
    """Where robots pile up, two crops can place one robot's body 12-15 px apart (seed 302, frame
    1155: heads 4 px, tails 3 px, bodies 12.2 px apart); a track left without its own robot then
    took the copy, and reported that robot's head for 40 frames.  Ends that agree make one robot,
    either way round; two robots side by side, bodies as close but ends apart, stay two."""
    copy = np.array(
        [
            [[448.2, 333.4, 0.9], [392.0, 335.1, 0.9], [356.0, 330.0, 0.9]],
            [[449.3, 329.6, 0.8], [395.7, 323.5, 0.8], [353.6, 331.0, 0.8]],
        ]
    )
    det = dedupe(Detections(copy, np.array([0.7, 0.9]), np.zeros(2, bool)), 12)
    assert len(det) == 1 and det.score[0] == 0.9
    turned = copy.copy()
    turned[1] = turned[1, ::-1]  # the copy parsed the other way round
    assert len(dedupe(Detections(turned, np.array([0.7, 0.9]), np.zeros(2, bool)), 12)) == 1
    side = copy.copy()
    side[1, :, 1] = side[0, :, 1] - 14.0  # a second robot alongside: every part 14 px away
    assert len(dedupe(Detections(side, np.array([0.7, 0.9]), np.zeros(2, bool)), 12)) == 2
    unseen = copy.copy()
    unseen[:, 2, 2] = 0.0  # tails not seen: the ends cannot agree, the bodies decide (12.2 px: two)
    assert len(dedupe(Detections(unseen, np.array([0.7, 0.9]), np.zeros(2, bool)), 12)) == 2


# ---------------------------------------------------------------------------------------------
# identities with a ground-truth-driven detector
# ---------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def video(tmp_path_factory):
    """A 40-frame, 4-robot synthetic video with collisions (fishjax synth, ~5 s)."""
    from fishjax.data.synth import SynthConfig, write_dataset
    from fishjax.runtime import enable_compilation_cache

    enable_compilation_cache()  # the simulator's compile (~25 s) is then paid once per machine
    root = tmp_path_factory.mktemp("synth")
    write_dataset(
        root,
        7,
        SynthConfig(train_images=0, test_images=0, train_frames=0, test_frames=40, robots=4, workers=1),
        progress=False,
    )
    return root / "testing" / "testVideos.json"


def _track_labels(gt, detector, cfg, out, iol=None):
    from fishjax.track.evaluate import evaluate_tracks
    from fishjax.track.pipeline import track_source

    tracker = Tracker(detector, iol or FusedIOL(KalmanPredictor()), cfg)
    summary = track_source(gt, out, tracker, progress=False)
    return tracker, summary, evaluate_tracks(gt, out)


def test_track_step_is_a_function_of_state_and_detections(video):
    """track_step leaves its state and detections as they were, and the same inputs give the same
    next state and update: the tracker's memory is all in TrackerState."""
    import dataclasses

    from fishjax.track.tracker import choose_path, track_step

    coco = load_coco(video)
    det = LabelDetector(coco, noise_px=1.0, flip_prob=0.15, miss_prob=0.05, seed=3)
    tracker = Tracker(det, FusedIOL(KalmanPredictor()), TrackerConfig(robots=4))
    img = np.zeros((480, 752, 3), np.uint8)
    for i, s in enumerate(coco.samples[:12]):
        tracker.step(img, i, s.file_name)
    tracker.sync()
    state, cfg = tracker.track, tracker.cfg
    before = state.copy()
    det.file_name = coco.samples[12].file_name
    path = choose_path(state, cfg, det.slots)
    dets = det.whole(img)
    kps = dets.kps.copy()
    (s1, u1), (s2, u2) = (track_step(state, dets, path, (752, 480), cfg) for _ in range(2))
    for f in dataclasses.fields(state):
        a, b = getattr(state, f.name), getattr(before, f.name)
        assert np.array_equal(a, b) if isinstance(a, np.ndarray) else a == b, f.name
        a1, a2 = getattr(s1, f.name), getattr(s2, f.name)
        assert np.array_equal(a1, a2) if isinstance(a1, np.ndarray) else a1 == a2, f.name
    np.testing.assert_array_equal(dets.kps, kps)
    assert u1.track_ids == u2.track_ids and len(u1.track_ids) >= 3
    np.testing.assert_array_equal(np.asarray(u1.kps), np.asarray(u2.kps))
    np.testing.assert_array_equal(u1.obs, u2.obs)
    assert s1.frames == state.frames + 1


@pytest.mark.parametrize("robots", [4, None])
def test_identities_through_noise_flips_and_misses(video, tmp_path, robots):
    det = LabelDetector(load_coco(video), noise_px=1.0, flip_prob=0.15, miss_prob=0.05, seed=3)
    tracker, summary, r = _track_labels(video, det, TrackerConfig(robots=robots), tmp_path / "t.csv")
    assert r["id_switches"] == 0 and r["hyp_ids"] == 4
    assert r["mota"] >= 0.97
    assert summary["flips_corrected"] > 0  # flips were injected, and every one was caught:
    # a track started flipped (no heading to check on its first frame) is turned round by its
    # motion within ~15 frames; after that no row has its head at the tail (~97 px off)
    assert _worst_head_error(video, tmp_path / "t.csv", from_frame=20) < 6.0
    assert 0.5 < summary["roi_share"] < 1.0  # whole frames at the start, on misses and every K


class _Zoomed:
    """A detector on frames `k` x the camera's 752x480 (the same view): the labels' detections at k
    times the size, and the frame scale TABDetector would report for such frames."""

    def __init__(self, base, k: float):
        self.base, self.k, self.slots, self.times = base, k, base.slots, {}

    @property
    def file_name(self):
        return self.base.file_name

    @file_name.setter
    def file_name(self, name):
        self.base.file_name = name

    def frame_scale(self, image_hw):
        from fishjax.track.detector import frame_scale

        return frame_scale(image_hw, (288, 448))

    def prepare(self, image):
        pass

    def _camera_frame(self, image):
        return np.zeros((480, 752, 3), np.uint8)

    def whole(self, image):
        return self.base.whole(self._camera_frame(image)).scaled(self.k)

    def rois(self, image, centres_px):
        return self.base.rois(self._camera_frame(image), np.asarray(centres_px) / self.k).scaled(self.k)


def test_frames_of_another_size_are_tracked_as_the_camera_frames_scaled():
    """Every px figure of TrackerConfig is for 752x480 frames; 1504x960 frames of the same view
    must give the same tracks, twice as large (before, their 2x robots broke every length gate)."""
    from fishjax.data.synth import SynthConfig, write_dataset
    from fishjax.track.detector import frame_scale

    assert frame_scale((480, 752), (288, 448)) == 1.0
    assert frame_scale((960, 1504), (288, 448)) == pytest.approx(2.0)
    assert frame_scale((720, 1280), (288, 448)) == pytest.approx(1280 / 752)  # width-limited
    import tempfile

    with tempfile.TemporaryDirectory() as root:
        write_dataset(
            root,
            12,
            SynthConfig(train_images=0, test_images=0, train_frames=0, test_frames=20, robots=3, workers=1),
            progress=False,
        )
        coco = load_coco(Path(root) / "testing" / "testVideos.json")
    # The premise: three robots apart, every part visible in every frame (so each frame has three tracks).
    assert all(len(s.keypoints) == 3 and (s.keypoints[..., 2] > 0).all() for s in coco.samples)
    runs = []
    for k, hw in ((1.0, (480, 752)), (2.0, (960, 1504))):
        det = LabelDetector(coco, noise_px=0.5, seed=5)
        tracker = Tracker(_Zoomed(det, k) if k != 1.0 else det, FusedIOL(KalmanPredictor()), TrackerConfig(robots=3))
        frame = np.zeros((*hw, 3), np.uint8)
        runs.append([tracker.step(frame, i, s.file_name) for i, s in enumerate(coco.samples)])
        assert tracker.stats["parts_hidden"] == 0
    for a, b in zip(*runs):
        assert a.path == b.path
        np.testing.assert_array_equal(a.track_ids, b.track_ids)
        assert len(a.track_ids) == 3
        np.testing.assert_allclose(b.kps[..., :2], 2.0 * a.kps[..., :2], atol=1e-6)


def _worst_head_error(gt, tracks_csv, from_frame):
    from fishjax.data.coco import video_frames
    from fishjax.track.evaluate import read_tracks

    frames = video_frames(load_coco(gt))
    worst = 0.0
    for r in read_tracks(tracks_csv):
        if r["frame"] < from_frame or r["score"] == 0:
            continue
        k = frames[r["frame"]].keypoints
        g = k[np.argmin(np.linalg.norm(k[:, 1, :2] - r["kps"][1], axis=-1))]
        if g[0, 2] > 0:
            worst = max(worst, float(np.linalg.norm(g[0, :2] - r["kps"][0])))
    return worst


def test_identities_with_iol_and_roi_share_in_eval(video, tmp_path):
    from fishjax.iol.predictor import load_predictor

    det = LabelDetector(load_coco(video), noise_px=0.5, seed=1)
    _, summary, r = _track_labels(
        video, det, TrackerConfig(robots=4), tmp_path / "t.csv", iol=FusedIOL(load_predictor("iol_t30"))
    )
    assert r["id_switches"] == 0 and r["mota"] >= 0.99 and r["rmse_body"] < 1.5
    assert r["roi_share"] == pytest.approx(summary["roi_share"])


class _Coco:
    """A hand-made video: one robot swims right out of the frame and comes back; one stays."""

    def __init__(self, n=60, w=752, h=480):
        self.samples = []
        for t in range(n):
            x = 600 + 12 * t if t < 30 else 600 + 12 * 30 - 12 * (t - 30)  # out at t ~ 15 .. 45
            heading = (1.0, 0.0) if t < 30 else (-1.0, 0.0)
            a = _robot(x, 240, heading)
            b = _robot(200 + t, 100)
            kps = np.concatenate([np.stack([a, b]), np.full((2, 3, 1), 2.0)], axis=2).astype(np.float32)
            self.samples.append(
                Sample(
                    image_id=t,
                    file_name=f"{t:03d}.jpg",
                    path=Path(f"{t:03d}.jpg"),
                    width=w,
                    height=h,
                    keypoints=kps,
                    boxes=np.zeros((2, 4), np.float32),
                    areas=np.ones(2, np.float32),
                    track_ids=np.array([0, 1]),
                )
            )


@pytest.mark.parametrize("robots", [2, None])
def test_robot_leaving_and_reentering_keeps_its_identity(robots):
    coco = _Coco()
    tracker = Tracker(LabelDetector(coco), FusedIOL(KalmanPredictor()), TrackerConfig(robots=robots))
    img = np.zeros((480, 752, 3), np.uint8)
    seen = {}
    for t, s in enumerate(coco.samples):
        res = tracker.step(img, t, s.file_name)
        for tid, _kp, sc in zip(res.track_ids, res.kps, res.scores):
            if sc > 0:  # observed (not coasted)
                seen.setdefault(int(tid), []).append(t)
    assert sorted(seen) == [0, 1]  # no third identity for the robot that came back
    gone = [t for t in range(60) if t not in seen[0] and t not in seen[1]]
    assert not gone and max(seen[0]) == 59 and 15 < len(seen[0]) < 55
    assert tracker.summary()["identities"] == 2


class _Crossing:
    """A hand-made video: robot 1 swims under robot 0 at a shallow angle (bodies within 20 px
    for ~10 frames) while two others swim apart."""

    def __init__(self, n=50, w=752, h=480):
        self.samples = []
        vb = 4.5 * np.array([1.0, 0.9]) / np.linalg.norm([1.0, 0.9])
        for t in range(n):
            a = _robot(200 + 4.0 * t, 240, (1.0, 0.0))
            b = _robot(*(np.array([200.0 + 4.0 * 25, 240.0]) + (t - 25) * vb + [0, 3]), tuple(vb))
            c, d = _robot(150 + 3 * t, 80), _robot(600 - 3 * t, 420, (-1.0, 0.0))
            kps = np.concatenate([np.stack([a, b, c, d]), np.full((4, 3, 1), 2.0)], axis=2).astype(np.float32)
            self.samples.append(
                Sample(
                    image_id=t,
                    file_name=f"{t:03d}.jpg",
                    path=Path(f"{t:03d}.jpg"),
                    width=w,
                    height=h,
                    keypoints=kps,
                    boxes=np.zeros((4, 4), np.float32),
                    areas=np.ones(4, np.float32),
                    track_ids=np.arange(4),
                )
            )


def _identity_runs(coco, tracker, detector):
    """Track the hand-made video: -> ({gt robot: [track id nearest its body per frame]}, frames
    a robot had no row within 10 px)."""
    img = np.zeros((480, 752, 3), np.uint8)
    ids, gaps = {}, 0
    for t, s in enumerate(coco.samples):
        res = tracker.step(img, t, s.file_name)
        for g, kp in enumerate(s.keypoints):
            d = np.linalg.norm(res.kps[:, 1, :2] - kp[1, :2], axis=-1) if len(res.kps) else np.zeros(0)
            if len(d) and d.min() < 10:
                ids.setdefault(g, []).append(int(res.track_ids[d.argmin()]))
            else:
                gaps += 1
    return ids, gaps


@pytest.mark.parametrize("robots", [4, None])
@pytest.mark.parametrize("merge", [dict(merge_pull=0.5), dict(merge_drift=0.2)])
def test_two_robots_seen_as_one_detection_keep_their_identities(robots, merge):
    """TAB returns one detection for the pair while robot 1 is under robot 0 (pulled between the
    two bodies; or robot 0's head and tail with a body point sliding onto robot 1, as TAB did on
    seed 101): robot 1's track coasts on its prediction inside the merge, robot 0's keeps its
    body on its own, and both identities come out of it uncrossed.  Without the merge rule
    (merge_px = 0) robot 1's track ends up missing and the nearest row to robot 1 is robot 0's
    track; without the holder's part gate (merge_gate_d2 = 0) the sliding body drags robot 0's
    track onto robot 1: either way this test fails."""
    coco = _Crossing()
    det = LabelDetector(coco, merge_px=20.0, **merge)
    tracker = Tracker(det, FusedIOL(KalmanPredictor()), TrackerConfig(robots=robots))
    ids, gaps = _identity_runs(coco, tracker, det)
    assert len(det.merged_frames) >= 8  # the pair really was one detection for a while
    assert tracker.summary()["merge_events"] >= 1
    for g in range(4):
        assert len(set(ids[g])) == 1, (g, ids[g])  # one identity per robot, all along
    assert len({ids[g][0] for g in range(4)}) == 4
    assert gaps == 0  # the hidden robot is reported (at its prediction) through the merge


class _Video:
    """A hand-made video from poses (T, R, 3, 2) px (robot r's head, body, tail in frame t) and
    what the detector sees of them, seen (T, R, 3) bool (default all): a `LabelDetector` source."""

    def __init__(self, poses, seen=None, w=752, h=480):
        poses = np.asarray(poses, np.float32)
        t, r = poses.shape[:2]
        seen = np.ones((t, r, 3), bool) if seen is None else np.asarray(seen, bool)
        self.poses = poses
        self.samples = [
            Sample(
                image_id=i,
                file_name=f"{i:04d}.jpg",
                path=Path(f"{i:04d}.jpg"),
                width=w,
                height=h,
                keypoints=np.concatenate([poses[i], 2.0 * seen[i][..., None]], axis=-1),
                boxes=np.zeros((r, 4), np.float32),
                areas=np.ones(r, np.float32),
                track_ids=np.arange(r),
            )
            for i in range(t)
        ]


def _pose(body, angle):
    """(3, 2) a straight robot with its body point at body, heading angle rad (head = body + 53 px)."""
    return _robot(*body, (np.cos(angle), np.sin(angle)))


def _reversed_rows(video, tracker, start=0):
    """Track the video -> [(frame, robot)] of rows from frame `start` on whose head is nearer the
    true tail than the true head (the row nearest each true body within 20 px), and the frames a
    robot had no such row."""
    img = np.zeros((480, 752, 3), np.uint8)
    bad, gaps = [], []
    for t, s in enumerate(video.samples):
        res = tracker.step(img, t, s.file_name)
        for g, true in enumerate(video.poses[t]):
            d = np.linalg.norm(res.kps[:, 1, :2] - true[1], axis=-1) if len(res.kps) else np.zeros(0)
            if not len(d) or d.min() > 20:
                gaps.append((t, g))
                continue
            head = res.kps[d.argmin(), 0, :2]
            if t >= start and np.linalg.norm(head - true[2]) < np.linalg.norm(head - true[0]):
                bad.append((t, g))
    return bad, gaps


def test_heading_vote_one_bad_frame_never_turns_a_track():
    """A new track turns on its second contrary vote, not its first; a well-seen one (sum at the
    cap) on its cap + turn-th; a track seen again after a miss starts from 0; after turning, the
    votes that turned it count for its new heading."""
    from fishjax.track.tracker import TrackerState, heading_vote

    cfg = TrackerConfig(heading_cap=4, heading_turn=2)
    s = TrackerState.init(1, cfg)

    def votes(seq, restart_first=False):
        return [heading_vote(s, 0, v, restart_first and i == 0, cfg) for i, v in enumerate(seq)]

    assert votes([-1, -1], restart_first=True) == [False, True] and s.heading[0] == 2
    assert votes([1] * 10) == [False] * 10 and s.heading[0] == 4  # saturates
    assert votes([-1] * 6) == [False] * 5 + [True]
    assert votes([1] * 5 + [-1, 1, -1, 0, -1, 1]) == [False] * 11  # scattered bad frames
    assert votes([-1], restart_first=True) == [False] and s.heading[0] == -1  # restarted: one vote is not enough


def test_heading_follows_a_sharp_turn():
    """A U-turn in 12 frames (15 deg a frame, the body on a 25 px arc) under noise and TAB-like
    single-frame flips (10 %): the reported heading turns with the robot and no flip is taken for
    a turn, or a turn for a flip."""
    poses = []
    for t in range(70):
        if t < 25:
            a, b = 0.0, (200 + 3 * t, 240)
        elif t < 37:
            a = np.pi * (t - 24) / 12
            b = (272 + 25 * np.sin(a), 240 - 25 + 25 * np.cos(a))
        else:
            a, b = np.pi, (272 - 3 * (t - 36), 190)
        poses.append([_pose(b, -a), _pose((500, 400 - t), -np.pi / 2)])
    video = _Video(poses)
    det = LabelDetector(video, noise_px=1.0, flip_prob=0.1, seed=4)
    tracker = Tracker(det, FusedIOL(KalmanPredictor()), TrackerConfig(robots=2))
    bad, gaps = _reversed_rows(video, tracker)
    assert det.flips_injected >= 8  # the single-frame flips were there to be corrected
    assert not bad and not gaps


@pytest.mark.parametrize("contact", ["head_to_tail", "pushed_tail_first"])
def test_heading_holds_when_two_robots_touch(contact):
    """Two robots in contact for 40 frames, each seen with one end at a time near the contact.
    head_to_tail: robot 0's snout on robot 1's fin, both swimming right, and at each frame either
    robot 0's head or robot 1's tail is unseen.  pushed_tail_first: robot 0 swims into robot 1's
    head and pushes it backwards at 2 px a frame with robot 1's head unseen (what TAB did on the
    seed-301 minute of video): robot 1 moves tail first, which used to turn its track round."""
    rng = np.random.default_rng(0)
    poses, seen = [], []
    for t in range(60):
        s = np.ones((2, 3), bool)
        if contact == "head_to_tail":
            x = 200 + 2.0 * t
            poses.append([_pose((x, 240), 0.0), _pose((x + 53 + 44 + 3, 240), 0.0)])
            if 10 <= t < 50:
                s[(0, 0) if rng.random() < 0.5 else (1, 2)] = False
        else:
            x0 = 200 + 2.0 * min(t, 10) + 2.0 * max(t - 10, 0)
            x1 = 200 + 53 + 53 + 4 + 2.0 * max(t - 10, 0)  # pushed from frame 10 on
            poses.append([_pose((x0, 240), 0.0), _pose((min(x1, x0 + 110), 240), np.pi)])
            if t >= 10:
                s[1, 0] = False
        seen.append(s)
    video = _Video(poses, seen)
    det = LabelDetector(video, noise_px=0.5, seed=5)
    tracker = Tracker(det, FusedIOL(KalmanPredictor()), TrackerConfig(robots=2))
    bad, gaps = _reversed_rows(video, tracker)
    assert not bad and not gaps
    assert tracker.summary()["track_flips"] == 0


def test_heading_of_a_robot_that_comes_back_reversed():
    """Robot 0 swims out of the frame to the right and comes back 30 frames later facing left
    (`_Coco`), under noise and single-frame flips: its track is reacquired with the heading it now
    has, not the one it left with, within two frames of being seen whole again."""
    coco = _Coco()
    video = _Video(np.stack([s.keypoints[..., :2] for s in coco.samples]))
    det = LabelDetector(video, noise_px=1.0, flip_prob=0.1, seed=6)
    tracker = Tracker(det, FusedIOL(KalmanPredictor()), TrackerConfig(robots=2))
    bad, _ = _reversed_rows(video, tracker)
    back = min(t for t in range(30, 60) if video.poses[t, 0, 0, 0] < 751)  # its head in view again
    assert not [b for b in bad if b[1] == 1]
    assert not [b for b in bad if b[0] >= back + 2], bad


# ---------------------------------------------------------------------------------------------
# sources
# ---------------------------------------------------------------------------------------------
def test_folder_source_skips_bad_frames(tmp_path):
    import cv2

    from fishjax.track.sources import open_source

    img = np.full((48, 64, 3), 90, np.uint8)
    for i in range(5):
        cv2.imwrite(str(tmp_path / f"f{i}.jpg"), img)
    cv2.imwrite(str(tmp_path / "f10.jpg"), img)  # natural order: after f4
    data = (tmp_path / "f1.jpg").read_bytes()
    (tmp_path / "f1.jpg").write_bytes(data[: len(data) // 2])  # truncated JPEG
    cv2.imwrite(str(tmp_path / "f2.jpg"), np.zeros((40, 64, 3), np.uint8))  # wrong size
    (tmp_path / "f3.jpg").write_bytes(b"not a jpeg at all")
    src = open_source(str(tmp_path))
    with pytest.warns(UserWarning, match="skipping frame"):
        frames = list(src)
    assert [f.index for f in frames] == [0, 4, 5] and frames[-1].file_name == "f10.jpg"
    reasons = {i: r for i, _, r in src.skipped}
    assert sorted(reasons) == [1, 2, 3] and "truncated" in reasons[1] and "size" in reasons[2]


def test_video_source_reports_a_truncated_video(tmp_path):
    import cv2

    from fishjax.track.sources import open_source

    path = tmp_path / "v.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 25, (64, 48))
    for i in range(20):
        writer.write(np.full((48, 64, 3), 10 * i, np.uint8))
    writer.release()
    full = list(open_source(str(path)))
    assert len(full) == 20
    data = path.read_bytes()
    cut = tmp_path / "cut.avi"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    src = open_source(str(cut))
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        frames = list(src)
    assert 0 < len(frames) < 20
    if src.total:  # the header still announces 20 frames: the missing ones are counted
        assert len(frames) + len(src.skipped) == src.total
        assert any("truncated" in str(x.message) for x in w)
        # ... but only up to --max-frames: frames past it were not asked for
        src = open_source(str(cut), max_frames=len(frames) + 3)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            assert len(list(src)) == len(frames)
        assert [i for i, _, _ in src.skipped] == [len(frames), len(frames) + 1, len(frames) + 2]
    assert src.fps == pytest.approx(25.0)  # from the header, for the overlay video


def test_coco_source_reports_dropped_records_and_wants_one_video(video, tmp_path):
    from fishjax.track.sources import open_source

    data = json.loads(Path(video).read_text())
    frames = Path(video).with_suffix("")  # testVideos/ beside testVideos.json

    def write(name, d):
        path = tmp_path / f"{name}.json"
        path.write_text(json.dumps(d))
        (tmp_path / name).symlink_to(frames, target_is_directory=True)
        return str(path)

    bad = json.loads(json.dumps(data))
    bad["images"][3]["file_name"] = "missing.jpg"  # no such file: dropped by the json loader
    with pytest.warns(UserWarning, match="skipped"):
        src = open_source(write("bad", bad))
    assert len(src.skipped) == 1 and src.skipped[0][0] == -1 and src.total == len(data["images"]) - 1
    two = json.loads(json.dumps(data))
    for im in two["images"][:10]:
        im["video"] = "other"
    path = write("two", two)
    with pytest.raises(ValueError, match="2 videos.*--video"):
        open_source(path)
    assert open_source(path, video="other").total == 10
    with pytest.raises(ValueError, match="no video 'nope'"):
        open_source(path, video="nope")
    with pytest.raises(ValueError, match="no usable frames"):
        open_source(write("empty", dict(data, images=[], annotations=[])))


def test_a_stopped_run_still_writes_its_tracks_and_summary(video, tmp_path):
    from fishjax.track.pipeline import TrackingInterrupted, summary_path, track_source

    class StopAfter(Tracker):
        def step(self, image, index=None, file_name=""):
            if self.frames == 5:
                raise KeyboardInterrupt
            return super().step(image, index, file_name)

    tracker = StopAfter(LabelDetector(load_coco(video)), FusedIOL(KalmanPredictor()), TrackerConfig(robots=4))
    out = tmp_path / "t.csv"
    with pytest.raises(TrackingInterrupted) as stop:
        track_source(video, out, tracker, render=tmp_path / "t.mp4", progress=False)
    summary = json.loads(summary_path(out).read_text())
    assert summary["interrupted"] and summary["frames"] == 5 and stop.value.summary["frames"] == 5
    assert len(out.read_text().splitlines()) == 1 + 5 * 4  # header + 4 robots in each of 5 frames
    assert (tmp_path / "t.mp4").stat().st_size > 0


# ---------------------------------------------------------------------------------------------
# commands end to end (tiny random TAB: plumbing, not quality)
# ---------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def tiny_tab(tmp_path_factory):
    from types import SimpleNamespace

    import jax

    from fishjax.models.tab import TABConfig, make_tab
    from fishjax.tab.weights import export_weights

    cfg = TABConfig(backbone="tiny", detector_features=(16, 16, 16), estimator_features=(16, 16, 16))
    v = jax.jit(make_tab(cfg).init)(jax.random.key(0), np.zeros((1, 288, 416, 3), np.float32))
    path = tmp_path_factory.mktemp("tab") / "tiny.msgpack"
    export_weights(SimpleNamespace(params=v["params"], batch_stats=v.get("batch_stats", {})), cfg, path)
    return path


def test_predict_folder_skips_a_truncated_jpeg(tiny_tab, tmp_path):
    import cv2

    from fishjax.tab.predict import Predictor

    img = np.random.default_rng(0).integers(0, 255, (480, 752, 3), np.uint8)
    for name in ("a", "b"):
        cv2.imwrite(str(tmp_path / f"{name}.jpg"), img)
    data = (tmp_path / "b.jpg").read_bytes()
    (tmp_path / "b.jpg").write_bytes(data[: len(data) // 2])  # OpenCV would half-decode it, grey below
    predictor = Predictor.from_file(tiny_tab)
    with pytest.warns(UserWarning, match="skipping .*b.jpg: .*truncated"):
        predictor.predict_folder(tmp_path, progress=False)
    assert [Path(n).name for n, _ in predictor.skipped] == ["b.jpg"]


def _cli(capsys, *args):
    """`python -m fishjax.track.cli ARGS` in this process (the JIT caches stay warm): (code, out, err)."""
    from fishjax.track.cli import main

    capsys.readouterr()
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


def test_track_and_eval_commands(video, tiny_tab, tmp_path, capsys):
    out, mp4 = tmp_path / "tracks.csv", tmp_path / "overlay.mp4"
    code, stdout, err = _cli(
        capsys,
        "track",
        video,
        "--out",
        out,
        "--render",
        mp4,
        "--robots",
        4,
        "--checkpoint",
        tiny_tab,
        "--iol",
        "kalman",
        "--max-frames",
        6,
        "--quiet",
        "--json",
    )
    assert code == 0, err
    summary = json.loads(stdout)
    assert summary["frames"] == 6 and summary["skipped"] == 0
    with out.open() as f:
        assert next(csv.reader(f)) == CSV_HEADER
    assert mp4.stat().st_size > 0 and (tmp_path / "tracks.summary.json").is_file()
    code, stdout, err = _cli(capsys, "eval", "track", "--gt", video, "--tracks", out, "--json")
    assert code == 0, err
    r = json.loads(stdout)
    assert {"mota", "idf1", "id_switches", "rmse_head", "rmse_body", "rmse_tail", "median_body", "roi_share"} <= set(r)
    code, _, err = _cli(capsys, "track", tmp_path / "missing.avi", "--out", out, "--quiet")
    assert code == 2 and "error" in err
    # --robot-length: the length is read against the source's frames; a robot far off the weights' refused.
    code, stdout, err = _cli(
        capsys,
        "track",
        video,
        "--out",
        out,
        "--robots",
        4,
        "--checkpoint",
        tiny_tab,
        "--iol",
        "kalman",
        "--max-frames",
        3,
        "--quiet",
        "--json",
        "--robot-length",
        80,
    )
    assert code == 0 and json.loads(stdout)["frames"] == 3, err
    code, _, err = _cli(capsys, "track", video, "--out", out, "--checkpoint", tiny_tab, "--quiet", "--robot-length", 5)
    assert code != 0 and "0.25-4x" in err


def test_module_entry_point_runs():
    p = subprocess.run(
        [sys.executable, "-m", "fishjax.track.cli", "eval", "track", "-h"], capture_output=True, text=True, timeout=120
    )
    assert p.returncode == 0 and "--tracks" in p.stdout


def test_bench_track_keys(video, tiny_tab):
    from fishjax.track.bench import bench_track, format_bench

    r = bench_track(checkpoint=tiny_tab, data=video.parents[1], frames=8, robots=4, iol="kalman", warmup=2)
    for k in (
        "pipeline_ms",
        "pipeline_fps",
        "roi_ms",
        "iol_ms",
        "decode_ms",
        "tab_frame_ms",
        "parse_ms",
        "assoc_ms",
        "compile_s",
        "swapped_share",
        "longest_swapped_run",
    ):
        assert k in r
    assert r["timed_frames"] == 6 and r["pipeline_ms"] > 0
    assert "reversed headings:" in format_bench(r)


# ---------------------------------------------------------------------------------------------
# detection quality (bundled weights)
# ---------------------------------------------------------------------------------------------
@pytest.mark.slow  # bundled weights
@pytest.mark.skipif(not BUNDLED_TAB.is_file(), reason="no bundled TAB weights (fishjax/weights/tab.msgpack) yet")
def test_roi_detections_agree_with_whole_frame(video):
    from fishjax.data.coco import read_image, video_frames
    from fishjax.tab.predict import Predictor
    from fishjax.track.detector import TABDetector

    det = TABDetector(Predictor.from_file(), slots=4)
    s = video_frames(load_coco(video))[0]
    img = read_image(s)
    gt_body = s.keypoints[:, 1, :2]
    roi = dedupe(det.rois(img, gt_body + 5.0), 12)  # crops a little off centre, as predictions are
    whole = det.whole(img)
    for d in (roi, whole):
        dist = np.linalg.norm(d.kps[:, 1, :2][:, None] - gt_body[None], axis=-1).min(0)
        assert (dist < 4.0).mean() >= 0.75  # most robots found, where they are, in frame pixels


def test_detector_frame_scale_is_the_robots_length_over_the_reference():
    """TABDetector.frame_scale: the letterbox factor it always was for networks of our robots' length
    (any input, any frame size), and the robots' own length over REFERENCE_ROBOT_PX for one told another."""
    from types import SimpleNamespace

    from fishjax.models.tab import TABConfig
    from fishjax.tab.predict import at_input_size, at_robot_length
    from fishjax.track.detector import REFERENCE_ROBOT_PX, TABDetector, frame_scale

    def scale(cfg, hw):
        return TABDetector.frame_scale(SimpleNamespace(predictor=SimpleNamespace(model_cfg=cfg)), hw)

    cfg = TABConfig(backbone="tiny")  # 416x288, 53 px: the reference
    for c in (cfg, at_input_size(cfg, (288, 448)), at_input_size(cfg, (320, 480))):
        for hw in ((480, 752), (720, 1280), (1080, 1920), (752, 480)):
            assert scale(c, hw) == pytest.approx(frame_scale(hw, c.input_hw), abs=1e-6)
    assert scale(cfg, (480, 752)) == 1.0
    told = at_robot_length(cfg, 0.7 * REFERENCE_ROBOT_PX)
    assert scale(told, (480, 752)) == pytest.approx(0.7, abs=1e-5)
    told = at_robot_length(cfg, 120.0, (1280, 720))
    assert scale(told, (720, 1280)) == pytest.approx(120.0 / REFERENCE_ROBOT_PX, abs=1e-5)


@pytest.mark.slow  # bundled weights
@pytest.mark.skipif(not BUNDLED_TAB.is_file(), reason="no bundled TAB weights (fishjax/weights/tab.msgpack) yet")
def test_bundled_tab_told_the_robot_length_finds_heads_of_smaller_robots(video):
    """Frames shrunk 0.7x about their centre (a higher camera): measuring the robots' length itself
    (`estimate_robot_length`, --robot-length auto: within 5 % of the labels') and run at it, the bundled
    TAB finds at least 80 % of the heads within 3 px, and no fewer than as it is (whose limb gates
    expect robots of its own size; heads held to the frame's own head length, not its)."""
    import cv2

    from fishjax.data.coco import read_image, video_frames
    from fishjax.ops.grouping import LIMB_FRACTIONS
    from fishjax.tab.predict import Predictor, estimate_robot_length

    s_, w, h = 0.7, 752, 480
    sw, sh = round(w * s_), round(h * s_)
    x0, y0 = (w - sw) // 2, (h - sh) // 2
    frames, heads, lengths = [], [], []
    for s in video_frames(load_coco(video))[:3]:
        small = np.full((h, w, 3), 128, np.uint8)
        small[y0 : y0 + sh, x0 : x0 + sw] = cv2.resize(read_image(s), (sw, sh), interpolation=cv2.INTER_AREA)
        kp = s.keypoints.copy()
        kp[..., 0] = (kp[..., 0] + 0.5) * sw / w - 0.5 + x0
        kp[..., 1] = (kp[..., 1] + 0.5) * sh / h - 0.5 + y0
        ok = (kp[:, 0, 2] > 0) & (kp[:, 1, 2] > 0)
        frames.append(small)
        heads.append(kp[ok, 0, :2])
        lengths += list(np.linalg.norm(kp[ok, 0, :2] - kp[ok, 1, :2], axis=-1) / LIMB_FRACTIONS[0])
    length = float(np.median(lengths))  # ~67 px: 0.7 x ours

    def share_of_heads_found(predictor):
        near = []
        for img, gt in zip(frames, heads):
            got = np.array([r["keypoints"][0, :2] for r in predictor.predict_images([img])[0]]).reshape(-1, 2)
            d = np.linalg.norm(gt[:, None] - got[None], axis=-1).min(1) if len(got) else np.full(len(gt), np.inf)
            near += list(d < 3.0)
        return np.mean(near)

    as_it_is = share_of_heads_found(Predictor.from_file())
    # --robot-length auto: the network measures the length itself, near enough to find the heads.
    measured, rounds = estimate_robot_length(frames)
    assert abs(measured / length - 1) < 0.05 and len(rounds) >= 2
    told = Predictor.from_file(robot_length=measured)
    assert told.model_cfg.input_hw[1] > 600  # the frame resized ~1/0.7x
    assert share_of_heads_found(told) >= max(0.8, as_it_is)


@pytest.mark.slow  # bundled weights
@pytest.mark.skipif(not BUNDLED_TAB.is_file(), reason="no bundled TAB weights (fishjax/weights/tab.msgpack) yet")
def test_tracker_told_the_robot_length_tracks_smaller_robots(video, tmp_path):
    """The video shrunk 0.7x (experiments/tab/rescaled_set.py): told the robots' length, the tracker
    (bundled TAB and IOL) keeps every robot with its identity, and does better than without it (there the
    TAB trained on camera scales 0.85-1.06 still finds most robots: MOTA 0.91 against >= 0.97 told)."""
    import importlib.util

    from fishjax.ops.grouping import LIMB_FRACTIONS
    from fishjax.track.evaluate import evaluate_tracks
    from fishjax.track.pipeline import build_tracker, track_source

    path = Path(__file__).resolve().parents[1] / "experiments" / "tab" / "rescaled_set.py"
    spec = importlib.util.spec_from_file_location("rescaled_set", path)
    rescaled = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(rescaled)
    assert rescaled.rescale_split(video.parents[1], tmp_path, "testing", "testVideos", 0.7) == 40
    gt = tmp_path / "testing" / "testVideos.json"
    kp = np.concatenate([s.keypoints for s in load_coco(gt).samples])
    ok = (kp[:, 0, 2] > 0) & (kp[:, 1, 2] > 0)
    length = float(np.median(np.linalg.norm(kp[ok, 0, :2] - kp[ok, 1, :2], axis=-1)) / LIMB_FRACTIONS[0])
    reports = {}
    for told in (length, None):
        tracker = build_tracker(cfg=TrackerConfig(robots=4), robot_length=told)
        track_source(gt, tmp_path / f"{told}.csv", tracker, progress=False)
        reports[told] = evaluate_tracks(gt, tmp_path / f"{told}.csv")
    assert reports[length]["mota"] >= 0.97 and reports[length]["id_switches"] == 0
    assert reports[length]["rmse_body"] < 2.0
    assert reports[None]["mota"] < reports[length]["mota"]


@pytest.mark.slow  # bundled weights
def test_roi_slot_groups_run_concurrently_give_one_batchs_detections(video, tiny_tab):
    """Crops split over two concurrent calls (3 + 2 slots; the second skipped when unused) find
    exactly what one 5-slot call finds, in the same order."""
    from fishjax.data.coco import read_image, video_frames
    from fishjax.tab.predict import Predictor
    from fishjax.track.detector import TABDetector, slot_groups

    assert slot_groups(5, 3) == [(0, 3), (3, 5)] and slot_groups(8, 3) == [(0, 3), (3, 6), (6, 8)]
    assert slot_groups(4, 4) == [(0, 4)] and slot_groups(4, 3) == [(0, 2), (2, 4)]
    p = Predictor.from_file(None if BUNDLED_TAB.is_file() else tiny_tab)
    one, two = TABDetector(p, slots=5, group_size=5), TABDetector(p, slots=5, group_size=3)
    s = video_frames(load_coco(video))[0]
    img = read_image(s)
    for centres in (s.keypoints[:, 1, :2] + 3.0, s.keypoints[:2, 1, :2]):  # all slots; only group 1's
        a, b = one.rois(img, centres), two.rois(img, centres)
        assert len(a) == len(b) and (len(a) >= len(centres) or not BUNDLED_TAB.is_file())
        np.testing.assert_allclose(a.kps, b.kps, atol=1e-4)
        np.testing.assert_allclose(a.score, b.score, atol=1e-5)
    red = two._forward_rois(*two._preprocess(img)[:1], np.zeros((5, 2), np.int32))
    assert red["peaks"].shape[0] == 5


def test_roi_geometry_maps_crops_back_to_frame_pixels(video, tiny_tab):
    """Ideal network outputs (the training targets) through the real crops and parsing: every
    robot comes back where it is, in frame pixels, whatever its crop's offset or clamping."""
    from fishjax.data.coco import read_image, video_frames
    from fishjax.tab.predict import Predictor
    from fishjax.track.detector import OracleTABDetector

    coco = load_coco(video)
    det = OracleTABDetector(Predictor.from_file(tiny_tab), coco, slots=4)
    for s in video_frames(coco)[:3]:
        det.file_name = s.file_name
        img = read_image(s)
        gt = s.keypoints
        found = dedupe(det.rois(img, gt[:, 1, :2] + np.array([7.0, -5.0])), 12)
        d = np.linalg.norm(found.kps[:, None, :, :2] - gt[None, :, :, :2], axis=-1)  # (D, G, 3)
        best = d[:, :, 1].argmin(0)
        err = d[best, np.arange(len(gt))]  # (G, 3)
        seen = gt[..., 2] > 0
        assert np.all(err[seen] < 1.0)


@pytest.mark.slow  # bundled weights
def test_device_limb_scores_parse_like_group_robots(video, tiny_tab):
    """The ROI path's PAF line integrals computed in the jitted call (track/grouping.py) give the
    robots that host-side `group_robots` gives, on ideal maps and (when bundled) on TAB's own."""
    from fishjax.data.coco import read_image, video_frames
    from fishjax.tab.predict import Predictor
    from fishjax.track.detector import OracleTABDetector, TABDetector

    coco = load_coco(video)
    pairs = [
        (
            OracleTABDetector(Predictor.from_file(tiny_tab), coco, slots=4),
            OracleTABDetector(Predictor.from_file(tiny_tab), coco, slots=4),
        )
    ]
    if BUNDLED_TAB.is_file():
        p = Predictor.from_file()
        pairs.append((TABDetector(p, slots=4, bake=False), TABDetector(p, slots=4, device_limbs=False, bake=False)))
    pairs[0][1].device_limbs = False
    pairs[0][1]._reduce = __import__("jax").jit(pairs[0][1]._make_reduce())
    for new, old in pairs:
        n = 0
        for s in video_frames(coco)[:4]:
            new.file_name = old.file_name = s.file_name
            img = read_image(s)
            centres = s.keypoints[:, 1, :2] + np.array([6.0, -4.0])
            a, b = new.rois(img, centres), old.rois(img, centres)
            assert len(a) == len(b)
            np.testing.assert_allclose(a.kps, b.kps, atol=1e-4)
            np.testing.assert_allclose(a.score, b.score, atol=1e-4)
            n += len(a)
        assert n >= 8


def test_an_unseen_part_is_never_reported_off_its_robot():
    """A prediction with no history (track just turned round) put a head at (0, 0), 560 px from
    its body, on seed 101: unseen parts farther than 0.8 L go to their last seen offset."""
    kp = np.array([[0.0, 0.0], [500.0, 150.0], [470.0, 180.0]])
    ref = np.array([[40.0, -25.0], [0.0, 0.0], [-30.0, 30.0]])
    out = place_unseen_parts(kp, np.array([False, True, True]), ref)
    np.testing.assert_allclose(out[0], [540.0, 125.0])
    np.testing.assert_allclose(out[1:], kp[1:])  # seen parts untouched
    out = place_unseen_parts(kp, np.array([False, True, True]), np.zeros((3, 2)))
    np.testing.assert_allclose(out[0], kp[1])  # no offset known: onto the body
    near = np.array([[530.0, 130.0], [500.0, 150.0], [np.nan, np.nan]])  # a plausible prediction stays
    out = place_unseen_parts(near, np.array([False, True, False]), ref)
    np.testing.assert_allclose(out[0], near[0])
    np.testing.assert_allclose(out[2], [470.0, 180.0])
