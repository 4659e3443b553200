"""Shared, compiled fixtures: MJX compiles take 10-40 s, so every test that can reuses
the same few programs (one set per task, fixed batch shapes)."""

from __future__ import annotations

import suite_cache  # noqa: F401  (a cold suite's own compilation cache: before JAX starts)

# isort: split

import compile_level  # noqa: F401  (XLA optimisation level 1: before JAX starts)

# isort: split

import envs  # noqa: F401  (XLA flags and log level: before JAX loads)

# isort: split

import fcntl
import functools
import os
import pickle
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from file_order import heaviest_files_first
from worker_exit import pytest_unconfigure  # noqa: F401  (the hook, here to be found)

from envs import parity, reference

TASKS = ("reach", "push", "pick_and_place")
N_SCRIPTED = 100  # episodes of the scripted-controller rollouts
N_REPLAY = parity.SIM_BATCH  # episodes of the open-loop replays (one simulator batch)


@functools.cache
def env_for(task: str):
    return envs.make(task)


@functools.cache
def stock_for(task: str):
    return reference.make_stock(task)


@functools.cache
def programs(task: str) -> dict:
    """Jitted, vmapped programs for one task."""
    env = env_for(task)
    if env.config.has_object:
        reset_to = jax.vmap(env.reset_to)
    else:
        reset_to = jax.vmap(lambda k, g, _: env.reset_to(k, g))
    return {
        "reset": jax.jit(jax.vmap(env.reset)),
        "reset_to": jax.jit(reset_to),
        # envs.parity's one simulator program per task: the scripted controller closed
        # loop ((obs, is_success, nan_resets) per step), open loop, one step from logged obs
        "scripted": lambda states: _without_reward(parity.scripted_rollout(env, states)),
        "replay": functools.partial(parity.replay, env),
        "step": jax.jit(env.step),
        "one_step": lambda obs, a: {
            k: v[:, 0] for k, v in parity.open_loop(env, obs, np.asarray(a)[:, None]).items()
        },
        "from_obs": jax.jit(jax.vmap(env.state_from_obs)),
    }


def _without_reward(out: tuple) -> tuple:
    obs, _, success, nans = out
    return obs, success, nans


def keys(n: int, seed: int = 0) -> jax.Array:
    return jax.random.split(jax.random.PRNGKey(seed), n)


