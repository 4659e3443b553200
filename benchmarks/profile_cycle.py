"""Where a paper cycle's time goes (issue #9, step 4): Push, DDPG+HER+S-ICM, 5 vmapped
seeds, the paper schedule (8 episodes of 50 steps, then 40 updates of batch 1024).

Each part of the cycle is timed alone, jitted and vmapped over the seeds (the best of
`--repeats`, each of `calls` back-to-back calls), and its FLOPs are counted by XLA's
cost analysis of the compiled program (which counts a loop's body once: exact for the
networks, a lower bound for the rollout's 50 steps and MJX's solver iterations, and
for PER's tree descent):

- rollout: 8 episodes x 50 steps of MJX with the exploring actor;
- store: the buffer insert, the sampler's insert and the normaliser update (a HER
  sample of the new transitions, as the original code does);
- sample + HER: one minibatch (PER or uniform indices, HER relabelling, normalised
  inputs), 40 per cycle;
- S-ICM: the intrinsic reward and one forward-model step (forward, backward, Adam);
- critic forward: Q(x, a) alone, for the matmul rate of the plain forward layout;
- critic forward + backward: the TD loss's gradient, with the target actor and critic;
- actor forward + backward: -Q(x, pi(x)) + l2, through the critic;
- Adam: both optimiser steps (with the finite-gradient check);
- update: the learner's whole update (critic and actor gradients, Adam), as one program.

The whole cycle (one program, as training runs it) is timed too: against the parts' sum
it shows what fusion saves or what the parts miss. The matmul rates are set beside this
machine's own limits, measured in the same run: a fp32 dot 1024x256x256 and the same dot
with bf16 inputs and f32 accumulation (`preferred_element_type`).

    python benchmarks/profile_cycle.py [--env push] [--method ddpg_her_sicm] [--seeds 5]
"""

from __future__ import annotations

import _checkout  # noqa: F401  (this checkout's code, not an installed copy)

# isort: split

import envs  # noqa: F401  (XLA flags and log level: before JAX loads)

# isort: split

import argparse
import os
import platform
import sys

import report
from _timing import best_time

from sicm_jax import cli, preset

UPDATES = 40  # per paper cycle


def _flops(compiled) -> float:
    cost = compiled.cost_analysis()
    cost = cost[0] if isinstance(cost, (list, tuple)) else cost
    return float(cost.get("flops", float("nan"))) if cost else float("nan")


def timed(fn, args, calls: int, repeats: int) -> tuple[float, float]:
    """(seconds per call, FLOPs per call) of jit(fn)(*args) (`_timing.best_time`)."""
    s, compiled = best_time(fn, args, calls, repeats)
    return s, _flops(compiled)


def matmul_limits(repeats: int) -> list[dict]:
    """This machine's dot rates at the networks' layer shape (batch 1024, width 256)."""
    import jax
    import jax.numpy as jnp

    rows = []
    k1, k2 = jax.random.split(jax.random.PRNGKey(0))
    a = jax.random.normal(k1, (1024, 256))
    b = jax.random.normal(k2, (256, 256))
    cases = {
        "fp32 dot 1024x256x256": (lambda a, b: a @ b, (a, b)),
        "bf16 inputs, f32 accumulation": (
            lambda a, b: jax.lax.dot(
                a.astype(jnp.bfloat16), b.astype(jnp.bfloat16), preferred_element_type=jnp.float32
            ),
            (a, b),
        ),
    }
    for name, (fn, args) in cases.items():
        s, _ = timed(fn, args, 50, repeats)
        flops = 2 * 1024 * 256 * 256
        rows.append({"limit": name, "ms": 1e3 * s, "gflop_s": flops / s / 1e9})
    return rows


