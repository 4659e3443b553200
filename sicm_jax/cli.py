"""What every command line here shares: bad input ends with exit code 2 and one line
saying what is wrong (argparse's default prints the whole usage block first), and
Ctrl-C during a run ends it at a chunk boundary with exit code 130 (`RunInterrupted`).
Imports nothing heavy (no JAX), so `--help` and argument errors are fast."""

from __future__ import annotations

import argparse
import os
import sys
from typing import NoReturn


class ArgumentParser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        print(f"{self.prog}: error: {message} (see --help)", file=sys.stderr)
        sys.exit(2)


def first_line(error: BaseException) -> str:
    """An exception's first message line (its type name if it has none): what a
    one-line error report shows of a long library message."""
    text = str(error).strip()
    return text.splitlines()[0] if text else type(error).__name__


class RunInterrupted(Exception):
    """Ctrl-C: the run stopped at a chunk boundary, after `cycle` of epoch `epoch`'s
    cycles, and saved its state there (`out_dir/partial_epoch`)."""

    def __init__(self, out_dir: str, epoch: int, cycle: int, n_cycles: int):
        self.out_dir, self.epoch, self.cycle = out_dir, epoch, cycle
        super().__init__(
            f"interrupted in epoch {epoch} after cycle {cycle} of {n_cycles}; saved there "
            f"({os.path.join(out_dir, 'partial_epoch')}): the same command resumes from "
            "that cycle, identically"
        )


class CheckpointWriteError(ValueError):
    """A checkpoint could not be written (disk full, quota, size limit)."""
