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
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from fishjax.formation import baseline, physics
from fishjax.formation.actions import AMP_RAD, FREQ_HALF_HZ, FREQ_MID_HZ, to_action
from fishjax.formation.geometry import (
    best_assignment,
    circle_geometry,
    clearance,
    desired_gaps,
    gap_errors,
    phase_index,
    radial_unit,
)
from fishjax.formation.types import (
    ACT_DIM,
    FORMATIONS,
    HIST,
    N_PHASES,
    OBS_DIM,
    VHIST,
    FormationParams,
    FormationState,
    gap_candidates,
    make_params,
)
from fishjax.formation.xla_cpu import hash_normal, hash_uniform, materialize, once, where_chunked, wrap
from fishjax.sim import world

# The environment's interface: params and state, reset, step (one world), step_batch (many).
__all__ = ["ACT_DIM", "FORMATIONS", "N_PHASES", "OBS_DIM", "FormationParams", "FormationState", "make_params",
           "reset", "step", "step_auto", "step_batch", "step_noise", "step_from_noise", "batch_noise",
           "observe", "reward", "errors", "measure", "apply_measurement", "ground_velocity", "separated_start"]

_DRIFT_RATE = 0.02  # per step: the drift estimate averages over ~2 s (currents change over ~8 s)


def ground_velocity(obs_hist, params: FormationParams):
    """Velocity over ground (R, 2) = (forward, left) in m/s from a chord of observed positions, and the
    mid-window heading (R,) it is expressed in.

    The chord over the window is parallel to the path at its middle, so it is expressed in the frame
    of the mid-window heading: on a circle that removes the lag of the chord behind the heading.
    The sideways part is what currents do to a robot (its drift).
    """
    vg, h, _ = _ground_velocity(obs_hist, params)
    return vg, h


def _ground_velocity(obs_hist, params: FormationParams, zero=None):
    """`ground_velocity` and the (cos, sin) of its heading (computed once, `materialize`, given zero)."""
    k = obs_hist.shape[0] - 1
    d = (obs_hist[0, :, :2] - obs_hist[k, :, :2]) / (k * params.world.dt_s)
    a, b = obs_hist[k // 2, :, 2], obs_hist[(k + 1) // 2, :, 2]
    h = a + 0.5 * wrap(b - a)
    c, s = once((jnp.cos(h), jnp.sin(h)), zero)
    return jnp.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], -1), h, (c, s)


# ------------------------------------------------------------------------------------------------
# Observation, reward
# ------------------------------------------------------------------------------------------------
def observe(state: FormationState, params: FormationParams, with_baseline: bool = True, geo=None, heading_cs=None):
    """Local observations (R, OBS_DIM) from the observed poses (what the controller may use).
    with_baseline False: without the last two, the baseline's action (`step_batch` adds it batched).
    geo, heading_cs: `circle_geometry` of the observed poses and (cos, sin) of their headings, if at hand."""
    pose = state.obs_pose
    geo = circle_geometry(pose, params) if geo is None else geo
    formation = state.formation[phase_index(state)]
    des_a, des_b = desired_gaps(geo, formation, state.assign, params.n_robots)
    e_r = (geo["rho"] - params.radius_m) / params.radius_m
    # Nearest neighbour (joint 1 positions) in the robot's own frame: robot i + s for the shifts s = 1 .. n-1,
    # the lowest index on a tie (as an argmin over j).
    n = pose.shape[0]
    xy = pose[:, :2]
    dn, nn_d, jn = jnp.zeros_like(xy), jnp.full((n,), 1e3, xy.dtype), np.full(n, n)
    for sh in range(1, n):
        dj = jnp.roll(xy, -sh, axis=0) - xy  # robot i + sh relative to i
        dist = jnp.sqrt(jnp.sum(dj * dj, -1) + 1e-12)
        j = (np.arange(n) + sh) % n
        take = (dist < nn_d) | ((dist == nn_d) & (j < jn))
        dn, nn_d, jn = jnp.where(take[:, None], dj, dn), jnp.where(take, dist, nn_d), jnp.where(take, j, jn)
    c, s = (jnp.cos(pose[:, 2]), jnp.sin(pose[:, 2])) if heading_cs is None else heading_cs
    nn_fwd, nn_left = c * dn[:, 0] + s * dn[:, 1], -s * dn[:, 0] + c * dn[:, 1]
    # sin psi = -cos(heading - theta), cos psi = sin(heading - theta) (psi = heading - theta - pi / 2).
    ct, st = radial_unit(geo)
    sin_psi, cos_psi = -(c * ct + s * st), s * ct - c * st
    prev = state.act_hist[0]
    obs = jnp.stack([
        jnp.clip(e_r, -2.0, 2.0) * 5.0,  # 1 unit = 12 cm at R = 0.6 m
        sin_psi, cos_psi,
        state.vel_est[:, 0] / 0.2, state.vel_est[:, 1] / 0.05,
        (c * state.drift_est[:, 0] + s * state.drift_est[:, 1]) / 0.03,
        (-s * state.drift_est[:, 0] + c * state.drift_est[:, 1]) / 0.03,
        wrap(geo["gap_ahead"] - des_a) / 0.5, wrap(geo["gap_behind"] - des_b) / 0.5,
        des_a / jnp.pi - 0.67, des_b / jnp.pi - 0.67,
        geo["gap_ahead"] / jnp.pi - 0.67,
        jnp.clip(nn_fwd, -1.0, 1.0), jnp.clip(nn_left, -1.0, 1.0), jnp.clip(nn_d, 0.0, 1.0) * 2 - 1,
        jnp.clip(geo["rho"], 0.0, 2.0) - 0.6,
        prev[:, 0], prev[:, 1],
    ], axis=-1)
    if not with_baseline:
        return obs
    with jax.named_scope("baseline"):
        act = baseline.act(state, params, geo=geo, heading_cs=(c, s))
    return jnp.concatenate([obs, act], axis=-1)


