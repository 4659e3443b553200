"""Several processes as one run, on JAX's own distributed runtime (`jax.distributed`).

Why: the paper trains with 4 MPI workers and the original HER code scales the same
way to many machines. Here a worker is an XLA device; with `jax.distributed` the
devices of all processes form one global mesh, so the trainer's shard_map and its
collectives (gradient and normaliser averages) are the same program as in one
process: each process steps its own workers' envs and owns their replay buffers, and
the replicated parameters stay identical everywhere. On CPU the collectives go
through gloo (`jax_cpu_collectives_implementation`).

Every process runs the same command with its own `process_id`; process 0 also hosts
the coordinator. Only process 0 writes metrics, config, TensorBoard events, the
interrupted-epoch metadata and the exported policies; checkpoints are written by orbax
from all processes together (process 0 the metadata and the replicated arrays, each
process its own workers' buffer shards), so the run directory must be one that every
process sees (the same machine, or a shared filesystem).

A process that dies makes the others fail in their next collective (gloo reports the
lost connection at once) or, for a machine that vanishes without closing its sockets,
when its heartbeats stop for `heartbeat_timeout_s`; `sicm_jax.run` then exits with one
error line, and restarting every process with the same command resumes exactly.
"""

from __future__ import annotations

import dataclasses
import os
import re
import socket
import zlib
from typing import Any

from sicm_jax.cli import first_line

ENV_PREFIX = "SICM_"
# Run options of sicm_jax.run, also read from SICM_COORDINATOR etc. (a launcher's way).
OPTIONS = ("coordinator", "num_processes", "process_id", "heartbeat_timeout_s")


class DistributedError(RuntimeError):
    """Another process of a multi-process run was lost (or this one was cut off)."""


@dataclasses.dataclass(frozen=True)
class ProcessGroup:
    """Where this process stands in a run: `coordinator` is HOST:PORT of process 0's
    coordination service, or "slurm" to take everything from SLURM's environment
    (JAX's cluster detection, e.g. under `srun`)."""

    coordinator: str | None = None
    num_processes: int = 1
    process_id: int = 0
    heartbeat_timeout_s: int = 60

    @property
    def active(self) -> bool:
        return self.coordinator is not None

    def validate(self) -> ProcessGroup:
        if self.coordinator is None:
            if self.num_processes != 1 or self.process_id != 0:
                raise ValueError(
                    "num_processes/process_id need coordinator=HOST:PORT (or coordinator=slurm)"
                )
            return self
        if self.coordinator != "slurm":
            if not re.fullmatch(r"[^\s:]+:\d{1,5}", self.coordinator) or not (
                0 < int(self.coordinator.rsplit(":", 1)[1]) < 65536
            ):
                raise ValueError(
                    f"coordinator must be HOST:PORT (port 1-65535) or slurm, got {self.coordinator!r}"
                )
            if self.num_processes < 1:
                raise ValueError(f"num_processes must be >= 1, got {self.num_processes}")
            if not 0 <= self.process_id < self.num_processes:
                raise ValueError(
                    f"process_id must be in [0, {self.num_processes - 1}], got {self.process_id}"
                )
        if self.heartbeat_timeout_s < 1:
            raise ValueError(f"heartbeat_timeout_s must be >= 1, got {self.heartbeat_timeout_s}")
        return self

    @classmethod
    def from_options(cls, options: dict[str, Any], environ: dict[str, str] | None = None):
        """The group from run options, each defaulting to SICM_COORDINATOR,
        SICM_NUM_PROCESSES, SICM_PROCESS_ID, SICM_HEARTBEAT_TIMEOUT_S."""
        environ = os.environ if environ is None else environ
        kw: dict[str, Any] = {}
        for name in OPTIONS:
            value = options.get(name)
            if value is None:
                raw = environ.get(ENV_PREFIX + name.upper())
                if raw is not None and raw != "":
                    if name == "coordinator":
                        value = raw
                    else:
                        try:
                            value = int(raw)
                        except ValueError:
                            raise ValueError(
                                f"{ENV_PREFIX + name.upper()} must be an integer, got {raw!r}"
                            ) from None
            if value is not None:
                kw[name] = value
        return cls(**kw).validate()


def initialize(group: ProcessGroup) -> None:
    """Join the run's process group; a no-op for a single-process run. Call before any
    JAX computation (the CPU collectives are chosen when the backend starts)."""
    if not group.active:
        return
    import jax

    # only CPU devices' collectives use it; on GPU it changes nothing
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    kw: dict[str, Any] = {"heartbeat_timeout_seconds": group.heartbeat_timeout_s}
    if group.coordinator == "slurm":
        kw["cluster_detection_method"] = "slurm"
    else:
        kw.update(
            coordinator_address=group.coordinator,
            num_processes=group.num_processes,
            process_id=group.process_id,
        )
    from sicm_jax import cache_keys

    cache_keys.install()  # process 1.. read the programs process 0 put in the cache
    try:
        jax.distributed.initialize(**kw)
    except Exception as e:  # a coordinator that never came up, a port in use, ...
        first = first_line(e)
        raise DistributedError(
            f"could not join the process group at {group.coordinator} ({first[:200]})"
        ) from None


def process_index() -> int:
    import jax

    return jax.process_index()


def is_primary() -> bool:
    """Whether this process writes the run's files (process 0)."""
    import jax

    return jax.process_index() == 0


def any_process(flag: bool) -> bool:
    """True on every process when `flag` is true on any (e.g. a Ctrl-C one received)."""
    import jax

    if jax.process_count() == 1:
        return flag
    import numpy as np
    from jax.experimental import multihost_utils

    flags = multihost_utils.process_allgather(np.asarray(flag, np.int32))
    return bool(np.any(flags))


def allgather(values: list[int]) -> Any:
    """Every process's `values` (integers below 2**31: JAX's default integers are 32
    bits): an array [process, value] on every process. All processes must call it at
    the same point."""
    import jax
    import numpy as np

    mine = np.asarray(values, np.int32)
    if jax.process_count() == 1:
        return mine[None]
    from jax.experimental import multihost_utils

    return np.asarray(multihost_utils.process_allgather(mine))


def host_id() -> int:
    """This machine's name as a number (31 bits of its crc32), to compare machines
    across processes."""
    return zlib.crc32(socket.gethostname().encode()) & 0x7FFFFFFF


def barrier(name: str) -> None:
    """Wait until every process got here (no-op with one process)."""
    import jax

    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        multihost_utils.sync_global_devices(name)


def lost_contact(error: BaseException) -> bool:
    """Whether an exception raised in a multi-process run says a peer is gone."""
    text = str(error)
    needles = (
        "Gloo",
        "gloo",
        "Connection reset",
        "Connection refused",
        "heartbeat",
        "coordination service",
        "DEADLINE_EXCEEDED",
        "UNAVAILABLE",
        "Barrier",
    )
    return any(n in text for n in needles)
