"""The scripts under benchmarks/ run this checkout's code, wherever they are started
from and however the package was installed (a plain `pip install .` puts an older
copy of sicm_jax, without experiments/, in site-packages)."""

from __future__ import annotations

import ast
import os
import subprocess
import sys

import numpy as np
import pytest
from bench_scripts import BENCHMARKS, ROOT, load

SCRIPTS = sorted(f for f in os.listdir(BENCHMARKS) if f.endswith(".py") and not f.startswith("_"))


def _first_imports(path: str) -> list[str]:
    """Top-level module names imported by the script, in order (any depth: some
    scripts import inside main())."""
    with open(path) as f:
        tree = ast.parse(f.read())
    names = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names += [(node.lineno, a.name.split(".")[0]) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.append((node.lineno, node.module.split(".")[0]))
    return [n for _, n in sorted(names)]


OURS = ("sicm_jax", "envs")
USERS = [s for s in SCRIPTS if set(_first_imports(os.path.join(BENCHMARKS, s))) & set(OURS)]


def test_most_scripts_use_the_package():
    assert len(USERS) >= 10 and "table1.py" in USERS, USERS


@pytest.mark.parametrize("script", USERS)
def test_script_puts_checkout_first(script):
    names = _first_imports(os.path.join(BENCHMARKS, script))
    first = min(names.index(n) for n in OURS if n in names)
    assert "_checkout" in names and names.index("_checkout") < first, (
        f"{script} imports {names[first]} before _checkout"
    )


def _python_elsewhere(folder, *args: str) -> subprocess.CompletedProcess:
    """This Python, started in `folder` with no PYTHONPATH."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    return subprocess.run(
        [sys.executable, *args], cwd=folder, env=env, capture_output=True, text=True, timeout=300
    )


def test_table1_from_another_folder_finds_the_checkouts_experiments(tmp_path):
    """Started from an unrelated folder with no PYTHONPATH, table1.py loads
    experiments/table1.json from this checkout and writes its (empty) table."""
    table1 = os.path.join(BENCHMARKS, "table1.py")
    grid = str(tmp_path / "grid")
    proc = _python_elsewhere(tmp_path, table1, "--root", grid, "--envs", "reach", "--collect-only")
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "| reach | ddpg_her_sicm | - | not run |" in proc.stdout
    probe = _python_elsewhere(
        tmp_path,
        "-c",
        "import sys; sys.path.insert(0, sys.argv[1]); import _checkout, sicm_jax;"
        " print(sicm_jax.__file__)",
        BENCHMARKS,
    )
    assert probe.returncode == 0, probe.stderr[-2000:]
    assert probe.stdout.strip() == os.path.join(ROOT, "sicm_jax", "__init__.py")


@pytest.mark.parametrize(
    "script, argv",
    [
        ("table1.py", ["--envs", "reach", "--methods", "ddpg_her", "--quiet"]),
        ("curves.py", ["fig3_reach", "--methods", "ddpg_her", "--quiet"]),
    ],
)
def test_an_interrupted_campaign_exits_130_with_the_command_that_resumes_it(
    script, argv, tmp_path, capsys, monkeypatch
):
    """Ctrl-C inside one of the grid's runs (the runner saves it at a chunk boundary and
    raises RunInterrupted) ends the script like `sicm_jax.run`: no traceback, exit 130,
    and the script's own command to resume."""
    import signal

    from sicm_jax import runner
    from sicm_jax.cli import RunInterrupted

    module = load(script)
    started = []

    def interrupted(config, out_dir, quiet):
        started.append(out_dir)
        raise RunInterrupted(out_dir, 2, 7, 50, signal.SIGINT)

    monkeypatch.setattr(runner, "run_or_report", interrupted)  # the scripts import it late
    argv = [*argv, "--root", str(tmp_path)]
    assert module.main(argv) == 130
    err = capsys.readouterr().err.strip().splitlines()
    assert len(started) == 1  # the next runs of the grid do not start
    assert err[0].startswith("interrupted in epoch 2 after cycle 7 of 50; saved there")
    assert err[1] == "resume: python benchmarks/" + script + " " + " ".join(argv)


def test_table1_keeps_the_rows_of_envs_not_run_now(tmp_path):
    """Running the grid one env at a time (`--envs push`) rewrites ROOT/table1.md with
    every env that has runs under ROOT: a finished Reach run (the committed logs of
    results/v2) keeps its row, with its first crossing of 100% found here by brute force."""
    import json
    import shutil

    run = os.path.join(ROOT, "results", "v2", "runs", "reach", "ddpg_her")
    shutil.copytree(run, tmp_path / "runs" / "reach" / "ddpg_her")
    crossing = None
    with open(os.path.join(run, "metrics.jsonl")) as f:
        for row in map(json.loads, f):
            for test in row["tests"]:
                if crossing is None and sum(test["test_success"]) >= len(test["test_success"]):
                    crossing = test["episodes"]
    assert crossing is not None
    module = load("table1.py")
    assert module.main(["--envs", "push", "--collect-only", "--root", str(tmp_path)]) == 0
    table = (tmp_path / "table1.md").read_text()
    lines = table.splitlines()
    header = next(line for line in lines if line.startswith("| method |"))  # Table I itself
    assert "Reach (100.0%)" in header and "Push (100.0%)" in header
    her = lines[lines.index(header) + 2]
    assert her.startswith("| DDPG+HER |"), her
    assert f"| {crossing:,} (" in her, her
    assert "| push | ddpg_her | - | not run |" in table


