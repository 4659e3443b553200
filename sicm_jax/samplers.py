"""Which stored transitions a minibatch uses: uniform (the HER code's) or prioritized
(PER, Schaul et al. 2016, on `per.py`'s sum-tree). One interface, so the training cycle
has no PER branches:

    init(n_items) -> state                   (None for uniform; the sum-tree for PER)
    insert(state, items) -> state            new transitions (flat indices ep * T + t)
    sample(buffer, state, key, n, step) -> (ep, t, weight)
    update_priorities(state, ep, t, td_abs) -> state
    metrics(step) -> dict                    (PER's current beta)
    grow(state, n_items) -> state            a run extended to a larger buffer

A sampler sees the buffer, never a learner; the learner's |TD| comes back through
`update_priorities`."""

from __future__ import annotations

from typing import Any, Protocol

import jax
import jax.numpy as jnp

from sicm_jax import her, per
from sicm_jax.buffer import Buffer


class Sampler(Protocol):
    def init(self, n_items: int) -> Any: ...

    def insert(self, state: Any, items: jax.Array) -> Any: ...

    def sample(
        self, buffer: Buffer, state: Any, key: jax.Array, n: int, step: jax.Array
    ) -> tuple[jax.Array, jax.Array, jax.Array]: ...

    def update_priorities(
        self, state: Any, ep: jax.Array, t: jax.Array, td_abs: jax.Array
    ) -> Any: ...

    def metrics(self, step: jax.Array) -> dict[str, jax.Array]: ...

    def grow(self, state: Any, n_items: int) -> Any: ...


class Uniform:
    """Episodes uniformly among the stored ones, then a time step uniformly (her.py)."""

    def init(self, n_items: int) -> None:
        return None

    def insert(self, state: None, items: jax.Array) -> None:
        return state

    def sample(self, buffer: Buffer, state: None, key: jax.Array, n: int, step: jax.Array):
        ep, t = her.uniform_indices(buffer, key, n)
        return ep, t, jnp.ones(n)

    def update_priorities(self, state: None, ep, t, td_abs) -> None:
        return state

    def metrics(self, step: jax.Array) -> dict[str, jax.Array]:
        return {}

    def grow(self, state: None, n_items: int) -> None:
        return state


class Prioritized:
    """Proportional PER: P(i) ~ (|TD_i| + eps)^alpha, new transitions at the maximum
    priority, importance weights (N P(i))^-beta / max with beta annealed from beta0 to 1
    over `beta_updates` updates (fixed when the run starts)."""

    def __init__(self, horizon: int, alpha: float, beta0: float, eps: float, beta_updates: int):
        self.horizon, self.alpha, self.beta0, self.eps = horizon, alpha, beta0, eps
        self.beta_updates = beta_updates

    def init(self, n_items: int) -> per.SumTree:
        return per.init(n_items)

    def insert(self, state: per.SumTree, items: jax.Array) -> per.SumTree:
        return per.set_max(state, items, self.alpha)

    def beta(self, step: jax.Array) -> jax.Array:
        return per.beta_schedule(step, self.beta_updates, self.beta0)

    def sample(self, buffer: Buffer, state: per.SumTree, key: jax.Array, n: int, step: jax.Array):
        idx, prob = per.sample(state, key, n)
        ep, t = idx // self.horizon, idx % self.horizon
        weight = per.importance_weights(prob, buffer.size * self.horizon, self.beta(step))
        return ep, t, weight

    def update_priorities(self, state: per.SumTree, ep, t, td_abs) -> per.SumTree:
        return per.update(state, ep * self.horizon + t, td_abs + self.eps, self.alpha)

    def metrics(self, step: jax.Array) -> dict[str, jax.Array]:
        return {"per_beta": self.beta(step)}

    def grow(self, state: per.SumTree, n_items: int) -> per.SumTree:
        """Re-allocated for n_items, bit-for-bit the tree a larger start would have."""
        return per.grow(state, n_items)


def make(config, horizon: int) -> Sampler:
    """PER when the resolved config has `per`, else uniform."""
    if config.per:
        return Prioritized(
            horizon, config.per_alpha, config.per_beta0, config.per_eps, config.beta_updates
        )
    return Uniform()
