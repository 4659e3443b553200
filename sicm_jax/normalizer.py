"""Running mean/std normaliser for observations and goals, as in the original HER code:
statistics of every sample seen so far, std floored at `eps` (0.01), normalised values
clipped to +-`clip` (5). Raw observations are clipped to +-200 before that.

The running moments are merged batch by batch (Chan et al.'s parallel update) instead
of accumulating float32 sums of x and x^2, which lose the variance to cancellation
after millions of samples; workers' batches are combined exactly with one psum."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class NormState:
    count: jax.Array
    mean: jax.Array
    m2: jax.Array  # sum of squared deviations from the mean
    std: jax.Array


def init(size: int) -> NormState:
    z = jnp.zeros(size, jnp.float32)
    return NormState(
        count=jnp.zeros((), jnp.float32), mean=z, m2=z, std=jnp.ones(size, jnp.float32)
    )


def update(state: NormState, x: jax.Array, eps: float, axis_name: str | None = None) -> NormState:
    """Add the samples x [..., size]; with `axis_name`, those of all workers together."""
    x = x.reshape(-1, x.shape[-1]).astype(jnp.float32)
    d = x - state.mean  # centred on the running mean: small numbers, no cancellation
    n_b, s, ss = jnp.asarray(x.shape[0], jnp.float32), d.sum(0), (d * d).sum(0)
    if axis_name is not None:
        n_b, s, ss = jax.lax.psum((n_b, s, ss), axis_name)
    delta = s / n_b  # batch mean minus running mean
    m2_b = ss - n_b * delta**2
    n = state.count + n_b
    mean = state.mean + delta * n_b / n
    m2 = state.m2 + m2_b + delta**2 * state.count * n_b / n
    std = jnp.sqrt(jnp.maximum(eps**2, m2 / n))
    return NormState(count=n, mean=mean, m2=m2, std=std)


def normalize(state: NormState, x: jax.Array, clip: float) -> jax.Array:
    return jnp.clip((x - state.mean) / state.std, -clip, clip)
