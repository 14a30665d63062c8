"""The template-matching baseline (fishjax.baselines.template): its Kalman filter and geometry on
hand-made arrays, and tracking on a tiny synthetic video: robots apart stay on their labels, and a
robot whose head is painted over is a miss, then lost for good."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from fishjax.baselines.template import (
    TemplateConfig,
    head_body_from_centres,
    init_state,
    kalman_init,
    kalman_predict,
    kalman_update,
    match_on_ring,
    rotated_template,
    template_centres,
    template_step,
    track_template,
)


# ---------------------------------------------------------------------------------------------
# array code
# ---------------------------------------------------------------------------------------------
def test_kalman_prediction_of_a_constant_velocity_point_is_exact():
    x = np.array([[10.0, 20.0, 1.5, -2.0]])  # at (10, 20), moving (1.5, -2) px/frame
    p = np.tile(np.eye(4), (1, 1, 1))
    xp, pp = kalman_predict(x, p, q_px2=0.5)
    np.testing.assert_allclose(xp, [[11.5, 18.0, 1.5, -2.0]], atol=1e-12)
    assert pp[0, 0, 0] > p[0, 0, 0]  # uncertainty grows when coasting
    # a measurement where it was predicted changes nothing: the filter stays on the line
    xm, _ = kalman_update(xp, pp, xp[:, :2], r_px2=1.0, mask=np.array([True]))
    np.testing.assert_allclose(xm, xp, atol=1e-12)
    # started at rest, fed the point on its line, it learns the velocity
    v = np.array([1.5, -2.0])
    x, p = kalman_init(np.array([[10.0, 20.0]]), r_px2=1.0)
    for t in range(1, 60):
        x, p = kalman_predict(x, p, 0.5)
        x, p = kalman_update(x, p, [[10.0, 20.0] + t * v], 1.0, np.array([True]))
    np.testing.assert_allclose(kalman_predict(x, p, 0.5)[0][0, :2], [10.0, 20.0] + 60 * v, atol=1e-3)
    # not masked: the prior is kept
    xs, ps = kalman_update(xp, pp, [[0.0, 0.0]], 1.0, np.array([False]))
    np.testing.assert_array_equal(xs, xp)
    np.testing.assert_array_equal(ps, pp)


def test_kalman_is_the_model_of_fishjax_iol_kalman():
    from fishjax.iol.kalman import kf_measure, kf_time_update

    x0 = np.array([3.0, -1.0, 0.5, 2.0])
    p0 = np.diag([2.0, 1.0, 5.0, 4.0])
    z = np.array([4.2, 0.7])
    ref_x, ref_p = kf_time_update(x0, p0, 0.7)
    ref_x, ref_p = kf_measure(ref_x, ref_p, z, 1.3)
    xp, pp = kalman_predict(x0[None], p0[None], 0.7)
    x, p = kalman_update(xp, pp, z[None], 1.3, np.array([True]))
    np.testing.assert_allclose(x[0], np.asarray(ref_x), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(p[0], np.asarray(ref_p), rtol=1e-5, atol=1e-5)


def test_head_and_body_come_back_from_the_two_template_centres():
    kps = np.array([[[100.0, 50.0], [140.0, 80.0], [170.0, 90.0]]])
    c = template_centres(kps, (0.2, 0.8))
    np.testing.assert_allclose(c[0, 0], [108.0, 56.0])
    head, body = head_body_from_centres(c, (0.2, 0.8))
    np.testing.assert_allclose(head[0], kps[0, 0])
    np.testing.assert_allclose(body[0], kps[0, 1])


def test_templates_turn_toward_plus_y_for_a_positive_angle():
    patch = np.zeros((31, 31, 1), np.float32)
    patch[15, 15:, 0] = 1.0  # a ray from the centre toward +x
    turned = rotated_template(patch, np.pi / 2, 21)[..., 0]
    assert turned.shape == (21, 21)
    assert turned[10 + 8, 10] > 0.5 and turned[10, 10 + 8] < 0.1  # now toward +y (down in the image)


def test_second_template_is_put_on_the_ring_of_the_rigid_head():
    img = np.zeros((80, 80, 3), np.uint8)
    img[38:43, 20:61] = 255  # a uniform bar: a template on it slides along it
    tmpl = img[33:48, 33:48].astype(np.float32)  # cut at (40, 40)
    xy, score = match_on_ring(img, tmpl, (42.0, 40.0), 6, ring_centre_px=(20.0, 40.0), radius_px=20.0, tol_px=1.0)
    assert score > 0.9
    np.testing.assert_allclose(xy, [40.0, 40.0], atol=0.3)


# ---------------------------------------------------------------------------------------------
# a tiny video
# ---------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def video(tmp_path_factory):
    """10 frames of 3 robots apart (seed 12, as tests/test_track.py uses for robots in view)."""
    from fishjax.data.coco import load_coco, video_frames
    from fishjax.data.synth import SynthConfig, write_dataset
    from fishjax.runtime import enable_compilation_cache

    enable_compilation_cache()
    root = tmp_path_factory.mktemp("tmpl")
    cfg = SynthConfig(train_images=0, test_images=0, train_frames=0, test_frames=10, robots=3, workers=1)
    write_dataset(root, 12, cfg, progress=False)
    gt = root / "testing" / "testVideos.json"
    frames = video_frames(load_coco(gt))
    bodies = np.stack([s.keypoints[:, 1, :2] for s in frames])  # (T, 3, 2)
    gaps = np.linalg.norm(bodies[:, :, None] - bodies[:, None], axis=-1) + 1e9 * np.eye(3)
    assert gaps.min() > 60  # the premise: the robots stay apart
    assert gaps[:, 1].min() > 200  # and robot 1 far from the others: it is the one painted over
    return gt, frames


def test_robots_apart_are_tracked_on_their_labels(video, tmp_path):
    from fishjax.track.evaluate import evaluate_tracks, read_tracks

    gt, frames = video
    out = tmp_path / "tracks.csv"
    summary = track_template(gt, out, TemplateConfig())
    assert summary["frames"] == 10 and summary["lost_at_frame"] == {}
    rows = read_tracks(out)
    assert len(rows) == 30 and all(r["score"] > 0 for r in rows)
    labels = {(i, int(t)): k for i, s in enumerate(frames) for t, k in zip(s.track_ids, s.keypoints)}
    for r in rows:
        g = labels[r["frame"], r["track_id"]]
        assert np.linalg.norm(r["kps"][0] - g[0, :2]) < 2.5  # head
        assert np.linalg.norm(r["kps"][1] - g[1, :2]) < 2.5  # body
    report = evaluate_tracks(gt, out)
    assert report["mota"] == 1.0 and report["id_switches"] == 0


def test_a_robot_painted_over_is_a_miss_and_is_not_found_again(video):
    from fishjax.data.coco import read_image

    _, frames = video
    cfg = replace(TemplateConfig(), max_coast=2)
    images = [read_image(s) for s in frames]
    state = init_state(images[0], frames[0].keypoints, frames[0].track_ids, cfg)
    hidden = range(3, 3 + cfg.max_coast + 1)  # one frame more than it may coast
    for t in range(1, len(frames)):
        img = images[t].copy()
        if t in hidden:  # robot 1's head and its search windows under water colour
            k = frames[t].keypoints[1]
            water = np.median(img.reshape(-1, 3), axis=0)
            cv2_circle(img, (k[0, :2] + k[1, :2]) / 2, 60, water)
        state, res = template_step(state, img, cfg)
        assert res.detected[[0, 2]].all() and res.reported[[0, 2]].all()  # the others are untouched
        if t < hidden[0]:
            assert res.detected[1]
        elif t < hidden[-1]:
            assert not res.detected[1] and res.reported[1] and res.scores[1] == 0.0  # a miss, coasting
        else:  # lost at the frame it missed once too often, and not found when it is back in view
            assert not res.detected[1] and not res.reported[1]
    assert state.lost.tolist() == [False, True, False]


def cv2_circle(img, centre, radius, colour):
    import cv2

    cv2.circle(img, (int(round(centre[0])), int(round(centre[1]))), radius, [float(c) for c in colour], -1)
