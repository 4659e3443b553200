"""Checkpoints with orbax-checkpoint: the whole training state (learner, S-ICM, buffers,
sum-trees, normalisers, PRNG keys), one step per finished epoch. A run keeps the last
`keep` epochs plus its best by test success, so a 200-epoch run does not fill the disk
and its best policy can still be exported (`sicm_jax.export DIR --epoch E`).

Orbax writes each step into a temporary directory and renames it only once complete,
and `latest_step` lists complete steps only, so a run killed while saving resumes
from the previous epoch: a half-written checkpoint is never loaded.

`PartialEpoch` is the one checkpoint inside an epoch: Ctrl-C saves the state at the
chunk boundary where the run stops, with the epoch's metrics so far, so the same
command resumes there instead of at the epoch's start.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import sys
import warnings
from typing import Any

import jax
import numpy as np
import orbax.checkpoint as ocp

from sicm_jax import distributed
from sicm_jax.cli import CheckpointWriteError


def _buffer_capacity(meta: Any) -> int:
    tree = getattr(meta, "item_metadata", meta)
    tree = getattr(tree, "tree", tree)
    return int(tree["buffer"]["data"]["obs"].shape[-3])


def _is_closed_loop_error(unraisable: Any) -> bool:
    error = unraisable.exc_value
    return isinstance(error, RuntimeError) and str(error) == "Event loop is closed"


def _drop_closed_loop_errors() -> None:
    """After a failed write (disk full, a file size limit) orbax closes its event loop
    while tensorstore's other writes are in flight; as each finishes, its callback into
    the closed loop raises "Event loop is closed", which Python reports through
    `sys.unraisablehook`, one traceback per write, seconds later on a slow machine;
    a write orbax had not yet scheduled is collected unawaited, and Python warns.
    Those say nothing the error does not: drop them, pass every other report on."""
    # A write not yet started when the loop closed is a coroutine never awaited: Python
    # warns when it is collected, at any time up to the interpreter's exit
    # (added on every call: filterwarnings drops a duplicate, and pytest resets filters).
    warnings.filterwarnings(
        "ignore",
        message=r"coroutine 'async_serialize_from_host\.<locals>\.write_fragment' was never",
        category=RuntimeWarning,
    )
    previous = sys.unraisablehook
    if getattr(previous, "drops_closed_loop_errors", False):
        return

    def hook(unraisable: Any) -> None:
        if not _is_closed_loop_error(unraisable):
            previous(unraisable)

    hook.drops_closed_loop_errors = True  # type: ignore[attr-defined]
    sys.unraisablehook = hook


def _write_replicated_arrays_whole() -> None:
    """Orbax splits each replicated array (a multi-worker run's parameters, optimiser
    states, normalisers) between its replicas to write it in parallel, slicing every
    leaf on its device first: one eager dispatch per leaf and replica, 186 per save of
    a 2-worker Reach run, which took 0.35 of each save's 0.66 s (cProfile, by hand). The state's
    replicated leaves are small; each is written whole by its first replica instead
    (the same files, the same restore). Orbax's handler registry is global: this
    replaces its jax.Array handler for the process, once, whichever of Checkpointer
    and PartialEpoch is made first."""
    current = ocp.type_handlers.get_type_handler(jax.Array)
    if not getattr(current, "_use_replica_parallel", False):
        return
    absl = logging.getLogger("absl")
    level = absl.level
    absl.setLevel(logging.ERROR)  # orbax warns that it overrides a handler: we mean it
    try:
        ocp.type_handlers.register_type_handler(
            jax.Array, ocp.type_handlers.ArrayHandler(use_replica_parallel=False), override=True
        )
    finally:
        absl.setLevel(level)


def best_epoch(history: list[dict[str, Any]]) -> int | None:
    """The epoch with the highest mean test success (the later one of a tie: more
    training at the same measured success)."""
    if not history:
        return None
    return max(history, key=lambda r: (r["test_success_mean"], r["epoch"]))["epoch"]


class Checkpointer:
    def __init__(self, directory: str, keep: int = 2):
        if keep < 1:
            raise ValueError(f"keep_checkpoints must be >= 1, got {keep}")
        self.directory = os.path.abspath(directory)
        self.keep = keep
        _write_replicated_arrays_whole()
        self.manager = ocp.CheckpointManager(
            self.directory,
            options=ocp.CheckpointManagerOptions(create=True, enable_async_checkpointing=False),
        )

    def latest_epoch(self) -> int | None:
        return self.manager.latest_step()

    def epochs(self) -> list[int]:
        """The complete checkpoints on disk."""
        return sorted(self.manager.all_steps())

    def save(self, epoch: int, state: Any, best: int | None = None) -> None:
        """Write epoch's checkpoint, then delete all but the last `keep` and `best`; a
        failed write (a full disk, a file size limit) raises CheckpointWriteError, and
        the previous checkpoints stay the latest."""
        # orbax's writer threads log a failed write with its traceback (absl, asyncio)
        # before raising it: hold those back; the error below says what happened.
        loggers = [logging.getLogger(name) for name in ("absl", "asyncio")]
        levels = [lg.level for lg in loggers]
        for lg in loggers:
            lg.setLevel(logging.CRITICAL)
        _drop_closed_loop_errors()  # before: a write in flight may fail before save raises
        try:
            self.manager.save(epoch, args=ocp.args.StandardSave(state))
            self.manager.wait_until_finished()
            failure = None
        except Exception as e:  # the loggers stay quiet: orbax's tasks log when collected
            failure = str(e).rsplit(": ", 1)[-1].split(" [")[0][:120]
        if failure is not None:
            raise CheckpointWriteError(
                f"could not write the checkpoint of epoch {epoch} in {self.directory} "
                f"({failure}): free space, then rerun the same command to resume"
            )
        for lg, level in zip(loggers, levels):
            lg.setLevel(level)
        steps = self.epochs()
        wanted = set(steps[-self.keep :]) | ({best} if best is not None else set())
        for step in steps:
            if step not in wanted:
                self.manager.delete(step)

    def buffer_capacity(self, epoch: int) -> int:
        """Episode slots per worker of the replay buffer saved at `epoch` (read from the
        checkpoint's metadata, without loading it): runs allocate their buffer for the
        epochs planned, so a run extended since has a smaller one on disk."""
        checkpointer = ocp.StandardCheckpointer()
        absl = logging.getLogger("absl")
        level = absl.level
        # the item has no _CHECKPOINT_METADATA of its own (the step has): orbax warns
        absl.setLevel(logging.ERROR)
        try:
            meta = checkpointer.metadata(os.path.join(self.directory, str(epoch), "default"))
        finally:
            absl.setLevel(level)
            checkpointer.close()
        return _buffer_capacity(meta)

    def restore(self, epoch: int, like: Any) -> Any:
        """Restore into the structure, dtypes and shardings of `like` (a state or its
        abstract shape), so a resumed run continues on the same devices."""
        abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct, like)
        return self.manager.restore(epoch, args=ocp.args.StandardRestore(abstract))

    def close(self) -> None:
        self.manager.close()


class PartialEpoch:
    """The state inside epoch `epoch` after `chunks` cycle chunks and `tests` test
    rounds, with those chunks' and rounds' metrics: written to a temporary directory,
    then renamed, so it is either whole or absent (a kill while saving leaves the
    epoch to rerun from its start)."""

    def __init__(self, directory: str):
        self.directory = os.path.abspath(directory)
        self._tmp = self.directory + ".tmp"
        _write_replicated_arrays_whole()  # as Checkpointer: this save holds the state too

    def position(self) -> dict[str, Any] | None:
        """{"epoch", "chunks", "tests", "wall_time_s", "capacity"} of the saved one, or None."""
        try:
            with open(os.path.join(self.directory, "position.json")) as f:
                return json.load(f)
        except (OSError, ValueError):
            return None

    def save(
        self, position: dict[str, Any], state: Any, parts: list, tests: list, write_files=True
    ) -> None:
        """Every process of a run calls this (orbax writes the state from all of them);
        only the one with `write_files` (process 0) writes the metrics and the position
        and renames the directory."""
        if write_files:
            shutil.rmtree(self._tmp, ignore_errors=True)
            os.makedirs(self._tmp)
        distributed.barrier("partial epoch: directory made")
        _drop_closed_loop_errors()  # a failed write's other writes report nothing more
        checkpointer = ocp.StandardCheckpointer()
        try:
            checkpointer.save(os.path.join(self._tmp, "state"), state)
            checkpointer.wait_until_finished()
            meta = checkpointer.metadata(os.path.join(self._tmp, "state"))
        except Exception as e:
            raise CheckpointWriteError(
                f"could not write the interrupted epoch's checkpoint in {self._tmp} ({e})"
            ) from None
        finally:
            checkpointer.close()
        if not write_files:
            distributed.barrier("partial epoch: renamed")
            return
        arrays = {}
        for name, trees in (("parts", parts), ("tests", tests)):
            for i, tree in enumerate(trees):
                arrays.update({f"{name}/{i}/{k}": np.asarray(v) for k, v in tree.items()})
        with open(os.path.join(self._tmp, "metrics.npz"), "wb") as f:
            np.savez(f, **arrays)
            f.flush()
            os.fsync(f.fileno())
        position = {**position, "capacity": _buffer_capacity(meta)}
        with open(os.path.join(self._tmp, "position.json"), "w") as f:
            json.dump(position, f)
            f.flush()
            os.fsync(f.fileno())
        shutil.rmtree(self.directory, ignore_errors=True)
        os.rename(self._tmp, self.directory)
        distributed.barrier("partial epoch: renamed")

    def restore(self, like: Any) -> tuple[Any, list, list]:
        """(state restored into `like`'s structure and shardings, parts, tests)."""
        position = self.position()
        checkpointer = ocp.StandardCheckpointer()
        try:
            abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct, like)
            state = checkpointer.restore(os.path.join(self.directory, "state"), abstract)
        finally:
            checkpointer.close()
        with np.load(os.path.join(self.directory, "metrics.npz")) as z:
            arrays = {k: z[k] for k in z.files}
        counts = {"parts": position["chunks"], "tests": position["tests"]}
        trees = {name: [{} for _ in range(n)] for name, n in counts.items()}
        for key, value in arrays.items():  # "{name}/{i}/{metric}"
            name, i, metric = key.split("/", 2)
            trees[name][int(i)][metric] = value
        return state, trees["parts"], trees["tests"]

    def clear(self) -> None:
        shutil.rmtree(self.directory, ignore_errors=True)
        shutil.rmtree(self._tmp, ignore_errors=True)
