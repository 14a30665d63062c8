"""Forward kinematics of the carp-like robot: head pose + joint angles -> midline, outline, keypoints.

Frame: pool metres, x to the right, y *down* (the camera's image axes), angles in radians measured
from +x towards +y. A heading of 0 swims to the right; "clockwise in the image" is increasing angle.

The robot is a chain of four rigid links (DESIGN.md): the rigid head (snout -> joint 1), two body
links (joint 1 -> joint 2 -> joint 3) and the caudal fin fixed to joint 3. The reference point of a
robot's pose is joint 1, where the rigid head ends; this is also the `body` keypoint.

All functions take arrays with any leading batch shape `...` (robots, worlds, time) and are pure.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

ROBOT_LENGTH_M = 0.443  # snout to caudal-fin fork tips, straight
ROBOT_WIDTH_M = 0.10

# Link lengths along the midline, snout first.  head + link1 + link2 + fin = ROBOT_LENGTH_M.
HEAD_LEN_M = 0.224  # snout -> joint 1 (= body keypoint, 55 % of the head->tail keypoint length)
LINK1_LEN_M = 0.060  # joint 1 -> joint 2
LINK2_LEN_M = 0.055  # joint 2 -> joint 3
FIN_LEN_M = 0.104  # joint 3 -> the physical fin's end (its translucent rim is not seen by the camera)
FIN_VISIBLE_M = 0.069  # joint 3 -> the fin's end as the camera sees it = the `tail` keypoint

S_JOINTS_M = np.array([HEAD_LEN_M, HEAD_LEN_M + LINK1_LEN_M, HEAD_LEN_M + LINK1_LEN_M + LINK2_LEN_M])
S_TAIL_M = float(S_JOINTS_M[2] + FIN_VISIBLE_M)  # 0.408 m
KEYPOINT_NAMES = ("head", "body", "tail")
SKELETON = ((1, 2), (2, 3))  # COCO 1-based: head-body, body-tail

# Midline samples for the body outline (snout .. peduncle) and their half-widths (m).  Seen from
# above the hull is 7.5 cm wide, ~18 px, and the silhouette covers ~800-1300 px^2 in a 752x480 frame,
# as in the real data (DESIGN.md).  Two profiles bound the hulls the renderer draws (it blends them
# per robot): `_BODY_HW`, the prototype's (a rounded snout, widest over the electronics, a long taper
# to a thin peduncle), and `_BODY_HW_SLIM`, the width profile measured on the real frames
# (experiments/real/profiles.py): widest at ~30 % of the length, 20-25 % slimmer behind it, a
# peduncle as wide as the fin's root.
_BODY_S = np.array([0.0, 0.006, 0.018, 0.035, 0.06, 0.09, 0.12, 0.15, 0.18, 0.21, 0.24, 0.27, 0.30, 0.325, 0.35, 0.362])
_BODY_HW = 0.75 * np.array(
    [0.0, 0.016, 0.028, 0.038, 0.045, 0.049, 0.050, 0.048, 0.044, 0.039, 0.033, 0.027, 0.020, 0.015, 0.011, 0.010]
)  # 7.5 cm at the widest
_BODY_HW_SLIM = np.array(
    [0.0, 0.011, 0.019, 0.024, 0.029, 0.034, 0.0365, 0.033, 0.028, 0.024, 0.020, 0.0165, 0.0135, 0.0115, 0.010, 0.0095]
)
# Caudal fin polygons on link 3, as (arc length from snout, lateral offset), 7 points each so the
# renderer can blend them.  Both end where the `tail` keypoint is (DESIGN.md: the rear end of the fin
# as the camera sees it, the midpoint of the lobe tips where a fork shows): `_FIN_FORK` is a forked
# fin whose lobe tips sit at S_TAIL_M; `_FIN_TAPER` is the real robots' thin translucent taper, no
# visible fork, as wide at its root as the peduncle.  The physical fin reaches on to ROBOT_LENGTH_M
# (its see-through rim is not seen by the camera); collisions and walls use the full length.
_FIN_FORK = np.array(
    [
        [0.345, -0.009],
        [0.380, -0.020],
        [S_TAIL_M, -0.034],
        [S_TAIL_M - 0.022, 0.0],
        [S_TAIL_M, 0.034],
        [0.380, 0.020],
        [0.345, 0.009],
    ]
)
_FIN_TAPER = np.array(
    [
        [0.345, -0.0105],
        [0.372, -0.011],
        [S_TAIL_M - 0.004, -0.008],
        [S_TAIL_M + 0.001, 0.0],
        [S_TAIL_M - 0.004, 0.008],
        [0.372, 0.011],
        [0.345, 0.0105],
    ]
)
# Collision discs along the midline: arc length (m) and radius (m).  The radii are ~75 % of the
# half-width, so outlines touch and overlap a little in a collision, as in the real frames, while
# the midlines never cross.
COLLIDE_S = np.array([0.035, 0.10, 0.165, 0.23, 0.30, 0.38])
COLLIDE_R = np.array([0.022, 0.028, 0.027, 0.021, 0.014, 0.012])
# Discs that must stay inside the pool: the true half-width, so the whole outline stays in.
WALL_S = np.array([0.0, 0.03, 0.08, 0.13, 0.18, 0.23, 0.28, 0.33, 0.39, ROBOT_LENGTH_M])
WALL_R = np.array([0.0, 0.029, 0.037, 0.037, 0.033, 0.027, 0.019, 0.012, 0.026, 0.040])


def unit(angle):
    """Unit vectors of angles: (...,) -> (..., 2)."""
    return jnp.stack([jnp.cos(angle), jnp.sin(angle)], axis=-1)


def link_angles(heading, joint_angles):
    """Absolute angles of the four links (head, link1, link2, fin).

    heading: (...,) head angle (rad); joint_angles: (..., 3) relative joint angles (rad).
    Returns (..., 4).
    """
    return jnp.concatenate([heading[..., None], heading[..., None] + jnp.cumsum(joint_angles, -1)], -1)


def joint_positions(pos, heading, joint_angles):
    """Chain points: snout, joint 1, joint 2, joint 3, fork tips end.

    pos: (..., 2) joint-1 position (m); heading: (...,); joint_angles: (..., 3). Returns (..., 5, 2).
    """
    a = link_angles(heading, joint_angles)
    u = unit(a)  # (..., 4, 2) forward direction of each link
    snout = pos + HEAD_LEN_M * u[..., 0, :]
    j2 = pos - LINK1_LEN_M * u[..., 1, :]
    j3 = j2 - LINK2_LEN_M * u[..., 2, :]
    end = j3 - FIN_LEN_M * u[..., 3, :]
    return jnp.stack([snout, pos, j2, j3, end], axis=-2)


def midline_points(pos, heading, joint_angles, s):
    """Points on the midline at arc lengths `s` (static numpy (k,), metres from the snout).

    Returns (..., k, 2).  Exact on the piecewise-straight chain, so keypoints and outline share it.
    """
    s = np.asarray(s, dtype=np.float32)
    chain = joint_positions(pos, heading, joint_angles)
    u = unit(link_angles(heading, joint_angles))
    link = np.searchsorted(S_JOINTS_M, s, side="right")  # 0 head, 1 link1, 2 link2, 3 fin
    # Each sample hangs off the joint at the rear end of the head (joint 1) or the front of its link.
    anchor_idx = np.where(link == 0, 1, link)  # joint 1 for the head, else the joint in front
    anchor_s = np.concatenate([[HEAD_LEN_M], S_JOINTS_M])[anchor_idx]
    anchor = chain[..., anchor_idx, :]
    return anchor - (s - anchor_s)[:, None].astype(np.float32) * u[..., link, :]


def keypoints(pos, heading, joint_angles):
    """The three DESIGN.md keypoints (head = snout tip, body = joint 1, tail = fork notch): (..., 3, 2)."""
    return midline_points(pos, heading, joint_angles, np.array([0.0, HEAD_LEN_M, S_TAIL_M]))


def _normals(points):
    """Left normals of a polyline from central differences: (..., k, 2) -> (..., k, 2)."""
    padded = jnp.concatenate([points[..., :1, :], points, points[..., -1:, :]], axis=-2)
    d = padded[..., 2:, :] - padded[..., :-2, :]
    d = d / (jnp.linalg.norm(d, axis=-1, keepdims=True) + 1e-9)
    return jnp.stack([-d[..., 1], d[..., 0]], axis=-1)


def outline(pos, heading, joint_angles, width_scale=1.0, slim=False, fin="fork"):
    """Body outline (closed polygon, snout to peduncle and back) and caudal-fin polygon.

    Returns (body (..., 2k, 2), fin (..., 7, 2)) in metres.  `width_scale` thins the body (used by the
    renderer for the shaded core of the body); `slim` takes the real robots' width profile; `fin` is
    "fork" or "taper".
    """
    mid = midline_points(pos, heading, joint_angles, _BODY_S)
    n = _normals(mid)  # direction from snout to tail, so "left" is the robot's right; no matter
    hw = (width_scale * (_BODY_HW_SLIM if slim else _BODY_HW))[:, None].astype(np.float32)
    side_a = mid + hw * n
    side_b = mid - hw * n
    body = jnp.concatenate([side_a, side_b[..., ::-1, :]], axis=-2)
    # Fin: rigid on link 3; its points are expressed along link 3's axis.
    poly = {"fork": _FIN_FORK, "taper": _FIN_TAPER}[fin]
    fin_mid = midline_points(pos, heading, joint_angles, poly[:, 0])
    u3 = unit(link_angles(heading, joint_angles)[..., 3])
    n3 = jnp.stack([-u3[..., 1], u3[..., 0]], axis=-1)[..., None, :]
    fin = fin_mid + poly[:, 1][:, None].astype(np.float32) * n3
    return body, fin


def polyline_length(points):
    """Length of a polyline: (..., k, 2) -> (...,)."""
    return jnp.sum(jnp.linalg.norm(jnp.diff(points, axis=-2), axis=-1), axis=-1)


def body_points(pos, heading, joint_angles, s_lat):
    """Points fixed to the robot, given as (arc length from snout, lateral offset) in metres.

    s_lat: static (k, 2); a point rides on the link that holds its arc length.  Returns (..., k, 2).
    Used for features drawn on the robot (fins, eye spot, highlights).
    """
    s_lat = np.asarray(s_lat, dtype=np.float32)
    mid = midline_points(pos, heading, joint_angles, s_lat[:, 0])
    link = np.searchsorted(S_JOINTS_M, s_lat[:, 0], side="right")
    u = unit(link_angles(heading, joint_angles))[..., link, :]  # (..., k, 2)
    n = jnp.stack([-u[..., 1], u[..., 0]], axis=-1)
    return mid + s_lat[:, 1][:, None] * n
