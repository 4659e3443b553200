"""Throughput of the whole jitted training cycle at the paper's update ratio
(8 episodes of 50 steps, then 40 updates of batch 1024 per cycle), for 1 and 5
vmapped seeds: env steps/s, updates/s, and the share of time spent in env stepping
(rollouts, buffer insert, normaliser) versus minibatch updates.

The share is measured by timing the same cycle with 1 update instead of 40:
t(40) = t_env + 40 u and t(1) = t_env + u give t_env and u.

    python benchmarks/train_throughput.py [--envs reach push] [--seeds 1 5]
"""

from __future__ import annotations

import envs  # noqa: F401  (XLA flags and log level: before JAX loads)

# isort: split

import argparse
import sys
import time

import jax
import report

from sicm_jax import cli, make_train, preset


def time_cycles(
    env: str, method: str, seeds: int, n_batches: int, n_cycles: int, workers: int, repeats: int
) -> float:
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
    step = jax.jit(jax.vmap(lambda s: trainer.cycles(s, n_cycles)))
    state, m = step(state)  # compile + fill the buffer a little
    jax.block_until_ready(m)
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        state, m = step(state)
        jax.block_until_ready(m)
        best = min(best, time.perf_counter() - t0)
    return best / n_cycles  # seconds per cycle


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
    p.add_argument("--out", default="benchmarks/results/train_throughput.json")
    args = p.parse_args(argv)
    rows = []
    for env in args.envs:
        for method in args.methods:
            for seeds in args.seeds:
                t40 = time_cycles(env, method, seeds, 40, args.cycles, args.workers, args.repeats)
                t1 = time_cycles(env, method, seeds, 1, args.cycles, args.workers, args.repeats)
                u = max((t40 - t1) / 39, 0.0)
                t_env = max(t1 - u, 0.0)
                row = {
                    "env": env,
                    "method": method,
                    "seeds": seeds,
                    "workers": args.workers,
                    "cycle_s": t40,
                    "env_steps_per_s": seeds * 8 * 50 / t40,
                    "updates_per_s": seeds * 40 / t40,
                    "env_share": t_env / t40,
                    "update_share": 40 * u / t40,
                    "epoch_s_paper": 50 * t40,
                }
                rows.append(row)
                print(
                    f"{env:6s} {method:16s} seeds {seeds}: cycle {t40:.2f}s  {row['env_steps_per_s']:7.0f} env steps/s  "
                    f"{row['updates_per_s']:6.1f} updates/s (x1024)  env {row['env_share']:.0%} / updates {row['update_share']:.0%}",
                    flush=True,
                )
    lines = [
        "| env | method | seeds | s / cycle | env steps/s | updates/s (batch 1024) | time in env | time in updates | paper epoch (50 cycles) |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['env']} | {r['method']} | {r['seeds']} | {r['cycle_s']:.2f} | {r['env_steps_per_s']:,.0f} | {r['updates_per_s']:.1f} | "
            f"{r['env_share']:.0%} | {r['update_share']:.0%} | {r['epoch_s_paper']:.0f} s |"
        )
    print()
    report.save("train_throughput.py", argv, args.out, rows, lines, jax=jax.__version__)
    return 0


if __name__ == "__main__":
    sys.exit(main())