def errors(state: FormationState, params: FormationParams, geo=None):
    """True (not observed) per-robot errors: radius error (R,) m and gap-ahead error (R,) rad.
    geo: `circle_geometry` of the true poses, if at hand."""
    pose = jnp.concatenate([state.world.pos, state.world.heading[:, None]], -1)
    geo = circle_geometry(pose, params) if geo is None else geo
    formation = state.formation[phase_index(state)]
    err = gap_errors(geo, jnp.asarray(gap_candidates(params.n_robots))[formation])  # against the best-fitting sequence
    return geo["rho"] - params.radius_m, err[jnp.argmin(jnp.sum(err ** 2, 1))]


def reward(state: FormationState, action, prev_action, contact, params: FormationParams, geo=None):
    """Per-robot reward (R,) from the true state: every term is what the task asks of one robot.
    geo: `circle_geometry` of the true poses, if at hand."""
    pose = jnp.concatenate([state.world.pos, state.world.heading[:, None]], -1)
    geo = circle_geometry(pose, params) if geo is None else geo
    formation = state.formation[phase_index(state)]
    des_a, des_b = desired_gaps(geo, formation, state.assign, params.n_robots)
    e_r = geo["rho"] - params.radius_m
    e_g = 0.5 * (jnp.abs(wrap(geo["gap_ahead"] - des_a)) + jnp.abs(wrap(geo["gap_behind"] - des_b)))
    # A linear slope everywhere plus a narrow bonus: gradient far away, precision near the goal.
    r_radius = -jnp.minimum(jnp.abs(e_r), 1.0) / 0.1 + jnp.exp(-(e_r / 0.02) ** 2)
    r_gap = -e_g / 0.35 + jnp.exp(-(e_g / 0.035) ** 2)
    r_heading = jnp.sin(pose[:, 2] - geo["theta"]) - 1.0  # cos psi
    r_smooth = -jnp.sum((action - prev_action) ** 2, -1)
    edge = jnp.minimum(jnp.minimum(pose[:, 0], params.world.pool_w_m - pose[:, 0]),
                       jnp.minimum(pose[:, 1], params.world.pool_h_m - pose[:, 1]))
    r_wall = -jnp.maximum(params.wall_margin_m - edge, 0.0) / params.wall_margin_m
    return (params.w_radius * r_radius + params.w_gap * r_gap + params.w_heading * r_heading
            + params.w_smooth * r_smooth - params.w_collision * contact + params.w_wall * r_wall)


# ------------------------------------------------------------------------------------------------
# reset / step
# ------------------------------------------------------------------------------------------------
def _schedule(key, params: FormationParams):
    dt = params.world.dt_s
    key_len, key_f0, key_f = jax.random.split(key, 3)
    if params.eval_schedule:
        lengths = jnp.array([params.first_phase_s[1]] + [params.next_phase_s[1]] * (N_PHASES - 1))
        formation = jnp.arange(N_PHASES) % len(FORMATIONS)
    else:
        u = jax.random.uniform(key_len, (N_PHASES,))
        lo = jnp.array([params.first_phase_s[0]] + [params.next_phase_s[0]] * (N_PHASES - 1))
        hi = jnp.array([params.first_phase_s[1]] + [params.next_phase_s[1]] * (N_PHASES - 1))
        lengths = lo + u * (hi - lo)
        # Every switch changes the formation (a phase never repeats the one before it).
        f0 = jax.random.randint(key_f0, (), 0, len(FORMATIONS))
        steps = jax.random.randint(key_f, (N_PHASES - 1,), 1, len(FORMATIONS))
        formation = jnp.mod(f0 + jnp.concatenate([jnp.zeros(1, int), jnp.cumsum(steps)]), len(FORMATIONS))
    starts = jnp.concatenate([jnp.zeros(1, int), jnp.cumsum(jnp.round(lengths / dt).astype(int))])
    return formation.astype(jnp.int32), starts.astype(jnp.int32)


