"""Our MJX Fetch envs against Gymnasium-Robotics' FetchX-v4 itself, and the physics
properties manipulation needs (the section at the end)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import jax.numpy as jnp
import numpy as np
import pytest
from conftest import (
    N_REPLAY,
    N_SCRIPTED,
    env_for,
    keys,
    programs,
    reset_many,
    states_from_stock,
    stock_for,
)
from scipy import stats

from envs import parity, reference, scripted

# Gripper-trajectory tolerances in metres. Our gripper has no arm behind it, so the
# arm's configuration-dependent drag and cross-axis coupling are only approximated
# (envs/README.md states the values achieved). One step from the same state:
ONE_STEP_MEAN, ONE_STEP_P99, ONE_STEP_MAX = 0.0025, 0.006, 0.008
# 50 steps replayed open loop from the same start (errors accumulate, nothing corrects):
OPEN_LOOP_MEDIAN_EPISODE_MEAN, OPEN_LOOP_MAX = 0.004, 0.030


def test_observation_keys_and_shapes(task):
    ours = jax_tree_to_numpy(reset_many(task, keys(2)).obs)
    theirs, _ = stock_for(task).reset(seed=0)
    assert sorted(ours) == sorted(theirs)
    for k in theirs:
        assert ours[k].shape[1:] == theirs[k].shape, k
        assert ours[k].dtype == np.float32  # JAX default; float64 under x64 (next test)


def test_observation_dtypes_identical_under_x64():
    """With jax_enable_x64 the observations are float64, exactly FetchX-v4's dtypes."""
    code = (
        "import json, jax, envs, numpy as np\n"
        "from envs import reference\n"
        "out = {}\n"
        "for t in envs.NAMES:\n"
        "    o = envs.make(t).reset(jax.random.PRNGKey(0)).obs\n"
        "    s, _ = reference.make_stock(t).reset(seed=0)\n"
        "    out[t] = [[k, str(np.asarray(o[k]).dtype), str(s[k].dtype)] for k in sorted(s)]\n"
        "print('RESULT' + json.dumps(out))\n"
    )
    env = {**os.environ, "JAX_ENABLE_X64": "1"}
    res = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=600
    )
    assert res.returncode == 0, res.stderr[-2000:]
    line = [ln for ln in res.stdout.splitlines() if ln.startswith("RESULT")][0]
    for task, rows in json.loads(line[len("RESULT") :]).items():
        for key, ours, theirs in rows:
            assert ours == theirs == "float64", (task, key, ours, theirs)


def test_initial_gripper_within_1mm(task):
    ours = np.asarray(reset_many(task, keys(8)).obs["observation"])
    stock = stock_for(task)
    for seed in range(4):
        theirs, _ = stock.reset(seed=seed)
        np.testing.assert_allclose(
            ours[:, :3], np.broadcast_to(theirs["observation"][:3], (8, 3)), atol=1e-3
        )
    finger = slice(3, 5) if task == "reach" else slice(9, 11)
    np.testing.assert_allclose(
        ours[:, finger], np.broadcast_to(theirs["observation"][finger], (8, 2)), atol=1e-3
    )


def test_first_observation_matches_gymnasium(task):
    """The whole first observation, velocities included: FetchX-v4 restores on every
    reset the qvel it saved after settling the arm (Push's gripper still moves ~7.5 cm/s),
    and our reset, given the same goal and object position, reproduces it."""
    stock = stock_for(task)
    first = [stock.reset(seed=20_000 + i)[0] for i in range(N_REPLAY)]
    ours = states_from_stock(task, [{k: v[None] for k, v in o.items()} for o in first])
    ours = np.asarray(ours.obs["observation"], np.float64)
    theirs = np.stack([o["observation"] for o in first])
    velocities = slice(5, 10) if task == "reach" else slice(14, 25)
    # Per-step velocities to 0.1 um (float32 rounding is ~1e-8 here); the pose to 1 mm.
    np.testing.assert_allclose(ours[:, velocities], theirs[:, velocities], rtol=0, atol=1e-7)
    np.testing.assert_allclose(ours, theirs, rtol=0, atol=1e-3)
    assert np.abs(theirs[:, velocities]).max() > 1e-5  # the stock's velocities are not 0


def _stock_resets(task: str, n: int) -> dict[str, np.ndarray]:
    env = stock_for(task)
    obs = [env.reset(seed=10_000 + i)[0] for i in range(n)]
    return {k: np.stack([o[k] for o in obs]) for k in obs[0]}


