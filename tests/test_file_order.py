"""The suite's files reach pytest-xdist's workers heaviest first: a real pytest run with
the suite's own options (pyproject's addopts) and ordering (tests/file_order.py) on a
small project whose heavy file has the fewest tests, the order xdist alone would put
last."""

from __future__ import annotations

import os
import re
import shlex

from inner_pytest import run_project

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)

CONFTEST = """
import os, pytest
from file_order import heaviest_files_first

def pytest_collection_modifyitems(config, items):
    heaviest_files_first(items)

@pytest.fixture(autouse=True)
def _log(request):
    with open(os.environ["ORDER_OUT"], "a") as f:
        f.write(request.node.nodeid + "\\n")
"""


def _addopts() -> list[str]:
    with open(os.path.join(ROOT, "pyproject.toml")) as f:  # tomllib: Python 3.11+
        (opts,) = re.findall(r'^addopts = "(.*)"$', f.read(), re.M)
    # one worker, so the order it runs the files is the order xdist handed them out
    return [o for o in shlex.split(opts) if o not in ("-n", "auto")] + ["-n", "1"]


def test_the_heaviest_file_runs_first_on_the_workers(tmp_path):
    (tmp_path / "conftest.py").write_text(CONFTEST)
    (tmp_path / "test_a_many.py").write_text(
        "".join(f"def test_{k}():\n    pass\n\n" for k in range(5))
    )
    (tmp_path / "test_b_heavy.py").write_text(
        "import pytest\n\n@pytest.mark.heavy(seconds=9)\ndef test_slow():\n    pass\n\n"
        "def test_quick():\n    pass\n"
    )
    (tmp_path / "test_c_some.py").write_text("def test_x():\n    pass\n\ndef test_y():\n    pass\n")
    out = tmp_path / "order.txt"
    env = {
        **os.environ,
        "ORDER_OUT": str(out),
        "PYTHONPATH": os.pathsep.join(filter(None, [HERE, os.environ.get("PYTHONPATH")])),
    }
    env.pop("PYTEST_XDIST_WORKER", None)
    args = [*_addopts(), "-o", "markers=heavy(seconds): test"]
    res = run_project(tmp_path, args, env)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    files = [line.split("::")[0] for line in out.read_text().split()]
    assert files == ["test_b_heavy.py"] * 2 + ["test_a_many.py"] * 5 + ["test_c_some.py"] * 2
