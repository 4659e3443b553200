"""python -m sicm_jax.launch --processes N [--port P] -- key=value ...

Start one multi-process run of `sicm_jax.run` as N local processes (JAX's distributed
runtime, gloo collectives on CPU): process 0 hosts the coordinator on localhost:P, and
each process gets `n_workers / N` host devices (SICM_CPU_DEVICES) as its workers. The
overrides are those of `sicm_jax.run`; the same command resumes a stopped run.

Ctrl-C or SIGTERM (as a scheduler sends) is forwarded to every process: all stop at
the same chunk boundary, and each saves its part of the interrupted epoch. When one
process fails, the others fail in their next collective and exit; any still running
`--grace` seconds later are killed. The exit code is 0 when all succeeded, 130 (SIGINT)
or 143 (SIGTERM) when the run was interrupted, otherwise the lowest-numbered failed
process's.

On a cluster, start one `python -m sicm_jax.run ...` per process yourself, with
coordinator=HOST:PORT num_processes=N process_id=K (or SICM_COORDINATOR,
SICM_NUM_PROCESSES, SICM_PROCESS_ID), or under SLURM `srun` with coordinator=slurm
(JAX reads SLURM's environment); see README "Several processes".
"""

from __future__ import annotations

import argparse
import os
import signal
import socket
import subprocess
import sys
import time

from envs.platform import DEVICE_COUNT_FLAG
from sicm_jax.cli import ArgumentParser


def free_port() -> int:
    """A TCP port nothing listens on now (the coordinator binds it a moment later)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


def commands(processes: int, port: int, overrides: list[str]) -> list[list[str]]:
    """The `sicm_jax.run` command line of each process."""
    group = [f"coordinator=localhost:{port}", f"num_processes={processes}"]
    return [
        [sys.executable, "-m", "sicm_jax.run", *overrides, *group, f"process_id={k}"]
        for k in range(processes)
    ]


INTERRUPTED = (130, 143)  # a run stopped and saved on SIGINT, SIGTERM


def _exit_code(codes: list[int | None]) -> int:
    done = [c for c in codes if c is not None]
    if done and all(c == 0 for c in done) and len(done) == len(codes):
        return 0
    stopped = [c for c in done if c in INTERRUPTED]
    if stopped:
        return stopped[0]
    failed = [c for c in done if c != 0]
    if not failed:
        return 1
    return failed[0] if failed[0] > 0 else 128 - failed[0]  # killed by signal N: 128 + N


def launch(processes: int, overrides: list[str], port: int | None = None, grace: float = 90.0):
    """Run the processes to the end; returns the exit code (see the module docstring)."""
    from sicm_jax.run import UsageError, parse

    try:
        config, _ = parse([*overrides, "coordinator=localhost:1", f"num_processes={processes}"])
    except UsageError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    env = dict(os.environ)
    env["SICM_CPU_DEVICES"] = str(config.n_workers // processes)
    # an inherited device count (e.g. from a parent that imported sicm_jax) would win
    flags = env.get("XLA_FLAGS", "").split()
    env["XLA_FLAGS"] = " ".join(f for f in flags if not f.startswith(DEVICE_COUNT_FLAG))
    port = port or free_port()
    # Own sessions: a terminal's Ctrl-C reaches them once, through `forward`, not twice.
    procs = [
        subprocess.Popen(cmd, env=env, start_new_session=True)
        for cmd in commands(processes, port, overrides)
    ]

    def forward(signum, _frame):
        for p in procs:
            if p.poll() is None:
                p.send_signal(signum)

    old = {s: signal.signal(s, forward) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        first_failure = None
        while any(p.poll() is None for p in procs):
            codes = [p.poll() for p in procs]
            if first_failure is None and any(c not in (None, 0, *INTERRUPTED) for c in codes):
                first_failure = time.monotonic()
            if first_failure is not None and time.monotonic() - first_failure > grace:
                for k, p in enumerate(procs):
                    if p.poll() is None:
                        print(f"launch: killing process {k}, still running", file=sys.stderr)
                        p.kill()
            time.sleep(0.2)
    finally:
        for s, h in old.items():
            signal.signal(s, h)
    return _exit_code([p.returncode for p in procs])


def main(argv: list[str] | None = None) -> int:
    parser = ArgumentParser(
        prog="python -m sicm_jax.launch",
        description=__doc__.split("\n\n")[1],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--processes", type=int, required=True, help="local processes, >= 1")
    parser.add_argument("--port", type=int, default=None, help="coordinator port (default: free)")
    parser.add_argument(
        "--grace", type=float, default=90.0, help="seconds before killing survivors of a failure"
    )
    parser.add_argument("overrides", nargs="*", help="sicm_jax.run's key=value overrides")
    args = parser.parse_args(argv)
    if args.processes < 1:
        parser.error(f"--processes must be >= 1, got {args.processes}")
    if args.port is not None and not 0 < args.port < 65536:
        parser.error(f"--port must be in 1-65535, got {args.port}")
    for key in ("coordinator", "num_processes", "process_id"):
        if any(a.split("=", 1)[0] == key for a in args.overrides):
            parser.error(f"{key}= is set by the launcher; leave it out")
    return launch(args.processes, args.overrides, args.port, args.grace)


if __name__ == "__main__":
    sys.exit(main())
