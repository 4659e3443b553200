"""One Push paper epoch (50 cycles of 8 episodes and 40 updates of batch 1024, five
test rounds of 80 episodes) with 5 vmapped seeds of DDPG+HER+S-ICM, through the real
runner (`sicm_jax.runner.run`: checkpoint, metrics, export), on whatever device JAX
picks: a GPU when the CUDA build of jax is installed (`pip install ".[cuda]"`), else
the CPU. Prints the device, the time to the first cycle (compiling), the epoch's wall
time, env steps/s and updates/s after the first chunk.

    python benchmarks/gpu_smoke.py
    python benchmarks/gpu_smoke.py --env reach --seeds 1 --cycles 10   # a short check on a CPU
"""

from __future__ import annotations

import _checkout  # noqa: F401  (this checkout's code, not an installed copy)

# isort: split

import envs  # noqa: F401  (XLA flags and log level: before JAX loads)

# isort: split

import argparse
import json
import os
import sys
import tempfile

import report

from sicm_jax import cli, preset


def main(argv: list[str] | None = None) -> int:
    p = cli.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--env", choices=["reach", "push", "pick_and_place"], default="push")
    p.add_argument("--method", default="ddpg_her_sicm")
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--cycles", type=int, default=50, help="cycles of the epoch (paper: 50)")
    p.add_argument("--out", default="benchmarks/results/gpu_smoke.json")
    args = p.parse_args(argv)
    if args.seeds < 1 or args.cycles < 10 or args.cycles % 10:
        p.error("--seeds must be >= 1 and --cycles a multiple of 10 (a test round every 10)")
    import jax  # only now: a bad flag costs no JAX start-up

    from sicm_jax import runner

    test_every = 10
    config = preset(
        args.method,
        env=args.env,
        schedule="paper",
        seeds=args.seeds,
        epochs=1,
        n_cycles=args.cycles,
        test_every=test_every,
    )
    device = jax.devices()[0]
    with tempfile.TemporaryDirectory() as tmp:
        timings = os.path.join(tmp, "timings.json")
        os.environ[runner.TIMINGS_ENV] = timings
        result = runner.run(config, os.path.join(tmp, "run"), quiet=True)
        with open(timings) as f:
            m = json.load(f)
    row = result.history[-1]
    chunk = 5  # the runner's default chunk_cycles
    after = config.n_cycles - chunk  # cycles run after the first (compiling) chunk
    steady = m["first_epoch"] - m["first_cycle"]  # includes the test rounds' env work
    out = {
        "device": f"{device.platform}: {device.device_kind}",
        "devices": len(jax.devices()),
        "env": args.env,
        "method": args.method,
        "seeds": args.seeds,
        "cycles": config.n_cycles,
        "to_first_cycle_s": m["first_cycle"] - m["run_start"],
        "epoch_wall_s": row["wall_time_s"],
        "env_steps_per_s": args.seeds * after * config.n_envs * 50 / steady,
        "updates_per_s": args.seeds * after * config.n_batches / steady,
        "test_success_mean": row["test_success_mean"],
    }
    lines = [
        f"{out['device']} ({out['devices']} devices): {args.env} {args.method} x{args.seeds} "
        f"seeds, {config.n_cycles} cycles",
        f"first cycle after {out['to_first_cycle_s']:.1f} s (compiling); epoch {out['epoch_wall_s']:.1f} s",
        f"after the first chunk: {out['env_steps_per_s']:,.0f} env steps/s, "
        f"{out['updates_per_s']:,.1f} updates/s (batch {config.batch_size}; test rounds included)",
    ]
    report.save("gpu_smoke.py", argv, args.out, [out], lines, jax=jax.__version__)
    return 0


if __name__ == "__main__":
    sys.exit(main())
