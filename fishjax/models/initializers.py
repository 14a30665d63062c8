"""Parameter initializers whose random numbers can all come from one draw.

XLA:CPU compiles every random draw of a jitted init as its own kernel, ~0.5 s each (a threefry
draw of a multi-dimensional shape ~2.5 s), so a TAB init with ~100-300 kernels took 15-50 s to
compile.  Inside `shared_noise(key)` the initializers below instead take consecutive slices of
one flat vector of truncated-normal noise drawn once (one kernel), in the order flax creates the
parameters, which is fixed by the module code; `make_tab(...).init` uses it.  Outside that context
they draw per parameter like flax's own initializers.  Distributions are the same either way.
"""

from __future__ import annotations

import contextlib
import contextvars
import functools
import math

import jax
import jax.numpy as jnp

# std of a standard normal truncated to (-2, 2); dividing by it restores the intended variance
_TRUNC_STD = 0.87962566103423978
_POOL = contextvars.ContextVar("fishjax_noise_pool", default=None)


class _NoisePool:
    """Hands out standard truncated normals in request order; with key=None it only counts them."""

    def __init__(self, key=None, size: int = 0):
        self.noise = None if key is None else jax.random.truncated_normal(key, -2.0, 2.0, (size,))
        self.used = 0

    def take(self, shape, dtype):
        n = math.prod(shape)
        self.used += n
        if self.noise is None:
            return jnp.zeros(shape, dtype)
        return self.noise[self.used - n : self.used].reshape(shape).astype(dtype)


@contextlib.contextmanager
def _pool(pool: _NoisePool):
    token = _POOL.set(pool)
    try:
        yield pool
    finally:
        _POOL.reset(token)


def shared_noise_init(init_fn, key, *args, **kwargs):
    """init_fn(key, *args, **kwargs) with every initializer here fed from one noise draw.

    init_fn is traced twice: once abstractly to count the noise it needs, once for real.
    """
    key_params, key_noise = jax.random.split(key)
    with _pool(_NoisePool()) as counter:
        jax.eval_shape(functools.partial(init_fn, **kwargs), key_params, *args)  # kwargs stay static
    with _pool(_NoisePool(key_noise, counter.used)) as pool:
        variables = init_fn(key_params, *args, **kwargs)
    if pool.used != counter.used:
        raise RuntimeError(f"init asked for {counter.used} then {pool.used} noise values: not deterministic")
    return variables


def _standard(key, shape, dtype):
    pool = _POOL.get()
    if pool is not None:
        return pool.take(shape, dtype)
    return jax.random.truncated_normal(key, -2.0, 2.0, (math.prod(shape),), dtype).reshape(shape)


def variance_scaling(scale: float, mode: str):
    """Truncated normal (within 2 std) with variance scale / fan, for kernels shaped (..., in, out).

    As flax's variance_scaling(scale, mode, "truncated_normal"): fan_out = prod(shape[:-2]) * out,
    fan_in = prod(shape[:-1]) (for a depthwise (kh, kw, 1, C) kernel: its kh*kw taps).
    """

    def init(key, shape, dtype=jnp.float32):
        fan = math.prod(shape[:-2]) * shape[-1] if mode == "fan_out" else math.prod(shape[:-1])
        return math.sqrt(scale / max(1, fan)) / _TRUNC_STD * _standard(key, shape, dtype)

    return init


def truncated_normal(std: float):
    """Normal with standard deviation `std`, truncated to 2 std (then rescaled to variance std^2)."""

    def init(key, shape, dtype=jnp.float32):
        return std / _TRUNC_STD * _standard(key, shape, dtype)

    return init
