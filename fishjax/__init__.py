"""fishjax: pose estimation, tracking and formation control of fish-like robots in JAX/Flax.

Importing fishjax is cheap: submodules are imported where they are used.
"""

__version__ = "0.1.0"


def live(source, robots=None, calib=None, **kw):
    """Poses of every tracked frame of a camera, stream or video, the newest frame each time:
    `for poses in fishjax.live(source, robots=3, calib="default"): ...` (fishjax.realtime.loop.live)."""
    from fishjax.realtime.loop import live as _live

    return _live(source, robots=robots, calib=calib, **kw)