def test_the_campaign_scripts_check_arguments_and_collect_without_loading_jax(tmp_path):
    """table1.py and curves.py refuse a bad flag, print --help, and rebuild the table and
    the figure from committed logs (--collect-only) with JAX, MuJoCo, flax, optax and
    orbax unimportable: only a run that trains loads them."""
    import shutil

    from blocked_imports import run_blocked

    run = os.path.join(ROOT, "results", "v2", "runs", "reach", "ddpg_her")
    shutil.copytree(run, tmp_path / "runs" / "reach" / "ddpg_her")
    root = str(tmp_path)

    def blocked(script, *argv):
        r = run_blocked(os.path.join(BENCHMARKS, script), list(argv))
        assert "blocked: " not in r.stderr, r.stderr[-2000:]
        return r

    r = blocked("table1.py", "--envs", "slide")
    assert r.returncode == 2 and "invalid choice: 'slide'" in r.stderr, r.stderr[-2000:]
    r = blocked("curves.py", "fig3_reach", "--no-such-flag")
    assert r.returncode == 2 and "--no-such-flag" in r.stderr, r.stderr[-2000:]
    r = blocked("table1.py", "--help")
    assert r.returncode == 0 and "--collect-only" in r.stdout, r.stderr[-2000:]
    r = blocked("table1.py", "--envs", "reach", "--collect-only", "--quiet", "--root", root)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "| DDPG+HER | 2,240 |" in (tmp_path / "table1.md").read_text()
    r = blocked("curves.py", "fig3_reach", "--plateau", "800", "400")
    assert r.returncode == 2 and "needs 0 <= FROM <= TO" in r.stderr, r.stderr[-2000:]
    r = blocked(
        "curves.py",
        "fig3_reach",
        "--methods",
        "ddpg_her",
        "--collect-only",
        "--root",
        root,
        "--plateau",
        "0",
        "100000",
    )
    assert r.returncode == 0 and (tmp_path / "fig3_reach.png").stat().st_size > 0, r.stderr[-2000:]
    assert "0-100,000 episodes: mean test success " in r.stdout, r.stdout


@pytest.mark.parametrize("script", ["table1.py", "curves.py"])
def test_table1_and_the_figures_run_a_shared_run_with_one_config(script, tmp_path, monkeypatch):
    """Table I's Reach DDPG+HER run is also Fig. 3's: either script must hand the runner
    the same config (the stop rule included), or the second would refuse the first's
    run directory or train a stopped run on past its threshold; --no-stop drops it."""
    from sicm_jax import runner

    module = load(script)
    configs = []
    monkeypatch.setattr(runner, "run_or_report", lambda c, out_dir, quiet: configs.append(c))
    head = ["--envs", "reach"] if script == "table1.py" else ["fig3_reach"]
    for extra in ([], ["--no-stop"]):
        module.main([*head, "--methods", "ddpg_her", "--root", str(tmp_path), "--quiet", *extra])
    stopped, unstopped = configs
    assert (stopped.stop_at_success, stopped.stop_patience) == (1.0, 2)
    assert unstopped.stop_at_success is None
    assert (stopped.epochs, stopped.test_every, stopped.seeds) == (25, 10, 5)


def _recording_runner(script, tmp_path, monkeypatch):
    """`script` with the runner replaced by a recorder of (config, out_dir) calls, and the
    arguments that select Table I's Reach DDPG+HER cell at 3 seeds under `tmp_path`."""
    from sicm_jax import runner

    module = load(script)
    calls = []
    monkeypatch.setattr(
        runner, "run_or_report", lambda c, out_dir, quiet: calls.append((c, out_dir)) or True
    )
    head = ["--envs", "reach"] if script == "table1.py" else ["fig3_reach"]
    argv = [*head, "--methods", "ddpg_her", "--root", str(tmp_path), "--quiet", "--seeds", "3"]
    return module, calls, argv


