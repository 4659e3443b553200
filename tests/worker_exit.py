"""A pytest-xdist worker, its tests run and reported, exits without JAX's exit-time
clean-up (jax._src.api.clean_up) and without Python's teardown of its modules: both
free, one by one, every program the worker compiled (clear_caches alone took 1.8 s in
the worker that ran tests/test_parity.py), memory the OS takes back at exit anyway,
and the suite ends only when its slowest worker has. Every other exit handler still
runs (benchmarks/test_suite_time.py's process log among them). The controller and the
processes the tests start exit as usual. tests/conftest.py imports the hook."""

from __future__ import annotations

import atexit
import os
import sys


def _exit_now() -> None:
    atexit.unregister(_exit_now)
    clean_up = getattr(sys.modules.get("jax._src.api"), "clean_up", None)
    if clean_up is not None:  # JAX loaded (its exit handler, registered on import)
        atexit.unregister(clean_up)
    atexit._run_exitfuncs()  # the rest, newest first, as at a normal exit
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)


def pytest_unconfigure(config) -> None:
    """Registered last, the handler runs first at exit."""
    if os.environ.get("PYTEST_XDIST_WORKER"):
        atexit.register(_exit_now)
