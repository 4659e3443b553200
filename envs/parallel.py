"""Spread a batch of environments over the host's XLA devices with `shard_map`.

Why: on CPU, one XLA device runs an MJX step mostly on one core; with several host
devices (see envs/platform.py) and `shard_map`, each device steps its own slice of
the batch, with no communication inside the physics step. (Plain jit sharding of the
batch hung inside MJX's solver loop here, and pmap was very slow.)
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

AXIS = "devices"


def usable_devices(batch_size: int, n_devices: int | None = None) -> int:
    """Largest device count <= n_devices (default: all) that divides batch_size."""
    n = len(jax.devices()) if n_devices is None else n_devices
    if n < 1:
        raise ValueError(f"n_devices must be >= 1, got {n}")
    n = min(n, len(jax.devices()), batch_size)
    while batch_size % n:
        n -= 1
    return n


def mesh(n_devices: int) -> Mesh:
    return Mesh(np.array(jax.devices()[:n_devices]), (AXIS,))


def shard_batched(
    fn: Callable, n_devices: int, replicated_argnums: tuple[int, ...] = ()
) -> Callable:
    """Wrap `fn(*args)`, whose args and outputs all carry a leading batch axis (except
    the args in `replicated_argnums`), so that each device runs it on its own slice."""
    if n_devices == 1:
        return fn
    m = mesh(n_devices)

    def wrapped(*args):
        specs = tuple(
            PartitionSpec() if i in replicated_argnums else PartitionSpec(AXIS)
            for i in range(len(args))
        )
        return jax.shard_map(
            fn, mesh=m, in_specs=specs, out_specs=PartitionSpec(AXIS), check_vma=False
        )(*args)

    return wrapped


def put_batched(tree, n_devices: int):
    """Place a batched pytree with its leading axis split across `n_devices`."""
    if n_devices == 1:
        return tree
    return jax.device_put(tree, NamedSharding(mesh(n_devices), PartitionSpec(AXIS)))