@pytest.mark.parametrize("script", ["table1.py", "curves.py"])
def test_a_cell_by_seed_hands_the_runner_each_seed_alone_with_that_seeds_key(
    script, tmp_path, monkeypatch, capsys
):
    """--by-seed runs a cell's seeds one after another, each in RUN/seed{k}/ as a
    one-seed run whose key is the one the cell run together gives seed k, without the
    stop rule (the mean over seeds is checked when their logs merge); a cell that has a
    seed's directory goes on by seed without the flag; one whose seeds ran together
    is refused by seed, with the reason."""
    import jax
    import numpy as np

    from sicm_jax.train import seed_keys

    module, calls, argv = _recording_runner(script, tmp_path, monkeypatch)
    module.main([*argv, "--by-seed"])
    cell = os.path.join(str(tmp_path), "runs", "reach", "ddpg_her")
    assert [d for _, d in calls] == [os.path.join(cell, f"seed{k}") for k in range(3)]
    together = seed_keys(ex_config(seeds=3))
    for k, (config, _) in enumerate(calls):
        assert (config.seeds, config.seed, config.stop_at_success) == (1, k, None)
        assert (config.epochs, config.test_every) == (25, 10)
        np.testing.assert_array_equal(jax.device_get(seed_keys(config)[0]), together[k])
    os.makedirs(os.path.join(cell, "seed0"))
    calls.clear()
    module.main(argv)  # no flag: the cell has a seed's directory
    assert len(calls) == 3 and all(c.seeds == 1 for c, _ in calls)
    other = tmp_path / "other"
    (other / "runs" / "reach" / "ddpg_her").mkdir(parents=True)
    (other / "runs" / "reach" / "ddpg_her" / "metrics.jsonl").write_text("{}\n")
    calls.clear()
    capsys.readouterr()
    argv[argv.index("--root") + 1] = str(other)
    assert module.main([*argv, "--by-seed"]) == 2
    assert not calls
    assert "ran its seeds together, so it cannot go on by seed" in capsys.readouterr().err


@pytest.mark.parametrize("script", ["table1.py", "curves.py"])
def test_only_seed_runs_just_those_seeds_by_seed_and_refuses_a_seed_the_cell_lacks(
    script, tmp_path, monkeypatch, capsys
):
    """--only-seed K runs seed K of the cell alone in RUN/seed{K}/ (by seed without the
    flag), the same one-seed run --by-seed gives it, and no other, and curves.py then
    draws no figure while the cell has seeds left (it would drop the cell from it); a
    seed past the cell's count is refused before anything runs, with the seeds it has."""
    from sicm_jax import runner

    module, calls, argv = _recording_runner(script, tmp_path, monkeypatch)
    module.main([*argv, "--by-seed"])
    every = list(calls)
    calls.clear()
    capsys.readouterr()
    code = module.main([*argv, "--only-seed", "2", "0", "2"])
    cell = os.path.join(str(tmp_path), "runs", "reach", "ddpg_her")
    assert [d for _, d in calls] == [os.path.join(cell, f"seed{k}") for k in (0, 2)]
    if script == "curves.py":  # seed 1 has not run: the figure is left for --collect-only
        assert code == 0 and not list(tmp_path.glob("*.png"))
        assert "not plotted: ddpg_her still has seeds to run" in capsys.readouterr().out
    assert [c for c, _ in calls] == [every[0][0], every[2][0]]
    calls.clear()
    capsys.readouterr()
    with pytest.raises(SystemExit) as e:
        module.main([*argv, "--only-seed", "1", "3"])
    assert e.value.code == 2 and not calls
    assert "--only-seed 3: the cells selected have seeds 0-2" in capsys.readouterr().err
    with pytest.raises(ValueError, match="has seeds 0-2, not \\[5\\]"):
        runner.run_cell(ex_config_run(seeds=3), {}, str(tmp_path), True, only_seeds=[5])


def ex_config_run(**kw):
    """Table I's Reach DDPG+HER cell with `kw` changed."""
    from sicm_jax import experiments as ex

    run = next(r for r in ex.load_experiment("table1")["runs"] if r["env"] == "reach")
    return {**run, **kw}


def ex_config(**kw):
    from sicm_jax import experiments as ex

    return ex.run_config(ex_config_run(**kw))


def test_suite_timeline_gives_each_workers_span_busy_time_and_files_in_order(tmp_path):
    """What tests/conftest.py writes (a start and an end line per test) summed per
    worker and file, against spans worked out by hand; interleaved workers, times
    relative to the suite's start."""
    lines = [
        "gw0 start 100.0 tests/a.py::t1",
        "gw1 start 100.5 tests/c.py::t1",
        "gw0 end 102.0 tests/a.py::t1",
        "gw0 start 102.5 tests/a.py::t2",
        "gw0 end 103.0 tests/a.py::t2",
        "gw0 start 104.0 tests/b.py::t1",
        "gw1 end 110.5 tests/c.py::t1",
        "gw0 end 107.0 tests/b.py::t1",
    ]
    path = tmp_path / "timeline"
    path.write_text("\n".join(lines) + "\n")
    spans = load("test_suite_time.py").worker_timeline(str(path), t0=99.0)
    assert spans == {
        "gw0": {
            "first_s": 1.0,
            "last_s": 8.0,
            "tests_s": 5.5,  # 2 + 0.5 + 3: the gaps between tests are not counted
            "files": {
                "tests/a.py": {"start_s": 1.0, "s": 2.5},
                "tests/b.py": {"start_s": 5.0, "s": 3.0},
            },
        },
        "gw1": {
            "first_s": 1.5,
            "last_s": 11.5,
            "tests_s": 10.0,
            "files": {"tests/c.py": {"start_s": 1.5, "s": 10.0}},
        },
    }
    assert load("test_suite_time.py").worker_timeline(str(tmp_path / "absent"), 0.0) == {}


