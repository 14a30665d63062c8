"""Bivariate Gaussian negative log-likelihood (parameter-free array code, tested on its own)."""

from __future__ import annotations

import math

import jax.numpy as jnp

_LOG_2PI = math.log(2 * math.pi)
_MIN_1_RHO2 = 1e-6


def bivariate_nll(d, std, rho):
    """-log N(d; 0, Sigma) with Sigma = [[sx^2, r sx sy], [r sx sy, sy^2]].

    Args:
      d: (..., 2) residuals (target - mean).
      std: (..., 2) standard deviations sx, sy > 0, same units as d.
      rho: (...) correlations in (-1, 1).
    Returns:
      (...) negative log-likelihoods (nats; depends on the unit of d by log|Sigma|).
    """
    zx, zy = d[..., 0] / std[..., 0], d[..., 1] / std[..., 1]
    one_m = jnp.maximum(1.0 - rho * rho, _MIN_1_RHO2)
    quad = (zx * zx + zy * zy - 2.0 * rho * zx * zy) / one_m
    return _LOG_2PI + jnp.log(std[..., 0]) + jnp.log(std[..., 1]) + 0.5 * jnp.log(one_m) + 0.5 * quad
