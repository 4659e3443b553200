"""The order in which pytest-xdist (`--dist loadfile`) hands the suite's files to its
workers: by their `heavy` tests' seconds, most first, then the rest as collected.

Why: each file runs on one worker, and a worker takes the next file when it finishes
one, so a long file that starts last keeps one worker busy after the others are done
(longest first is the classic remedy). xdist would instead sort files by how many
tests they hold, unless `--no-loadscope-reorder` (pyproject's addopts) keeps this
order. The `heavy` seconds are each test's cold time on 2 cores, setup included
(benchmarks/test_suite_time.py); they only order files, so rough is fine.
"""

from __future__ import annotations


def heavy_seconds(item) -> float:
    mark = item.get_closest_marker("heavy")
    return float(mark.kwargs.get("seconds", 0)) if mark else 0.0


def heaviest_files_first(items: list) -> None:
    """Sort `items` in place: files by their summed `heavy` seconds, most first, ties
    and unmarked files in collection order; each file's tests stay together, in order."""
    weight: dict = {}
    first: dict = {}
    for item in items:
        weight[item.path] = weight.get(item.path, 0.0) + heavy_seconds(item)
        first.setdefault(item.path, len(first))
    items.sort(key=lambda i: (-weight[i.path], first[i.path]))
