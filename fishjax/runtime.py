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
