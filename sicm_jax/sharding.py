"""Where a run's state lives on the workers' devices, kept apart from the algorithm.

Each device is one worker of the original MPI code (`n_workers`): its own envs, replay
buffer and sum-tree, which carry a leading worker axis split over the devices; every
other part of the state (networks, optimisers, normalisers, keys, counters) is
replicated. The cycle and test round are written for one worker (`Trainer._cycle_local`,
`_test_local`, reading their own buffer without the worker axis) and wrapped here: over
the mesh with `shard_map` when there are several workers (or several processes,
`sicm_jax.distributed`), or just without the worker axis when there is one. Inside
`shard_map` the collectives (gradient and normaliser averages) run over `AXIS`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import numpy as np
from jax.sharding import PartitionSpec as P

from envs import parallel

AXIS = parallel.AXIS


def state_specs(state: Any) -> Any:
    """shard_map specs of a training state: per-worker buffers (`buffer`, `tree`) split
    over devices, the rest replicated."""
    specs = jax.tree.map(lambda _: P(), state.replace(buffer=None, tree=None))
    per_worker = lambda x: jax.tree.map(lambda _: P(AXIS), x)  # noqa: E731
    return specs.replace(buffer=per_worker(state.buffer), tree=per_worker(state.tree))


def over_workers(fn: Callable, n_workers: int, sharded: bool) -> Callable:
    """`fn(state) -> (state, metrics)`, written for one worker, as a function of the
    whole state: over the workers' mesh (metrics replicated) when `sharded`, else on
    the single worker's slice of the buffers."""
    if not sharded:

        def one_worker(state):
            return _per_worker(fn, state)

        return one_worker
    mesh = parallel.mesh(n_workers)

    def every_worker(state):
        specs = state_specs(state)
        return jax.shard_map(
            lambda s: _per_worker(fn, s),
            mesh=mesh,
            in_specs=(specs,),
            out_specs=(specs, P()),
            check_vma=False,
        )(state)

    return every_worker


def _per_worker(fn: Callable, state: Any) -> tuple[Any, Any]:
    """`fn` on this worker's buffers without their (local, length-1) worker axis."""
    s = state.replace(buffer=_squeeze(state.buffer), tree=_squeeze(state.tree))
    s, metrics = fn(s)
    return s.replace(buffer=_unsqueeze(s.buffer), tree=_unsqueeze(s.tree)), metrics


def worker_key(key: jax.Array, axis: str | None) -> jax.Array:
    """This worker's own key: `key` folded with the worker's index (inside shard_map)."""
    if axis is None:
        return key
    return jax.random.fold_in(key, jax.lax.axis_index(axis))


def place(state: Any, n_workers: int, seed_axis: bool = False) -> Any:
    """Put a state on the workers' mesh as the sharded programs expect it, so that the
    first call of a jitted program compiles once, not twice."""
    mesh = parallel.mesh(n_workers)
    lead = (None,) if seed_axis else ()
    shard = lambda spec: jax.sharding.NamedSharding(mesh, _spec(*lead, *spec))  # noqa: E731
    return jax.tree.map(lambda x, spec: _put(x, shard(spec)), state, state_specs(state))


def replicate(tree: Any, n_workers: int) -> Any:
    """Host values (e.g. metrics read back from disk) as arrays replicated over the
    workers' mesh, so they mix with the run's own outputs, also across processes."""
    rep = jax.sharding.NamedSharding(parallel.mesh(n_workers), P())
    return jax.tree.map(lambda x: _put(x, rep), tree)


def _spec(*axes: str | None) -> P:
    """P(*axes) without trailing Nones. P(None) and P() lay an array out alike, but a
    program's outputs carry the short form: a state placed with the long one is another
    argument signature, so a stored program would be traced, exported and read from the
    compilation cache a second time for its own outputs."""
    axes_list = list(axes)
    while axes_list and axes_list[-1] is None:
        axes_list.pop()
    return P(*axes_list)


def _put(x: Any, sharding: jax.sharding.Sharding) -> jax.Array:
    """device_put that also works across processes: a value computed by this process
    alone (identical in every process, e.g. the initial state) goes from the host."""
    if jax.process_count() > 1 and (not isinstance(x, jax.Array) or x.is_fully_addressable):
        x = np.asarray(x)
    return jax.device_put(x, sharding)


def _squeeze(tree):
    return jax.tree.map(lambda x: x[0], tree)


def _unsqueeze(tree):
    return jax.tree.map(lambda x: x[None], tree)
