"""The paper experiments (experiments/*.json) as a whole: Table I and the figures share
run directories (one per env and method), so a run they both hold must be one run,
and the caps stated below the paper's budget must still cover the paper's counts."""

from __future__ import annotations

import os

import pytest
from bench_scripts import ROOT, load

from sicm_jax import experiments as ex
from sicm_jax import provenance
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


# --- a cell run by seed (--by-seed) ---------------------------------------------------

REACH_HER = os.path.join(os.path.dirname(ex.EXPERIMENTS_DIR), "results", "v2", "runs", "reach")


def _split_by_seed(log: dict) -> list[dict]:
    """A multi-seed run's log cut by hand into the logs its seeds would write alone:
    each per-seed list down to its seed's entry, the wall time shared out evenly."""
    n = log["config"]["seeds"]
    shards = []
    for k in range(n):
        rows = []
        for row in log["rows"]:
            one = {}
            for key, v in row.items():
                if key == "tests":
                    one[key] = [
                        {"episodes": t["episodes"], "test_success": [t["test_success"][k]]}
                        for t in v
                    ]
                elif key == "wall_time_s":
                    one[key] = v / n
                elif key == "env_steps_per_s":
                    one[key] = v  # a third of the steps in a third of the time
                elif key == "test_success_mean":
                    one[key] = row["test_success"][k]
                elif key != "stopped":  # a seed alone has no stop rule
                    one[key] = [v[k]] if isinstance(v, list) else v
            rows.append(one)
        config = {**log["config"], "seed": log["config"]["seed"] + k, "seeds": 1}
        shards.append({"config": {**config, "stop_at_success": None}, "rows": rows})
    return shards


def test_a_cells_seed_logs_merge_into_the_log_of_the_seeds_run_together():
    """Cut the committed Reach DDPG+HER log (5 seeds run together, stopped in epoch 2 by
    the rule) into its seeds' logs, each going on for 2 more epochs past the stop, as a
    seed alone does: merged with the cell's stop rule they give back the log itself,
    per-seed values in seed order, the same `stopped` line, and nothing after it."""
    import copy

    joint = ex.read_log(os.path.join(REACH_HER, "ddpg_her"))
    shards = _split_by_seed(joint)
    for shard in shards:
        last = shard["rows"][-1]
        for extra in (1, 2):
            row = copy.deepcopy(last)
            row.update(epoch=last["epoch"] + extra, episodes=last["episodes"] + 400 * extra)
            shard["rows"].append(row)
    stop = {"stop_at_success": 1.0, "stop_patience": 2}
    merged = ex.merge_shard_logs(shards, **stop)
    assert merged["config"] == {**joint["config"], **stop}
    assert len(merged["rows"]) == len(joint["rows"]) == 2
    for got, want in zip(merged["rows"], joint["rows"]):
        assert list(got) == list(want)  # the runner's field order
        for key in want:
            if key in ("wall_time_s", "env_steps_per_s"):
                assert got[key] == pytest.approx(want[key], rel=1e-12), key
            else:
                assert got[key] == want[key], key
    # without a stop rule every epoch the seeds share is kept, and none is marked stopped
    unstopped = ex.merge_shard_logs(shards)
    assert [r["epoch"] for r in unstopped["rows"]] == [1, 2, 3, 4]
    assert not any("stopped" in r for r in unstopped["rows"])
    # seed logs cut short: only the epochs all of them have
    shards[2]["rows"] = shards[2]["rows"][:3]
    assert [r["epoch"] for r in ex.merge_shard_logs(shards)["rows"]] == [1, 2, 3]


def test_seed_logs_of_other_runs_or_seeds_are_refused():
    shards = _split_by_seed(ex.read_log(os.path.join(REACH_HER, "ddpg_her")))
    with pytest.raises(ValueError, match="seed log 1 is not"):
        ex.merge_shard_logs([shards[0], shards[2]])  # seeds 0 and 2 are not a run's 0 and 1
    other = {**shards[1], "config": {**shards[1]["config"], "gamma": 0.9}}
    with pytest.raises(ValueError, match="seed log 1 is not"):
        ex.merge_shard_logs([shards[0], other])
    late = {**shards[1], "rows": [{**r, "episodes": r["episodes"] + 1} for r in shards[1]["rows"]]}
    with pytest.raises(ValueError, match="disagree on 'episodes'"):
        ex.merge_shard_logs([shards[0], late])


