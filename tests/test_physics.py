"""Physics good enough to manipulate: blocks rest, slide when pushed, stay grasped when
lifted, and nothing passes through the table. Properties that must hold whatever the
tuning, checked on many episodes."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from conftest import N_REPLAY, N_SCRIPTED, env_for, keys, programs, stock_for

from envs import reference

TABLE_TOP = 0.4
FINGER_REACH = 0.0185  # grip site to the fingertips


def _constant_actions(a, n=N_REPLAY):
    return jnp.broadcast_to(jnp.asarray(a, jnp.float32), (n, 50, 4))


def test_block_at_rest_stays_put():
    for task in ("push", "pick_and_place"):
        p, h = programs(task), env_for(task).config.height_offset
        start = p["reset"](keys(N_REPLAY, seed=21))
        obs, *_, nans = p["replay"](start, _constant_actions([0, 0, 0, 0]))
        block = np.asarray(obs["achieved_goal"])
        drift = np.linalg.norm(
            block[:, :, :2] - np.asarray(start.obs["achieved_goal"])[:, None, :2], axis=-1
        )
        assert drift.max() < 1e-3, drift.max()
        assert np.all(block[:, :, 2] > h - 1e-3) and np.all(block[:, :, 2] < h + 5e-4)
        assert int(np.asarray(nans).sum()) == 0


def test_fingers_do_not_pass_through_the_table():
    for task in ("reach", "push"):
        obs, *_ = programs(task)["replay"](
            programs(task)["reset"](keys(N_REPLAY)), _constant_actions([0, 0, -1, 0])
        )
        grip_z = np.asarray(obs["observation"])[:, :, 2]
        assert grip_z.min() > TABLE_TOP + FINGER_REACH - 4e-3, grip_z.min()
        assert grip_z[:, -1].max() < TABLE_TOP + FINGER_REACH + 3e-3  # it did reach the table


# Closed fingers pressed down on the block with the weld's full force, then lifted.
PRESS = np.array([[0, 0, -1, -1.0]] * 30 + [[0, 0, 1, -1.0]] * 20, np.float32)


def _stock_press_on_block() -> np.ndarray:
    """FetchX-v4 with the block right under the gripper, pressed on, then released."""
    env = stock_for("pick_and_place")
    obs, _ = env.reset(seed=0)
    reference.place_object(env, obs["observation"][:2])
    return np.array([env.step(a)[0]["achieved_goal"][2] for a in PRESS])


def test_block_pressed_from_above_does_not_tunnel():
    """The weld drives the fingers down with the whole arm's force. In FetchX-v4 that
    squeezes the block ~4.7 cm into the table until it pops out sideways (after ~10
    steps); ours holds it squeezed while pressed, up to 1 cm deeper (envs/README.md,
    "table top"). Both must never let it through the table and must put it back on the
    surface once the fingers lift."""
    env, p = env_for("pick_and_place"), programs("pick_and_place")
    grip0 = np.array(env.config.init_grip_pos)
    goals = jnp.broadcast_to(jnp.asarray(grip0), (N_REPLAY, 3))
    under_gripper = jnp.broadcast_to(jnp.asarray(grip0[:2]), (N_REPLAY, 2))
    start = p["reset_to"](keys(N_REPLAY), goals, under_gripper)
    obs, *_ = p["replay"](start, jnp.broadcast_to(jnp.asarray(PRESS), (N_REPLAY, 50, 4)))
    block_z = np.asarray(obs["achieved_goal"])[:, :, 2]
    stock_z = _stock_press_on_block()
    h = env.config.height_offset
    assert stock_z.min() < h - 0.03 and block_z.min() < h - 0.03  # really squeezed
    assert block_z.min() > stock_z.min() - 0.01, (block_z.min(), stock_z.min())
    assert block_z.min() > TABLE_TOP - 0.05  # the centre never gets near the underside
    np.testing.assert_allclose(block_z[:, -1], h, atol=2e-3)
    np.testing.assert_allclose(stock_z[-1], h, atol=2e-3)


def test_grasped_block_is_lifted_and_stays_grasped():
    env, p = env_for("pick_and_place"), programs("pick_and_place")
    start = p["reset"](keys(N_SCRIPTED, seed=5))
    block0 = start.obs["achieved_goal"]
    # Goals straight above the block: grasp, then lift 0.25 m and hold there.
    lifted = p["reset_to"](
        keys(N_SCRIPTED, seed=6), block0 + jnp.array([0.0, 0.0, 0.25]), block0[:, :2]
    )
    obs, success, nans = p["scripted"](lifted)
    o = np.asarray(obs["observation"])
    block_z, grip_to_block = o[:, :, 5], np.linalg.norm(o[:, :, 6:9], axis=-1)
    assert int(np.asarray(nans).sum()) == 0
    up = block_z[:, -1] > env.config.height_offset + 0.2
    assert up.mean() >= 0.9, up.mean()
    held = (grip_to_block[:, -15:] < 0.02).all(axis=1)  # still between the fingers
    assert held[up].mean() >= 0.95
    assert np.asarray(success)[:, -1].mean() >= 0.9


def test_pushed_block_slides_on_the_table():
    env, p = env_for("push"), programs("push")
    start = p["reset"](keys(N_SCRIPTED, seed=11))
    obs, success, _ = p["scripted"](start)
    block = np.asarray(obs["achieved_goal"])
    b0 = np.asarray(start.obs["achieved_goal"])
    far = np.linalg.norm(np.asarray(start.obs["desired_goal"])[:, :2] - b0[:, :2], axis=-1) > 0.1
    moved = np.linalg.norm(block[:, -1, :2] - b0[:, :2], axis=-1)
    assert np.all(moved[far] > 0.05)
    # Pushed, not thrown: the block stays on the table surface while it moves.
    assert (block[:, :, 2].max(axis=1) < env.config.height_offset + 0.02).mean() >= 0.95
    assert np.asarray(success)[:, -1].mean() >= 0.9
