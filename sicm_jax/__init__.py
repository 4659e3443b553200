"""sicm_jax: curiosity-driven exploration (S-ICM) for off-policy RL, in pure JAX.

    import jax
    from sicm_jax import make_train, preset
    train = make_train(preset("ddpg_her_sicm", env="reach", schedule="small", epochs=5))
    state, metrics = jax.jit(train)(jax.random.PRNGKey(0))

    # or on disk, resumable, calling back after each epoch (brax's progress_fn)
    from sicm_jax.runner import run
    run(preset("ddpg_her_sicm", env="reach", schedule="small", epochs=5), "runs/nb",
        progress_fn=lambda episodes, row: print(episodes, row["test_success_mean"]))

The building blocks import one by one: sicm_jax.buffer, her, per, samplers, icm, learners,
normalizer, networks, rollout, train. Importing the package sets the XLA flags MJX
needs and loads JAX only when a name below is first used, so `sicm_jax.deploy` works
with numpy alone.
"""

from __future__ import annotations

import importlib

from envs import platform as _platform  # noqa: F401  (XLA flags before JAX starts)

__version__ = "0.1.0"

_LAZY = {
    "METHODS": "sicm_jax.config",
    "SCHEDULES": "sicm_jax.config",
    "TrainConfig": "sicm_jax.config",
    "preset": "sicm_jax.config",
    "Trainer": "sicm_jax.train",
    "TrainState": "sicm_jax.train",
    "make_train": "sicm_jax.train",
    "seed_keys": "sicm_jax.train",
}


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'sicm_jax' has no attribute {name!r}")


__all__ = list(_LAZY)
