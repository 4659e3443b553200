"""The learner interface (issue #10): TD3's and SAC's updates against hand-written
references of their losses (own MLP forward, jax.grad, Adam written out in numpy), the
exported deterministic policy, the method grammar, and DDPG's numbers unchanged by the
refactor (tests/ddpg_golden.py, written by the trainer before learners/ existed)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import ddpg_golden as golden
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from compile_level import without_level
from handwritten import adam_step, adam_tree, batch, mlp

from sicm_jax.config import LEARNER_DEFAULTS, METHODS, TrainConfig, preset
from sicm_jax.learners import SAC, TD3, make

X, A, H = 5, 2, (8, 8)
GAMMA, LR = 0.98, 1e-3


def q(p, x, a):
    return mlp(p["params"]["MLP_0"], jnp.concatenate([x, a], -1))[:, 0]


def assert_trees_close(got, want, rtol=1e-5, atol=1e-7):
    for g, w in zip(jax.tree.leaves(got), jax.tree.leaves(want), strict=True):
        np.testing.assert_allclose(np.asarray(g), np.asarray(w), rtol=rtol, atol=atol)


def assert_trees_equal(a, b):
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def _batch(seed=0, n=64):
    return batch(X, A, seed, n)


def _scaled(tree, s):
    return jax.tree.map(lambda x: x * s, tree)


# ---------------------------------------------------------------------------- TD3
def test_td3_update_matches_clipped_double_q_with_smoothing_and_delay():
    td3 = TD3(X, A, hidden=H, gamma=GAMMA, actor_lr=LR, critic_lr=LR, action_l2=1.0, polyak=0.9)
    s = td3.init(jax.random.PRNGKey(0))
    # Targets unlike the online nets (and the two critics unlike each other, by init).
    s = s.replace(
        target_actor=_scaled(s.actor, -1.5),
        target_critic={"q1": _scaled(s.critic["q1"], 3.0), "q2": _scaled(s.critic["q2"], -2.0)},
    )
    b, key = _batch(), jax.random.PRNGKey(5)

    pi = lambda p, x: jnp.tanh(mlp(p["params"]["MLP_0"], x))  # noqa: E731
    eps = jnp.clip(0.2 * jax.random.normal(key, (64, A)), -0.5, 0.5)
    assert float(jnp.abs(eps).max()) == 0.5  # the smoothing clip is exercised
    a2 = jnp.clip(pi(s.target_actor, b["next_obs"]) + eps, -1.0, 1.0)
    q_next = jnp.minimum(
        q(s.target_critic["q1"], b["next_obs"], a2), q(s.target_critic["q2"], b["next_obs"], a2)
    )
    y = jnp.clip(b["reward"] + GAMMA * q_next, -1 / (1 - GAMMA), 0.0)

    def ref_critic_loss(c):
        e1 = y - q(c["q1"], b["obs"], b["action"])
        e2 = y - q(c["q2"], b["obs"], b["action"])
        return jnp.mean(b["weight"] * (e1**2 + e2**2))

    def ref_actor_loss(ap):
        a = pi(ap, b["obs"])
        return -jnp.mean(q(s.critic["q1"], b["obs"], a)) + jnp.mean(a**2)

    want_c = adam_tree(s.critic, jax.grad(ref_critic_loss)(s.critic))
    want_a = adam_tree(s.actor, jax.grad(ref_actor_loss)(s.actor))
    update = jax.jit(td3.update)

    # step 0: critics only; the actor, its optimiser and every target stay put.
    new, m, td = update(s, b, key, jnp.asarray(0))
    assert_trees_close(new.critic, want_c)
    assert_trees_equal(new.actor, s.actor)
    assert_trees_equal(new.actor_opt, s.actor_opt)
    assert_trees_equal(new.target_actor, s.target_actor)
    assert_trees_equal(new.target_critic, s.target_critic)
    np.testing.assert_allclose(float(m["critic_loss"]), float(ref_critic_loss(s.critic)), rtol=1e-5)
    e1 = np.asarray(y - q(s.critic["q1"], b["obs"], b["action"]))
    e2 = np.asarray(y - q(s.critic["q2"], b["obs"], b["action"]))
    np.testing.assert_allclose(
        np.asarray(td), 0.5 * (np.abs(e1) + np.abs(e2)), rtol=1e-5, atol=1e-6
    )

    # step 1 (every 2nd update): the actor too, then targets <- 0.9 target + 0.1 online.
    new, m, _ = update(s, b, key, jnp.asarray(1))
    assert_trees_close(new.critic, want_c)
    assert_trees_close(new.actor, want_a)
    np.testing.assert_allclose(float(m["actor_loss"]), float(ref_actor_loss(s.actor)), rtol=1e-5)
    mix = lambda t, o: jax.tree.map(lambda a, b_: 0.9 * np.asarray(a) + 0.1 * b_, t, o)  # noqa: E731
    assert_trees_close(new.target_actor, mix(s.target_actor, want_a), atol=1e-6)
    assert_trees_close(new.target_critic, mix(s.target_critic, want_c), atol=1e-6)


def test_td3_skips_a_non_finite_batch_and_counts_it():
    td3 = TD3(X, A, hidden=H)
    s = td3.init(jax.random.PRNGKey(0))
    b = _batch()
    b["reward"] = b["reward"].at[0].set(jnp.nan)
    new, m, _ = jax.jit(td3.update)(s, b, jax.random.PRNGKey(1), jnp.asarray(1))
    assert float(m["nan_updates"]) == 1.0  # the critics' step; the actor's grads are finite
    assert_trees_equal(new.critic, s.critic)


# ---------------------------------------------------------------------------- SAC
def _ref_log_prob(u, mean, log_std):
    """log N(u; mean, std) - log(1 - tanh(u)^2), summed over action dims (direct form)."""
    std = jnp.exp(log_std)
    gauss = jax.scipy.stats.norm.logpdf(u, mean, std)
    return jnp.sum(gauss - jnp.log(1.0 - jnp.tanh(u) ** 2), axis=-1)


def test_sac_update_matches_soft_targets_tanh_log_prob_and_temperature_loss():
    sac = SAC(X, A, hidden=H, gamma=GAMMA, actor_lr=LR, critic_lr=LR, alpha_lr=LR, init_alpha=0.3)
    s = sac.init(jax.random.PRNGKey(0))
    s = s.replace(
        target_critic={"q1": _scaled(s.critic["q1"], 3.0), "q2": _scaled(s.critic["q2"], -2.0)}
    )
    b, key = _batch(), jax.random.PRNGKey(9)
    k_target, k_actor = jax.random.split(key)
    alpha = 0.3

    def dist(ap, x):
        out = mlp(ap["params"]["MLP_0"], x)
        return out[:, :A], jnp.clip(out[:, A:], -20.0, 2.0)

    def sample(ap, x, k):
        mean, log_std = dist(ap, x)
        u = mean + jnp.exp(log_std) * jax.random.normal(k, mean.shape)
        return jnp.tanh(u), _ref_log_prob(u, mean, log_std)

    a2, logp2 = sample(s.actor, b["next_obs"], k_target)
    soft = (
        jnp.minimum(
            q(s.target_critic["q1"], b["next_obs"], a2), q(s.target_critic["q2"], b["next_obs"], a2)
        )
        - alpha * logp2
    )
    y = jnp.clip(b["reward"] + GAMMA * soft, -1 / (1 - GAMMA), 0.0)

    def ref_critic_loss(c):
        e1 = y - q(c["q1"], b["obs"], b["action"])
        e2 = y - q(c["q2"], b["obs"], b["action"])
        return jnp.mean(b["weight"] * (e1**2 + e2**2))

    def ref_actor_loss(ap):
        a, logp = sample(ap, b["obs"], k_actor)
        qmin = jnp.minimum(q(s.critic["q1"], b["obs"], a), q(s.critic["q2"], b["obs"], a))
        return jnp.mean(alpha * logp - qmin)

    _, logp = sample(s.actor, b["obs"], k_actor)
    # d/d(log alpha) of -mean(log_alpha * (logp + target_entropy)), target entropy -|A|
    g_alpha = -float(jnp.mean(logp - A))

    new, m, td = jax.jit(sac.update)(s, b, key, jnp.asarray(0))
    want_c = adam_tree(s.critic, jax.grad(ref_critic_loss)(s.critic))
    assert_trees_close(new.critic, want_c)
    assert_trees_close(new.actor, adam_tree(s.actor, jax.grad(ref_actor_loss)(s.actor)))
    np.testing.assert_allclose(
        float(new.log_alpha), adam_step(np.log(alpha), g_alpha), rtol=1e-5, atol=1e-7
    )
    np.testing.assert_allclose(float(m["critic_loss"]), float(ref_critic_loss(s.critic)), rtol=1e-5)
    np.testing.assert_allclose(float(m["actor_loss"]), float(ref_actor_loss(s.actor)), rtol=1e-5)
    np.testing.assert_allclose(float(m["entropy"]), -float(jnp.mean(logp)), rtol=1e-5)
    e1 = np.asarray(y - q(s.critic["q1"], b["obs"], b["action"]))
    e2 = np.asarray(y - q(s.critic["q2"], b["obs"], b["action"]))
    np.testing.assert_allclose(
        np.asarray(td), 0.5 * (np.abs(e1) + np.abs(e2)), rtol=1e-5, atol=1e-6
    )
    # polyak targets every update: 0.995 target + 0.005 online
    mix = jax.tree.map(lambda t, o: 0.995 * np.asarray(t) + 0.005 * o, s.target_critic, want_c)
    assert_trees_close(new.target_critic, mix, atol=1e-6)


def test_sac_log_prob_is_a_density_of_the_squashed_action():
    """The tanh-corrected log-density integrates to 1 over (-1, 1) (1-d, by quadrature)."""
    from sicm_jax.learners.sac import tanh_gaussian_log_prob

    a = np.linspace(-1 + 1e-6, 1 - 1e-6, 200001)
    u = np.arctanh(a)
    for mean, log_std in ((0.0, 0.0), (1.5, -1.0), (-0.7, 0.8)):
        dens = np.exp(
            np.asarray(
                tanh_gaussian_log_prob(
                    jnp.asarray(u[:, None]), jnp.full((1, 1), mean), jnp.full((1, 1), log_std)
                )
            )
        )
        np.testing.assert_allclose(np.trapezoid(dens, a), 1.0, atol=2e-3)
    # and matches the direct form where that is stable
    u = jnp.linspace(-3, 3, 7)[:, None]
    np.testing.assert_allclose(
        tanh_gaussian_log_prob(u, 0.2 * u, -0.3 * jnp.ones_like(u)),
        _ref_log_prob(u, 0.2 * u, -0.3 * jnp.ones_like(u)),
        rtol=1e-4,
    )


def test_sac_exports_its_mean_action_and_explores_stochastically():
    sac = SAC(X, A, hidden=H)
    s = sac.init(jax.random.PRNGKey(0))
    x = jnp.asarray(np.random.default_rng(0).normal(size=(32, X)), jnp.float32)
    exported = sac.policy_params(s)
    np.testing.assert_allclose(
        np.tanh(np.asarray(mlp(exported["params"]["MLP_0"], x))),
        np.asarray(sac.act(s, x)),
        rtol=1e-6,
        atol=1e-7,
    )
    a1 = sac.explore(s, x, jax.random.PRNGKey(1))
    a2 = sac.explore(s, x, jax.random.PRNGKey(2))
    assert not np.allclose(a1, a2) and np.all(np.abs(np.asarray(a1)) <= 1.0)


# ---------------------------------------------------------------- methods, config
def test_method_grammar_learner_defaults_and_errors():
    assert {"ddpg_her_sicm", "td3_her", "sac_her_per_sicm", "ddpg"} <= set(METHODS)
    for method in ("td3_her_sicm", "sac_her_per"):
        cfg = preset(method, env="reach", schedule="ci")
        assert cfg.learner == method.split("_")[0]
        for k, v in LEARNER_DEFAULTS[cfg.learner].items():
            assert getattr(cfg, k) == v
        assert cfg.her and cfg.icm == method.endswith("sicm") and cfg.per == ("per" in method)
        assert type(make(cfg, 13, 4)).__name__ == cfg.learner.upper()
    # the paper's DDPG defaults are the original HER code's
    ddpg = preset("ddpg_her", env="reach", schedule="ci")
    assert (ddpg.polyak, ddpg.action_l2, ddpg.noise_eps, ddpg.random_eps) == (0.95, 1.0, 0.2, 0.3)
    # an explicit value wins over the learner's default
    assert preset("sac_her", env="reach", schedule="ci", noise_eps=0.1).noise_eps == 0.1
    with pytest.raises(ValueError, match="unknown method"):
        TrainConfig(method="ppo_her").resolve()
    with pytest.raises(ValueError, match="td3_policy_delay"):
        TrainConfig(method="td3_her", td3_policy_delay=0).resolve()


# --------------------------------------------------------------- DDPG unchanged
def _golden_cpu() -> dict:
    """This CPU kind's entries in the golden file (skips if it has none)."""
    with open(golden.PATH) as f:
        cpus = json.load(f)["cpus"]
    kind = golden.cpu_kind()
    if kind not in cpus:  # numbers round per CPU kind: see tests/ddpg_golden.py
        pytest.skip(
            f"no DDPG golden numbers for this CPU kind ({kind!r}; the file has "
            f"{sorted(cpus)}): write them with the pre-refactor trainer as "
            "tests/ddpg_golden.py says"
        )
    return cpus[kind]


