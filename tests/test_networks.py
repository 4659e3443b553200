"""Initialisation of the actor, critic and S-ICM forward model: Glorot-uniform kernels
and zero biases, as the original HER code's `nn` (tf.contrib.layers.xavier_initializer),
checked against the distribution itself: U(-b, b) with b = sqrt(6 / (fan_in + fan_out))."""

from __future__ import annotations

import jax
import numpy as np
from scipy import stats

from sicm_jax.icm import SICM
from sicm_jax.learners import DDPG

OBS_GOAL, ACTION = 28, 4  # Push: 25 + 3, and the 4-d action


def _dense_layers(params) -> list[dict]:
    layers = params["params"]["MLP_0"]
    return [layers[f"Dense_{i}"] for i in range(len(layers))]


def _check_glorot(layers: list[dict], fans: list[tuple[int, int]]):
    assert [tuple(d["kernel"].shape) for d in layers] == fans
    for d, (fan_in, fan_out) in zip(layers, fans):
        w = np.asarray(d["kernel"], np.float64).ravel()
        b = np.sqrt(6.0 / (fan_in + fan_out))
        assert np.abs(w).max() <= b
        ks = stats.kstest(w, stats.uniform(loc=-b, scale=2 * b).cdf)
        assert ks.pvalue > 1e-3, (fan_in, fan_out, ks)
        assert not np.asarray(d["bias"]).any()


def test_actor_and_critic_are_glorot_uniform_with_zero_biases():
    ddpg = DDPG(OBS_GOAL, ACTION)
    s = ddpg.init(jax.random.PRNGKey(0))
    _check_glorot(_dense_layers(s.actor), [(28, 256), (256, 256), (256, 256), (256, 4)])
    _check_glorot(_dense_layers(s.critic), [(32, 256), (256, 256), (256, 256), (256, 1)])
    # targets start as copies; actor and critic are drawn independently
    for a, b in zip(jax.tree.leaves(s.target_actor), jax.tree.leaves(s.actor)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    k_a = np.asarray(_dense_layers(s.actor)[1]["kernel"])
    k_c = np.asarray(_dense_layers(s.critic)[1]["kernel"])
    assert not np.array_equal(k_a, k_c)


def test_forward_model_is_glorot_uniform_with_zero_biases():
    sicm = SICM(OBS_GOAL, ACTION, eta=0.8)
    s = sicm.init(jax.random.PRNGKey(1))
    _check_glorot(_dense_layers(s.params), [(32, 256), (256, 28)])
