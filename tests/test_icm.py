"""S-ICM: reward formula and clipping against numpy, and where its gradients go."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from sicm_jax.icm import SICM
from sicm_jax.learners import DDPG

X, A = 7, 4


def _batch(seed=0, n=256, scale=1.0):
    rng = np.random.default_rng(seed)
    f = lambda *s: jnp.asarray(rng.normal(size=s) * scale, jnp.float32)  # noqa: E731
    return f(n, X), jnp.asarray(rng.uniform(-1, 1, (n, A)), jnp.float32), f(n, X)


def _numpy_forward(params, x, a):
    h = np.concatenate([x, a], -1)
    p = params["params"]["MLP_0"]
    h = np.maximum(h @ np.asarray(p["Dense_0"]["kernel"]) + np.asarray(p["Dense_0"]["bias"]), 0)
    return h @ np.asarray(p["Dense_1"]["kernel"]) + np.asarray(p["Dense_1"]["bias"])


def test_reward_is_clipped_half_squared_error():
    icm = SICM(X, A, eta=0.8, hidden=16)
    state = icm.init(jax.random.PRNGKey(0))
    x, a, x2 = _batch(scale=0.7)
    err = 0.5 * np.sum(
        (_numpy_forward(state.params, np.asarray(x), np.asarray(a)) - np.asarray(x2)) ** 2, -1
    )
    r = np.asarray(icm.intrinsic_reward(state.params, x, a, x2))
    np.testing.assert_allclose(r, np.clip(err, 0, 0.8), rtol=1e-5, atol=1e-6)
    assert (err > 0.8).any() and (err < 0.8).any()  # both sides of the clip exercised
    assert r.min() >= 0 and r.max() <= 0.8
    np.testing.assert_allclose(float(icm.loss(state.params, x, a, x2)), err.mean(), rtol=1e-5)


def test_eta_zero_gives_no_reward():
    icm = SICM(X, A, eta=0.0, hidden=16)
    state = icm.init(jax.random.PRNGKey(0))
    assert float(jnp.abs(icm.intrinsic_reward(state.params, *_batch())).max()) == 0.0


def test_intrinsic_reward_carries_no_gradient():
    icm = SICM(X, A, eta=10.0, hidden=16)
    state = icm.init(jax.random.PRNGKey(0))
    x, a, x2 = _batch()
    g_params = jax.grad(lambda p: icm.intrinsic_reward(p, x, a, x2).sum())(state.params)
    g_inputs = jax.grad(
        lambda xx, aa: icm.intrinsic_reward(state.params, xx, aa, x2).sum(), argnums=(0, 1)
    )(x, a)
    for g in [*jax.tree.leaves(g_params), *g_inputs]:
        assert float(jnp.abs(g).max()) == 0.0


def test_forward_loss_trains_only_the_forward_model_and_learns():
    icm = SICM(X, A, eta=0.8, hidden=32, lr=1e-2)
    ddpg = DDPG(X, A, hidden=(16, 16))
    s_icm, s_ddpg = icm.init(jax.random.PRNGKey(0)), ddpg.init(jax.random.PRNGKey(1))
    x, a, _ = _batch()
    x2 = jnp.tanh(x) + 0.1 * jnp.concatenate([a, a[:, :3]], -1)  # a learnable dynamics

    # The critic's loss with the intrinsic reward added has no gradient into F.
    def critic_loss_of_icm(icm_params):
        r = icm.intrinsic_reward(icm_params, x, a, x2)
        batch = {
            "obs": x,
            "action": a,
            "reward": r - 1.0,
            "next_obs": x2,
            "weight": jnp.ones(len(x)),
        }
        return ddpg.critic_loss(s_ddpg.critic, s_ddpg, batch)[0]

    for g in jax.tree.leaves(jax.grad(critic_loss_of_icm)(s_icm.params)):
        assert float(jnp.abs(g).max()) == 0.0
    update = jax.jit(icm.update)
    first = float(icm.loss(s_icm.params, x, a, x2))
    for _ in range(200):
        s_icm, m = update(s_icm, x, a, x2)
    assert float(m["forward_loss"]) < 0.2 * first


def test_the_reward_hook_adds_the_bonus_of_the_model_before_its_step():
    """The trainer's minibatch hook: S-ICM's adds r_i from the forward model as it was
    before this minibatch (numpy), then takes the model's step on the same batch; the
    hook without S-ICM returns the reward as it is and trains nothing."""
    from sicm_jax.icm import no_bonus

    icm = SICM(X, A, eta=0.8, hidden=16)
    state = icm.init(jax.random.PRNGKey(0))
    x, a, x2 = _batch(scale=0.7)
    reward = -jnp.asarray(np.random.default_rng(3).integers(0, 2, 256), jnp.float32)
    err = 0.5 * np.sum(
        (_numpy_forward(state.params, np.asarray(x), np.asarray(a)) - np.asarray(x2)) ** 2, -1
    )
    new, out, metrics, nan = icm.bonus(state, x, a, x2, reward)
    np.testing.assert_allclose(
        np.asarray(out), np.asarray(reward) + np.clip(err, 0, 0.8), rtol=1e-5, atol=1e-6
    )
    np.testing.assert_allclose(
        float(metrics["intrinsic_reward"]), np.clip(err, 0, 0.8).mean(), rtol=1e-5
    )
    np.testing.assert_allclose(float(metrics["forward_loss"]), err.mean(), rtol=1e-5)
    assert float(nan) == 0.0 and set(metrics) == {"intrinsic_reward", "forward_loss"}
    stepped, _ = icm.update(state, x, a, x2)  # the model's step is update's, on this batch
    for got, want in zip(jax.tree.leaves(new), jax.tree.leaves(stepped)):
        np.testing.assert_array_equal(np.asarray(got), np.asarray(want))
    assert float(icm.loss(new.params, x, a, x2)) < err.mean()

    assert no_bonus(None, x, a, x2, reward) == (None, reward, {}, 0.0)
