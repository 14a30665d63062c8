"""The pool world: pure reset/step, vmap over worlds and params, walls, contacts, commands."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fishjax.sim import behaviour, world
from fishjax.sim import kinematics as kin

P = world.EnvParams()


@pytest.fixture(scope="module")
def scripted_rollout():
    """Four worlds of 7 robots swimming 600 steps (24 s) with gatherings: (states with (W, T, R, ...))."""
    bp = behaviour.BehaviourParams(gather_rate_hz=0.3)
    policy = behaviour.make_scripted_policy(bp)

    def run(key):
        k1, k2, k3 = jax.random.split(key, 3)
        s = world.reset(k1, P, 7)
        b = behaviour.init_behaviour(k2, s, bp)
        return world.rollout(k3, s, policy, b, P, 600)[1]

    return jax.jit(jax.vmap(run))(jax.random.split(jax.random.key(0), 4))


def _flat_poses(states):
    pos, head, q = jax.vmap(jax.vmap(lambda s: world.pose(s, P)))(states)
    return pos, head, q


def test_nothing_leaves_the_pool(scripted_rollout):
    pos, head, q = _flat_poses(scripted_rollout)
    body, fin = kin.outline(pos, head, q)
    pts = np.concatenate([np.asarray(body), np.asarray(fin)], axis=-2)
    tol = 0.005  # the wall discs approximate the outline to a few mm
    assert pts[..., 0].min() > -tol and pts[..., 0].max() < P.pool_w_m + tol
    assert pts[..., 1].min() > -tol and pts[..., 1].max() < P.pool_h_m + tol
    # ... and robots do reach the walls: the wall zone is used, as on the real platform.
    kp = np.asarray(kin.keypoints(pos, head, q))
    assert (kp[..., 0].min() < 0.1) or (kp[..., 1].min() < 0.1)


def test_robots_touch_but_never_pass_through(scripted_rollout):
    pos, head, q = _flat_poses(scripted_rollout)
    c = np.asarray(kin.midline_points(pos, head, q, kin.COLLIDE_S))  # (W, T, R, K, 2)
    r = kin.COLLIDE_R
    d = np.linalg.norm(c[:, :, :, None, :, None] - c[:, :, None, :, None, :], axis=-1)  # (W,T,R,R,K,K)
    R = c.shape[2]
    d[:, :, np.arange(R), np.arange(R)] = np.inf
    ratio = d / (r[:, None] + r[None, :])
    assert ratio.min() > 0.4, "midline discs sank deep into another robot: midlines about to cross"
    touching = (ratio < 1.05).any(axis=(3, 4, 5)).mean()
    assert touching > 0.05, f"gatherings should make robots touch often, got {touching:.3f}"


def test_reset_and_step_are_pure_and_vmap_over_params():
    key = jax.random.key(3)
    s0 = world.reset(key, P, 3)
    a = jnp.tile(jnp.array([1.5, 0.5, 0.0]), (3, 1))
    s1 = world.step(key, s0, a, P)
    s1b = world.step(key, s0, a, P)
    np.testing.assert_array_equal(np.asarray(s1.pos), np.asarray(s1b.pos))
    # Randomised physics is a vmap over params.
    params = jax.tree.map(lambda x: jnp.stack([x, x]), P)
    params = params.replace(k_speed=jnp.array([0.1, 0.4]))
    run = jax.vmap(lambda p: jax.lax.fori_loop(0, 25, lambda i, s: world.step(key, s, a, p), s0).speed)
    speeds = np.asarray(run(params))
    assert speeds[0].mean() < speeds[1].mean()


def test_speed_and_turn_commands_are_followed_with_lag():
    p = P.replace(current_sigma_mps=0.0, noise_speed_mps=0.0, noise_turn_radps=0.0)
    s = world.reset(jax.random.key(0), p, 1)
    s = s.replace(pos=jnp.array([[1.5, 1.0]]))
    act = world.command_to_action(jnp.array([0.2]), jnp.array([0.3]), p)
    step = jax.jit(lambda s: world.step(jax.random.key(1), s, act, p))
    speeds = []
    for _ in range(150):  # 6 s
        s = step(s)
        speeds.append(float(s.speed[0]))
    assert speeds[5] < 0.1 < speeds[-1]  # lagged response
    assert speeds[-1] == pytest.approx(0.2, rel=0.05)
    assert float(s.turn_rate[0]) == pytest.approx(0.3, rel=0.05)


def test_parked_robots_stay_out():
    s = world.reset(jax.random.key(0), P, 7, n_alive=2)
    step = jax.jit(lambda k, s: world.step(k, s, jnp.tile(jnp.array([2.0, 0.5, 0.2]), (7, 1)), P))
    for i in range(20):
        s = step(jax.random.key(i), s)
    assert np.all(np.asarray(s.pos[2:]) < -5)
    assert np.all((np.asarray(s.pos[:2]) > 0) & (np.asarray(s.pos[:2]) < 3))
