"""Config presets and validation."""

from __future__ import annotations

import numpy as np
import pytest

from sicm_jax.config import METHODS, TrainConfig, preset


def test_presets_switch_the_right_parts():
    for name, parts in METHODS.items():
        cfg = preset(name, env="reach")
        assert (cfg.her, cfg.per, cfg.icm) == (parts["her"], parts["per"], parts["icm"])
    assert preset("ddpg_her").future_p == pytest.approx(0.8)
    assert preset("ddpg").future_p == 0.0


def test_paper_schedule_and_per_env_values():
    reach, push = preset("ddpg_her_sicm", "reach"), preset("ddpg_her_sicm", "FetchPush-v4")
    assert (reach.eta, push.eta) == (0.05, 0.8)
    assert (reach.epochs, push.epochs) == (25, 200)
    assert reach.episodes_per_epoch == 400 and reach.batch_size == 1024 and reach.n_batches == 40
    assert reach.gamma == pytest.approx(0.98)
    assert push.env == "push"


def test_paper_schedule_tests_and_stores_as_the_original_workers():
    # original HER code, per MPI worker: n_test_rollouts=10 of rollout_batch_size=2 envs,
    # buffer_size=1e6 transitions; the paper ran 4 workers
    workers, test_rollouts, envs_per_worker, buffer_per_worker = 4, 10, 2, 1_000_000
    cfg = preset("ddpg_her_sicm", "push")
    assert cfg.n_test_episodes == workers * test_rollouts * envs_per_worker == 80
    assert cfg.buffer_size == workers * buffer_per_worker
    assert cfg.test_every == cfg.n_cycles and cfg.test_rounds_per_epoch == 1  # once per epoch
    assert preset("ddpg_her_sicm", "push", test_every=10).test_rounds_per_epoch == 5
    assert cfg.clip_return_upper == 0.0 and cfg.stop_at_success is None
    # the beta horizon is not resolved (the runner pins it at a run's start) ...
    assert cfg.per_beta_updates is None
    assert cfg.beta_updates == 200 * 50 * 40
    assert preset("ddpg_her_per", "push", per_beta_updates=7).beta_updates == 7


def test_replay_allocation_is_what_the_run_can_insert():
    from sicm_jax.train import Trainer

    T = 50
    # Push at the paper schedule: 200 epochs x 400 episodes fill the 4e6 exactly
    full = Trainer(preset("ddpg_her_sicm", "push"))
    assert full.max_capacity == full.local_capacity == 4_000_000 // T
    # a 10-epoch run never inserts more than 10 x 400 episodes: allocate those
    short = Trainer(preset("ddpg_her_sicm", "push", epochs=10, clip_return_upper=40.0))
    assert short.max_capacity == 4_000_000 // T and short.local_capacity == 10 * 400
    assert short.allocated_episodes(300) == 4_000_000 // T  # capped by buffer_size
    assert short.learner.clip_upper == 40.0 and full.learner.clip_upper == 0.0
    with pytest.raises(ValueError, match="capacity must be in"):
        Trainer(preset("ddpg_her_sicm", "push", epochs=10), capacity=4)


@pytest.mark.parametrize(
    "bad,needle",
    [
        (dict(env="slide"), "reach"),
        (dict(method="ppo_her"), r"LEARNER\[_her\]\[_per\]\[_sicm\]"),
        (dict(method="ddpg_per_her"), "valid learners: ddpg, td3, sac"),
        (dict(eta=-0.1), "eta"),
        (dict(epochs=0), "epochs"),
        (dict(seeds=0), "seeds"),
        (dict(n_envs=3, n_workers=2), "n_workers"),
        (dict(gamma=1.0), "gamma"),
        (dict(test_every=7), r"valid: 1, 2, 5, 10, 25, 50"),
        (dict(test_every=0), "test_every must be a positive integer"),
        (dict(clip_return_upper=-1.0), r"clip_return_upper must be in \[0, inf\]"),
        (dict(clip_return_upper=float("nan")), "clip_return_upper"),
        (dict(stop_at_success=0.0), r"stop_at_success must be in \(0, 1\]"),
        (dict(stop_at_success=1.5), "stop_at_success"),
        (dict(stop_patience=0), "stop_patience must be a positive integer"),
        (dict(per_beta_updates=0), "per_beta_updates must be a positive integer"),
        (dict(buffer_size=100), "buffer_size=100 must hold"),
    ],
)
def test_bad_values_fail_with_a_message(bad, needle):
    with pytest.raises(ValueError, match=needle):
        TrainConfig(**bad).resolve()


