"""The paper's baseline: a first-order (constant-velocity) Kalman filter on every keypoint of every robot.

Each keypoint is filtered on its own in native pixels, time in frames: state [x, y, vx, vy] with
x_{t+1} = x_t + v_t and white-acceleration process noise (variance `q_px2` px^2/frame^3 per axis),
observed position with variance `r_px2`.  The per-keypoint functions below are vmapped over the 3
keypoints and the R robots.  `KalmanPredictor` puts them behind the predictor interface of
`fishjax.iol.predictor` (init / update / predict / ready / reset).

Defaults (q, r) were fitted by grid search on simulated training tracks (experiments/iol/kalman_fit.py).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

# numpy constants: importing this module computes nothing with JAX.
_F = np.array([[1.0, 0.0, 1.0, 0.0], [0.0, 1.0, 0.0, 1.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]], np.float32)
_H = np.eye(2, 4, dtype=np.float32)
_P0_VEL_PX2 = 100.0  # prior velocity variance of a new track: (10 px/frame)^2
_BIG_PX2 = 1e8  # covariance reported before a keypoint was ever seen


def _q_matrix(q_px2):
    """Discrete white-acceleration noise for dt = 1 frame: per axis q * [[1/3, 1/2], [1/2, 1]]."""
    i2 = np.eye(2, dtype=np.float32)
    return q_px2 * np.block([[i2 / 3, i2 / 2], [i2 / 2, i2]])  # state order [x, y, vx, vy]


def kf_time_update(x, p, q_px2):
    """One frame ahead: x (4,), p (4, 4) -> prior x (4,), p (4, 4)."""
    return _F @ x, _F @ p @ _F.T + _q_matrix(q_px2)


def kf_measure(x, p, z_px, r_px2):
    """Measurement update with position z_px (2,): -> posterior x (4,), p (4, 4)."""
    s = _H @ p @ _H.T + r_px2 * jnp.eye(2)
    k = p @ _H.T @ jnp.linalg.inv(s)
    x = x + k @ (z_px - _H @ x)
    i_kh = jnp.eye(4) - k @ _H
    p = i_kh @ p @ i_kh.T + r_px2 * k @ k.T  # Joseph form: stays symmetric positive definite
    return x, p


def kf_step(x, p, started, z_px, visible, q_px2, r_px2):
    """Advance one frame and take the observation if visible.

    x (4,), p (4, 4), started () bool, z_px (2,), visible () bool -> (x, p, started).  A keypoint
    not yet started starts at its first visible observation with zero velocity.
    """
    xp, pp = kf_time_update(x, p, q_px2)
    xm, pm = kf_measure(xp, pp, z_px, r_px2)
    x_new = jnp.where(visible, xm, xp)
    p_new = jnp.where(visible, pm, pp)
    x0 = jnp.concatenate([z_px, jnp.zeros(2)])
    p0 = jnp.diag(jnp.array([r_px2, r_px2, _P0_VEL_PX2, _P0_VEL_PX2]))
    fresh = visible & ~started
    x_new = jnp.where(fresh, x0, jnp.where(started, x_new, x))
    p_new = jnp.where(fresh, p0, jnp.where(started, p_new, p))
    return x_new, p_new, started | visible


def kf_predict(x, p, started, q_px2):
    """Next-frame position: mean (2,) px, covariance (2, 2) px^2 (huge before the first observation)."""
    xp, pp = kf_time_update(x, p, q_px2)
    cov = jnp.where(started, pp[:2, :2], _BIG_PX2 * jnp.eye(2))
    return xp[:2], cov


def _per_keypoint(value):
    return jnp.broadcast_to(jnp.asarray(value, jnp.float32), (3,))


@struct.dataclass
class KalmanState:
    x: jax.Array  # (R, 3, 4) [x, y, vx, vy] px, px/frame
    p: jax.Array  # (R, 3, 4, 4)
    started: jax.Array  # (R, 3) bool


@struct.dataclass
class KalmanPredictor:
    """Constant-velocity Kalman filter per keypoint behind the predictor interface (pixels, frames)."""

    # Per keypoint head, body, tail (or one number for all): fitted, see experiments/iol/kalman_fit.py.
    q_px2: tuple | float = (3.0, 0.03, 10.0)
    r_px2: tuple | float = (0.1, 0.01, 1e-4)
    name: str = struct.field(pytree_node=False, default="kalman")

    def init(self, n_robots: int) -> KalmanState:
        return KalmanState(
            x=jnp.zeros((n_robots, 3, 4)),
            p=jnp.tile(_BIG_PX2 * jnp.eye(4), (n_robots, 3, 1, 1)),
            started=jnp.zeros((n_robots, 3), bool),
        )

    def update(self, state: KalmanState, obs_px, visible) -> KalmanState:
        per_kp = jax.vmap(kf_step)  # over the 3 keypoints, each with its own (q, r)
        per_robot = jax.vmap(per_kp, (0, 0, 0, 0, 0, None, None))
        x, p, started = per_robot(
            state.x,
            state.p,
            state.started,
            jnp.asarray(obs_px, jnp.float32),
            jnp.asarray(visible, bool),
            _per_keypoint(self.q_px2),
            _per_keypoint(self.r_px2),
        )
        return KalmanState(x=x, p=p, started=started)

    def predict(self, state: KalmanState):
        """mean (R, 3, 2) px and covariance (R, 3, 2, 2) px^2 of the next frame."""
        per_robot = jax.vmap(jax.vmap(kf_predict), (0, 0, 0, None))
        return per_robot(state.x, state.p, state.started, _per_keypoint(self.q_px2))

    def ready(self, state: KalmanState):
        """(R,) bool: every keypoint of the robot has been seen."""
        return state.started.all(-1)

    def reset(self, state: KalmanState, robots) -> KalmanState:
        fresh = self.init(state.x.shape[0])
        m = jnp.asarray(robots, bool)
        return jax.tree.map(lambda a, b: jnp.where(m.reshape((-1,) + (1,) * (a.ndim - 1)), b, a), state, fresh)
