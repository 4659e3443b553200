"""The run command: argument errors, a real run on disk (metrics, config, checkpoints,
exports), crash + resume equal to an uninterrupted run, half-written checkpoints, a
stop at a test-success threshold. The real run is the crash tests' reference run
(crash_runs.ARGS: 2 seeds on 2 workers, PER + S-ICM, TensorBoard on)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from crash_runs import ARGS, TIMING, cli_command, metric_rows, policy_arrays, run_cli

from sicm_jax.run import UsageError, parse

# The end-to-end tests share the crash tests' reference run (crash_runs.ARGS, the
# `uninterrupted` fixture: one run, one set of compiled programs, for both files).
CYCLES, ENVS, BATCHES, EPOCHS, WORKERS = 4, 4, 10, 4, 2  # as in ARGS and the ci schedule
SEEDS = (0, 1)


def cli(*args: str, env: dict | None = None, timeout: int = 900) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "sicm_jax.run", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env={**os.environ, **(env or {})},
    )


def test_parse_overrides_and_aliases():
    cfg, opts = parse(
        [
            "env=FetchPush-v4",
            "algo=ddpg_her_per",
            "seed=3",
            "seeds=5",
            "epochs=50",
            "n_envs=16",
            "eta=0.5",
            "hidden=[64,64]",
            "out_dir=/tmp/x",
        ]
    )
    assert (cfg.env, cfg.method, cfg.seed, cfg.seeds, cfg.epochs, cfg.n_envs, cfg.eta) == (
        "push",
        "ddpg_her_per",
        3,
        5,
        50,
        16,
        0.5,
    )
    assert cfg.hidden == (64, 64) and (cfg.her, cfg.per, cfg.icm) == (True, True, False)
    assert opts["out_dir"] == "/tmp/x"
    cfg, opts = parse(["env=push"])
    assert (
        cfg.method == "ddpg_her_sicm" and cfg.epochs == 200 and cfg.eta == 0.8
    )  # the paper's settings
    assert opts["out_dir"] == "runs/push_ddpg_her_sicm_seed0"


@pytest.mark.parametrize(
    "args,needle",
    [
        (["env=slide"], "reach, push, pick_and_place"),
        (["algo=td4_her"], "valid learners: ddpg, td3, sac"),
        (["eta=-1"], "eta must be >= 0"),
        (["epochs=0"], "epochs must be a positive integer"),
        (["etaa=0.1"], "did you mean eta"),
        (["seeds=two"], "seeds must be an integer"),
        (["push"], "expected key=value"),
        (["hidden=5"], "list of integers"),
        (["test_every=7"], "must divide n_cycles=50"),
        (["clip_return_upper=-1"], "clip_return_upper must be in"),
        (["stop_at_sucess=1.0"], "did you mean stop_at_success"),
        (["stop_at_success=2"], r"stop_at_success must be in \(0, 1\]"),
    ],
)
def test_bad_arguments_name_the_valid_choices(args, needle):
    with pytest.raises(UsageError, match=needle):
        parse(args)


def test_cli_exits_2_with_message_and_help_lists_options():
    bad = cli("env=push", "eta=-0.5")
    assert bad.returncode == 2 and "eta must be >= 0" in bad.stderr
    help_ = cli("--help")
    assert help_.returncode == 0
    for key in (
        "env",
        "method",
        "seeds",
        "epochs",
        "eta",
        "out_dir",
        "quiet",
        "n_workers",
        "test_every",
        "buffer_size",
        "clip_return_upper",
        "per_beta_updates",
        "stop_at_success",
        "stop_patience",
    ):
        assert f"\n  {key} " in help_.stdout


def _beta_means(epochs: int) -> np.ndarray:
    """Mean PER beta per epoch, written out: beta(n) = 0.4 + 0.6 min(n / H, 1) at update n,
    H = the updates of the run as planned at its start (4 epochs)."""
    per_epoch = CYCLES * BATCHES
    n = np.arange(epochs * per_epoch)
    beta = 0.4 + 0.6 * np.minimum(n / (EPOCHS * per_epoch), 1.0)
    return beta.reshape(epochs, per_epoch).mean(axis=1)


def _rows(out):
    with open(os.path.join(out, "metrics.jsonl")) as f:
        return [json.loads(line) for line in f]


def _strip(row: dict, also: tuple[str, ...] = ()) -> dict:
    return {k: v for k, v in row.items() if k not in (*TIMING, *also)}


def _same_policies(a: str, b: str) -> bool:
    want, got = policy_arrays(a), policy_arrays(b)
    return want.keys() == got.keys() and all(np.array_equal(want[k], got[k]) for k in want)


@pytest.mark.heavy(seconds=65)
def test_run_writes_config_metrics_checkpoints_and_policy(uninterrupted):
    out, _ = uninterrupted
    rows = _rows(out)
    assert [r["epoch"] for r in rows] == [1, 2, 3, 4]
    for key in (
        "episodes",
        "env_steps",
        "test_success",
        "q_mean",
        "critic_loss",
        "actor_loss",
        "forward_loss",
        "intrinsic_reward",
        "env_nan_resets",
        "nan_updates",
        "wall_time_s",
        "env_steps_per_s",
    ):
        assert key in rows[-1], key
    per_epoch = CYCLES * ENVS
    assert rows[-1]["episodes"] == EPOCHS * per_epoch and rows[-1]["env_steps"] == 4 * 16 * 50
    # a test round every 2 cycles (8 episodes); the epoch's test_success is its last
    assert [[t["episodes"] for t in r["tests"]] for r in rows] == [
        [8, 16],
        [24, 32],
        [40, 48],
        [56, 64],
    ]
    assert all(r["test_success"] == r["tests"][-1]["test_success"] for r in rows)
    assert all(len(r["test_success"]) == len(SEEDS) for r in rows)
    with open(os.path.join(out, "config.json")) as f:
        cfg = json.load(f)
    assert cfg["env"] == "reach" and cfg["eta"] == 0.05 and cfg["gamma"] == pytest.approx(0.98)
    # PER's beta horizon, pinned at the start: the run's 4 x 4 x 10 updates
    assert cfg["per_beta_updates"] == EPOCHS * CYCLES * BATCHES
    np.testing.assert_allclose([r["per_beta"][0] for r in rows], _beta_means(4), rtol=1e-5)
    for seed in SEEDS:
        assert os.path.exists(os.path.join(out, f"policy_seed{seed}.npz"))
    # checkpoints kept: the last 2 epochs and the best by mean test success (a tie: the later)
    success = [r["test_success_mean"] for r in rows]
    best = max(e for e, v in enumerate(success, start=1) if v == max(success))
    kept = {int(d) for d in os.listdir(os.path.join(out, "checkpoints")) if d.isdigit()}
    assert kept == {EPOCHS - 1, EPOCHS, best}


@pytest.mark.heavy(seconds=27)
def test_crash_mid_epoch_then_resume_equals_uninterrupted(uninterrupted, tmp_path):
    out = str(tmp_path / "crashed")
    # 4 chunks of 1 cycle per epoch: the 6th ends inside epoch 2, before its 1st test round
    crashed = run_cli(out, {"SICM_CRASH_AFTER_CHUNKS": "6"})
    assert crashed.returncode == 3
    assert [r["epoch"] for r in _rows(out)] == [1]
    resumed = run_cli(out)
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert metric_rows(out) == metric_rows(uninterrupted[0])
    assert _same_policies(out, uninterrupted[0])
    assert "note: this run last started" not in resumed.stderr  # the same machine kind


def test_an_extended_run_ignores_a_half_written_save_and_keeps_its_epochs(reach_run, uninterrupted):
    """The shared Reach run is the reference run (4 epochs) extended to REACH_EPOCHS over
    a crash's debris (conftest): a half-written save of epoch 5 and a metrics line for
    epoch 5 written before the crash. The resume ignores both (epoch 5 trained again),
    keeps the 4 epochs already run, keeps PER's beta horizon fixed at the start (4
    epochs of updates, so beta is 1 from epoch 5 on), and grows the replay buffer from
    the 4 x 16 episodes it was allocated for to REACH_EPOCHS x 16."""
    from conftest import DEBRIS_SUCCESS, REACH_EPOCHS

    from sicm_jax.checkpoint import Checkpointer

    result, out, _ = reach_run
    whole = uninterrupted[0]
    rows = _rows(out)
    assert [r["epoch"] for r in rows] == list(range(1, REACH_EPOCHS + 1))
    assert rows[4]["test_success"] != DEBRIS_SUCCESS
    assert [_strip(r) for r in rows[:4]] == [_strip(r) for r in _rows(whole)]
    with open(os.path.join(out, "config.json")) as f:
        cfg = json.load(f)
    assert cfg["epochs"] == REACH_EPOCHS and cfg["per_beta_updates"] == EPOCHS * CYCLES * BATCHES
    np.testing.assert_allclose(
        [r["per_beta"][0] for r in rows], _beta_means(REACH_EPOCHS), rtol=1e-5
    )
    assert all(r["per_beta"] == [1.0, 1.0] for r in rows[4:])
    assert REACH_EPOCHS in [
        int(d) for d in os.listdir(os.path.join(out, "checkpoints")) if d.isdigit()
    ]
    for run_dir, epochs in ((whole, EPOCHS), (out, REACH_EPOCHS)):
        ckpt = Checkpointer(os.path.join(run_dir, "checkpoints"))
        try:  # episode slots per worker, in the last epoch's checkpoint
            assert ckpt.buffer_capacity(epochs) == epochs * CYCLES * ENVS // WORKERS
        finally:
            ckpt.close()


def test_changed_config_in_same_out_dir_is_refused(uninterrupted):
    out = uninterrupted[0]
    before = _rows(out)
    res = cli(
        *[a for a in ARGS if not a.startswith("method=")], "method=ddpg_her", f"out_dir={out}"
    )
    assert res.returncode == 2 and "different config" in res.stderr and "method" in res.stderr
    assert _rows(out) == before


@pytest.mark.heavy(seconds=31)
def test_stop_at_success_ends_a_valid_resumable_run(uninterrupted, tmp_path):
    """A threshold chosen from the uninterrupted run's own test rounds: the stopped run
    must end at the epoch in which the rule first holds (found here by brute force),
    identical up to there, say why in its log, and continue exactly once the stop is
    lifted."""
    whole = _rows(uninterrupted[0])
    rounds = [(r["epoch"], float(np.mean(t["test_success"]))) for r in whole for t in r["tests"]]

    def fires(threshold, patience=2):
        # compared as fractions of the test episodes (6 decimals tell them apart), not as
        # float32 means, which can put one fraction a few 1e-8 either side of itself
        held = 0
        for epoch, s in rounds:
            held = held + 1 if round(s, 6) >= round(threshold, 6) else 0
            if held >= patience:
                return epoch
        return None

    # (threshold, patience) pairs that stop the run before its last epoch; patience 2
    # (table1.py's) preferred, 1 when the short CI run only learns late.
    choices = [
        (t, k)
        for k in (2, 1)
        for t in sorted({s for _, s in rounds if s > 0})
        if fires(t, k) in range(1, EPOCHS)
    ]
    assert choices, f"no threshold stops the run before its last epoch: {rounds}"
    threshold, patience = max(choices, key=lambda c: (c[1], fires(*c), c[0]))
    stop_epoch = fires(threshold, patience)
    out = str(tmp_path / "stopped")
    args = [
        *cli_command(out),
        f"stop_at_success={threshold}",
        f"stop_patience={patience}",
    ]
    run = lambda a: subprocess.run(a, capture_output=True, text=True, timeout=900)  # noqa: E731
    res = run(args)
    assert res.returncode == 0, res.stderr[-3000:]
    rows = _rows(out)
    assert [r["epoch"] for r in rows] == list(range(1, stop_epoch + 1))
    assert "stopped" in rows[-1] and f">= {threshold}" in rows[-1]["stopped"]
    assert not any("stopped" in r for r in rows[:-1])
    assert [_strip(r, ("stopped",)) for r in rows] == [_strip(r) for r in whole[:stop_epoch]]
    assert str(stop_epoch) in os.listdir(os.path.join(out, "checkpoints"))
    assert all(os.path.exists(os.path.join(out, f"policy_seed{k}.npz")) for k in SEEDS)
    # the same command again: already stopped, nothing more runs
    again = run(args)
    assert again.returncode == 0 and _rows(out) == rows
    # lifting the stop resumes it: the rest equals the uninterrupted run
    cont = run_cli(out)
    assert cont.returncode == 0, cont.stderr[-3000:]
    assert [_strip(r, ("stopped",)) for r in _rows(out)] == [_strip(r) for r in whole]
    assert _same_policies(out, uninterrupted[0])


def test_the_progress_bar_never_estimates_from_the_compile_time():
    """The first chunk's time is mostly compilation: counting it must leave the bar
    without a rate or ETA from it, and the next chunk's rate is that chunk's alone.
    Timed with real sleeps: a compile of 1 s, then 5 cycles in ~0.05 s."""
    import io
    import time

    from tqdm.auto import tqdm

    from sicm_jax.runner import count_compiled_chunk

    out = io.StringIO()
    bar = tqdm(total=50, file=out, mininterval=0, unit="cycle")
    bar.set_postfix_str("compiling")
    time.sleep(1.0)
    count_compiled_chunk(bar, 5)
    after_compile = out.getvalue().split("\r")[-1]
    assert "5/50" in after_compile and "<?" in after_compile, after_compile
    assert "compiling" not in after_compile and "s/cycle" not in after_compile
    time.sleep(0.05)
    bar.update(5)
    frame = out.getvalue().split("\r")[-1]
    bar.close()
    assert "10/50" in frame, frame
    rate = float(frame.split("cycle/s")[0].rsplit(" ", 1)[-1])  # "..., 98.5cycle/s]"
    assert rate > 15, frame  # from the compile too it would be under 10 / 1.05 s


def test_a_later_programs_first_call_is_left_out_of_the_rate_too():
    """The test round's and the epoch end's programs compile at their first call,
    after the first chunk: the bar says "compiling" meanwhile, keeps its postfix, and
    its rate and ETA stay those of the cycles (real sleeps: 5 cycles in ~0.05 s, a
    compile of 1 s, 5 more cycles in ~0.05 s)."""
    import io
    import time

    from tqdm.auto import tqdm

    from sicm_jax.runner import count_compiled_chunk, uncounted

    out = io.StringIO()
    bar = tqdm(total=50, file=out, mininterval=0, unit="cycle")
    count_compiled_chunk(bar, 5)
    time.sleep(0.05)
    bar.update(5)
    bar.set_postfix_str("test_success=0.50")
    with uncounted(bar):
        assert "compiling" in out.getvalue().split("\r")[-1]
        time.sleep(1.0)
    time.sleep(0.05)
    bar.update(5)
    frame = out.getvalue().split("\r")[-1]
    bar.close()
    assert "15/50" in frame and "test_success=0.50" in frame and "compiling" not in frame
    rate = float(frame.split("cycle/s")[0].rsplit(" ", 1)[-1])
    assert rate > 15, frame  # counting the 1 s: 10 cycles / 1.1 s, under 10
    eta = frame.split("<")[1].split(",")[0]  # "00:01"
    assert eta in ("00:00", "00:01", "00:02"), frame  # 35 cycles left at > 15/s
    with uncounted(tqdm(total=5, disable=True)):  # a quiet run's bar: nothing to do
        pass


def test_campaign_scripts_skip_a_refused_run_with_one_line(tmp_path, capsys):
    """benchmarks/table1.py and curves.py run many runs through run_or_report: a run
    whose out_dir holds another config is skipped with its reason, before any training
    (the next runs go on); the out_dir is left as it was."""
    from sicm_jax.config import TrainConfig
    from sicm_jax.runner import run_or_report

    out = tmp_path / "other"
    out.mkdir()
    other = TrainConfig(env="reach", method="ddpg_her", schedule="ci").resolve()
    (out / "config.json").write_text(json.dumps(other.to_dict()))
    mine = TrainConfig(env="reach", method="ddpg_her_sicm", schedule="ci")
    assert run_or_report(mine, str(out), quiet=True) is False
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and err[0].endswith("; skipped")
    assert "different config" in err[0] and "method" in err[0]
    assert json.loads((out / "config.json").read_text()) == other.to_dict()
    assert not (out / "metrics.jsonl").exists()
