"""Would bf16 matmul inputs speed up the DDPG update on this CPU? (issue #9, step 4)

XLA's CPU backend (jaxlib 0.9.2) runs a dot with bf16 inputs and f32 accumulation
natively (AMX on a Sapphire Rapids) only in the canonical layout: lhs contracted on its
last axis, rhs on its first, as in the forward x @ W. The backward's dots are not:
dx = g @ W^T contracts W on its last axis and dW = x^T @ g contracts x on its first.
XLA folds any transpose into the dot's dimension numbers (an optimisation barrier or a
convert in between does not stop it) and then upcasts such dots to f32, paying the
converts on top of a fp32 dot. A row gather (`physical_transpose`) is a transpose XLA
does not fold: it makes both backward dots canonical, at the price of copying x.

This script measures, side by side in one run:
- each layout's rate at the networks' layer shape (batch 1024, width 256), fp32, bf16
  as written, and bf16 with the gathered transpose, and whether XLA kept the dot in
  bf16 (read from the compiled program);
- a critic-shaped MLP's loss gradient (32 -> 3 x 256 -> 1, batch 1024), fp32 against a
  bf16-input dense layer whose custom VJP uses the gathered transposes, for 1 seed and
  for 5 vmapped seeds, with the bf16 gradient's error per layer;
- the Push paper cycle as the runner runs it (`over_seeds`), fp32 against the same with
  the networks' dense layers on `bf16_dot`: a prototype of a `precision=bf16` option
  (measured, not built).

    python benchmarks/bf16_matmul.py [--repeats 3] [--cycle-seeds 5] [--out benchmarks/results/bf16_matmul.json]
"""

from __future__ import annotations

import _checkout  # noqa: F401  (this checkout's code, not an installed copy)

# isort: split

import envs  # noqa: F401  (XLA flags and log level: before JAX loads)

# isort: split

import argparse
import functools
from typing import TYPE_CHECKING

import numpy as np
import report
from _timing import best_time

from sicm_jax import cli

if TYPE_CHECKING:
    import jax

# JAX loads only after the arguments are parsed (a bad flag costs no JAX start-up): the
# dtypes by name, bf16_dot built on first use.
BF16, F32 = "bfloat16", "float32"
BATCH, WIDTH = 1024, 256
MLP_SIZES = (32, 256, 256, 256, 1)  # Push's critic: o||g (25 + 3) and the action (4) in


def physical_transpose(a: jax.Array) -> jax.Array:
    """a.T as a row gather: XLA folds a plain transpose into the consuming dot (which
    then leaves the canonical layout and is upcast to f32); a gather it does not fold."""
    import jax.numpy as jnp

    return a.T[jnp.arange(a.shape[-1])]


def bf16_dot(x: jax.Array, w: jax.Array) -> jax.Array:
    """x @ w with bf16 inputs and f32 accumulation; every dot of its VJP canonical."""
    return _bf16_dot()(x, w)


@functools.cache
def _bf16_dot():
    """bf16_dot's jax.custom_vjp, built once."""
    import jax
    import jax.numpy as jnp

    @jax.custom_vjp
    def bf16_dot(x, w):
        return jnp.dot(x.astype(BF16), w.astype(BF16), preferred_element_type=F32)

    def _bf16_dot_fwd(x, w):
        xb, wb = x.astype(BF16), w.astype(BF16)
        return jnp.dot(xb, wb, preferred_element_type=F32), (xb, wb)

    def _bf16_dot_bwd(res, g):
        xb, wb = res
        gb = g.astype(BF16)
        dx = jnp.dot(gb, physical_transpose(wb), preferred_element_type=F32)
        dw = jnp.dot(physical_transpose(xb), gb, preferred_element_type=F32)
        return dx, dw

    bf16_dot.defvjp(_bf16_dot_fwd, _bf16_dot_bwd)
    return bf16_dot


def dot_stays_bf16(compiled) -> bool:
    """Whether every dot of the compiled program reads bf16 operands (not upcast)."""
    dtypes, dots = {}, []
    for ln in compiled.as_text().splitlines():
        name, eq, rhs = ln.strip().removeprefix("ROOT ").partition(" = ")
        if not eq or not name.startswith("%"):
            continue
        dtypes[name] = rhs.split("[")[0]
        if " dot(" in rhs:
            dots.append([a.strip() for a in rhs.split(" dot(")[1].split(")")[0].split(",")])
    return bool(dots) and all(dtypes.get(a) == "bf16" for ops in dots for a in ops)


