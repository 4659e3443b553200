"""Whether a run may use an out_dir, from the directory and its config.json alone.

Standard library only: `python -m sicm_jax.run` asks before JAX loads, so a run
pointed at a file or at another run's directory is refused in a fraction of a second,
with nothing written; `sicm_jax.runner.run` asks again (the Python API's callers, and
the one check that needs the checkpoints: whether the run has started)."""

from __future__ import annotations

import json
import os

from sicm_jax.config import TrainConfig

# Fields that may change between a run and its continuation in the same out_dir: when
# it ends. Extending `epochs` keeps what was fixed at the start (PER's beta horizon,
# pinned in config.json) and grows the replay allocation exactly (Trainer.grow).
RESUMABLE_CHANGES = frozenset({"epochs", "stop_at_success", "stop_patience"})
# Filled in when a run starts (sicm_jax.runner.pin_start), so absent from a config
# given again on the command line: compared only once the run has started.
PINNED_AT_START = frozenset({"per_beta_updates"})


def check_usable(out_dir: str) -> None:
    """ValueError unless out_dir is absent or a writable directory."""
    if os.path.exists(out_dir) and not os.path.isdir(out_dir):
        raise ValueError(f"out_dir {out_dir} is a file, not a directory")
    if os.path.isdir(out_dir) and not os.access(out_dir, os.W_OK):
        raise ValueError(f"out_dir {out_dir} is not writable")


def saved_config(out_dir: str) -> TrainConfig | None:
    """The config a run in out_dir was started with, or None where there is none."""
    path = os.path.join(out_dir, "config.json")
    if not os.path.exists(path):
        return None
    with open(path) as f:
        return TrainConfig.from_dict(json.load(f))


def check_same_run(out_dir: str, config: TrainConfig, ignore: frozenset[str] = frozenset()) -> None:
    """ValueError naming each field where `config` differs from the run out_dir holds,
    besides RESUMABLE_CHANGES and `ignore`; nothing when out_dir holds no run."""
    old = saved_config(out_dir)
    if old is None:
        return
    old = old.to_dict()
    new = config.to_dict()
    skip = RESUMABLE_CHANGES | ignore
    diff = {k: (old.get(k), new[k]) for k in new if old.get(k) != new[k] and k not in skip}
    if diff:
        lines = ", ".join(f"{k}: {a!r} -> {b!r}" for k, a, b in ((k, *v) for k, v in diff.items()))
        raise ValueError(
            f"{out_dir} holds a run with a different config ({lines}); resume it with the same "
            "settings or choose another out_dir"
        )


def check_before_start(out_dir: str, config: TrainConfig) -> None:
    """What can be refused before JAX loads: out_dir unusable, or holding another run."""
    check_usable(out_dir)
    check_same_run(out_dir, config.resolve(), ignore=PINNED_AT_START)
