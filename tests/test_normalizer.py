"""Running normaliser against numpy statistics of all the data seen."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import PartitionSpec as P

from envs import parallel
from sicm_jax import normalizer as norm


def test_matches_numpy_over_many_batches_including_large_offsets():
    rng = np.random.default_rng(0)
    # Positions ~1.3 m with mm spread: the case where sum/sum-of-squares in float32 fails.
    batches = [1.3 + 0.002 * rng.normal(size=(400, 3)) for _ in range(300)]
    state = norm.init(3)
    update = jax.jit(norm.update, static_argnums=2)
    for b in batches:
        state = update(state, jnp.asarray(b, jnp.float32), 1e-4)
    data = np.concatenate(batches)
    np.testing.assert_allclose(np.asarray(state.mean), data.mean(0), rtol=1e-6)
    np.testing.assert_allclose(np.asarray(state.std), data.std(0), rtol=1e-3)
    assert float(state.count) == len(data)


def test_std_floor_and_clip():
    state = norm.update(norm.init(2), jnp.array([[1.0, 0.0], [1.0, 10.0]]), 0.01)
    np.testing.assert_allclose(np.asarray(state.std), [0.01, 5.0], rtol=1e-6)
    out = np.asarray(norm.normalize(state, jnp.array([[2.0, 5.0]]), 5.0))
    np.testing.assert_allclose(out, [[5.0, 0.0]])  # (2-1)/0.01 = 100 clipped to 5


def test_workers_combine_exactly_with_psum():
    if len(jax.devices()) < 2:
        return
    rng = np.random.default_rng(1)
    x = jnp.asarray(rng.normal(size=(2, 300, 4)) * [1, 2, 3, 4] + [0, 1, 2, 3], jnp.float32)
    state = norm.update(norm.init(4), jnp.asarray(rng.normal(size=(50, 4)), jnp.float32), 0.01)

    def local(xs):
        return norm.update(state, xs[0], 0.01, axis_name=parallel.AXIS)

    pooled = jax.jit(
        jax.shard_map(
            local, mesh=parallel.mesh(2), in_specs=P(parallel.AXIS), out_specs=P(), check_vma=False
        )
    )(x)
    single = norm.update(state, x.reshape(-1, 4), 0.01)
    for a, b in zip(jax.tree.leaves(pooled), jax.tree.leaves(single)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-6)