def profile(args) -> tuple[list[dict], dict]:
    if not args.method.startswith("ddpg"):
        raise SystemExit("error: --method must be a DDPG method (the parts are DDPG's losses)")
    import jax

    from sicm_jax import make_train
    from sicm_jax.learners.base import gradient_step

    cfg = preset(
        args.method,
        env=args.env,
        schedule="paper",
        seeds=args.seeds,
        buffer_size=args.buffer_size,
    )
    tr = make_train(cfg).trainer
    learner, sicm, seeds = tr.learner, tr.sicm, tr.config.seeds
    vm = jax.vmap

    # a state a few cycles in: the buffer holds episodes to sample from
    state = tr.init_seeds()
    cycle = jax.jit(vm(lambda s: tr.cycles(s, 1)))
    for _ in range(3):
        state, m = cycle(state)
    jax.block_until_ready(m)
    buf = jax.tree.map(lambda x: x[:, 0], state.buffer)  # [seed, ...]: one worker
    tree = jax.tree.map(lambda x: x[:, 0], state.tree)
    keys = jax.random.split(jax.random.PRNGKey(1), seeds)

    # The trainer's own parts, on one worker's state (n_workers=1: no collectives).
    def local(s, b, t):
        return s.replace(buffer=b, tree=t)

    def rollout(s, k):
        return tr._collect(s, k)

    episodes, _ = vm(rollout)(state, keys)

    def store(s, b, t, eps, k):
        k_buf, k_norm = jax.random.split(k)
        s = tr._normalise(tr._store(local(s, b, t), eps, k_buf), eps, k_norm)
        return s.buffer, s.tree, s.obs_norm, s.goal_norm

    def sample(s, b, t, k):
        keys = tuple(jax.random.split(k))
        r, x, x_next, (_, _, weight) = tr._sample(local(s, b, t), t, keys, s.updates)
        return {
            "obs": x,
            "action": r["action"],
            "reward": r["reward"],
            "next_obs": x_next,
            "weight": weight,
        }

    batch = vm(sample)(state, buf, tree, keys)

    def icm(s, bt):
        r_i = sicm.intrinsic_reward(s.icm.params, bt["obs"], bt["action"], bt["next_obs"])
        new, m = sicm.update(s.icm, bt["obs"], bt["action"], bt["next_obs"])
        return r_i, new, m

    def critic_forward(s, bt):
        return learner.critic_net.apply(s.learner.critic, bt["obs"], bt["action"])

    def critic_grad(s, bt):
        return jax.value_and_grad(learner.critic_loss, has_aux=True)(
            s.learner.critic, s.learner, bt
        )

    def actor_grad(s, bt):
        return jax.value_and_grad(learner.actor_loss)(s.learner.actor, s.learner, bt)

    (_, _), c_grads = vm(critic_grad)(state, batch)
    _, a_grads = vm(actor_grad)(state, batch)

    def adam(s, cg, ag):
        ls = s.learner
        critic = gradient_step(learner.critic_tx, ls.critic, ls.critic_opt, cg, None)
        actor = gradient_step(learner.actor_tx, ls.actor, ls.actor_opt, ag, None)
        return critic, actor

    def update(s, bt, k):
        return learner.update(s.learner, bt, k, s.updates)

    parts = [
        ("rollout (8 x 50 env steps)", 1, rollout, (state, keys)),
        ("store: buffer, sampler, normaliser", 1, store, (state, buf, tree, episodes, keys)),
        ("sample + HER (batch 1024)", UPDATES, sample, (state, buf, tree, keys)),
    ]
    if sicm is not None:
        parts.append(("S-ICM reward + forward-model step", UPDATES, icm, (state, batch)))
    parts += [
        ("critic forward", None, critic_forward, (state, batch)),
        ("critic forward + backward (with targets)", UPDATES, critic_grad, (state, batch)),
        ("actor forward + backward (through critic)", UPDATES, actor_grad, (state, batch)),
        ("Adam, critic + actor", UPDATES, adam, (state, c_grads, a_grads)),
        ("learner update (grads + Adam, one program)", None, update, (state, batch, keys)),
    ]
    rows = []
    for name, per_cycle, fn, fargs in parts:
        s, flops = timed(vm(fn), fargs, args.calls, args.repeats)
        rows.append(
            {
                "part": name,
                "per_cycle": per_cycle,
                "ms": 1e3 * s,
                "gflop": flops / 1e9,
                "gflop_s": flops / s / 1e9,
                "cycle_ms": 1e3 * s * per_cycle if per_cycle else None,
            }
        )
        print(f"{name:45s} {1e3 * s:9.2f} ms  {flops / s / 1e9:7.1f} GFLOP/s", flush=True)
    s_cycle, _ = timed(vm(lambda s: tr.cycles(s, 1)), (state,), 3, args.repeats)
    # the parts' FLOPs per cycle (the cycle's own count sees its 40-update loop once)
    flops_cycle = 1e9 * sum(r["gflop"] * r["per_cycle"] for r in rows if r["per_cycle"])
    whole = {
        "cycle_ms": 1e3 * s_cycle,
        "cycle_gflop": flops_cycle / 1e9,
        "cycle_gflop_s": flops_cycle / s_cycle / 1e9,
        "parts_sum_ms": sum(r["cycle_ms"] for r in rows if r["cycle_ms"]),
        "paper_epoch_s": 50 * s_cycle,
    }
    return rows, whole


