"""A multi-worker run's checkpoints (sicm_jax/checkpoint.py): each replicated array is
written whole by its first replica, not split between the replicas (orbax's default,
which slices every leaf on its device first); a checkpoint written either way restores
bit for bit onto the same devices and shardings, so runs saved before still resume."""

from __future__ import annotations

import logging

import jax
import numpy as np
import orbax.checkpoint as ocp
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from sicm_jax.checkpoint import Checkpointer


def _state() -> dict:
    mesh = Mesh(np.array(jax.devices()[:2]), ("workers",))
    replicated, split = NamedSharding(mesh, P()), NamedSharding(mesh, P("workers"))
    rng = np.random.default_rng(0)
    return {
        "params": jax.device_put(rng.normal(size=(64, 32)).astype(np.float32), replicated),
        "step": jax.device_put(np.int32(7), replicated),
        "buffer": jax.device_put(rng.normal(size=(2, 16, 3)).astype(np.float32), split),
    }


def _assert_same(got: dict, want: dict) -> None:
    for k in want:
        assert got[k].sharding == want[k].sharding, k
        np.testing.assert_array_equal(np.asarray(got[k]), np.asarray(want[k]), err_msg=k)


def test_replicated_arrays_are_written_whole_and_either_way_restores_exactly(tmp_path):
    assert len(jax.devices()) >= 2  # tests run with 2 CPU devices (envs/platform.py)
    state = _state()
    before = Checkpointer(str(tmp_path / "split"))
    absl = logging.getLogger("absl")
    level = absl.level
    absl.setLevel(logging.ERROR)  # orbax warns of the override
    try:  # orbax's own handler, as checkpoints were written before: split between replicas
        ocp.type_handlers.register_type_handler(
            jax.Array, ocp.type_handlers.ArrayHandler(use_replica_parallel=True), override=True
        )
    finally:
        absl.setLevel(level)
    before.save(1, state)
    ours = Checkpointer(str(tmp_path / "whole"))  # puts its own handler back
    assert ocp.type_handlers.get_type_handler(jax.Array)._use_replica_parallel is False
    ours.save(1, state)
    _assert_same(ours.restore(1, state), state)
    _assert_same(before.restore(1, state), state)
    before.close()
    ours.close()
