"""fishjax.ops.grouping: limb scores, matching, and robots parsed from rendered targets.

Scenes are robots with known keypoints; their heatmaps and PAFs are rendered with the target
functions of fishjax.ops.heatmaps, peaks found with find_peaks, and group_robots must give the
robots back.
"""

import numpy as np
import pytest

from fishjax.ops.grouping import (
    HEAD_LENGTH_RANGE,
    MAX_LIMB_PX,
    ROBOT_LENGTH_PX,
    clip_head_length,
    fill_missing_parts,
    fit_robot_length,
    group_robots,
    limb_length_bounds,
    limb_scores,
    match_pairs,
    points_in_boxes,
)
from fishjax.ops.heatmaps import find_peaks, keypoint_heatmaps, paf_targets

S = 4
OUT_HW = (72, 104)  # the 288 x 416 input at stride 4
L_HB, L_BT = 0.55 * 53, 0.45 * 53  # px


def robot(head, angle_deg, bend_deg=0.0):
    """(3, 3) [x, y, v] head, body, tail of a robot whose head->body points at angle_deg."""
    a, b = np.deg2rad(angle_deg), np.deg2rad(angle_deg + bend_deg)
    head = np.asarray(head, float)
    body = head + L_HB * np.array([np.cos(a), np.sin(a)])
    tail = body + L_BT * np.array([np.cos(b), np.sin(b)])
    return np.array([[*head, 2], [*body, 2], [*tail, 2]])


def robot_from_tail(tail, angle_deg):
    """A straight robot ending at ``tail``."""
    u = np.array([np.cos(np.deg2rad(angle_deg)), np.sin(np.deg2rad(angle_deg))])
    return robot(np.asarray(tail, float) - (L_HB + L_BT) * u, angle_deg)


def box_of(*robots, margin=6.0, score=0.9):
    """(5,) xyxy + score around the robots' keypoints, clipped to the 416 x 288 image."""
    xy = np.concatenate([r[:, :2] for r in robots])
    lo = np.maximum(xy.min(0) - margin, -0.5)
    hi = np.minimum(xy.max(0) + margin, [415.5, 287.5])
    return np.array([*lo, *hi, score])


def render(robots):
    kps, mask = np.stack(robots), np.ones(len(robots), bool)
    return keypoint_heatmaps(kps, mask, OUT_HW, S, 4.0), paf_targets(kps, mask, OUT_HW, S, 4.0)


def peaks_of(hm):
    return [find_peaks(hm[..., k], threshold=0.1, nms_radius=1, stride=S) for k in range(3)]


def parse(robots, boxes, extra_peaks=None, **kw):
    hm, paf = render(robots)
    peaks = peaks_of(hm)
    for k, p in (extra_peaks or {}).items():
        peaks[k] = np.concatenate([peaks[k], np.asarray(p, float).reshape(-1, 3)])
    return group_robots(peaks, paf, np.asarray(boxes, float).reshape(-1, 5), S, **kw)


def errors(found, truth):
    """(n_truth, 3) px error of each true robot's keypoints in the found robot with the same body."""
    assert len(found) == len(truth)
    out = []
    for t in truth:
        f = min(found, key=lambda r: np.linalg.norm(r["keypoints"][1, :2] - t[1, :2]))
        out.append(np.linalg.norm(f["keypoints"][:, :2] - t[:, :2], axis=1))
    return np.array(out)


# --------------------------------------------------------------------------------------------
# Building blocks
# --------------------------------------------------------------------------------------------
def test_limb_scores_on_a_constant_field():
    paf = np.zeros((10, 10, 2))
    paf[..., 0] = 1.0  # (1, 0) everywhere
    a = np.array([[5.0, 5.0]])
    b = np.array([[25.0, 5.0], [5.0, 25.0], [-15.0, 5.0], [5.0, 5.0]])
    np.testing.assert_allclose(limb_scores(paf, a, b, S)[0, :3], [1.0, 0.0, -1.0], atol=1e-12)
    assert np.isneginf(limb_scores(paf, a, b, S)[0, 3])  # coincident points
    # Twice the max length: OpenPose's distance prior takes 0.5 off.
    np.testing.assert_allclose(limb_scores(paf, a, b[:1], S, max_length=10.0), [[0.5]])
    assert np.isneginf(limb_scores(paf, a, b[:1], S, min_length=20.5)[0, 0])  # too short: no limb
    # 80 % of the samples must support the limb: the perpendicular and reversed ones fail.
    s = limb_scores(paf, a, b[:3], S, min_fraction=0.8)
    assert s[0, 0] == 1.0 and np.isneginf(s[0, 1:]).all()