def reset_many(task: str, ks: jax.Array):
    """`vmap(env.reset)` of any number of keys through one compiled program per task,
    N_REPLAY keys a call (a short last call padded with repeats): each reset batch size
    is a program of its own (trace, lower, compile), and every key's state is its own
    whatever batch it is reset in."""
    n = ks.shape[0]
    ks = ks[np.arange(-(-n // N_REPLAY) * N_REPLAY) % n]
    reset = programs(task)["reset"]
    parts = [reset(ks[i : i + N_REPLAY]) for i in range(0, ks.shape[0], N_REPLAY)]
    return jax.tree.map(lambda *xs: jnp.concatenate(xs)[:n], *parts)


def states_from_stock(task: str, episodes: list[dict]):
    """Our initial states with the goal and object position of stock episodes."""
    goals = jnp.asarray(np.stack([e["desired_goal"][0] for e in episodes]))
    if env_for(task).config.has_object:
        objs = jnp.asarray(np.stack([e["observation"][0, 3:5] for e in episodes]))
    else:
        objs = jnp.zeros((len(episodes), 2))
    return programs(task)["reset_to"](keys(len(episodes)), goals, objs)


@pytest.fixture(params=TASKS)
def task(request) -> str:
    return request.param


def once_per_session(tmp_path_factory, name: str, make):
    """`make(out_dir)` run once per test session, by whichever pytest-xdist worker asks
    first; the other workers wait for it (a file lock) and read its pickled result, so
    the tests that share it can run on any worker."""
    root = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        root = root.parent  # the session's own directory, above each worker's
    result = root / f"{name}.pkl"
    with open(root / f"{name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes
        if result.exists():
            with open(result, "rb") as f:
                return pickle.load(f)
        value = make(str(root / name))
        with open(f"{result}.tmp", "wb") as f:
            pickle.dump(value, f)
        os.replace(f"{result}.tmp", result)
        return value


# The shared Reach run is the crash tests' reference run (crash_runs.ARGS: Reach's ci
# schedule, PER + S-ICM, 2 seeds on 2 workers, 4 epochs), copied and carried on to
# REACH_EPOCHS, as a user extends a run: its first 4 epochs are the reference run's own,
# PER's beta horizon stays the 4 epochs planned at its start, and it compiles only its
# cycle program again (its buffer grows); the test round and the epoch's end are the
# reference run's, from the suite's compilation cache. The copy carries a crash's
# debris, which the resume must ignore (tests/test_cli.py): a save of epoch 5 that died
# half-way and a metrics line for epoch 5 written before it.
REACH_EPOCHS = 12  # x 16 episodes
DEBRIS = "5.orbax-checkpoint-tmp-1234567"  # orbax's temporary directory of a save
DEBRIS_SUCCESS = [-1.0, -1.0]  # the epoch-5 line's test success, never a real one


def _reach_run(reference: str, out: str):
    import json
    import shutil

    from crash_runs import ARGS

    from sicm_jax.run import parse
    from sicm_jax.runner import run

    shutil.copytree(reference, out)
    junk = os.path.join(out, "checkpoints", DEBRIS)
    os.makedirs(junk)
    with open(os.path.join(junk, "garbage"), "w") as f:
        f.write("not a checkpoint")
    with open(os.path.join(out, "metrics.jsonl")) as f:
        last = json.loads(f.read().splitlines()[-1])
    with open(os.path.join(out, "metrics.jsonl"), "a") as f:
        f.write(json.dumps({**last, "epoch": 5, "test_success": DEBRIS_SUCCESS}) + "\n")
    args = [a for a in ARGS if not a.startswith("epochs=")]
    config, options = parse([*args, f"epochs={REACH_EPOCHS}"])
    calls = []
    result = run(
        config,
        out,
        quiet=True,
        chunk_cycles=options["chunk_cycles"],
        tensorboard=options["tensorboard"],
        progress_fn=lambda episodes, row: calls.append((episodes, row)),
    )
    return result, out, calls


@pytest.fixture(scope="session")
def reach_run(tmp_path_factory, uninterrupted):
    """One CLI-equivalent DDPG+HER+PER+S-ICM run on Reach (crash_runs.ARGS carried on to
    REACH_EPOCHS: 2 seeds, 2 device workers, 16 episodes an epoch), with
    TensorBoard events and a progress_fn recording its calls, shared by the learning,
    logging, export, deployment and extension tests: (result, out, calls)."""
    make = functools.partial(_reach_run, uninterrupted[0])
    return once_per_session(tmp_path_factory, "reach_run", make)


def _uninterrupted(out: str):
    from crash_runs import run_cli

    res = run_cli(out)
    assert res.returncode == 0, res.stderr[-3000:]
    return out, res.stdout


@pytest.fixture(scope="session")
def uninterrupted(tmp_path_factory):
    """The crash tests' reference run (crash_runs.ARGS), uninterrupted: (out, stdout)."""
    return once_per_session(tmp_path_factory, "uninterrupted", _uninterrupted)


# ------------------------------------------------------------- pytest-xdist workers
TIMELINE = os.environ.get("SICM_TEST_TIMELINE")  # benchmarks/test_suite_time.py sets it


def _timeline(event: str, nodeid: str) -> None:
    """One line per test start and finish: worker, event, time, test (for the suite's
    timing script, which shows how busy each worker was and when each file ran)."""
    worker = os.environ.get("PYTEST_XDIST_WORKER", "main")
    with open(TIMELINE, "a") as f:
        f.write(f"{worker} {event} {time.time():.3f} {nodeid}\n")


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    """Runs where the test runs (the worker), around its setup, call and teardown."""
    if TIMELINE:
        _timeline("start", item.nodeid)
    yield
    if TIMELINE:
        _timeline("end", item.nodeid)


def pytest_xdist_auto_num_workers(config) -> int:
    """`-n auto` (pyproject's addopts): one worker per core, at most 4 (each holds its
    own compiled programs, a few GB)."""
    return max(1, min(os.cpu_count() or 1, 4))


def pytest_collection_modifyitems(config, items) -> None:
    """Files for `--dist loadfile` (each on one worker, its fixtures and cached programs
    with it), heaviest first (tests/file_order.py)."""
    heaviest_files_first(items)
