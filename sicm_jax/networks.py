"""Actor, critic and S-ICM forward model (flax.linen), sized as in the paper and the
original HER code: 3 x 256 ReLU for actor and critic, 256 ReLU then dim(s)+dim(g) for
the forward model."""

from __future__ import annotations

from collections.abc import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp


class MLP(nn.Module):
    hidden: Sequence[int]
    out: int

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        for h in self.hidden:
            x = nn.relu(nn.Dense(h)(x))
        return nn.Dense(self.out)(x)


class Actor(nn.Module):
    """pi(o||g) -> action in [-1, 1]^action_size (tanh output)."""

    action_size: int
    hidden: Sequence[int] = (256, 256, 256)

    @nn.compact
    def __call__(self, obs_goal: jax.Array) -> jax.Array:
        return jnp.tanh(MLP(self.hidden, self.action_size)(obs_goal))


class Critic(nn.Module):
    """Q(o||g, a) -> scalar."""

    hidden: Sequence[int] = (256, 256, 256)

    @nn.compact
    def __call__(self, obs_goal: jax.Array, action: jax.Array) -> jax.Array:
        return MLP(self.hidden, 1)(jnp.concatenate([obs_goal, action], axis=-1))[..., 0]


class ForwardModel(nn.Module):
    """F(s||g, a) -> predicted s'||g (paper, Sec. III.B: two dense layers)."""

    out: int
    hidden: int = 256

    @nn.compact
    def __call__(self, obs_goal: jax.Array, action: jax.Array) -> jax.Array:
        return MLP((self.hidden,), self.out)(jnp.concatenate([obs_goal, action], axis=-1))
