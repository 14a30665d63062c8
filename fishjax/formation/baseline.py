"""Analytic baseline: the Sepulchre-Paley-Leonard circle law, with the gaps regulated through speed.

Steering (SPL, for a unicycle of speed v and turn rate u): the centre a robot would circle if it kept
turning at v / R* is c_k = r_k + R* n_k, with n_k its heading turned +90 degrees (towards the inside of
a clockwise-in-the-image circle; the pool frame is y-down).  With
    u_k = (v_k / R*) (1 + kappa <c_k - c, e_k>),
dc_k/dt = -v_k kappa <c_k - c, e_k> e_k, so |c_k - c|^2 never grows: every robot settles on the circle
of radius R* around the target c from any start, whatever its speed.

SPL's radial dynamics (linearised, delta = rho - R*, psi = heading - tangent) are
delta'' + v kappa delta' + (v / R*)^2 delta = 0: stiffness (v / R*)^2 only, in resonance with a uniform
current seen from the orbiting robot.  A radial term u += v lam delta raises it to v^2 (1 / R*^2 + lam).

Collisions: a neighbour (its joint 1, head or tail) in a corridor ahead slows the robot (down to 20 %)
and turns it away.

Spacing: the gap to the robot ahead is regulated through speed, v_k = v0 + k_gap (e_ahead - e_behind) / 2
(a Laplacian consensus on the ring of gap errors; they sum to zero, so they all go to zero).

It acts on the same local observation as the policy needs (observed pose, gaps and desired gaps), so it
sees the same noise.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from fishjax.formation.actions import from_command
from fishjax.formation.geometry import circle_geometry, desired_gaps, phase_index
from fishjax.formation.types import FormationParams, FormationState
from fishjax.formation.xla_cpu import where_sized


@struct.dataclass
class BaselineParams:
    v0_mps: float = 0.18
    lam: float = 20.0  # 1/m^2: extra radial stiffness
    lam_clip_m: float = 0.2
    avoid_range_m: float = 0.6  # joint-1 distance at which a robot ahead starts to matter (< the 60-deg chord, 0.6 m)
    avoid_width_m: float = 0.25  # half-width of the corridor ahead
    avoid_turn_radps: float = 1.5  # was 0.8: contact onsets in the approach 0.62 -> 0.41 per start (64 starts)
    # A neighbour is also its head and tail points (weight avoid_body on their threat; 0 = joint 1 only),
    # each within body_range_m: approach contact onsets 0.22 -> 0.12 (seed 0) and 0.41 -> 0.25 (seed 1),
    # 64 starts each, noise-free.  body_range_m < 0.47 m, the 30-60-90 follower's distance to its leader's
    # tail (0.5 biased that formation's radius by 1.4 cm); a 0.3 m corridor did no better.
    avoid_body: float = 1.0
    body_range_m: float = 0.45
    avoid_slow: float = 0.8  # the worst threat takes this share of the speed
    # > 0: also the threats of where the robots will be in this time (observed velocities): noise-free
    # approach onsets per start 0.12 -> 0 (seed 0, the eval's starts), 0.25 -> 0 (seed 1), 1.56 -> 0 (seed 2),
    # 64 starts each; every formation's RMSE as before (to 0.02 cm / 0.01 deg).
    lookahead_s: float = 1.0
    use_drift: bool = struct.field(pytree_node=False, default=True)
    kappa: float = 5.0  # 1/m: steering gain onto the circle
    k_gap_mps: float = 0.4  # m/s per rad of gap error
    gap_fade_m: float = 3.0  # the spacing term fades out this far off the circle
    v_min_mps: float = 0.05
    v_max_mps: float = 0.32
    u_max_radps: float = 1.2


HEAD_AHEAD_M = 0.19  # the first collision disc's centre ahead of joint 1 (kinematics: 0.224 - 0.035)
TAIL_BEHIND_M = 0.16  # the last one's behind it (0.38 - 0.224)


def others(x):
    """(R, ...) -> (R, R - 1, ...): row i holds robots i + 1, .., i + R - 1 (mod R), every other robot once
    (a pair matrix without its diagonal: a third less work than (R, R) for 3 robots)."""
    n = x.shape[0]
    return jnp.stack([jnp.roll(x, -s, axis=0) for s in range(1, n)], axis=1)


def _threat(pose, ch, sh, along, range_m, bp: BaselineParams):
    """How much robot j's point `along` m ahead of its joint 1 (on its heading) threatens robot i:
    pose (R, 3), ch/sh (R,) cos/sin of the headings -> (threat (R, R-1) in [0, 1], left (R, R-1) m, the point's
    sideways offset in i's frame).  A threat needs the point ahead of i's joint 1, within avoid_width_m of
    its course and within range_m; it grows linearly as the point comes closer."""
    pt = pose[:, :2] + along * jnp.stack([ch, sh], -1)
    d = others(pt) - pose[:, None, :2]  # (i, s): the point of robot j = i + 1 + s relative to i
    fwd = ch[:, None] * d[..., 0] + sh[:, None] * d[..., 1]
    left = -sh[:, None] * d[..., 0] + ch[:, None] * d[..., 1]
    dist = jnp.sqrt(fwd**2 + left**2 + 1e-9)
    ahead = (fwd > 0.0) & (jnp.abs(left) < bp.avoid_width_m)
    return jnp.where(ahead, jnp.clip((range_m - dist) / range_m, 0.0, 1.0), 0.0), left


def _threats(pose, ch, sh, bp: BaselineParams):
    """Threat (R, R-1) of robot j = i + 1 + s to robot i from j's joint 1, head and tail (`_threat`, the latter two
    weighted avoid_body), and the side (R, R-1) in [-1, 1] to turn away from (sign of left, threat-weighted)."""
    threat, left = _threat(pose, ch, sh, 0.0, bp.avoid_range_m, bp)
    side = threat * jnp.sign(left + 1e-6)
    for along in (HEAD_AHEAD_M, -TAIL_BEHIND_M):  # weight 0: exactly the joint-1-only law
        t_k, l_k = _threat(pose, ch, sh, along, bp.body_range_m, bp)
        threat = jnp.maximum(threat, bp.avoid_body * t_k)
        side = side + bp.avoid_body * t_k * jnp.sign(l_k + 1e-6)
    return threat, jnp.clip(side, -1.0, 1.0)


def chord_velocity(obs_hist, dt_s):
    """(R, 2) m/s in the pool frame: the chord of the observed positions obs_hist (VHIST, R, 3)."""
    k = obs_hist.shape[0] - 1
    return (obs_hist[0, :, :2] - obs_hist[k, :, :2]) / (k * dt_s)


def avoidance(pose, obs_hist, dt_s, bp: BaselineParams = BaselineParams(), heading_cs=None):
    """The worst threat (R,) of another robot to each robot and the summed side (R,) to turn away to,
    from the observed poses (R, 3) and their history obs_hist (VHIST, R, 3): the neighbours' joint 1s,
    heads and tails (`_threats`) now and where every robot will be in lookahead_s at its observed
    velocity over ground (a chord of its observed positions), so a robot crossing ahead is met before
    it is there.  heading_cs: (cos, sin) (R,), (R,) of the headings, if at hand."""
    ch, sh = (jnp.cos(pose[:, 2]), jnp.sin(pose[:, 2])) if heading_cs is None else heading_cs
    vel = chord_velocity(obs_hist, dt_s)
    threat, side = _threats(pose, ch, sh, bp)
    t_ahead, s_ahead = _threats(pose.at[:, :2].add(bp.lookahead_s * vel), ch, sh, bp)
    on = bp.lookahead_s > 0
    threat = jnp.maximum(threat, on * t_ahead)
    side = jnp.clip(side + on * s_ahead, -1.0, 1.0)
    return jnp.max(threat, axis=1), jnp.sum(side, axis=1)


def avoidance_reach_m(bp: BaselineParams = BaselineParams()):
    """Joint-1 distance beyond which no point of a neighbour threatens a robot (`_threat`'s range from its
    joint 1, the head or tail point's offset added), + 1 mm for rounding."""
    return max(bp.avoid_range_m, bp.body_range_m + max(HEAD_AHEAD_M, TAIL_BEHIND_M)) + 1e-3


def avoidance_may_act(pose, obs_hist, dt_s, bp: BaselineParams = BaselineParams()):
    """() bool: two robots' joint 1s are within `avoidance_reach_m` now or at the lookahead.  Where False,
    `avoidance` is exactly 0 (every threat's distance is beyond its range)."""
    vel = chord_velocity(obs_hist, dt_s)
    reach2 = avoidance_reach_m(bp) ** 2
    near = jnp.zeros((), bool)
    for p in (pose[:, :2], pose[:, :2] + bp.lookahead_s * vel):
        d = p[None, :, :] - p[:, None, :]
        d2 = jnp.sum(d * d, -1) + 1e9 * jnp.eye(p.shape[0])
        near = near | jnp.any(d2 < reach2)
    return near


def act_batch(
    state: FormationState,
    params: FormationParams,
    params_axis=None,
    bp: BaselineParams = BaselineParams(),
    geo=None,
    heading_cs=None,
):
    """`vmap(act)` over W worlds (state with a leading world axis; params shared or per world on
    params_axis 0), with `avoidance` computed only for the worlds where two robots are within its reach
    (`avoidance_may_act`), in chunks sized to how many there are; elsewhere it is 0.  Under the baseline's
    own actions ~30 % of the worlds need it (the 30-60-90 formation's 60-degree gap is a 0.6 m chord), and
    it is ~40 % of the baseline's work.  geo, heading_cs: `act`'s, batched, if at hand."""
    w, n = state.obs_pose.shape[:2]
    dt = jnp.broadcast_to(jnp.asarray(params.world.dt_s, jnp.float32), (w,))
    near = jax.vmap(avoidance_may_act, in_axes=(0, 0, 0, None))(state.obs_pose, state.obs_hist, dt, bp)

    def rows(idx, safe):
        cs = None if heading_cs is None else jax.tree.map(lambda x: x[safe], heading_cs)
        return jax.vmap(avoidance, in_axes=(0, 0, 0, None, 0))(
            state.obs_pose[safe], state.obs_hist[safe], dt[safe], bp, cs
        )

    zero = jnp.zeros((w, n), state.obs_pose.dtype)
    avoid = where_sized(near, rows, (zero, zero), w, max(16, w // 32))
    return jax.vmap(act, in_axes=(0, params_axis, None, 0, 0, 0))(state, params, bp, avoid, geo, heading_cs)


def act(
    state: FormationState,
    params: FormationParams,
    bp: BaselineParams = BaselineParams(),
    avoid=None,
    geo=None,
    heading_cs=None,
):
    """Actions (R, 2) in [-1, 1] for every robot from the observed poses.  avoid: `avoidance`'s
    (threat (R,), side (R,)) if already computed; geo: `circle_geometry` of the observed poses and
    heading_cs the (cos, sin) of their headings, if at hand."""
    pose = state.obs_pose
    geo = circle_geometry(pose, params) if geo is None else geo
    formation = state.formation[phase_index(state)]
    des_a, des_b = desired_gaps(geo, formation, state.assign, params.n_robots)
    # Gaps lie in (0, 2 pi) and so do their errors' operands: not wrapped.  (Wrapped, a leader 345 deg
    # ahead of the robot behind it against a desired 120 read -135 deg and slowed down: the jams.)
    e_a = geo["gap_ahead"] - des_a
    e_b = geo["gap_behind"] - des_b
    # Far off the circle the gaps mean little: fade the spacing term in as the robot arrives.
    near = jnp.exp(-(((geo["rho"] - params.radius_m) / bp.gap_fade_m) ** 2))
    v = bp.v0_mps + near * bp.k_gap_mps * 0.5 * (e_a - e_b)
    # Along-track drift is swept into the angular speed: take it off the commanded speed.
    ch, sh = (jnp.cos(pose[:, 2]), jnp.sin(pose[:, 2])) if heading_cs is None else heading_cs
    v = v - near * (state.drift_est[:, 0] * ch + state.drift_est[:, 1] * sh)
    v = jnp.clip(v, bp.v_min_mps, bp.v_max_mps)
    # Collision avoidance: a neighbour close ahead slows the robot and turns it away (`avoidance`).
    if avoid is None:
        avoid = avoidance(pose, state.obs_hist, params.world.dt_s, bp, (ch, sh))
    threat, side = avoid
    v = v * (1.0 - bp.avoid_slow * threat)
    u_avoid = -bp.avoid_turn_radps * side
    # The simulator moves a robot along its heading at the end of the step, so on a circle the heading
    # lags the tangent by half a step's turn; SPL is sensitive to it (a 1.4 % smaller circle).
    h = pose[:, 2] + 0.5 * params.world.dt_s * v / params.radius_m
    vs = v  # speed along the path
    e = jnp.stack([jnp.cos(h), jnp.sin(h)], -1)
    if bp.use_drift:  # steer the course over ground: swimming velocity as modelled + the estimated drift
        v_w = jnp.maximum(state.model_speed, 0.05)
        vg = v_w[:, None] * e + state.drift_est
        g = jnp.sqrt(jnp.sum(vg * vg, -1))
        vs = jnp.maximum(g, 0.03)
        # The course's unit vector (that of atan2(vg), (1, 0) where vg = 0) and cos(heading - course).
        inv = jnp.where(g > 0, 1.0 / jnp.where(g > 0, g, 1.0), 0.0)
        course = jnp.stack([jnp.where(g > 0, vg[:, 0] * inv, 1.0), vg[:, 1] * inv], -1)
        crab = jnp.sum(e * course, -1)
        e = course
    n = jnp.stack([-e[:, 1], e[:, 0]], -1)
    c_k = pose[:, :2] + params.radius_m * n
    u = vs / params.radius_m * (1.0 + bp.kappa * jnp.sum((c_k - jnp.asarray(params.centre_m)) * e, -1))
    # SPL's radial stiffness is (v / R)^2, and a steady current forces it at that very frequency (the
    # orbit's) in the robot's rotating frame; a radial term stiffens it: omega_n^2 = v^2 (1 / R^2 + lam).
    u = u + vs * bp.lam * jnp.clip(geo["rho"] - params.radius_m, -bp.lam_clip_m, bp.lam_clip_m)
    if bp.use_drift:
        # u is the course's turn rate; in a current the heading must turn faster where the robot is
        # carried along (course rate = heading rate * v_water cos(crab) / v_ground).
        u = u * vs / (v_w * jnp.maximum(crab, 0.5))
    u = jnp.clip(u + u_avoid, -bp.u_max_radps, bp.u_max_radps)
    return from_command(v, u, params)
