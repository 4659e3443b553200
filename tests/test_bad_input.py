"""Bad input through the real entry points, in subprocesses (issue #11): every case ends
with exit code 2, no traceback, one or two lines saying what is wrong, and nothing
written or changed in the run directory it names."""

from __future__ import annotations

import concurrent.futures
import hashlib
import json
import os
import subprocess
import sys

import numpy as np
import pytest
from blocked_imports import HEAVY, blocked_argv, run_blocked

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

OBS, GOAL, HID, ACT = 10, 3, 8, 4  # a Reach-shaped policy, written by hand


def write_policy(base: str, meta_edit=None, arrays_edit=None) -> str:
    """A valid policy file pair (independent of export.py), then the given damage."""
    from envs.registry import OBSERVATION_LAYOUT

    rng = np.random.default_rng(0)
    arrays = {
        "kernel_0": rng.normal(size=(OBS + GOAL, HID)).astype(np.float32),
        "bias_0": np.zeros(HID, np.float32),
        "kernel_1": rng.normal(size=(HID, ACT)).astype(np.float32),
        "bias_1": np.zeros(ACT, np.float32),
        "obs_mean": np.zeros(OBS, np.float32),
        "obs_std": np.ones(OBS, np.float32),
        "goal_mean": np.zeros(GOAL, np.float32),
        "goal_std": np.ones(GOAL, np.float32),
    }
    meta = {
        "format": "sicm_jax.policy",
        "format_version": 1,
        "env": "reach",
        "method": "ddpg_her",
        "observation_size": OBS,
        "goal_size": GOAL,
        "action_size": ACT,
        "observation_layout": [list(x) for x in OBSERVATION_LAYOUT["reach"]],
        "clip_obs": 200.0,
        "norm_clip": 5.0,
        "n_layers": 2,
    }
    if meta_edit:
        meta = meta_edit(meta)
    if arrays_edit:
        arrays = arrays_edit(arrays)
    np.savez(base + ".npz", **arrays)
    with open(base + ".json", "w") as f:
        f.write(meta if isinstance(meta, str) else json.dumps(meta))
    return base


def _del(d, k):
    d = dict(d)
    del d[k]
    return d


def _set(d, k, v):
    return {**d, k: v}


def _raw(path: str, data: bytes) -> None:
    with open(path, "wb") as f:
        f.write(data)


