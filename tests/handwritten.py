"""Hand-written references shared by the learner tests: a flax-layout MLP forward,
one Adam step in numpy, and a tiny random batch in the learners' batch layout."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


def mlp(p, x):
    """flax Dense layers: x @ kernel + bias, ReLU between."""
    layers = [p[f"Dense_{i}"] for i in range(len(p))]
    for layer in layers[:-1]:
        x = jnp.maximum(x @ layer["kernel"] + layer["bias"], 0.0)
    return x @ layers[-1]["kernel"] + layers[-1]["bias"]


def adam_step(param, grad, t=1, lr=1e-3, b1=0.9, b2=0.999, eps=1e-8):
    """Adam's step t from zero moments, written out."""
    m = (1 - b1) * grad
    v = (1 - b2) * grad**2
    return param - lr * (m / (1 - b1**t)) / (np.sqrt(v / (1 - b2**t)) + eps)


def adam_tree(params, grads, lr=1e-3):
    return jax.tree.map(lambda p, g: adam_step(np.asarray(p), np.asarray(g), lr=lr), params, grads)


def batch(obs_size: int, action_size: int, seed: int = 0, n: int = 64) -> dict:
    """Random normalised inputs, actions in [-1, 1], sparse -1/0 rewards, PER-like weights."""
    rng = np.random.default_rng(seed)
    return {
        "obs": jnp.asarray(rng.normal(size=(n, obs_size)), jnp.float32),
        "action": jnp.asarray(rng.uniform(-1, 1, (n, action_size)), jnp.float32),
        "reward": jnp.asarray(-(rng.uniform(size=n) < 0.7).astype(np.float32)),
        "next_obs": jnp.asarray(rng.normal(size=(n, obs_size)), jnp.float32),
        "weight": jnp.asarray(rng.uniform(0.2, 1.0, n), jnp.float32),
    }
