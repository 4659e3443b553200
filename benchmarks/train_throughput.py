"""Throughput of the whole jitted training cycle at the paper's update ratio
(8 episodes of 50 steps, then 40 updates of batch 1024 per cycle), for 1 and 5
vmapped seeds: env steps/s, updates/s, and the share of time spent in env stepping
(rollouts, buffer insert, normaliser) versus minibatch updates.

The share is measured by timing the same cycle with 1 update instead of 40:
t(40) = t_env + 40 u and t(1) = t_env + u give t_env and u.

`--scaling` times the same cycle (the same global batch and episodes per cycle) on 1
worker, on 2 workers in one process (2 host devices) and on 2 workers in two
processes (one device each, jax.distributed with gloo), side by side, each layout in
fresh processes so that each gets its own device count.

    python benchmarks/train_throughput.py [--envs reach push] [--seeds 1 5]
    python benchmarks/train_throughput.py --scaling --envs push --methods ddpg_her --seeds 1
    python benchmarks/train_throughput.py --envs push --seeds 3 --no-share \\
        --methods ddpg_her ddpg_her_sicm td3_her td3_her_sicm sac_her sac_her_sicm
    python benchmarks/train_throughput.py --envs push --methods ddpg_her_sicm --seeds 5 \\
        --no-share --seed-batching map vmap   # the runner's layouts side by side

`--seed-batching` picks how the seeds share a program (`sicm_jax.train.over_seeds`:
"map" one after another, the runner's default on the CPU; "vmap" batched); without
it, the runner's default.
"""

from __future__ import annotations

import _checkout  # noqa: F401  (this checkout's code, not an installed copy)

# isort: split

import envs  # noqa: F401  (XLA flags and log level: before JAX loads)

# isort: split

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

import report

from sicm_jax import cli, preset
from sicm_jax.launch import free_port

LAYOUTS = [(1, 1), (2, 1), (2, 2)]  # (workers, processes)


def time_cycles(
    env: str,
    method: str,
    seeds: int,
    n_batches: int,
    n_cycles: int,
    workers: int,
    repeats: int,
    how: str | None = None,
) -> float:
    import jax

    from sicm_jax import make_train
    from sicm_jax.train import over_seeds

    cfg = preset(
        method,
        env=env,
        schedule="paper",
        seeds=seeds,
        n_batches=n_batches,
        n_workers=workers,
        buffer_size=200_000,
    )
    trainer = make_train(cfg).trainer
    state = trainer.init_seeds()
    step = jax.jit(over_seeds(lambda s: trainer.cycles(s, n_cycles), how))  # as the runner
    state, m = step(state)  # compile + fill the buffer a little
    jax.block_until_ready(m)
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        state, m = step(state)
        jax.block_until_ready(m)
        best = min(best, time.perf_counter() - t0)
    return best / n_cycles  # seconds per cycle


def _share(x: float) -> str:
    return "-" if x != x else f"{x:.0%}"  # NaN: not measured (--no-share)


def _measure(args) -> list[dict]:
    from sicm_jax.train import seed_batching

    rows = []
    for env in args.envs:
        for method in args.methods:
            for seeds, how in ((n, h) for n in args.seeds for h in args.seed_batching):
                run = (env, method, seeds)
                knobs = (args.cycles, args.workers, args.repeats, how)
                t40 = time_cycles(*run, 40, *knobs)
                if args.no_share:  # one program per method: compute per epoch only
                    t_env = u = float("nan")
                else:
                    t1 = time_cycles(*run, 1, *knobs)
                    u = max((t40 - t1) / 39, 0.0)
                    t_env = max(t1 - u, 0.0)
                row = {
                    "env": env,
                    "method": method,
                    "seeds": seeds,
                    "seed_batching": seed_batching(how),
                    "workers": args.workers,
                    "processes": args.processes,
                    "cycle_s": t40,
                    "env_steps_per_s": seeds * 8 * 50 / t40,
                    "updates_per_s": seeds * 40 / t40,
                    "env_share": t_env / t40,
                    "update_share": 40 * u / t40,
                    "epoch_s_paper": 50 * t40,
                }
                rows.append(row)
                if args.result is None:
                    print(
                        f"{env:6s} {method:16s} seeds {seeds} ({row['seed_batching']}): cycle {t40:.2f}s  {row['env_steps_per_s']:7.0f} env steps/s  "
                        f"{row['updates_per_s']:6.1f} updates/s (x1024)  env {_share(row['env_share'])} / updates {_share(row['update_share'])}",
                        flush=True,
                    )
    return rows