def test_limb_scores_half_supported():
    paf = np.zeros((10, 10, 2))
    paf[:, :5, 0] = 1.0  # field only on the left half (x < 19.5 px)
    s = limb_scores(paf, np.array([[1.5, 9.5]]), np.array([[37.5, 9.5]]), S, n_samples=10)
    assert 0.3 < s[0, 0] < 0.7
    assert np.isneginf(limb_scores(paf, [[1.5, 9.5]], [[37.5, 9.5]], S, min_fraction=0.8)[0, 0])


def test_points_in_boxes():
    boxes = np.array([[0, 0, 10, 10, 0.9], [5, 5, 20, 20, 0.5]])
    got = points_in_boxes(np.array([[2, 2], [7, 7], [12, 2], [30, 30]]), boxes, margin=0)
    np.testing.assert_array_equal(got, [[1, 0], [1, 1], [0, 0], [0, 0]])
    assert points_in_boxes([[12, 2]], boxes, margin=2)[0, 0]
    assert points_in_boxes([[1, 1]], np.zeros((0, 5))).shape == (1, 0)


def test_match_pairs_hungarian_vs_greedy():
    w = np.array([[0.9, 0.8], [0.8, 0.1]])
    assert match_pairs(w, np.ones((2, 2), bool), "greedy") == [(0, 0), (1, 1)]
    assert match_pairs(w, np.ones((2, 2), bool), "hungarian") == [(0, 1), (1, 0)]  # 1.6 > 1.0
    # Total weight, not number of pairs: one 0.9 beats 0.3 + 0.3 when (1, 1) is not allowed.
    w = np.array([[0.9, 0.3], [0.3, 0.0]])
    allowed = np.array([[True, True], [True, False]])
    assert match_pairs(w, allowed, "hungarian") == [(0, 0)]
    assert match_pairs(np.zeros((0, 3)), np.zeros((0, 3), bool)) == []


# --------------------------------------------------------------------------------------------
# Scenes
# --------------------------------------------------------------------------------------------
def test_one_robot():
    r = robot((100.3, 120.8), 17.0, bend_deg=-20.0)
    found = parse([r], [box_of(r, score=0.9)])
    assert len(found) == 1 and found[0]["box"] == 0
    assert errors(found, [r]).max() < 0.3
    assert 0.85 < found[0]["score"] <= 0.9  # box score x a near-perfect pose score
    np.testing.assert_allclose(found[0]["keypoints"][:, 2], 1.0, atol=0.1)


@pytest.mark.parametrize("angle", [90.0, 60.0, 135.0])
def test_two_crossing_robots_in_one_box(angle):
    # Both head->body limbs cross 15 px from the heads: the PAF there is the mean of the two.
    cross = np.array([115.0, 100.0])
    a = robot(cross - [15.0, 0.0], 0.0)
    u = np.array([np.cos(np.deg2rad(angle)), np.sin(np.deg2rad(angle))])
    b = robot(cross - 15.0 * u, angle)
    for matching in ("hungarian", "greedy"):
        found = parse([a, b], [box_of(a, b)], matching=matching)
        assert len(found) == 2 and {f["box"] for f in found} == {0}
        assert errors(found, [a, b]).max() < 0.3


@pytest.mark.parametrize("antiparallel", [False, True])
def test_two_touching_robots_side_by_side(antiparallel):
    a = robot((100.0, 100.0), 0.0)
    b = robot((153.0, 110.0), 180.0) if antiparallel else robot((100.0, 110.0), 0.0)  # 10 px: touching
    for boxes in ([box_of(a, b)], [box_of(a), box_of(b)]):
        found = parse([a, b], boxes)
        assert len(found) == 2
        # Max-composited Gaussians 10 px apart nudge each other's neighbours: ~0.25 px here.
        assert errors(found, [a, b]).max() < 0.5


