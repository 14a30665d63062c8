"""Dynamics of the formation task around the simulator's step: actuation (delay, speed spread) and what
the controller measures after it (observed poses, their history, velocity over ground, drift, and the
desired-gap assignment).  Per world; R robots.
"""

from __future__ import annotations

import jax.numpy as jnp

from fishjax.formation.actions import AMP_RAD, FREQ_HALF_HZ, FREQ_MID_HZ, to_action
from fishjax.formation.geometry import best_assignment, circle_geometry, phase_index
from fishjax.formation.types import FormationParams, FormationState
from fishjax.formation.xla_cpu import once, wrap

DRIFT_RATE = 0.02  # per step: the drift estimate averages over ~2 s (currents change over ~8 s)


def actuate(state: FormationState, action, params: FormationParams):
    """The step's command through the actuation delay: (action (R, 2) clipped, act_hist (HIST, R, 2),
    simulator action (R, 3) of the delayed command)."""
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
    model_speed = state.model_speed + (
        jnp.minimum(w.k_speed * f_cmd * AMP_RAD, w.max_speed_mps) - state.model_speed
    ) * (w.dt_s / (w.speed_tau_s + w.cpg_tau_s))
    vg_pool = jnp.stack([c * vg[:, 0] - s_ * vg[:, 1], s_ * vg[:, 0] + c * vg[:, 1]], -1)
    drift_inst = vg_pool - model_speed[:, None] * jnp.stack([c, s_], -1)
    drift_est = jnp.where(
        dropped[:, None], state.drift_est, state.drift_est + (drift_inst - state.drift_est) * DRIFT_RATE
    )
    return obs_pose, obs_hist, vel_est, model_speed, drift_est


def apply_measurement(prev: FormationState, new: FormationState, seen, dropped, action, params: FormationParams):
    """`new` with what the controller knows after the step from `prev`: the measured poses seen (R, 3)
    (dropped (R,) bool: held), the estimates `measure` derives from them, and the desired-gap assignment
    re-chosen on the measured circle.  The environment passes its noisy, late poses; vision in the loop
    the tracked ones."""
    return measure_and_assign(prev, new, seen, dropped, action, params)[0]


def measure_and_assign(prev, new, seen, dropped, action, params: FormationParams, zero=None):
    """`apply_measurement`, and the `circle_geometry` of the observed poses it chose the assignment on."""
    obs_pose, obs_hist, vel_est, model_speed, drift_est = measure(prev, seen, dropped, action, params, zero)
    new = new.replace(
        obs_pose=obs_pose, obs_hist=obs_hist, vel_est=vel_est, model_speed=model_speed, drift_est=drift_est
    )
    geo_obs = once(circle_geometry(obs_pose, params), zero)
    return new.replace(assign=best_assignment(geo_obs, new.formation[phase_index(new)], new.assign, params)), geo_obs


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
