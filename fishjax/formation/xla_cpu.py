"""Float32 arithmetic and buffering that run fast on XLA:CPU, for the formation environment's batched step.

Each function here computes what a plainer jnp expression does (bit for bit, or within the stated
error) in a form XLA:CPU vectorises: its own atan2, fmod and remainder are scalar library calls, its
threefry costs ~3.5x a counter hash, it recomputes an elementwise producer in every fusion that reads
it, and a gather over a few pending rows of many worlds is cheaper than the same work on every row.
tests/test_formation.py checks each against the plain expression.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

# atan(t) = t + t z P(z), z = t^2, on |t| <= tan(pi / 8): P's coefficients fitted (least squares, relative
# error 3e-9 in float64), so float32 rounding dominates (2.8e-7 rad at most against 2.5e-7 for XLA's atan2).
_ATAN_C = (-0.3333333134651184, 0.19999636709690094, -0.14266309142112732, 0.10763716697692871, -0.06506788730621338)


def atan2(y, x):
    """jnp.arctan2 for float32 (within 2 ulps of pi of it), in vectorisable arithmetic: XLA:CPU's own atan2
    costs ~30 ns an element here, ~6x this."""
    ax, ay = jnp.abs(x), jnp.abs(y)
    mx, mn = jnp.maximum(ax, ay), jnp.minimum(ax, ay)
    a = mn / jnp.where(mx > 0, mx, 1.0)  # in [0, 1]
    big = a > np.float32(np.tan(np.pi / 8))
    t = jnp.where(big, (a - 1.0) / (a + 1.0), a)  # |t| <= tan(pi / 8)
    z = t * t
    p = _ATAN_C[-1]
    for c in _ATAN_C[-2::-1]:
        p = p * z + c
    r = t + t * z * p
    r = jnp.where(big, np.float32(np.pi / 4) + r, r)
    r = jnp.where(ay > ax, np.float32(np.pi / 2) - r, r)
    r = jnp.where(x < 0, np.float32(np.pi) - r, r)
    return jnp.where(jnp.signbit(y), -r, r)


_TWO_PI = np.float32(2 * np.pi)


def mod_2pi(x):
    """`jnp.mod(x, 2 pi)` for float32 x in [-2 pi, 4 pi), bit for bit (but -2 pi gives +0, not -0), by one
    conditional add or subtract: XLA:CPU's float remainder is a scalar library call (~13 ns an element).
    Exact where fmod is: x - 2 pi is exact on [2 pi, 4 pi] (Sterbenz), and x + 2 pi rounds as jnp.mod's."""
    return jnp.where(x < 0, x + _TWO_PI, jnp.where(x >= _TWO_PI, x - _TWO_PI, x))


def wrap(a):
    """Angles a in [-3 pi, 3 pi) -> [-pi, pi): a - 2 pi k, exactly (Sterbenz), by one conditional add or
    subtract (`jnp.mod(a + pi, 2 pi) - pi` rounds a + pi first: it differs by up to an ulp of 2 pi).  Every
    caller's argument is a difference of two angles in [-pi, pi] (gaps in [0, 2 pi]), or of observed
    headings (within the pose noise of [-pi, pi])."""
    pi = np.float32(np.pi)
    return jnp.where(a < -pi, a + _TWO_PI, jnp.where(a >= pi, a - _TWO_PI, a))


def materialize(x, zero):
    """x (a pytree of arrays) computed once, into buffers that its consumers read.

    XLA:CPU fuses an elementwise producer into each fusion that consumes it, so a value read by a dozen
    fusions (the observed heading's sine and cosine, the circle geometry, the hashed normals) is recomputed
    a dozen times; `lax.optimization_barrier` does not stop that on CPU (it is expanded before fusion).
    A while loop does: its result leaves the loop in a buffer.  zero: a () int32 0 the compiler cannot
    fold (the loop runs once; any value <= 0 gives the same result)."""
    return jax.lax.while_loop(
        lambda c: c[0] < 1, lambda c: (c[0] + 1, c[2], c[2]), (zero, jax.tree.map(jnp.zeros_like, x), x)
    )[1]


def once(x, zero):
    """x, or `materialize(x, zero)` when zero is given (a caller that passes zero=None materialises nothing)."""
    return x if zero is None else materialize(x, zero)


def lowbias32(x):
    """uint32 -> uint32: the lowbias32 integer hash (two multiply-xorshift rounds)."""
    x = x ^ (x >> 16)
    x = x * jnp.uint32(0x7FEB352D)
    x = x ^ (x >> 15)
    x = x * jnp.uint32(0x846CA68B)
    return x ^ (x >> 16)


def hash_uniform(key, shape):
    """Uniforms in (0, 1) of `shape` from one key: a counter hashed twice (lowbias32) with the key's bits.

    jax.random's threefry costs ~3.5x more per number on XLA:CPU, and a step needs ~30 numbers per world;
    the key still comes from jax.random, so streams never repeat across steps.
    """
    seed = jax.random.bits(key, (2,), jnp.uint32)
    c = jax.lax.iota(jnp.uint32, int(np.prod(shape))).reshape(shape)
    bits = lowbias32(lowbias32(c * jnp.uint32(0x9E3779B9) ^ seed[0]) + seed[1])
    # 23 bits: (k + 0.5) / 2^23 is exact in float32, so never 0 or 1 (24 bits rounded up to 1.0: an inf normal).
    return ((bits >> 9).astype(jnp.float32) + 0.5) * (2.0**-23)


def hash_normal(key, shape):
    """Standard normals of `shape` from `hash_uniform` (inverse error function)."""
    return np.float32(np.sqrt(2.0)) * jax.lax.erf_inv(2.0 * hash_uniform(key, shape) - 1.0)


def where_chunked(pending, fn, out, k: int):
    """`out` (a pytree of (W, ...) arrays) with the rows where pending (W,) is True replaced by fn's,
    computed k rows at a time: fn(idx (k,), safe (k,)) -> rows (a pytree of (k, ...)); idx holds the
    rows (W where none is left: those results are dropped), safe the same clamped to valid rows for
    gathering.  A `while_loop` that runs ceil(sum(pending) / k) times (0 when nothing is pending)."""
    n = pending.shape[0]

    def body(carry):
        pending, out = carry
        idx = jnp.nonzero(pending, size=k, fill_value=n)[0]
        rows = fn(idx, jnp.minimum(idx, n - 1))
        out = jax.tree.map(lambda o, r: o.at[idx].set(r, mode="drop"), out, rows)
        return pending.at[idx].set(False, mode="drop"), out

    return jax.lax.while_loop(lambda c: jnp.any(c[0]), body, (pending, out))[1]


def where_sized(pending, fn, out, k_max: int, k_min: int = 16):
    """`where_chunked` with its chunk sized to the rows pending: the smallest of k_min, 2 k_min, 4 k_min,
    .. (below k_max) and k_max that holds them all (k_max, looping, when none does).  A chunk's cost is
    its size, not the rows it holds: with 92 of 2048 worlds pending, a chunk of 256 is 2.8x the work of
    one of 128 (the compiled step holds fn once per size)."""
    sizes = []
    while k_min < k_max:
        sizes.append(k_min)
        k_min *= 2
    sizes.append(k_max)
    if len(sizes) == 1:
        return where_chunked(pending, fn, out, k_max)
    which = jnp.minimum(jnp.searchsorted(jnp.asarray(sizes[:-1]), jnp.sum(pending, dtype=jnp.int32)), len(sizes) - 1)
    return jax.lax.switch(which, [lambda p, o, k=k: where_chunked(p, fn, o, k) for k in sizes], pending, out)
