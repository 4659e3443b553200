"""Actor, critic and S-ICM forward model (flax.linen), sized as in the paper and the
original HER code: 3 x 256 ReLU for actor and critic, 256 ReLU then dim(s)+dim(g) for
the forward model.

Initialisation as the original HER code's `her/util.py` `nn`: every dense kernel
Glorot-uniform (tf.contrib.layers.xavier_initializer), biases zero. The paper does not
say how its forward model is initialised; it uses the same MLP, so the same scheme."""

from __future__ import annotations

from collections.abc import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

KERNEL_INIT = nn.initializers.glorot_uniform()  # U(+-sqrt(6 / (fan_in + fan_out)))
BIAS_INIT = nn.initializers.zeros


class MLP(nn.Module):
    hidden: Sequence[int]
    out: int

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        for h in self.hidden:
            x = nn.relu(nn.Dense(h, kernel_init=KERNEL_INIT, bias_init=BIAS_INIT)(x))
        return nn.Dense(self.out, kernel_init=KERNEL_INIT, bias_init=BIAS_INIT)(x)


class Actor(nn.Module):
    """pi(o||g) -> action in [-1, 1]^action_size (tanh output)."""

    action_size: int
    hidden: Sequence[int] = (256, 256, 256)

    @nn.compact
    def __call__(self, obs_goal: jax.Array) -> jax.Array:
        return jnp.tanh(MLP(self.hidden, self.action_size)(obs_goal))


class GaussianActor(nn.Module):
    """SAC's policy head: o||g -> (mean, log_std) of a Gaussian over pre-tanh actions.
    One MLP with 2 x action_size outputs, so its first action_size output columns are a
    plain actor (`Actor`'s layout): the deterministic policy tanh(mean) exports as is."""

    action_size: int
    hidden: Sequence[int] = (256, 256, 256)

    @nn.compact
    def __call__(self, obs_goal: jax.Array) -> tuple[jax.Array, jax.Array]:
        out = MLP(self.hidden, 2 * self.action_size)(obs_goal)
        return out[..., : self.action_size], out[..., self.action_size :]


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
