"""Import a script of benchmarks/ as a module, as it sees itself when run: with
benchmarks/ on sys.path (for its `_checkout` import) during the import."""

from __future__ import annotations

import importlib.util
import os
import sys
from types import ModuleType

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BENCHMARKS = os.path.join(ROOT, "benchmarks")


def load(name: str) -> ModuleType:
    """benchmarks/<name> (e.g. "table1.py") as a fresh module."""
    spec = importlib.util.spec_from_file_location(
        f"bench_{name[:-3]}", os.path.join(BENCHMARKS, name)
    )
    module = importlib.util.module_from_spec(spec)
    sys.path.insert(0, BENCHMARKS)
    try:
        spec.loader.exec_module(module)
    finally:
        sys.path.remove(BENCHMARKS)
    return module
