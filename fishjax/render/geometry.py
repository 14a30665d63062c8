"""Robot drawing geometry from simulator poses: metres (JAX, batched) -> pixels (numpy, per frame)."""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from fishjax.render.scene import to_pixels  # noqa: F401  (re-exported: geometry in metres -> pixels)
from fishjax.sim import kinematics as kin

# Features fixed to the robot as (arc length from the snout, lateral offset), metres.
_PECTORAL = np.array(
    [[[0.115, 0.027], [0.150, 0.026], [0.175, 0.052]], [[0.115, -0.027], [0.150, -0.026], [0.175, -0.052]]]
)
_HIGHLIGHT = np.array([[0.03, 0.006], [0.07, 0.010], [0.12, 0.010], [0.17, 0.008], [0.205, 0.006]])
_SPOT = np.array([[0.085, 0.0]])  # the electronics' dark spot on the head


@partial(jax.jit, static_argnames=())
def geometry_m(pos, heading, joint_angles):
    """Drawing geometry in metres for poses with leading shape `...`.

    pos (..., 2), heading (...,), joint_angles (..., 3) -> dict of (..., k, 2) arrays.  Hull and fin come
    in two shapes each (`body` / `body_slim`, `core` / `core_slim`, `fin` forked / `fin_taper`) with the
    same vertices, so the renderer blends them per robot (`fishjax.render.scene.robot_shapes`).
    """
    body, fin = kin.outline(pos, heading, joint_angles)
    body_slim, fin_taper = kin.outline(pos, heading, joint_angles, slim=True, fin="taper")
    core, _ = kin.outline(pos, heading, joint_angles, width_scale=0.55)
    core_slim, _ = kin.outline(pos, heading, joint_angles, width_scale=0.55, slim=True)
    pect = kin.body_points(pos, heading, joint_angles, _PECTORAL.reshape(-1, 2))
    return dict(
        body=body,
        core=core,
        fin=fin,
        body_slim=body_slim,
        core_slim=core_slim,
        fin_taper=fin_taper,
        pectoral=pect.reshape(pect.shape[:-2] + (2, 3, 2)),
        highlight=kin.body_points(pos, heading, joint_angles, _HIGHLIGHT),
        eye=kin.body_points(pos, heading, joint_angles, _SPOT),
        keypoints=kin.keypoints(pos, heading, joint_angles),
    )
