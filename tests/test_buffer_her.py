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


add_j = jax.jit(buffer_lib.add)


def filled(capacity: int, ids, seed: int = 0) -> buffer_lib.Buffer:
    buf = buffer_lib.init(capacity, T, OBS, G, A)
    for i, chunk in enumerate(ids):
        buf, _ = add_j(buf, coded_episodes(chunk), jax.random.PRNGKey(1000 * seed + i))
    return buf


def stored_ids(buf) -> np.ndarray:
    return np.asarray(buf.data.achieved_goal[:, 0, 0]).astype(int)


def test_append_until_full_then_overwrite_random_slots_as_the_original():
    """The original `_get_storage_idx`: append while there is room; the overflow of an
    insert goes to random slots in [0, size before the insert); once full, random slots in
    [0, capacity). Contents follow numpy's fancy assignment (a repeated slot: last wins)."""
    cap = 5
    for seed in range(30):
        buf = buffer_lib.init(cap, T, OBS, G, A)
        model = np.full(cap, -1)  # numpy model of the slots' contents
        for i, chunk in enumerate([[0, 1, 2], [3, 4, 5, 6], [7], [8, 9, 10]]):
            old_size = int(buf.size)
            buf, slots = add_j(buf, coded_episodes(chunk), jax.random.PRNGKey(100 * seed + i))
            slots = np.asarray(slots)
            free = min(len(chunk), cap - old_size)
            np.testing.assert_array_equal(slots[:free], np.arange(old_size, old_size + free))
            assert ((0 <= slots[free:]) & (slots[free:] < old_size)).all()
            model[slots] = chunk
            size = int(buf.size)
            assert size == min(old_size + len(chunk), cap)
            np.testing.assert_array_equal(stored_ids(buf)[:size], model[:size])
        np.testing.assert_array_equal(np.asarray(buf.data.achieved_goal[0, :, 1]), np.arange(T + 1))


def test_overwritten_slots_are_uniform_and_duplicates_keep_the_later_episode():
    slots_fn = jax.jit(
        jax.vmap(lambda k, size: buffer_lib.storage_slots(size, 10, 3, k), in_axes=(0, None))
    )
    keys = jax.random.split(jax.random.PRNGKey(0), 20000)
    full = np.asarray(slots_fn(keys, jnp.int32(10)))  # full: uniform on [0, 10)
    assert stats.chisquare(np.bincount(full.ravel(), minlength=10)).pvalue > 1e-3
    part = np.asarray(slots_fn(keys, jnp.int32(8)))  # 2 appended, then uniform on [0, 8)
    assert (part[:, :2] == [8, 9]).all()
    assert stats.chisquare(np.bincount(part[:, 2], minlength=8)).pvalue > 1e-3
    # a full buffer of 2: both new episodes often draw the same slot; the later one stays
    buf = filled(2, [[0, 1]])
    dup = 0
    for k in range(40):
        new, slots = add_j(buf, coded_episodes([5, 6]), jax.random.PRNGKey(k))
        slots, model = np.asarray(slots), np.array([0, 1])
        model[slots] = [5, 6]
        np.testing.assert_array_equal(stored_ids(new), model)
        dup += slots[0] == slots[1]
    assert dup > 5


def test_grown_buffer_samples_exactly_like_the_smaller_one():
    buf = filled(6, [range(4)])  # never overflowed: 4 of 6 slots used
    grown = buffer_lib.grow(buf, 10)
    assert grown.capacity == 10 and int(grown.size) == 4
    assert not np.asarray(grown.data.obs[6:]).any()
    for seed in range(3):
        a, b = _sample(buf, n=512, seed=seed), _sample(grown, n=512, seed=seed)
        for k in a:
            np.testing.assert_array_equal(np.asarray(a[k]), np.asarray(b[k]), err_msg=k)
    # and it goes on exactly like a buffer allocated with 10 slots from the start
    big = filled(10, [range(4)])
    key = jax.random.PRNGKey(5)
    (g2, s_g), (b2, s_b) = (
        add_j(grown, coded_episodes([7, 8, 9]), key),
        add_j(big, coded_episodes([7, 8, 9]), key),
    )
    np.testing.assert_array_equal(np.asarray(s_g), np.asarray(s_b))
    for x, y in zip(jax.tree.leaves(g2), jax.tree.leaves(b2)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    # stacked buffers (seed, worker axes) grow along the episode axis
    stacked = jax.tree.map(lambda x: jnp.stack([x, x])[:, None], buf)
    assert buffer_lib.grow(stacked, 10).data.obs.shape == (2, 1, 10, T + 1, OBS)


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
    buf = filled(6, [range(4), range(4, 9)])  # overflowed: 3 of 0..5 replaced by 6..8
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
    assert set(np.unique(ep_id).astype(int)) == set(stored_ids(buf))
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
    buf, _ = buffer_lib.add(buffer_lib.init(4, T, OBS, G, A), eps, jax.random.PRNGKey(0))
    b = {k: np.asarray(v) for k, v in _sample(buf, n=5000).items()}
    d = np.linalg.norm(b["next_achieved_goal"] - b["goal"], axis=-1)
    np.testing.assert_array_equal(b["reward"], np.where(d > 0.05, -1.0, 0.0))
    assert 0.05 < (b["reward"] == 0).mean() < 0.95
