"""Scripted free swimming for data: wandering, turns, wall avoidance and occasional gatherings.

A policy in the form `world.rollout` expects: `scripted_policy(key, env_state, bstate, params) ->
(action (R, 3), bstate)`.  Gatherings send every robot towards one point for a few seconds, so
robots touch, press against each other and cross, as they do in the real videos.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from flax import struct

from fishjax.sim import kinematics as kin
from fishjax.sim.world import EnvParams, EnvState, command_to_action


@struct.dataclass
class BehaviourParams:
    mean_turn_interval_s: float = 2.5
    turn_sigma_rad: float = 1.0
    speed_range_mps: tuple = (0.06, 0.32)
    amp_range_rad: tuple = (0.35, 0.6)
    wall_range_m: float = 0.25  # start turning off a wall this far ahead of the snout
    gather_rate_hz: float = 1 / 12.0
    gather_duration_s: tuple = (3.0, 7.0)
    steer_gain: float = 1.6  # turn rate command per rad of heading error


@struct.dataclass
class BehaviourState:
    wander_heading: jax.Array  # (R,) rad
    speed: jax.Array  # (R,) m/s
    amp: jax.Array  # (R,) rad
    gather_point: jax.Array  # (2,) m
    gather_left_s: jax.Array  # () seconds of gathering left (<= 0: none)


def init_behaviour(key, env_state: EnvState, bp: BehaviourParams = BehaviourParams()) -> BehaviourState:
    n = env_state.pos.shape[0]
    u = jax.random.uniform(key, (2, n))
    return BehaviourState(
        wander_heading=env_state.heading,
        speed=bp.speed_range_mps[0] + u[0] * (bp.speed_range_mps[1] - bp.speed_range_mps[0]),
        amp=bp.amp_range_rad[0] + u[1] * (bp.amp_range_rad[1] - bp.amp_range_rad[0]),
        gather_point=jnp.array([1.5, 1.0]),
        gather_left_s=jnp.zeros(()),
    )


def _wrap(a):
    return jnp.mod(a + jnp.pi, 2 * jnp.pi) - jnp.pi


def make_scripted_policy(bp: BehaviourParams = BehaviourParams()):
    """Build the scripted policy for the given behaviour parameters."""

    def policy(key, s: EnvState, b: BehaviourState, params: EnvParams):
        n = s.pos.shape[0]
        key_u, key_z = jax.random.split(key)
        # Two draws per step for everything (each random call is a large graph to compile).
        u = jax.random.uniform(key_u, (2 * n + 4,))
        z = jax.random.normal(key_z, (n,))
        dt = params.dt_s
        # Wander: at random times each robot picks a new heading and speed.
        change = u[:n] < dt / bp.mean_turn_interval_s
        new_heading = s.heading + bp.turn_sigma_rad * z
        lo, hi = bp.speed_range_mps
        new_speed = lo + u[n : 2 * n] * (hi - lo)
        wander = jnp.where(change, new_heading, b.wander_heading)
        speed = jnp.where(change, new_speed, b.speed)

        # Gatherings: start at random, aim every robot at one point near the middle of the pool.
        start = (b.gather_left_s <= 0) & (u[2 * n] < dt * bp.gather_rate_hz)
        point = jnp.array([params.pool_w_m, params.pool_h_m]) * (0.25 + 0.5 * u[2 * n + 1 : 2 * n + 3])
        dur = bp.gather_duration_s[0] + u[2 * n + 3] * (bp.gather_duration_s[1] - bp.gather_duration_s[0])
        gather_point = jnp.where(start, point, b.gather_point)
        gather_left = jnp.where(start, dur, b.gather_left_s - dt)
        # Each robot aims at its own spot on a small ring around the point, so they meet and
        # jostle rather than all ramming one spot.
        ring = 0.25 * kin.unit(2 * jnp.pi * jnp.arange(n) / n)
        to_point = gather_point + ring - s.pos
        gather_heading = jnp.arctan2(to_point[:, 1], to_point[:, 0])
        gathering = gather_left > 0
        desired = jnp.where(gathering, gather_heading, wander)
        speed = jnp.where(gathering, jnp.maximum(speed, 0.18), speed)

        # Walls: blend in a turn towards the pool centre when the look-ahead point nears a wall.
        snout = s.pos + kin.HEAD_LEN_M * kin.unit(s.heading)
        ahead = snout + bp.wall_range_m * kin.unit(s.heading)
        size = jnp.array([params.pool_w_m, params.pool_h_m])
        margin = 0.0
        out = jnp.maximum(margin - ahead, 0) + jnp.maximum(ahead - (size - margin), 0)
        near_wall = jnp.any(out > 0, axis=-1)
        centre = size / 2 - s.pos
        centre_heading = jnp.arctan2(centre[:, 1], centre[:, 0])
        # Keep turning the same way once a wall turn has begun: choose the side the centre is on.
        desired = jnp.where(near_wall, centre_heading, desired)
        wander = jnp.where(near_wall, centre_heading, wander)

        err = _wrap(desired - s.heading)
        turn = bp.steer_gain * err
        action = command_to_action(speed, turn, params, amp_rad=b.amp[:, None].squeeze(-1))
        return action, b.replace(
            wander_heading=wander, speed=speed, gather_point=gather_point, gather_left_s=gather_left
        )

    return policy


@functools.cache
def scripted_simulator(n_slots: int, chunk_steps: int, observe):
    """Jitted, world-vmapped (init, advance) for scripted swimmers: what `fishjax synth` and the
    IOL training tracks both simulate.  Cached per arguments, so each compiles once.

      init(keys (W,), n_alive (W,)) -> (states, behaviour states), n_slots robot slots per world
      advance(keys (W,), states, behaviours) -> (states, behaviours, observe(traj, params)) after
        chunk_steps control steps, traj = the EnvState of every step (leading axis chunk_steps);
        `observe` must be a hashable (module-level) function.
    """
    from fishjax.sim import world

    params, bparams = EnvParams(), BehaviourParams()
    policy = make_scripted_policy(bparams)

    def init_one(key, n_alive):
        key_env, key_beh = jax.random.split(key)
        s = world.reset(key_env, params, n_slots, n_alive)
        return s, init_behaviour(key_beh, s, bparams)

    def advance_one(key, s, b):
        (s, b), traj = world.rollout(key, s, policy, b, params, chunk_steps)
        return s, b, observe(traj, params)

    return jax.jit(jax.vmap(init_one)), jax.jit(jax.vmap(advance_one))
