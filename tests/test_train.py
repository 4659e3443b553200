"""Learning on MJX FetchReach (CI-sized) and the seeds-vmapped program.

DDPG+HER solves FetchReach in a few hundred episodes in the original code; these runs
use 3 epochs x 80 episodes (the 'small' schedule) and require >= 90% test success in
one of the last epoch's two test rounds. Here (AMD EPYC) seeds 0, 1 and 7 (and 1 alone) test at
70-100% in epoch 2 and 95-100% in epoch 3 (PER + S-ICM); a policy that stays put
succeeds in about 2% of episodes (a 5 cm ball in Reach's 30 cm goal cube)."""

from __future__ import annotations

import functools
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sicm_jax import make_train, preset

EPOCHS = 3  # x 80 episodes = 240 episodes
ROUNDS = 2  # test rounds per epoch (test_every=5 of the 10 cycles)


def _config(method: str, **kw):
    return preset(
        method,
        env="reach",
        schedule="small",
        epochs=EPOCHS,
        test_every=5,
        buffer_size=100_000,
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


@pytest.mark.heavy(seconds=60)
def test_seeds_vmapped_her_per_sicm_solves_reach():
    m = _vmapped_run((0, 1))
    assert m["test_success"].shape == (2, EPOCHS)  # [seed, epoch]
    # >= 90% in one of the last epoch's two test rounds (at 200 and 240 episodes)
    assert np.all(m["round_test_success"][:, -1].max(-1) >= 0.9), m["round_test_success"]
    assert np.all(m["episodes"][:, -1] == EPOCHS * 80)
    assert m["nan_updates"].sum() == 0 and m["env_nan_resets"].sum() == 0
    assert m["test_nan_resets"].sum() == 0
    assert np.all(m["intrinsic_reward"] > 0) and np.all(m["intrinsic_reward"] <= 0.05 + 1e-6)
    assert np.all(np.abs(m["her_fraction"] - 0.8) < 0.02)


@pytest.mark.heavy(seconds=80)
def test_vmapped_seeds_are_independent_and_match_separate_runs():
    both, other = _vmapped_run((0, 1)), _vmapped_run((7, 1))
    # Changing seed 0 leaves seed 1's run bit-for-bit unchanged: nothing mixes seeds.
    for k in both:
        np.testing.assert_array_equal(both[k][1], other[k][1], err_msg=k)
    assert not np.array_equal(both["critic_loss"][0], other["critic_loss"][0])
    # A separate run of seed 1 computes the same thing; batched and unbatched matmuls
    # round differently (~1e-7), a difference that training amplifies like any chaotic
    # system: over the first epoch's 400 updates the averages agree to a few percent,
    # and both runs solve the task.
    alone = _run_alone(1)
    for k in ("critic_loss", "actor_loss", "q_mean", "forward_loss", "extrinsic_reward"):
        np.testing.assert_allclose(alone[k][0], both[k][1][0], rtol=0.05, err_msg=k)
    assert alone["round_test_success"][-1].max() >= 0.9, alone["round_test_success"]


def test_a_test_round_every_test_every_cycles():
    """test_every=5 of 10 cycles: two rounds per epoch, after 40 and 80 of its training
    episodes; the epoch reports the last one."""
    m = _run_alone(1)
    want = [[80 * e + 40, 80 * e + 80] for e in range(EPOCHS)]
    np.testing.assert_array_equal(m["round_episodes"], want)
    np.testing.assert_array_equal(m["round_test_success"][:, -1], m["test_success"])
    assert m["round_test_success"].shape == (EPOCHS, ROUNDS)
    assert int(m["test_nan_resets"].sum()) == 0


@pytest.mark.heavy(seconds=54)
def test_her_solves_reach_on_two_device_workers(reach_run):
    result, out, _ = reach_run
    success = [r["test_success_mean"] for r in result.history]
    assert len(success) == result.config.epochs and max(success[-2:]) >= 0.9, success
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
    assert [e for e, _ in calls] == [r["episodes"] for r in rows] == [80 * k for k in epochs]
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
