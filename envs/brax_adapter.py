"""A Fetch task as a `brax.envs.Env`, for brax's training agents.

    from brax.training.agents.sac import train as sac
    env = envs.BraxFetchEnv("reach")
    make_policy, params, metrics = sac.train(env, num_timesteps=..., episode_length=50)

brax's agents take flat vector observations: here `concat(observation, desired_goal)`
(the achieved goal is part of `observation` already). The MJX data is brax's
`pipeline_state`. brax's `wrap` (its `VmapWrapper`, `EpisodeWrapper`, `AutoResetWrapper`)
adds the time limit, as it does for brax's own envs; the task has none. brax is
imported only when this module is.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from brax.envs.base import Env
from brax.envs.base import State as BraxState

from envs.base import FetchEnv, State
from envs.registry import make


class BraxFetchEnv(Env):
    """`envs.make(name, **overrides)` (or a built `FetchEnv`) with brax's interface."""

    def __init__(self, env: str | FetchEnv = "reach", **overrides):
        if isinstance(env, str):
            env = make(env, **overrides)
        elif overrides:
            raise TypeError("overrides are only accepted with a task name")
        self.env = env

    def __getattr__(self, name):
        if name == "env":  # not yet set (e.g. during unpickling)
            raise AttributeError(name)
        return getattr(self.env, name)

    @property
    def observation_size(self) -> int:
        return self.env.observation_dim + self.env.goal_size

    @property
    def action_size(self) -> int:
        return self.env.action_size

    @property
    def backend(self) -> str:
        return "mjx"

    @property
    def dt(self) -> float:
        return self.env.config.ctrl_dt

    # brax's metrics are float per-step values that its wrappers sum over an episode, so
    # `nan_resets` here is this step's count (`info["nan_reset"]`), not the task's
    # running int count; the task is stepped from 0 and its count is not kept.
    def _to_brax(self, s: State) -> BraxState:
        obs = jnp.concatenate([s.obs["observation"], s.obs["desired_goal"]], axis=-1)
        return BraxState(
            pipeline_state=s.data,
            obs=obs,
            reward=s.reward,
            done=s.done,
            metrics={**s.metrics, "nan_resets": s.info["nan_reset"]},
            info=s.info,
        )

    def _from_brax(self, s: BraxState) -> State:
        goal = s.obs[..., self.env.observation_dim :]
        return State(
            data=s.pipeline_state,
            obs=self.env._observe(s.pipeline_state, goal),
            reward=s.reward,
            done=s.done,
            metrics={**s.metrics, "nan_resets": jnp.zeros(s.done.shape, jnp.int32)},
            info=s.info,
        )

    def reset(self, rng: jax.Array) -> BraxState:
        return self._to_brax(self.env.reset(rng))

    def step(self, state: BraxState, action: jax.Array) -> BraxState:
        return self._to_brax(self.env.step(self._from_brax(state), action))
