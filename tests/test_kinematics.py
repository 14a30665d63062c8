"""Kinematic invariants of the robot chain (fishjax.sim.kinematics)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fishjax.sim import kinematics as kin


def _random_poses(n=64, seed=0):
    k1, k2, k3 = jax.random.split(jax.random.key(seed), 3)
    pos = jax.random.uniform(k1, (n, 2), minval=0.5, maxval=1.5)
    heading = jax.random.uniform(k2, (n,), minval=-np.pi, maxval=np.pi)
    q = jax.random.uniform(k3, (n, 3), minval=-0.6, maxval=0.6)
    return pos, heading, q


def test_straight_pose_keypoints_known():
    kp = np.asarray(kin.keypoints(jnp.array([1.0, 1.0]), jnp.array(0.0), jnp.zeros(3)))
    np.testing.assert_allclose(
        kp, [[1.0 + kin.HEAD_LEN_M, 1.0], [1.0, 1.0], [1.0 - (kin.S_TAIL_M - kin.HEAD_LEN_M), 1.0]], atol=1e-6
    )
    # Body keypoint at 55 % of the head->tail keypoint length, as in the real labels.
    assert kin.HEAD_LEN_M / kin.S_TAIL_M == pytest.approx(0.55, abs=0.005)


def test_link_lengths_constant_under_any_joint_angles():
    chain = np.asarray(kin.joint_positions(*_random_poses()))  # (n, 5, 2)
    lengths = np.linalg.norm(np.diff(chain, axis=1), axis=-1)
    np.testing.assert_allclose(
        lengths,
        np.broadcast_to([kin.HEAD_LEN_M, kin.LINK1_LEN_M, kin.LINK2_LEN_M, kin.FIN_LEN_M], lengths.shape),
        atol=1e-5,
    )
    assert sum([kin.HEAD_LEN_M, kin.LINK1_LEN_M, kin.LINK2_LEN_M, kin.FIN_LEN_M]) == pytest.approx(kin.ROBOT_LENGTH_M)


def _distance_to_polyline(p, line):
    a, b = line[:-1], line[1:]
    ab = b - a
    t = np.clip(np.sum((p - a) * ab, -1) / np.sum(ab * ab, -1), 0, 1)
    return np.min(np.linalg.norm(a + t[:, None] * ab - p, axis=-1))


def test_keypoints_lie_on_the_midline_at_their_arc_length():
    pos, heading, q = _random_poses(16, seed=1)
    chain = np.asarray(kin.joint_positions(pos, heading, q))
    kp = np.asarray(kin.keypoints(pos, heading, q))
    for i in range(len(chain)):
        for j in range(3):
            assert _distance_to_polyline(kp[i, j], chain[i]) < 1e-5
    # Arc length along the chain from snout to tail keypoint is S_TAIL_M whatever the bend.
    s_samples = np.sort(np.concatenate([np.linspace(0, kin.S_TAIL_M, 50), kin.S_JOINTS_M]))
    along = np.asarray(kin.polyline_length(kin.midline_points(pos, heading, q, s_samples)))
    np.testing.assert_allclose(along, kin.S_TAIL_M, atol=1e-4)


def test_straight_outline_has_the_platform_size():
    body, fin = kin.outline(jnp.array([1.0, 1.0]), jnp.array(0.0), jnp.zeros(3))
    pts = np.concatenate([np.asarray(body), np.asarray(fin)])
    length = pts[:, 0].max() - pts[:, 0].min()
    width = pts[:, 1].max() - pts[:, 1].min()
    assert length == pytest.approx(kin.S_TAIL_M, abs=1e-5)  # snout to the fin's visible end
    assert 0.07 < width <= kin.ROBOT_WIDTH_M  # hull 7.5 cm (~18 px)
    # DESIGN.md: the tail keypoint is the midpoint of the two lobe tips, the rear end of the fin as seen.
    tail = [1.0 - (kin.S_TAIL_M - kin.HEAD_LEN_M), 1.0]
    np.testing.assert_allclose(np.asarray(fin)[[2, 4]].mean(0), tail, atol=1e-6)
    assert np.asarray(fin)[3, 0] > tail[0]  # the notch lies in front of the tips


def test_slim_hull_and_tapered_fin_end_at_the_same_keypoints():
    args = (jnp.array([1.0, 1.0]), jnp.array(0.0), jnp.zeros(3))
    body, _ = kin.outline(*args)
    slim, taper = kin.outline(*args, slim=True, fin="taper")
    half_w = lambda b: (np.asarray(b)[:, 1].max() - np.asarray(b)[:, 1].min()) / 2  # noqa: E731
    assert 0.8 * half_w(body) < half_w(slim) < half_w(body)
    np.testing.assert_allclose(np.asarray(slim)[0], np.asarray(body)[0], atol=1e-7)  # same snout
    tail_x = 1.0 - (kin.S_TAIL_M - kin.HEAD_LEN_M)
    assert abs(np.asarray(taper)[:, 0].min() - tail_x) < 0.002  # the taper ends at the tail keypoint
    assert np.abs(np.asarray(taper)[:, 1] - 1.0).max() < 0.012  # a thin fin, no lobes
