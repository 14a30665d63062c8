"""A predictive safety layer for any formation controller: keep a robot's command unless, swum for the
next `horizon_s`, it brings the robot within `margin_m` of another; then take the command, from a few
candidates, that intrudes least on the margin over the horizon.

Each robot decides for itself from what it observes (decentralised, as the controllers): its own
motion is predicted from the command through the simulator's steady-state maps and first-order lags
(`world.EnvParams`: speed_tau_s, turn_tau_s), from its modelled speed and its observed turn rate, the
estimated drift added; every other robot goes on along an arc at its observed velocity over ground and
turn rate (`others_turn`; else straight on, heading fixed).
A robot is its midline segment, head point to tail point (`baseline.HEAD_AHEAD_M`, `TAIL_BEHIND_M`
about joint 1); clearance is the smallest segment-to-segment distance over the horizon.

It is not part of the environment (the observation's baseline suggestion does not pass through it);
`evaluate.controller_fn(..., safety=SafetyParams())` wraps a controller with it.
"""

from __future__ import annotations

import jax.numpy as jnp
from flax import struct

from fishjax.formation import baseline as B
from fishjax.formation import env as E
from fishjax.formation.actions import AMP_RAD, FREQ_HALF_HZ, FREQ_MID_HZ, OFFSET_MAX_RAD
from fishjax.formation.xla_cpu import wrap


@struct.dataclass
class SafetyParams:
    horizon_s: float = 2.0
    n_steps: int = struct.field(pytree_node=False, default=8)
    # Wanted midline-to-midline clearance (a robot is ~5 cm wide and its tail swings).  0.15: no contact
    # in 2048 held-out noise-free starts for either controller (23 touch without the layer, baseline),
    # and one slow start held to 36 s; 0.12 lets one touch for each; 0.13 costs the policy 0.4 cm in the
    # full-noise equilateral; 0.2 costs the 30-60-90 formation, whose follower swims ~0.25 m behind its
    # leader's tail (experiments/formation/README.md, "A safety layer").
    margin_m: float = 0.15
    # Candidate commands (policy space): every turn level at the commanded tail-beat and at each of
    # speed_levels.
    turn_levels: tuple = struct.field(pytree_node=False, default=(-1.0, -0.5, 0.0, 0.5, 1.0))
    speed_levels: tuple = struct.field(pytree_node=False, default=(-1.0,))
    # The others' predicted paths: arcs at their observed turn rate (True) or straight lines.  Arcs keep
    # the layer out of held formations, where every robot turns at v / R.
    others_turn: bool = struct.field(pytree_node=False, default=True)
    change_cost: float = 0.01  # m s of shortfall per unit of |candidate - command|: the least change wins ties


def _seg_point(p, a, b):
    """Distance (...) from points p (..., 2) to segments a-b (..., 2)."""
    ab = b - a
    t = jnp.clip(jnp.sum((p - a) * ab, -1) / (jnp.sum(ab * ab, -1) + 1e-9), 0.0, 1.0)
    q = a + t[..., None] * ab
    return jnp.sqrt(jnp.sum((p - q) ** 2, -1) + 1e-12)


def segment_distance(a0, a1, b0, b1):
    """Distance (...) between segments a0-a1 and b0-b1 (each (..., 2)); 0 when they cross."""
    d = jnp.minimum(
        jnp.minimum(_seg_point(a0, b0, b1), _seg_point(a1, b0, b1)),
        jnp.minimum(_seg_point(b0, a0, a1), _seg_point(b1, a0, a1)),
    )

    def cross(o, p, q):
        return (p[..., 0] - o[..., 0]) * (q[..., 1] - o[..., 1]) - (p[..., 1] - o[..., 1]) * (q[..., 0] - o[..., 0])

    hit = (cross(a0, a1, b0) * cross(a0, a1, b1) < 0) & (cross(b0, b1, a0) * cross(b0, b1, a1) < 0)
    return jnp.where(hit, 0.0, d)


def _unit(h):
    """(...) angles -> (..., 2) unit vectors."""
    return jnp.stack([jnp.cos(h), jnp.sin(h)], -1)


def _ends(xy, e):
    """Head and tail points (..., 2) of robots at joint-1 positions xy (..., 2), heading unit vectors e (..., 2)."""
    return xy + B.HEAD_AHEAD_M * e, xy - B.TAIL_BEHIND_M * e


def candidates(action, sp: SafetyParams):
    """(R, 2) commands -> (R, C, 2): the command itself first, then each turn level at its tail-beat and
    at each of speed_levels."""
    n = action.shape[0]
    turns = jnp.broadcast_to(jnp.asarray(sp.turn_levels, action.dtype), (n, len(sp.turn_levels)))
    speeds = [action[:, :1]] + [jnp.full((n, 1), v, action.dtype) for v in sp.speed_levels]
    grids = [jnp.stack([jnp.broadcast_to(v, turns.shape), turns], -1) for v in speeds]
    return jnp.concatenate([action[:, None, :], *grids], 1)


