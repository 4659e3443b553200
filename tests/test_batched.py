"""`envs.batched.all_batched`, and the env step traced once per process: what keeps
tracing the MJX programs from repeating work (JAX's loop batching rules batch a
loop's body once per pass of their fixed point)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax.custom_batching import custom_vmap

from envs.batched import all_batched


def test_identity_outside_vmap_and_broadcast_under_nested_vmaps():
    tree = {"a": jnp.arange(3.0), "b": (jnp.ones(()), jnp.int32(7))}
    out = all_batched(tree)
    assert jax.tree.structure(out) == jax.tree.structure(tree)
    for x, y in zip(jax.tree.leaves(out), jax.tree.leaves(tree)):
        assert x.dtype == y.dtype and np.array_equal(x, y)

    def f(k, c):  # k batched at both levels, c at neither, a constant at neither
        t = all_batched({"k": k, "c": c, "zero": jnp.zeros(2)})
        # a loop whose carries are all batched now: the values are unchanged
        return jax.lax.scan(lambda s, _: (jax.tree.map(lambda v: v + 1, s), None), t, None, 3)[0]

    k = np.arange(8.0, dtype=np.float32).reshape(2, 4)
    got = jax.jit(jax.vmap(jax.vmap(f, (0, None)), (0, None)))(k, 5.0)
    np.testing.assert_array_equal(got["k"], k + 3)
    np.testing.assert_array_equal(got["c"], np.full((2, 4), 8.0))
    np.testing.assert_array_equal(got["zero"], np.full((2, 4, 2), 3.0))


def _body_batchings(use_all_batched: bool) -> int:
    """How often vmap batches a scan's body with a carry that starts unbatched (a
    constant) and becomes batched in the body: counted by a probe whose vmap rule runs
    each time. (all_batched acts on a tree that has a batched leaf, as an env state
    made from batched keys has.)"""
    calls = []

    @custom_vmap
    def probe(c, x):  # c; x (batched) makes vmap call the rule on every pass
        return c

    @probe.def_vmap
    def _rule(axis_size, in_batched, c, x):
        calls.append(in_batched)
        return c, in_batched[0]

    def f(x):
        init = (x, jnp.zeros(()))  # x batched, the zero not
        if use_all_batched:
            init = all_batched(init)
        body = lambda c, _: ((c[0], probe(c[1], x) + x), None)  # noqa: E731
        return jax.lax.scan(body, init, None, 4)[0][1]

    np.testing.assert_array_equal(jax.jit(jax.vmap(f))(jnp.arange(3.0)), 4 * np.arange(3.0))
    return len(calls)


def test_a_loop_with_all_batched_carries_is_batched_in_one_pass():
    assert _body_batchings(use_all_batched=False) == 2  # JAX's fixed point: two passes
    assert _body_batchings(use_all_batched=True) == 1


def test_the_mjx_step_is_traced_once_for_the_cycle_and_test_programs():
    """The runner's cycle and test programs step the same envs: their physics (a jitted
    function of its own) is traced once, then reused from JAX's trace cache."""
    from envs import base
    from sicm_jax import preset
    from sicm_jax.train import make_train

    trainer = make_train(preset("ddpg_her", env="reach", schedule="ci", seeds=2)).trainer
    state = jax.jit(jax.vmap(trainer.init))(jax.random.split(jax.random.PRNGKey(0), 2))
    before = base._substeps._cache_size()
    jax.jit(jax.vmap(lambda s: trainer.cycles(s, 1))).trace(state)
    jax.jit(jax.vmap(trainer.test)).trace(state)
    assert base._substeps._cache_size() - before <= 1
