"""Prioritized replay sum-tree against an independent brute-force numpy model: a plain array
of priority**alpha, with node sums taken over each node's leaf range and sampling by
np.cumsum / np.searchsorted."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from sicm_jax import per

ALPHA = 0.6
N_ITEMS = 50  # -> capacity 64
B = 32

update_j = jax.jit(per.update)
set_max_j = jax.jit(per.set_max)
sample_j = jax.jit(per.sample, static_argnums=2)
# many independent batches from one tree in one program: [K] keys -> [K, batch]
sample_many = jax.jit(jax.vmap(per.sample, in_axes=(None, 0, None)), static_argnums=2)


# ---------------------------------------------------------------- brute-force reference


class BruteForce:
    """Plain numpy PER: leaves only, float64, nothing shared with the code under test."""

    def __init__(self, capacity: int, alpha: float):
        self.leaves = np.zeros(capacity, np.float64)
        self.alpha = alpha
        self.max_priority = 1.0

    def update(self, idx, priority):
        idx = np.asarray(idx)
        priority = np.asarray(priority, np.float64)
        ok = np.isfinite(priority)  # a NaN/inf priority is skipped: the leaf keeps its value
        idx, priority = idx[ok], priority[ok]
        for i in np.unique(idx):  # duplicates in one batch: the largest wins
            p = priority[idx == i].max()
            self.leaves[i] = p**self.alpha if p > 0 else 0.0
        if priority.size:
            self.max_priority = max(self.max_priority, priority.max())

    def node_sums(self) -> np.ndarray:
        """Value every node of a [2C] heap should hold, from its leaf range directly."""
        c = self.leaves.size
        out = np.zeros(2 * c)
        for i in range(1, 2 * c):
            depth = i.bit_length() - 1
            span = c >> depth
            first = i * span - c
            out[i] = self.leaves[first : first + span].sum()
        return out

    def probs(self) -> np.ndarray:
        return self.leaves / self.leaves.sum()

    def locate(self, u) -> np.ndarray:
        """Leaf whose cumulative range [cum_{i-1}, cum_i) contains u."""
        return np.searchsorted(np.cumsum(self.leaves), u, side="right")


def _tree_from(priority: np.ndarray, n_items: int | None = None, alpha: float = ALPHA):
    n_items = n_items or priority.size
    tree = per.init(n_items)
    tree = update_j(tree, jnp.arange(priority.size, dtype=jnp.int32), jnp.asarray(priority), alpha)
    bf = BruteForce(tree.capacity, alpha)
    bf.update(np.arange(priority.size), priority)
    return tree, bf


def _assert_matches(tree: per.SumTree, bf: BruteForce):
    nodes = bf.node_sums()
    np.testing.assert_allclose(np.asarray(tree.tree)[1:], nodes[1:], rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(float(per.total(tree)), bf.leaves.sum(), rtol=1e-5)
    np.testing.assert_allclose(float(tree.max_priority), bf.max_priority, rtol=1e-6)


@functools.cache
def _skewed():
    """40 items with non-uniform priorities and a few zeros, in a capacity-64 tree."""
    rng = np.random.default_rng(7)
    p = rng.gamma(0.7, 2.0, size=40).astype(np.float32) + 1e-3
    p[[0, 9, 10, 23, 39]] = 0.0  # first and last stored item among the zeros
    return p, *_tree_from(p, n_items=N_ITEMS)


# ---------------------------------------------------------------- structure


def test_leaf_capacity_and_init():
    expected = {1: 1, 2: 2, 3: 4, 4: 4, 5: 8, 8: 8, 9: 16, 1000: 1024, 1024: 1024}
    assert {n: per.leaf_capacity(n) for n in expected} == expected
    with pytest.raises(ValueError):
        per.leaf_capacity(0)
    tree = per.init(5)
    assert tree.capacity == 8
    assert tree.tree.shape == (16,) and tree.tree.dtype == jnp.float32
    assert not np.asarray(tree.tree).any()
    assert float(tree.max_priority) == 1.0 and float(per.total(tree)) == 0.0


def test_update_matches_bruteforce_with_duplicates_and_decreases():
    rng = np.random.default_rng(0)
    tree = per.init(N_ITEMS)
    bf = BruteForce(tree.capacity, ALPHA)
    for r in range(12):
        hi = 6 if r % 3 == 2 else N_ITEMS  # every third round: many duplicates
        idx = rng.integers(0, hi, size=B).astype(np.int32)
        scale = 10.0 if r < 4 else 0.1  # later rounds mostly decrease priorities
        pri = (rng.exponential(scale, size=B) + 1e-6).astype(np.float32)
        if r == 5:
            pri[:4] = 0.0  # zero priority removes an item
        tree = update_j(tree, jnp.asarray(idx), jnp.asarray(pri), ALPHA)
        bf.update(idx, pri)
        _assert_matches(tree, bf)
    assert (bf.leaves[:N_ITEMS] > 0).sum() > 10 and not bf.leaves[N_ITEMS:].any()


def test_duplicates_are_order_independent_and_can_decrease():
    tree = update_j(per.init(N_ITEMS), jnp.arange(B, dtype=jnp.int32), jnp.full((B,), 10.0), ALPHA)
    rng = np.random.default_rng(1)
    idx = np.array([3] * 8 + [4] * 8 + list(range(10, 26)), np.int32)
    pri = rng.uniform(0.1, 2.0, size=B).astype(np.float32)  # all below the old 10.0
    results = []
    for _ in range(4):
        perm = rng.permutation(B)
        t = update_j(tree, jnp.asarray(idx[perm]), jnp.asarray(pri[perm]), ALPHA)
        results.append(np.asarray(t.tree))
    for r in results[1:]:
        np.testing.assert_array_equal(r, results[0])
    leaves = results[0][tree.capacity :]
    np.testing.assert_allclose(leaves[3], pri[idx == 3].max() ** ALPHA, rtol=1e-6)
    np.testing.assert_allclose(leaves[4], pri[idx == 4].max() ** ALPHA, rtol=1e-6)
    assert leaves[3] < 10.0**ALPHA  # decreased despite the max-combination
    np.testing.assert_allclose(leaves[5], 10.0**ALPHA, rtol=1e-6)  # untouched


# ---------------------------------------------------------------- sampling


def test_sampling_distribution_chisquare():
    p, tree, bf = _skewed()
    probs = bf.probs()
    keys = jax.random.split(jax.random.PRNGKey(0), 200)
    idx, prob = sample_many(tree, keys, 256)  # 200 stratified batches of 256
    idx, prob = np.asarray(idx).ravel(), np.asarray(prob).ravel()
    np.testing.assert_allclose(prob, probs[idx], rtol=1e-5)
    counts = np.bincount(idx, minlength=tree.capacity)
    nz = probs > 0
    assert counts[~nz].sum() == 0
    res = stats.chisquare(counts[nz], idx.size * probs[nz])
    assert res.pvalue > 1e-3, res

    # batch_size 1 is plain i.i.d. proportional sampling, where chi-square is exact
    keys = jax.random.split(jax.random.PRNGKey(1), 40_000)
    idx1 = np.asarray(sample_many(tree, keys, 1)[0]).ravel()
    counts1 = np.bincount(idx1, minlength=tree.capacity)
    assert counts1[~nz].sum() == 0
    res1 = stats.chisquare(counts1[nz], idx1.size * probs[nz])
    assert res1.pvalue > 1e-3, res1


def test_stratified_batch_covers_every_segment():
    _, tree, bf = _skewed()
    idx, _ = sample_j(tree, jax.random.PRNGKey(3), 256)
    idx = np.asarray(idx)
    assert (np.diff(idx) >= 0).all()  # sorted by segment
    cum = np.cumsum(bf.leaves)
    lo, hi = cum[idx] - bf.leaves[idx], cum[idx]  # cumulative range of each returned leaf
    seg = cum[-1] / 256
    b = np.arange(256)
    tol = 1e-5 * cum[-1]
    assert ((lo <= (b + 1) * seg + tol) & (hi >= b * seg - tol)).all()
    # brute force: the leaf holding a point of segment b lies between the leaves holding the
    # segment's ends; and every leaf wider than two segments must be hit
    first, last = bf.locate(b * seg - tol), bf.locate((b + 1) * seg + tol)
    assert ((first <= idx) & (idx <= np.minimum(last, tree.capacity - 1))).all()
    assert set(np.flatnonzero(bf.leaves > 2 * seg)) <= set(idx)


def test_zero_priority_items_never_sampled():
    _, tree, bf = _skewed()
    keys = jax.random.split(jax.random.PRNGKey(5), 200)
    idx = np.asarray(sample_many(tree, keys, 256)[0])
    assert (bf.leaves[idx] > 0).all()

    # internal sums that overshoot their leaves (what float rounding does): targets near the
    # top of the range must still land on a non-zero leaf, not on the zero leaves to its right
    t = np.zeros(16, np.float32)
    t[8:] = [1.0, 2.0, 0.5, 0.0, 0.0, 0.0, 0.0, 0.0]
    for i in range(7, 0, -1):
        t[i] = t[2 * i] + t[2 * i + 1]
    t[[1, 2, 5]] *= np.float32(1.001)  # root and the path to the last non-zero leaf
    bad = per.SumTree(tree=jnp.asarray(t), max_priority=jnp.float32(2.0))
    idx = np.asarray(sample_many(bad, keys, 256)[0])
    assert (t[8:][idx] > 0).all()
    assert idx.max() == 2  # the overshoot region maps onto the last non-zero leaf


# ---------------------------------------------------------------- edge cases


def test_capacity_not_power_of_two_and_last_leaf():
    tree = per.init(5)
    bf = BruteForce(8, ALPHA)
    for idx, pri in (([0, 4, 2], [1.0, 3.0, 0.5]), ([7, 4], [2.0, 0.25]), ([7], [0.0])):
        idx, pri = np.array(idx, np.int32), np.array(pri, np.float32)
        tree = update_j(tree, jnp.asarray(idx), jnp.asarray(pri), ALPHA)
        bf.update(idx, pri)
        _assert_matches(tree, bf)
    tree = update_j(tree, jnp.array([7], jnp.int32), jnp.array([4.0]), ALPHA)  # last leaf
    bf.update([7], [4.0])
    _assert_matches(tree, bf)
    idx, prob = sample_j(tree, jax.random.PRNGKey(0), 64)
    idx = np.asarray(idx)
    assert 7 in idx and (bf.leaves[idx] > 0).all()
    np.testing.assert_allclose(np.asarray(prob), bf.probs()[idx], rtol=1e-5)


def test_capacity_one():
    tree = per.init(1)
    assert tree.capacity == 1 and tree.tree.shape == (2,)
    tree = update_j(tree, jnp.array([0], jnp.int32), jnp.array([3.0]), ALPHA)
    np.testing.assert_allclose(float(per.total(tree)), 3.0**ALPHA, rtol=1e-6)
    idx, prob = sample_j(tree, jax.random.PRNGKey(0), 8)
    assert (np.asarray(idx) == 0).all()
    np.testing.assert_allclose(np.asarray(prob), 1.0)


def test_all_priority_on_one_item():
    p = np.zeros(N_ITEMS, np.float32)
    p[N_ITEMS - 1] = 5.0
    tree, _ = _tree_from(p)
    idx, prob = sample_j(tree, jax.random.PRNGKey(0), 256)
    assert (np.asarray(idx) == N_ITEMS - 1).all()
    np.testing.assert_allclose(np.asarray(prob), 1.0)
    w = per.importance_weights(prob, N_ITEMS, 0.5)
    np.testing.assert_allclose(np.asarray(w), 1.0)


# ---------------------------------------------------------------- weights, schedule, set_max


def test_importance_weights_match_numpy():
    rng = np.random.default_rng(2)
    prob = rng.dirichlet(np.full(100, 0.5))[:B].astype(np.float32) + 1e-7
    fn = jax.jit(per.importance_weights)
    for n, beta in ((100, 0.4), (37, 1.0), (1000, 0.7)):
        w = np.asarray(fn(jnp.asarray(prob), jnp.int32(n), beta))  # traced n_items
        ref = (n * prob.astype(np.float64)) ** (-beta)
        ref /= ref.max()
        np.testing.assert_allclose(w, ref, rtol=1e-4)
        assert w.max() == 1.0 and (w <= 1.0).all()


def test_beta_schedule():
    assert float(per.beta_schedule(0, 1000)) == pytest.approx(0.4)
    assert float(per.beta_schedule(500, 1000)) == pytest.approx(0.7)
    assert float(per.beta_schedule(1000, 1000)) == pytest.approx(1.0)
    assert float(per.beta_schedule(5000, 1000)) == pytest.approx(1.0)
    assert float(per.beta_schedule(0, 10, beta0=0.5)) == pytest.approx(0.5)
    fn = jax.jit(per.beta_schedule)
    assert float(fn(jnp.int32(250), jnp.int32(1000))) == pytest.approx(0.55)


def test_set_max_gives_new_items_max_priority():
    tree = set_max_j(per.init(N_ITEMS), jnp.arange(4, dtype=jnp.int32), ALPHA)
    np.testing.assert_allclose(np.asarray(tree.tree)[64:68], 1.0)  # initial max_priority
    tree = update_j(tree, jnp.array([0, 1, 1], jnp.int32), jnp.array([7.5, 2.0, 0.3]), ALPHA)
    tree = update_j(tree, jnp.array([0], jnp.int32), jnp.array([0.1]), ALPHA)  # decrease
    assert float(tree.max_priority) == pytest.approx(7.5)  # max seen, not current max
    tree = set_max_j(tree, jnp.array([10, 11, 10], jnp.int32), ALPHA)
    leaves = np.asarray(tree.tree)[64:]
    np.testing.assert_allclose(leaves[[10, 11]], 7.5**ALPHA, rtol=1e-6)
    np.testing.assert_allclose(leaves[0], 0.1**ALPHA, rtol=1e-6)
    assert float(tree.max_priority) == pytest.approx(7.5)
    bf = BruteForce(64, ALPHA)
    bf.update(np.arange(4), np.ones(4))
    bf.update([0, 1, 1], [7.5, 2.0, 0.3])
    bf.update([0], [0.1])
    bf.update([10, 11], [7.5, 7.5])
    _assert_matches(tree, bf)


# ---------------------------------------------------------------- vmap


def test_vmap_over_independent_trees():
    rng = np.random.default_rng(4)
    idx = rng.integers(0, N_ITEMS, size=(3, B)).astype(np.int32)
    pri = (rng.exponential(1.0, size=(3, B)) + 1e-3).astype(np.float32)
    keys = jax.random.split(jax.random.PRNGKey(9), 3)

    def step(tree, i, p, key):
        tree = per.set_max(tree, i[:4] + 1, ALPHA)
        tree = per.update(tree, i, p, ALPHA)
        s_idx, s_prob = per.sample(tree, key, 16)
        w = per.importance_weights(s_prob, N_ITEMS, per.beta_schedule(10, 100))
        return tree, s_idx, s_prob, w, per.total(tree)

    trees = jax.tree.map(lambda x: jnp.stack([x] * 3), per.init(N_ITEMS))
    batched = jax.jit(jax.vmap(step))(trees, jnp.asarray(idx), jnp.asarray(pri), keys)
    single = jax.jit(step)
    for k in range(3):
        one = single(per.init(N_ITEMS), jnp.asarray(idx[k]), jnp.asarray(pri[k]), keys[k])
        for a, b in zip(jax.tree.leaves(batched), jax.tree.leaves(one)):
            np.testing.assert_allclose(np.asarray(a)[k], np.asarray(b), rtol=1e-6)
        bf = BruteForce(64, ALPHA)
        bf.update(idx[k, :4] + 1, np.ones(4))
        bf.update(idx[k], pri[k])
        _assert_matches(jax.tree.map(lambda x, k=k: x[k], batched[0]), bf)
    assert not np.array_equal(np.asarray(batched[1][0]), np.asarray(batched[1][1]))


# ---------------------------------------------------------------- non-finite priorities


def test_non_finite_priorities_never_enter_the_tree():
    p, tree, _ = _skewed()
    bf = BruteForce(tree.capacity, ALPHA)
    bf.update(np.arange(p.size), p)
    old_leaves = np.asarray(tree.tree)[tree.capacity :].copy()
    # a batch with NaN and inf TD errors: alone on a leaf (2, 5: keep their old value),
    # beside finite duplicates (7: the finite one wins), on a zero-priority leaf (9)
    idx = np.array([2, 5, 7, 7, 7, 9, 11, 12, 13], np.int32)
    pri = np.array([np.nan, np.inf, np.nan, 0.2, -np.inf, np.nan, 3.0, 0.5, 1e-3], np.float32)
    tree = update_j(tree, jnp.asarray(idx), jnp.asarray(pri), ALPHA)
    bf.update(idx, pri)
    _assert_matches(tree, bf)  # every node sum, from the leaves directly
    leaves = np.asarray(tree.tree)[tree.capacity :]
    assert np.isfinite(np.asarray(tree.tree)).all()
    np.testing.assert_array_equal(leaves[[2, 5, 9]], old_leaves[[2, 5, 9]])
    np.testing.assert_allclose(leaves[7], 0.2**ALPHA, rtol=1e-6)
    assert np.isfinite(float(tree.max_priority))

    # a batch of only non-finite priorities changes nothing at all
    again = update_j(tree, jnp.asarray(idx[:3]), jnp.asarray(pri[[0, 1, 0]]), ALPHA)
    np.testing.assert_array_equal(np.asarray(again.tree), np.asarray(tree.tree))
    assert float(again.max_priority) == float(tree.max_priority)

    # new transitions after the NaN still get a finite, positive priority and are sampled
    new = np.arange(40, N_ITEMS, dtype=np.int32)  # empty slots so far
    tree = set_max_j(tree, jnp.asarray(new), ALPHA)
    bf.update(new, np.full(new.size, bf.max_priority))
    _assert_matches(tree, bf)
    np.testing.assert_allclose(
        np.asarray(tree.tree)[tree.capacity + new], bf.max_priority**ALPHA, rtol=1e-6
    )
    keys = jax.random.split(jax.random.PRNGKey(11), 100)
    idx_s = np.asarray(sample_many(tree, keys, 256)[0]).ravel()
    frac_new = np.isin(idx_s, new).mean()
    np.testing.assert_allclose(frac_new, bf.probs()[new].sum(), rtol=0.05)
    assert frac_new > 0.1


# ---------------------------------------------------------------- growing a tree


@pytest.mark.heavy(seconds=17)  # the file's cold seconds
def test_grown_tree_equals_one_allocated_large_from_the_start():
    rng = np.random.default_rng(12)
    idx = rng.integers(0, N_ITEMS, size=(5, B)).astype(np.int32)
    pri = (rng.exponential(1.0, size=(5, B)) + 1e-3).astype(np.float32)

    def fill(tree):
        tree = set_max_j(tree, jnp.arange(N_ITEMS, dtype=jnp.int32), ALPHA)
        for i, p in zip(idx, pri):
            tree = update_j(tree, jnp.asarray(i), jnp.asarray(p), ALPHA)
        return tree

    small, large = fill(per.init(N_ITEMS)), fill(per.init(200))  # 64 and 256 leaves
    grown = per.grow(small, 200)
    assert grown.capacity == large.capacity == 256
    np.testing.assert_array_equal(np.asarray(grown.tree), np.asarray(large.tree))
    assert float(grown.max_priority) == float(large.max_priority)
    for k in range(3):  # sampling and weights are identical too
        a = sample_j(grown, jax.random.PRNGKey(k), 64)
        b = sample_j(small, jax.random.PRNGKey(k), 64)
        for x, y in zip(a, b):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    # stacked trees (seed, worker axes) grow leaf-set by leaf-set
    stacked = jax.tree.map(lambda x, y: jnp.stack([x, y])[:, None], small, per.init(N_ITEMS))
    g = per.grow(stacked, 200)
    assert g.tree.shape == (2, 1, 512)
    np.testing.assert_array_equal(np.asarray(g.tree[0, 0]), np.asarray(large.tree))
    assert not np.asarray(g.tree[1, 0]).any()
    assert per.grow(small, N_ITEMS) is small
    with pytest.raises(ValueError, match="shrink"):
        per.grow(large, N_ITEMS)
