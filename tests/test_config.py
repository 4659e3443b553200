"""Config presets and validation."""

from __future__ import annotations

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


@pytest.mark.parametrize(
    "bad",
    [
        dict(env="slide"),
        dict(method="td3"),
        dict(eta=-0.1),
        dict(epochs=0),
        dict(seeds=0),
        dict(n_envs=3, n_workers=2),
        dict(gamma=1.0),
    ],
)
def test_bad_values_fail_with_a_message(bad):
    with pytest.raises(ValueError):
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