def test_suite_process_log_counts_each_python_process_and_its_children(tmp_path):
    """Every Python process started with the logger's environment logs itself once at
    exit, a child too: here a parent that runs two children (a module and a -c script),
    one burning CPU; counted and summed per kind."""
    script = load("test_suite_time.py")
    env = {**os.environ, **script.process_logger(str(tmp_path), os.environ)}
    child = "import subprocess, sys; [subprocess.run([sys.executable, *a]) for a in {}]"
    burn = ["-c", "import time; t = time.process_time()\nwhile time.process_time() - t < 0.3: pass"]
    quiet = ["-m", "json.tool", "--help"]
    done = subprocess.run(
        [sys.executable, "-c", child.format([burn, quiet])], env=env, capture_output=True
    )
    assert done.returncode == 0, done.stderr
    kinds = script.process_summary(str(tmp_path / "processes.jsonl"))
    assert set(kinds) == {"python -c", "json/tool.py"}, kinds
    assert kinds["python -c"]["n"] == 2 and kinds["json/tool.py"]["n"] == 1
    assert kinds["python -c"]["cpu_s"] >= 0.3  # the burner's own seconds
    assert kinds["json/tool.py"]["cpu_s"] < 0.3
    assert script.process_summary(str(tmp_path / "absent.jsonl")) == {}


def test_suite_idle_cores_are_shared_among_the_tests_running_then(tmp_path):
    """Made-up /proc/stat samples on 2 cores, worked out by hand: second 0-1 fully busy,
    1-2 one core idle (tests a and b running: half each), 2-3 both idle with 0.5 core
    stolen (only b running: 1.5 idle core-seconds, steal is not idle)."""
    (tmp_path / "timeline").write_text(
        "gw0 start 100.0 a\ngw1 start 100.5 b\ngw0 end 102.0 a\ngw1 end 103.0 b\n"
    )
    samples = [(100.0, 0.0, 0.0, 0.0), (101.0, 2.0, 0.0, 2.0)]
    samples += [(102.0, 3.0, 0.0, 4.0), (103.0, 3.0, 0.5, 6.0)]
    usage = load("test_suite_time.py").idle_by_test(samples, str(tmp_path / "timeline"), 2)
    assert usage["idle_core_s"] == 2.5 and usage["steal_core_s"] == 0.5
    assert usage["busy_fraction"] == round(1 - 2.5 / 6, 3)
    assert usage["idle_during"] == [
        {"test": "b", "idle_core_s": 2.0},
        {"test": "a", "idle_core_s": 0.5},
    ]
    busy, steal, total = load("test_suite_time.py").read_cpu_times()
    assert 0 < busy <= total and 0 <= steal <= total


def test_failure_modes_sorts_hand_made_block_paths():
    """One made-up failed episode per mode (5 cm threshold, block resting at z 0.425,
    goal 20 cm away along x), and the order of the rules: a block that fell after
    passing through the goal is 'fell'."""
    mode = load("failure_modes.py").failure_mode
    goal = np.array([1.5, 0.75, 0.425])
    rest = np.array([1.3, 0.75, 0.425])

    def path(*xs, z=0.425):
        return np.array([[x, 0.75, z] for x in xs])

    assert mode(np.array([rest] * 51), goal) == "untouched"
    assert mode(path(1.3, 1.35, 1.4, 1.42), goal) == "short"  # 8 cm short at the end
    assert mode(path(1.3, 1.25, 1.2), goal) == "far"  # pushed away
    assert mode(path(1.3, 1.4, 1.48, 1.6), goal) == "reached_then_left"  # 2 cm, then past
    fell = path(1.3, 1.4, 1.48, 1.6)
    fell[-1, 2] = 0.02
    assert mode(fell, goal) == "fell"
    # the reset's own position counts for neither 'reached' nor 'moved'
    assert mode(np.array([goal] + [rest] * 3), goal) == "far"


