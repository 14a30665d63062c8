"""Data parallelism with jax.sharding: batch split over every visible device, state replicated.

On one CPU this is a no-op; with XLA_FLAGS=--xla_force_host_platform_device_count=N (or N
accelerators, or several hosts after jax.distributed.initialize()) a jitted step shards its batch
over the mesh's "data" axis and XLA inserts the gradient all-reduce.
"""

from __future__ import annotations

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P


def data_mesh() -> Mesh:
    return Mesh(np.array(jax.devices()), ("data",))


def replicated(mesh: Mesh) -> NamedSharding:
    return NamedSharding(mesh, P())


def batch_sharded(mesh: Mesh) -> NamedSharding:
    return NamedSharding(mesh, P("data"))


def shard_batch(batch: dict, mesh: Mesh) -> dict:
    """Put a host batch (numpy arrays with leading batch axis) on the mesh, split along 'data'."""
    n = mesh.devices.size
    sharding = batch_sharded(mesh)
    out = {}
    for k, v in batch.items():
        if v.shape[0] % n:
            raise ValueError(f"batch size {v.shape[0]} is not a multiple of the {n} devices")
        out[k] = jax.device_put(v, sharding)
    return out


def replicate(tree, mesh: Mesh):
    return jax.device_put(tree, replicated(mesh))
