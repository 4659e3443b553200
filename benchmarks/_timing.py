"""How the benchmark scripts time a jitted function (profile_cycle.py, bf16_matmul.py):
compiled first, then the best of `repeats` runs of `calls` back-to-back calls
(dispatch overlaps compute, as in training). Imports JAX only when called: a script's
bad flag costs no JAX start-up."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any


def best_time(fn: Callable, args: tuple, calls: int, repeats: int) -> tuple[float, Any]:
    """(seconds per call, the compiled program) of jit(fn)(*args)."""
    import jax

    compiled = jax.jit(fn).lower(*args).compile()
    jax.block_until_ready(compiled(*args))
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = [compiled(*args) for _ in range(calls)]
        jax.block_until_ready(out)
        best = min(best, (time.perf_counter() - t0) / calls)
    return best, compiled