def test_goal_and_object_sampling_match_gymnasium(task):
    """Two-sample KS tests per coordinate, bounds, and PickAndPlace's in-air fraction."""
    env = env_for(task)
    ours = jax_tree_to_numpy(reset_many(task, keys(2000, seed=3)).obs)
    theirs = _stock_resets(task, 600)
    center = np.array(env.config.goal_center)
    for name, ours_x, theirs_x in _sampled_quantities(task, ours, theirs):
        for c in range(ours_x.shape[1]):
            if np.ptp(theirs_x[:, c]) == 0:  # a constant, e.g. table height
                np.testing.assert_allclose(ours_x[:, c], theirs_x[0, c], atol=1e-6)
                continue
            # Rounded to 1 um so that float32 and float64 copies of the table height tie.
            p = stats.ks_2samp(
                np.round(ours_x[:, c].astype(np.float64), 6), np.round(theirs_x[:, c], 6)
            ).pvalue
            assert p > 1e-3, f"{task} {name}[{c}]: KS p={p:.2g}"
    goal = ours["desired_goal"]
    assert np.all(np.abs(goal[:, :2] - center[:2]) <= env.config.target_range + 1e-6)
    if env.config.has_object:
        obj = ours["achieved_goal"]
        d = np.linalg.norm(obj[:, :2] - center[:2], axis=1)
        assert d.min() >= env.config.object_min_distance - 1e-6
        assert np.all(np.abs(obj[:, :2] - center[:2]) <= env.config.obj_range + 1e-6)
    if task == "pick_and_place":
        in_air = goal[:, 2] > env.config.height_offset + 1e-6
        assert stats.binomtest(int(in_air.sum()), len(in_air), 0.5).pvalue > 1e-3
        assert goal[:, 2].max() <= env.config.height_offset + env.config.air_goal_height + 1e-6


def _sampled_quantities(task, ours, theirs):
    yield "desired_goal", ours["desired_goal"], theirs["desired_goal"]
    if task != "reach":
        yield "object_xy", ours["achieved_goal"][:, :2], theirs["achieved_goal"][:, :2]


@pytest.fixture(scope="module")
def replay_episodes():
    cache = {}

    def get(task):
        if task not in cache:
            stock = stock_for(task)
            pols = reference.replay_policies(5, N_REPLAY)
            cache[task] = [reference.rollout(stock, 500 + i, pol) for i, pol in enumerate(pols)]
        return cache[task]

    return get


@pytest.mark.heavy(seconds=26)
def test_one_step_gripper_motion_matches_gymnasium(task, replay_episodes):
    """From every state of FetchX-v4 episodes, one step of ours with the same action
    lands the grip site within ONE_STEP_* of where FetchX-v4 put it."""
    episodes = replay_episodes(task)
    obs = {
        k: np.concatenate([e[k][:-1] for e in episodes]).astype(np.float32)
        for k in ("observation", "achieved_goal", "desired_goal")
    }
    actions = np.concatenate([e["actions"] for e in episodes])
    theirs = np.concatenate([e["observation"][1:, :3] for e in episodes])
    ours = np.asarray(programs(task)["one_step"](obs, actions)["observation"][:, :3])
    err = np.linalg.norm(ours - theirs, axis=-1)
    assert (
        err.mean() <= ONE_STEP_MEAN
        and np.quantile(err, 0.99) <= ONE_STEP_P99
        and err.max() <= ONE_STEP_MAX
    ), (err.mean(), np.quantile(err, 0.99), err.max())
    step = np.linalg.norm(theirs - obs["observation"][:, :3], axis=-1)
    assert step.mean() > 0.008  # the actions really move the gripper (~1-3 cm a step)


def test_open_loop_gripper_trajectory_stays_close(task, replay_episodes):
    episodes = replay_episodes(task)
    states = states_from_stock(task, episodes)
    actions = np.stack([e["actions"] for e in episodes])
    obs, *_ = programs(task)["replay"](states, actions)
    ours = np.concatenate(
        [
            np.asarray(states.obs["observation"])[:, None, :3],
            np.asarray(obs["observation"])[:, :, :3],
        ],
        1,
    )
    theirs = np.stack([e["observation"][:, :3] for e in episodes])
    err = np.linalg.norm(ours - theirs, axis=-1)
    assert np.median(err.mean(axis=1)) <= OPEN_LOOP_MEDIAN_EPISODE_MEAN, err.mean(axis=1)
    assert err.max() <= OPEN_LOOP_MAX, err.max(axis=1)


