"""Task names and `make`. Pure Python until a task is built, so that importing `envs`
(and `sicm_jax.deploy`, which needs only the names) does not start JAX."""

from __future__ import annotations

import dataclasses
import importlib

NAMES: tuple[str, ...] = ("reach", "push", "pick_and_place")
GYM_IDS: dict[str, str] = {
    "FetchReach-v4": "reach",
    "FetchPush-v4": "push",
    "FetchPickAndPlace-v4": "pick_and_place",
}


# The observation vector, in order: (name, size). FetchX-v4's layout.
_OBJECT_LAYOUT = (
    ("grip_pos", 3),
    ("object_pos", 3),
    ("object_rel_pos", 3),
    ("gripper_state", 2),
    ("object_rot", 3),
    ("object_velp", 3),
    ("object_velr", 3),
    ("grip_velp", 3),
    ("gripper_vel", 2),
)
OBSERVATION_LAYOUT: dict[str, tuple[tuple[str, int], ...]] = {
    "reach": (("grip_pos", 3), ("gripper_state", 2), ("grip_velp", 3), ("gripper_vel", 2)),
    "push": _OBJECT_LAYOUT,
    "pick_and_place": _OBJECT_LAYOUT,
}
GOAL_SIZE = 3
ACTION_SIZE = 4
ACTION_SCALE = 0.05  # metres of mocap motion per unit action and step


def canonical_name(name: str) -> str:
    """'push', 'FetchPush-v4' -> 'push'; anything else is a ValueError naming the choices."""
    if name in NAMES:
        return name
    if name in GYM_IDS:
        return GYM_IDS[name]
    valid = ", ".join([*NAMES, *GYM_IDS])
    raise ValueError(f"unknown environment {name!r}; valid names: {valid}")


def gym_id(name: str) -> str:
    """'push' -> 'FetchPush-v4'."""
    name = canonical_name(name)
    return next(k for k, v in GYM_IDS.items() if v == name)


def default_config(name: str):
    """The task's default `FetchConfig` (one module per task, as in mujoco_playground)."""
    return importlib.import_module(f"envs.{canonical_name(name)}").DEFAULT_CONFIG


def make(name: str, **overrides):
    """Build a task by name (or Gymnasium id), overriding any `FetchConfig` field."""
    from envs.base import FetchConfig, FetchEnv

    config = default_config(name)
    fields = {f.name for f in dataclasses.fields(FetchConfig)}
    unknown = sorted(set(overrides) - fields)
    if unknown:
        raise TypeError(
            f"unknown option(s) {unknown} for envs.make({name!r}); valid: {sorted(fields)}"
        )
    return FetchEnv(dataclasses.replace(config, **overrides))
