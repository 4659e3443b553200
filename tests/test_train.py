"""The whole run as one program (purejaxrl's `make_train(config) -> train(key)`), seeds
vmapped: independent of each other, computing what a run of one seed alone computes,
with its test rounds where test_every puts them, and the learning runs' shared fixture.

The whole-run programs here are CI-sized (Reach, the ci schedule cut to 4 cycles:
2 epochs of 16 episodes), enough for what they assert. Learning is asserted on the
runner's programs, which run the same `Trainer` parts (cycles, test, end_epoch) in
chunks instead of one scan: conftest's `reach_run` (DDPG+HER+PER+S-ICM, 2 seeds on 2
device workers) here, TD3+HER and SAC+HER in tests/test_learners.py."""

from __future__ import annotations

import functools
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sicm_jax import make_train, preset

EPOCHS = 2  # x 16 episodes
CYCLES, ENVS, TEST_EVERY = 4, 4, 2  # two test rounds per epoch
ROUNDS = CYCLES // TEST_EVERY


def _config(method: str, **kw):
    return preset(
        method,
        env="reach",
        schedule="ci",
        epochs=EPOCHS,
        n_cycles=CYCLES,
        test_every=TEST_EVERY,
        buffer_size=20_000,
        **kw,
    )


@functools.cache
def _vmapped_train():
    """One jitted program for every vmapped run here (traced and compiled once)."""
    return jax.jit(jax.vmap(make_train(_config("ddpg_her_per_sicm", seeds=2))))


@functools.cache
def _vmapped_run(keys_tuple):
    state, metrics = _vmapped_train()(jnp.stack([jax.random.PRNGKey(k) for k in keys_tuple]))
    return jax.tree.map(np.asarray, metrics)


@functools.cache
def _run_alone(key: int):
    """The same config, one seed, not vmapped: `train(key)` jitted as it is."""
    _, metrics = jax.jit(make_train(_config("ddpg_her_per_sicm")))(jax.random.PRNGKey(key))
    return jax.tree.map(np.asarray, metrics)


@pytest.mark.heavy(seconds=72)
def test_the_vmapped_whole_run_reports_every_seed_and_epoch():
    m = _vmapped_run((0, 1))
    assert m["test_success"].shape == (2, EPOCHS)  # [seed, epoch]
    assert np.all(m["episodes"][:, -1] == EPOCHS * CYCLES * ENVS)
    assert m["nan_updates"].sum() == 0 and m["env_nan_resets"].sum() == 0
    assert m["test_nan_resets"].sum() == 0
    assert np.all(m["intrinsic_reward"] > 0) and np.all(m["intrinsic_reward"] <= 0.05 + 1e-6)
    assert np.all(np.abs(m["her_fraction"] - 0.8) < 0.02)
    # training moves the networks: the critic's loss and its Q estimates change
    assert not np.allclose(m["q_mean"][:, 0], m["q_mean"][:, -1])


@pytest.mark.heavy(seconds=53)
def test_vmapped_seeds_are_independent_and_match_separate_runs():
    both, other = _vmapped_run((0, 1)), _vmapped_run((7, 1))
    # Changing seed 0 leaves seed 1's run bit-for-bit unchanged: nothing mixes seeds.
    for k in both:
        np.testing.assert_array_equal(both[k][1], other[k][1], err_msg=k)
    assert not np.array_equal(both["critic_loss"][0], other["critic_loss"][0])
    # A separate run of seed 1 computes the same thing; batched and unbatched matmuls
    # round differently (~1e-7), a difference that training amplifies like any chaotic
    # system: over the first epoch's 40 updates the averages agree to a few percent.
    alone = _run_alone(1)
    for k in ("critic_loss", "actor_loss", "q_mean", "forward_loss", "extrinsic_reward"):
        np.testing.assert_allclose(alone[k][0], both[k][1][0], rtol=0.05, err_msg=k)


def _per_seed(params, batch):
    """A seed's step: its own noise (from its key), a reduction and a pytree out."""
    noise = jax.random.normal(batch["key"], params["w"].shape)
    w = params["w"] + 0.1 * noise
    loss = jnp.mean((batch["x"] @ w - batch["y"]) ** 2)
    return {"w": w}, {"loss": loss, "grad": jax.grad(lambda w: jnp.sum(batch["x"] @ w))(w)}


def test_over_seeds_maps_or_vmaps_what_each_seed_alone_computes(monkeypatch):
    """The runner's programs take their seeds through over_seeds: "map" (lax.map, the
    CPU's default) and "vmap" compute per seed what a Python loop of lone calls does."""
    from sicm_jax.train import over_seeds

    seeds = 3
    key = jax.random.PRNGKey(0)
    params = {"w": jax.random.normal(key, (seeds, 5, 2))}
    batch = {
        "key": jax.random.split(key, seeds),
        "x": jax.random.normal(jax.random.fold_in(key, 1), (seeds, 8, 5)),
        "y": jax.random.normal(jax.random.fold_in(key, 2), (seeds, 8, 2)),
    }
    alone = [
        jax.jit(_per_seed)(*jax.tree.map(lambda a, k=k: a[k], (params, batch)))
        for k in range(seeds)
    ]
    want = jax.tree.map(lambda *xs: np.stack(xs), *alone)
    for how in ("map", "vmap", None):
        got = jax.jit(over_seeds(_per_seed, how))(params, batch)
        assert jax.tree.structure(got) == jax.tree.structure(want)
        jax.tree.map(lambda g, w: np.testing.assert_allclose(g, w, rtol=1e-5, atol=1e-6), got, want)
    # On the CPU the default runs the seeds one after another (a loop, not a batch).
    prims = {e.primitive.name for e in jax.make_jaxpr(over_seeds(_per_seed))(params, batch).eqns}
    assert ("scan" in prims) == (jax.default_backend() == "cpu"), prims
    monkeypatch.setenv("SICM_SEED_BATCHING", "vmap")  # the layout of runs made before
    prims = {e.primitive.name for e in jax.make_jaxpr(over_seeds(_per_seed))(params, batch).eqns}
    assert "scan" not in prims, prims
    monkeypatch.setenv("SICM_SEED_BATCHING", "batched")
    with pytest.raises(ValueError, match="'vmap' or 'map'"):
        over_seeds(_per_seed)
    with pytest.raises(ValueError, match="'vmap' or 'map'"):
        over_seeds(_per_seed, "pmap")


