"""A pytest-xdist worker, its tests run and reported, exits at once, skipping the exit
handlers: JAX's (jax._src.api.clean_up) frees every program the worker compiled, one
by one (1.8 s in the worker that ran tests/test_parity.py alone), and Python then
frees the rest as it tears down the modules, memory the OS takes back at exit anyway.
The suite ends only when its slowest worker has. The controller and the processes the
tests start exit as usual. tests/conftest.py imports the hook."""

from __future__ import annotations

import atexit
import os
import sys


def _exit_now() -> None:
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)


def pytest_unconfigure(config) -> None:
    """Registered last, the handler runs first at exit, before JAX's."""
    if os.environ.get("PYTEST_XDIST_WORKER"):
        atexit.register(_exit_now)
