"""The predictive safety layer (fishjax.formation.safety): its geometry, when it acts, and that it
removes a contact the baseline alone makes."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fishjax.formation import env as E
from fishjax.formation import evaluate as V
from fishjax.formation import safety as S


def test_segment_distance_equals_a_dense_sampling_and_is_zero_for_crossing_segments():
    rng = np.random.default_rng(0)
    a0, a1, b0, b1 = (rng.uniform(-1, 1, (200, 2)).astype(np.float32) for _ in range(4))
    got = np.asarray(S.segment_distance(*map(jnp.asarray, (a0, a1, b0, b1))))
    t = np.linspace(0, 1, 401, dtype=np.float32)[:, None, None]
    pa, pb = a0 + t * (a1 - a0), b0 + t * (b1 - b0)  # (401, 200, 2)
    dense = np.sqrt(((pa[:, None] - pb[None]) ** 2).sum(-1)).min((0, 1))
    assert np.all(got <= dense + 1e-5)  # never more than the true distance
    np.testing.assert_allclose(got, dense, atol=4e-3)  # the sampling's own error bound
    cross = S.segment_distance(
        jnp.array([-1.0, 0.0]), jnp.array([1.0, 0.0]), jnp.array([0.0, -1.0]), jnp.array([0.0, 1.0])
    )
    assert float(cross) == 0.0


def _state_with(pose, vel, params):
    """A noise-free world's state whose observed poses are `pose` (R, 3), moving at `vel` (R, 2) m/s."""
    _, s = E.reset(jax.random.key(0), params)
    pose = jnp.asarray(pose, jnp.float32)
    v = jnp.concatenate([jnp.asarray(vel, jnp.float32), jnp.zeros((pose.shape[0], 1))], -1)
    hist = pose[None] - jnp.arange(s.obs_hist.shape[0])[:, None, None] * params.world.dt_s * v[None]
    speed = jnp.linalg.norm(jnp.asarray(vel, jnp.float32), axis=-1)
    return s.replace(obs_pose=pose, obs_hist=hist, model_speed=speed, drift_est=jnp.zeros_like(s.drift_est))


@pytest.mark.slow  # long rollouts
def test_filter_keeps_commands_apart_and_turns_robots_off_a_head_on_course():
    p = E.make_params("none")
    straight = jnp.zeros((3, 2))  # 1.25 Hz, no turn
    apart = _state_with([[0.5, 0.5, 0.0], [2.5, 1.5, np.pi], [0.5, 1.6, 0.0]], [[0.2, 0], [-0.2, 0], [0.2, 0]], p)
    np.testing.assert_array_equal(S.filter_actions(apart, p, straight), straight)
    # Robots 0 and 1 swim at each other, 0.9 m between joint 1s; robot 2 is far off.
    head_on = _state_with([[1.0, 1.0, 0.0], [1.9, 1.0, np.pi], [0.5, 1.7, 0.0]], [[0.2, 0], [-0.2, 0], [0.2, 0]], p)
    out = np.asarray(S.filter_actions(head_on, p, straight))
    assert np.all(np.abs(out[:2, 1]) > 0.4)  # both turn hard
    np.testing.assert_array_equal(out[2], 0.0)
    sp = S.SafetyParams()
    clear_cmd = S.clearance(head_on, p, S.candidates(straight, sp), sp)
    clear_out = S.clearance(head_on, p, S.candidates(jnp.asarray(out), sp), sp)
    assert np.all(np.asarray(clear_out[:2, 0]) > np.asarray(clear_cmd[:2, 0]) + 0.1)


@pytest.mark.slow  # long rollouts
def test_when_every_candidate_touches_the_filter_still_acts_and_each_robot_passes_behind_the_other():
    """Robot 0 swims east, robot 1 north across its path 0.15 m ahead: every candidate of both is predicted
    to touch (clearance 0), so the smallest distance cannot rank them; the shortfall still does."""
    p = E.make_params("none")
    sp = S.SafetyParams()
    st = _state_with([[1.0, 1.0, 0.0], [1.15, 0.8, np.pi / 2], [0.3, 1.8, 0.0]], [[0.2, 0], [0, 0.2], [0.2, 0]], p)
    cmd = jnp.zeros((3, 2))
    d = np.asarray(S.predicted_distances(st, p, S.candidates(cmd, sp), sp))  # (R, C, S)
    assert np.all(d[:2].min(-1) == 0.0)  # the premise
    out = np.asarray(S.filter_actions(st, p, cmd, sp))
    assert out[0, 1] < -0.4 and out[1, 1] > 0.4  # 0 turns right (south), 1 left (west): behind each other
    np.testing.assert_array_equal(out[2], 0.0)  # far off: its command stands

    def short(a):
        return np.asarray(S.shortfall(S.predicted_distances(st, p, S.candidates(jnp.asarray(a), sp), sp)[:, 0], sp))

    assert np.all(short(out)[:2] < short(cmd)[:2])


@pytest.mark.slow  # long rollouts
def test_the_safety_layer_removes_a_contact_the_baseline_makes():
    """Start 491 of `split(key(1000), 1024)`, noise-free: the baseline alone touches at 2.6 s (two robots
    crossing on their way to the circle); shielded, no robot touches in the first 10 s."""
    p = E.make_params("none", eval_schedule=True)
    key = jax.random.split(jax.random.key(1000), 1024)[491:492]
    n = int(10.0 / p.world.dt_s)
    touches = []
    for safety in (None, S.SafetyParams()):
        act, ctrl = V.controller_fn("baseline", safety=safety)
        touches.append(int(np.asarray(V.rollout(key, p, ctrl, act, n)["contact"]).sum()))
    assert touches[0] > 0 and touches[1] == 0, touches
