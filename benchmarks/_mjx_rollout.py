"""Closed-loop episodes of an exported policy in our MJX env, replaying FetchX-v4's
initial conditions: what transfer.py and failure_modes.py share. Episode i starts where
FetchX-v4 does after `reset(seed=seed + i)` (its goal and block position, through
`reset_to`), so an episode in either simulator is paired with the same episode in the
other. The policy runs through `sicm_jax.deploy.Policy` (numpy), all episodes batched."""

from __future__ import annotations

import functools

import numpy as np

import envs
from envs.reference import make_gym
from sicm_jax.deploy import Policy


def initial_conditions(env_id: str, episodes: int, seed: int) -> list[dict]:
    """FetchX-v4's first observation of each episode (reset with seed `seed + i`)."""
    stock = make_gym(env_id)
    out = [stock.reset(seed=seed + i)[0] for i in range(episodes)]
    stock.close()
    return out


@functools.cache
def _programs(task: str):
    """The env and its batched reset_to and step, compiled once per task and process
    (transfer.py and failure_modes.py in one process share them)."""
    import jax  # here: a bad flag or policy file costs no JAX start-up

    env = envs.make(task)
    if env.config.has_object:
        reset = jax.jit(jax.vmap(env.reset_to))
    else:
        reset = jax.jit(jax.vmap(lambda k, g, _: env.reset_to(k, g)))
    return env, reset, jax.jit(jax.vmap(env.step))


def rollouts(policy: Policy, task: str, first: list[dict]) -> dict[str, np.ndarray]:
    """The episodes in MJX: each one's success [E], its observations [E, steps + 1,
    obs] (the reset's first) and achieved goals [E, steps + 1, 3], and the goals [E, 3]."""
    import jax
    import jax.numpy as jnp

    env, reset, step = _programs(task)
    goals = jnp.asarray(np.stack([o["desired_goal"] for o in first]), jnp.float32)
    if env.config.has_object:
        objs = jnp.asarray(np.stack([o["observation"][3:5] for o in first]), jnp.float32)
    else:
        objs = jnp.zeros((len(first), 2))
    state = reset(jax.random.split(jax.random.PRNGKey(0), len(first)), goals, objs)
    observations, achieved = [], []
    for _ in range(env.episode_length):
        obs = jax.device_get(state.obs)
        observations.append(obs["observation"])
        achieved.append(obs["achieved_goal"])
        state = step(state, jnp.asarray(policy(obs["observation"], obs["desired_goal"])))
    obs = jax.device_get(state.obs)
    observations.append(obs["observation"])
    achieved.append(obs["achieved_goal"])
    return {
        "success": np.asarray(state.info["is_success"], np.float64),
        "observation": np.stack(observations, axis=1).astype(np.float64),
        "achieved_goal": np.stack(achieved, axis=1).astype(np.float64),
        "desired_goal": np.asarray(obs["desired_goal"], np.float64),
    }
