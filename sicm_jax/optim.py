"""Optimiser step shared by the learners."""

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
