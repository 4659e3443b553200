"""One DDPG update on a tiny network against a hand-written computation of the same
losses (own MLP forward, jax.grad, Adam written out in numpy)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from handwritten import adam_step, batch, mlp

from sicm_jax.learners import DDPG

X, A, H = 5, 2, (8, 8)
GAMMA, LR, L2 = 0.98, 1e-3, 1.0


def actor(p, x):
    return jnp.tanh(mlp(p["params"]["MLP_0"], x))


def critic(p, x, a):
    return mlp(p["params"]["MLP_0"], jnp.concatenate([x, a], -1))[:, 0]


def _batch(seed=0, n=64):
    return batch(X, A, seed, n)


def test_one_update_matches_hand_written_losses_and_adam():
    ddpg = DDPG(X, A, hidden=H, gamma=GAMMA, actor_lr=LR, critic_lr=LR, action_l2=L2)
    s = ddpg.init(jax.random.PRNGKey(0))
    # Targets that differ from the online nets, so the target path is exercised.
    s = s.replace(
        target_critic=jax.tree.map(lambda x: x * 0.9, s.critic),
        target_actor=jax.tree.map(lambda x: -x, s.actor),
    )
    b = _batch()

    y = b["reward"] + GAMMA * critic(
        s.target_critic, b["next_obs"], actor(s.target_actor, b["next_obs"])
    )
    y = jnp.clip(y, -1 / (1 - GAMMA), 0.0)

    def ref_critic_loss(cp):
        return jnp.mean(b["weight"] * (y - critic(cp, b["obs"], b["action"])) ** 2)

    def ref_actor_loss(ap):
        pi = actor(ap, b["obs"])
        return -jnp.mean(critic(s.critic, b["obs"], pi)) + L2 * jnp.mean(pi**2)

    gc, ga = jax.grad(ref_critic_loss)(s.critic), jax.grad(ref_actor_loss)(s.actor)
    want_c = jax.tree.map(lambda p, g: adam_step(np.asarray(p), np.asarray(g)), s.critic, gc)
    want_a = jax.tree.map(lambda p, g: adam_step(np.asarray(p), np.asarray(g)), s.actor, ga)

    new, metrics, td = jax.jit(ddpg.update)(s, b)
    for got, want in ((new.critic, want_c), (new.actor, want_a)):
        for g, w in zip(jax.tree.leaves(got), jax.tree.leaves(want)):
            np.testing.assert_allclose(np.asarray(g), w, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(
        float(metrics["critic_loss"]), float(ref_critic_loss(s.critic)), rtol=1e-5
    )
    np.testing.assert_allclose(
        float(metrics["actor_loss"]), float(ref_actor_loss(s.actor)), rtol=1e-5
    )
    np.testing.assert_allclose(
        np.asarray(td),
        np.abs(np.asarray(y - critic(s.critic, b["obs"], b["action"]))),
        rtol=1e-5,
        atol=1e-6,
    )
    # Targets move only in end_cycle: target <- 0.95 target + 0.05 online.
    assert all(
        np.array_equal(a, b_)
        for a, b_ in zip(jax.tree.leaves(new.target_critic), jax.tree.leaves(s.target_critic))
    )
    mixed = ddpg.end_cycle(new)
    for t, t0, o in zip(
        jax.tree.leaves(mixed.target_actor),
        jax.tree.leaves(s.target_actor),
        jax.tree.leaves(new.actor),
    ):
        np.testing.assert_allclose(
            np.asarray(t), 0.95 * np.asarray(t0) + 0.05 * np.asarray(o), rtol=1e-6, atol=1e-7
        )


def test_target_is_clipped_to_the_return_range():
    ddpg = DDPG(X, A, hidden=H, gamma=GAMMA)
    s = ddpg.init(jax.random.PRNGKey(0))
    b = _batch()
    big = jax.tree.map(lambda x: x * 50.0, s.target_critic)
    for scale in (big, jax.tree.map(lambda x: -x, big)):
        y = np.asarray(
            ddpg.target_q(s.replace(target_critic=scale), {**b, "reward": b["reward"] + 1.0})
        )
        assert y.max() <= 0.0 and y.min() >= -50.0


def test_upper_return_clip_is_configurable():
    """target = clip(r + gamma Q'(s', pi'(s')), -1/(1-gamma), clip_upper), written out with
    the hand-made networks above; 0 (the original's clip_pos_returns) cuts a positive
    intrinsic bonus wherever the extrinsic reward is 0, eta/(1-gamma) and inf keep it."""
    b = _batch()
    rng = np.random.default_rng(3)
    bonus = jnp.asarray(rng.uniform(0.0, 0.8, b["reward"].shape), jnp.float32)  # S-ICM r_i
    batch = {**b, "reward": b["reward"] + bonus}
    for upper in (0.0, 0.8 / (1 - GAMMA), np.inf):
        ddpg = DDPG(X, A, hidden=H, gamma=GAMMA, clip_upper=upper)
        s = ddpg.init(jax.random.PRNGKey(0))
        # a target critic scaled so that r + gamma Q' spans both clips
        s = s.replace(target_critic=jax.tree.map(lambda x: x * 3.0, s.target_critic))
        raw = np.asarray(batch["reward"]) + GAMMA * np.asarray(
            critic(s.target_critic, b["next_obs"], actor(s.target_actor, b["next_obs"]))
        )
        got = np.asarray(jax.jit(ddpg.target_q)(s, batch))
        np.testing.assert_allclose(got, np.clip(raw, -1 / (1 - GAMMA), upper), rtol=1e-5, atol=1e-6)
        if upper == 0.0:
            assert got.max() <= 0.0
        else:
            assert got.max() > 0.0  # the bonus survives where the extrinsic reward is 0
    with pytest.raises(ValueError, match="clip_upper"):
        DDPG(X, A, hidden=H, clip_upper=-1.0)


def test_non_finite_batch_is_skipped_and_counted():
    ddpg = DDPG(X, A, hidden=H)
    s = ddpg.init(jax.random.PRNGKey(0))
    b = _batch()
    b["reward"] = b["reward"].at[3].set(jnp.nan)
    new, metrics, _ = jax.jit(ddpg.update)(s, b)
    assert float(metrics["nan_updates"]) == 1.0  # critic skipped, actor unaffected
    for a, b_ in zip(jax.tree.leaves(new.critic), jax.tree.leaves(s.critic)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b_))


def test_exploration_noise_and_random_actions():
    x = jnp.zeros((20000, X))
    key = jax.random.PRNGKey(1)
    # Only Gaussian noise: pi + N(0, 0.2), clipped.
    gauss = DDPG(X, A, hidden=H, noise_eps=0.2, random_eps=0.0)
    s = gauss.init(jax.random.PRNGKey(0))
    greedy = np.asarray(gauss.act(s, x))
    a = np.asarray(jax.jit(gauss.explore)(s, x, key))
    assert a.min() >= -1 and a.max() <= 1
    np.testing.assert_allclose((a - greedy).std(), 0.2, rtol=0.03)
    np.testing.assert_allclose((a - greedy).mean(), 0.0, atol=0.01)
    # Only random actions: with probability 0.3 the whole action is uniform in [-1, 1].
    rand = DDPG(X, A, hidden=H, noise_eps=0.0, random_eps=0.3)
    a = np.asarray(jax.jit(rand.explore)(s, x, key))
    replaced = ~np.isclose(a, greedy).all(axis=1)
    np.testing.assert_allclose(replaced.mean(), 0.3, atol=0.015)
    u = a[replaced].ravel()
    assert u.min() >= -1 and u.max() <= 1 and abs(u.mean()) < 0.02
    np.testing.assert_allclose(u.std(), 1 / np.sqrt(3), rtol=0.03)  # uniform on [-1, 1]
