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

import jax.numpy as jnp
from flax import struct

from fishjax.formation import env as E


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


def _threat(pose, ch, sh, along, range_m, bp: BaselineParams):
    """How much robot j's point `along` m ahead of its joint 1 (on its heading) threatens robot i:
    pose (R, 3), ch/sh (R,) cos/sin of the headings -> (threat (R, R) in [0, 1], left (R, R) m, the point's
    sideways offset in i's frame).  A threat needs the point ahead of i's joint 1, within avoid_width_m of
    its course and within range_m; it grows linearly as the point comes closer."""
    pt = pose[:, :2] + along * jnp.stack([ch, sh], -1)
    d = pt[None, :, :] - pose[:, None, :2]  # (i, j): j's point relative to i
    fwd = ch[:, None] * d[..., 0] + sh[:, None] * d[..., 1]
    left = -sh[:, None] * d[..., 0] + ch[:, None] * d[..., 1]
    dist = jnp.sqrt(fwd ** 2 + left ** 2 + 1e-9) + 10.0 * jnp.eye(pose.shape[0])
    ahead = (fwd > 0.0) & (jnp.abs(left) < bp.avoid_width_m)
    return jnp.where(ahead, jnp.clip((range_m - dist) / range_m, 0.0, 1.0), 0.0), left


def _threats(pose, ch, sh, bp: BaselineParams):
    """Threat (R, R) of robot j to robot i from j's joint 1, head and tail (`_threat`, the latter two
    weighted avoid_body), and the side (R, R) in [-1, 1] to turn away from (sign of left, threat-weighted)."""
    threat, left = _threat(pose, ch, sh, 0.0, bp.avoid_range_m, bp)
    side = threat * jnp.sign(left + 1e-6)
    for along in (HEAD_AHEAD_M, -TAIL_BEHIND_M):  # weight 0: exactly the joint-1-only law
        t_k, l_k = _threat(pose, ch, sh, along, bp.body_range_m, bp)
        threat = jnp.maximum(threat, bp.avoid_body * t_k)
        side = side + bp.avoid_body * t_k * jnp.sign(l_k + 1e-6)
    return threat, jnp.clip(side, -1.0, 1.0)


def act(state: E.FormationState, params: E.FormationParams, bp: BaselineParams = BaselineParams()):
    """Actions (R, 2) in [-1, 1] for every robot from the observed poses."""
    pose = state.obs_pose
    geo = E.circle_geometry(pose, params)
    formation = state.formation[E.phase_index(state)]
    des_a, des_b = E.desired_gaps(geo, formation, state.assign, params.n_robots)
    # Gaps lie in (0, 2 pi) and so do their errors' operands: not wrapped.  (Wrapped, a leader 345 deg
    # ahead of the robot behind it against a desired 120 read -135 deg and slowed down: the jams.)
    e_a = geo["gap_ahead"] - des_a
    e_b = geo["gap_behind"] - des_b
    # Far off the circle the gaps mean little: fade the spacing term in as the robot arrives.
    near = jnp.exp(-((geo["rho"] - params.radius_m) / bp.gap_fade_m) ** 2)
    v = bp.v0_mps + near * bp.k_gap_mps * 0.5 * (e_a - e_b)
    # Along-track drift is swept into the angular speed: take it off the commanded speed.
    v = v - near * jnp.sum(state.drift_est * jnp.stack([jnp.cos(pose[:, 2]), jnp.sin(pose[:, 2])], -1), -1)
    v = jnp.clip(v, bp.v_min_mps, bp.v_max_mps)
    # Collision avoidance: a neighbour close ahead slows the robot and turns it away.
    ch, sh = jnp.cos(pose[:, 2]), jnp.sin(pose[:, 2])
    threat, side = _threats(pose, ch, sh, bp)
    # ... and where every robot will be in lookahead_s at its observed velocity over ground (a chord of
    # its observed positions), so a robot crossing ahead is met before it is there.
    k = state.obs_hist.shape[0] - 1
    vel = (state.obs_hist[0, :, :2] - state.obs_hist[k, :, :2]) / (k * params.world.dt_s)  # (R, 2) pool frame
    t_ahead, s_ahead = _threats(pose.at[:, :2].add(bp.lookahead_s * vel), ch, sh, bp)
    on = bp.lookahead_s > 0
    threat = jnp.maximum(threat, on * t_ahead)
    side = jnp.clip(side + on * s_ahead, -1.0, 1.0)
    v = v * (1.0 - bp.avoid_slow * jnp.max(threat, axis=1))
    u_avoid = -bp.avoid_turn_radps * jnp.sum(side, axis=1)
    # The simulator moves a robot along its heading at the end of the step, so on a circle the heading
    # lags the tangent by half a step's turn; SPL is sensitive to it (a 1.4 % smaller circle).
    h = pose[:, 2] + 0.5 * params.world.dt_s * v / params.radius_m
    vs = v  # speed along the path
    if bp.use_drift:  # steer the course over ground: swimming velocity as modelled + the estimated drift
        v_w = jnp.maximum(state.model_speed, 0.05)
        vg = v_w[:, None] * jnp.stack([jnp.cos(h), jnp.sin(h)], -1) + state.drift_est
        vs = jnp.maximum(jnp.linalg.norm(vg, axis=-1), 0.03)
        course = jnp.arctan2(vg[:, 1], vg[:, 0])
        crab = jnp.cos(h - course)
        h = course
    e = jnp.stack([jnp.cos(h), jnp.sin(h)], -1)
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
    return E.from_command(v, u, params)
