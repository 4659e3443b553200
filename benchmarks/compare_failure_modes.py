"""Two failure_modes.py files side by side, typically the same policies and episodes in
FetchX-v4 and in our MJX env (`failure_modes.py --sim mjx`): each file's misses pooled
over its policies, by mode, and, episode by episode, which misses the two share. Reads
JSON only (no simulator), so it adds no number that the files do not hold.

    python benchmarks/compare_failure_modes.py benchmarks/results/failure_modes_push_her.json \
        benchmarks/results/failure_modes_push_her_mjx.json [--out benchmarks/results/x.json]
"""

from __future__ import annotations

import _checkout  # noqa: F401  (this checkout's code, not an installed copy)

# isort: split

import argparse
import json
import sys

import report

from sicm_jax import cli

MODES = ("fell", "untouched", "reached_then_left", "short", "far")


def pooled(rows: list[dict]) -> dict:
    """One file's policies together: episodes, success, misses by mode."""
    episodes = sum(r["episodes"] for r in rows)
    met = sum(round(r["success"] * r["episodes"]) for r in rows)
    modes = {m: sum(r["modes"].get(m, 0) for r in rows) for m in MODES}
    return {"policies": len(rows), "episodes": episodes, "success": met / episodes, "modes": modes}


def misses(rows: list[dict]) -> dict[tuple[str, int], str]:
    """Every miss of a file, keyed by (policy, the episode's reset seed): its mode."""
    return {(r["policy"], f["episode"]): f["mode"] for r in rows for f in r["failed"]}


def shared(a: list[dict], b: list[dict]) -> dict:
    """The two files' misses matched episode by episode: missed in both, in the first
    only, in the second only (each with its modes there). Refuses files that did not
    run the same policies on the same episodes (count and first reset seed; files
    written before rows recorded their seed ran the default, 0)."""
    key = lambda rows: sorted((r["policy"], r["episodes"], r.get("seed", 0)) for r in rows)  # noqa: E731
    if key(a) != key(b):
        raise ValueError("the files ran other policies, episode counts or seeds: nothing to pair")
    ma, mb = misses(a), misses(b)
    count = lambda keys, m: {x: sum(m[k] == x for k in keys) for x in MODES}  # noqa: E731
    only_a, only_b = sorted(set(ma) - set(mb)), sorted(set(mb) - set(ma))
    return {
        "both": len(set(ma) & set(mb)),
        "first_only": len(only_a),
        "second_only": len(only_b),
        "first_only_modes": count(only_a, ma),
        "second_only_modes": count(only_b, mb),
    }


def main(argv: list[str] | None = None) -> int:
    p = cli.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("first", help="a failure_modes.py JSON (e.g. FetchX-v4)")
    p.add_argument("second", help="another, of the same policies and episodes (e.g. --sim mjx)")
    p.add_argument("--out", default=None, help="write the comparison as JSON too")
    args = p.parse_args(argv)
    files = []
    for path in (args.first, args.second):
        try:
            with open(path) as f:
                files.append(json.load(f)["rows"])
        except (OSError, ValueError, KeyError) as e:
            print(f"error: {path}: not a failure_modes.py file ({e})", file=sys.stderr)
            return 2
    try:
        pair = shared(*files)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    sim = lambda rows: rows[0].get("sim", "gymnasium")  # noqa: E731  (older files: FetchX-v4)
    lines = [
        f"| file | sim | policies | episodes | success | {' | '.join(MODES)} |",
        "|---|---|---:|---:|---:|" + "---:|" * len(MODES),
    ]
    rows = []
    for path, file_rows in zip((args.first, args.second), files):
        row = {"file": path, "sim": sim(file_rows), **pooled(file_rows)}
        rows.append(row)
        counts = " | ".join(str(row["modes"][m]) for m in MODES)
        lines.append(
            f"| {path} | {row['sim']} | {row['policies']} | {row['episodes']} | "
            f"{row['success']:.3f} | {counts} |"
        )
    modes = lambda c: ", ".join(f"{m} {n}" for m, n in c.items() if n) or "none"  # noqa: E731
    lines += [
        "",
        f"misses in both: {pair['both']}; in the first only ({sim(files[0])}): "
        f"{pair['first_only']} ({modes(pair['first_only_modes'])}); in the second only "
        f"({sim(files[1])}): {pair['second_only']} ({modes(pair['second_only_modes'])})",
    ]
    if args.out:
        comparison = {"first": rows[0], "second": rows[1], **pair}
        report.save("compare_failure_modes.py", argv, args.out, [comparison], lines)
    else:
        print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
