"""The same persistent-cache key for a program in every process of a multi-process CPU run.

Why: JAX keys its persistent compilation cache by, among others, the serialised device
topology. On CPU (jax 0.9) that topology lists only the process's own device, with its
process index, so process 1 computes another key than process 0 for the same program,
on the same devices. JAX writes the cache from process 0 only, so every other process
missed and recompiled every program on every start, warm cache or not, while process
0 waited for it (the multi-process test spent most of its time there). JAX's
documentation says that every process reads what process 0 wrote; this makes it so on
CPU.

How: the accelerator part of the key hashes the topology with its device entries cut
out (the CPU's target triple, model and features stay in, so a machine of another CPU
still gets its own key) plus the run's global device list, ids and process indices,
which every process sees alike. Installed by `sicm_jax.distributed.initialize`, so
single-process keys are untouched. If JAX's internals differ from what this expects,
nothing is changed (only the speed-up is lost).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

_DEVICE_FIELD = 1  # CpuTopologyProto.cpu_devices


def _varint(data: bytes, i: int) -> tuple[int, int]:
    value = shift = 0
    while True:
        byte = data[i]
        i += 1
        value |= (byte & 0x7F) << shift
        if byte < 0x80:
            return value, i
        shift += 7


def without_field(message: bytes, field: int) -> bytes:
    """A serialised protobuf message with every top-level entry of `field` removed
    (ValueError if it is not well-formed wire format)."""
    kept, i = bytearray(), 0
    try:
        while i < len(message):
            start = i
            tag, i = _varint(message, i)
            wire = tag & 7
            if wire == 0:
                _, i = _varint(message, i)
            elif wire == 1:
                i += 8
            elif wire == 2:
                size, i = _varint(message, i)
                i += size
            elif wire == 5:
                i += 4
            else:
                raise ValueError(f"wire type {wire}")
            if i > len(message):
                raise ValueError("truncated")
            if tag >> 3 != field:
                kept += message[start:i]
    except IndexError:
        raise ValueError("truncated") from None
    return bytes(kept)


def _process_independent(original: Callable) -> Callable:
    from jax._src.lib import xla_client

    def hash_accelerator_config(hash_obj: Any, accelerators: Any) -> None:
        devices = list(accelerators.flat)
        if not devices or any(d.platform != "cpu" for d in devices):
            return original(hash_obj, accelerators)
        try:
            topology = xla_client.get_topology_for_devices(devices).serialize()
            machine = without_field(topology, _DEVICE_FIELD)
        except Exception:  # another jaxlib's topology: keep JAX's own key
            return original(hash_obj, accelerators)
        hash_obj.update(machine)
        hash_obj.update(repr([(d.id, d.process_index) for d in devices]).encode())

    hash_accelerator_config.sicm_original = original  # type: ignore[attr-defined]
    return hash_accelerator_config


def install() -> bool:
    """Make CPU cache keys the same in every process; True if installed (or already)."""
    try:
        from jax._src import cache_key
    except ImportError:
        return False
    current = getattr(cache_key, "_hash_accelerator_config", None)
    if current is None:
        return False
    if hasattr(current, "sicm_original"):
        return True
    cache_key._hash_accelerator_config = _process_independent(current)
    return True
