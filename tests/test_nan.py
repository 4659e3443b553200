"""NaN and divergence in a real short run (issue #11): NaN injected into the physics
state (inside the env's step, where the simulator would produce it) and into the critic's
gradient. Training continues, the counters the run writes to metrics.jsonl show every
event, and no NaN reaches the buffer, the sum-tree, the normalisers, the networks or an
exported policy; export refuses non-finite weights."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from sicm_jax import export, preset
from sicm_jax.runner import epoch_row
from sicm_jax.train import Trainer

EVERY = 7  # a NaN batch reward at updates 3, 10, 17, ...: its critic step must be skipped


def _all_finite(tree) -> bool:
    return all(bool(np.isfinite(np.asarray(x)).all()) for x in jax.tree.leaves(tree))


@pytest.fixture(scope="module")
def poisoned_run():
    cfg = preset("ddpg_her_per_sicm", env="reach", schedule="ci", epochs=1)
    env = envs.make("reach")
    physics = env._physics

    def nan_physics(data, action):  # a "simulator blow-up" whenever |a_x| > 0.9
        data = physics(data, action)
        bad = jnp.abs(action[0]) > 0.9
        return data.replace(qpos=jnp.where(bad, jnp.nan, data.qpos))

    env._physics = nan_physics
    trainer = Trainer(cfg, env=env)
    update = trainer.learner.update

    def nan_update(state, batch, key, step, axis_name=None):
        reward = jnp.where(step % EVERY == 3, batch["reward"].at[0].set(jnp.nan), batch["reward"])
        return update(state, {**batch, "reward": reward}, key, step, axis_name)

    trainer.learner.update = nan_update
    state = jax.jit(trainer.init)(jax.random.PRNGKey(0))
    state, metrics = jax.jit(trainer.epoch)(state)
    return cfg, trainer, state, jax.tree.map(np.asarray, metrics)


@pytest.mark.heavy(seconds=36)
def test_nan_events_are_counted_in_the_metrics_line(poisoned_run):
    cfg, _, state, metrics = poisoned_run
    row = epoch_row(jax.tree.map(lambda x: x[None], metrics), 1.0, 1)  # as metrics.jsonl
    n_updates = cfg.n_cycles * cfg.n_batches
    assert row["nan_updates"] == [float(len(range(3, n_updates, EVERY)))]  # critic steps
    assert row["env_nan_resets"][0] > 0 and row["test_nan_resets"][0] >= 0
    assert int(state.nan_updates) == len(range(3, n_updates, EVERY))
    assert int(state.env_nan_resets) == row["env_nan_resets"][0]
    assert int(state.updates) == n_updates  # training continued through every event


def test_no_nan_reaches_buffer_tree_normalisers_networks_or_export(poisoned_run, tmp_path):
    cfg, trainer, state, metrics = poisoned_run
    assert _all_finite(state.buffer.data)
    assert _all_finite(state.tree)
    assert _all_finite((state.obs_norm, state.goal_norm))
    assert _all_finite((state.learner, state.icm))
    assert all(np.isfinite(v).all() for k, v in metrics.items() if not k.startswith("nan"))
    path = export.write(str(tmp_path / "p"), trainer.policy_params(state), cfg, trainer.env)
    with np.load(path + ".npz") as z:
        assert all(np.isfinite(z[k]).all() for k in z.files)
    # a policy with a non-finite weight is refused, and nothing is written
    params = trainer.policy_params(state)
    bad = jax.tree.map(lambda x: x, params)
    layer = bad["actor"]["params"]["MLP_0"]["Dense_1"]
    layer["kernel"] = jnp.asarray(layer["kernel"]).at[0, 0].set(jnp.inf)
    with pytest.raises(ValueError, match="kernel_1 has non-finite values"):
        export.write(str(tmp_path / "bad"), bad, cfg, trainer.env)
    assert not list(tmp_path.glob("bad*"))
