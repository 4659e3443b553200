"""A cost model of training on N workers, from measured single-worker numbers: when
would the gradient all-reduce dominate on a real network?

Per cycle, one worker spends t_env on its envs (rollouts, buffer insert, normaliser)
and 40 x u on updates (benchmarks/train_throughput.py measures both). With N workers
each update also averages the gradients of every network trained (the learner's actor
and critic, S-ICM's forward model): B bytes of float32 over all workers. A
recursive-doubling all-reduce takes log2(N) rounds, each sending B bytes and paying
one network latency per collective, so per update

    comm(N) = log2(N) x (B / bandwidth + collectives x latency).

Two ways to use more workers:
- strong scaling (this project's `n_workers`: the paper's global batch of 1024 and 8
  episodes per cycle are split over the workers): cycle(N) = (t_env + 40 u) / N +
  40 comm(N);
- weak scaling (the original HER code's MPI workers: each keeps its own batch and
  episodes, so N workers do N times the work per cycle): cycle(N) = t_env + 40 u +
  40 comm(N).

It prints both for N = 1, 2, 4, ... and the first N at which communication takes
more than half of a cycle. The model ignores the normaliser's all-reduce (two small
vectors per cycle), overlap of communication with compute, and contention for the
network; it is no substitute for a measurement on a cluster.

    python benchmarks/scaling_model.py [--measured benchmarks/results/train_throughput_scaling.json]
        [--bandwidth-gbps 10] [--latency-us 50]
"""

from __future__ import annotations

import _checkout  # noqa: F401  (this checkout's code, not an installed copy)

# isort: split

import envs  # noqa: F401  (XLA flags and log level: before JAX loads)

# isort: split

import argparse
import json
import math
import sys

import numpy as np
import report

from sicm_jax import cli, preset


def gradient_bytes(env: str, method: str) -> tuple[int, int]:
    """(float32 bytes averaged per update, all-reduce calls per update) of `method`:
    the networks its learner and S-ICM train, counted from their initial parameters.
    The learner averages its gradients and metrics in one all-reduce, S-ICM in
    another (sicm_jax.optim.pmean_tree)."""
    import jax

    from sicm_jax import make_train

    trainer = make_train(preset(method, env=env, schedule="paper", buffer_size=10_000)).trainer
    state = jax.eval_shape(trainer.init, jax.random.PRNGKey(0))
    trained = [getattr(state.learner, name) for name in ("actor", "critic")]
    collectives = 1
    if state.icm is not None:
        trained.append(state.icm.params)
        collectives += 1
    if hasattr(state.learner, "log_alpha"):  # SAC's temperature, in the learner's call
        trained.append(state.learner.log_alpha)
    n = sum(int(np.prod(x.shape)) for x in jax.tree.leaves(trained))
    return 4 * n, collectives


def model(row: dict, grad_bytes: int, collectives: int, bandwidth: float, latency: float):
    t_env = row["cycle_s"] * row["env_share"]
    u = row["cycle_s"] * row["update_share"] / 40
    out = []
    for k in range(11):
        n = 2**k
        comm = k * (grad_bytes / bandwidth + collectives * latency)
        strong = (t_env + 40 * u) / n + 40 * comm
        weak = t_env + 40 * u + 40 * comm
        out.append(
            {
                "workers": n,
                "comm_per_update_ms": 1e3 * comm,
                "strong_cycle_s": strong,
                "strong_speedup": row["cycle_s"] / strong,
                "strong_comm_share": 40 * comm / strong,
                "weak_cycle_s": weak,
                "weak_throughput_x": n * row["cycle_s"] / weak,
                "weak_comm_share": 40 * comm / weak,
            }
        )
    return out


