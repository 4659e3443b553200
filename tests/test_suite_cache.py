"""A cold suite (SICM_NO_COMPILATION_CACHE=1) reads nothing compiled before it began
and compiles each program once: a real pytest run with two pytest-xdist workers, each
starting a subprocess, all on one new compilation cache that is gone afterwards
(tests/suite_cache.py)."""

from __future__ import annotations

import json
import os

from inner_pytest import run_project

PROBE = """
import json, os, subprocess, sys
import jax

def _where(tag):
    child = subprocess.run(
        [sys.executable, "-c", "import envs, jax; print(jax.config.jax_compilation_cache_dir)"],
        capture_output=True, text=True, check=True,
    ).stdout.strip()
    line = {"tag": tag, "worker": os.environ.get("PYTEST_XDIST_WORKER"),
            "cache": jax.config.jax_compilation_cache_dir, "child": child,
            "entries": sorted(os.listdir(jax.config.jax_compilation_cache_dir))}
    with open(os.environ["PROBE_OUT"], "a") as f:
        f.write(json.dumps(line) + "\\n")

def test_a():
    _where("a")

def test_b():
    _where("b")
"""

CONFTEST = """
import suite_cache  # noqa: F401
import envs  # noqa: F401
"""


def test_a_cold_suite_shares_one_new_cache_and_removes_it(tmp_path):
    here = os.path.dirname(os.path.abspath(__file__))
    root = os.path.dirname(here)
    (tmp_path / "conftest.py").write_text(CONFTEST)
    (tmp_path / "test_probe.py").write_text(PROBE)
    out = tmp_path / "probe.jsonl"
    machine_cache = tmp_path / "machine_cache"
    (machine_cache / "old_entry").mkdir(parents=True)  # compiled before: must not be seen
    env = {
        **os.environ,
        "SICM_NO_COMPILATION_CACHE": "1",
        "JAX_COMPILATION_CACHE_DIR": str(machine_cache),
        "PROBE_OUT": str(out),
        "PYTHONPATH": os.pathsep.join(filter(None, [here, root, os.environ.get("PYTHONPATH")])),
    }
    env.pop("PYTEST_XDIST_WORKER", None)
    env.pop("SICM_COMPILATION_CACHE", None)
    res = run_project(tmp_path, ["-n", "2", "--dist", "each"], env)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    lines = [json.loads(line) for line in out.read_text().splitlines()]
    assert sorted(line["worker"] for line in lines) == ["gw0", "gw0", "gw1", "gw1"]
    caches = {line["cache"] for line in lines} | {line["child"] for line in lines}
    assert len(caches) == 1, lines  # both workers and their subprocesses
    (cache,) = caches
    assert cache != str(machine_cache) and "old_entry" not in str(lines)
    assert not os.path.exists(cache)  # removed when the suite ended
    assert os.listdir(machine_cache) == ["old_entry"]
