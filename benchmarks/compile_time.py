"""How long the README's quickstart takes to reach its first training cycle: cold (no
persistent compilation cache, every program compiled), then with a fresh cache twice
(the first run fills it, the second is warm), and warm once more with the trace cache
off (`SICM_NO_TRACE_CACHE=1`: the process traces and lowers every program again to find
it in the compilation cache, as before `sicm_jax.program_cache`). Each run is a fresh
process running the quickstart command itself; the runner writes its milestones'
wall-clock times (SICM_TIMINGS) and this script measures from the moment it starts the
process:

    imports      until the run starts (Python, JAX, MJX, the package)
    cycle start  until the first cycle is dispatched (its program ready: compiled or loaded)
    first cycle  until the first chunk of cycles has run (compiles the cycle program)
    first epoch  until the first epoch is done (also compiles the test and epoch-end)
    total        until the process exits

A cold run with the seeds vmapped (`SICM_SEED_BATCHING=vmap`, the runner's layout before
`train.over_seeds` ran them one after another on the CPU) is the reference for that
change.

Then, in one more fresh process with the warm caches, where the time to the first
cycle goes for the quickstart config, per program as the runner makes it: without the
trace cache, tracing (Python, JAX's vmap) and lowering to StableHLO, then compiling
(here: loading from the compilation cache); with it, reading the stored program, then
the same load.

    python benchmarks/compile_time.py                # the quickstart: env=reach schedule=small epochs=5
    python benchmarks/compile_time.py --args env=push schedule=small epochs=1
"""

from __future__ import annotations

import _checkout  # noqa: F401  (this checkout's code, not an installed copy)

# isort: split

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

import report

from sicm_jax import cli

QUICKSTART = ["env=reach", "schedule=small", "epochs=5"]


def one_run(args: list[str], env: dict[str, str], tmp: str, name: str) -> dict[str, float]:
    timings = os.path.join(tmp, f"{name}.json")
    out = os.path.join(tmp, f"run_{name}")
    env = {**env, "SICM_TIMINGS": timings}
    env.pop("TF_CPP_MIN_LOG_LEVEL", None)  # as a user's shell has it
    t0 = time.time()
    proc = subprocess.run(
        [sys.executable, "-m", "sicm_jax.run", *args, f"out_dir={out}", "quiet=true"],
        env=env,
        capture_output=True,
        text=True,
    )
    end = time.time()
    if proc.returncode != 0:
        raise SystemExit(f"{name}: the run failed:\n{proc.stderr[-2000:]}")
    with open(timings) as f:
        m = json.load(f)
    return {
        "imports_s": m["run_start"] - t0,
        "cycle_start_s": m["first_cycle_start"] - t0,
        "first_cycle_s": m["first_cycle"] - t0,
        "first_epoch_s": m["first_epoch"] - t0,
        "total_s": end - t0,
    }


def runner_programs(args: list[str], tmp: str) -> tuple:
    """The trainer, its initial state and its chunk programs (label, runner name, fn)
    for `sicm_jax.run` overrides `args`, as the runner makes them (run dir: `tmp`)."""
    import envs  # noqa: F401  (XLA flags, the cache: before JAX loads)

    # isort: split
    from sicm_jax.run import parse
    from sicm_jax.runner import pin_start
    from sicm_jax.train import make_train, over_seeds

    config, options = parse(args)
    config = pin_start(config.resolve(), tmp, resuming=False)  # the config the run trains
    trainer = make_train(config).trainer
    chunk = max(1, min(options["chunk_cycles"], config.test_every))
    # (label, name, fn, reads the replay buffer), as the runner makes them
    programs = (
        (
            f"cycles ({chunk})",
            f"cycles_{chunk}",
            over_seeds(lambda s: trainer.cycles(s, chunk)),
            True,
        ),
        ("test", "test", over_seeds(trainer.test), False),
    )
    return trainer, trainer.init_seeds(), programs


