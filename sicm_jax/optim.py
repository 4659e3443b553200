"""Optimiser step and gradient averaging shared by the learners and S-ICM."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import optax


def apply_if_finite(tx: optax.GradientTransformation, params, opt_state, grads):
    """One optax step, skipped (params and optimiser state kept) if any gradient is
    NaN/inf: a bad batch is counted and reported instead of poisoning the weights.
    Returns (params, opt_state, finite as 0./1.)."""
    finite = jnp.all(jnp.stack([jnp.all(jnp.isfinite(g)) for g in jax.tree.leaves(grads)]))
    updates, new_opt = tx.update(grads, opt_state, params)
    new_params = optax.apply_updates(params, updates)

    def pick(new, old):
        return jax.tree.map(lambda n, o: jnp.where(finite, n, o), new, old)

    return pick(new_params, params), pick(new_opt, opt_state), finite.astype(jnp.float32)


def pmean_tree(tree, axis_name: str):
    """`jax.lax.pmean(tree, axis_name)` as one all-reduce per dtype: XLA issues one
    collective per leaf otherwise, and across processes (gloo) each costs ~1 ms of
    latency, which for the ~30 leaves of an update's gradients and metrics was more
    than the update itself (benchmarks/train_throughput.py --scaling). Elementwise the
    same sums, so bit-identical to the per-leaf pmean."""
    leaves, treedef = jax.tree.flatten(tree)
    out = list(leaves)
    by_dtype: dict = {}
    for i, x in enumerate(leaves):
        by_dtype.setdefault(jnp.result_type(x), []).append(i)
    for idx in by_dtype.values():
        parts = [jnp.ravel(jnp.asarray(leaves[i])) for i in idx]
        flat = jax.lax.pmean(jnp.concatenate(parts), axis_name)
        offset = 0
        for i, part in zip(idx, parts):
            out[i] = flat[offset : offset + part.size].reshape(jnp.shape(leaves[i]))
            offset += part.size
    return jax.tree.unflatten(treedef, out)