def separated_start(key, params: FormationParams):
    """`world.reset(key)`, redrawn from fold_in(key, i) (i = 1 .. reset_tries - 1) while two robots are
    closer than `min_clearance_m` (`clearance`).  A start that is apart on the first draw is the
    simulator's own, unchanged.  Returns (world state, tries () int used)."""
    n = params.n_robots

    def draw(i):
        return world.reset(jax.random.fold_in(key, i), params.world, n_robots=n)

    def cond(c):
        i, ws = c
        return (clearance(ws, params) < params.min_clearance_m) & (i < params.reset_tries - 1)

    i, ws = jax.lax.while_loop(cond, lambda c: (c[0] + 1, draw(c[0] + 1)),
                               (jnp.zeros((), jnp.int32), world.reset(key, params.world, n_robots=n)))
    return ws, i + 1


def reset(key, params: FormationParams):
    """Random start, robots at least `min_clearance_m` apart -> (obs (R, OBS_DIM), state)."""
    n = params.n_robots
    key_w, key_s, key_d, key_g, key_l = jax.random.split(key, 5)
    ws = separated_start(key_w, params)[0]
    formation, starts = _schedule(key_s, params)
    pose = jnp.concatenate([ws.pos, ws.heading[:, None]], -1)
    state = FormationState(
        world=ws, t=jnp.zeros((), jnp.int32), formation=formation, phase_start=starts,
        assign=jnp.zeros((), jnp.int32), act_hist=jnp.zeros((HIST, n, ACT_DIM)),
        delay=jax.random.randint(key_d, (), params.delay_min, params.delay_max + 1),
        gain=1.0 + params.speed_spread * jax.random.uniform(key_g, (n,), minval=-1.0, maxval=1.0),
        pose_hist=jnp.tile(pose[None], (HIST, 1, 1)),
        latency=jax.random.randint(key_l, (), params.latency_min, params.latency_max + 1),
        obs_pose=pose, obs_hist=jnp.tile(pose[None], (VHIST, 1, 1)), vel_est=jnp.zeros((n, 2)),
        model_speed=jnp.zeros(n), drift_est=jnp.zeros((n, 2)),
        contact=jnp.zeros(n, bool),
    )
    geo = circle_geometry(pose, params)
    state = state.replace(assign=best_assignment(geo, formation[0], state.assign, params.replace(assign_margin=0.0)))
    return observe(state, params), state


def _noise_dims(n):
    return 2 + 3 * n, 3 * n  # the simulator's draw (current, speed, turn), pose noise (x, y, heading)


def step_noise(key, params: FormationParams):
    """The noise one `step` uses, drawn from its key: z_world (2 + 3R,), z_obs (R, 3), u_drop (R,)."""
    n = params.n_robots
    key_w, key_obs = jax.random.split(key)
    return dict(z_world=jax.random.normal(key_w, (_noise_dims(n)[0],)),
                z_obs=jax.random.normal(key_obs, (n, 4))[:, :3],
                u_drop=jax.random.uniform(jax.random.fold_in(key_obs, 1), (n,)))


def step_from_noise(noise, state: FormationState, action, params: FormationParams):
    """One control period on given noise (`step_noise`).  action (R, 2) in [-1, 1].

    Returns (obs (R, OBS_DIM), state, reward (R,), terminated (), truncated (), info dict).
    """
    action, act_hist, sim_action = _actuate(state, action, params)
    ws, contact = physics.step(noise["z_world"], state.world, sim_action, params.world)
    return _after_physics(noise, state, action, act_hist, ws, contact, params)


def _actuate(state: FormationState, action, params: FormationParams):
    action = jnp.clip(action, -1.0, 1.0)
    act_hist = jnp.concatenate([action[None], state.act_hist[:-1]], 0)
    applied = act_hist[state.delay]  # what reaches the fins after the radio/CPG delay
    return action, act_hist, to_action(applied, state.gain, params)


