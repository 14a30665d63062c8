"""Renderer: labels agree with pixels; occlusion gives v = 0; scenes vary with the seed."""

import jax.numpy as jnp
import numpy as np
import pytest

from fishjax.data.check import robot_coloured
from fishjax.data.synth import render_labelled
from fishjax.render.camera import IMAGE_H, IMAGE_W, Camera
from fishjax.render.geometry import geometry_m
from fishjax.render.scene import make_scene
from fishjax.sim import kinematics as kin


def _crossing_pair():
    """Robot 0 swims right; robot 1 crosses over its body point, heading down (y grows)."""
    pos = jnp.array([[1.0, 1.0], [1.0, 0.93]])
    heading = jnp.array([0.0, np.pi / 2])
    return {k: np.asarray(v) for k, v in geometry_m(pos, heading, jnp.zeros((2, 3))).items()}


def test_occluded_keypoint_is_hidden_and_visible_ones_sit_on_their_robot():
    scene = make_scene(np.random.default_rng(0), 2)
    scene.z_order = np.array([0, 1])  # robot 1 on top
    img, anns = render_labelled(scene, 0, _crossing_pair(), np.ones(2, bool), np.arange(2))
    assert img.shape == (IMAGE_H, IMAGE_W, 3) and img.dtype == np.uint8
    by_id = {a["track_id"]: np.array(a["keypoints"]).reshape(3, 3) for a in anns}
    assert by_id[0][1, 2] == 0, "robot 0's body point lies under robot 1"
    assert by_id[0][0, 2] == 2 and by_id[0][2, 2] == 2
    assert (by_id[1][:, 2] == 2).all()
    body = np.round(by_id[1][1, :2]).astype(int)
    assert robot_coloured(img[body[1], body[0]])
    # The same pose seen from the default camera: keypoints are the camera map of the simulator's.
    kp_px = scene.camera.to_px(_crossing_pair()["keypoints"])
    np.testing.assert_allclose(by_id[1][:, :2], kp_px[1], atol=0.01)


def test_box_and_area_match_the_silhouette():
    scene = make_scene(np.random.default_rng(1), 2)
    img, anns = render_labelled(scene, 0, _crossing_pair(), np.ones(2, bool), np.arange(2))
    for a in anns:
        x, y, w, h = a["bbox"]
        kp = np.array(a["keypoints"]).reshape(3, 3)
        assert (kp[:, 0] >= x).all() and (kp[:, 0] <= x + w).all()
        assert (kp[:, 1] >= y).all() and (kp[:, 1] <= y + h).all()
        assert 800 < a["area"] < 1500  # DESIGN.md: a robot covers ~800-1300 px^2 (sqrt ~32 px)


def test_robot_at_the_image_edge_has_hidden_points_outside():
    cam = Camera()
    # Put the head of a robot 20 px beyond the left image edge.
    head_m = cam.to_m(np.array([[-20.0, 240.0]]))[0]
    pos = jnp.array([[head_m[0] + kin.HEAD_LEN_M, head_m[1]]])
    geom = {k: np.asarray(v) for k, v in geometry_m(pos, jnp.array([np.pi]), jnp.zeros((1, 3))).items()}
    scene = make_scene(np.random.default_rng(2), 1, camera=cam)
    _, anns = render_labelled(scene, 0, geom, np.ones(1, bool), np.arange(1))
    kp = np.array(anns[0]["keypoints"]).reshape(3, 3)
    assert kp[0, 2] == 0 and kp[0, 0] < 0  # true position kept, flagged invisible
    assert kp[1, 2] == 2 and kp[2, 2] == 2
    assert anns[0]["bbox"][0] == 0.0  # box clipped to the image


def test_scenes_differ_by_seed_and_repeat_exactly():
    a = make_scene(np.random.default_rng(5), 3)
    b = make_scene(np.random.default_rng(5), 3)
    c = make_scene(np.random.default_rng(6), 3)
    np.testing.assert_array_equal(a.background, b.background)
    assert np.abs(a.background.astype(int) - c.background.astype(int)).mean() > 3
    assert a.camera != c.camera
    assert not np.array_equal(a.robot_colours, c.robot_colours)


@pytest.mark.parametrize("t", [0, 37])
def test_water_moves_between_frames(t):
    from fishjax.render.scene import water

    s = make_scene(np.random.default_rng(7), 1)
    f0, f1 = water(s, t), water(s, t + 10)
    assert f0.shape == (IMAGE_H, IMAGE_W, 3)
    assert np.abs(f0.astype(int) - f1.astype(int)).max() > 20  # the glints drift
