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


def worker_devices(n_devices: int) -> list:
    """The devices of an n-device mesh. In one process, its first n. Across processes
    (`jax.distributed`), the first n / process_count of each process, process by
    process, so every process owns an equal share of the workers."""
    procs = jax.process_count()
    if procs == 1:
        if n_devices > len(jax.devices()):
            raise ValueError(
                f"n_workers={n_devices} but only {len(jax.devices())} devices "
                "(set SICM_CPU_DEVICES before starting Python)"
            )
        return jax.devices()[:n_devices]
    if n_devices % procs:
        raise ValueError(f"n_workers={n_devices} must be a multiple of the {procs} processes")
    per = n_devices // procs
    chosen = []
    for p in range(procs):
        own = sorted((d for d in jax.devices() if d.process_index == p), key=lambda d: d.id)
        if len(own) < per:
            raise ValueError(
                f"n_workers={n_devices} needs {per} devices in each of the {procs} processes, "
                f"but process {p} has {len(own)} (set SICM_CPU_DEVICES={per} in every process)"
            )
        chosen += own[:per]
    return chosen


def mesh(n_devices: int) -> Mesh:
    return Mesh(np.array(worker_devices(n_devices)), (AXIS,))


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
