"""numpy / jax.numpy dispatch so one implementation serves host code and jitted code."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


def array_module(*arrays):
    """jax.numpy if any argument is a jax array (tracers included), else numpy."""
    return jnp if any(isinstance(a, jax.Array) for a in arrays) else np
