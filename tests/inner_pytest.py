"""A pytest run of a small project written into a temporary directory, for the tests of
the suite's own machinery (its compilation cache, its file order): the project's files
only, none of this repository's configuration unless passed in `args`."""

from __future__ import annotations

import os
import subprocess
import sys


def run_project(root, args: list[str], env: dict[str, str]) -> subprocess.CompletedProcess:
    """`python -m pytest -q <args> <root>` in `root`, ignoring any pyproject or ini file
    (`-c os.devnull`) and without pytest's cache directory."""
    return subprocess.run(
        [
            sys.executable,
            "-m",
            "pytest",
            "-q",
            "-p",
            "no:cacheprovider",
            *args,
            "-c",
            os.devnull,
            "--rootdir",
            str(root),
            str(root),
        ],
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
        cwd=root,
    )
