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