def test_failure_modes_bins_success_by_value():
    """Hand-made values: each bin [lo, hi) counts its episodes and their mean success;
    empty bins are left out, and a value on an edge goes to the upper bin."""
    binned = load("failure_modes.py").binned
    values = np.array([0.0, 0.05, 0.1, 0.25, 0.29, 0.5])
    success = np.array([1.0, 0.0, 1.0, 1.0, 0.0, 1.0])
    got = binned(values, success, (0.0, 0.1, 0.2, 0.3, 1.0))
    assert [(b["from_m"], b["to_m"], b["episodes"], b["success"]) for b in got] == [
        (0.0, 0.1, 2, 0.5),
        (0.1, 0.2, 1, 1.0),
        (0.2, 0.3, 2, 0.5),
        (0.3, 1.0, 1, 1.0),
    ]
    assert binned(values, success, (2.0, 3.0)) == []


def test_transfer_pairs_episodes_and_lists_those_the_envs_disagree_on():
    """Five made-up paired episodes (seeds 10-14): the counts of both / one env only /
    neither add up to the episodes, and the two that succeed in one env only are listed
    with their goal's height above the block, the block's distance from the goal
    (worked out by hand) and their final distances in both envs; Reach (no block)
    lists the goal alone."""
    paired = load("transfer.py").paired
    ours = np.array([1.0, 0.0, 1.0, 0.0, 1.0])
    theirs = np.array([1.0, 1.0, 0.0, 0.0, 1.0])
    block = [1.3, 0.75, 0.425]
    goals = [[1.3, 0.75, 0.425], [1.3, 0.95, 0.725], [1.6, 1.15, 0.425]]
    first = [
        {"observation": np.array([0.0] * 3 + block + [0.0] * 19), "desired_goal": np.array(g)}
        for g in (goals * 2)[:5]
    ]
    ends = (np.array([0.01, 0.2, 0.049, 0.3, 0.0]), np.array([0.02, 0.03, 0.051, 0.3, 0.04]))
    got = paired(ours, theirs, first, 10, True, ends)
    assert (got["both"], got["mjx_only"], got["gymnasium_only"], got["neither"]) == (2, 1, 1, 1)
    one, two = got["disagreements"]
    assert (one["episode"], one["seed"], one["succeeds_in"]) == (1, 11, "gymnasium")
    assert abs(one["goal_height"] - 0.3) < 1e-9 and abs(one["initial_distance"] - 0.2) < 1e-9
    assert (two["episode"], two["seed"], two["succeeds_in"]) == (2, 12, "mjx")
    assert abs(two["goal_height"]) < 1e-9 and abs(two["initial_distance"] - 0.5) < 1e-9
    assert (one["final_distance_mjx"], one["final_distance_gymnasium"]) == (0.2, 0.03)
    assert (two["final_distance_mjx"], two["final_distance_gymnasium"]) == (0.049, 0.051)
    reach = paired(ours, theirs, first, 0, False, ends)["disagreements"]
    assert [d["goal"] for d in reach] == [goals[1], goals[2]]
    assert not {"goal_height", "initial_distance"} & set(reach[0])


def test_compare_failure_modes_pools_and_pairs_the_misses(tmp_path, capsys):
    """Two made-up failure_modes.py files of the same two policies (10 and 20 episodes):
    pooled success and modes, worked out by hand, and the misses paired by policy and
    episode seed; files of other policies are refused with exit 2."""
    import json

    def row(policy, episodes, success, failed):
        modes = {m: sum(f["mode"] == m for f in failed) for m in ("fell", "short", "far")}
        return {"policy": policy, "episodes": episodes, "success": success,
                "modes": modes, "failed": failed}  # fmt: skip

    def miss(episode, mode):
        return {"episode": episode, "mode": mode}

    first = [
        row("a", 10, 0.8, [miss(3, "fell"), miss(7, "short")]),
        row("b", 20, 0.95, [miss(2, "far")]),
    ]
    second = [
        row("a", 10, 0.9, [miss(7, "far")]),
        row("b", 20, 0.9, [miss(2, "far"), miss(5, "fell")]),
    ]
    paths = []
    for name, rows in (("gym", first), ("mjx", second)):
        paths.append(str(tmp_path / f"{name}.json"))
        with open(paths[-1], "w") as f:
            json.dump({"rows": [{**r, "sim": name} for r in rows]}, f)
    module = load("compare_failure_modes.py")
    assert module.pooled(first)["success"] == (8 + 19) / 30
    assert module.pooled(second)["modes"] == {
        "fell": 1, "untouched": 0, "reached_then_left": 0, "short": 0, "far": 2
    }  # fmt: skip
    pair = module.shared(first, second)
    assert (pair["both"], pair["first_only"], pair["second_only"]) == (2, 1, 1)
    assert pair["first_only_modes"]["fell"] == 1 and pair["second_only_modes"]["fell"] == 1
    out = tmp_path / "cmp.json"
    assert module.main([*paths, "--out", str(out)]) == 0
    (got,) = json.loads(out.read_text())["rows"]
    assert got["first"]["sim"] == "gym" and got["second"]["episodes"] == 30 and got["both"] == 2
    assert "misses in both: 2; in the first only (gym): 1 (fell 1)" in capsys.readouterr().out
    with open(paths[1], "w") as f:
        json.dump({"rows": second[:1]}, f)
    assert module.main(paths) == 2
    assert "other policies" in capsys.readouterr().err
    # the same policies and counts from other reset seeds: their episodes differ
    with open(paths[1], "w") as f:
        json.dump({"rows": [{**r, "seed": 100} for r in second]}, f)
    assert module.main(paths) == 2
    assert "seeds: nothing to pair" in capsys.readouterr().err
    assert module.shared([{**r, "seed": 0} for r in first], second)["both"] == 2  # 0: default


