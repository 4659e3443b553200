"""tests/worker_exit.py: the workers of a pytest-xdist run leave without JAX's exit-time
clean-up, run their other exit handlers, and the run still reports each test's
outcome and fails when one failed (a real pytest run of a small project with two
workers)."""

from __future__ import annotations

import os

from inner_pytest import run_project

CONFTEST = """
import atexit, os

import jax
import jax._src.api as api

from worker_exit import pytest_unconfigure  # noqa: F401

def _mark(what):
    name = os.environ.get("PYTEST_XDIST_WORKER", "controller")
    with open(os.path.join(os.environ["MARKS"], f"{name} {what}"), "w") as f:
        f.write(what)

atexit.register(_mark, "exit handler")
# JAX's clean-up (registered when jax loaded) calls clear_caches: mark it if it runs
api.clear_caches = lambda: _mark("jax clean-up")
"""

TESTS = """
def test_passes():
    pass

def test_fails():
    assert 1 + 1 == 3, "the failure the controller must report"
"""


def test_workers_skip_jax_clean_up_run_the_other_exit_handlers_and_keep_the_outcome(tmp_path):
    here = os.path.dirname(os.path.abspath(__file__))
    project, marks = tmp_path / "project", tmp_path / "marks"
    project.mkdir()
    marks.mkdir()
    (project / "conftest.py").write_text(CONFTEST)
    (project / "test_outcomes.py").write_text(TESTS)
    env = {
        **os.environ,
        "MARKS": str(marks),
        "PYTHONPATH": os.pathsep.join(filter(None, [here, os.environ.get("PYTHONPATH")])),
    }
    env.pop("PYTEST_XDIST_WORKER", None)
    res = run_project(project, ["-n", "2", "--dist", "each"], env)
    out = res.stdout + res.stderr
    assert res.returncode == 1, out[-3000:]
    assert "2 failed, 2 passed" in out and "the failure the controller must report" in out, out
    assert sorted(os.listdir(marks)) == [
        "controller exit handler",
        "controller jax clean-up",  # the controller exits as usual
        "gw0 exit handler",
        "gw1 exit handler",
    ], sorted(os.listdir(marks))
