"""The paper experiments (experiments/*.json) as a whole: Table I and the figures share
run directories (one per env and method), so a run they both hold must be one run,
and the caps stated below the paper's budget must still cover the paper's counts."""

from __future__ import annotations

import os

import pytest

from sicm_jax import experiments as ex
from sicm_jax.config import PAPER_EPOCHS

NAMES = sorted(f[:-5] for f in os.listdir(ex.EXPERIMENTS_DIR) if f.endswith(".json"))


def _resolved(name: str) -> list[tuple[tuple[str, str], dict]]:
    """(run directory key, the config the experiment's scripts would run) per run."""
    experiment = ex.load_experiment(name)
    return [
        (
            (r["env"], ex.run_name(r)),
            ex.run_config({**r, **ex.stop_options(experiment, r)}).to_dict(),
        )
        for r in experiment["runs"]
    ]


def test_the_experiments_are_there():
    assert {"table1", "fig3_reach", "fig3_push", "fig3_pick_and_place", "fig4"} <= set(NAMES)


@pytest.mark.parametrize("name", NAMES)
def test_every_run_resolves_to_a_valid_config(name):
    for _, config in _resolved(name):
        assert config["seeds"] >= 1 and config["epochs"] >= 1


def test_a_run_two_experiments_hold_is_the_same_run():
    """Otherwise the second script refuses the first one's run directory (another
    config) or, for a field a resume may change, trains it on with other settings."""
    seen: dict[tuple[str, str], tuple[str, dict]] = {}
    shared = 0
    for name in NAMES:
        for key, config in _resolved(name):
            if key in seen:
                first, other = seen[key]
                diff = {k: (other[k], config[k]) for k in config if other.get(k) != config[k]}
                assert not diff, f"{key} in {first} and {name} differ: {diff}"
                shared += 1
            else:
                seen[key] = (name, config)
    assert shared >= 6  # the figures' HER runs are Table I's


def test_caps_below_the_paper_budget_still_cover_the_paper_counts():
    """Table I's runs stop at a cap below the paper's 200 epochs on Push and
    PickAndPlace; each cap must leave room past the paper's slowest count on that task,
    and PER's beta must anneal over the paper's whole run, not the capped one."""
    for key, config in _resolved("table1"):
        env, method = key
        episodes = config["epochs"] * config["n_cycles"] * config["n_envs"]
        assert episodes >= max(ex.PAPER_TABLE1[env].values()), key
        if "per" in method.split("_"):
            per_epoch = config["n_cycles"] * config["n_batches"]
            horizon = config["per_beta_updates"] or config["epochs"] * per_epoch  # None: the run
            assert horizon == PAPER_EPOCHS[env] * per_epoch, key


def test_an_experiment_without_thresholds_has_no_stop_rule():
    experiment = ex.load_experiment("learners_push")
    assert "thresholds" not in experiment
    assert ex.stop_options(experiment, experiment["runs"][0]) == {}
    fig4 = ex.load_experiment("fig4")
    assert ex.stop_options(fig4, fig4["runs"][0]) == {
        "stop_at_success": 0.975,
        "stop_patience": 2,
    }