def test_failure_modes_and_transfer_on_both_simulators_agree_episode_by_episode(tmp_path):
    """A committed PickAndPlace policy on 4 episodes (reset seeds 26-29), in one
    process: failure_modes.py on FetchPickAndPlace-v4 and, with --sim mjx, on our env,
    and transfer.py on both. Each failure_modes run's bins hold every episode and
    average to its success, every miss has one mode, each miss's goal height is in the
    task's range (reference.md: up to 0.45 m above the table); its success in each
    simulator is transfer.py's for that simulator (other rollout code for FetchX-v4);
    transfer's paired counts add up, and each episode it lists as met in one simulator
    only ended within 5 cm there and at least 5 cm away in the other."""
    import json

    policy = os.path.join(
        ROOT, "results", "v2", "runs", "pick_and_place", "ddpg_her_per", "seed1", "policy_seed1"
    )
    episodes = ["--episodes", "4", "--seed", "26"]
    success = {}
    for sim in ("gymnasium", "mjx"):
        out = tmp_path / f"fm_{sim}.json"
        main = load("failure_modes.py").main
        assert main([policy, *episodes, "--sim", sim, "--out", str(out)]) == 0
        (row,) = json.loads(out.read_text())["rows"]
        assert row["env"] == "FetchPickAndPlace-v4" and row["sim"] == sim
        assert row["episodes"] == 4 and row["seed"] == 26
        misses = round(4 * (1 - row["success"]))
        assert len(row["failed"]) == misses == sum(row["modes"].values()), sim
        for key in ("by_initial_distance", "by_goal_height"):
            bins = row[key]
            assert sum(b["episodes"] for b in bins) == 4, (sim, key)
            mean = sum(b["episodes"] * b["success"] for b in bins) / 4
            assert abs(mean - row["success"]) < 1e-9, (sim, key)
        for f in row["failed"]:
            assert -0.01 <= f["goal_height"] <= 0.46 and f["max_lift"] >= -0.01, (sim, f)
        success[sim] = row["success"]
    out = tmp_path / "transfer.json"
    assert load("transfer.py").main([policy, *episodes, "--out", str(out)]) == 0
    (row,) = json.loads(out.read_text())["rows"]
    assert (row["mjx_success"], row["gymnasium_success"]) == (success["mjx"], success["gymnasium"])
    counts = [row[k] for k in ("both", "mjx_only", "gymnasium_only", "neither")]
    assert sum(counts) == 4 and row["both"] + row["mjx_only"] == round(4 * success["mjx"])
    assert len(row["disagreements"]) == row["mjx_only"] + row["gymnasium_only"]
    for d in row["disagreements"]:
        met, missed = ("mjx", "gymnasium") if d["succeeds_in"] == "mjx" else ("gymnasium", "mjx")
        assert d[f"final_distance_{met}"] < 0.05 <= d[f"final_distance_{missed}"], d
        assert 26 <= d["seed"] <= 29 and d["seed"] == 26 + d["episode"]


def test_suite_env_hands_down_no_cache_that_importing_sicm_jax_named():
    """Importing sicm_jax in the timing script sets JAX_COMPILATION_CACHE_DIR to the
    machine's cache: the `none` and `empty` suites must not inherit it (a `none` run
    that did read the machine's warm cache), `as-is` keeps it."""
    suite_env = load("test_suite_time.py").suite_env
    parent = {
        "PATH": "/bin",
        "TF_CPP_MIN_LOG_LEVEL": "1",
        "JAX_COMPILATION_CACHE_DIR": "/home/u/.cache/sicm_jax/xla",
        "SICM_COMPILATION_CACHE": "/elsewhere",
        "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "1",
    }
    none = suite_env("none", parent, "/tmp/t")
    assert none["SICM_NO_COMPILATION_CACHE"] == "1" and none["PATH"] == "/bin"
    assert not {"JAX_COMPILATION_CACHE_DIR", "SICM_COMPILATION_CACHE"} & set(none)
    for mode in ("empty", "warm"):
        env = suite_env(mode, {**parent, "SICM_NO_COMPILATION_CACHE": "1"}, "/tmp/t")
        assert env["SICM_COMPILATION_CACHE"] == os.path.join("/tmp/t", "xla")
        assert "JAX_COMPILATION_CACHE_DIR" not in env and "SICM_NO_COMPILATION_CACHE" not in env
    as_is = suite_env("as-is", parent, "/tmp/t")
    assert as_is == {k: v for k, v in parent.items() if k != "TF_CPP_MIN_LOG_LEVEL"}


