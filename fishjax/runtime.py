"""Process-level JAX settings that commands opt into (never applied at import)."""

from __future__ import annotations

import os
from pathlib import Path


def enable_compilation_cache(path: str | os.PathLike | None = None) -> Path | None:
    """Keep XLA executables on disk so a second run of a command skips most compile time.

    The folder is $FISHJAX_CACHE, else ~/.cache/fishjax/jax; FISHJAX_CACHE=off disables it.
    """
    path = path or os.environ.get("FISHJAX_CACHE") or Path.home() / ".cache" / "fishjax" / "jax"
    if str(path).lower() in ("off", "0", "none", ""):
        return None
    import jax

    path = Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None  # read-only home: run without a cache
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.2)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return path


def configure_cpu(devices: int | None = None, ynn_fusion: bool = False) -> bool:
    """XLA:CPU settings for the formation environment's many small worlds; call before JAX's first use.

    devices: expose this many CPU devices (default: one per core), so `shard_map` can run a share of
    the worlds on each core (one XLA:CPU program keeps ~1.4 of 2 cores busy on this work).
    ynn_fusion False: keep XLA from handing fused reductions to YNNPACK, which on (worlds, 3 robots)
    arrays runs them ~1.5x slower than XLA's own loops (`formation bench`, measured here).
    Flags already in $XLA_FLAGS win.  Returns False (and changes nothing) once JAX's backends exist.
    """
    from jax._src import xla_bridge

    if xla_bridge.backends_are_initialized():
        return False
    flags = os.environ.get("XLA_FLAGS", "")
    add = []
    if "xla_force_host_platform_device_count" not in flags:
        add.append(f"--xla_force_host_platform_device_count={devices or os.cpu_count() or 1}")
    if not ynn_fusion and "xla_cpu_experimental_ynn_fusion_type" not in flags:
        add.append("--xla_cpu_experimental_ynn_fusion_type=")
    if add:
        os.environ["XLA_FLAGS"] = " ".join([flags, *add]).strip()
    return True


_stop = {"requested": False}


def catch_ctrl_c() -> None:
    """Make Ctrl-C (SIGINT) dependable for a command: it raises KeyboardInterrupt as usual, and is
    also remembered (`stop_requested`), because Python drops the exception, with a traceback on
    stderr, when the signal lands in a garbage-collector callback (JAX registers one) or a
    `__del__`.  Such a dropped interrupt is kept quiet here; the loops that can stop cleanly (the
    tracking loop, prediction) look at `stop_requested` and stop at their next frame or batch."""
    import signal
    import sys

    def on_sigint(signum, frame):
        _stop["requested"] = True
        raise KeyboardInterrupt

    previous_hook = sys.unraisablehook

    def unraisable(info):
        if not (isinstance(info.exc_value, KeyboardInterrupt) and _stop["requested"]):
            previous_hook(info)

    signal.signal(signal.SIGINT, on_sigint)
    sys.unraisablehook = unraisable


def stop_requested() -> bool:
    """Whether Ctrl-C was pressed since `catch_ctrl_c` (even if its KeyboardInterrupt was dropped)."""
    return _stop["requested"]


def clear_stop() -> None:
    """Forget a Ctrl-C (a command run in-process after one that was stopped: the tests)."""
    _stop["requested"] = False