def layout_rows(repeats: int) -> list[dict]:
    import jax
    import jax.numpy as jnp

    k1, k2, k3 = jax.random.split(jax.random.PRNGKey(0), 3)
    x = jax.random.normal(k1, (BATCH, WIDTH))
    w = jax.random.normal(k2, (WIDTH, WIDTH))
    g = jax.random.normal(k3, (BATCH, WIDTH))
    xb, wb, gb = x.astype(BF16), w.astype(BF16), g.astype(BF16)

    def bdot(a, b):
        return jnp.dot(a, b, preferred_element_type=F32)

    cases = [
        ("forward x @ W", "fp32", lambda x, w: x @ w, (x, w)),
        ("forward x @ W", "bf16", bdot, (xb, wb)),
        ("input gradient g @ W^T", "fp32", lambda g, w: g @ w.T, (g, w)),
        ("input gradient g @ W^T", "bf16", lambda g, w: bdot(g, w.T), (gb, wb)),
        (
            "input gradient g @ W^T",
            "bf16, gathered W^T",
            lambda g, w: bdot(g, physical_transpose(w)),
            (gb, wb),
        ),
        ("weight gradient x^T @ g", "fp32", lambda x, g: x.T @ g, (x, g)),
        ("weight gradient x^T @ g", "bf16", lambda x, g: bdot(x.T, g), (xb, gb)),
        (
            "weight gradient x^T @ g",
            "bf16, gathered x^T",
            lambda x, g: bdot(physical_transpose(x), g),
            (xb, gb),
        ),
    ]
    rows = []
    for layout, precision, fn, args in cases:
        s, compiled = best_time(fn, args, 50, repeats)
        rows.append(
            {
                "layout": layout,
                "precision": precision,
                "ms": 1e3 * s,
                "gflop_s": 2 * BATCH * WIDTH * WIDTH / s / 1e9,
                "dot_in_bf16": precision != "fp32" and dot_stays_bf16(compiled),
            }
        )
    return rows


def mlp_init(key: jax.Array) -> list[tuple[jax.Array, jax.Array]]:
    import jax
    import jax.numpy as jnp

    params = []
    for fan_in, fan_out in zip(MLP_SIZES[:-1], MLP_SIZES[1:]):
        key, sub = jax.random.split(key)
        limit = np.sqrt(6 / (fan_in + fan_out))  # Glorot-uniform, as networks.py
        params.append(
            (
                jax.random.uniform(sub, (fan_in, fan_out), minval=-limit, maxval=limit),
                jnp.zeros(fan_out),
            )
        )
    return params


def mlp_loss(params, x, y, dot) -> jax.Array:
    import jax
    import jax.numpy as jnp

    for i, (w, b) in enumerate(params):
        x = dot(x, w) + b
        x = jax.nn.relu(x) if i < len(params) - 1 else x
    return jnp.mean((x[:, 0] - y) ** 2)


def gradient_rows(repeats: int) -> list[dict]:
    import jax
    import jax.numpy as jnp

    key = jax.random.PRNGKey(1)
    params = mlp_init(key)
    x = jax.random.normal(jax.random.fold_in(key, 1), (BATCH, MLP_SIZES[0]))
    y = jax.random.normal(jax.random.fold_in(key, 2), (BATCH,))
    flops = 3 * 2 * BATCH * sum(a * b for a, b in zip(MLP_SIZES[:-1], MLP_SIZES[1:]))
    fns = {
        "fp32": jax.value_and_grad(lambda p, x, y: mlp_loss(p, x, y, jnp.dot)),
        "bf16 inputs, custom VJP": jax.value_and_grad(lambda p, x, y: mlp_loss(p, x, y, bf16_dot)),
    }
    rows = []
    for seeds in (1, 5):
        args = jax.tree.map(lambda t, n=seeds: jnp.stack([t] * n), (params, x, y))
        grads = {}
        for name, fn in fns.items():
            vfn = jax.vmap(fn)
            s, _ = best_time(vfn, args, 20, repeats)
            grads[name] = vfn(*args)[1]
            rows.append(
                {
                    "seeds": seeds,
                    "precision": name,
                    "ms": 1e3 * s,
                    "gflop_s": seeds * flops / s / 1e9,
                }
            )
        ref, low = grads["fp32"], grads["bf16 inputs, custom VJP"]
        rows[-1]["kernel_grad_rel_error"] = [
            float(jnp.linalg.norm(b[0] - a[0]) / jnp.linalg.norm(a[0])) for a, b in zip(ref, low)
        ]
        rows[-1]["speedup"] = rows[-2]["ms"] / rows[-1]["ms"]
    return rows


