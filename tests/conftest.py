"""Shared, compiled fixtures: MJX compiles take 10-40 s, so every test that can reuses
the same few programs (one set per task, fixed batch shapes)."""

from __future__ import annotations

import envs  # noqa: F401  (XLA flags and log level: before JAX loads)

# isort: split

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs import reference, scripted

TASKS = ("reach", "push", "pick_and_place")
N_SCRIPTED = 100  # batch of the scripted-controller program
N_REPLAY = 16  # batch of the open-loop replay program


@functools.cache
def env_for(task: str):
    return envs.make(task)


@functools.cache
def stock_for(task: str):
    return reference.make_stock(task)


@functools.cache
def programs(task: str) -> dict:
    """Jitted, vmapped programs for one task."""
    env = env_for(task)
    controller = scripted.CONTROLLERS[task]

    def scripted_episode(state):
        def body(s, _):
            s = env.step(s, controller(s.obs))
            return s, (s.obs, s.info["is_success"], s.metrics["nan_resets"])

        _, (obs, success, nans) = jax.lax.scan(body, state, None, length=env.episode_length)
        return obs, success, nans

    def replay(state, actions):
        def body(s, a):
            s = env.step(s, a)
            return s, (s.obs, s.reward, s.info["is_success"], s.metrics["nan_resets"])

        _, out = jax.lax.scan(body, state, actions)
        return out

    if env.config.has_object:
        reset_to = jax.vmap(env.reset_to)
    else:
        reset_to = jax.vmap(lambda k, g, _: env.reset_to(k, g))
    return {
        "reset": jax.jit(jax.vmap(env.reset)),
        "reset_to": jax.jit(reset_to),
        "scripted": jax.jit(jax.vmap(scripted_episode)),
        "replay": jax.jit(jax.vmap(replay)),
        "step": jax.jit(env.step),
        "one_step": jax.jit(jax.vmap(lambda obs, a: env.step(env.state_from_obs(obs), a).obs)),
        "from_obs": jax.jit(jax.vmap(env.state_from_obs)),
    }


def keys(n: int, seed: int = 0) -> jax.Array:
    return jax.random.split(jax.random.PRNGKey(seed), n)


def states_from_stock(task: str, episodes: list[dict]):
    """Our initial states with the goal and object position of stock episodes."""
    goals = jnp.asarray(np.stack([e["desired_goal"][0] for e in episodes]))
    if env_for(task).config.has_object:
        objs = jnp.asarray(np.stack([e["observation"][0, 3:5] for e in episodes]))
    else:
        objs = jnp.zeros((len(episodes), 2))
    return programs(task)["reset_to"](keys(len(episodes)), goals, objs)


@pytest.fixture(params=TASKS)
def task(request) -> str:
    return request.param


@pytest.fixture(scope="session")
def reach_run(tmp_path_factory):
    """One CLI-equivalent DDPG+HER run on Reach (400 episodes, 2 device workers when the
    host has them), with TensorBoard events and a progress_fn recording its calls,
    shared by the learning, logging, export and deployment tests: (result, out, calls)."""
    from sicm_jax import preset
    from sicm_jax.runner import run

    workers = 2 if len(jax.devices()) >= 2 else 1
    config = preset(
        "ddpg_her", env="reach", schedule="small", epochs=5, buffer_size=100_000, n_workers=workers
    )
    out = str(tmp_path_factory.mktemp("reach_run") / "ddpg_her")
    calls = []
    result = run(
        config,
        out,
        quiet=True,
        tensorboard=True,
        progress_fn=lambda episodes, row: calls.append((episodes, row)),
    )
    return result, out, calls


@pytest.fixture(scope="session")
def uninterrupted(tmp_path_factory):
    """The crash tests' reference run (crash_runs.ARGS), uninterrupted: (out, stdout)."""
    from crash_runs import run_cli

    out = str(tmp_path_factory.mktemp("crash") / "whole")
    res = run_cli(out)
    assert res.returncode == 0, res.stderr[-3000:]
    return out, res.stdout