def stages(args: list[str], tmp: str) -> list[dict]:
    """Per program of the runner (cycles, test), as the runner makes it
    (`Trainer.program`): without the trace cache (traced, lowered and exported in
    memory, then compiled: a load from the compilation cache) and with it (read from
    the trace cache, then compiled: the same load)."""
    from sicm_jax.train import without_replay

    trainer, state, programs = runner_programs(args, tmp)
    rows = []
    for label, name, fn, reads_replay in programs:
        row = {"program": label.split(" ")[0]}
        arg = state if reads_replay else without_replay(state)
        for case, store in (("no_trace_cache", False), ("trace_cache", True)):
            trainer.store_programs = store
            program = trainer.program(name, fn, reads_replay)
            t0 = time.perf_counter()
            lowered = program.lower(arg)
            t1 = time.perf_counter()
            lowered.compile()
            t2 = time.perf_counter()
            row.update(
                {
                    f"{case}_get_s": t1 - t0,  # trace + lower + export, or read
                    f"{case}_compile_s": t2 - t1,
                    f"{case}_traced": program.traced,  # 0: read from the trace cache
                }
            )
        rows.append(row)
    return rows


def main(argv: list[str] | None = None) -> int:
    p = cli.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--args", nargs="+", default=QUICKSTART, help="sicm_jax.run overrides")
    p.add_argument("--out", default="benchmarks/results/compile_time.json")
    p.add_argument("--stages-only", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.stages_only:  # the child of the last measurement
        with tempfile.TemporaryDirectory() as tmp:
            print(json.dumps(stages(args.args, tmp)))
        return 0
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        base = {k: v for k, v in os.environ.items() if not k.startswith("JAX_COMPILATION")}
        cold = {**base, "SICM_NO_COMPILATION_CACHE": "1"}
        cache = {**base, "SICM_COMPILATION_CACHE": os.path.join(tmp, "xla")}
        cache.pop("SICM_NO_COMPILATION_CACHE", None)
        no_traces = {**cache, "SICM_NO_TRACE_CACHE": "1"}
        cases = (
            ("cold", cold),
            ("cold_seeds_vmapped", {**cold, "SICM_SEED_BATCHING": "vmap"}),
            ("filling_cache", cache),
            ("warm", cache),
            ("warm_no_trace_cache", no_traces),
        )
        for name, env in cases:
            row = {"case": name, **one_run(args.args, env, tmp, name)}
            rows.append(row)
            print(
                f"{name:14s} imports {row['imports_s']:5.1f} s  cycle start "
                f"{row['cycle_start_s']:5.1f} s  first cycle {row['first_cycle_s']:5.1f} s  "
                f"first epoch {row['first_epoch_s']:5.1f} s  total {row['total_s']:5.1f} s",
                flush=True,
            )
        child = subprocess.run(
            [sys.executable, __file__, "--stages-only", "--args", *args.args],
            env={k: v for k, v in cache.items() if k != "TF_CPP_MIN_LOG_LEVEL"},
            capture_output=True,
            text=True,
        )
        if child.returncode != 0:
            raise SystemExit(f"stages: failed:\n{child.stderr[-2000:]}")
        split = json.loads(child.stdout.strip().splitlines()[-1])
    lines = [
        f"sicm_jax.run {' '.join(args.args)}: seconds from the process start",
        "",
        "| cache | imports | first cycle starts | first chunk done | first epoch | total |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['case']} | {r['imports_s']:.1f} | {r['cycle_start_s']:.1f} | "
            f"{r['first_cycle_s']:.1f} | "
            f"{r['first_epoch_s']:.1f} | {r['total_s']:.1f} |"
        )
    lines += [
        "",
        "warm caches, one fresh process: seconds per program, as the runner makes it",
        "",
        "| program | no trace cache: trace + lower | compile (cache load) "
        "| trace cache: read | compile (cache load) |",
        "|---|---:|---:|---:|---:|",
    ]
    for r in split:
        lines.append(
            f"| {r['program']} | {r['no_trace_cache_get_s']:.1f} | "
            f"{r['no_trace_cache_compile_s']:.1f} | {r['trace_cache_get_s']:.1f} | "
            f"{r['trace_cache_compile_s']:.1f} |"
        )
    print()
    report.save(
        "compile_time.py", argv, args.out, rows, lines, run_args=args.args, warm_stages=split
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
