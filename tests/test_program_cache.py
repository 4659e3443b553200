"""The on-disk trace cache (sicm_jax.program_cache): a later Program with the same name,
key and argument types runs the stored program without calling the function, and
computes what `jax.jit` of it computes; anything else is traced anew; broken or
unwritable entries cost a trace, never a wrong result or an error."""

from __future__ import annotations

import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import struct

from sicm_jax.program_cache import Program, source_digest


@struct.dataclass
class _State:
    w: jax.Array
    step: jax.Array
    extra: jax.Array | None = None


def _fn(state: _State, x: jax.Array):
    """A pytree in and out (a dataclass with a None field, a dict), a scan and a matmul."""

    def body(w, _):
        return jnp.tanh(w @ w.T) * 0.5 + w, None

    w, _ = jax.lax.scan(body, state.w, None, length=3)
    return state.replace(w=w, step=state.step + 1), {"total": jnp.sum(w) + x.sum(), "x": x * 2}


def _inputs(n: int = 4):
    w = jax.random.normal(jax.random.PRNGKey(0), (n, n))
    return _State(w=w, step=jnp.zeros((), jnp.int32)), jnp.arange(3.0)


def _same(a, b) -> bool:
    la, ta = jax.tree.flatten(a)
    lb, tb = jax.tree.flatten(b)
    return ta == tb and all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(la, lb))


def test_a_later_program_skips_the_trace_and_computes_what_jit_computes(tmp_path):
    d = str(tmp_path / "traces")
    want = jax.jit(_fn)(*_inputs())
    first = Program(_fn, "f", {"config": 1}, directory=d)
    assert _same(first(*_inputs()), want) and first.traced == 1
    assert len(os.listdir(d)) == 1
    first(*_inputs())  # the same types again: the program held in memory
    assert first.traced == 1
    later = Program(_fn, "f", {"config": 1}, directory=d)
    assert _same(later(*_inputs()), want) and later.traced == 0
    # another key, name or argument shape is another program
    for other, args in (
        (Program(_fn, "f", {"config": 2}, directory=d), _inputs()),
        (Program(_fn, "g", {"config": 1}, directory=d), _inputs()),
        (Program(_fn, "f", {"config": 1}, directory=d), _inputs(5)),
    ):
        assert _same(other(*args), jax.jit(_fn)(*args)) and other.traced == 1
    assert len(os.listdir(d)) == 4


def test_a_broken_entry_is_traced_again_and_rewritten(tmp_path):
    d = str(tmp_path / "traces")
    Program(_fn, "f", 0, directory=d)(*_inputs())
    (entry,) = os.listdir(d)
    with open(os.path.join(d, entry), "wb") as f:
        f.write(b"\x80\x05 cut short")
    again = Program(_fn, "f", 0, directory=d)
    assert _same(again(*_inputs()), jax.jit(_fn)(*_inputs())) and again.traced == 1
    later = Program(_fn, "f", 0, directory=d)
    later(*_inputs())
    assert later.traced == 0  # the rewritten entry is whole


def test_an_unwritable_cache_still_runs(tmp_path):
    blocked = tmp_path / "a_file"
    blocked.write_text("not a directory")
    p = Program(_fn, "f", 0, directory=str(blocked / "traces"))
    assert _same(p(*_inputs()), jax.jit(_fn)(*_inputs())) and p.traced == 1
    off = Program(_fn, "f", 0, directory=None)  # the compilation cache is off
    assert _same(off(*_inputs()), jax.jit(_fn)(*_inputs())) and off.traced == 1


def test_the_code_digest_sees_every_edit_and_ignores_bytecode(tmp_path):
    pkg = tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "a.py").write_text("x = 1\n")
    (pkg / "sub" / "scene.xml").write_text("<mujoco/>")
    before = source_digest((str(pkg),))
    (pkg / "__pycache__").mkdir()
    (pkg / "__pycache__" / "a.cpython-311.pyc").write_bytes(b"\0\1")
    assert source_digest((str(pkg),)) == before
    (pkg / "sub" / "scene.xml").write_text("<mujoco model='x'/>")
    assert source_digest((str(pkg),)) != before
    (pkg / "sub" / "scene.xml").write_text("<mujoco/>")
    assert source_digest((str(pkg),)) == before
    (pkg / "b.py").write_text("")
    assert source_digest((str(pkg),)) != before


