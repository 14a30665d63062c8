"""The simulator's world step (fishjax.sim.world.step) rewritten for many small worlds, plus contacts.

Same equations and the same numbers (to float rounding; tests/test_formation.py checks it against
`world.step` on random states), four things faster on XLA:CPU:
- the contact projection moves robots rigidly, so the collision discs' offsets from joint 1 (the
  trigonometry of the midline) are computed once per step, not once per iteration;
- only the R (R - 1) / 2 robot pairs are compared (the simulator builds the full (R K, R K) matrix,
  self pairs and both orders included, and reshapes and transposes it), and the deepest disc pair is
  picked with a one-hot mask instead of gathers;
- the contact flags the environment reports reuse the step's disc offsets;
- the projection runs only for the worlds where a robot comes within reach of a wall or of another
  robot (`may_touch`, on joint-1 positions and static reaches); in the others it would move nothing,
  and on the circle that is ~90 % of worlds.  Where only a wall is within reach, only the wall pushes run
  (`walls_batch`); the worlds to project are gathered in chunks sized to how many there are
  (`where_sized`: under the baseline's actions ~5 % of worlds, 3 % wall-only).

Why two implementations: the environment's throughput is training's (PPO's rollouts are env steps),
and `fishjax formation bench` (4096 worlds, full noise, the baseline's actions, one program per CPU
device on 2 cores) ran at ~165k env steps/s with this step against ~32k with `world.step`'s own
(integrate, `world._collide`, settle, contacts by `geometry.contacts`, vmapped over the same worlds
and noise): 5x, medians of 3-4 alternated runs in one process (paired 3.6-6.7x, on a machine shared
with a training run).  The simulator keeps its own step: moving it onto this projection would change
its numbers at float rounding (within the 1e-5 m the equality test allows), and with them the
synthetic datasets the bundled models were trained and scored on.

`step(z, state, action, params)` takes the step's noise `z` (2 + 3 R,) standard normals, the draw
`world.step` makes from its key (`jax.random.normal(key, (2 + 3 R,))`), so a caller may draw it
however it likes (env.step_batch draws all worlds' noise at once).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from fishjax.formation.xla_cpu import where_chunked, where_sized
from fishjax.sim import kinematics as kin
from fishjax.sim import world

# How far any disc reaches from joint 1 whatever the joint angles: the chain from joint 1 to arc
# length s is |s - HEAD_LEN_M| long, so a disc of radius r there lies within |s - HEAD_LEN_M| + r.
REACH_COLLIDE_M = float(np.max(np.abs(kin.COLLIDE_S - kin.HEAD_LEN_M) + kin.COLLIDE_R))  # 0.211
REACH_WALL_M = float(np.max(np.abs(kin.WALL_S - kin.HEAD_LEN_M) + kin.WALL_R))  # 0.259


def disc_offsets(state: world.EnvState, params: world.EnvParams):
    """Collision-disc (R, K, 2) and wall-disc (R, Kw, 2) offsets from joint 1 of one world's robots."""
    _, a, q = world.pose(state, params)
    return midline_offsets(a, q, kin.COLLIDE_S), midline_offsets(a, q, kin.WALL_S)


def wall_offsets(state: world.EnvState, params: world.EnvParams):
    """Wall-disc offsets (R, Kw, 2) from joint 1 of one world's robots (`disc_offsets`' second half)."""
    _, a, q = world.pose(state, params)
    return midline_offsets(a, q, kin.WALL_S)


def may_touch(pos, alive, pool_wh):
    """(W,) bool: a robot's discs may reach a wall, or two live robots' discs may touch (within the
    1e-3 m contact tolerance), judged from joint-1 positions pos (W, R, 2) alone with the static reaches.
    Where False, the projection moves nothing and reports no contact: `collide_batch` is the identity."""
    wall, pair = _near(pos, alive, pool_wh)
    return wall | pair


