"""The pool world: CPG-driven robots, lagged speed/turn response, currents, walls and collisions.

Pure gymnax-style functions on separate pytrees: `reset(key, params) -> state` and
`step(key, state, action, params) -> state`.  Robots are vectorised along the leading axis of every
state field (shape comments use R = max robots); independent worlds are a `jax.vmap` over keys
(and params, to randomise the physics); rollouts are a `lax.scan` over `step`.

An action is what the real robots accept, per robot: (tail-beat frequency Hz, amplitude rad,
turning offset rad), held for one control period `params.dt_s` (40 ms, the camera's frame time).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from fishjax.sim import kinematics as kin

MAX_ROBOTS = 7


@struct.dataclass
class EnvParams:
    """Physics of one world.  Every field may be batched for a vmap over randomised worlds."""

    pool_w_m: float = 3.0
    pool_h_m: float = 2.0
    dt_s: float = 0.04
    # CPG: commanded (freq, amp, offset) reach the oscillator through first-order lags.
    cpg_tau_s: float = 0.25
    wave_lag_rad: float = 1.0  # phase lag between successive joints: the travelling wave
    amp_split: tuple = (0.35, 0.65, 1.0)  # share of the amplitude at joints 1..3
    offset_split: tuple = (0.45, 0.35, 0.2)  # share of the turning offset at joints 1..3
    recoil: float = 0.12  # head yaw oscillation relative to the tail amplitude
    # Steady state: speed = k_speed * freq * amp, turn rate = k_turn * offset * (freq + turn_f0).
    k_speed: float = 0.30  # (m/s) / (Hz rad)
    k_turn: float = 1.1  # (rad/s) / (rad Hz)
    turn_f0_hz: float = 0.6
    max_speed_mps: float = 0.45
    speed_tau_s: float = 0.7  # surge lag
    turn_tau_s: float = 0.3  # yaw lag
    # Disturbance: a slowly varying uniform current (Ornstein-Uhlenbeck) plus per-robot noise.
    current_sigma_mps: float = 0.02
    current_tau_s: float = 8.0
    noise_speed_mps: float = 0.02
    noise_turn_radps: float = 0.08
    # Contacts: iterations of the disc-overlap projection per step.
    collide_iters: int = struct.field(pytree_node=False, default=6)


@struct.dataclass
class EnvState:
    """State of one world; R = MAX_ROBOTS (or the count given to `reset`)."""

    pos: jax.Array  # (R, 2) joint-1 (body keypoint) position, m
    heading: jax.Array  # (R,) mean swimming direction, rad
    speed: jax.Array  # (R,) surge speed, m/s
    turn_rate: jax.Array  # (R,) rad/s
    phase: jax.Array  # (R,) CPG phase, rad
    cpg: jax.Array  # (R, 3) oscillator's current (freq Hz, amp rad, offset rad)
    current: jax.Array  # (2,) water current, m/s
    alive: jax.Array  # (R,) bool, robots taking part (the rest are parked and ignored)
    time_s: jax.Array  # () seconds since reset


def joint_angles(state: EnvState, params: EnvParams):
    """Joint angles (R, 3) and head recoil (R,) from the CPG: a wave travelling to the tail."""
    freq, amp, offset = state.cpg[:, 0], state.cpg[:, 1], state.cpg[:, 2]
    i = jnp.arange(3)
    wave = jnp.sin(state.phase[:, None] - params.wave_lag_rad * i)
    q = jnp.asarray(params.offset_split) * offset[:, None] + jnp.asarray(params.amp_split) * amp[:, None] * wave
    # The head yaws against the tail beat; the joints compensate so the body wave stays the same.
    recoil = -params.recoil * amp * jnp.sin(state.phase + 0.5)
    q = q.at[:, 0].add(-recoil)
    del freq
    return q, recoil


def pose(state: EnvState, params: EnvParams):
    """Kinematic pose: (pos (R,2), head angle (R,), joint angles (R,3)) for forward kinematics."""
    q, recoil = joint_angles(state, params)
    return state.pos, state.heading + recoil, q


def keypoints(state: EnvState, params: EnvParams):
    """Keypoints head, body, tail in pool metres: (R, 3, 2)."""
    return kin.keypoints(*pose(state, params))


def random_poses(key, n, params: EnvParams, margin_m=0.35):
    """Non-overlapping random positions and headings for n robots (rejection on a jittered grid)."""
    # A 6 x 4 grid of cells over the pool; robots take distinct cells, jittered inside them.
    gx, gy = 6, 4
    u = jax.random.uniform(key, (gx * gy + 3 * n,))
    cells = jnp.argsort(u[: gx * gy])[:n]  # a random permutation, cheaper to compile than permutation()
    cx = (cells % gx + 0.5) / gx
    cy = (cells // gx + 0.5) / gy
    jit = 0.3 * u[gx * gy : gx * gy + 2 * n].reshape(n, 2) - 0.15
    w_in = params.pool_w_m - 2 * margin_m
    h_in = params.pool_h_m - 2 * margin_m
    pos = jnp.stack([margin_m + (cx + jit[:, 0] / gx) * w_in, margin_m + (cy + jit[:, 1] / gy) * h_in], -1)
    heading = (2 * u[gx * gy + 2 * n :] - 1) * jnp.pi
    return pos, heading


def reset(key, params: EnvParams, n_robots=MAX_ROBOTS, n_alive=None) -> EnvState:
    """Random start: robots apart, at rest with a small beat.  `n_alive` (traced ok) <= n_robots."""
    key_pose, key_phase, key_cur = jax.random.split(key, 3)
    pos, heading = random_poses(key_pose, n_robots, params)
    alive = jnp.arange(n_robots) < (n_robots if n_alive is None else n_alive)
    pos = jnp.where(alive[:, None], pos, -10.0 - 2.0 * jnp.arange(n_robots)[:, None])  # parked far away
    cpg = jnp.tile(jnp.array([1.0, 0.3, 0.0]), (n_robots, 1))
    return EnvState(
        pos=pos,
        heading=heading,
        speed=jnp.zeros(n_robots),
        turn_rate=jnp.zeros(n_robots),
        phase=jax.random.uniform(key_phase, (n_robots,), maxval=2 * jnp.pi),
        cpg=cpg,
        current=params.current_sigma_mps * jax.random.normal(key_cur, (2,)),
        alive=alive,
        time_s=jnp.zeros(()),
    )


def _collide(pos, heading, q, alive, params: EnvParams):
    """Push overlapping robots apart and out of the walls: discs along each midline must not overlap.

    pos (R,2), heading (R,), q (R,3), alive (R,) -> corrected pos (R,2).  For every pair of
    robots the deepest overlapping disc pair pushes both robots apart by half its depth (one
    contact per pair, so a long side-by-side contact does not over-push); a few projection
    iterations settle piles of robots.  Contacts press and slide; midlines never cross.  Written
    structure-of-arrays over all R*K discs: on XLA:CPU that is 2-3x faster than (..., 2) tensors.
    """
    n_robots, n_discs = pos.shape[0], len(kin.COLLIDE_S)
    r = jnp.tile(jnp.asarray(kin.COLLIDE_R), n_robots)  # (R*K,)
    owner = np.repeat(np.arange(n_robots), n_discs)
    live = jnp.repeat(alive, n_discs)
    pair = (owner[:, None] != owner[None, :]) & live[:, None] & live[None, :]  # (R*K, R*K)

    def per_robot_pair(x):  # (R*K, R*K) -> (R, R, K*K)
        return x.reshape(n_robots, n_discs, n_robots, n_discs).transpose(0, 2, 1, 3).reshape(n_robots, n_robots, -1)

    def one_iter(_, pos):
        c = kin.midline_points(pos, heading, q, kin.COLLIDE_S).reshape(-1, 2)
        dx = c[:, 0][:, None] - c[:, 0][None, :]
        dy = c[:, 1][:, None] - c[:, 1][None, :]
        dist = jnp.sqrt(dx * dx + dy * dy + 1e-12)
        pen = jnp.where(pair, jnp.maximum(r[:, None] + r[None, :] - dist, 0.0), 0.0)
        pen, w = per_robot_pair(pen), per_robot_pair(1.0 / dist)
        deepest = jnp.argmax(pen, axis=-1)[..., None]  # (R, R, 1)
        depth = jnp.take_along_axis(pen, deepest, -1)[..., 0]
        scale = 0.5 * depth * jnp.take_along_axis(w, deepest, -1)[..., 0]
        ux = jnp.take_along_axis(per_robot_pair(dx), deepest, -1)[..., 0]
        uy = jnp.take_along_axis(per_robot_pair(dy), deepest, -1)[..., 0]
        return pos + jnp.stack([(scale * ux).sum(1), (scale * uy).sum(1)], -1)

    # Walls inside the loop: a robot squeezed against a wall passes the push on to its neighbour.
    return jax.lax.fori_loop(0, params.collide_iters, lambda i, p: _walls(one_iter(i, p), heading, q, params), pos)


def _walls(pos, heading, q, params: EnvParams):
    """Translate each robot so its whole outline lies in the pool: it slides along the wall."""
    c = kin.midline_points(pos, heading, q, kin.WALL_S)  # (R, K, 2)
    r = jnp.asarray(kin.WALL_R)
    lo = jnp.max(jnp.maximum(r[:, None] - c, 0.0), axis=1)  # (R, 2) overshoot past x=0 / y=0
    size = jnp.array([params.pool_w_m, params.pool_h_m])
    hi = jnp.max(jnp.maximum(c + r[:, None] - size, 0.0), axis=1)
    return pos + lo - hi


def integrate(z, state: EnvState, action, params: EnvParams):
    """One control period of swimming with its noise given, before contacts and walls.

    z: (2 + 3R,) standard normals (current, speed noise, turn noise).  Returns (state moved freely,
    heading unit vectors (R, 2)).  `step` draws z and projects; the formation environment's batched
    step (fishjax/formation/physics.py) shares this and projects all worlds at once."""
    dt = params.dt_s
    cmd = jnp.clip(action, jnp.array([0.0, 0.0, -0.8]), jnp.array([3.0, 0.8, 0.8]))
    cpg = state.cpg + (cmd - state.cpg) * (dt / params.cpg_tau_s)
    phase = jnp.mod(state.phase + 2 * jnp.pi * cpg[:, 0] * dt, 2 * jnp.pi)
    freq, amp, offset = cpg[:, 0], cpg[:, 1], cpg[:, 2]

    speed_star = jnp.minimum(params.k_speed * freq * amp, params.max_speed_mps)
    turn_star = params.k_turn * offset * (freq + params.turn_f0_hz)
    speed = state.speed + (speed_star - state.speed) * (dt / params.speed_tau_s)
    turn_rate = state.turn_rate + (turn_star - state.turn_rate) * (dt / params.turn_tau_s)

    n = state.pos.shape[0]
    current = state.current + (
        -state.current * dt / params.current_tau_s
        + params.current_sigma_mps * jnp.sqrt(2 * dt / params.current_tau_s) * z[:2]
    )
    v_noise = params.noise_speed_mps * z[2 : 2 + 2 * n].reshape(n, 2)
    w_noise = params.noise_turn_radps * z[2 + 2 * n :]

    heading = state.heading + (turn_rate + w_noise) * dt
    heading = jnp.mod(heading + jnp.pi, 2 * jnp.pi) - jnp.pi
    u = kin.unit(heading)
    vel = speed[:, None] * u + current + v_noise
    pos = state.pos + vel * dt
    new = state.replace(
        pos=pos,
        heading=heading,
        speed=speed,
        turn_rate=turn_rate,
        phase=phase,
        cpg=cpg,
        current=current,
        time_s=state.time_s + dt,
    )
    return new, u


def settle(state: EnvState, new: EnvState, free_pos, u, pos, params: EnvParams) -> EnvState:
    """The step after the projection: `new` at projected positions `pos` (R, 2) (free_pos before
    it); parked robots stay parked, and a contact or the wall takes the surge it opposes, so a robot
    pressing on another slows down instead of pressing harder every step."""
    pos = jnp.where(state.alive[:, None], pos, state.pos)
    blocked = jnp.sum((pos - free_pos) * u, axis=-1) / params.dt_s  # m/s, < 0 when pushed back
    return new.replace(pos=pos, speed=jnp.maximum(new.speed + jnp.minimum(blocked, 0.0), 0.0))


def step(key, state: EnvState, action, params: EnvParams) -> EnvState:
    """Advance one control period.  action: (R, 3) commanded (freq Hz, amp rad, offset rad)."""
    n = state.pos.shape[0]
    # One draw for all the noise of a step: each random call is a large graph for XLA to compile.
    z = jax.random.normal(key, (2 + 3 * n,))
    new, u = integrate(z, state, action, params)
    p, a, q = pose(new, params)
    pos = _collide(p, a, q, state.alive, params)  # ends with the wall projection: walls hold exactly
    return settle(state, new, p, u, pos, params)


def command_to_action(speed_mps, turn_radps, params: EnvParams, amp_rad=0.5):
    """Invert the steady-state maps: desired (speed, turn rate) per robot -> action (R, 3)."""
    freq = jnp.clip(speed_mps / (params.k_speed * amp_rad), 0.0, 3.0)
    offset = jnp.clip(turn_radps / (params.k_turn * (freq + params.turn_f0_hz)), -0.8, 0.8)
    return jnp.stack([freq, jnp.full_like(freq, amp_rad), offset], axis=-1)


def rollout(key, state: EnvState, policy, policy_state, params: EnvParams, n_steps: int):
    """Scan `n_steps` of `policy(key, env_state, policy_state, params) -> (action, policy_state)`.

    Returns the final (state, policy_state) and the stacked per-step states (leading axis n_steps),
    each taken after its step.
    """

    def body(carry, key_t):
        state, pstate = carry
        key_pol, key_env = jax.random.split(key_t)
        action, pstate = policy(key_pol, state, pstate, params)
        state = step(key_env, state, action, params)
        return (state, pstate), state

    (state, policy_state), states = jax.lax.scan(body, (state, policy_state), jax.random.split(key, n_steps))
    return (state, policy_state), states
