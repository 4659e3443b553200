"""Wrappers over a `FetchEnv`-like object (anything with reset/step returning `State`).

The task has no time limit and no terminal states; as in mujoco_playground, the time
limit and auto-reset live here, outside it: `AutoReset(EpisodeLimit(env))` gives
FetchX-v4's 50-step episodes. brax's own `brax.envs.wrappers.training` wrappers
(`VmapWrapper`, `EpisodeWrapper`, `AutoResetWrapper`) also run on the task directly,
in place of these.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from envs.base import State


class EpisodeLimit:
    """The time limit, with brax's `EpisodeWrapper` semantics: `info["steps"]` counts the
    episode's steps; at `episode_length` (default: the task's) `done` is set and
    `info["truncation"]` is 1, unless the step was itself terminal (then 0)."""

    def __init__(self, env, episode_length: int | None = None):
        self.env = env
        self._limit = env.episode_length if episode_length is None else int(episode_length)
        if self._limit < 1:
            raise ValueError(f"episode_length must be >= 1, got {episode_length!r}")

    def __getattr__(self, name):
        return getattr(self.env, name)

    @property
    def episode_length(self) -> int:
        return self._limit

    def reset(self, key: jax.Array) -> State:
        state = self.env.reset(key)
        zero = jnp.zeros_like(state.done)
        steps = jnp.zeros(state.done.shape, jnp.int32)
        return state.replace(info={**state.info, "steps": steps, "truncation": zero})

    def step(self, state: State, action: jax.Array) -> State:
        stepped = self.env.step(state, action)
        steps = state.info["steps"] + 1
        at_limit = steps >= self._limit
        done = jnp.where(at_limit, jnp.ones_like(stepped.done), stepped.done)
        truncation = jnp.where(at_limit, 1 - stepped.done, jnp.zeros_like(stepped.done))
        info = {**stepped.info, "steps": steps, "truncation": truncation}
        return stepped.replace(done=done, info=info)


class AutoReset:
    """Start a new episode whenever `done` is set, as brax does. Put `EpisodeLimit`
    below it for episodes that end at a time limit.

    The returned state keeps the finishing step's reward, done and info flags, holds the
    new episode's observation, and stores the last observation of the finished episode
    in `info["final_obs"]` (needed to bootstrap from a truncated episode).
    """

    def __init__(self, env):
        self.env = env

    def __getattr__(self, name):
        return getattr(self.env, name)

    def _with_final_obs(self, state: State, final_obs) -> State:
        return state.replace(info={**state.info, "final_obs": final_obs})

    def reset(self, key: jax.Array) -> State:
        state = self.env.reset(key)
        return self._with_final_obs(state, state.obs)

    def step(self, state: State, action: jax.Array) -> State:
        info = {k: v for k, v in state.info.items() if k != "final_obs"}
        stepped = self.env.step(state.replace(info=info), action)
        rng, sub = jax.random.split(stepped.info["rng"])
        fresh = self.env.reset(sub)
        done = stepped.done > 0

        def pick(new, old):
            return jnp.where(done, new, old)

        restarted = stepped.replace(
            data=jax.tree.map(pick, fresh.data, stepped.data),
            obs=jax.tree.map(pick, fresh.obs, stepped.obs),
            info={
                **stepped.info,
                "steps": jnp.where(done, 0, stepped.info["steps"]),
                "rng": jnp.where(done, rng, stepped.info["rng"]),
            },
        )
        return self._with_final_obs(restarted, stepped.obs)
