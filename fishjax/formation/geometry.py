"""Geometry of the formation task: polar coordinates and neighbours on the circle, the desired gaps and
their assignment, the current phase, and the robots' clearance and contacts.

Every function is per world: poses (R, 3) = (x, y, heading) in pool metres and radians.
"""

from __future__ import annotations

import functools

import jax.numpy as jnp

from fishjax.formation.types import N_PHASES, FormationParams, FormationState, gap_candidates
from fishjax.formation.xla_cpu import atan2, mod_2pi, wrap
from fishjax.sim import kinematics as kin
from fishjax.sim import world


def phase_index(state: FormationState):
    """Index of the current phase () int."""
    return jnp.clip(jnp.sum(state.t >= state.phase_start[1:N_PHASES]), 0, N_PHASES - 1)


def circle_geometry(pose, params: FormationParams):
    """Polar coordinates and neighbours on the circle from poses (R, 3) = (x, y, heading).

    Returns dict: rho (R,) m, theta (R,), psi (R,) heading minus the clockwise tangent, gap_ahead (R,)
    and gap_behind (R,) rad (to the next robot in the swimming direction / the previous one),
    rank (R,) int (order by polar angle from robot 0), d (R, 2) the offset from the centre.
    """
    d = pose[:, :2] - jnp.asarray(params.centre_m)
    rho = jnp.sqrt(jnp.sum(d * d, -1) + 1e-12)
    theta = atan2(d[:, 1], d[:, 0])
    psi = wrap(pose[:, 2] - theta - jnp.pi / 2)
    n = pose.shape[0]
    # Every other robot once, as a cyclic shift s = 1 .. n-1 of the robot axis (robot i vs robot i + s):
    # on XLA:CPU cheaper than the (R, R) matrix of every pair and its masked reductions.
    two_pi = 2 * jnp.pi
    ahead = [mod_2pi(jnp.roll(theta, -s) - theta) for s in range(1, n)]  # how far i + s is ahead of i
    full = jnp.full_like(theta, two_pi)
    gap_ahead = functools.reduce(jnp.minimum, ahead, full)
    gap_behind = two_pi - functools.reduce(jnp.maximum, ahead, jnp.zeros_like(theta))
    rel0 = mod_2pi(theta - theta[0])
    rank = functools.reduce(
        jnp.add, [(jnp.roll(rel0, -s) < rel0).astype(jnp.int32) for s in range(1, n)], jnp.zeros(n, jnp.int32)
    )
    return dict(rho=rho, theta=theta, psi=psi, gap_ahead=gap_ahead, gap_behind=gap_behind, rank=rank, d=d)


def radial_unit(geo):
    """(cos theta, sin theta) (R,), (R,) of the polar angle, without trigonometry (1, 0 at the centre, as atan2)."""
    d = geo["d"]
    r0 = jnp.sqrt(jnp.sum(d * d, -1))
    inv = jnp.where(r0 > 0, 1.0 / jnp.where(r0 > 0, r0, 1.0), 0.0)
    return jnp.where(r0 > 0, d[:, 0] * inv, 1.0), d[:, 1] * inv


def desired_gaps(geo, formation, assign, n):
    """Desired (ahead, behind) gaps (R,), (R,) of the chosen sequence `assign` of `formation`."""
    seq = jnp.asarray(gap_candidates(n))[formation, assign]  # (n,) gap ahead of the robot of rank k
    return seq[geo["rank"]], seq[jnp.where(geo["rank"] == 0, n - 1, geo["rank"] - 1)]


def gap_errors(geo, cand):
    """(2n, n): robot i's gap-ahead error wrap(gap_ahead_i - cand[c, rank_i]) against each sequence c of cand (2n, n)."""
    return wrap(geo["gap_ahead"][None, :] - cand[:, geo["rank"]])


def best_assignment(geo, formation, assign, params: FormationParams):
    """Keep `assign` unless another sequence of the formation fits the current gaps clearly better."""
    n = params.n_robots
    cand = jnp.asarray(gap_candidates(n))[formation]  # (2n, n)
    cost = jnp.sum(gap_errors(geo, cand) ** 2, axis=1)  # (2n,)
    best = jnp.argmin(cost)
    return jnp.where(cost[best] < cost[assign] - params.assign_margin, best, assign)


def clearance(world_state, params: FormationParams):
    """() m: the smallest surface-to-surface distance between two live robots' collision discs
    (negative when they overlap; 1e3 with fewer than two live robots)."""
    p, a, q = world.pose(world_state, params.world)
    c = kin.midline_points(p, a, q, kin.COLLIDE_S)  # (R, K, 2)
    r = jnp.asarray(kin.COLLIDE_R)
    d = jnp.sqrt(jnp.sum((c[:, None, :, None] - c[None, :, None, :]) ** 2, -1) + 1e-12)  # (R, R, K, K)
    gap = jnp.min(d - (r[:, None] + r[None, :]), axis=(2, 3))
    n = c.shape[0]
    pair = ~jnp.eye(n, dtype=bool) & world_state.alive[:, None] & world_state.alive[None, :]
    return jnp.min(jnp.where(pair, gap, 1e3))


def contacts(world_state, params: FormationParams):
    """(R,) bool: the robot's collision discs touch another robot's (the simulator's contact model)."""
    p, a, q = world.pose(world_state, params.world)
    c = kin.midline_points(p, a, q, kin.COLLIDE_S)  # (R, K, 2)
    r = jnp.asarray(kin.COLLIDE_R)
    d = jnp.sqrt(jnp.sum((c[:, None, :, None] - c[None, :, None, :]) ** 2, -1) + 1e-12)  # (R, R, K, K)
    touch = jnp.any(d < (r[:, None] + r[None, :]) + 1e-3, axis=(2, 3))
    n = c.shape[0]
    touch = touch & ~jnp.eye(n, dtype=bool) & world_state.alive[:, None] & world_state.alive[None, :]
    return jnp.any(touch, axis=1)
