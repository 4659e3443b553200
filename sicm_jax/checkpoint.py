"""Checkpoints with orbax-checkpoint: the whole training state (learner, S-ICM, buffers,
sum-trees, normalisers, PRNG keys), one step per finished epoch.

Orbax writes each step into a temporary directory and renames it only once complete,
and `latest_step` lists complete steps only, so a run killed while saving resumes
from the previous epoch: a half-written checkpoint is never loaded.
"""

from __future__ import annotations

import logging
import os
from typing import Any

import jax
import orbax.checkpoint as ocp

from sicm_jax.cli import CheckpointWriteError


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
        tree = getattr(meta, "item_metadata", meta)
        tree = getattr(tree, "tree", tree)
        return int(tree["buffer"]["data"]["obs"].shape[-3])

    def restore(self, epoch: int, like: Any) -> Any:
        """Restore into the structure, dtypes and shardings of `like` (a state or its
        abstract shape), so a resumed run continues on the same devices."""
        abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct, like)
        return self.manager.restore(epoch, args=ocp.args.StandardRestore(abstract))

    def close(self) -> None:
        self.manager.close()
