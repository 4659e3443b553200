"""One process of a two-process group (tests/test_distributed.py): compile one program
that spans both processes' devices (a `sicm_jax.program_cache.Program`, as the runner's
are), and print whether the persistent compilation cache supplied it (JSON: cache hits,
the result)."""

from __future__ import annotations

import json
import sys

import envs  # noqa: F401  (XLA flags and the cache, before JAX starts)

# isort: split

from sicm_jax.distributed import ProcessGroup, initialize
from sicm_jax.program_cache import Program

process_id, port = int(sys.argv[1]), sys.argv[2]
initialize(ProcessGroup(coordinator=f"localhost:{port}", num_processes=2, process_id=process_id))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from jax.sharding import NamedSharding  # noqa: E402
from jax.sharding import PartitionSpec as P  # noqa: E402

hits = []
jax.monitoring.register_event_listener(
    lambda event, **_: hits.append(event) if event.endswith("/cache_hits") else None
)
mesh = jax.make_mesh((2,), ("workers",))
local = np.arange(8, dtype=np.float32).reshape(1, 8) + process_id
x = jax.make_array_from_process_local_data(NamedSharding(mesh, P("workers")), local)
# an all-reduce, as the runner's programs are called: process 0 compiles it first
program = Program(lambda x: (jnp.sin(x) * jnp.cos(2.0 * x)).sum(), "sum", {}, directory=None)
total = program(x)
lowers = "stablehlo" in program.lower(x).as_text()  # a benchmark's way in, here too
print(json.dumps({"hits": len(hits), "total": float(total), "lowers": lowers}))
