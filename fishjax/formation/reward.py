"""Reward and errors of the formation task, from the true (not observed) state."""

from __future__ import annotations

import jax.numpy as jnp

from fishjax.formation.geometry import circle_geometry, desired_gaps, gap_errors, phase_index
from fishjax.formation.types import FormationParams, FormationState, gap_candidates
from fishjax.formation.xla_cpu import wrap


def errors(state: FormationState, params: FormationParams, geo=None):
    """True (not observed) per-robot errors: radius error (R,) m and gap-ahead error (R,) rad.
    geo: `circle_geometry` of the true poses, if at hand."""
    pose = jnp.concatenate([state.world.pos, state.world.heading[:, None]], -1)
    geo = circle_geometry(pose, params) if geo is None else geo
    formation = state.formation[phase_index(state)]
    err = gap_errors(geo, jnp.asarray(gap_candidates(params.n_robots))[formation])  # against the best-fitting sequence
    return geo["rho"] - params.radius_m, err[jnp.argmin(jnp.sum(err**2, 1))]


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
    r_radius = -jnp.minimum(jnp.abs(e_r), 1.0) / 0.1 + jnp.exp(-((e_r / 0.02) ** 2))
    r_gap = -e_g / 0.35 + jnp.exp(-((e_g / 0.035) ** 2))
    r_heading = jnp.sin(pose[:, 2] - geo["theta"]) - 1.0  # cos psi
    r_smooth = -jnp.sum((action - prev_action) ** 2, -1)
    edge = jnp.minimum(
        jnp.minimum(pose[:, 0], params.world.pool_w_m - pose[:, 0]),
        jnp.minimum(pose[:, 1], params.world.pool_h_m - pose[:, 1]),
    )
    r_wall = -jnp.maximum(params.wall_margin_m - edge, 0.0) / params.wall_margin_m
    return (
        params.w_radius * r_radius
        + params.w_gap * r_gap
        + params.w_heading * r_heading
        + params.w_smooth * r_smooth
        - params.w_collision * contact
        + params.w_wall * r_wall
    )
