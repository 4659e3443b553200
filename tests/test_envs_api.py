"""The `envs` API: names, errors, sizes, purity, reward, time limit, auto-reset, NaN handling."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import env_for, keys, programs, reset_many, stock_for

import envs


def test_names_and_gym_aliases():
    assert envs.NAMES == ("reach", "push", "pick_and_place")
    for gym_id, name in envs.GYM_IDS.items():
        assert envs.canonical_name(gym_id) == name
        assert envs.default_config(gym_id) == envs.default_config(name)


def test_unknown_name_lists_valid_choices():
    with pytest.raises(ValueError) as err:
        envs.make("slide")
    for name in (*envs.NAMES, "FetchPush-v4"):
        assert name in str(err.value)


def test_unknown_override_is_rejected():
    with pytest.raises(TypeError, match="sim_dtt"):
        envs.make("reach", sim_dtt=0.01)


@pytest.mark.parametrize(
    "override", [{"sim_dt": 0.03}, {"sim_dt": -0.01}, {"episode_length": 0}, {"obj_range": 0.05}]
)
def test_bad_config_values_are_rejected(override):
    with pytest.raises(ValueError):
        dataclasses.replace(envs.default_config("push"), **override)


def test_sizes_match_gymnasium(task):
    env, stock = env_for(task), stock_for(task)
    space = stock.observation_space
    assert env.observation_dim == space["observation"].shape[0]
    # brax/mujoco_playground's form for dict observations: the dict of shapes.
    assert env.observation_size == {k: space[k].shape for k in space}
    shapes = jax.tree.map(lambda x: x.shape, jax.eval_shape(env.reset, jax.random.PRNGKey(0)).obs)
    assert shapes == env.observation_size
    assert env.goal_size == space["desired_goal"].shape[0]
    assert env.action_size == stock.action_space.shape[0]
    assert env.episode_length == stock.spec.max_episode_steps == 50
    assert env.config.n_substeps * env.config.sim_dt == pytest.approx(stock.unwrapped.dt)


def test_compute_reward_matches_numpy_and_gymnasium(task):
    env, stock = env_for(task), stock_for(task).unwrapped
    rng = np.random.default_rng(0)
    # Distances straddling the 5 cm threshold, in a (batch, time, 3) layout as HER uses.
    a = rng.uniform(1.0, 1.5, (8, 50, 3))
    b = a + rng.normal(size=a.shape) * rng.uniform(0.0, 0.06, (8, 50, 1))
    ours = np.asarray(jax.jit(env.compute_reward)(jnp.asarray(a), jnp.asarray(b)))
    brute = np.array(
        [
            [-1.0 if np.sqrt(((x - y) ** 2).sum()) > 0.05 else 0.0 for x, y in zip(ra, rb)]
            for ra, rb in zip(a, b)
        ]
    )
    np.testing.assert_array_equal(ours, brute)
    np.testing.assert_array_equal(ours, stock.compute_reward(a, b, {}))
    assert 0.2 < (ours == 0).mean() < 0.8  # both outcomes exercised
    assert ours.dtype == np.float32


@pytest.mark.heavy(seconds=14)
def test_reset_and_step_are_deterministic_and_pure():
    p = programs("push")
    s1 = reset_many("push", keys(4, seed=7))
    s2 = reset_many("push", keys(4, seed=7))
    s3 = reset_many("push", keys(4, seed=8))
    for x, y in zip(jax.tree.leaves(s1), jax.tree.leaves(s2)):
        np.testing.assert_array_equal(x, y)
    assert not np.allclose(s1.obs["desired_goal"], s3.obs["desired_goal"])
    one = jax.tree.map(lambda x: x[0], s1)
    a = jnp.array([0.3, -0.2, 0.1, 0.0])
    n1, n2 = p["step"](one, a), p["step"](one, a)
    for x, y in zip(jax.tree.leaves(n1), jax.tree.leaves(n2)):
        np.testing.assert_array_equal(x, y)
    # The input is untouched: time advanced one control step in the output only.
    assert float(one.data.time) == 0.0
    assert float(n1.data.time) == pytest.approx(env_for("push").config.ctrl_dt)


def test_episode_limit_truncates_and_autoreset_restarts():
    env = envs.AutoReset(envs.EpisodeLimit(env_for("reach")))
    assert env.episode_length == 50
    step = jax.jit(env.step)
    s = jax.jit(env.reset)(jax.random.PRNGKey(0))
    first_goal = np.asarray(s.obs["desired_goal"])
    dones, truncations, steps = [], [], []
    for _ in range(51):
        s = step(s, jnp.zeros(4))
        dones.append(float(s.done))
        truncations.append(float(s.info["truncation"]))
        steps.append(int(s.info["steps"]))
    assert dones[49] == 1.0 and sum(dones) == 1.0  # done exactly at step 50
    assert truncations == dones  # a time-out, not a terminal state
    assert steps[:49] == list(range(1, 50)) and steps[49] == 0  # one per step; restarted
    # After the reset the goal was resampled, the step counter restarted, and the
    # finished episode's last observation is kept for bootstrapping.
    assert int(s.info["steps"]) == 1
    assert not np.allclose(np.asarray(s.obs["desired_goal"]), first_goal)
    np.testing.assert_array_equal(
        np.asarray(s.info["final_obs"]["desired_goal"]), s.obs["desired_goal"]
    )


def test_non_finite_state_is_counted_and_reset():
    p = programs("push")
    s = jax.tree.map(lambda x: x[0], reset_many("push", keys(4)))
    broken = s.replace(data=s.data.replace(qvel=s.data.qvel.at[6].set(jnp.nan)))
    out = p["step"](broken, jnp.zeros(4))
    leaves = [np.asarray(x) for x in jax.tree.leaves(out) if jnp.issubdtype(x.dtype, jnp.floating)]
    assert all(np.isfinite(x).all() for x in leaves)
    assert int(out.metrics["nan_resets"]) == 1
    assert float(out.done) == 1.0 and float(out.info["nan_reset"]) == 1.0
    healthy = p["step"](s, jnp.zeros(4))
    assert int(healthy.metrics["nan_resets"]) == 0 and float(healthy.info["nan_reset"]) == 0.0


def test_reset_to_uses_given_goal_and_object():
    env = env_for("push")
    goal = jnp.array([1.3, 0.8, 0.42489222])
    s = jax.jit(env.reset_to)(jax.random.PRNGKey(0), goal, jnp.array([1.25, 0.7]))
    np.testing.assert_allclose(s.obs["desired_goal"], goal)
    np.testing.assert_allclose(s.obs["achieved_goal"][:2], [1.25, 0.7])
    with pytest.raises(ValueError, match="object_xy"):
        env.reset_to(jax.random.PRNGKey(0), goal)


def test_observation_layout_adds_up(task):
    env = env_for(task)
    assert sum(n for _, n in envs.OBSERVATION_LAYOUT[task]) == env.observation_dim
    assert envs.GOAL_SIZE == env.goal_size and envs.ACTION_SIZE == env.action_size
    assert envs.ACTION_SCALE == env.config.action_scale


def test_fingerprint_follows_the_physics_and_the_settings(tmp_path):
    """Runs record env.fingerprint() to refuse resuming on other physics: it must be the
    same for the same env in another process, and change with any model parameter
    (here one contact pair's impedance) and with any env setting (here sim_dt)."""
    import subprocess
    import sys

    push = envs.make("push")
    again = subprocess.run(
        [sys.executable, "-c", "import envs; print(envs.make('push').fingerprint())"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert again.returncode == 0, again.stderr[-2000:]
    assert again.stdout.strip() == push.fingerprint()
    assert envs.make("push", sim_dt=0.004).fingerprint() != push.fingerprint()
    assert envs.make("reach").fingerprint() != push.fingerprint()
    edited = envs.make("push")
    edited.mj_model.pair_solimp[-1, 0] -= 0.01  # the env's own model, as an edited XML
    assert edited.fingerprint() != push.fingerprint()