def _build_cases(tmp: str) -> list[tuple[str, list[str], str]]:
    """(id, argv after python, expected message fragment). Files are made here."""
    run = [sys.executable, "-m", "sicm_jax.run", "env=reach", "schedule=ci"]
    deploy = [sys.executable, "-m", "sicm_jax.deploy"]

    def run_jax_free(*argv: str) -> list[str]:
        """sicm_jax.run with the heavy libraries unimportable: it checks the run
        directory (a file, another run's) before loading them."""
        return blocked_argv("sicm_jax.run", [*run[3:], *argv])

    def benchmark(script: str, *argv: str) -> list[str]:
        """The script refusing its arguments with the heavy libraries unimportable: it
        checks them before loading JAX, MuJoCo, flax, optax, orbax or scipy."""
        return blocked_argv(f"benchmarks/{script}", list(argv), (*HEAVY, "scipy"))

    good = write_policy(os.path.join(tmp, "good"))
    out = os.path.join(tmp, "run_out")  # must stay absent
    a_file = os.path.join(tmp, "a_file")
    _raw(a_file, b"x")

    # An existing run directory with another method's config: must stay untouched.
    from sicm_jax.config import TrainConfig

    existing = os.path.join(tmp, "existing")
    os.makedirs(existing)
    cfg = TrainConfig(env="reach", method="ddpg_her", schedule="ci").resolve()
    with open(os.path.join(existing, "config.json"), "w") as f:
        json.dump(cfg.to_dict(), f, indent=2)

    def damaged(name, meta_edit=None, arrays_edit=None):
        return write_policy(os.path.join(tmp, name), meta_edit, arrays_edit)

    zero = damaged("zero")
    _raw(zero + ".npz", b"")
    trunc = damaged("trunc")
    with open(good + ".npz", "rb") as f:
        _raw(trunc + ".npz", f.read()[:100])
    garbage = damaged("garbage")
    _raw(garbage + ".npz", os.urandom(512))
    notobj = damaged("notobj", meta_edit=lambda m: "[1, 2, 3]")
    badjson = damaged("badjson", meta_edit=lambda m: '{"format": ')
    nolayers = damaged("nolayers", meta_edit=lambda m: _del(m, "n_layers"))
    strlayers = damaged("strlayers", meta_edit=lambda m: _set(m, "n_layers", "two"))
    noarray = damaged("noarray", arrays_edit=lambda a: _del(a, "bias_1"))
    nan = damaged(
        "nan", arrays_edit=lambda a: _set(a, "kernel_1", np.full((HID, ACT), np.nan, np.float32))
    )
    shape = damaged(
        "shape", arrays_edit=lambda a: _set(a, "kernel_0", np.zeros((OBS, HID), np.float32))
    )
    ints = damaged("ints", arrays_edit=lambda a: _set(a, "bias_0", np.zeros(HID, np.int64)))
    newer = damaged("newer", meta_edit=lambda m: _set(m, "format_version", 99))

    return [
        # --- python -m sicm_jax.run
        ("run-grammar", run + ["hidden=[256,", f"out_dir={out}"], "cannot parse 'hidden=[256,'"),
        (
            "run-unknown-option",
            run + ["episodes=abc", f"out_dir={out}"],
            "unknown option 'episodes'",
        ),
        ("run-typo", run + ["etaa=0.1", f"out_dir={out}"], "did you mean eta"),
        ("run-not-int", run + ["epochs=abc", f"out_dir={out}"], "epochs must be an integer"),
        ("run-float-seeds", run + ["seeds=1.5", f"out_dir={out}"], "seeds must be an integer"),
        ("run-zero-epochs", run + ["epochs=0", f"out_dir={out}"], "epochs must be a positive"),
        (
            "run-keep-no-checkpoint",
            run + ["keep_checkpoints=0", f"out_dir={out}"],
            "keep_checkpoints must be >= 1",
        ),
        ("run-negative-seed", run + ["seed=-1", f"out_dir={out}"], "seed must be an integer in"),
        (
            "run-huge-seed",
            run + ["seed=4294967296", f"out_dir={out}"],
            "seed must be an integer in",
        ),
        ("run-nan-eta", run + ["eta=.nan", f"out_dir={out}"], "eta must be >= 0"),
        ("run-env", run + ["env=slide", f"out_dir={out}"], "unknown environment 'slide'"),
        ("run-method", run + ["method=ppo_her", f"out_dir={out}"], "unknown method 'ppo_her'"),
        ("run-no-equals", run + ["reach", f"out_dir={out}"], "expected key=value"),
        ("run-too-many-workers", run + ["n_workers=4", f"out_dir={out}"], "only 2 devices"),
        ("run-out-dir-is-file", run_jax_free(f"out_dir={a_file}"), "is a file"),
        (
            "run-process-without-coordinator",
            run + ["num_processes=2", f"out_dir={out}"],
            "need coordinator=HOST:PORT",
        ),
        (
            "run-coordinator-no-port",
            run + ["coordinator=localhost", "num_processes=2", f"out_dir={out}"],
            "coordinator must be HOST:PORT",
        ),
        (
            "run-process-id-out-of-range",
            run
            + ["coordinator=localhost:1234", "num_processes=2", "process_id=2", f"out_dir={out}"],
            "process_id must be in [0, 1]",
        ),
        (
            "run-workers-not-multiple-of-processes",
            run
            + ["coordinator=localhost:1234", "num_processes=2", "n_workers=1", f"out_dir={out}"],
            "must be a multiple of num_processes=2",
        ),
        (
            "launch-zero-processes",
            [sys.executable, "-m", "sicm_jax.launch", "--processes", "0", "env=reach"],
            "--processes must be >= 1",
        ),
        (
            "launch-sets-process-id",
            [sys.executable, "-m", "sicm_jax.launch", "--processes", "2", "process_id=1"],
            "process_id= is set by the launcher",
        ),
        (
            "launch-workers-not-multiple",
            [sys.executable, "-m", "sicm_jax.launch", "--processes", "2", "n_workers=1"],
            "must be a multiple of num_processes=2",
        ),
        (
            "run-different-config",
            run_jax_free("method=ddpg_her_sicm", f"out_dir={existing}"),
            "different config",
        ),
        # --- python -m sicm_jax.deploy
        ("deploy-missing", deploy + [os.path.join(tmp, "nope")], "not found"),
        ("deploy-zero-byte", deploy + [zero], "is empty (0 bytes)"),
        ("deploy-truncated", deploy + [trunc], "is damaged or not a policy"),
        ("deploy-garbage", deploy + [garbage], "is damaged or not a policy"),
        ("deploy-json-not-object", deploy + [notobj], "not the policy's metadata object"),
        ("deploy-json-invalid", deploy + [badjson], "is not valid JSON"),
        ("deploy-missing-key", deploy + [nolayers], "lacks the key 'n_layers'"),
        ("deploy-mistyped-key", deploy + [strlayers], "'n_layers' is 'two'"),
        ("deploy-missing-array", deploy + [noarray], "lacks array 'bias_1'"),
        ("deploy-nan-weights", deploy + [nan], "'kernel_1' has non-finite values"),
        ("deploy-wrong-shape", deploy + [shape], "network maps 10 -> 4"),
        ("deploy-wrong-dtype", deploy + [ints], "'bias_0' has dtype int64"),
        ("deploy-newer-format", deploy + [newer], "format version 99"),
        ("deploy-episodes", deploy + [good, "episodes=abc"], "episodes must be an integer"),
        ("deploy-env", deploy + [good, "env=FetchSlide-v4"], "unknown environment"),
        ("deploy-option", deploy + [good, "steps=3"], "unknown option 'steps'"),
        ("deploy-layout", deploy + [good, "env=FetchPush-v4"], "observation layout"),
        # --- export, plot, benchmarks
        ("export-not-a-run", [sys.executable, "-m", "sicm_jax.export", tmp], "no config.json"),
        ("plot-not-a-run", [sys.executable, "-m", "sicm_jax.plot", tmp], "not a run directory"),
        (
            "benchmark-bad-choice",
            benchmark("table1.py", "--envs", "slide"),
            "invalid choice: 'slide'",
        ),
        (
            "benchmark-missing-test-file",
            benchmark("test_suite_time.py", "--tests", "tests/no_such.py"),
            "no such test file",
        ),
        *[
            (
                f"benchmark-{name[:-3]}-unknown-flag",
                benchmark(name, "--no-such-flag"),
                "error: ",  # the flag, or a missing positional argument, named
            )
            for name in sorted(os.listdir(os.path.join(ROOT, "benchmarks")))
            if name.endswith(".py") and name != "report.py" and not name.startswith("_")
        ],
    ]