_CHOLESKY = """
import sys
import envs  # noqa: F401  (XLA flags and the compilation cache, from the environment)
import jax, jax.numpy as jnp
from sicm_jax.program_cache import Program

def f(a):
    return jnp.linalg.cholesky(a @ a.T + 3.0 * jnp.eye(4)).sum()

p = Program(f, "cholesky", 0)
a = jnp.arange(16.0).reshape(4, 4) / 16.0
print(float(p(a)), p.traced, float(jax.jit(f)(a)) if sys.argv[1] == "first" else "")
"""


def test_a_new_process_runs_a_stored_linear_algebra_program(tmp_path):
    """MJX's solver calls LAPACK (Cholesky) through jaxlib, whose kernels are set up
    only when a process lowers such an op. A process that runs the stored program
    from both caches lowers nothing, and without program_cache's set-up it segfaults
    (jax issue #29610). The second process must print the first one's value."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_")}
    env.update(SICM_COMPILATION_CACHE=str(tmp_path / "xla"))
    env.pop("SICM_NO_COMPILATION_CACHE", None)
    env["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0"  # store even a tiny program
    out = []
    for which in ("first", "second"):
        done = subprocess.run(
            [sys.executable, "-c", _CHOLESKY, which],
            capture_output=True,
            text=True,
            timeout=300,
            env=env,
        )
        assert done.returncode == 0, (which, done.returncode, done.stderr[-2000:])
        out.append(done.stdout.split())
    (value, traced, direct), (again, traced_again) = out
    assert traced == "1" and traced_again == "0"
    assert value == direct == again
    assert os.listdir(tmp_path / "xla" / "sicm_traces")


def test_a_trainer_resized_to_restore_a_checkpoint_keeps_the_trace_cache_setting():
    """A run resumed with fewer epochs restores into a trainer of the saved allocation;
    its programs are keyed by that capacity, so they may be read from the cache, unless
    the trainer's env was passed in (a test's fault injection: the key cannot see it)."""
    from sicm_jax import make_train, preset
    from sicm_jax.runner import _saved_allocation

    trainer = make_train(preset("ddpg_her", env="reach", schedule="ci", epochs=1)).trainer
    bigger = _saved_allocation(trainer, 2 * trainer.local_capacity)
    assert bigger.local_capacity == 2 * trainer.local_capacity and bigger.store_programs
    injected = make_train(trainer.config, env=trainer.env).trainer
    assert not _saved_allocation(injected, 2 * injected.local_capacity).store_programs


@pytest.mark.heavy(seconds=17)
def test_config_fields_no_program_reads_leave_the_programs_and_their_key_unchanged():
    """Trainers whose configs differ only in `UNTRACED_FIELDS` (another cap, stop rule
    and base seed; PER's beta horizon equal) share one program key, so a resumed or
    re-seeded run reads the stored programs; this holds only if what they trace is the
    same, which the init, cycle and test programs' StableHLO (without source locations)
    shows here."""
    import dataclasses

    from sicm_jax import preset
    from sicm_jax.train import UNTRACED_FIELDS, Trainer

    base = preset("ddpg_her_per", env="reach", schedule="ci", epochs=2, buffer_size=1000)
    other = dataclasses.replace(
        base, epochs=3, seed=5, stop_at_success=0.5, stop_patience=1, per_beta_updates=100
    )
    assert {
        f.name for f in dataclasses.fields(base) if getattr(base, f.name) != getattr(other, f.name)
    } == set(UNTRACED_FIELDS)
    a = Trainer(base)
    b = Trainer(other, capacity=a.local_capacity)
    assert a.config.beta_updates == b.config.beta_updates == 100  # 2 epochs x 5 cycles x 10
    assert a.program_key() == b.program_key()
    longer = Trainer(dataclasses.replace(other, per_beta_updates=101), capacity=a.local_capacity)
    assert longer.program_key() != a.program_key()  # the horizon PER anneals over is keyed

    state = jax.jit(jax.vmap(a.init))(jax.random.split(jax.random.PRNGKey(0), 1))

    def modules(trainer):
        programs = (
            (jax.vmap(trainer.init), jax.random.split(jax.random.PRNGKey(0), 1)),
            (jax.vmap(lambda s: trainer.cycles(s, 1)), state),
            (jax.vmap(trainer.test), state),
        )
        return [jax.jit(fn).lower(x).as_text(debug_info=False) for fn, x in programs]

    assert modules(a) == modules(b)


def test_the_test_round_and_epoch_end_programs_are_the_same_for_every_buffer_allocation():
    """A run extended to more epochs grows its buffer, so its cycle programs are new; the
    test round and the epoch's end take the state without the buffer and the sampler
    (`without_replay`: reading either would fail to trace), so their key and their
    StableHLO are those of the smaller allocation, and the extension reads them from
    the trace and compilation caches."""
    from sicm_jax import preset
    from sicm_jax.train import Trainer, with_replay, without_replay

    small = Trainer(preset("ddpg_her_per", env="reach", schedule="ci", epochs=1))
    grown = Trainer(small.config, capacity=2 * small.local_capacity)
    assert small.program_key() != grown.program_key()
    assert small.program_key(with_capacity=False) == grown.program_key(with_capacity=False)
    keys = jax.random.split(jax.random.PRNGKey(0), 1)
    full = {t: jax.jit(jax.vmap(t.init))(keys) for t in (small, grown)}
    light = without_replay(full[small])
    assert light.buffer is None and light.tree is None
    assert with_replay(light, full[grown]).buffer is full[grown].buffer

    def hlo(fn, *args):
        return jax.jit(fn).lower(*args).as_text(debug_info=False)

    metrics = {k: jnp.zeros((1, 2)) for k in ("critic_loss", "env_nan_resets", "nan_updates")}
    tests = {k: jnp.zeros((1, 1)) for k in ("test_success", "test_nan_resets", "episodes")}
    assert hlo(jax.vmap(small.test), light) == hlo(jax.vmap(grown.test), light)
    assert hlo(jax.vmap(small.end_epoch), light, metrics, tests) == hlo(
        jax.vmap(grown.end_epoch), light, metrics, tests
    )
    # while a program of the whole state sees the allocation
    assert hlo(jax.vmap(small.end_epoch), full[small], metrics, tests) != hlo(
        jax.vmap(grown.end_epoch), full[grown], metrics, tests
    )


def test_a_placed_multi_worker_state_has_the_layout_the_stored_programs_return():
    """A stored program returns its replicated leaves as P(), not P(None); a state
    placed with P(None) (the seed axis) is then another argument signature, and the
    runner's first chunk traced, exported and loaded the cycle program twice. Placed as
    the programs return it, a program fed its own output is traced once."""
    from sicm_jax import preset
    from sicm_jax.train import Trainer, over_seeds

    if len(jax.devices()) < 2:
        pytest.skip("needs 2 devices (the suite's CPU has them: envs.platform)")
    config = preset("ddpg_her", env="reach", schedule="ci", seeds=2, n_workers=2)
    trainer = Trainer(config, capacity=8)
    state = trainer.init_seeds()
    step = Program(over_seeds(lambda s: s.replace(epoch=s.epoch + 1)), "step", 0, directory=None)
    again = step(step(state))
    assert step.traced == 1
    assert np.array_equal(np.asarray(again.epoch), np.asarray(state.epoch) + 2)
    buffers = {x.sharding.spec for x in jax.tree.leaves(again.buffer)}
    assert buffers == {jax.sharding.PartitionSpec(None, "devices")}  # still split by worker
