"""MJX versions of the Gymnasium-Robotics Fetch tasks: pure, jittable, vmappable.

    import envs, jax
    env = envs.make("push")
    state = jax.jit(env.reset)(jax.random.PRNGKey(0))
    state = jax.jit(env.step)(state, jax.numpy.zeros(env.action_size))

This package knows nothing of reinforcement learning; it must not import sicm_jax.
"""

from __future__ import annotations

import dataclasses

from envs import pick_and_place, push, reach
from envs import platform as _platform  # noqa: F401  (sets XLA flags before JAX starts)
from envs.base import FetchConfig, FetchEnv, State
from envs.wrappers import AutoReset

_REGISTRY: dict[str, FetchConfig] = {
    "reach": reach.DEFAULT_CONFIG,
    "push": push.DEFAULT_CONFIG,
    "pick_and_place": pick_and_place.DEFAULT_CONFIG,
}
GYM_IDS: dict[str, str] = {
    "FetchReach-v4": "reach",
    "FetchPush-v4": "push",
    "FetchPickAndPlace-v4": "pick_and_place",
}
NAMES: tuple[str, ...] = tuple(_REGISTRY)


def canonical_name(name: str) -> str:
    """'push', 'FetchPush-v4' -> 'push'; anything else is a ValueError naming the choices."""
    if name in _REGISTRY:
        return name
    if name in GYM_IDS:
        return GYM_IDS[name]
    valid = ", ".join([*NAMES, *GYM_IDS])
    raise ValueError(f"unknown environment {name!r}; valid names: {valid}")


def default_config(name: str) -> FetchConfig:
    return _REGISTRY[canonical_name(name)]


def make(name: str, **overrides) -> FetchEnv:
    """Build a task by name (or Gymnasium id), overriding any `FetchConfig` field."""
    config = default_config(name)
    fields = {f.name for f in dataclasses.fields(FetchConfig)}
    unknown = sorted(set(overrides) - fields)
    if unknown:
        raise TypeError(
            f"unknown option(s) {unknown} for envs.make({name!r}); valid: {sorted(fields)}"
        )
    return FetchEnv(dataclasses.replace(config, **overrides))


__all__ = [
    "AutoReset",
    "FetchConfig",
    "FetchEnv",
    "GYM_IDS",
    "NAMES",
    "State",
    "canonical_name",
    "default_config",
    "make",
]
