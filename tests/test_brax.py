"""brax compatibility: brax's own training wrappers on the task, the NaN guard under a
wrapper that adds info keys, and brax's SAC pointed at Reach through `BraxFetchEnv`."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import env_for, keys

import envs

N = 2  # batch of the brax-wrapped program


@functools.cache
def _brax_wrapped():
    """Reach under brax's `wrap`: AutoResetWrapper(EpisodeWrapper(VmapWrapper(env)))."""
    from brax.envs.wrappers import training

    env = env_for("reach")
    wrapped = training.wrap(env, episode_length=env.episode_length)
    return wrapped, jax.jit(wrapped.reset), jax.jit(wrapped.step)


def test_brax_training_wrappers_run_on_the_task():
    env, reset, step = _brax_wrapped()
    s = reset(keys(N, seed=1))
    first_obs = jax.tree.map(np.asarray, s.info["first_obs"])
    a = jnp.tile(jnp.array([0.5, -0.3, 0.2, 0.0]), (N, 1))
    steps, dones, truncations = [], [], []
    for _ in range(env.episode_length + 1):
        s = step(s, a)
        steps.append(np.asarray(s.info["steps"]))
        dones.append(np.asarray(s.done))
        truncations.append(np.asarray(s.info["truncation"]))
        if len(steps) == env.episode_length:
            at_limit = s
    steps, dones, truncations = map(np.stack, (steps, dones, truncations))
    t = np.arange(1, env.episode_length + 1)
    # One count per step (not two), and done only at the limit, as a truncation.
    np.testing.assert_array_equal(steps[:-1], np.broadcast_to(t[:, None], (len(t), N)))
    np.testing.assert_array_equal(dones[:-1], (t[:, None] == t[-1]) * np.ones((1, N)))
    np.testing.assert_array_equal(truncations[:-1], dones[:-1])
    # brax's auto-reset restarts from the first state, and counts from 1 again.
    for k in first_obs:
        np.testing.assert_array_equal(np.asarray(at_limit.obs[k]), first_obs[k])
    np.testing.assert_array_equal(np.asarray(at_limit.data.time), 0.0)
    np.testing.assert_array_equal(steps[-1], 1)
    assert not dones[-1].any()


def test_nan_reset_keeps_the_wrapped_state_structure():
    """brax's EpisodeWrapper adds info keys; a NaN action in one env resets that env
    (counted) and keeps every key and the other env's episode."""
    _, reset, step = _brax_wrapped()
    s = step(reset(keys(N, seed=2)), jnp.zeros((N, 4)))
    action = jnp.zeros((N, 4)).at[0].set(jnp.nan)
    out = step(s, action)
    assert jax.tree.structure(out) == jax.tree.structure(s)
    assert {"steps", "truncation", "episode_metrics", "first_obs"} <= set(out.info)
    np.testing.assert_array_equal(out.metrics["nan_resets"], [1, 0])
    np.testing.assert_array_equal(out.info["nan_reset"], [1.0, 0.0])
    np.testing.assert_array_equal(out.done, [1.0, 0.0])
    np.testing.assert_array_equal(out.info["truncation"], [0.0, 0.0])  # a reset, not a time-out
    np.testing.assert_array_equal(out.info["steps"], np.asarray(s.info["steps"]) + 1)
    for x in jax.tree.leaves(out):
        if jnp.issubdtype(x.dtype, jnp.floating):
            assert np.isfinite(np.asarray(x)).all()
    healthy = step(s, jnp.zeros((N, 4)))
    np.testing.assert_array_equal(healthy.metrics["nan_resets"], [0, 0])
    # The env that did not fail carried on exactly as without the NaN next to it.
    np.testing.assert_array_equal(out.data.qpos[1], healthy.data.qpos[1])


@pytest.mark.heavy(seconds=49)
def test_brax_sac_trains_on_reach():
    from brax.training.agents.sac import train as sac

    env = envs.BraxFetchEnv(env_for("reach"))
    assert env.observation_size == env_for("reach").observation_dim + env_for("reach").goal_size
    progress = []
    make_policy, params, metrics = sac.train(
        env,
        num_timesteps=256,
        episode_length=env.episode_length,
        num_envs=2,
        num_eval_envs=2,
        batch_size=16,
        min_replay_size=32,
        max_devices_per_host=1,
        num_evals=1,
        seed=0,
        progress_fn=lambda step, m: progress.append(step),
    )
    assert progress and progress[-1] >= 256
    for leaf in jax.tree.leaves(params):
        assert np.isfinite(np.asarray(leaf)).all()
    for name, value in metrics.items():
        assert np.isfinite(np.asarray(value)).all(), name
    # Sparse reward: -1 or 0 for each of the 50 steps.
    assert -env.episode_length <= float(metrics["eval/episode_reward"]) <= 0.0
    assert float(metrics["eval/episode_nan_resets"]) == 0.0
    obs = env.reset(jax.random.PRNGKey(0)).obs
    action, _ = make_policy(params, deterministic=True)(obs, jax.random.PRNGKey(1))
    assert action.shape == (env.action_size,) and np.all(np.abs(np.asarray(action)) <= 1.0)