def test_compile_profile_sums_events_per_test_and_process():
    """Hand-made event lines of two processes: one test's compiles are summed over the
    pytest worker and its subprocess; events outside a test and other events apart."""
    aggregate = load("compile_profile.py").aggregate
    compile_, trace = (
        "/jax/core/compile/backend_compile_duration",
        "/jax/core/compile/jaxpr_trace_duration",
    )
    lines = [
        {"events": [[trace, 0.5, "t.py::a"], [compile_, 2.0, "t.py::a"], [compile_, 1.0, ""]]},
        {"events": [[compile_, 3.0, "t.py::a"], ["/jax/other", 9.0, "t.py::a"]]},
    ]
    got = aggregate(lines)
    assert got["t.py::a"] == {
        "trace_s": 0.5,
        "lower_s": 0.0,
        "compile_s": 5.0,
        "compiles": 2,
        "processes": 2,
    }
    assert got["(no test)"]["compile_s"] == 1.0 and got["(no test)"]["processes"] == 1


def test_compile_profile_lists_each_program_and_its_repeated_compiles():
    """Hand-made program records of three processes: a program compiled with one cache
    key in two processes is one row with its repeat's seconds; the same name under
    another key, and a compile with the cache off, are rows of their own."""
    programs = load("compile_profile.py").programs
    lines = [
        {
            "events": [],
            "programs": [["jit_cycle", "k1", 10.0, "t.py::a"], ["jit_f", None, 1.0, ""]],
        },
        {"events": [], "programs": [["jit_cycle", "k1", 12.0, "t.py::b"]]},
        {"events": [], "programs": [["jit_cycle", "k2", 4.0, "t.py::b"]]},
        {"events": []},  # a process from before program records
    ]
    got = {(r["program"], r["key"]): r for r in programs(lines)}
    assert set(got) == {("jit_cycle", "k1"), ("jit_cycle", "k2"), ("jit_f", None)}
    cycle = got["jit_cycle", "k1"]
    assert cycle["compiles"] == 2 and cycle["processes"] == 2
    assert cycle["compile_s"] == 22.0 and cycle["repeat_s"] == 12.0
    assert cycle["tests"] == ["t.py::a", "t.py::b"]
    assert got["jit_cycle", "k2"]["repeat_s"] == 0.0
    assert got["jit_f", None]["tests"] == ["(no test)"]
    assert programs(lines)[0]["key"] == "k1"  # the most repeated seconds first


_PROFILED = """
import subprocess, sys
import jax, jax.numpy as jnp

def test_in_process():
    jax.jit(lambda x: jnp.sin(x) * 3)(jnp.ones(4)).block_until_ready()

def test_in_a_subprocess():
    code = "import jax, jax.numpy as jnp; jax.jit(lambda x: jnp.cos(x) + 7)(jnp.ones(5))"
    subprocess.run([sys.executable, "-c", code], check=True)
"""