def _tree_digest(path: str) -> str:
    h = hashlib.sha256()
    for d, _, files in sorted(os.walk(path)):
        for name in sorted(files):
            p = os.path.join(d, name)
            h.update(p.encode())
            with open(p, "rb") as f:
                h.update(f.read())
    return h.hexdigest()


@pytest.fixture(scope="module")
def outcomes(tmp_path_factory):
    tmp = str(tmp_path_factory.mktemp("bad_input"))
    cases = _build_cases(tmp)
    before = _tree_digest(tmp)
    env = {**os.environ, "PYTHONWARNINGS": "ignore"}

    def one(case):
        _, argv, _ = case
        return subprocess.run(argv, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)

    with concurrent.futures.ThreadPoolExecutor(2) as pool:
        results = dict(zip([c[0] for c in cases], pool.map(one, cases)))
    return cases, results, before, _tree_digest(tmp)


@pytest.mark.heavy(seconds=27)
def test_there_are_at_least_25_cases(outcomes):
    assert len(outcomes[0]) >= 25


def test_every_bad_input_exits_2_with_a_short_message(outcomes):
    cases, results, _, _ = outcomes
    failures = []
    for name, _, needle in cases:
        r = results[name]
        lines = [line for line in r.stderr.splitlines() if line.strip()]
        ok = (
            r.returncode == 2
            and "Traceback" not in r.stderr
            and 1 <= len(lines) <= 2
            and needle in r.stderr
        )
        if not ok:
            failures.append(f"{name}: rc={r.returncode} stderr={r.stderr[-600:]!r}")
    assert not failures, "\n".join(failures)


