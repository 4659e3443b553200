"""The gradient average shared by the learners and S-ICM: one all-reduce per dtype,
bit-identical to JAX's per-leaf pmean (the reference), and the skip-if-non-finite step."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from jax.sharding import PartitionSpec as P

from envs import parallel
from sicm_jax.optim import apply_if_finite, pmean_tree

needs_two = pytest.mark.skipif(len(jax.devices()) < 2, reason="needs 2 host devices")


def _tree(rng: np.random.Generator, workers: int) -> dict:
    f32 = lambda *s: rng.standard_normal((workers, *s)).astype(np.float32)  # noqa: E731
    return {
        "critic": {"kernel": f32(7, 5), "bias": f32(5)},
        "actor": [f32(3, 3), f32(3)],
        "loss": f32(),
        "count": rng.integers(0, 100, (workers, 2)).astype(np.int32),
    }


def _sharded(fn):
    mesh = parallel.mesh(2)

    def local(t):
        return fn(jax.tree.map(lambda x: x[0], t))

    return jax.jit(
        jax.shard_map(local, mesh=mesh, in_specs=P(parallel.AXIS), out_specs=P(), check_vma=False)
    )


@needs_two
def test_pmean_tree_equals_the_per_leaf_pmean_bitwise_in_one_collective_per_dtype():
    tree = _tree(np.random.default_rng(0), 2)
    flat = _sharded(lambda t: pmean_tree(t, parallel.AXIS))
    per_leaf = _sharded(lambda t: jax.lax.pmean(t, parallel.AXIS))
    got, want = flat(tree), per_leaf(tree)
    assert jax.tree.structure(got) == jax.tree.structure(want)
    for g, w in zip(jax.tree.leaves(got), jax.tree.leaves(want)):
        assert g.dtype == w.dtype and g.shape == w.shape
        assert np.array_equal(np.asarray(g), np.asarray(w))
    # and the brute-force mean over the two workers' leaves
    for g, x in zip(jax.tree.leaves(got), jax.tree.leaves(tree)):
        if x.dtype == np.float32:
            np.testing.assert_allclose(np.asarray(g), x.mean(axis=0), rtol=1e-6)
    hlo = flat.lower(tree).as_text()
    assert hlo.count("all_reduce") + hlo.count("all-reduce") <= 2 * 2  # float32, int32
    per_leaf_hlo = per_leaf.lower(tree).as_text()
    assert per_leaf_hlo.count("all_reduce") + per_leaf_hlo.count("all-reduce") > hlo.count(
        "all_reduce"
    ) + hlo.count("all-reduce")


def test_apply_if_finite_skips_a_non_finite_gradient():
    tx = optax.adam(0.1)
    params = {"w": jnp.ones(3)}
    opt = tx.init(params)
    new, _, finite = apply_if_finite(tx, params, opt, {"w": jnp.array([1.0, jnp.nan, 0.0])})
    assert float(finite) == 0.0 and np.array_equal(np.asarray(new["w"]), np.ones(3))
    new, _, finite = apply_if_finite(tx, params, opt, {"w": jnp.ones(3)})
    assert float(finite) == 1.0 and np.all(np.asarray(new["w"]) < 1.0)