def test_head_to_head_overlap_is_completed_by_geometry():
    # Antiparallel robots lying on one line, head to head, body->tail limbs overlapping: the
    # averaged PAF cancels over half of each, so no tail passes min_fraction (and each body's
    # short pair with the other's tail, backed by the other's field, is too short to be a limb);
    # the completion pass (weaker support + length + bend) gives the tails back.
    a, b = robot((100.0, 100.0), 0.0), robot((170.0, 100.0), 180.0)
    found = parse([a, b], [box_of(a, b)], complete_limbs=False)
    assert len(found) == 2 and all(np.isnan(f["keypoints"][2, 0]) for f in found)
    found = parse([a, b], [box_of(a, b)])
    assert len(found) == 2 and errors(found, [a, b]).max() < 0.3
    alone = parse([a], [box_of(a)])[0]["score"]
    assert all(f["score"] < alone - 0.05 for f in found)  # a weakly supported limb scores less


def test_head_just_outside_its_box():
    r = robot((80.0, 60.0), 0.0)
    box = box_of(r)
    box[0] = r[0, 0] + 2.0  # the box starts 2 px after the snout
    found = parse([r], [box], box_margin=5.0)
    assert len(found) == 1 and errors(found, [r]).max() < 0.3
    found = parse([r], [box], box_margin=0.0)  # without the margin the head cannot join
    assert len(found) == 1 and np.isnan(found[0]["keypoints"][0, :2]).all() and found[0]["keypoints"][0, 2] == 0
    np.testing.assert_allclose(found[0]["keypoints"][1:, :2], r[1:, :2], atol=0.3)


def test_spurious_peaks_are_ignored():
    r = robot((100.0, 100.0), 30.0)
    n = np.array([-np.sin(np.deg2rad(30)), np.cos(np.deg2rad(30))])  # normal to the robot
    extra = {
        0: [
            [*(r[1, :2] + 12 * n), 0.9],  # a strong head beside the body, no PAF towards it
            [*((r[0, :2] + r[1, :2]) / 2), 0.3],
        ],  # a weak head on the real head->body limb
        1: [[*(r[2, :2] - 12 * n), 0.8]],  # a body with nothing attached
        2: [[*(r[1, :2] - 14 * n), 0.9]],  # a tail off the limb
    }
    box = box_of(r, margin=16.0)  # every spurious peak lies in the box
    found = parse([r], [box], extra_peaks=extra)
    assert len(found) == 1
    assert errors(found, [r]).max() < 0.3


def test_greedy_keeps_a_strong_limb_that_hungarian_trades_away():
    # A spurious body 18 px down the real head->body limb, and a spurious head on that limb 19 px
    # before the real body. Hungarian's best total pairs real head + spurious body and spurious
    # head + real body (two good limbs beat one perfect one); greedy takes the perfect one first.
    r = robot((100.0, 100.0), 0.0)
    extra = {0: [[110.0, 98.0, 0.9]], 1: [[118.0, 102.5, 0.9]]}
    box = box_of(r, margin=10.0)
    found = parse([r], [box], extra_peaks=extra, matching="greedy")
    assert len(found) == 1 and errors(found, [r]).max() < 0.3
    found = parse([r], [box], extra_peaks=extra, matching="hungarian")
    assert len(found) == 2


def test_robots_near_the_border():
    a = robot((0.5, 1.0), 20.0)  # the snout a pixel from the top-left corner
    b = robot_from_tail((415.0, 287.0), 30.0)  # the fin at the bottom-right corner
    c = robot((200.0, 286.5), -5.0)  # along the bottom edge
    found = parse([a, b, c], [box_of(a), box_of(b), box_of(c)])
    assert len(found) == 3
    assert errors(found, [a, b, c]).max() < 0.3


def test_robots_without_a_box():
    a, b = robot((60.0, 60.0), 0.0), robot((250.0, 200.0), 45.0)
    found = parse([a, b], [box_of(a, score=0.8)])
    assert len(found) == 1 and found[0]["box"] == 0  # b is dropped: no box confirms it
    found = parse([a, b], [box_of(a, score=0.8)], keep_unboxed=True, unboxed_score=0.5)
    assert len(found) == 2 and sorted(f["box"] for f in found) == [-1, 0]
    assert errors(found, [a, b]).max() < 0.3
    assert found[0]["box"] == 0 and found[1]["score"] < found[0]["score"]
    assert parse([a], np.zeros((0, 5))) == []


def test_a_robot_is_never_split_between_boxes():
    r = robot((100.0, 100.0), 0.0)
    front = box_of(r[:2], score=0.6)  # head + body
    back = box_of(r[1:], score=0.9)  # body + tail
    found = parse([r], [front, back])
    assert len(found) == 1 and errors(found, [r]).max() < 0.3
    assert found[0]["box"] == 1  # 2 parts in each, the body in both: the higher score wins
    whole = box_of(r, score=0.5)
    found = parse([r], [back, whole])
    assert len(found) == 1 and found[0]["box"] == 1  # all 3 parts beat a higher score