def test_round_trip_through_dict():
    cfg = preset("ddpg_her_per", "push", epochs=3)
    assert TrainConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ValueError, match="unknown"):
        TrainConfig.from_dict({**cfg.to_dict(), "bogus": 1})


def test_episodes_to_threshold_first_crossing_and_interpolation():
    from sicm_jax.experiments import episodes_to_threshold

    rows = [
        {"episodes": 400 * (i + 1), "test_success": s}
        for i, s in enumerate([[0.2, 0.4], [0.8, 1.0], [1.0, 1.0]])
    ]
    assert episodes_to_threshold(rows, 1.0) == 1200
    assert episodes_to_threshold(rows, 0.9) == 800
    assert (
        episodes_to_threshold(rows, 0.9, interpolate=True) == 400 + (0.9 - 0.3) / (0.9 - 0.3) * 400
    )
    assert (
        episodes_to_threshold(rows, 1.0, interpolate=True) == 800 + (1.0 - 0.9) / (1.0 - 0.9) * 400
    )
    assert episodes_to_threshold(rows[:2], 1.0) is None


def test_compute_seconds_ignores_slow_outlier_epochs():
    from sicm_jax.experiments import compute_seconds

    # a compiling first epoch and a paused one must not move the per-epoch estimate
    rows = [{"wall_time_s": w} for w in [260.0, 2100.0, 200.0, 210.0, 205.0]]
    out = compute_seconds(rows)
    assert out["per_epoch_s"] == 200.0
    assert out["total_s"] == sum(r["wall_time_s"] for r in rows)
    assert 200.0 <= out["median_epoch_s"] <= 260.0


def _rows_with_rounds():
    """3 epochs of 2 seeds with 2 test rounds each (200 episodes apart)."""
    success = [[0.0, 0.2], [0.4, 0.6], [1.0, 0.8], [1.0, 1.0], [0.9, 1.0], [1.0, 1.0]]
    rows = []
    for e in range(3):
        tests = [
            {"episodes": 400 * e + 200 * (i + 1), "test_success": success[2 * e + i]}
            for i in range(2)
        ]
        rows.append(
            {
                "epoch": e + 1,
                "episodes": 400 * (e + 1),
                "test_success": tests[-1]["test_success"],
                "tests": tests,
            }
        )
    return rows, success


def test_test_rounds_crossings_and_the_stop_rule():
    from sicm_jax.experiments import (
        episodes_to_threshold,
        held_threshold,
        seed_crossings,
        test_rounds,
    )

    rows, success = _rows_with_rounds()
    episodes, got = test_rounds(rows)
    np.testing.assert_array_equal(episodes, [200, 400, 600, 800, 1000, 1200])
    np.testing.assert_array_equal(got, success)
    mean = np.mean(success, axis=1)  # 0.1 0.5 0.9 1.0 0.95 1.0
    # brute force: first round whose mean reaches the threshold / holds it k rounds
    for thr in (0.5, 0.9, 0.95, 1.0):
        first = next(i for i, m in enumerate(mean) if m >= thr)
        assert episodes_to_threshold(rows, thr) == episodes[first]
        for k in (1, 2, 3):
            ends = [i for i in range(k - 1, 6) if all(mean[i - k + 1 : i + 1] >= thr)]
            assert held_threshold(rows, thr, k) == (ends[0] if ends else None), (thr, k)
    assert seed_crossings(rows, 1.0) == [600, 800]
    assert seed_crossings(rows, 0.5) == [600, 400]  # seed 0 at round 3, seed 1 at round 2
    # the interpolated crossing sits between two consecutive rounds
    x = episodes_to_threshold(rows, 0.7, interpolate=True)
    assert x == 400 + (0.7 - 0.5) / (0.9 - 0.5) * 200