def test_nothing_is_written_or_changed(outcomes):
    """The run commands wrote no run directory and changed no file they were given."""
    _, _, before, after = outcomes
    assert before == after


def _lock(path) -> bool:
    """Make `path` unwritable, even to root (the immutable attribute); False if this
    machine cannot (no chattr, no CAP_LINUX_IMMUTABLE, a filesystem without it)."""
    if os.geteuid() != 0:
        path.chmod(0o555)
        return True
    done = subprocess.run(["chattr", "+i", str(path)], capture_output=True)
    return done.returncode == 0


def _unlock(path) -> None:
    if os.geteuid() == 0:
        subprocess.run(["chattr", "-i", str(path)], capture_output=True)
    path.chmod(0o755)


def test_an_unwritable_run_directory_exits_2_before_anything_is_written(tmp_path):
    out = tmp_path / "locked"
    out.mkdir()
    if not _lock(out):
        pytest.skip("cannot make a directory unwritable here (root without chattr +i)")
    try:
        # with JAX and MuJoCo unimportable: the directory is checked before they load
        r = run_blocked("sicm_jax.run", ["env=reach", "schedule=ci", f"out_dir={out}"])
        assert r.returncode == 2 and "is not writable" in r.stderr, r.stderr[-600:]
        lines = [line for line in r.stderr.splitlines() if line.strip()]
        assert "Traceback" not in r.stderr and len(lines) == 1 and os.listdir(out) == []
    finally:
        _unlock(out)


# ------------------------------------------------------------ metrics.jsonl on resume
def _rows(n):
    return [{"epoch": e, "test_success": [0.1 * e]} for e in range(1, n + 1)]


def test_a_torn_last_metrics_line_is_dropped(tmp_path, capsys):
    from sicm_jax.runner import _read_history

    path = tmp_path / "metrics.jsonl"
    text = "".join(json.dumps(r) + "\n" for r in _rows(3))
    for torn in ('{"epoch": 4, "test_succ', '{"epoch": 4, "test_success": [0.4]'):
        path.write_text(text + torn)  # a kill while the 4th line was being appended
        assert _read_history(str(path), upto_epoch=3) == _rows(3)
        assert "torn last line" in capsys.readouterr().err
    # later complete lines (their checkpoint was lost) are dropped, earlier kept
    path.write_text(text)
    assert _read_history(str(path), upto_epoch=2) == _rows(2)


def test_a_damaged_metrics_line_before_the_last_is_an_error(tmp_path):
    from sicm_jax.runner import _read_history

    lines = [json.dumps(r) for r in _rows(3)]
    lines[1] = lines[1][:10]
    path = tmp_path / "metrics.jsonl"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(ValueError, match="line 2 is not a metrics record"):
        _read_history(str(path), upto_epoch=3)


def test_bad_run_options_are_refused_before_jax_or_mujoco_load():
    """An option the config rejects (here after reading the task's episode length) fails
    at once: the command line checks it before importing JAX or MuJoCo."""
    r = run_blocked("sicm_jax.run", ["env=push", "seeds=0"])
    assert r.returncode == 2, r.stderr[-2000:]
    assert r.stderr.strip() == "error: seeds must be a positive integer, got 0"


def test_export_and_plot_refuse_a_directory_that_is_no_run_before_loading_jax(tmp_path):
    """`sicm_jax.export` and `sicm_jax.plot` on a directory without a run's files end
    with their one-line error while JAX, MuJoCo (and, for plot, matplotlib) cannot be
    imported: they check the directory first."""
    for module, needle in (("sicm_jax.export", "no config.json"), ("sicm_jax.plot", "not a run")):
        r = run_blocked(module, [str(tmp_path)], blocked=(*HEAVY, "matplotlib"))
        assert r.returncode == 2 and "blocked" not in r.stderr, (module, r.stderr[-2000:])
        assert r.stderr.startswith("error: ") and needle in r.stderr, (module, r.stderr)
