"""Episode replay buffer: fixed capacity, lives in device memory.

Episodes are stored whole (T actions and goals, T+1 observations and achieved goals)
because HER relabels a transition with an achieved goal from later in its own episode.

Insertion follows the original HER code's `replay_buffer.py` (`_get_storage_idx`):
while the buffer is not full, episodes are appended; the ones that do not fit any more
go to uniformly random slots among those already stored (so, once full, a random
episode is overwritten, not the oldest).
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
    size: jax.Array  # episodes stored (<= capacity); slots [0, size) hold them

    @property
    def capacity(self) -> int:
        """Episode slots (static; right for stacked buffers too)."""
        return self.data.obs.shape[-3]

    @property
    def horizon(self) -> int:
        return self.data.action.shape[-2]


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
    return Buffer(data=data, size=jnp.zeros((), jnp.int32))


def storage_slots(size: jax.Array, capacity: int, n: int, key: jax.Array) -> jax.Array:
    """Slots for n new episodes, as the original `_get_storage_idx`: the next free slots
    while they last, then uniform random slots in [0, size) (size before this insert)."""
    pos = size + jnp.arange(n, dtype=jnp.int32)
    rand = jax.random.randint(key, (n,), 0, jnp.maximum(size, 1), dtype=jnp.int32)
    return jnp.where(pos < capacity, pos, rand)


def add(buffer: Buffer, episodes: Episodes, key: jax.Array) -> tuple[Buffer, jax.Array]:
    """Store n episodes (see `storage_slots`); returns the buffer and the slots written.

    Random slots may repeat within one insert; as numpy's fancy assignment in the
    original, the later episode wins (made explicit here, since XLA leaves the order of
    duplicate scatter writes unspecified)."""
    n = episodes.obs.shape[0]
    cap = buffer.capacity
    if n > cap:
        raise ValueError(f"cannot add {n} episodes to a buffer of {cap}")
    slots = storage_slots(buffer.size, cap, n, key)
    order = jnp.arange(n)
    overwritten_later = jnp.any(
        (slots[:, None] == slots[None, :]) & (order[None, :] > order[:, None]), axis=1
    )
    write = jnp.where(overwritten_later, cap, slots)  # out of range: dropped
    data = jax.tree.map(
        lambda store, new: store.at[write].set(new, mode="drop"), buffer.data, episodes
    )
    return Buffer(data=data, size=jnp.minimum(buffer.size + n, cap)), slots


def grow(buffer: Buffer, capacity: int) -> Buffer:
    """The same buffer with room for `capacity` episodes (zero slots appended). A buffer
    that has never overflowed behaves exactly as if it had been this large from the
    start: sampling reads only slots [0, size). Works on stacked buffers (leading axes)."""
    old = buffer.capacity
    if capacity < old:
        raise ValueError(f"cannot shrink a buffer of {old} episodes to {capacity}")

    def pad(x):
        width = [(0, 0)] * x.ndim
        width[x.ndim - 3] = (0, capacity - old)  # [..., episode, time, feature]
        return jnp.pad(x, width)

    return buffer.replace(data=jax.tree.map(pad, buffer.data))
