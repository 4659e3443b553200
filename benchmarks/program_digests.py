"""Digests of the trainer's programs, to show that a refactor left them unchanged.

A change that moves code around (splitting the cycle into functions, a hook instead of
a branch) should leave every computation as it was: then the stored numbers (the DDPG
golden test), a campaign resumed on the new code, and every seed's results stay bit
for bit. This script lowers the runner's programs for a set of configs (the cycle, the
test round, and the whole run as one program for one worker) and hashes their
StableHLO without source locations (sha256 of `lower().as_text(debug_info=False)`).
Run it before and after the change and compare: equal digests mean the same programs,
so the same compiled code and the same numbers on a given machine.

    python benchmarks/program_digests.py --out /tmp/before.json   # on the old code
    python benchmarks/program_digests.py --compare /tmp/before.json --out /tmp/after.json
                                                     # on the new: exit 1 if any differs

Lowering only, no compiling or running: about 20 s per config on 2 cores.
"""

from __future__ import annotations

import _checkout  # this checkout's code, not an installed copy (and its ROOT)

# isort: split

import envs  # noqa: F401  (XLA flags and log level: before JAX loads)

# isort: split

import argparse
import hashlib
import json
import subprocess
import sys

import report

from sicm_jax import cli

# (method, workers): each learner, with and without PER and S-ICM, and the 2-worker
# form (collectives over the workers' devices)
CONFIGS = [
    "ddpg_her/1",
    "ddpg_her_per_sicm/1",
    "ddpg_her_per_sicm/2",
    "td3_her_sicm/1",
    "sac_her/1",
    "sac_her_per_sicm/1",
]


def digest(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def program_digests(method: str, workers: int, env: str) -> dict[str, str]:
    """The digests of one config's programs (Reach's ci schedule, one seed, one epoch)."""
    import jax

    from sicm_jax import make_train, preset
    from sicm_jax.train import without_replay

    config = preset(method, env=env, schedule="ci", epochs=1, seeds=1, n_workers=workers)
    trainer = make_train(config).trainer
    state = jax.jit(trainer.init)(jax.random.PRNGKey(0))

    def text(fn, *args) -> str:
        return jax.jit(fn).lower(*args).as_text(debug_info=False)

    out = {
        "cycles": digest(text(lambda s: trainer.cycles(s, 2), state)),
        "test": digest(text(trainer.test, without_replay(state))),
    }
    if workers == 1:  # the whole run as one program has no workers' mesh
        out["whole_run"] = digest(text(make_train(config), jax.random.PRNGKey(0)))
    return out


def differences(before: dict, after: dict) -> list[str]:
    """One line per config or program whose digest differs, or that only one side has."""
    lines = []
    for name in sorted(set(before) | set(after)):
        a, b = before.get(name), after.get(name)
        if a is None or b is None:
            lines.append(f"{name}: only in {'after' if a is None else 'before'}")
            continue
        for program in sorted(set(a) | set(b)):
            if a.get(program) != b.get(program):
                lines.append(f"{name} {program}: {a.get(program)} -> {b.get(program)}")
    return lines


def code_commit() -> str | None:
    """The checkout's git commit (with "+changes" if its tracked files differ), or None."""
    root = _checkout.ROOT
    try:
        rev = subprocess.run(
            ["git", "-C", root, "rev-parse", "HEAD"], capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = subprocess.run(["git", "-C", root, "diff", "--quiet", "HEAD"]).returncode != 0
    except (OSError, subprocess.CalledProcessError):
        return None
    return rev + ("+changes" if dirty else "")


def parse_config(text: str) -> tuple[str, int]:
    method, _, workers = text.partition("/")
    if not workers.isdigit() or int(workers) < 1:
        raise argparse.ArgumentTypeError(f"expected METHOD/WORKERS (e.g. ddpg_her/1), got {text!r}")
    return method, int(workers)


def main(argv: list[str] | None = None) -> int:
    p = cli.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--configs", nargs="+", type=parse_config, default=None, help="METHOD/WORKERS")
    p.add_argument("--env", default="reach", choices=["reach", "push", "pick_and_place"])
    p.add_argument(
        "--out",
        default="benchmarks/results/program_digests.json",
        help="where the digests go (JSON)",
    )
    p.add_argument("--compare", help="digests written before: exit 1 if any differs")
    args = p.parse_args(argv)
    configs = args.configs or [parse_config(c) for c in CONFIGS]
    before, diff = None, []
    if args.compare:
        try:
            with open(args.compare) as f:
                before = {r["config"]: r["digests"] for r in json.load(f)["rows"]}
        except (OSError, ValueError, KeyError, TypeError) as e:
            p.error(f"--compare {args.compare}: not a digests file ({e})")
    digests = {}
    for method, workers in configs:
        name = f"{args.env}/{method}/{workers}"
        digests[name] = program_digests(method, workers, args.env)
    rows = [{"config": name, "digests": d} for name, d in digests.items()]
    lines = [
        f"{name}: " + " ".join(f"{k}={v}" for k, v in d.items()) for name, d in digests.items()
    ]
    if before is not None:
        diff = differences({k: v for k, v in before.items() if k in digests}, digests)
        lines += ["", *(diff or [f"the same programs as in {args.compare}"])]
    report.save("program_digests.py", argv, args.out, rows, lines, code=code_commit())
    return 1 if diff else 0


if __name__ == "__main__":
    sys.exit(main())
