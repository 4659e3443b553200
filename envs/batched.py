"""`all_batched`: mark every leaf of a pytree as batched under each enclosing `vmap`.

Why: `lax.scan`, `fori_loop` and `while_loop` find which carries are batched by a
fixed point, batching their whole body once per pass. Under `vmap` a carry that
starts unbatched (a constant, or a value the vmapped key does not reach) but becomes
batched after one step costs a second pass, and nested loops multiply the passes:
an MJX step inside a fori_loop inside a scan over time, under two vmaps, was batched
many times per trace. The loop broadcasts such a carry anyway, so broadcasting it
before the loop computes the same values, and each loop is batched once.
Outside `vmap` it is the identity; under a `vmap` that none of the tree's leaves
depend on it is the identity too (as for any function of unbatched values).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from jax.custom_batching import custom_vmap


@custom_vmap
def all_batched(tree: Any) -> Any:
    """`tree` itself; under `vmap`, every leaf batched (unbatched ones broadcast)."""
    return tree


@all_batched.def_vmap
def _rule(axis_size: int, in_batched: list, tree: Any) -> tuple[Any, Any]:
    (batched,) = in_batched
    out = jax.tree.map(
        lambda x, b: x if b else jnp.broadcast_to(x, (axis_size, *jnp.shape(x))), tree, batched
    )
    # Again, so that an enclosing vmap (the next level out) batches them too.
    return all_batched(out), jax.tree.map(lambda _: True, batched)