def cycle_rows(seeds: int, repeats: int) -> list[dict]:
    """The Push paper cycle (DDPG+HER+S-ICM) as the runner runs it (`over_seeds`), with
    the networks' dense layers as they are (fp32) and with `bf16_dot` in place of their
    dot: a prototype of a `precision=bf16` option (parameters, optimiser, normaliser
    and everything between the dots stay fp32), measured, not built."""
    import flax.linen as nn
    from train_throughput import time_cycles

    from sicm_jax import networks

    def dot_general(x, w, dims, precision=None, preferred_element_type=None):
        lead = x.shape[:-1]
        return bf16_dot(x.reshape(-1, x.shape[-1]), w).reshape(*lead, w.shape[-1])

    class MLP(nn.Module):  # networks.MLP with bf16 dots: same names, same parameters
        hidden: tuple[int, ...]
        out: int

        @nn.compact
        def __call__(self, x):
            dense = lambda n: nn.Dense(  # noqa: E731
                n,
                kernel_init=networks.KERNEL_INIT,
                bias_init=networks.BIAS_INIT,
                dot_general=dot_general,
            )
            for h in self.hidden:
                x = nn.relu(dense(h)(x))
            return dense(self.out)(x)

    rows = []
    fp32_mlp = networks.MLP
    for precision in ("fp32", "bf16"):
        networks.MLP = MLP if precision == "bf16" else fp32_mlp
        try:  # the same measurement as train_throughput.py's: 1-cycle chunks
            best = time_cycles("push", "ddpg_her_sicm", seeds, 40, 1, 1, repeats)
        finally:
            networks.MLP = fp32_mlp
        rows.append({"cycle": f"Push paper, {seeds} seeds", "precision": precision, "s": best})
    rows[-1]["speedup"] = rows[0]["s"] / rows[1]["s"]
    return rows


def main(argv: list[str] | None = None) -> int:
    p = cli.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--cycle-seeds", type=int, default=5, help="0: skip the Push cycle")
    p.add_argument("--out", default="benchmarks/results/bf16_matmul.json")
    args = p.parse_args(argv)
    layouts = layout_rows(args.repeats)
    grads = gradient_rows(args.repeats)
    cycle = cycle_rows(args.cycle_seeds, args.repeats) if args.cycle_seeds else []
    lines = [
        f"Dots {BATCH}x{WIDTH}x{WIDTH}, inputs as given, f32 results ({report.cpu()}):",
        "",
        "| layout | precision | ms | GFLOP/s | dot stays bf16 |",
        "|---|---|---:|---:|---|",
        *(
            f"| {r['layout']} | {r['precision']} | {r['ms']:.3f} | {r['gflop_s']:.0f} | "
            f"{'-' if r['precision'] == 'fp32' else ('yes' if r['dot_in_bf16'] else 'no: upcast to f32')} |"
            for r in layouts
        ),
        "",
        f"MLP {' -> '.join(map(str, MLP_SIZES))} loss gradient, batch {BATCH}, seeds vmapped:",
        "",
        "| seeds | precision | ms | GFLOP/s | speedup | kernel gradients' error vs fp32 |",
        "|---:|---|---:|---:|---:|---|",
        *(
            f"| {r['seeds']} | {r['precision']} | {r['ms']:.2f} | {r['gflop_s']:.0f} | "
            f"{r.get('speedup', 1.0):.2f}x | "
            f"{', '.join(f'{e:.1%}' for e in r.get('kernel_grad_rel_error', [])) or '-'} |"
            for r in grads
        ),
        "",
        "The Push paper cycle (DDPG+HER+S-ICM: 8 episodes, 40 updates of batch 1024), seeds "
        "as the runner takes them (over_seeds), dense layers fp32 or with bf16_dot:",
        "",
        "| cycle | precision | s | speedup |",
        "|---|---|---:|---:|",
        *(
            f"| {r['cycle']} | {r['precision']} | {r['s']:.2f} | {r.get('speedup', 1.0):.2f}x |"
            for r in cycle
        ),
    ]
    report.save("bf16_matmul.py", argv, args.out, [*layouts, *grads, *cycle], lines)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
