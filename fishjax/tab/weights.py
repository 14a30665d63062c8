"""The TAB weights file: one msgpack holding the model config (as JSON) and the inference variables.

Written by `export_weights` (or `export_checkpoint` from a run's newest checkpoint), read by
`load_weights`; `check_variables` and `first_shape_mismatch` say in words how weights and a config
(or any two pytrees of arrays) differ.  Payload::

    {"config": json.dumps(model_config_to_json(TABConfig)), "params": {...}, "batch_stats": {...}}

Files written before the options of `REMOVED_OPTIONS` were deleted name them in their config; they
load when each has the value that meant "off", and are refused, by name, when one was on.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from fishjax.models.tab import TABConfig

BUNDLED = Path(__file__).resolve().parents[1] / "weights" / "tab.msgpack"

# TABConfig options of unbundled training stages, deleted from the code, with the value that left
# each off (experiments/tab/README.md, "What was tried"); commit REMOVED_AT still has them.
REMOVED_OPTIONS = {
    "head_kernel": 1,
    "keypoint_offsets": False,
    "offset_residual": False,
    "offset_kernel": 1,
    "estimator_refine": False,
    "estimator_cascade": 0,
}
REMOVED_AT = "36bfeb8"


class RemovedOptionError(ValueError):
    """A model config that uses an option of `REMOVED_OPTIONS`."""


def model_config_to_json(mc: TABConfig) -> dict:
    """TABConfig -> a JSON-able dict (dtype by name)."""
    d = dataclasses.asdict(mc)
    d["dtype"] = np.dtype(mc.dtype).name
    return d


def model_config_from_json(d: dict) -> TABConfig:
    """Inverse of `model_config_to_json` (lists back to tuples).  The `REMOVED_OPTIONS` are dropped
    when off; RemovedOptionError names the first one that is on."""
    import jax.numpy as jnp

    from fishjax.models.tab import TABConfig

    d = dict(d)
    for name, off in REMOVED_OPTIONS.items():
        value = d.pop(name, off)
        if value != off:
            raise RemovedOptionError(
                f"the model config sets {name}={json.dumps(value)}: that option of unbundled training stages "
                f"is no longer in fishjax (commit {REMOVED_AT} still has it)"
            )
    d["dtype"] = jnp.dtype(d.get("dtype", "float32"))
    for k in ("input_hw", "detector_features", "estimator_features", "estimator_skips"):
        if k in d:
            d[k] = tuple(d[k])
    d["anchors"] = tuple(tuple(a) for a in d["anchors"])
    return TABConfig(**d)


def export_weights(state, model_cfg: TABConfig, path) -> Path:
    """Inference weights (state.params + state.batch_stats, no optimizer state) and the model config, one file."""
    import jax
    from flax import serialization

    payload = {
        "config": json.dumps(model_config_to_json(model_cfg)),
        "params": jax.device_get(state.params),
        "batch_stats": jax.device_get(state.batch_stats),
    }
    path = Path(path)
    path.write_bytes(serialization.msgpack_serialize(payload))
    return path


def export_checkpoint(workdir, out=None) -> Path:
    """Inference weights from the newest checkpoint of a (running or killed) run in `workdir`.

    Writes `out` (default workdir/tab_weights_<step>.msgpack) without touching the run.
    """
    import orbax.checkpoint as ocp

    workdir = Path(workdir).absolute()
    model_cfg = model_config_from_json(json.loads((workdir / "model_config.json").read_text()))
    with ocp.CheckpointManager(workdir / "checkpoints", options=ocp.CheckpointManagerOptions(read_only=True)) as m:
        step = m.latest_step()
        if step is None:
            raise FileNotFoundError(f"no checkpoint under {workdir / 'checkpoints'}")
        raw = m.restore(step, args=ocp.args.StandardRestore())
    state = dataclasses.make_dataclass("Exported", ["params", "batch_stats"])(raw["params"], raw["batch_stats"])
    return export_weights(state, model_cfg, out or workdir / f"tab_weights_{step}.msgpack")


def load_weights(path=None):
    """(TABConfig, variables {"params", "batch_stats"}) from a file written by `export_weights`.

    path: None or "bundled" (the package's weights), a weights file, or a training workdir (its
    final weights, else its newest checkpoint)."""
    from flax import serialization

    path = Path(path) if path and path != "bundled" else BUNDLED
    if path.is_dir():
        if not (path / "tab_weights.msgpack").is_file() and (path / "checkpoints").is_dir():
            import tempfile

            path = export_checkpoint(path, Path(tempfile.mkdtemp()) / "tab_weights.msgpack")
        else:
            path = path / "tab_weights.msgpack"
    if not path.is_file():
        raise FileNotFoundError(
            f"no TAB weights at {path}"
            + (
                " (no bundled weights yet: train with `fishjax train tab` and pass --checkpoint)"
                if path == BUNDLED
                else ""
            )
        )
    try:
        payload = serialization.msgpack_restore(path.read_bytes())
        model_cfg = model_config_from_json(json.loads(payload["config"]))
    except RemovedOptionError as e:
        raise RemovedOptionError(f"{path}: {e}") from None
    except (KeyError, TypeError, ValueError) as e:
        raise ValueError(f"{path}: not a fishjax TAB weights file ({type(e).__name__}: {e})") from e
    return model_cfg, {"params": payload["params"], "batch_stats": payload["batch_stats"]}


def check_variables(model, model_cfg: TABConfig, variables) -> None:
    """Raise ValueError naming the first parameter whose presence or shape differs from `model_cfg`'s
    (model: `fishjax.models.tab.make_tab(model_cfg)`)."""
    import jax
    import jax.numpy as jnp

    h, w = model_cfg.input_hw
    expected = jax.eval_shape(model.init, jax.random.key(0), jnp.zeros((1, h, w, 3), jnp.float32))
    problem = first_shape_mismatch(expected, dict(variables))
    if problem:
        raise ValueError(f"these weights do not fit the model config (backbone {model_cfg.backbone!r}): {problem}")


def first_shape_mismatch(expected, got) -> str | None:
    """The first leaf (by path) missing from, extra in, or of another shape in pytree `got` than in
    `expected` (arrays or shape structs), said in words; None when they match."""
    import jax

    def shapes(tree):
        return {jax.tree_util.keystr(k): tuple(np.shape(v)) for k, v in jax.tree_util.tree_flatten_with_path(tree)[0]}

    want, have = shapes(expected), shapes(got)
    for name in sorted(want.keys() | have.keys()):
        if name not in have:
            return f"{name} {want[name]} is missing"
        if name not in want:
            return f"{name} {have[name]} is not part of it"
        if want[name] != have[name]:
            return f"{name} has shape {have[name]}, the config needs {want[name]}"
    return None
