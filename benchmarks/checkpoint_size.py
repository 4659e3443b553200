"""On-disk size of one checkpoint per task at `schedule=paper` (the paper's epochs), one
seed, the largest state (DDPG+HER+PER+S-ICM: sum-tree and forward model included):
with the replay buffer as allocated at the start (mostly zeros, which orbax's
compression shrinks) and full (its allocation filled with random values, so nothing
compresses: the size a long run reaches). Sizes scale linearly with `seeds`; a run
keeps `keep_checkpoints` (2) of them plus the best by test.

    python benchmarks/checkpoint_size.py [--envs reach push pick_and_place]
"""

from __future__ import annotations

import _checkout  # noqa: F401  (this checkout's code, not an installed copy)

# isort: split

import envs  # noqa: F401  (XLA flags and log level: before JAX loads)

# isort: split

import argparse
import os
import sys
import tempfile

import numpy as np
import report

from sicm_jax import cli, preset


def disk_bytes(path: str) -> int:
    return sum(os.path.getsize(os.path.join(d, f)) for d, _, files in os.walk(path) for f in files)


def filled(buffer, rng: np.random.Generator):
    """The buffer with every slot written: random values of each array's dtype."""
    import jax

    def fill(x):
        if np.issubdtype(x.dtype, np.floating):
            return rng.standard_normal(x.shape, dtype=np.float32).astype(x.dtype)
        return rng.integers(0, 2**15, x.shape).astype(x.dtype)

    data = jax.tree.map(fill, buffer.data)
    return buffer.replace(data=data, size=np.full_like(np.asarray(buffer.size), buffer.capacity))


def main(argv: list[str] | None = None) -> int:
    p = cli.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--envs", nargs="+", default=["reach", "push", "pick_and_place"])
    p.add_argument("--method", default="ddpg_her_per_sicm")
    p.add_argument("--out", default="benchmarks/results/checkpoint_size.json")
    args = p.parse_args(argv)
    import jax  # only now: a bad flag costs no JAX start-up

    from sicm_jax import make_train
    from sicm_jax.checkpoint import Checkpointer

    rows = []
    rng = np.random.default_rng(0)
    for env in args.envs:
        config = preset(args.method, env=env, schedule="paper", seeds=1)
        trainer = make_train(config).trainer
        state = trainer.init_seeds()
        array_bytes = sum(x.nbytes for x in jax.tree.leaves(state))
        sizes = {}
        with tempfile.TemporaryDirectory() as tmp:
            for name, s in (
                ("start", state),
                ("full", state.replace(buffer=filled(state.buffer, rng))),
            ):
                ckpt = Checkpointer(os.path.join(tmp, name))
                ckpt.save(1, s)
                ckpt.close()
                sizes[name] = disk_bytes(os.path.join(tmp, name, "1"))
        rows.append(
            {
                "env": env,
                "method": args.method,
                "epochs": config.epochs,
                "buffer_transitions": trainer.local_capacity * trainer.horizon,
                "state_array_bytes": array_bytes,
                "checkpoint_bytes_start": sizes["start"],
                "checkpoint_bytes_full": sizes["full"],
            }
        )
        print(
            f"{env}: {rows[-1]['buffer_transitions']:,} transitions; checkpoint "
            f"{sizes['start'] / 2**20:.1f} MiB at the start, {sizes['full'] / 2**20:.0f} MiB full",
            flush=True,
        )
        del state
    lines = [
        "| env | epochs (paper) | replay transitions | checkpoint at start | checkpoint, buffer full | 3 kept (last 2 + best), full |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['env']} | {r['epochs']} | {r['buffer_transitions']:,} | "
            f"{r['checkpoint_bytes_start'] / 2**20:.1f} MiB | {r['checkpoint_bytes_full'] / 2**20:,.0f} MiB | "
            f"{3 * r['checkpoint_bytes_full'] / 2**30:.1f} GiB |"
        )
    print()
    report.save("checkpoint_size.py", argv, args.out, rows, lines, jax=jax.__version__, seeds=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