def test_packed_open_loop_windows_equal_each_window_stepped_alone():
    """parity.open_loop packs several windows into each simulator episode (re-seeded at
    each window's start, a short last batch padded): every window must come out as if
    stepped alone from its own logged state, here with plain jitted env.step calls."""
    import jax

    env, horizon, n = env_for("reach"), 5, 23  # 10 windows per episode: 3 episodes, padded
    start = reset_many("reach", keys(n, seed=5)).obs
    obs = {k: np.asarray(v) for k, v in start.items()}
    actions = np.asarray(jax.random.uniform(jax.random.PRNGKey(6), (n, horizon, 4), minval=-1))
    packed = parity.open_loop(env, obs, actions)["observation"]
    from_obs, step = jax.jit(env.state_from_obs), programs("reach")["step"]
    for i in range(n):
        s = from_obs({k: v[i] for k, v in obs.items()})
        for h in range(horizon):
            s = step(s, actions[i, h])
            np.testing.assert_allclose(packed[i, h], np.asarray(s.obs["observation"]), atol=1e-5)
    assert np.abs(packed[:, -1, :3] - obs["observation"][:, :3]).max() > 0.02  # it moved


def test_state_from_obs_inverts_the_observation(task, replay_episodes):
    episodes = replay_episodes(task)
    obs = {
        k: np.concatenate([e[k] for e in episodes]).astype(np.float32)
        for k in ("observation", "achieved_goal", "desired_goal")
    }
    state = programs(task)["from_obs"](obs)
    np.testing.assert_allclose(np.asarray(state.obs["observation"]), obs["observation"], atol=2e-6)
    np.testing.assert_allclose(
        np.asarray(state.obs["desired_goal"]), obs["desired_goal"], atol=1e-7
    )


@pytest.mark.heavy(seconds=10)
def test_scripted_controller_success_rates_match(task):
    """The physics test that matters: a feedback controller solves the task in FetchX-v4
    and in our env at comparable rates (>= 50 seeded episodes each)."""
    controller = scripted.CONTROLLERS[task]
    import jax
    import jax.numpy as jnp

    act = jax.jit(controller)
    stock = stock_for(task)
    stock_success = [
        reference.rollout(
            stock,
            2000 + i,
            lambda o, t: np.asarray(act({k: jnp.asarray(v, jnp.float32) for k, v in o.items()})),
        )["success"][-1]
        for i in range(50)
    ]
    _, success, nans = programs(task)["scripted"](reset_many(task, keys(N_SCRIPTED, seed=11)))
    ours = np.asarray(success)[:, -1]
    theirs = np.asarray(stock_success)
    assert int(np.asarray(nans).sum()) == 0
    assert theirs.mean() >= 0.9, theirs.mean()
    assert ours.mean() >= 0.9, ours.mean()
    assert abs(ours.mean() - theirs.mean()) <= 0.08, (ours.mean(), theirs.mean())


def jax_tree_to_numpy(tree):
    return {k: np.asarray(v) for k, v in tree.items()}


@pytest.fixture(autouse=True, scope="module")
def _quiet():
    import warnings

    warnings.filterwarnings("ignore", category=DeprecationWarning)
    yield


# The block, in contact-heavy FetchX-v4 episodes (scripted controllers + N(0, 0.2) action
# noise; envs/parity.py). One step ahead, on steps where FetchX-v4's block moved
# (~12-16 mm a step), the block lands within these of FetchX-v4's block:
BLOCK_ONE_STEP_MEAN, BLOCK_ONE_STEP_P99 = 0.0015, 0.008
BLOCK_ONE_STEP_VEL_MEAN = 0.1  # m/s (the block moves at ~0.3-0.4 m/s on those steps)
BLOCK_OPEN_LOOP_5_MEAN = 0.008  # 5 steps open loop
LIFT_HEIGHT_MAX_ERR = 0.005  # over every grasp-and-lift, 15 steps open loop
N_CONTACT = 20


@pytest.fixture(scope="module")
def contact_episodes():
    cache = {}

    def get(task):
        if task not in cache:
            controller = parity.jax_controller(scripted.CONTROLLERS[task])
            cache[task] = parity.noisy_scripted_episodes(task, controller, N_CONTACT)
        return cache[task]

    return get


