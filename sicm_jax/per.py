"""Prioritized experience replay (Schaul et al. 2016) on a flat-array sum-tree, in pure JAX.

The tree is one float32 array of size ``2 * capacity``: leaves (one per replay slot) live at
``[capacity, 2 * capacity)``, node ``i`` has children ``2i`` and ``2i + 1``, the root is node 1
and index 0 is unused. Every function here is pure, so it can be jitted, vmapped over several
independent buffers / seeds, and carried through ``lax.scan`` like any other pytree.

    tree = per.init(n_items)
    tree = per.set_max(tree, new_idx, alpha)                  # new transitions
    idx, prob = per.sample(tree, key, batch_size)
    w = per.importance_weights(prob, n_valid, per.beta_schedule(step, total_steps))
    tree = per.update(tree, idx, jnp.abs(td) + eps, alpha)   # after the learner step

Only the replay *indices* live here; the transitions themselves are stored elsewhere and
indexed by ``idx``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class SumTree:
    """Sum-tree state.

    tree: float32 [2 * capacity]; leaves hold priority**alpha, internal nodes the sum of their
        children, so node 1 (the root) is the normaliser of the sampling distribution.
    max_priority: float32 scalar, the largest *raw* priority seen so far (initially 1.0); new
        transitions get it so that each is replayed at least once with high probability.
    """

    tree: jax.Array
    max_priority: jax.Array

    @property
    def capacity(self) -> int:
        """Number of leaves (a power of two). Static: read from the trailing array shape, so
        it is also right inside ``jax.vmap`` over stacked trees."""
        return self.tree.shape[-1] // 2


def leaf_capacity(n: int) -> int:
    """Smallest power of two >= n: a complete binary tree keeps every leaf at the same depth,
    so descent and ancestor updates are a fixed number of vectorised steps."""
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    return 1 << (n - 1).bit_length()


def _depth(capacity: int) -> int:
    """Number of levels between a leaf and the root (log2(capacity))."""
    return capacity.bit_length() - 1


def init(n_items: int) -> SumTree:
    """Empty tree with ``leaf_capacity(n_items)`` zero leaves; slots >= n_items stay zero and
    are therefore never sampled."""
    capacity = leaf_capacity(n_items)
    return SumTree(
        tree=jnp.zeros((2 * capacity,), jnp.float32),
        max_priority=jnp.asarray(1.0, jnp.float32),
    )


def total(tree: SumTree) -> jax.Array:
    """Sum of all leaf values (priority**alpha), i.e. the root."""
    return tree.tree[..., 1]


def update(tree: SumTree, idx: jax.Array, priority: jax.Array, alpha: float | jax.Array) -> SumTree:
    """Set the priorities of items ``idx`` [B] to ``priority`` [B] (raw, e.g. |TD| + eps).

    Leaves get ``priority**alpha`` (a zero priority stays exactly zero, so the item is never
    sampled, even for alpha = 0). Only the ancestors of the changed leaves are recomputed, one
    level at a time, so the cost is O(B log N) rather than a rebuild.

    Duplicate indices within the batch are combined with ``max``, independent of their order:
    the touched leaves are first reset to a sentinel below every valid value, then
    scatter-maxed, so the result may also *decrease* relative to the old leaf. Each ancestor is
    written as the sum of its (already final) children, so duplicates there write identical
    values. ``max_priority`` becomes ``max(max_priority, max(finite priority))``.

    Non-finite priorities (NaN, inf: a diverged TD error) are skipped: they never enter the
    tree or ``max_priority`` (which would otherwise give every later transition a NaN or
    infinite priority, for good); a leaf whose entries are all non-finite keeps its old
    value. Use ``jnp.isfinite(priority)`` to count them.

    idx must lie in [0, capacity); anything else is undefined.
    """
    capacity = tree.capacity
    idx = jnp.asarray(idx, jnp.int32)
    priority = jnp.asarray(priority, jnp.float32)
    finite = jnp.isfinite(priority)
    priority = jnp.where(finite, jnp.maximum(priority, 0.0), 0.0)
    value = jnp.where(priority > 0, priority ** jnp.asarray(alpha, jnp.float32), 0.0)

    node = idx + capacity
    write = jnp.where(finite, node, 2 * capacity)  # out of range: the write is dropped
    t = tree.tree.at[write].set(-1.0, mode="drop")  # sentinel: every valid value (>= 0) beats it
    t = t.at[write].max(value, mode="drop")
    for _ in range(_depth(capacity)):  # static: log2(capacity) levels
        node = node >> 1
        t = t.at[node].set(t[2 * node] + t[2 * node + 1])

    max_priority = jnp.maximum(tree.max_priority, jnp.max(priority, initial=0.0))
    return SumTree(tree=t, max_priority=max_priority)


def grow(tree: SumTree, n_items: int) -> SumTree:
    """The same priorities in a tree for ``n_items`` (>= the current capacity): leaves
    copied, every internal node recomputed as the sum of its children, so the result is
    bit-for-bit the tree that ``init(n_items)`` plus the same updates would hold (the extra
    leaves are zero, the extra levels add exact zeros) and samples identically. Works on
    stacked trees (leading axes) too."""
    old, new = tree.capacity, leaf_capacity(n_items)
    if new < old:
        raise ValueError(f"cannot shrink a sum-tree of {old} leaves to {new}")
    if new == old:
        return tree
    lead = tree.tree.shape[:-1]
    t = jnp.zeros(lead + (2 * new,), jnp.float32)
    t = t.at[..., new : new + old].set(tree.tree[..., old:])
    lo = new
    while lo > 1:  # static: one level at a time, bottom up
        lo //= 2
        t = t.at[..., lo : 2 * lo].set(
            t[..., 2 * lo : 4 * lo : 2] + t[..., 2 * lo + 1 : 4 * lo : 2]
        )
    return SumTree(tree=t, max_priority=tree.max_priority)


def set_max(tree: SumTree, idx: jax.Array, alpha: float | jax.Array) -> SumTree:
    """Give items ``idx`` [B] the largest raw priority seen so far: new transitions have no TD
    error yet, and this makes them likely to be replayed soon (Schaul et al., Alg. 1)."""
    idx = jnp.asarray(idx, jnp.int32)
    priority = jnp.broadcast_to(tree.max_priority, idx.shape)
    return update(tree, idx, priority, alpha)


def sample(tree: SumTree, key: jax.Array, batch_size: int) -> tuple[jax.Array, jax.Array]:
    """Stratified proportional sampling: ``[0, total)`` is split into ``batch_size`` equal
    segments and one prefix-sum target is drawn uniformly in each, which lowers the variance
    of a batch compared with i.i.d. draws. Each target is located by a vectorised descent
    from the root.

    Returns (idx int32 [B], prob float32 [B]) with prob = leaf value / total. The result is
    sorted by segment, so idx is non-decreasing. Float rounding in the internal sums can push
    a target past the last non-zero leaf; the descent never enters a zero-sum child while its
    sibling is non-zero, so a zero-priority leaf is never returned unless the whole tree is
    zero (sampling an empty tree is undefined: prob is then NaN).
    """
    capacity = tree.capacity
    t = tree.tree
    root = t[1]
    segment = root / batch_size
    u = jnp.arange(batch_size, dtype=jnp.float32) + jax.random.uniform(key, (batch_size,))
    u = jnp.clip(u * segment, 0.0, jnp.nextafter(root, jnp.float32(0.0)))

    node = jnp.ones((batch_size,), jnp.int32)
    for _ in range(_depth(capacity)):
        left = t[2 * node]
        right = t[2 * node + 1]
        go_right = ((u >= left) & (right > 0)) | (left <= 0)
        u = jnp.where(go_right, u - left, u)
        node = 2 * node + go_right.astype(jnp.int32)

    prob = t[node] / root
    return node - capacity, prob


def importance_weights(
    prob: jax.Array, n_items: int | jax.Array, beta: float | jax.Array
) -> jax.Array:
    """Importance-sampling correction ``(n_items * prob)^(-beta)``, normalised by the batch
    maximum so that weights are <= 1 and only ever scale the loss down (Schaul et al. 3.4).

    n_items is the number of valid stored items (may be traced). Computed in log space so that
    tiny probabilities do not overflow before the normalisation; the largest weight is
    exactly 1.
    """
    n = jnp.asarray(n_items, jnp.float32)
    log_w = -jnp.asarray(beta, jnp.float32) * jnp.log(n * jnp.asarray(prob, jnp.float32))
    w = jnp.exp(log_w - jnp.max(log_w, axis=-1, keepdims=True))
    return w / jnp.max(w, axis=-1, keepdims=True)  # XLA's exp(0) may be 1 - ulp; x / x is 1


def beta_schedule(
    step: int | jax.Array, total_steps: int | jax.Array, beta0: float = 0.4
) -> jax.Array:
    """Linear anneal of the IS exponent from beta0 to 1 over total_steps, then held at 1: the
    bias correction matters most near convergence (Schaul et al. 3.4)."""
    frac = jnp.asarray(step, jnp.float32) / jnp.maximum(jnp.asarray(total_steps, jnp.float32), 1.0)
    return beta0 + (1.0 - beta0) * jnp.clip(frac, 0.0, 1.0)