def test_a_threshold_met_exactly_counts_as_reached_though_float32_rounds_it_below():
    """The logs hold test success in float32, where 72/80 (0.9) and 76/80 (0.95) land
    below the exact fraction, and so can a mean over seeds ((77 + 77 + 80) / 240 =
    0.975). Every combination of 1 or 3 seeds' successful-episode counts out of 80: the
    crossings, the stop rule and its message must follow the exact fraction
    (`fractions.Fraction`), one episode short not reaching it."""
    import itertools
    import json
    from fractions import Fraction

    from sicm_jax.experiments import (
        episodes_to_threshold,
        held_threshold,
        seed_crossings,
        stop_message,
    )

    for seeds in (1, 3):
        for counts in itertools.combinations_with_replacement(range(68, 81), seeds):
            logged = json.loads(json.dumps([float(np.float32(k / 80)) for k in counts]))
            tests = [{"episodes": e, "test_success": logged} for e in (80, 160)]
            rows = [{"epoch": 1, "episodes": 160, "test_success": logged, "tests": tests}]
            for thr in (0.9, 0.95, 0.975, 1.0):
                exact = Fraction(sum(counts), 80 * seeds) >= Fraction(str(thr))
                assert (episodes_to_threshold(rows, thr) == 80) is exact, (counts, thr)
                assert (held_threshold(rows, thr, 2) == 1) is exact, (counts, thr)
                assert (stop_message(rows, thr, 2) is not None) is exact, (counts, thr)
                if seeds == 1:
                    assert (seed_crossings(rows, thr) == [80]) is exact, (counts, thr)


def test_rows_without_test_rounds_are_one_round_per_epoch():
    from sicm_jax.experiments import test_rounds

    rows, _ = _rows_with_rounds()
    old = [{k: v for k, v in r.items() if k != "tests"} for r in rows]
    episodes, success = test_rounds(old)
    np.testing.assert_array_equal(episodes, [400, 800, 1200])
    np.testing.assert_array_equal(success, [r["test_success"] for r in rows])


def test_table1_per_seed_summary_is_the_median_with_misses_counted_last():
    from bench_scripts import load

    table1 = load("table1.py")
    for crossings in ([800, None, 400, 1200, None], [400, None], [400, 800], [None], [1600]):
        got = table1.seed_summary(crossings)
        # a seed that never crossed is later than every crossing: +inf for numpy's median
        want = float(np.median([np.inf if c is None else c for c in crossings]))
        assert got["median"] == (None if np.isinf(want) else want), crossings
        reached = [c for c in crossings if c is not None]
        assert got["seeds_reached"] == len(reached) and got["seeds"] == len(crossings)
        assert (got["min"], got["max"]) == (
            (min(reached), max(reached)) if reached else (None, None)
        )


def test_the_plot_command_prints_each_seeds_and_the_means_first_crossing_and_plateau(
    tmp_path, capsys
):
    """`python -m sicm_jax.plot RUN --thresholds ... --plateau A B` (what curves.py prints
    under its plots, for any run directory, a seed's or an abandoned run's included), on
    rows whose crossings, stop-rule rounds (held 2 rounds running) and plateau are
    worked out by hand here; a reversed range is refused with exit code 2."""
    import json

    from sicm_jax import plot

    rows, _ = _rows_with_rounds()  # rounds every 200 episodes; means 0.1 0.5 0.9 1.0 ...
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.json").write_text(json.dumps({"env": "reach", "method": "ddpg_her"}))
    (run / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    argv = [str(run), "--out", str(tmp_path / "c.png"), "--thresholds", "0.5", "1.0", "1.01"]
    assert plot.main([*argv, "--plateau", "400", "800"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert (
        out[1]
        == f"{run}: 1,200 episodes, final test success 1.000 +- 0.000 over 2 seeds (100 / 100%)"
    )
    assert out[2:5] == [
        # means 0.1 0.5 0.9 1.0 0.95 1.0 at 200-1,200: 50% held from 400 to 600; 100%
        # never two rounds running (0.95 at 1,000)
        "  >= 50%: per seed 600 / 400; mean over seeds 400, held 2 rounds running first at 600",
        "  >= 100%: per seed 600 / 800; mean over seeds 800, never held 2 rounds running",
        "  >= 101%: per seed never / never; mean over seeds never, never held 2 rounds running",
    ]
    # rounds at 400, 600, 800: seed 0 0.4 1.0 1.0 (0.8), seed 1 0.6 0.8 1.0 (0.8)
    assert out[5] == (
        "  400-800 episodes: mean test success 80.0% +- 0.0 over seeds (80.0 / 80.0%), "
        "3 test rounds at 400-800"
    )
    with pytest.raises(SystemExit) as e:
        plot.main([*argv, "--plateau", "800", "400"])
    assert e.value.code == 2
