"""Replay buffer and HER relabelling, checked against properties that must hold and a
brute-force reading of the stored episodes."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from scipy import stats

from sicm_jax import buffer as buffer_lib
from sicm_jax import her

T, OBS, G, A = 50, 4, 3, 2


def reward_fn(ag, g):  # the Fetch sparse reward, written out independently
    return -(jnp.linalg.norm(ag - g, axis=-1) > 0.05).astype(jnp.float32)


def coded_episodes(ids) -> buffer_lib.Episodes:
    """Episodes whose contents encode (episode id, time): ag[t] = (id, t, 0)."""
    ids = jnp.asarray(ids, jnp.float32)
    n = ids.shape[0]
    t1 = jnp.arange(T + 1, dtype=jnp.float32)
    ag = jnp.stack(
        [
            jnp.broadcast_to(ids[:, None], (n, T + 1)),
            jnp.broadcast_to(t1, (n, T + 1)),
            jnp.zeros((n, T + 1)),
        ],
        -1,
    )
    obs = jnp.concatenate([ag, jnp.ones((n, T + 1, OBS - 3))], -1)
    goal = jnp.stack([ids[:, None] * jnp.ones((n, T)), -jnp.ones((n, T)), jnp.zeros((n, T))], -1)
    action = jnp.stack(
        [ids[:, None] * jnp.ones((n, T)), jnp.arange(T, dtype=jnp.float32) * jnp.ones((n, T))], -1
    )
    return buffer_lib.Episodes(obs=obs, achieved_goal=ag, goal=goal, action=action)


def filled(capacity: int, ids) -> buffer_lib.Buffer:
    buf = buffer_lib.init(capacity, T, OBS, G, A)
    for chunk in ids:
        buf, _ = buffer_lib.add(buf, coded_episodes(chunk))
    return buf


def test_ring_buffer_overwrites_oldest_and_tracks_size():
    buf = filled(5, [[0, 1, 2], [3, 4, 5], [6]])
    assert int(buf.size) == 5 and int(buf.ptr) == 2
    stored = sorted(np.asarray(buf.data.achieved_goal[:, 0, 0]).astype(int).tolist())
    assert stored == [2, 3, 4, 5, 6]  # 0 and 1 overwritten
    np.testing.assert_array_equal(np.asarray(buf.data.achieved_goal[0, :, 1]), np.arange(T + 1))


def _sample(buf, n=20000, future_p=0.8, seed=0):
    return jax.jit(her.sample, static_argnums=(2, 3, 4))(
        buf, jax.random.PRNGKey(seed), n, future_p, reward_fn
    )


def test_her_relabelled_fraction_is_future_p():
    b = _sample(filled(8, [range(8)]))
    k = int(np.asarray(b["her"]).sum())
    assert stats.binomtest(k, 20000, 0.8).pvalue > 1e-3
    assert not np.asarray(_sample(filled(8, [range(8)]), future_p=0.0)["her"]).any()


def test_her_goal_comes_from_a_strictly_later_step_of_the_same_episode():
    buf = filled(6, [range(4), range(4, 9)])  # wrapped: holds episodes 3..8
    b = {k: np.asarray(v) for k, v in _sample(buf).items()}
    ep_id = b["achieved_goal"][:, 0]  # the sampled transition's own episode
    t = b["achieved_goal"][:, 1]
    her_mask = b["her"]
    goal_ep, goal_t = b["goal"][:, 0], b["goal"][:, 1]
    # Relabelled goals: same episode, t' in (t, T], and every such t' is reachable.
    np.testing.assert_array_equal(goal_ep[her_mask], ep_id[her_mask])
    assert np.all(goal_t[her_mask] > t[her_mask]) and np.all(goal_t[her_mask] <= T)
    assert goal_t[her_mask].max() == T and (goal_t[her_mask] - t[her_mask]).min() == 1
    # Kept goals are the episode's own desired goal.
    np.testing.assert_array_equal(goal_ep[~her_mask], ep_id[~her_mask])
    assert np.all(goal_t[~her_mask] == -1)
    # Only episodes still in the ring are sampled, and next_* is the step after t.
    assert set(np.unique(ep_id).astype(int)) == set(range(3, 9))
    np.testing.assert_array_equal(b["next_achieved_goal"][:, 1], t + 1)
    np.testing.assert_array_equal(b["action"][:, 1], t)
    np.testing.assert_array_equal(b["next_obs"][:, :3], b["next_achieved_goal"])


def test_future_index_is_uniform_over_the_remaining_steps():
    b = {k: np.asarray(v) for k, v in _sample(filled(8, [range(8)]), n=60000).items()}
    t, ft, m = b["achieved_goal"][:, 1].astype(int), b["goal"][:, 1].astype(int), b["her"]
    sel = m & (t == 40)  # t' must be uniform on 41..50
    counts = np.bincount(ft[sel] - 41, minlength=10)
    assert len(counts) == 10 and stats.chisquare(counts).pvalue > 1e-3


def test_her_reward_is_compute_reward_of_the_new_goal():
    rng = np.random.default_rng(0)
    eps = buffer_lib.Episodes(
        obs=jnp.asarray(rng.normal(size=(4, T + 1, OBS)), jnp.float32),
        achieved_goal=jnp.asarray(np.cumsum(rng.normal(0, 0.02, (4, T + 1, G)), 1), jnp.float32),
        goal=jnp.asarray(rng.normal(0, 0.05, (4, T, G)), jnp.float32),
        action=jnp.asarray(rng.normal(size=(4, T, A)), jnp.float32),
    )
    buf, _ = buffer_lib.add(buffer_lib.init(4, T, OBS, G, A), eps)
    b = {k: np.asarray(v) for k, v in _sample(buf, n=5000).items()}
    d = np.linalg.norm(b["next_achieved_goal"] - b["goal"], axis=-1)
    np.testing.assert_array_equal(b["reward"], np.where(d > 0.05, -1.0, 0.0))
    assert 0.05 < (b["reward"] == 0).mean() < 0.95