def main(argv: list[str] | None = None) -> int:
    p = cli.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--measured", default="benchmarks/results/train_throughput_scaling.json")
    p.add_argument("--bandwidth-gbps", type=float, default=10.0)
    p.add_argument("--latency-us", type=float, default=50.0)
    p.add_argument("--out", default="benchmarks/results/scaling_model.json")
    args = p.parse_args(argv)
    try:
        with open(args.measured) as f:
            measured = json.load(f)
    except (OSError, ValueError) as e:
        p.error(f"cannot read --measured {args.measured}: {e}")
    singles = [r for r in measured["rows"] if r.get("workers", 1) == 1]
    if not singles:
        p.error(f"{args.measured} has no 1-worker row")
    import jax  # only now: a bad flag or --measured file costs no JAX start-up

    bandwidth = args.bandwidth_gbps * 1e9 / 8
    latency = args.latency_us * 1e-6
    rows, lines = [], []
    by_layout = {
        (r["env"], r["method"], r["seeds"], r.get("workers", 1), r.get("processes", 1)): r
        for r in measured["rows"]
    }
    for single in singles:
        grad, calls = gradient_bytes(single["env"], single["method"])
        table = model(single, grad, calls, bandwidth, latency)
        name = f"{single['env']} {single['method']} seeds {single['seeds']}"
        first = {
            kind: next((r["workers"] for r in table if r[f"{kind}_comm_share"] > 0.5), None)
            for kind in ("strong", "weak")
        }
        rows.append(
            {
                "run": name,
                "gradient_bytes": grad,
                "collectives_per_update": calls,
                "measured_cycle_s": single["cycle_s"],
                "comm_dominates_from": first,
                "table": table,
            }
        )
        lines += [
            f"{name}: {grad / 1e6:.2f} MB of gradients and {calls} all-reduces per update; "
            f"{args.bandwidth_gbps:g} Gb/s, {args.latency_us:g} us; measured 1 worker: "
            f"{single['cycle_s']:.2f} s per cycle ({single['env_share']:.0%} env)",
            "",
            "| workers | comm per update | strong: s / cycle | speedup | comm share "
            "| weak: s / cycle | throughput x | comm share |",
            "|---:|---:|---:|---:|---:|---:|---:|---:|",
        ]
        for r in table:
            lines.append(
                f"| {r['workers']} | {r['comm_per_update_ms']:.2f} ms | {r['strong_cycle_s']:.3f} "
                f"| {r['strong_speedup']:.1f} | {r['strong_comm_share']:.0%} "
                f"| {r['weak_cycle_s']:.2f} | {r['weak_throughput_x']:.0f} | {r['weak_comm_share']:.0%} |"
            )
        key = (single["env"], single["method"], single["seeds"])
        one, two = by_layout.get((*key, 2, 1)), by_layout.get((*key, 2, 2))
        if one and two:
            extra = (two["cycle_s"] - one["cycle_s"]) / 40
            rows[-1]["measured_two_process_ms_per_update"] = 1e3 * extra
            lines += [
                "",
                f"measured ({args.measured}): 2 workers in 2 processes take "
                f"{two['cycle_s']:.2f} s per cycle vs {one['cycle_s']:.2f} s in one process, "
                f"{1e3 * extra:.1f} ms more per update (gloo over loopback, both processes "
                "on the same cores) than the model's "
                f"{table[1]['comm_per_update_ms']:.2f} ms at N = 2",
            ]
        lines += [
            "",
            f"communication > half a cycle from N = {first['strong']} (strong scaling, the "
            f"global batch split) and N = {first['weak']} (weak scaling, each worker its own "
            "batch); log2(N) x bytes / bandwidth: "
            + (
                f"{math.log2(first['strong']) * grad / bandwidth * 1e3:.1f} ms per update at "
                f"N = {first['strong']}"
                if first["strong"]
                else "never within 1024 workers"
            ),
            "",
        ]
    report.save("scaling_model.py", argv, args.out, rows, lines, jax=jax.__version__)
    return 0


if __name__ == "__main__":
    sys.exit(main())
