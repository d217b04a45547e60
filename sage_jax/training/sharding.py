"""Data parallelism: a named mesh with a ``data`` axis over all devices (local, or
global after ``jax.distributed.initialize()``); the batch is sharded on it and the
train state is replicated."""

from __future__ import annotations

import jax
import numpy as np
from jax.sharding import AxisType, NamedSharding, PartitionSpec as P


def make_data_mesh() -> jax.sharding.Mesh:
    return jax.make_mesh((jax.device_count(),), ("data",), axis_types=(AxisType.Auto,))


def replicated(mesh) -> NamedSharding:
    return NamedSharding(mesh, P())


def batch_sharded(mesh) -> NamedSharding:
    return NamedSharding(mesh, P("data"))


def check_batch_size(batch_size: int) -> None:
    n = jax.device_count()
    if batch_size % n:
        raise ValueError(f"train.batch_size={batch_size} must be divisible by the number of devices ({n})")


def put_batch(batch, mesh):
    """Host batch (this process's slice) -> global arrays sharded on ``data``."""
    sharding = batch_sharded(mesh)
    if jax.process_count() == 1:
        return jax.device_put(batch, sharding)
    return jax.tree.map(lambda x: jax.make_array_from_process_local_data(sharding, np.asarray(x)), batch)