def test_round_trip_random_scenes():
    """targets -> peaks -> robots gives the keypoints back within 0.3 px (non-touching robots)."""
    rng = np.random.default_rng(0)
    worst, n_robots = 0.0, 0
    for _ in range(8):
        # One robot per 104 x 144 px region, so robots never touch.
        regions = rng.choice(8, size=rng.integers(1, 7), replace=False)
        robots = []
        for k in regions:
            x0, y0 = 104 * (k % 4), 144 * (k // 4)
            while True:
                r = robot(rng.uniform([x0, y0], [x0 + 104, y0 + 144]), rng.uniform(0, 360), rng.uniform(-35, 35))
                if np.all(r[:, :2] > [x0 + 3, y0 + 3]) and np.all(r[:, :2] < [x0 + 101, y0 + 141]):
                    break
            robots.append(r)
        boxes = [box_of(r, score=rng.uniform(0.5, 1.0)) for r in robots]
        for matching in ("hungarian", "greedy"):
            found = parse(robots, boxes, matching=matching)
            worst = max(worst, errors(found, robots).max())
        n_robots += len(robots)
    assert n_robots >= 20 and worst < 0.3


def test_no_peaks_no_robots():
    paf = np.zeros((*OUT_HW, 4))
    empty = np.zeros((0, 3))
    box = np.array([[0, 0, 100, 100, 0.9]])
    assert group_robots([empty] * 3, paf, box) == []
    assert group_robots([empty, np.array([[50.0, 50.0, 1.0]]), empty], paf, box) == []  # a lone body
    assert len(group_robots([empty, np.array([[50.0, 50.0, 1.0]]), empty], paf, box, min_parts=1)) == 1


def test_max_limb_defaults():
    np.testing.assert_allclose(MAX_LIMB_PX, [1.5 * 0.55 * 53, 1.15 * 0.45 * 53])


def test_another_robots_tail_past_the_body_tail_gate_is_not_taken():
    """Robot A's own tail peak is missing, and so is the body peak of robot B, whose tail lies 1.38x
    A's body->tail length from A's body, 20 degrees off A's axis (B stands across A's tail).  Too
    weakly supported for a confirmed limb, that tail was attached to A by limb completion under the
    1.5x gate of before (as seen where two bodies overlap in the seed-101 video); under
    the body->tail gate (1.15x) it is no candidate, and A's tail is left to `fill_missing_parts`."""
    a = robot((60, 100), 0.0)
    tail_b = a[1, :2] + 1.38 * L_BT * np.array([np.cos(np.deg2rad(20)), np.sin(np.deg2rad(20))])
    b = robot_from_tail(tail_b, 90.0)
    hm, paf = render([a, b])
    peaks = peaks_of(hm)
    for k, r in ((2, a), (1, b)):  # A's tail and B's body go unseen
        near = np.linalg.norm(peaks[k][:, :2] - r[k, :2], axis=1) < 4
        assert near.sum() == 1
        peaks[k] = peaks[k][~near]
    boxes = np.stack([box_of(a, b)])
    old = dict(max_lengths=(1.5 * L_HB, 1.5 * L_BT), min_lengths=limb_length_bounds()["min_lengths"])
    for bounds, a_takes_it in ((old, True), (limb_length_bounds(), False)):
        found = group_robots(peaks, paf, boxes, S, **bounds)
        rob_a = min(found, key=lambda r: np.linalg.norm(r["keypoints"][1, :2] - a[1, :2]))
        assert np.linalg.norm(rob_a["keypoints"][:2, :2] - a[:2, :2], axis=1).max() < 0.5
        assert (np.linalg.norm(rob_a["keypoints"][2, :2] - tail_b) < 2) == a_takes_it


# --------------------------------------------------------------------------------------------
# Filling a missing head or tail
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("part", [0, 2])
@pytest.mark.parametrize("weak", [0.06, 0.0])  # a weak peak under the threshold / no peak at all
def test_fill_missing_part(part, weak):
    """A part whose peak is too weak to be found is recovered from the weak peak (exactly) or,
    with none, placed at limb length along the robot's field (bent robot: its own PAF, not the
    other limb's direction)."""
    truth = [robot((120, 100), 20.0, bend_deg=30.0), robot((250, 150), 200.0)]
    hm, paf = render(truth)
    hm = hm.copy()
    ys, xs = np.mgrid[: OUT_HW[0], : OUT_HW[1]]
    near = np.hypot(xs * S + S / 2 - 0.5 - truth[0][part, 0], ys * S + S / 2 - 0.5 - truth[0][part, 1]) < 12
    hm[..., part] = np.where(near, hm[..., part] * weak, hm[..., part])
    found = group_robots(peaks_of(hm), paf, np.stack([box_of(truth[0]), box_of(truth[1])]), S)
    mine = min(found, key=lambda r: np.linalg.norm(r["keypoints"][1, :2] - truth[0][1, :2]))
    assert not np.isfinite(mine["keypoints"][part, 0])  # grouping alone leaves it out
    filled = fill_missing_parts(found, hm, paf, S)
    mine = min(filled, key=lambda r: np.linalg.norm(r["keypoints"][1, :2] - truth[0][1, :2]))
    err = np.linalg.norm(mine["keypoints"][part, :2] - truth[0][part, :2])
    assert mine["filled"] == [part]
    assert err < (0.5 if weak else 3.0), err
    assert (mine["keypoints"][part, 2] > 0) == (weak > 0)
    other = max(filled, key=lambda r: np.linalg.norm(r["keypoints"][1, :2] - truth[0][1, :2]))
    assert other["filled"] == [] and np.allclose(other["keypoints"][:, :2], truth[1][:, :2], atol=0.1)


def test_fill_missing_does_not_take_another_robots_part():
    """A's head peak is gone and B's head lies 7 px from where A's should be: A's head is placed
    by geometry (score 0), not on B's head."""
    a = robot((150, 100), 0.0)
    b = robot((150, 107), 90.0)
    hm, paf = render([a, b])
    hm = hm.copy()
    ys, xs = np.mgrid[: OUT_HW[0], : OUT_HW[1]]
    hm[..., 0] *= np.hypot(xs * S + S / 2 - 0.5 - a[0, 0], ys * S + S / 2 - 0.5 - a[0, 1]) > 3
    found = group_robots(peaks_of(hm), paf, np.stack([box_of(a), box_of(b)]), S)
    for r in found:  # as if A's head limb had failed
        if np.linalg.norm(r["keypoints"][1, :2] - a[1, :2]) < 1:
            r["keypoints"][0] = (np.nan, np.nan, 0.0)
    filled = fill_missing_parts(found, hm, paf, S)
    mine = min(filled, key=lambda r: np.linalg.norm(r["keypoints"][1, :2] - a[1, :2]))
    assert mine["filled"] == [0] and mine["keypoints"][0, 2] == 0.0
    assert np.linalg.norm(mine["keypoints"][0, :2] - a[0, :2]) < 3.0
    assert np.linalg.norm(mine["keypoints"][0, :2] - b[0, :2]) > 5.0


def test_clip_head_length_moves_only_heads_out_of_the_rigid_range():
    """A head pulled 4 px towards its body (as at a contact) goes back to the range's edge along
    the same direction; a head in range, the tail, the scores and a robot without a body stay."""
    lo = HEAD_LENGTH_RANGE[0] * L_HB
    hi = HEAD_LENGTH_RANGE[1] * L_HB
    ok = robot((100, 100), 30.0, bend_deg=40.0)
    short = robot((200, 100), 120.0)
    u = (short[1, :2] - short[0, :2]) / L_HB
    short[0, :2] += 4.0 * u  # 25.2 px long, under lo = 28.0
    long = robot((300, 100), -60.0)
    long[0, :2] -= 5.0 * (long[1, :2] - long[0, :2]) / L_HB  # 34.2 px, over hi = 30.9
    headless = robot((150, 200), 0.0)
    headless[1] = (np.nan, np.nan, 0.0)
    robots = [{"keypoints": r.copy(), "score": 0.5} for r in (ok, short, long, headless)]
    out = clip_head_length(robots)
    assert np.array_equal(out[0]["keypoints"], ok)
    for r, truth, want in ((out[1], short, lo), (out[2], long, hi)):
        v, v0 = r["keypoints"][0, :2] - r["keypoints"][1, :2], truth[0, :2] - truth[1, :2]
        assert np.isclose(np.linalg.norm(v), want)
        assert np.isclose(np.dot(v, v0) / (np.linalg.norm(v) * np.linalg.norm(v0)), 1.0)  # same direction
        assert np.array_equal(r["keypoints"][1:], truth[1:]) and r["keypoints"][0, 2] == truth[0, 2]
    assert np.array_equal(out[3]["keypoints"], headless, equal_nan=True)
    assert robots[1]["keypoints"][0, 0] == short[0, 0]  # the input is not edited


# --------------------------------------------------------------------------------------------
# Robots of another size (another camera, another input scale)
# --------------------------------------------------------------------------------------------
def _scaled_scene(k):
    """Two bent robots k x the default length, and their boxes."""
    truth = []
    for head, angle, bend in (((40, 60), 10.0, 25.0), ((260, 200), 190.0, -20.0)):
        r = robot(head, angle, bend)
        r[:, :2] = r[0, :2] + k * (r[:, :2] - r[0, :2])
        truth.append(r)
    return truth, np.stack([box_of(r) for r in truth])


def test_length_gates_follow_the_robot_length():
    """Robots 0.6x the default length: the default gates refuse their body->tail limb (14.3 px, at
    the 14.3 px floor); 1.6x: the default head range pulls their 46.6 px heads in to 30.9 px.  Gates
    from their own length (`limb_length_bounds`, `robot_length=`) keep both whole."""
    small, boxes = _scaled_scene(0.6)
    assert all(not np.isfinite(r["keypoints"][2, 0]) for r in parse(small, boxes))
    found = parse(small, boxes, **limb_length_bounds(0.6 * ROBOT_LENGTH_PX))
    assert len(found) == 2 and errors(found, small).max() < 0.3

    big, boxes = _scaled_scene(1.6)
    found = parse(big, boxes, **limb_length_bounds(1.6 * ROBOT_LENGTH_PX))
    assert len(found) == 2 and errors(found, big).max() < 0.3
    assert errors(clip_head_length(found, robot_length=1.6 * ROBOT_LENGTH_PX), big).max() < 0.3
    assert errors(clip_head_length(found, robot_length=ROBOT_LENGTH_PX), big).max() > 10


def test_clip_head_length_holds_heads_to_the_frames_own_head_length():
    """Four robots seen 0.85x smaller, one head pulled 3 px towards its body: held at the frame's
    median head length, only that head moves, back onto its true place's range; a length fixed
    for the weights' robots would push every head out.  Two robots are too few to measure: left."""
    k = 0.85
    truth = []
    for head, angle in (((40, 60), 10.0), ((260, 200), 190.0), ((100, 300), 80.0), ((400, 100), -30.0)):
        r = robot(head, angle, 20.0)
        r[:, :2] = r[0, :2] + k * (r[:, :2] - r[0, :2])
        truth.append(r)
    pulled = [t.copy() for t in truth]
    u = (pulled[1][1, :2] - pulled[1][0, :2]) / (k * L_HB)
    pulled[1][0, :2] += 3.0 * u
    robots = [{"keypoints": r.copy(), "score": 0.5} for r in pulled]
    out = clip_head_length(robots)
    for i in (0, 2, 3):
        assert np.array_equal(out[i]["keypoints"], truth[i])
    back = np.linalg.norm(out[1]["keypoints"][0, :2] - out[1]["keypoints"][1, :2])
    assert np.isclose(back, HEAD_LENGTH_RANGE[0] * k * L_HB)
    assert errors(clip_head_length(robots, robot_length=ROBOT_LENGTH_PX), truth).max() > 0.9
    assert all(np.array_equal(a["keypoints"], b) for a, b in zip(clip_head_length(robots[:2]), pulled[:2]))


def test_fit_robot_length_reads_the_rigid_head():
    """The median head->body distance / 0.55, whatever the bodies' bends; unlabelled heads are left out."""
    rng = np.random.default_rng(0)
    kps = np.stack([robot((100, 100), rng.uniform(0, 360), rng.uniform(-60, 60))[:, :2] for _ in range(50)])
    kps = 100.0 + 0.7 * (kps - 100.0)  # robots 0.7x the default length
    vis = np.ones((50, 3), bool)
    kps[:5, 0] += 40.0
    vis[:5, 0] = False  # these heads are wrong, and not labelled
    assert fit_robot_length(kps, vis) == pytest.approx(0.7 * 53.0)
    with pytest.raises(ValueError, match="head and body"):
        fit_robot_length(kps, np.zeros((50, 3), bool))
