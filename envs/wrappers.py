"""Wrappers over a `FetchEnv`-like object (anything with reset/step returning `State`)."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from envs.base import State


class AutoReset:
    """Start a new episode whenever `done` is set, as brax does.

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
