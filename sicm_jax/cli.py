"""What every command line here shares: bad input ends with exit code 2 and one line
saying what is wrong (argparse's default prints the whole usage block first), and
Ctrl-C (SIGINT) or SIGTERM during a run ends it at a chunk boundary with exit code 130
or 143, as a shell reports those signals (`RunInterrupted`).
Imports nothing heavy (no JAX), so `--help` and argument errors are fast."""

from __future__ import annotations

import argparse
import os
import shlex
import signal
import sys
from collections.abc import Sequence
from typing import NoReturn


class ArgumentParser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        print(f"{self.prog}: error: {message} (see --help)", file=sys.stderr)
        sys.exit(2)


def add_by_seed_option(parser: argparse.ArgumentParser) -> None:
    """The campaign scripts' --by-seed (`sicm_jax.runner.run_cell`)."""
    parser.add_argument(
        "--by-seed",
        action="store_true",
        help="run each seed of a cell alone (RUN/seed{k}/), one after another, and write the "
        "cell's log from theirs once all have finished; a cell that has a seed's directory "
        "always goes on this way",
    )
    parser.add_argument(
        "--only-seed",
        type=int,
        nargs="+",
        default=None,
        metavar="K",
        help="with --by-seed (implied): run only these seeds of each cell now, so that a "
        "session runs what it can finish (a seed's checkpoints stay on its machine); the "
        "cell's log is written once all its seeds have run",
    )


def check_only_seeds(
    parser: argparse.ArgumentParser, only: Sequence[int] | None, seeds: Sequence[int]
) -> None:
    """--only-seed's seeds must exist in every cell selected (`seeds`: each cell's seed
    count): a seed past a cell's count would run nothing and say nothing."""
    if only is None:
        return
    fewest = min(seeds, default=0)
    bad = sorted({k for k in only if not 0 <= k < fewest})
    if bad:
        parser.error(
            f"--only-seed {' '.join(map(str, bad))}: the cells selected have seeds 0-{fewest - 1}"
            if fewest
            else "--only-seed: no cell selected"
        )


def add_summary_options(parser: argparse.ArgumentParser, thresholds: list[float]) -> None:
    """--thresholds and --plateau of the curve commands (`experiments.summary`)."""
    parser.add_argument(
        "--thresholds",
        type=float,
        nargs="*",
        default=thresholds,
        help="print each run's first test round at these success levels, per seed and for "
        "the mean over seeds, and the round the mean first held each 2 rounds running "
        f"(default: {' '.join(map(str, thresholds)) or 'none'})",
    )
    parser.add_argument(
        "--plateau",
        type=int,
        nargs=2,
        action="append",
        default=[],
        metavar=("FROM", "TO"),
        help="print each run's mean test success over its test rounds between FROM and TO "
        "training episodes (repeatable)",
    )


def check_plateaus(parser: argparse.ArgumentParser, plateaus: Sequence[Sequence[int]]) -> None:
    """A --plateau range must run forward from 0 (a reversed one would hold no round)."""
    for first, last in plateaus:
        if not 0 <= first <= last:
            parser.error(f"--plateau {first} {last}: needs 0 <= FROM <= TO")


def first_line(error: BaseException) -> str:
    """An exception's first message line (its type name if it has none): what a
    one-line error report shows of a long library message."""
    text = str(error).strip()
    return text.splitlines()[0] if text else type(error).__name__


class RunInterrupted(Exception):
    """Ctrl-C (SIGINT) or SIGTERM (a scheduler's preemption): the run stopped at a chunk
    boundary, after `cycle` of epoch `epoch`'s cycles, and saved its state there
    (`out_dir/partial_epoch`). `exit_code` is 128 + the signal's number."""

    def __init__(
        self, out_dir: str, epoch: int, cycle: int, n_cycles: int, signum: int = signal.SIGINT
    ):
        self.out_dir, self.epoch, self.cycle = out_dir, epoch, cycle
        self.exit_code = 128 + int(signum)
        by = "" if signum == signal.SIGINT else f" by {signal.Signals(signum).name}"
        super().__init__(
            f"interrupted{by} in epoch {epoch} after cycle {cycle} of {n_cycles}; saved there "
            f"({os.path.join(out_dir, 'partial_epoch')}): the same command resumes from "
            "that cycle, identically"
        )


def report_interrupt(error: RunInterrupted, command: Sequence[str]) -> int:
    """Print where an interrupted run saved itself and the command that resumes it;
    return its exit code (130 for SIGINT, 143 for SIGTERM)."""
    print(f"{error}\nresume: {shlex.join(command)}", file=sys.stderr)
    return error.exit_code


class CheckpointWriteError(ValueError):
    """A checkpoint could not be written (disk full, quota, size limit)."""