def clearance(state: E.FormationState, params: E.FormationParams, cand, sp: SafetyParams):
    """Predicted clearance (R, C) m of each robot's candidate commands cand (R, C, 2) over the horizon."""
    return jnp.min(predicted_distances(state, params, cand, sp), -1)


def predicted_distances(state: E.FormationState, params: E.FormationParams, cand, sp: SafetyParams):
    """Predicted distance (R, C, n_steps) m to the nearest other robot at each step of the horizon, for
    each robot's candidate commands cand (R, C, 2)."""
    wp = params.world
    pose = state.obs_pose
    dt_obs = wp.dt_s
    vel = B.chord_velocity(state.obs_hist, dt_obs)  # (R, 2)
    k = state.obs_hist.shape[0] - 1
    turn0 = wrap(state.obs_hist[0, :, 2] - state.obs_hist[k, :, 2]) / (k * dt_obs)  # (R,)
    dt = sp.horizon_s / sp.n_steps
    a_speed = 1.0 - jnp.exp(-dt / wp.speed_tau_s)
    a_turn = 1.0 - jnp.exp(-dt / wp.turn_tau_s)
    freq = FREQ_MID_HZ + FREQ_HALF_HZ * cand[..., 0]  # (R, C)
    speed_star = jnp.minimum(wp.k_speed * freq * AMP_RAD, wp.max_speed_mps)
    turn_star = wp.k_turn * (cand[..., 1] * OFFSET_MAX_RAD) * (freq + wp.turn_f0_hz)
    n, c = cand.shape[:2]
    xy = jnp.broadcast_to(pose[:, None, :2], (n, c, 2))
    h = jnp.broadcast_to(pose[:, None, 2], (n, c))
    v = jnp.broadcast_to(state.model_speed[:, None], (n, c))
    u = jnp.broadcast_to(turn0[:, None], (n, c))
    drift = state.drift_est[:, None, :]
    others = B.others(jnp.arange(n))  # (R, R-1) indices of the other robots
    dists = []
    oxy = pose[:, :2]
    for s in range(1, sp.n_steps + 1):
        v = v + (speed_star - v) * a_speed
        u = u + (turn_star - u) * a_turn
        h = h + u * dt
        e = _unit(h)
        xy = xy + (v[..., None] * e + drift) * dt
        own0, own1 = _ends(xy, e)  # (R, C, 2)
        if sp.others_turn:  # the others go on at their observed turn rate (an arc), else straight on
            oh = pose[:, 2] + turn0 * (s * dt)
            rot = turn0 * ((s - 0.5) * dt)
            cr, sr = jnp.cos(rot), jnp.sin(rot)
            oxy = oxy + jnp.stack([cr * vel[:, 0] - sr * vel[:, 1], sr * vel[:, 0] + cr * vel[:, 1]], -1) * dt
        else:
            oh = pose[:, 2]
            oxy = oxy + vel * dt
        o0, o1 = _ends(oxy, _unit(oh))
        d = segment_distance(
            own0[:, :, None], own1[:, :, None], o0[others][:, None], o1[others][:, None]
        )  # (R, C, R-1)
        dists.append(jnp.min(d, -1))
    return jnp.stack(dists, -1)


def shortfall(d, sp: SafetyParams):
    """Predicted distances d (..., n_steps) m -> the margin's intrusion summed over the horizon (...) m s:
    sum_s max(0, margin_m - d_s) * dt."""
    return jnp.sum(jnp.maximum(sp.margin_m - d, 0.0), -1) * (sp.horizon_s / sp.n_steps)


def filter_actions(state: E.FormationState, params: E.FormationParams, action, sp: SafetyParams = SafetyParams()):
    """(R, 2) commands -> (R, 2): each robot's own command when its predicted clearance is >= margin_m,
    else the candidate with the least predicted `shortfall` (the margin's intrusion summed over the
    horizon) plus change_cost per unit of change.

    The shortfall, unlike the smallest distance, still ranks candidates when every one is predicted to
    touch: the one that parts sooner, or touches later, wins, instead of the least change."""
    cand = candidates(action, sp)
    d = predicted_distances(state, params, cand, sp)  # (R, C, S)
    change = jnp.sum(jnp.abs(cand - action[:, None, :]), -1)
    pick = jnp.argmin(shortfall(d, sp) + sp.change_cost * change, axis=1)
    safe = jnp.take_along_axis(cand, pick[:, None, None], 1)[:, 0]
    return jnp.where((jnp.min(d[:, 0], -1) >= sp.margin_m)[:, None], action, safe)
