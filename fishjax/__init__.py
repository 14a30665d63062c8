"""fishjax: pose estimation, tracking and formation control of fish-like robots in JAX/Flax.

Importing fishjax is cheap: submodules are imported where they are used.
"""

__version__ = "0.1.0"
