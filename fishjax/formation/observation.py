"""The controller's observation (R, OBS_DIM): local to each robot, from the observed poses only, with the
analytic baseline's action last (a residual policy adds to it)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from fishjax.formation import baseline
from fishjax.formation.geometry import circle_geometry, desired_gaps, phase_index, radial_unit
from fishjax.formation.types import FormationParams, FormationState
from fishjax.formation.xla_cpu import wrap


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
    obs = jnp.stack(
        [
            jnp.clip(e_r, -2.0, 2.0) * 5.0,  # 1 unit = 12 cm at R = 0.6 m
            sin_psi,
            cos_psi,
            state.vel_est[:, 0] / 0.2,
            state.vel_est[:, 1] / 0.05,
            (c * state.drift_est[:, 0] + s * state.drift_est[:, 1]) / 0.03,
            (-s * state.drift_est[:, 0] + c * state.drift_est[:, 1]) / 0.03,
            wrap(geo["gap_ahead"] - des_a) / 0.5,
            wrap(geo["gap_behind"] - des_b) / 0.5,
            des_a / jnp.pi - 0.67,
            des_b / jnp.pi - 0.67,
            geo["gap_ahead"] / jnp.pi - 0.67,
            jnp.clip(nn_fwd, -1.0, 1.0),
            jnp.clip(nn_left, -1.0, 1.0),
            jnp.clip(nn_d, 0.0, 1.0) * 2 - 1,
            jnp.clip(geo["rho"], 0.0, 2.0) - 0.6,
            prev[:, 0],
            prev[:, 1],
        ],
        axis=-1,
    )
    if not with_baseline:
        return obs
    with jax.named_scope("baseline"):
        act = baseline.act(state, params, geo=geo, heading_cs=(c, s))
    return jnp.concatenate([obs, act], axis=-1)
