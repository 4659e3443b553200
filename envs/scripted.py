"""Hand-written feedback controllers for Reach, Push and PickAndPlace.

They read only the observation dict, so the same function drives our MJX envs (vmapped,
jitted) and Gymnasium-Robotics' FetchX-v4 (one numpy observation at a time). The parity
tests compare their success rates in both: a check that the physics is faithful where
manipulation depends on it. Also handy as demonstrations and as a smoke test.
"""

from __future__ import annotations

import jax.numpy as jnp

GAIN = 20.0  # action per metre of position error (5 cm error -> full action)
BLOCK_HALF = 0.025
FINGER_REACH = 0.0185  # grip site to the bottom of the fingers


def _move(target: jnp.ndarray, grip: jnp.ndarray, gripper: float | jnp.ndarray) -> jnp.ndarray:
    delta = jnp.clip((target - grip) * GAIN, -1.0, 1.0)
    return jnp.concatenate([delta, jnp.reshape(jnp.asarray(gripper, delta.dtype), (1,))])


def reach(obs: dict) -> jnp.ndarray:
    grip = obs["observation"][:3]
    return _move(obs["desired_goal"], grip, 0.0)


def push(obs: dict) -> jnp.ndarray:
    """Fly to a spot behind the block, descend, then push it towards the goal, slowing
    down as it gets close and holding still once it is there."""
    o = obs["observation"]
    grip, block, goal = o[:3], o[3:6], obs["desired_goal"]
    to_goal = goal[:2] - block[:2]
    dist = jnp.linalg.norm(to_goal)
    u = to_goal / jnp.maximum(dist, 1e-6)
    rel = grip[:2] - block[:2]
    along = rel @ u
    off_line = rel - along * u
    behind_xy = block[:2] - u * 0.07
    low_z = block[2] - 0.008
    high_z = block[2] + BLOCK_HALF + FINGER_REACH + 0.03
    low = grip[2] < block[2] + 0.02
    aligned = (along < -0.03) & (jnp.linalg.norm(off_line) < 0.015) & low
    near_behind = jnp.linalg.norm(grip[:2] - behind_xy) < 0.015
    approach_z = jnp.where(near_behind, low_z, high_z)
    # Near the block, climb before moving sideways so the fingers clear it.
    must_climb = ~near_behind & (grip[2] < high_z - 0.015) & (jnp.linalg.norm(rel) < 0.09)
    approach_xy = jnp.where(must_climb, grip[:2], behind_xy)
    approach = _move(jnp.concatenate([approach_xy, approach_z[None]]), grip, 0.0)
    speed = jnp.clip(6.0 * dist, 0.15, 1.0)
    push_xy = jnp.clip(u * speed - off_line * GAIN, -1.0, 1.0)
    push_z = jnp.clip((low_z - grip[2]) * GAIN, -1.0, 1.0)
    pushing = jnp.concatenate([push_xy, push_z[None], jnp.zeros(1, push_xy.dtype)])
    act = jnp.where(aligned, pushing, approach)
    return jnp.where(dist < 0.02, jnp.zeros_like(act), act)


def pick_and_place(obs: dict) -> jnp.ndarray:
    """Hover above the block with open fingers, descend, close, then carry to the goal."""
    o = obs["observation"]
    grip, block, goal = o[:3], o[3:6], obs["desired_goal"]
    opening = o[9] + o[10]
    xy_err = jnp.linalg.norm(grip[:2] - block[:2])
    z_err = jnp.abs(grip[2] - block[2])
    between = (xy_err < 0.012) & (z_err < 0.012)
    closed_on_block = between & (opening < 2 * BLOCK_HALF + 0.004)
    above = jnp.concatenate([block[:2], (block[2] + 0.08)[None]])
    descend = block
    target = jnp.where(xy_err < 0.01, descend, above)
    act_approach = _move(target, grip, 1.0)
    act_close = _move(grip, grip, -1.0)
    act_carry = _move(goal, grip, -1.0)
    return jnp.where(closed_on_block, act_carry, jnp.where(between, act_close, act_approach))


CONTROLLERS = {"reach": reach, "push": push, "pick_and_place": pick_and_place}
