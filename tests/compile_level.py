"""The test suite compiles at XLA's backend optimisation level 1, not XLA's default 3.

Why: the suite is compile-bound. At level 1 each MJX program compiles ~35% faster and
runs 0-14% slower (benchmarks/xla_opt_level.py, README), and its results differ
from level 3's in the last bits (LLVM fuses other multiply-adds), which no test
depends on: every exact comparison is between programs of one level, every other one
has a tolerance. Runs outside the tests keep XLA's default. Imported by conftest.py
before JAX starts, so the runs the tests start as subprocesses inherit it; a level in
your own XLA_FLAGS wins.
"""

from __future__ import annotations

import os

FLAG = "--xla_backend_optimization_level"
LEVEL = 1

if not any(f.split("=", 1)[0] == FLAG for f in os.environ.get("XLA_FLAGS", "").split()):
    os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {FLAG}={LEVEL}".strip()


def without_level(env: dict[str, str]) -> dict[str, str]:
    """`env` for a subprocess that compiles at XLA's default level, as runs outside the
    tests do (with this module's flag dropped, also when the user set it)."""
    flags = [f for f in env.get("XLA_FLAGS", "").split() if f.split("=", 1)[0] != FLAG]
    return {**env, "XLA_FLAGS": " ".join(flags)}
