"""MJX versions of the Gymnasium-Robotics Fetch tasks: pure, jittable, vmappable.

    import envs, jax
    env = envs.make("push")
    state = jax.jit(env.reset)(jax.random.PRNGKey(0))
    state = jax.jit(env.step)(state, jax.numpy.zeros(env.action_size))

This package knows nothing of reinforcement learning; it must not import sicm_jax.
Importing it sets the XLA flags MJX needs (envs/platform.py) and does not start JAX;
the classes below load on first use.
"""

from __future__ import annotations

import importlib

from envs import platform as _platform  # noqa: F401  (XLA flags before JAX starts)
from envs.registry import (
    ACTION_SCALE,
    ACTION_SIZE,
    GOAL_SIZE,
    GYM_IDS,
    NAMES,
    OBSERVATION_LAYOUT,
    canonical_name,
    default_config,
    gym_id,
    make,
)

_LAZY = {
    "FetchConfig": "envs.task_config",
    "FetchEnv": "envs.base",
    "State": "envs.base",
    "AutoReset": "envs.wrappers",
    "EpisodeLimit": "envs.wrappers",
    "BraxFetchEnv": "envs.brax_adapter",
}


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'envs' has no attribute {name!r}")


__all__ = [
    "ACTION_SCALE",
    "ACTION_SIZE",
    "GOAL_SIZE",
    "OBSERVATION_LAYOUT",
    "AutoReset",
    "BraxFetchEnv",
    "EpisodeLimit",
    "FetchConfig",
    "FetchEnv",
    "GYM_IDS",
    "NAMES",
    "State",
    "canonical_name",
    "default_config",
    "gym_id",
    "make",
]
