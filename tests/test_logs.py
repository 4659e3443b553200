"""Clean logs (issue #13): the README's library example prints no warning or error line
from XLA, whichever of `jax` and `envs` is imported first, also when its programs come
from the persistent compilation cache (where jaxlib logs one line per program)."""

from __future__ import annotations

import os
import re
import subprocess
import sys

import pytest

# XLA/absl C++ log lines: severity letter, MMDD, time, thread, file:line]
XLA_LINE = re.compile(r"^[WEF]\d{4} \d\d:\d\d:\d\d\.\d+ +\d+ [\w./-]+:\d+\]", re.M)

EXAMPLE = """
import {first}, {second}
import jax.numpy as jnp
env = envs.make("reach")  # the README's example, on Reach
state = jax.jit(env.reset)(jax.random.PRNGKey(0))
state = jax.jit(env.step)(state, jnp.zeros(4))
print("OK", float(state.reward))
"""


def _run(code: str, cache: str) -> subprocess.CompletedProcess:
    # as a fresh shell: none of the settings envs/platform.py put into this process
    env = {
        k: v
        for k, v in os.environ.items()
        if k not in ("TF_CPP_MIN_LOG_LEVEL", "XLA_FLAGS") and not k.startswith("JAX_")
    }
    env["SICM_COMPILATION_CACHE"] = cache  # its own cache: the hits are what is tested,
    env.pop("SICM_NO_COMPILATION_CACHE", None)  # also in a suite run without one
    return subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=600, env=env
    )


@pytest.mark.heavy(seconds=25)
def test_readme_example_logs_nothing_from_xla_in_either_import_order(tmp_path):
    cache = str(tmp_path / "xla_cache")
    jax_first = EXAMPLE.format(first="jax", second="envs")
    envs_first = EXAMPLE.format(first="envs", second="jax")
    runs = {
        "compiles (jax first)": _run(jax_first, cache),
        "cache hits (jax first)": _run(jax_first, cache),
        "cache hits (envs first)": _run(envs_first, cache),
    }
    assert os.listdir(cache), "the persistent cache was not used"
    for name, r in runs.items():
        assert r.returncode == 0 and "OK" in r.stdout, (name, r.stderr[-2000:])
        assert not XLA_LINE.findall(r.stderr), (name, r.stderr[:2000])
        assert "Traceback" not in r.stderr and "Warning" not in r.stderr, (name, r.stderr[:2000])