def test_a_cell_by_seed_writes_its_log_once_every_seed_has_run_its_epochs(tmp_path):
    """write_cell_log leaves the cell unwritten while any seed has epochs to go, then
    writes the log Table I and the figures read (read_log sees it as a run)."""
    import json
    import shutil

    joint = ex.read_log(os.path.join(REACH_HER, "ddpg_her"))
    run = {"env": "reach", "method": "ddpg_her", "seeds": 5, "epochs": 2, "schedule": "paper"}
    stop = {"stop_at_success": 1.0, "stop_patience": 2}
    for k, shard in enumerate(_split_by_seed(joint)):
        d = ex.shard_dir(str(tmp_path), run, k)
        os.makedirs(d)
        with open(os.path.join(d, "config.json"), "w") as f:
            json.dump({**shard["config"], "epochs": 2}, f)
        rows = shard["rows"][:1] if k == 3 else shard["rows"]  # seed 3: one epoch to go
        with open(os.path.join(d, "metrics.jsonl"), "w") as f:
            f.writelines(json.dumps(r) + "\n" for r in rows)
        shutil.copy(os.path.join(REACH_HER, "ddpg_her", "env.json"), d)
    cell = ex.run_dir(str(tmp_path), run)
    assert ex.is_sharded(str(tmp_path), run) and ex.seeds_done(str(tmp_path), run) == 4
    assert not ex.write_cell_log(str(tmp_path), run, stop) and ex.read_log(cell) is None
    # Table I says so, in the cell and in its budget table, until the last seed has run
    table1 = load("table1.py")
    text, _ = table1.build_table(
        str(tmp_path), {"thresholds": {"reach": 1.0}, "runs": [run]}, ex.Budget(), ["reach"]
    )
    assert "| 2,240 | running by seed, 4 of 5 done |" in text, text
    assert "| reach | ddpg_her | 5 | by seed: 4 of 5 seeds done |" in text, text
    with open(os.path.join(ex.shard_dir(str(tmp_path), run, 3), "metrics.jsonl"), "w") as f:
        f.writelines(json.dumps(r) + "\n" for r in _split_by_seed(joint)[3]["rows"])
    # seed 1 started once, seed 3 started and resumed: the cell lists the three, by seed
    starts = {
        1: [{"after_epoch": 0, "n": 0}],
        3: [{"after_epoch": 0, "n": 1}, {"after_epoch": 1, "n": 2}],
    }
    for k, lines in starts.items():
        for line in lines:
            provenance.append_start(ex.shard_dir(str(tmp_path), run, k), line)
    assert ex.write_cell_log(str(tmp_path), run, stop)
    assert provenance.read_starts(cell) == [
        {"seed": k, **line} for k in sorted(starts) for line in starts[k]
    ]
    log = ex.read_log(cell)
    assert log["config"]["seeds"] == 5 and log["config"]["stop_at_success"] == 1.0
    assert [r["test_success"] for r in log["rows"]] == [r["test_success"] for r in joint["rows"]]
    assert log["rows"][-1]["stopped"] == joint["rows"][-1]["stopped"]


def test_a_plateau_is_the_mean_of_the_raw_test_rounds_in_its_range():
    """The committed PickAndPlace DDPG+HER log (3 seeds, a test round every 80
    episodes): the plateau over 15,000-20,000 episodes is the mean, per seed and over
    seeds, of the raw logged rounds in that range, summed here by hand from the JSON."""
    import json

    import numpy as np

    path = os.path.join(ROOT, "results", "v2", "runs", "pick_and_place", "ddpg_her")
    inside = []
    with open(os.path.join(path, "metrics.jsonl")) as f:
        for row in map(json.loads, f):
            inside += [t["test_success"] for t in row["tests"] if 15_000 <= t["episodes"] <= 20_000]
    assert len(inside) > 10
    per_seed = [sum(s[k] for s in inside) / len(inside) for k in range(3)]
    got = ex.plateau(ex.read_log(path)["rows"], 15_000, 20_000)
    assert got["rounds"] == len(inside)
    assert np.allclose(got["per_seed"], per_seed)
    assert abs(got["mean"] - sum(per_seed) / 3) < 1e-12
    assert abs(got["std_over_seeds"] - float(np.std(per_seed))) < 1e-12
    assert 15_000 <= got["from_episodes"] <= got["to_episodes"] <= 20_000
    assert ex.plateau(ex.read_log(path)["rows"], 1, 10) is None  # no round before 80
