"""DDPG's numbers before and after the learner refactor (issue #10): short CI-sized runs
whose per-cycle metrics and final parameter sums were written to
`tests/data/ddpg_golden.json` by the trainer as it was *before* learners/ and samplers
existed (commit b8a06c0, recorded in the file). `tests/test_learners.py` reruns them
with today's code and requires the same numbers, so the refactor cannot silently
change DDPG.

The numbers are kept per CPU kind (vendor and widest vector extension, `cpu_kind()`):
XLA's CPU kernels round differently on AVX2 and AVX-512, and a chaotic system amplifies
that over an epoch (on a Sapphire Rapids the pre-refactor trainer's DDPG+HER losses
differ from the AMD EPYC's by 0.3%, PER+S-ICM's by up to 44%; no XLA flag, max ISA
included, makes them agree), while on one CPU kind the pre-refactor trainer and
today's agree to 1e-7. A CPU kind with no entry skips the test, saying how to add one:

    python tests/ddpg_golden.py          # write this CPU kind's entry (from the code on sys.path)
    python tests/ddpg_golden.py --print  # today's numbers as JSON on stdout (the test's way)

An entry is written by the pre-refactor trainer, not today's: check commit b8a06c0 out
in a worktree and run this script with that worktree first on PYTHONPATH
(`git worktree add /tmp/b8 b8a06c0 && PYTHONPATH=/tmp/b8 python tests/ddpg_golden.py`).

An entry is also kept per XLA backend optimisation level, since a 1-epoch run at
another level rounds differently and drifts past the test's tolerance. XLA's default
level (`runs`) is the one every run outside the test suite uses; the suite compiles at
level 1 (tests/compile_level.py), so where this CPU kind has a level-1 entry
(`levels["1"]`) the test computes today's numbers in the pytest worker itself, and
otherwise in a process of its own at the default level. This script writes the entry of the level
in XLA_FLAGS:

    XLA_FLAGS=--xla_backend_optimization_level=1 PYTHONPATH=/tmp/b8 python tests/ddpg_golden.py
"""

from __future__ import annotations

import envs  # noqa: F401  (XLA flags before JAX)

# isort: split

import argparse
import json
import os
import platform
import subprocess
import sys

import jax
import numpy as np

from sicm_jax import make_train, preset

PATH = os.path.join(os.path.dirname(__file__), "data", "ddpg_golden.json")
# Uniform sampling, and everything on at once (PER + S-ICM), on Reach's CI schedule.
RUNS = {
    "reach_ddpg_her": dict(method="ddpg_her", env="reach"),
    "reach_ddpg_her_per_sicm": dict(method="ddpg_her_per_sicm", env="reach"),
}
KEYS = ("critic_loss", "actor_loss", "q_mean", "extrinsic_reward", "her_fraction")


def run(name: str) -> dict:
    spec = RUNS[name]
    cfg = preset(spec["method"], env=spec["env"], schedule="ci", epochs=1, seed=3)
    trainer = make_train(cfg).trainer
    state = jax.jit(trainer.init)(jax.random.PRNGKey(3))
    state, cycles = jax.jit(lambda s: trainer.cycles(s, cfg.n_cycles))(state)
    out = {k: np.asarray(cycles[k], np.float64).tolist() for k in KEYS if k in cycles}
    for k in ("intrinsic_reward", "forward_loss", "per_beta"):
        if k in cycles:
            out[k] = np.asarray(cycles[k], np.float64).tolist()
    params = trainer.policy_params(state)["actor"]
    out["actor_abs_sum"] = float(
        sum(np.abs(np.asarray(x, np.float64)).sum() for x in jax.tree.leaves(params))
    )
    out["obs_mean_sum"] = float(np.asarray(state.obs_norm.mean, np.float64).sum())
    return out


LEVEL_FLAG = "--xla_backend_optimization_level"


def opt_level(xla_flags: str | None = None) -> str | None:
    """The XLA backend optimisation level that `xla_flags` (default: this process's
    XLA_FLAGS) sets, as a string; None for XLA's default."""
    flags = os.environ.get("XLA_FLAGS", "") if xla_flags is None else xla_flags
    levels = [f.split("=", 1)[1] for f in flags.split() if f.startswith(LEVEL_FLAG + "=")]
    return levels[-1] if levels else None


def entry(cpu: dict, level: str | None) -> dict | None:
    """A CPU kind's runs at `level` (None: XLA's default), or None if not recorded."""
    if level is None:
        return cpu.get("runs")
    return cpu.get("levels", {}).get(level, {}).get("runs")


def cpu_kind() -> str:
    """The CPU's vendor and widest vector extension ("GenuineIntel avx512f",
    "AuthenticAMD avx2"): what decides how XLA's CPU kernels round here."""
    try:
        with open("/proc/cpuinfo") as f:
            text = f.read()
    except OSError:
        return f"{platform.machine()} unknown"
    field = lambda name: next(  # noqa: E731
        (ln.split(":", 1)[1].split() for ln in text.splitlines() if ln.startswith(name)), []
    )
    flags = field("flags")
    width = next((x for x in ("avx512f", "avx2", "avx") if x in flags), "no-avx")
    return f"{' '.join(field('vendor_id')) or platform.machine()} {width}"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--print", action="store_true", help="print today's numbers, write nothing")
    if p.parse_args().print:
        print(json.dumps({name: run(name) for name in RUNS}))
        return
    import sicm_jax

    code = os.path.dirname(os.path.dirname(os.path.abspath(sicm_jax.__file__)))
    commit = subprocess.run(
        ["git", "rev-parse", "HEAD"], capture_output=True, text=True, cwd=code
    ).stdout.strip()
    data = {"cpus": {}}
    if os.path.exists(PATH):
        with open(PATH) as f:
            data = json.load(f)
    written = {"commit": commit, "runs": {name: run(name) for name in RUNS}}
    cpu = data["cpus"].setdefault(cpu_kind(), {})
    level = opt_level()
    if level is None:
        cpu.update(written)
    else:
        cpu.setdefault("levels", {})[level] = written
    os.makedirs(os.path.dirname(PATH), exist_ok=True)
    with open(PATH, "w") as f:
        json.dump(data, f, indent=1)
    print(
        f"wrote {cpu_kind()!r} level {level or 'default'} into {PATH}: numbers of the code "
        f"at {commit}",
        file=sys.stderr,
    )


if __name__ == "__main__":
    main()
