"""A cold suite (`SICM_NO_COMPILATION_CACHE=1 python -m pytest`) compiles each program once.

Why: the flag means that nothing compiled before may be read, and without a cache at all
each of the ~25 training subprocesses that the CLI, crash and multi-process tests start
compiles the same four programs (cycles, test round, epoch end, init) again, most of a
minute each on two busy cores. So the suite's first process (pytest-xdist's
controller, before it starts the workers) swaps the flag for a compilation cache of the
session's own: a new empty directory, removed when that process exits. The suite and the
processes it starts share what they compile there, and read nothing compiled before it
began. Imported by conftest.py before JAX starts; the workers and subprocesses inherit
the environment.
"""

from __future__ import annotations

import atexit
import os
import shutil
import tempfile

FLAG = "SICM_NO_COMPILATION_CACHE"
SESSION_CACHE: str | None = None  # the directory, in the process that made it

if os.environ.get(FLAG) == "1":
    SESSION_CACHE = tempfile.mkdtemp(prefix="sicm-suite-xla-")
    atexit.register(shutil.rmtree, SESSION_CACHE, ignore_errors=True)
    for key in [k for k in os.environ if k.startswith("JAX_COMPILATION_CACHE")]:
        del os.environ[key]  # a cache named by the parent would win over ours
    del os.environ[FLAG]
    os.environ["SICM_COMPILATION_CACHE"] = SESSION_CACHE
