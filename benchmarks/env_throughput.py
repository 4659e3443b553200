"""Env steps/s of our MJX Fetch envs against Gymnasium-Robotics FetchX-v4, in one run.

One env step is one 25 Hz control step. Measured, on the same machine and in the same
run: our envs vmapped under jit at several batch sizes, on one XLA device and split
over all host devices with shard_map; FetchX-v4 in this process; and Gymnasium's
AsyncVectorEnv over 2 worker processes. Actions are uniform random; every env is reset
after 50 steps (the reset is included in the time).

    python benchmarks/env_throughput.py                      # full table
    python benchmarks/env_throughput.py --tasks push --batch-sizes 64 1024
"""

from __future__ import annotations

import _checkout  # noqa: F401  (this checkout's code, not an installed copy)

# isort: split

import envs  # noqa: F401  (XLA flags and log level: before JAX loads)

# isort: split

import argparse
import json
import os
import platform
import sys
import time

import numpy as np

from sicm_jax import cli

GYM_IDS = {
    "reach": "FetchReach-v4",
    "push": "FetchPush-v4",
    "pick_and_place": "FetchPickAndPlace-v4",
}


def mjx_steps_per_second(task: str, batch: int, n_devices: int, repeats: int) -> dict:
    import jax

    from envs import parallel

    env = envs.make(task)
    horizon = env.episode_length

    def episodes(keys):
        def one(key):
            k_reset, k_act = jax.random.split(key)
            state = env.reset(k_reset)

            def body(s, k):
                a = jax.random.uniform(k, (env.action_size,), minval=-1.0, maxval=1.0)
                s = env.step(s, a)
                return s, s.metrics["nan_resets"]

            _, nans = jax.lax.scan(body, state, jax.random.split(k_act, horizon))
            return nans[-1]

        return jax.vmap(one)(keys)

    run = jax.jit(parallel.shard_batched(episodes, n_devices))
    keys = parallel.put_batched(jax.random.split(jax.random.PRNGKey(0), batch), n_devices)
    t0 = time.perf_counter()
    jax.block_until_ready(run(keys))
    compile_s = time.perf_counter() - t0
    times = []
    for r in range(repeats):
        keys = parallel.put_batched(jax.random.split(jax.random.PRNGKey(r + 1), batch), n_devices)
        t0 = time.perf_counter()
        nans = jax.block_until_ready(run(keys))
        times.append(time.perf_counter() - t0)
    best = min(times)
    return {
        "impl": "mjx",
        "task": task,
        "batch": batch,
        "devices": n_devices,
        "steps_per_s": batch * horizon / best,
        "compile_s": compile_s,
        "nan_resets": int(np.asarray(nans).sum()),
    }


def _quiet_gym():
    import warnings

    import gymnasium as gym
    import gymnasium_robotics

    warnings.filterwarnings("ignore")
    gym.register_envs(gymnasium_robotics)
    return gym


def _make_gym_env(env_id: str):
    def thunk():
        gym = _quiet_gym()
        return gym.make(env_id)

    return thunk


def gym_steps_per_second(task: str, n_steps: int) -> dict:
    env = _make_gym_env(GYM_IDS[task])()
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    t0 = time.perf_counter()
    for i in range(n_steps):
        env.step(rng.uniform(-1, 1, 4).astype(np.float32))
        if (i + 1) % 50 == 0:
            env.reset()
    dt = time.perf_counter() - t0
    return {
        "impl": "gymnasium",
        "task": task,
        "batch": 1,
        "devices": 1,
        "steps_per_s": n_steps / dt,
    }


def gym_vector_steps_per_second(task: str, n_steps: int, n_procs: int = 2) -> dict:
    gym = _quiet_gym()
    venv = gym.vector.AsyncVectorEnv([_make_gym_env(GYM_IDS[task]) for _ in range(n_procs)])
    rng = np.random.default_rng(0)
    venv.reset(seed=0)
    iters = n_steps // n_procs
    t0 = time.perf_counter()
    for _ in range(iters):
        venv.step(rng.uniform(-1, 1, (n_procs, 4)).astype(np.float32))  # autoresets at 50
    dt = time.perf_counter() - t0
    venv.close()
    return {
        "impl": f"gymnasium AsyncVectorEnv x{n_procs} processes",
        "task": task,
        "batch": n_procs,
        "devices": 1,
        "steps_per_s": iters * n_procs / dt,
    }


def main(argv: list[str] | None = None) -> None:
    p = cli.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--tasks", nargs="+", default=list(GYM_IDS), choices=list(GYM_IDS))
    p.add_argument("--batch-sizes", nargs="+", type=int, default=[1, 16, 64, 256, 1024])
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--gym-steps", type=int, default=5000)
    p.add_argument("--out", default="benchmarks/results/env_throughput.json")
    args = p.parse_args(argv)
    import jax  # only now: a bad flag costs no JAX start-up

    from envs import parallel

    n_dev = len(jax.devices())
    rows = []
    for task in args.tasks:
        rows.append(gym_steps_per_second(task, args.gym_steps))
        rows.append(gym_vector_steps_per_second(task, args.gym_steps))
        for batch in args.batch_sizes:
            for devices in sorted({1, parallel.usable_devices(batch)}):
                rows.append(mjx_steps_per_second(task, batch, devices, args.repeats))
                print(_fmt(rows[-1]), flush=True)
        for r in rows:
            if r["task"] == task and r["impl"] != "mjx":
                print(_fmt(r), flush=True)

    print("\n" + table(rows))
    meta = {
        "command": "python "
        + " ".join([sys.argv[0], *(argv if argv is not None else sys.argv[1:])]),
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores",
        "host_devices": n_dev,
        "jax": jax.__version__,
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "time": time.strftime("%Y-%m-%d %H:%M:%S"),
    }
    os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
    with open(args.out, "w") as f:
        json.dump({"meta": meta, "rows": rows}, f, indent=2)
    print(f"\nwrote {args.out}")


def _fmt(r: dict) -> str:
    return f"{r['task']:15s} {r['impl']:38s} batch {r['batch']:5d} devices {r['devices']}  {r['steps_per_s']:9.0f} steps/s"


def table(rows: list[dict]) -> str:
    """Markdown table: one row per (task, impl, batch, devices), with the ratio to the
    2-process Gymnasium vector env of the same task."""
    ref = {
        r["task"]: r["steps_per_s"]
        for r in rows
        if r["impl"].startswith("gymnasium AsyncVectorEnv")
    }
    lines = [
        "| task | implementation | batch | devices | env steps/s | x 2-proc Gymnasium |",
        "|---|---|---:|---:|---:|---:|",
    ]
    for r in rows:
        ratio = r["steps_per_s"] / ref[r["task"]] if r["task"] in ref else float("nan")
        lines.append(
            f"| {r['task']} | {r['impl']} | {r['batch']} | {r['devices']} | {r['steps_per_s']:,.0f} | {ratio:.2f} |"
        )
    return "\n".join(lines)


if __name__ == "__main__":
    main()