@pytest.mark.parametrize("task", ["push", "pick_and_place"])
def test_block_motion_one_and_five_steps_ahead_matches_gymnasium(task, contact_episodes):
    err = parity.block_errors(env_for(task), contact_episodes(task), horizon=5)
    moved = err["moved_1"]
    assert moved.sum() >= 200  # contact-heavy: the fingers really move the block
    assert err["block_step"][moved].mean() > 0.008
    p = err["pos_1"][moved]
    assert p.mean() <= BLOCK_ONE_STEP_MEAN and np.quantile(p, 0.99) <= BLOCK_ONE_STEP_P99, (
        p.mean(),
        np.quantile(p, 0.99),
    )
    assert err["vel_1"][moved].mean() <= BLOCK_ONE_STEP_VEL_MEAN, err["vel_1"][moved].mean()
    assert err["pos_h"][err["moved_h"]].mean() <= BLOCK_OPEN_LOOP_5_MEAN


def test_grasped_block_height_tracks_gymnasium_over_lifts(contact_episodes):
    lifts = parity.lift_height_errors(env_for("pick_and_place"), contact_episodes("pick_and_place"))
    assert len(lifts["max_err"]) >= 5
    assert lifts["rise"].min() >= 0.01  # real lifts, not a bump
    assert lifts["max_err"].max() <= LIFT_HEIGHT_MAX_ERR, np.round(1e3 * lifts["max_err"], 1)


def test_block_pushed_past_the_table_edge_falls_as_in_gymnasium():
    """The table top our block rests on is a plane (envs/README.md), which has no edge;
    a block whose centre is beyond the table's edge must still fall to the floor, as in
    FetchX-v4, and one just inside the edge must stay."""
    import jax

    env, p = env_for("push"), programs("push")
    edge_x = 1.3 + 0.25
    xy = np.array([[edge_x + 0.02, 0.75], [edge_x - 0.02, 0.75]], np.float32)
    n = N_REPLAY
    start = p["reset_to"](
        keys(n),
        jax.numpy.broadcast_to(jax.numpy.asarray(env.config.goal_center), (n, 3)),
        jax.numpy.asarray(np.resize(xy, (n, 2))),
    )
    obs, *_ = p["replay"](start, np.zeros((n, 50, 4), np.float32))
    ours = np.asarray(obs["achieved_goal"])[:2, 20, 2]

    stock = stock_for("push")
    theirs = []
    for x, y in xy:
        stock.reset(seed=0)
        reference.place_object(stock, (x, y))
        for _ in range(20):
            o = stock.step(np.zeros(4))[0]
        theirs.append(o["achieved_goal"][2])
    assert theirs[0] < 0.2 and ours[0] < 0.2, (theirs, ours)  # fell to the floor
    np.testing.assert_allclose([theirs[1], ours[1]], env.config.height_offset, atol=2e-3)


# ------------------------------------------------------------------- physics properties
# Physics good enough to manipulate: blocks rest, slide when pushed, stay grasped when
# lifted, and nothing passes through the table; properties that must hold whatever the
# tuning, checked on many episodes. In this file because they run the same compiled
# simulators (conftest's `programs`) as the parity tests above: in a file of their own
# on another pytest-xdist worker they traced, lowered and loaded all three again.

TABLE_TOP = 0.4
FINGER_REACH = 0.0185  # grip site to the fingertips


def _constant_actions(a, n=N_REPLAY):
    return jnp.broadcast_to(jnp.asarray(a, jnp.float32), (n, 50, 4))


def test_block_at_rest_stays_put():
    for task in ("push", "pick_and_place"):
        p, h = programs(task), env_for(task).config.height_offset
        start = reset_many(task, keys(N_REPLAY, seed=21))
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
            reset_many(task, keys(N_REPLAY)), _constant_actions([0, 0, -1, 0])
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
    start = reset_many("pick_and_place", keys(N_SCRIPTED, seed=5))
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
    start = reset_many("push", keys(N_SCRIPTED, seed=11))
    obs, success, _ = p["scripted"](start)
    block = np.asarray(obs["achieved_goal"])
    b0 = np.asarray(start.obs["achieved_goal"])
    far = np.linalg.norm(np.asarray(start.obs["desired_goal"])[:, :2] - b0[:, :2], axis=-1) > 0.1
    moved = np.linalg.norm(block[:, -1, :2] - b0[:, :2], axis=-1)
    assert np.all(moved[far] > 0.05)
    # Pushed, not thrown: the block stays on the table surface while it moves.
    assert (block[:, :, 2].max(axis=1) < env.config.height_offset + 0.02).mean() >= 0.95
    assert np.asarray(success)[:, -1].mean() >= 0.9