def main(argv: list[str] | None = None) -> int:
    p = cli.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--env", default="push", choices=["reach", "push", "pick_and_place"])
    p.add_argument("--method", default="ddpg_her_sicm")
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--buffer-size", type=int, default=200_000, help="transitions per seed")
    p.add_argument("--calls", type=int, default=10, help="back-to-back calls per timing")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--out", default=os.path.join("benchmarks", "results", "profile_cycle.json"))
    args = p.parse_args(argv)
    if args.seeds < 1 or args.calls < 1 or args.repeats < 1:
        p.error("--seeds, --calls and --repeats must be >= 1")
    import jax  # only now: a bad flag costs no JAX start-up

    limits = matmul_limits(args.repeats)
    for r in limits:
        print(f"limit: {r['limit']:30s} {r['ms']:.3f} ms  {r['gflop_s']:.0f} GFLOP/s", flush=True)
    rows, whole = profile(args)
    lines = [
        f"{args.env} {args.method}, {args.seeds} seeds vmapped, paper cycle "
        f"({platform.machine()}, {os.cpu_count()} cores)",
        "",
        "| part | per cycle | ms per call (all seeds) | ms per cycle | share of cycle | GFLOP per call | GFLOP/s |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        share = f"{r['cycle_ms'] / whole['cycle_ms']:.0%}" if r["cycle_ms"] else "-"
        cyc = f"{r['cycle_ms']:.0f}" if r["cycle_ms"] else "-"
        lines.append(
            f"| {r['part']} | {r['per_cycle'] or '-'} | {r['ms']:.2f} | {cyc} | {share} | "
            f"{r['gflop']:.3f} | {r['gflop_s']:.1f} |"
        )
    lines += [
        f"| **parts' sum** | | | {whole['parts_sum_ms']:.0f} | "
        f"{whole['parts_sum_ms'] / whole['cycle_ms']:.0%} | | |",
        f"| **whole cycle (one program)** | 1 | {whole['cycle_ms']:.0f} | "
        f"{whole['cycle_ms']:.0f} | 100% | {whole['cycle_gflop']:.2f} | "
        f"{whole['cycle_gflop_s']:.1f} |",
        "",
        f"paper epoch (50 cycles): {whole['paper_epoch_s']:.0f} s",
        "",
        "| this machine's limit | ms | GFLOP/s |",
        "|---|---:|---:|",
        *[f"| {r['limit']} | {r['ms']:.3f} | {r['gflop_s']:.0f} |" for r in limits],
    ]
    report.save(
        "profile_cycle.py",
        argv,
        args.out,
        [*rows, {"whole": whole}, *[{"limit": r} for r in limits]],
        lines,
        jax=jax.__version__,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