def test_compile_profile_sees_compiles_in_the_tests_subprocesses(tmp_path):
    """A real pytest run of two tests through the script: the compile in the test's own
    process and the one in the subprocess it starts are each attributed to their test."""
    test_file = tmp_path / "test_profiled.py"
    test_file.write_text(_PROFILED)
    out = tmp_path / "profile.json"
    proc = subprocess.run(
        [
            sys.executable,
            os.path.join(BENCHMARKS, "compile_profile.py"),
            "--out",
            str(out),
            "--",
            str(test_file),
            "-n",
            "0",
            "-p",
            "no:cacheprovider",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    import json

    rows = {r["test"].split("::")[-1]: r for r in json.loads(out.read_text())["rows"]}
    for name in ("test_in_process", "test_in_a_subprocess"):
        assert rows[name]["compiles"] >= 1 and rows[name]["compile_s"] > 0, rows
        assert rows[name]["processes"] == 1, rows  # the worker, or only the subprocess
    # XLA's own compiles, by program (the table's rows: the JSON keeps programs of 1 s or
    # more): each test's lambda, once, in its own process
    table = json.loads(out.read_text())["table"]
    lambdas = [line.split("|") for line in table if line.startswith("| jit__lambda |")]
    assert sorted(cells[7].strip() for cells in lambdas) == [
        "test_in_a_subprocess",
        "test_in_process",
    ], table
    assert all(cells[3].strip() == "1" and cells[4].strip() == "1" for cells in lambdas), table


def test_table1_says_when_each_method_first_reached_levels_below_the_threshold(tmp_path):
    """Push's 100% was reached by no method in 16,000 episodes; the table's lower levels
    (50, 90, 95%) still order them. Checked on the committed Push logs of results/v2
    against crossings found here by brute force: the first test round whose mean over
    seeds reaches the level, and the seeds' median of their own first rounds."""
    import json
    import shutil
    from fractions import Fraction

    def crossings(path: str, level: float) -> tuple[int | None, float | None]:
        rounds = []
        with open(path) as f:
            for row in map(json.loads, f):
                rounds += [(t["episodes"], t["test_success"]) for t in row["tests"]]
        # exact counts of the 80 test episodes (the logs' float32 rounds some k/80 below)
        rounds = [(e, [round(x * 80) for x in s]) for e, s in rounds]
        need = Fraction(str(level)) * 80
        mean = next((e for e, s in rounds if Fraction(sum(s), len(s)) >= need), None)
        seeds = []
        for k in range(len(rounds[0][1])):
            seeds.append(next((e for e, s in rounds if s[k] >= need), None))
        ranked = sorted(seeds, key=lambda e: float("inf") if e is None else e)
        return mean, ranked[len(ranked) // 2]  # 5 seeds: the third

    runs = {}
    for method in ("ddpg_her", "ddpg_her_sicm"):
        run = os.path.join(ROOT, "results", "v2", "runs", "push", method)
        shutil.copytree(run, tmp_path / "runs" / "push" / method)
        runs[method] = os.path.join(run, "metrics.jsonl")
    module = load("table1.py")
    assert module.LEVELS == (0.5, 0.9, 0.95)
    assert module.main(["--envs", "push", "--collect-only", "--root", str(tmp_path)]) == 0
    lines = (tmp_path / "table1.md").read_text().splitlines()
    rows = {line.split(" | ")[1]: line for line in lines if line.startswith("| Push | ")}
    her, sicm = rows["DDPG+HER"].split(" | "), rows["DDPG+HER+S-ICM"].split(" | ")
    for i, level in enumerate(module.LEVELS):
        (h, h_med), (s, s_med) = (
            crossings(runs["ddpg_her"], level),
            crossings(runs["ddpg_her_sicm"], level),
        )
        assert h is not None and s is not None, level
        assert her[2 + i] == f"{h:,} ({h_med:,}, 5/5)", (level, her)
        assert sicm[2 + i] == f"{s:,} ({s_med:,}, 5/5)", (level, sicm)
        assert her[5 + i].rstrip(" |") == "1.00"
        assert sicm[5 + i].rstrip(" |") == f"{s / h:.2f}"
    assert "| Push | DDPG+HER+PER |" not in "\n".join(lines)  # not run under this root


def test_program_digests_name_every_program_that_differs():
    """benchmarks/program_digests.py's comparison: one line per changed program, and a
    config only one side has; equal digests give none. Bad config names are refused."""
    module = load("program_digests.py")
    before = {"reach/ddpg_her/1": {"cycles": "a", "test": "b"}, "reach/sac_her/1": {"test": "c"}}
    after = {"reach/ddpg_her/1": {"cycles": "a", "test": "B", "whole_run": "w"}}
    assert module.differences(before, before) == []
    assert module.differences(before, after) == [
        "reach/ddpg_her/1 test: b -> B",
        "reach/ddpg_her/1 whole_run: None -> w",
        "reach/sac_her/1: only in before",
    ]
    assert module.parse_config("td3_her_sicm/2") == ("td3_her_sicm", 2)
    for bad in ("ddpg_her", "ddpg_her/0", "ddpg_her/two"):
        with pytest.raises(Exception, match="METHOD/WORKERS"):
            module.parse_config(bad)
    assert module.digest("x") == module.digest("x") != module.digest("y")


def test_a_named_warm_measurement_saves_its_empty_run_beside_it_not_over_the_default():
    """`--cache warm --out X` once overwrote test_suite_empty.json (another machine's
    committed measurement) with its first run: that run now goes beside X."""
    script = load("test_suite_time.py")
    out_path, results = script.out_path, os.path.join(script.ROOT, "benchmarks", "results")
    named = "benchmarks/results/test_suite_warm_vm_2026.json"
    assert out_path("warm", "warm", named, None) == named
    assert (
        out_path("empty", "warm", named, None) == "benchmarks/results/test_suite_empty_vm_2026.json"
    )
    assert out_path("empty", "warm", "/tmp/x.json", None) == "/tmp/x_empty.json"
    assert out_path("empty", "warm", None, None) == os.path.join(results, "test_suite_empty.json")
    assert out_path("none", "none", None, "0") == os.path.join(results, "test_suite_none_n0.json")
