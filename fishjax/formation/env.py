"""Circle-formation environment on the pool simulator: pure gymnax-style `reset` / `step`.

N robots (3 by default) swim clockwise in the image (increasing polar angle: the pool frame is
y-down) on a circle of radius `radius_m` around `centre_m`, and hold the central-angle gaps of a
formation.  An episode is `N_PHASES` phases; each phase names a formation (FORMATIONS), so the
desired gaps switch part-way (equilateral -> isosceles right -> 30-60-90 in evaluation).

Per robot and step (40 ms):
- action (R, 2) in [-1, 1]: tail-beat frequency (0 .. 2.5 Hz at 0.5 rad amplitude) and turning offset
  (+-0.6 rad), what the real robots accept; held for the control period;
- observation (R, OBS_DIM), local to the robot, so one shared policy serves every robot and every
  formation: own radial error, heading relative to the clockwise tangent, velocity over ground (forward, sideways), the estimated drift (currents) in its frame, the angular gaps to the
  robot ahead and behind on the circle and their desired values, the nearest neighbour in the robot's
  own frame, the previous action, and what the analytic baseline (baseline.py) would do from the same
  local quantities (a residual policy adds its action to that).  Built from *observed* poses only (noise, latency, dropped frames);
- reward (R,): radius error, gap error, heading, smoothness, collisions, walls (`FormationParams.w_*`).

Desired gaps are handed out by the coordinator that watches the pool (the camera): robots are ranked by
polar angle from robot 0, and of the cyclic shifts and mirror images of the formation's gap sequence the
one nearest the current gaps is kept (with hysteresis, so it does not chatter).

Noise (`make_params(noise="none" | "full")`): water currents and per-robot speed/turn noise of the
simulator, 1-3 steps of actuation delay, a per-robot spread of speed (tail-beat amplitude gain), and for
the observation: pose noise, 1-2 frames of latency and dropped frames (the pose is held), as a vision
tracker gives them.

`terminated` (a robot lost far off the circle: an absorbing failure, penalised) and `truncated` (time
limit) are kept apart; `step_auto` resets finished worlds and hands back the final observation for
bootstrapping a truncated episode.  Everything is per world; vmap over keys (and params) for many worlds.

This module composes the parts (jumanji's split): `types` (params, state, constants), `generator` (start
states and the phase schedule), `physics` (the simulator's step for many worlds), `dynamics` (actuation
and measurement), `reward`, `observation` (with the `baseline`'s action), on `geometry`, `actions` and
the XLA:CPU arithmetic of `xla_cpu`.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from fishjax.formation import baseline, physics
from fishjax.formation.dynamics import actuate, apply_measurement, ground_velocity, measure, measure_and_assign
from fishjax.formation.generator import initial_state, separated_start
from fishjax.formation.geometry import circle_geometry, phase_index
from fishjax.formation.observation import observe
from fishjax.formation.reward import errors, reward
from fishjax.formation.types import (
    ACT_DIM,
    FORMATIONS,
    N_PHASES,
    OBS_DIM,
    FormationParams,
    FormationState,
    make_params,
)
from fishjax.formation.xla_cpu import hash_normal, hash_uniform, materialize, once, where_chunked

# The environment's interface: params and state, reset, step (one world), step_batch (many).
__all__ = [
    "ACT_DIM",
    "FORMATIONS",
    "N_PHASES",
    "OBS_DIM",
    "FormationParams",
    "FormationState",
    "make_params",
    "reset",
    "step",
    "step_auto",
    "step_batch",
    "step_noise",
    "step_from_noise",
    "batch_noise",
    "observe",
    "reward",
    "errors",
    "measure",
    "apply_measurement",
    "ground_velocity",
    "separated_start",
]


def reset(key, params: FormationParams):
    """Random start, robots at least `min_clearance_m` apart -> (obs (R, OBS_DIM), state)."""
    state = initial_state(key, params)
    return observe(state, params), state


def _noise_dims(n):
    return 2 + 3 * n, 3 * n  # the simulator's draw (current, speed, turn), pose noise (x, y, heading)


def step_noise(key, params: FormationParams):
    """The noise one `step` uses, drawn from its key: z_world (2 + 3R,), z_obs (R, 3), u_drop (R,)."""
    n = params.n_robots
    key_w, key_obs = jax.random.split(key)
    return dict(
        z_world=jax.random.normal(key_w, (_noise_dims(n)[0],)),
        z_obs=jax.random.normal(key_obs, (n, 4))[:, :3],
        u_drop=jax.random.uniform(jax.random.fold_in(key_obs, 1), (n,)),
    )


def step_from_noise(noise, state: FormationState, action, params: FormationParams):
    """One control period on given noise (`step_noise`).  action (R, 2) in [-1, 1].

    Returns (obs (R, OBS_DIM), state, reward (R,), terminated (), truncated (), info dict).
    """
    action, act_hist, sim_action = actuate(state, action, params)
    ws, contact = physics.step(noise["z_world"], state.world, sim_action, params.world)
    return _after_physics(noise, state, action, act_hist, ws, contact, params)


def _after_physics(noise, state: FormationState, action, act_hist, ws, contact, params: FormationParams):
    new, geo_obs, r, terminated, truncated, info = _measure_and_reward(
        noise, state, action, act_hist, ws, contact, params
    )
    with jax.named_scope("observe"):
        obs = observe(new, params, geo=geo_obs)
    return obs, new, r, terminated, truncated, info


def _measure_and_reward(
    noise, state: FormationState, action, act_hist, ws, contact, params: FormationParams, zero=None
):
    """`_after_physics` without the observation: (new state, `circle_geometry` of the observed poses, reward,
    terminated, truncated, info).  zero: see `materialize` (the geometries are then computed once)."""
    # Observation: the tracker sees the pose `latency` steps late, with noise, and sometimes not at all.
    with jax.named_scope("measure"):
        pose = jnp.concatenate([ws.pos, ws.heading[:, None]], -1)
        pose_hist = jnp.concatenate([pose[None], state.pose_hist[:-1]], 0)
        z = noise["z_obs"]
        seen = pose_hist[state.latency] + jnp.concatenate(
            [params.pos_noise_m * z[:, :2], params.heading_noise_rad * z[:, 2:3]], -1
        )
        dropped = (noise["u_drop"] < params.drop_prob) & (params.drop_prob > 0)
        new = state.replace(world=ws, t=state.t + 1, act_hist=act_hist, pose_hist=pose_hist, contact=contact)
        new, geo_obs = measure_and_assign(state, new, seen, dropped, action, params, zero)
        geo = once(circle_geometry(pose, params), zero)  # of the true poses: reward and errors

    with jax.named_scope("reward"):
        r = reward(new, action, state.act_hist[0], contact, params, geo)
        rho = jnp.linalg.norm(ws.pos - jnp.asarray(params.centre_m), axis=-1)
        terminated = jnp.any(jnp.abs(rho - params.radius_m) > params.lost_m)
        r = r - params.w_lost * terminated
        truncated = (new.t >= new.phase_start[N_PHASES]) & ~terminated
    with jax.named_scope("errors"):
        e_r, e_g = errors(new, params, geo)
    info = dict(radius_err_m=e_r, gap_err_rad=e_g, contact=contact, phase=phase_index(new))
    return new, geo_obs, r, terminated, truncated, info


def step(key, state: FormationState, action, params: FormationParams):
    """One control period.  action (R, 2) in [-1, 1].

    Returns (obs (R, OBS_DIM), state, reward (R,), terminated (), truncated (), info dict).
    """
    return step_from_noise(step_noise(key, params), state, action, params)


def step_auto(key, state: FormationState, action, params: FormationParams):
    """`step`, and a finished world (terminated or truncated) starts again from a fresh `reset`.

    info["final_obs"] (R, OBS_DIM) is the observation before the reset (bootstrap a truncation on it).
    """
    key_step, key_reset = jax.random.split(key)
    obs, new, r, terminated, truncated, info = step(key_step, state, action, params)
    obs_r, state_r = reset(key_reset, params)
    done = terminated | truncated
    info = dict(info, final_obs=obs)
    state = jax.tree.map(lambda a, b: jnp.where(done, a, b), state_r, new)
    return jnp.where(done, obs_r, obs), state, r, terminated, truncated, info


# ------------------------------------------------------------------------------------------------
# Many worlds at once
# ------------------------------------------------------------------------------------------------
def batch_noise(key, n_worlds: int, n: int, zero=None):
    """The noise of `step_from_noise` for n_worlds worlds of n robots at once (as `step_noise` draws it).
    zero: see `materialize` (the numbers are then computed once, not in each of their consumers)."""
    dw, do = _noise_dims(n)
    key_z, key_u = jax.random.split(key)
    z, u = once((hash_normal(key_z, (n_worlds, dw + do)), hash_uniform(key_u, (n_worlds, n))), zero)
    return dict(z_world=z[:, :dw], z_obs=z[:, dw:].reshape(n_worlds, n, 3), u_drop=u)


def step_batch(
    key,
    state: FormationState,
    action,
    params: FormationParams,
    params_axis=None,
    reset_chunk: int = 32,
    contact_chunk: int | None = None,
):
    """`vmap(step_auto)` over W worlds, faster: state and action have a leading world axis (W, ...).

    params: one FormationParams for all worlds (params_axis=None) or one per world (params_axis=0).
    Differs from vmapping `step_auto` in two ways that leave the distribution of everything unchanged:
    the noise of all worlds is one draw (`batch_noise`), and `reset` is computed only for the worlds that
    finished, `reset_chunk` at a time (a vmapped `step_auto` resets every world every step and throws
    most of it away).  The finished world w restarts from `reset(fold_in(key_reset, w))`.  The contact
    projection runs only where a robot may touch a wall or another robot (`physics.step_batch`,
    `contact_chunk` worlds at a time; None: chunks sized to the worlds pending; 0: every world).
    Returns (obs (W, R, OBS_DIM), state, reward (W, R), terminated (W,), truncated (W,), info).
    """
    n_worlds = action.shape[0]
    key_noise, key_reset = jax.random.split(key)
    # Values read by many fusions are computed once (`materialize`): the noise, the observed heading's
    # cos / sin, the circle geometry of the true and of the observed poses (1.3x with the cheap `wrap`).
    zero = jnp.minimum(jnp.min(state.t), 0)  # 0 (t >= 0), opaque to the compiler
    with jax.named_scope("noise"):
        noise = batch_noise(key_noise, n_worlds, params.n_robots, zero)
    pa = params_axis
    with jax.named_scope("actuate"):
        action, act_hist, sim_action = jax.vmap(actuate, in_axes=(0, 0, pa))(state, action, params)
    with jax.named_scope("physics"):
        ws, contact = physics.step_batch(noise["z_world"], state.world, sim_action, params.world, pa, contact_chunk)
    new, geo_obs, r, terminated, truncated, info = jax.vmap(
        functools.partial(_measure_and_reward, zero=zero), in_axes=(0, 0, 0, 0, 0, 0, pa)
    )(noise, state, action, act_hist, ws, contact, params)
    h = new.obs_pose[..., 2]
    cs = materialize((jnp.cos(h), jnp.sin(h)), zero)  # read by a dozen fusions of the observation and baseline
    with jax.named_scope("observe"):
        obs = jax.vmap(observe, in_axes=(0, pa, None, 0, 0))(new, params, False, geo_obs, cs)
    with jax.named_scope("baseline"):  # batched: its collision avoidance only where robots are close
        obs = jnp.concatenate([obs, baseline.act_batch(new, params, pa, geo=geo_obs, heading_cs=cs)], axis=-1)
    info = dict(info, final_obs=obs)

    def fresh(idx, safe):  # the finished worlds idx restart from reset(fold_in(key_reset, w))
        keys = jax.vmap(lambda i: jax.random.fold_in(key_reset, i))(idx)
        p = params if params_axis is None else jax.tree.map(lambda x: x[safe], params)
        obs_r, state_r = jax.vmap(reset, in_axes=(0, params_axis))(keys, p)
        return state_r, obs_r

    with jax.named_scope("reset"):
        state, obs = where_chunked(terminated | truncated, fresh, (new, obs), min(reset_chunk, n_worlds))
    return obs, state, r, terminated, truncated, info
