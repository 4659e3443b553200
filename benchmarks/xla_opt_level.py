"""What XLA's backend optimisation level (`--xla_backend_optimization_level`; XLA's
default, when it is unset, is 3) costs and saves here: per program of the runner (the cycle chunk and the test
round), the seconds to trace and lower, to compile with no cache, and to run (the
first call and a repeat), and whether its results equal the default level's bit for
bit. Each level runs in a fresh process with no compilation or trace cache, so every
program is compiled, as on a fresh machine.

    python benchmarks/xla_opt_level.py            # the quickstart, then Push at the paper schedule
    python benchmarks/xla_opt_level.py --levels default 3 2 1 0 --configs quickstart
    python benchmarks/xla_opt_level.py --levels default xla_llvm_disable_expensive_passes=true

A variant that starts with `xla_` is a set of XLA flags (comma-separated, without their
`--`) added at the default level instead of a level: the same measurement for other
compile-time knobs.

Why it matters: XLA's CPU compile time is mostly LLVM's, and the level sets LLVM's
optimisation; the test suite and the quickstart are compile-bound, the paper runs are
not. The results change in the last bits (LLVM contracts different multiply-adds), so
a run and its resume must use one level (the trace cache keys on XLA_FLAGS).
"""

from __future__ import annotations

import _checkout  # noqa: F401  (this checkout's code, not an installed copy)

# isort: split

import argparse
import hashlib
import json
import os
import subprocess
import sys
import tempfile
import time

import report
from compile_time import runner_programs

from sicm_jax import cli

FLAG = "--xla_backend_optimization_level"
CONFIGS = {
    "quickstart": ["env=reach", "schedule=small", "epochs=5"],
    # the Push cell of Table I (5 seeds, 2 workers), with a smaller replay buffer
    "push_paper": [
        "env=push",
        "schedule=paper",
        "seeds=5",
        "method=ddpg_her_sicm",
        "buffer_size=100000",
    ],
}


def measure(args: list[str]) -> list[dict]:
    """In this process: each runner program traced, lowered, compiled and run twice."""
    import jax
    import numpy as np

    from sicm_jax.train import without_replay

    with tempfile.TemporaryDirectory() as tmp:
        _, full, programs = runner_programs(args, tmp)
        rows = []
        for name, _, fn, reads_replay in programs:
            state = full if reads_replay else without_replay(full)
            t0 = time.perf_counter()
            lowered = jax.jit(fn).lower(state)
            t1 = time.perf_counter()
            compiled = lowered.compile()
            t2 = time.perf_counter()
            jax.block_until_ready(compiled(state))
            t3 = time.perf_counter()
            out = jax.block_until_ready(compiled(state))
            t4 = time.perf_counter()
            digest = hashlib.sha256()
            for leaf in jax.tree.leaves(out):
                digest.update(np.asarray(leaf).tobytes())
            rows.append(
                {
                    "program": name,
                    "lower_s": t1 - t0,
                    "compile_s": t2 - t1,
                    "run_first_s": t3 - t2,
                    "run_again_s": t4 - t3,
                    "digest": digest.hexdigest()[:16],
                }
            )
    return rows


def in_fresh_process(args: list[str], level: str) -> list[dict]:
    """`level` "default": the flag unset, as every run has it unless told otherwise;
    "xla_flag=value[,xla_flag=value]": those flags at the default level."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_COMPILATION")}
    flags = [f for f in env.get("XLA_FLAGS", "").split() if not f.startswith(FLAG)]
    if level.startswith("xla_"):
        flags += [f"--{f}" for f in level.split(",")]
    elif level != "default":
        flags.append(f"{FLAG}={level}")
    env.update(
        XLA_FLAGS=" ".join(flags),
        SICM_NO_COMPILATION_CACHE="1",
        SICM_NO_TRACE_CACHE="1",
    )
    child = subprocess.run(
        [sys.executable, __file__, "--child", *args], env=env, capture_output=True, text=True
    )
    if child.returncode != 0:
        raise SystemExit(f"level {level}: failed:\n{child.stderr[-3000:]}")
    return json.loads(child.stdout.strip().splitlines()[-1])


def _level(text: str) -> str:
    flags = text.split(",")
    if all(f.startswith("xla_") and "=" in f for f in flags):
        return text
    if text != "default" and text not in ("0", "1", "2", "3"):
        raise argparse.ArgumentTypeError(
            f"a level is 0, 1, 2, 3 or default, or XLA flags xla_...=value[,...], got {text!r}"
        )
    return text


def main(argv: list[str] | None = None) -> int:
    p = cli.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument(
        "--levels",
        nargs="+",
        type=_level,
        default=["default", "2", "1"],
        help="0-3, default (unset) or xla_flag=value[,...]; the first is the reference",
    )
    p.add_argument("--configs", nargs="+", choices=sorted(CONFIGS), default=list(CONFIGS))
    p.add_argument("--out", default="benchmarks/results/xla_opt_level.json")
    p.add_argument("--child", nargs=argparse.REMAINDER, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.child is not None:
        print(json.dumps(measure(args.child)))
        return 0
    rows = []
    for name in args.configs:
        reference = None
        for level in args.levels:
            got = in_fresh_process(CONFIGS[name], level)
            reference = reference or {r["program"]: r["digest"] for r in got}
            for r in got:
                r.update(
                    config=name, level=level, same_as_first=r["digest"] == reference[r["program"]]
                )
                rows.append(r)
                print(
                    f"{name:10s} {level:7s} {r['program']:11s} lower {r['lower_s']:5.1f} s  "
                    f"compile {r['compile_s']:5.1f} s  run {r['run_first_s']:6.2f} / "
                    f"{r['run_again_s']:6.2f} s  same results: {r['same_as_first']}",
                    flush=True,
                )
    lines = [
        f"XLA backend optimisation level, no caches; results compared with level {args.levels[0]}",
        "",
        "| config | level | program | trace + lower s | compile s | run s (first / again) | same results |",
        "|---|---:|---|---:|---:|---:|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['config']} | {r['level']} | {r['program']} | {r['lower_s']:.1f} | "
            f"{r['compile_s']:.1f} | {r['run_first_s']:.2f} / {r['run_again_s']:.2f} | "
            f"{'yes' if r['same_as_first'] else 'no'} |"
        )
    print()
    report.save("xla_opt_level.py", argv, args.out, rows, lines, configs=CONFIGS)
    return 0


if __name__ == "__main__":
    sys.exit(main())