def test_a_test_round_every_test_every_cycles():
    """test_every=2 of 4 cycles: two rounds per epoch, after 8 and 16 of its training
    episodes; the epoch reports the last one."""
    m = _run_alone(1)
    per_epoch = CYCLES * ENVS
    want = [[per_epoch * e + per_epoch // 2, per_epoch * (e + 1)] for e in range(EPOCHS)]
    np.testing.assert_array_equal(m["round_episodes"], want)
    np.testing.assert_array_equal(m["round_test_success"][:, -1], m["test_success"])
    assert m["round_test_success"].shape == (EPOCHS, ROUNDS)
    assert int(m["test_nan_resets"].sum()) == 0


@pytest.mark.heavy(seconds=5)
def test_her_per_sicm_solves_reach_with_seeds_on_two_device_workers(reach_run):
    """DDPG+HER+PER+S-ICM, the paper's method with everything on, learns Reach in 192
    episodes on the ci schedule (a policy that stays put succeeds in about 2%: a 5 cm
    ball in Reach's 30 cm goal cube). In the suite (AMD EPYC, 2026-12-21: the reference
    run's 4 epochs extended, PER's beta 1 from epoch 5) both seeds tested 100% at every
    epoch's end from epoch 8 (128 episodes) on, one round of 87.5% in epoch 10 aside;
    with 8 test episodes a round, one miss is 87.5%, hence the best of the last two."""
    result, out, _ = reach_run
    rows = result.history
    success = [r["test_success_mean"] for r in rows]
    assert len(success) == result.config.epochs and max(success[-2:]) >= 0.9, success
    assert all(max(r["test_success"][k] for r in rows[-2:]) >= 0.85 for k in range(2)), success
    for key in ("nan_updates", "env_nan_resets", "test_nan_resets"):
        assert all(sum(r[key]) == 0 for r in rows), key
    bonus = np.array([r["intrinsic_reward"] for r in rows])
    assert np.all(bonus > 0) and np.all(bonus <= 0.05 + 1e-6)  # eta-scaled, clipped S-ICM
    assert np.all(np.abs(np.array([r["her_fraction"] for r in rows]) - 0.8) < 0.02)
    if result.config.n_workers > 1:  # parameters stayed identical on both devices
        from sicm_jax.runner import load_state

        state, _ = load_state(make_train(result.config).trainer, out)
        kernel = state.learner.actor["params"]["MLP_0"]["Dense_0"]["kernel"]
        shards = [np.asarray(s.data) for s in kernel.addressable_shards]
        assert len(shards) == result.config.n_workers and all(
            np.array_equal(shards[0], s) for s in shards
        )
        buffers = [np.asarray(s.data) for s in state.buffer.data.obs.addressable_shards]
        assert not np.array_equal(buffers[0], buffers[1])  # each worker its own episodes


def test_progress_fn_and_tensorboard_mirror_the_metrics_file(reach_run):
    """progress_fn(episodes, row) once per epoch with metrics.jsonl's row; the event file
    (read by a hand-written TFRecord/protobuf reader) holds every test round's success
    per seed and its mean, and each epoch's mean losses, at training episodes."""
    import glob
    import json

    from handwritten import read_scalars

    result, out, calls = reach_run
    with open(os.path.join(out, "metrics.jsonl")) as f:
        rows = [json.loads(line) for line in f]
    epochs = range(1, result.config.epochs + 1)
    per_epoch = result.config.n_cycles * result.config.n_envs
    assert [e for e, _ in calls] == [r["episodes"] for r in rows] == [per_epoch * k for k in epochs]
    assert [row for _, row in calls] == rows == result.history

    (events,) = glob.glob(os.path.join(out, "tensorboard", "events.out.tfevents.*"))
    scalars = {}
    for tag, step, value in read_scalars(events):
        assert (tag, step) not in scalars, (tag, step)  # each point once
        scalars[tag, step] = value
    seeds = range(result.config.seed, result.config.seed + result.config.seeds)
    for row in rows:
        for test in row["tests"]:
            success = test["test_success"]
            got = scalars["test_success/mean", test["episodes"]]
            assert got == pytest.approx(np.mean(success), abs=1e-6)
            for k, s in zip(seeds, success):
                assert scalars[f"test_success/seed{k}", test["episodes"]] == pytest.approx(s)
        for key in ("critic_loss", "actor_loss", "q_mean"):
            got = scalars[f"train/{key}", row["episodes"]]
            assert got == pytest.approx(np.mean(row[key]), rel=1e-6)
        assert scalars["perf/wall_time_s", row["episodes"]] == pytest.approx(row["wall_time_s"])