@pytest.fixture(scope="module")
def golden_today():
    """(the golden numbers, today's): at this process's XLA optimisation level, computed
    here, where the file has that level's entry for this CPU kind; otherwise at XLA's
    default level, where every CPU kind's entry was written, in a process of its own
    (this suite compiles at level 1)."""
    cpu = _golden_cpu()
    here = golden.entry(cpu, golden.opt_level())
    if here is not None:
        return here, {name: golden.run(name) for name in sorted(golden.RUNS)}
    tests = os.path.dirname(os.path.dirname(golden.PATH))
    env = without_level(dict(os.environ))  # and this checkout's code, not an installed copy:
    paths = [os.path.dirname(tests), *filter(None, env.get("PYTHONPATH", "").split(os.pathsep))]
    env["PYTHONPATH"] = os.pathsep.join(paths)
    res = subprocess.run(
        [sys.executable, os.path.join(tests, "ddpg_golden.py"), "--print"],
        capture_output=True,
        text=True,
        timeout=900,
        env=env,
    )
    assert res.returncode == 0, res.stderr[-3000:]
    return golden.entry(cpu, None), json.loads(res.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("name", sorted(golden.RUNS))
@pytest.mark.heavy(seconds=23)
def test_ddpg_numbers_unchanged_by_the_learner_refactor(name, golden_today):
    wanted, today = golden_today
    want, got = wanted[name], today[name]
    assert set(got) == set(want)
    for k in want:
        np.testing.assert_allclose(got[k], want[k], rtol=1e-5, atol=1e-7, err_msg=k)


def test_golden_entries_are_kept_per_optimisation_level():
    """The level read from XLA_FLAGS picks the entry: the default level's `runs`, another
    level's under `levels`; a level the file lacks has none (then the test runs the
    default level in a process of its own)."""
    cpu = {"runs": "default", "levels": {"1": {"runs": "one"}}}
    assert golden.opt_level("--xla_cpu_use_fusion_emitters=false") is None
    assert golden.opt_level("--a=1 --xla_backend_optimization_level=1") == "1"
    assert (
        golden.opt_level("--xla_backend_optimization_level=2 --xla_backend_optimization_level=0")
        == "0"
    )
    assert golden.entry(cpu, None) == "default" and golden.entry(cpu, "1") == "one"
    assert golden.entry(cpu, "2") is None and golden.entry({"runs": "d"}, "1") is None


# ------------------------------------------------------------------ learning
# x 80 episodes (small schedule). Both tested at 100% after epoch 1 (AMD EPYC,
# 2026-12-15; it was 1-2 epochs before): the second epoch is the margin.
LEARN_EPOCHS = 2


@pytest.fixture(scope="module", params=["td3_her", "sac_her"])
def learner_run(request, tmp_path_factory):
    """A CLI-equivalent run (python -m sicm_jax.run) of TD3+HER / SAC+HER on Reach,
    exporting its policy at the end."""
    from sicm_jax.runner import run

    config = preset(
        request.param, env="reach", schedule="small", epochs=LEARN_EPOCHS, buffer_size=100_000
    )
    out = str(tmp_path_factory.mktemp(request.param) / "run")
    return run(config, out, quiet=True), out


@pytest.mark.heavy(seconds=56)
def test_td3_and_sac_with_her_solve_reach_and_deploy(learner_run):
    """>= 90% test success, and the exported file (numpy runner) acts as the learner's
    deterministic policy (SAC: tanh of its mean head)."""
    from sicm_jax.deploy import Policy
    from sicm_jax.runner import load_state
    from sicm_jax.train import make_train

    result, out = learner_run
    success = [r["test_success_mean"] for r in result.history]
    assert len(success) == LEARN_EPOCHS and success[-1] >= 0.9, (result.config.method, success)
    assert all(sum(r["nan_updates"]) == 0 for r in result.history)

    trainer = make_train(result.config).trainer
    state, _ = load_state(trainer, out)
    state = jax.tree.map(lambda x: x[0], state)
    rng = np.random.default_rng(0)
    obs = (
        np.asarray(state.obs_norm.mean)
        + rng.normal(size=(128, 10)) * 2 * np.asarray(state.obs_norm.std)
    ).astype(np.float32)
    goal = (np.asarray(state.goal_norm.mean) + rng.normal(size=(128, 3)) * 0.1).astype(np.float32)
    x = trainer.obs_goal(state, jnp.asarray(obs), jnp.asarray(goal))
    want = np.asarray(trainer.learner.act(state.learner, x))
    np.testing.assert_allclose(Policy.load(result.policies[0])(obs, goal), want, atol=1e-5)
