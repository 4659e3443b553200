"""Checkpoints with orbax-checkpoint: the whole training state (learner, S-ICM, buffers,
sum-trees, normalisers, PRNG keys), one step per finished epoch.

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
from typing import Any

import jax
import numpy as np
import orbax.checkpoint as ocp

from sicm_jax.cli import CheckpointWriteError


def _buffer_capacity(meta: Any) -> int:
    tree = getattr(meta, "item_metadata", meta)
    tree = getattr(tree, "tree", tree)
    return int(tree["buffer"]["data"]["obs"].shape[-3])


class Checkpointer:
    def __init__(self, directory: str, max_to_keep: int = 2):
        self.directory = os.path.abspath(directory)
        self.manager = ocp.CheckpointManager(
            self.directory,
            options=ocp.CheckpointManagerOptions(
                max_to_keep=max_to_keep, create=True, enable_async_checkpointing=False
            ),
        )

    def latest_epoch(self) -> int | None:
        return self.manager.latest_step()

    def save(self, epoch: int, state: Any) -> None:
        """Write epoch's checkpoint; a failed write (a full disk, a file size limit)
        raises CheckpointWriteError, and the previous checkpoints stay the latest."""
        # orbax's writer threads log a failed write with its traceback (absl, asyncio)
        # before raising it: hold those back; the error below says what happened.
        loggers = [logging.getLogger(name) for name in ("absl", "asyncio")]
        levels = [lg.level for lg in loggers]
        for lg in loggers:
            lg.setLevel(logging.CRITICAL)
        try:
            self.manager.save(epoch, args=ocp.args.StandardSave(state))
            self.manager.wait_until_finished()
            for lg, level in zip(loggers, levels):
                lg.setLevel(level)
        except Exception as e:  # the loggers stay quiet: orbax's tasks log again when collected
            reason = str(e).rsplit(": ", 1)[-1].split(" [")[0][:120]
            raise CheckpointWriteError(
                f"could not write the checkpoint of epoch {epoch} in {self.directory} "
                f"({reason}): free space, then rerun the same command to resume"
            ) from None

    def buffer_capacity(self, epoch: int) -> int:
        """Episode slots per worker of the replay buffer saved at `epoch` (read from the
        checkpoint's metadata, without loading it): runs allocate their buffer for the
        epochs planned, so a run extended since has a smaller one on disk."""
        checkpointer = ocp.StandardCheckpointer()
        try:
            meta = checkpointer.metadata(os.path.join(self.directory, str(epoch), "default"))
        finally:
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

    def position(self) -> dict[str, Any] | None:
        """{"epoch", "chunks", "tests", "wall_time_s", "capacity"} of the saved one, or None."""
        try:
            with open(os.path.join(self.directory, "position.json")) as f:
                return json.load(f)
        except (OSError, ValueError):
            return None

    def save(self, position: dict[str, Any], state: Any, parts: list, tests: list) -> None:
        shutil.rmtree(self._tmp, ignore_errors=True)
        os.makedirs(self._tmp)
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
        trees: dict[str, list] = {}
        for name in ("parts", "tests"):
            trees[name] = [
                {k.split("/", 2)[2]: v for k, v in arrays.items() if k.startswith(f"{name}/{i}/")}
                for i in range(position[name if name == "tests" else "chunks"])
            ]
        return state, trees["parts"], trees["tests"]

    def clear(self) -> None:
        shutil.rmtree(self.directory, ignore_errors=True)
        shutil.rmtree(self._tmp, ignore_errors=True)
