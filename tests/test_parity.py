"""Our MJX Fetch envs against Gymnasium-Robotics' FetchX-v4 itself."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from conftest import N_REPLAY, N_SCRIPTED, env_for, keys, programs, states_from_stock, stock_for
from scipy import stats

from envs import reference, scripted

# Gripper-trajectory tolerances in metres. Our gripper has no arm behind it, so the
# arm's configuration-dependent drag and cross-axis coupling are only approximated
# (envs/README.md states the values achieved). One step from the same state:
ONE_STEP_MEAN, ONE_STEP_P99, ONE_STEP_MAX = 0.0025, 0.006, 0.008
# 50 steps replayed open loop from the same start (errors accumulate, nothing corrects):
OPEN_LOOP_MEDIAN_EPISODE_MEAN, OPEN_LOOP_MAX = 0.004, 0.030


def test_observation_keys_and_shapes(task):
    ours = jax_tree_to_numpy(programs(task)["reset"](keys(2)).obs)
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
    ours = np.asarray(programs(task)["reset"](keys(8)).obs["observation"])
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


def _stock_resets(task: str, n: int) -> dict[str, np.ndarray]:
    env = stock_for(task)
    obs = [env.reset(seed=10_000 + i)[0] for i in range(n)]
    return {k: np.stack([o[k] for o in obs]) for k in obs[0]}


def test_goal_and_object_sampling_match_gymnasium(task):
    """Two-sample KS tests per coordinate, bounds, and PickAndPlace's in-air fraction."""
    env = env_for(task)
    ours = jax_tree_to_numpy(programs(task)["reset"](keys(2000, seed=3)).obs)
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
    _, success, nans = programs(task)["scripted"](
        programs(task)["reset"](keys(N_SCRIPTED, seed=11))
    )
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