def _near(pos, alive, pool_wh):
    """`may_touch`'s two halves (W,), (W,) bool: a wall within reach, two live robots within reach."""
    pool_wh = jnp.broadcast_to(pool_wh, (pos.shape[0], 2))[:, None, :]  # (W, 1, 2)
    wall = jnp.any((pos < REACH_WALL_M + 1e-3) | (pos > pool_wh - REACH_WALL_M - 1e-3), axis=(1, 2))
    return wall, _pairs_near(pos[..., 0].T, pos[..., 1].T, alive.T)


def _pairs_near(px, py, live):
    """(W,) bool: two live robots' joint 1s (px, py (R, W), live (R, W)) are within the reach at which
    their collision discs may touch, contact tolerance included."""
    n = px.shape[0]
    lim = 2 * REACH_COLLIDE_M + 2e-3  # + the contact tolerance, + 1e-3 for rounding
    pair = jnp.zeros(px.shape[1], bool)
    for i in range(n):
        for j in range(i + 1, n):
            d2 = (px[i] - px[j]) ** 2 + (py[i] - py[j]) ** 2
            pair = pair | ((d2 <= lim * lim) & live[i] & live[j])
    return pair


def step_batch(
    z, state: world.EnvState, action, params: world.EnvParams, params_axis=None, contact_chunk: int | None = None
):
    """`world.step` for W worlds with their noise given: z (W, 2 + 3R) standard normals, state and
    action (W, R, 3) with a leading world axis; params shared (params_axis None) or per world (0).

    The projection (disc offsets and `collide_batch`) runs only for the worlds where a robot may reach
    a wall or another robot (`may_touch`), `contact_chunk` of them at a time (default: a chunk sized to
    how many there are, `where_sized`, up to max(64, W // 8)); elsewhere it would move nothing.  Where
    only a wall is within reach, the wall pushes alone run (`walls_batch`: no collision discs, no pairs),
    and the full projection only if two robots come within reach of each other on the way.
    contact_chunk 0: every world, ungated.  Returns (state, contact
    (W, R) bool: discs touching after the step, as geometry.contacts)."""
    with jax.named_scope("integrate"):
        new, u = jax.vmap(world.integrate, in_axes=(0, 0, 0, params_axis))(z, state, action, params)
    pos0, n_worlds, n = new.pos, z.shape[0], new.pos.shape[1]
    pool_wh = jnp.stack([jnp.asarray(params.pool_w_m, jnp.float32), jnp.asarray(params.pool_h_m, jnp.float32)], -1)
    pool_wh = jnp.broadcast_to(pool_wh, (n_worlds, 2))

    def project(ws, p, alive, pool):
        off_c, off_w = jax.vmap(disc_offsets, in_axes=(0, params_axis))(ws, p)
        return collide_batch(ws.pos, off_c, off_w, alive, pool, params.collide_iters)

    def project_walls(ws, p, alive, pool):
        off_w = jax.vmap(wall_offsets, in_axes=(0, params_axis))(ws, p)
        return walls_batch(ws.pos, off_w, alive, pool, params.collide_iters)

    def rows(fn):  # fn on the rows `safe` of the step's worlds
        def chunk(idx, safe):
            take = lambda x: x[safe]  # noqa: E731
            p = params if params_axis is None else jax.tree.map(take, params)
            return fn(jax.tree.map(take, new), p, state.alive[safe], pool_wh[safe])

        return chunk

    with jax.named_scope("contacts"):
        if contact_chunk == 0:
            pos, contact = project(new, params, state.alive, pool_wh)
        else:
            if contact_chunk is None:  # ~5 % of worlds under the baseline's actions, ~30 % at a constant command
                run = lambda pending, fn, out: where_sized(pending, fn, out, min(n_worlds, max(64, n_worlds // 8)))  # noqa: E731
            else:
                run = lambda pending, fn, out: where_chunked(pending, fn, out, min(n_worlds, contact_chunk))  # noqa: E731
            wall, pair = _near(pos0, state.alive, pool_wh)
            pos_w, again = run(wall & ~pair, rows(project_walls), (pos0, jnp.zeros(n_worlds, bool)))
            pos, contact = run(pair | again, rows(project), (pos_w, jnp.zeros((n_worlds, n), bool)))
    return jax.vmap(world.settle, in_axes=(0, 0, 0, 0, 0, params_axis))(state, new, pos0, u, pos, params), contact


def step(z, state: world.EnvState, action, params: world.EnvParams):
    """`world.step` with its noise given: z (2 + 3 R,) standard normals (`jax.random.normal(key, (2 + 3R,))`
    is what `world.step` draws).  Returns (state, contact (R,) bool)."""
    ws, contact = step_batch(z[None], jax.tree.map(lambda x: x[None], state), action[None], params, contact_chunk=0)
    return jax.tree.map(lambda x: x[0], ws), contact[0]


# ------------------------------------------------------------------------------------------------
# The same projection for W worlds at once, worlds on the last axis
# ------------------------------------------------------------------------------------------------
def midline_offsets(heading, q, s):
    """Points on the midline at static arc lengths s (k,) relative to joint 1, for any leading shape:
    heading (...,), q (..., 3) -> (..., k, 2).  `kin.midline_points(0, heading, q, s)` with static slices
    in place of its gathers."""
    a = [heading]
    for j in range(3):  # the cumulative joint angles, without a cumsum (a reduce-window on XLA:CPU)
        a.append(a[-1] + q[..., j])
    u = [kin.unit(al) for al in a]  # (..., 2) each
    j1 = jnp.zeros_like(u[0])
    chain = [None, j1, j1 - kin.LINK1_LEN_M * u[1]]
    chain.append(chain[2] - kin.LINK2_LEN_M * u[2])
    anchor_s = np.concatenate([[kin.HEAD_LEN_M], kin.S_JOINTS_M])
    out = []
    for sk in np.asarray(s, np.float32):
        link = int(np.searchsorted(kin.S_JOINTS_M, sk, side="right"))
        anchor = 1 if link == 0 else link
        out.append(chain[anchor] - np.float32(sk - anchor_s[anchor]) * u[link])
    return jnp.stack(out, -2)


def collide_batch(pos, off_c, off_w, alive, pool_wh, collide_iters: int):
    """`world._collide` for W worlds on precomputed disc offsets (relative to joint 1): pos (W, R, 2),
    off_c (W, R, K, 2) collision discs, off_w (W, R, Kw, 2) wall discs, alive (W, R),
    pool_wh (W, 2) or (2,).  Returns (pos (W, R, 2), contact (W, R) bool after the projection).

    Worlds on the last axis and robot pairs unrolled: every op is a long elementwise loop or a reduction
    over the leading disc axes, which XLA:CPU vectorises across worlds.  The deepest disc pair is found
    by equality with the maximum (an exact tie between two penetrating disc pairs would average them,
    where `world._collide` takes the first; with float positions that does not happen).
    """
    n = pos.shape[1]
    px, py = pos[..., 0].T, pos[..., 1].T  # (R, W)
    ocx, ocy = off_c[..., 0].transpose(1, 2, 0), off_c[..., 1].transpose(1, 2, 0)  # (R, K, W)
    owx, owy = off_w[..., 0].transpose(1, 2, 0), off_w[..., 1].transpose(1, 2, 0)
    live = alive.T
    pool_wh = jnp.broadcast_to(pool_wh, (pos.shape[0], 2))
    pw, ph = pool_wh[:, 0], pool_wh[:, 1]
    r = np.asarray(kin.COLLIDE_R, np.float32)
    rsum = (r[:, None] + r[None, :])[:, :, None]  # (K, K, 1)
    pairs = [(i, j) for i in range(n) for j in range(i + 1, n)]

    def pair_d(px, py, i, j):
        dx = (px[i] + ocx[i])[:, None, :] - (px[j] + ocx[j])[None, :, :]  # (K, K, W)
        dy = (py[i] + ocy[i])[:, None, :] - (py[j] + ocy[j])[None, :, :]
        return dx, dy, jnp.sqrt(dx * dx + dy * dy + 1e-12), live[i] & live[j]

    for _ in range(collide_iters):
        fx = [jnp.zeros_like(px[0]) for _ in range(n)]
        fy = [jnp.zeros_like(px[0]) for _ in range(n)]
        for i, j in pairs:
            dx, dy, dist, lv = pair_d(px, py, i, j)
            pen = jnp.where(lv, jnp.maximum(rsum - dist, 0.0), 0.0)
            depth = jnp.max(pen, axis=(0, 1))
            hot = pen == depth
            scale = 0.5 * depth / jnp.sum(jnp.where(hot, dist, 0.0), axis=(0, 1))
            ux = scale * jnp.sum(jnp.where(hot, dx, 0.0), axis=(0, 1))
            uy = scale * jnp.sum(jnp.where(hot, dy, 0.0), axis=(0, 1))
            fx[i], fy[i], fx[j], fy[j] = fx[i] + ux, fy[i] + uy, fx[j] - ux, fy[j] - uy
        px = jnp.stack([px[k] + fx[k] for k in range(n)])
        py = jnp.stack([py[k] + fy[k] for k in range(n)])
        px, py = _wall_push(px, py, owx, owy, pw, ph)
    touch = [jnp.zeros(px.shape[1], bool) for _ in range(n)]
    for i, j in pairs:
        _, _, dist, lv = pair_d(px, py, i, j)
        t = jnp.any(dist < rsum + 1e-3, axis=(0, 1)) & lv
        touch[i], touch[j] = touch[i] | t, touch[j] | t
    return jnp.stack([px.T, py.T], -1), jnp.stack(touch, -1)


def walls_batch(pos, off_w, alive, pool_wh, collide_iters: int):
    """`collide_batch` without the pair pushes, for worlds whose robots are apart: pos (W, R, 2), off_w
    (W, R, Kw, 2) wall-disc offsets, alive (W, R), pool_wh (W, 2).  Returns (pos (W, R, 2), near (W,) bool).

    Where near is False, two live robots' joint 1s were beyond the reach of their collision discs at the
    start of every iteration and at the end, so every pair push of `collide_batch` would have been 0 and
    it reports no contact: the result is `collide_batch`'s.  Where near is True, use `collide_batch`."""
    px, py = pos[..., 0].T, pos[..., 1].T  # (R, W)
    owx, owy = off_w[..., 0].transpose(1, 2, 0), off_w[..., 1].transpose(1, 2, 0)
    live = alive.T
    pool_wh = jnp.broadcast_to(pool_wh, (pos.shape[0], 2))
    near = _pairs_near(px, py, live)
    for it in range(collide_iters):
        if it:
            near = near | _pairs_near(px, py, live)
        px, py = _wall_push(px, py, owx, owy, pool_wh[:, 0], pool_wh[:, 1])
    near = near | _pairs_near(px, py, live)
    return jnp.stack([px.T, py.T], -1), near


def _wall_push(px, py, owx, owy, pw, ph):
    """One wall step of the projection, worlds last: joint-1 positions px, py (R, W), wall-disc offsets
    owx, owy (R, Kw, W), pool size pw, ph (W,) -> px, py pushed so every wall disc is inside the pool."""
    r_w = np.asarray(kin.WALL_R, np.float32)[:, None]
    cx, cy = px[:, None, :] + owx, py[:, None, :] + owy  # (R, Kw, W)
    px = px + jnp.max(jnp.maximum(r_w - cx, 0.0), axis=1) - jnp.max(jnp.maximum(cx + r_w - pw, 0.0), axis=1)
    py = py + jnp.max(jnp.maximum(r_w - cy, 0.0), axis=1) - jnp.max(jnp.maximum(cy + r_w - ph, 0.0), axis=1)
    return px, py