def _layout(args, workers: int, processes: int) -> list[dict]:
    """The measurement in fresh processes: `processes` of them, `workers` in all."""
    common = ["--envs", *args.envs, "--methods", *args.methods]
    common += ["--seeds", *map(str, args.seeds), "--cycles", str(args.cycles)]
    common += ["--repeats", str(args.repeats), "--workers", str(workers)]
    common += ["--no-share"] if args.no_share else []
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    env["SICM_CPU_DEVICES"] = str(workers // processes)
    port = free_port()
    with tempfile.TemporaryDirectory() as tmp:
        result = os.path.join(tmp, "rows.json")
        procs = []
        for k in range(processes):
            group = ["--processes", str(processes)]
            if processes > 1:
                group += ["--coordinator", f"localhost:{port}", "--process-id", str(k)]
            cmd = [sys.executable, __file__, *common, *group, "--result", result]
            procs.append(subprocess.Popen(cmd, env=env))
        codes = [p.wait() for p in procs]
        if any(codes):
            raise SystemExit(f"error: layout {workers} workers / {processes} processes: {codes}")
        with open(result) as f:
            return json.load(f)


def main(argv: list[str] | None = None) -> int:
    p = cli.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--envs", nargs="+", default=["reach", "push"])
    p.add_argument("--methods", nargs="+", default=["ddpg_her", "ddpg_her_sicm", "ddpg_her_per"])
    p.add_argument("--seeds", nargs="+", type=int, default=[1, 5])
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--cycles", type=int, default=3)
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument(
        "--no-share",
        action="store_true",
        help="skip the 1-update timing (the env / update split): half the compiles",
    )
    p.add_argument(
        "--out", default=None, help="default benchmarks/results/train_throughput[_scaling].json"
    )
    p.add_argument(
        "--seed-batching",
        nargs="+",
        default=[None],
        choices=["map", "vmap"],
        help="how seeds share a program (default: the runner's)",
    )
    p.add_argument("--scaling", action="store_true", help="1, 2 (one process), 2 (two) workers")
    # one process of a --scaling layout (internal)
    p.add_argument("--processes", type=int, default=1, help=argparse.SUPPRESS)
    p.add_argument("--coordinator", default=None, help=argparse.SUPPRESS)
    p.add_argument("--process-id", type=int, default=0, help=argparse.SUPPRESS)
    p.add_argument("--result", default=None, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    import jax  # only now: a bad flag costs no JAX start-up

    if args.result is not None:  # a child of --scaling: measure, process 0 reports
        from sicm_jax import distributed

        group = distributed.ProcessGroup(args.coordinator, args.processes, args.process_id)
        distributed.initialize(group.validate())
        rows = _measure(args)
        if args.process_id == 0:
            with open(args.result, "w") as f:
                json.dump(rows, f)
        return 0
    if args.scaling:
        rows = []
        for workers, processes in LAYOUTS:
            rows += _layout(args, workers, processes)
            print(f"done: {workers} workers in {processes} process(es)", flush=True)
        base = {
            (r["env"], r["method"], r["seeds"]): r["cycle_s"] for r in rows if r["workers"] == 1
        }
        for r in rows:
            r["speedup"] = base[r["env"], r["method"], r["seeds"]] / r["cycle_s"]
    else:
        rows = _measure(args)
    lines = [
        "| env | method | seeds | seeds as | workers | processes | s / cycle | env steps/s | updates/s (batch 1024) | time in env | time in updates | paper epoch (50 cycles) |",
        "|---|---|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['env']} | {r['method']} | {r['seeds']} | {r['seed_batching']} | {r['workers']} | {r['processes']} | {r['cycle_s']:.2f} | "
            f"{r['env_steps_per_s']:,.0f} | {r['updates_per_s']:.1f} | "
            f"{_share(r['env_share'])} | {_share(r['update_share'])} | {r['epoch_s_paper']:.0f} s |"
        )
    if args.out is None:
        name = "train_throughput_scaling.json" if args.scaling else "train_throughput.json"
        args.out = os.path.join("benchmarks", "results", name)
    print()
    report.save("train_throughput.py", argv, args.out, rows, lines, jax=jax.__version__)
    return 0


if __name__ == "__main__":
    sys.exit(main())
