"""Episode replay buffer: fixed capacity, ring overwrite, lives in device memory.

Episodes are stored whole (T actions and goals, T+1 observations and achieved goals)
because HER relabels a transition with an achieved goal from later in its own episode.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class Episodes:
    """A batch of episodes, leading axis = episode."""

    obs: jax.Array  # [n, T+1, obs_size]
    achieved_goal: jax.Array  # [n, T+1, goal_size]
    goal: jax.Array  # [n, T, goal_size]
    action: jax.Array  # [n, T, action_size]


@struct.dataclass
class Buffer:
    data: Episodes  # [capacity, ...]
    ptr: jax.Array  # next slot to write
    size: jax.Array  # episodes stored (<= capacity)

    @property
    def capacity(self) -> int:
        return self.data.obs.shape[0]

    @property
    def horizon(self) -> int:
        return self.data.action.shape[1]


def init(capacity: int, horizon: int, obs_size: int, goal_size: int, action_size: int) -> Buffer:
    if capacity < 1:
        raise ValueError(f"buffer capacity must be >= 1 episode, got {capacity}")
    z = lambda *s: jnp.zeros(s, jnp.float32)  # noqa: E731
    data = Episodes(
        obs=z(capacity, horizon + 1, obs_size),
        achieved_goal=z(capacity, horizon + 1, goal_size),
        goal=z(capacity, horizon, goal_size),
        action=z(capacity, horizon, action_size),
    )
    return Buffer(data=data, ptr=jnp.zeros((), jnp.int32), size=jnp.zeros((), jnp.int32))


def add(buffer: Buffer, episodes: Episodes) -> tuple[Buffer, jax.Array]:
    """Write n episodes at the ring pointer; returns the buffer and the slots written."""
    n = episodes.obs.shape[0]
    if n > buffer.capacity:
        raise ValueError(f"cannot add {n} episodes to a buffer of {buffer.capacity}")
    slots = (buffer.ptr + jnp.arange(n)) % buffer.capacity
    data = jax.tree.map(lambda store, new: store.at[slots].set(new), buffer.data, episodes)
    return (
        Buffer(
            data=data,
            ptr=(buffer.ptr + n) % buffer.capacity,
            size=jnp.minimum(buffer.size + n, buffer.capacity),
        ),
        slots,
    )
