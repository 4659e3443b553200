"""The command line the policy benchmarks share (transfer.py, failure_modes.py):
exported policies, how many seeded episodes each, where the JSON goes."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable

from sicm_jax import cli
from sicm_jax.deploy import Policy, PolicyFormatError


def parse(
    doc: str,
    out: str,
    episodes: int,
    argv: list[str] | None,
    extra: Callable[[argparse.ArgumentParser], None] | None = None,
) -> argparse.Namespace:
    """The shared options, and a script's own ones added by `extra`."""
    p = cli.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("policies", nargs="+", help="exported policy paths (.npz/.json or stem)")
    p.add_argument("--episodes", type=int, default=episodes)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=out)
    if extra is not None:
        extra(p)
    args = p.parse_args(argv)
    if args.episodes < 1:
        p.error("--episodes must be >= 1")
    return args


def load_all(paths: list[str]) -> list[tuple[str, Policy]] | None:
    """Every policy, before any episode runs; None after one error line for the first
    that cannot be read (the caller exits 2)."""
    policies = []
    for path in paths:
        try:
            policies.append((path, Policy.load(path)))
        except (FileNotFoundError, PolicyFormatError) as e:
            print(f"error: {e}", file=sys.stderr)
            return None
    return policies