def measure(state: FormationState, seen, dropped, action, params: FormationParams, zero=None):
    """What the controller knows after a step: the newest measured poses seen (R, 3) (held where dropped
    (R,) bool) -> (obs_pose, obs_hist, vel_est, model_speed, drift_est) of the next state.  `action` (R, 2)
    is the step's command (the robot's model of its own speed).  Vision in the loop feeds tracked poses.
    zero: see `materialize` (the batched step's; None: nothing materialised)."""
    obs_pose = jnp.where(dropped[:, None], state.obs_pose, seen)
    obs_hist = jnp.concatenate([obs_pose[None], state.obs_hist[:-1]], 0)
    vg, h_mid, (c, s_) = _ground_velocity(obs_hist, params, zero)
    vel_est = jnp.where(dropped[:, None], state.vel_est, 0.85 * state.vel_est + 0.15 * vg)
    # Drift (currents, and the robot's own speed error, which turns with it and averages out in the pool
    # frame): ground velocity minus the swimming velocity the robot expects from what it commanded.
    w = params.world
    f_cmd = FREQ_MID_HZ + FREQ_HALF_HZ * action[:, 0]
    model_speed = state.model_speed + (jnp.minimum(w.k_speed * f_cmd * AMP_RAD, w.max_speed_mps) - state.model_speed) * (
        w.dt_s / (w.speed_tau_s + w.cpg_tau_s))
    vg_pool = jnp.stack([c * vg[:, 0] - s_ * vg[:, 1], s_ * vg[:, 0] + c * vg[:, 1]], -1)
    drift_inst = vg_pool - model_speed[:, None] * jnp.stack([c, s_], -1)
    drift_est = jnp.where(dropped[:, None], state.drift_est, state.drift_est + (drift_inst - state.drift_est) * _DRIFT_RATE)
    return obs_pose, obs_hist, vel_est, model_speed, drift_est


def apply_measurement(prev: FormationState, new: FormationState, seen, dropped, action, params: FormationParams):
    """`new` with what the controller knows after the step from `prev`: the measured poses seen (R, 3)
    (dropped (R,) bool: held), the estimates `measure` derives from them, and the desired-gap assignment
    re-chosen on the measured circle.  The environment passes its noisy, late poses; vision in the loop
    the tracked ones."""
    return _apply_measurement(prev, new, seen, dropped, action, params)[0]


def _apply_measurement(prev, new, seen, dropped, action, params: FormationParams, zero=None):
    """`apply_measurement`, and the `circle_geometry` of the observed poses it chose the assignment on."""
    obs_pose, obs_hist, vel_est, model_speed, drift_est = measure(prev, seen, dropped, action, params, zero)
    new = new.replace(obs_pose=obs_pose, obs_hist=obs_hist, vel_est=vel_est, model_speed=model_speed,
                      drift_est=drift_est)
    geo_obs = once(circle_geometry(obs_pose, params), zero)
    return new.replace(assign=best_assignment(geo_obs, new.formation[phase_index(new)], new.assign, params)), geo_obs


def _after_physics(noise, state: FormationState, action, act_hist, ws, contact, params: FormationParams):
    new, geo_obs, r, terminated, truncated, info = _measure_and_reward(noise, state, action, act_hist, ws, contact, params)
    with jax.named_scope("observe"):
        obs = observe(new, params, geo=geo_obs)
    return obs, new, r, terminated, truncated, info


def _measure_and_reward(noise, state: FormationState, action, act_hist, ws, contact, params: FormationParams,
                        zero=None):
    """`_after_physics` without the observation: (new state, `circle_geometry` of the observed poses, reward,
    terminated, truncated, info).  zero: see `materialize` (the geometries are then computed once)."""
    # Observation: the tracker sees the pose `latency` steps late, with noise, and sometimes not at all.
    with jax.named_scope("measure"):
        pose = jnp.concatenate([ws.pos, ws.heading[:, None]], -1)
        pose_hist = jnp.concatenate([pose[None], state.pose_hist[:-1]], 0)
        z = noise["z_obs"]
        seen = pose_hist[state.latency] + jnp.concatenate(
            [params.pos_noise_m * z[:, :2], params.heading_noise_rad * z[:, 2:3]], -1)
        dropped = (noise["u_drop"] < params.drop_prob) & (params.drop_prob > 0)
        new = state.replace(world=ws, t=state.t + 1, act_hist=act_hist, pose_hist=pose_hist, contact=contact)
        new, geo_obs = _apply_measurement(state, new, seen, dropped, action, params, zero)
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


def step_batch(key, state: FormationState, action, params: FormationParams, params_axis=None, reset_chunk: int = 32,
               contact_chunk: int | None = None):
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
        action, act_hist, sim_action = jax.vmap(_actuate, in_axes=(0, 0, pa))(state, action, params)
    with jax.named_scope("physics"):
        ws, contact = physics.step_batch(noise["z_world"], state.world, sim_action, params.world, pa, contact_chunk)
    new, geo_obs, r, terminated, truncated, info = jax.vmap(
        functools.partial(_measure_and_reward, zero=zero), in_axes=(0, 0, 0, 0, 0, 0, pa))(
        noise, state, action, act_hist, ws, contact, params)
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
