"""Hindsight Experience Replay, `future` strategy, applied when sampling (as the
original code does): with probability future_p a transition's goal is replaced by the
achieved goal at a uniform later index t' in (t, T] of the same episode, and the reward
is recomputed with the env's own `compute_reward`."""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

from sicm_jax.buffer import Buffer

RewardFn = Callable[[jax.Array, jax.Array], jax.Array]


def uniform_indices(buffer: Buffer, key: jax.Array, batch_size: int) -> tuple[jax.Array, jax.Array]:
    """(episode, t) uniformly over the stored transitions."""
    k_ep, k_t = jax.random.split(key)
    ep = jax.random.randint(k_ep, (batch_size,), 0, jnp.maximum(buffer.size, 1))
    t = jax.random.randint(k_t, (batch_size,), 0, buffer.horizon)
    return ep, t


def relabel(
    buffer: Buffer,
    key: jax.Array,
    ep: jax.Array,
    t: jax.Array,
    future_p: float,
    reward_fn: RewardFn,
) -> dict[str, jax.Array]:
    """Gather transitions (ep, t) and relabel their goals; returns raw (unnormalised) arrays."""
    T = buffer.horizon
    d = buffer.data
    k_her, k_off = jax.random.split(key)
    her = jax.random.uniform(k_her, t.shape) < future_p
    offset = jnp.floor(jax.random.uniform(k_off, t.shape) * (T - t)).astype(jnp.int32)
    future_t = jnp.minimum(t + 1 + offset, T)
    goal = jnp.where(her[:, None], d.achieved_goal[ep, future_t], d.goal[ep, t])
    next_ag = d.achieved_goal[ep, t + 1]
    return {
        "obs": d.obs[ep, t],
        "next_obs": d.obs[ep, t + 1],
        "achieved_goal": d.achieved_goal[ep, t],
        "next_achieved_goal": next_ag,
        "goal": goal,
        "action": d.action[ep, t],
        "reward": reward_fn(next_ag, goal),
        "her": her,
        "future_t": jnp.where(her, future_t, -1),
        "episode": ep,
        "t": t,
    }


def sample(
    buffer: Buffer, key: jax.Array, batch_size: int, future_p: float, reward_fn: RewardFn
) -> dict[str, jax.Array]:
    """Uniform minibatch with HER relabelling."""
    k_idx, k_rel = jax.random.split(key)
    ep, t = uniform_indices(buffer, k_idx, batch_size)
    return relabel(buffer, k_rel, ep, t, future_p, reward_fn)
