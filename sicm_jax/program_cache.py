"""Traced programs kept on disk, so that a new process skips JAX's tracing.

Why: JAX's persistent cache keeps compiled programs, but every process must still trace
and lower each program to find its entry. For the MJX cycle and test programs that is
20-30 s per process (the MJX step traced, then batched again for every enclosing
`vmap`), most of a warm start and of every resume. `jax.export` serialises the lowered
program (StableHLO); a later process with the same code, library versions, XLA flags,
devices and argument types deserialises it in well under a second and compiles it, a
hit in the persistent cache.

Every process runs the exported program, also the one that wrote the entry, so a run
resumed in a new process computes with exactly the module of the run it continues.

Entries live in `<JAX compilation cache dir>/sicm_traces/` (or SICM_TRACE_CACHE), so
`SICM_NO_COMPILATION_CACHE=1` turns this cache off too; `SICM_NO_TRACE_CACHE=1` turns off
only this one (programs are then exported in memory only). An entry is a
pickle of the serialised module and its output tree (so the directory must be as
trusted as the code, like JAX's own cache); a write that fails (a full disk)
only costs the next process the trace, and an unreadable entry is traced again and
rewritten.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.metadata
import json
import os
import pickle
import tempfile
from collections.abc import Callable
from typing import Any

import jax
import numpy as np

FORMAT = 1
SUBDIR = "sicm_traces"
# Libraries whose code ends up in the traced programs (or decides how they are traced).
LIBRARIES = ("jax", "jaxlib", "ml_dtypes", "mujoco", "mujoco-mjx", "flax", "optax", "numpy")
_PACKAGES = ("sicm_jax", "envs")

_traced_here = 0  # programs this process traced (not read from the cache)


def traced_count() -> int:
    """How many programs this process has traced so far: 0 in a run that found all of
    its programs on disk (the runner reports it, benchmarks/compile_time.py shows it)."""
    return _traced_here


def cache_dir() -> str | None:
    """Where entries go: SICM_TRACE_CACHE if set, else beside JAX's persistent
    compilation cache; None when that is off or SICM_NO_TRACE_CACHE=1 (every process
    traces, as without this module)."""
    if os.environ.get("SICM_NO_TRACE_CACHE") == "1":
        return None
    if os.environ.get("SICM_TRACE_CACHE"):
        return os.environ["SICM_TRACE_CACHE"]
    root = jax.config.jax_compilation_cache_dir
    return os.path.join(root, SUBDIR) if root else None


def source_digest(roots: tuple[str, ...]) -> str:
    """sha256 of every file under `roots` (paths and bytes; `__pycache__` skipped): any
    edit of the code or of a scene XML makes a new key."""
    h = hashlib.sha256()
    for root in roots:
        for dirpath, dirnames, filenames in os.walk(root):
            dirnames[:] = sorted(d for d in dirnames if d != "__pycache__")
            for name in sorted(filenames):
                if name.endswith((".pyc", ".pyo")):
                    continue
                path = os.path.join(dirpath, name)
                h.update(os.path.relpath(path, root).encode() + b"\0")
                with open(path, "rb") as f:
                    h.update(f.read())
                h.update(b"\0")
    return h.hexdigest()


@functools.cache
def _package_roots() -> tuple[str, ...]:
    import importlib

    return tuple(os.path.dirname(importlib.import_module(p).__file__) for p in _PACKAGES)


@functools.cache
def environment() -> str:
    """What, besides a program's own key and arguments, decides what tracing produces:
    this code, the libraries' versions, XLA's flags, JAX's numeric settings, the
    devices and processes."""
    versions = {}
    for lib in LIBRARIES:
        try:
            versions[lib] = importlib.metadata.version(lib)
        except importlib.metadata.PackageNotFoundError:
            versions[lib] = None
    devices = jax.devices()
    return json.dumps(
        {
            "format": FORMAT,
            "code": source_digest(_package_roots()),
            "versions": versions,
            "xla_flags": os.environ.get("XLA_FLAGS", ""),
            "x64": bool(jax.config.jax_enable_x64),
            "matmul_precision": str(jax.config.jax_default_matmul_precision),
            "platform": devices[0].platform,
            "device_kind": devices[0].device_kind,
            "devices": len(devices),
            "processes": jax.process_count(),
        },
        sort_keys=True,
    )


def _leaf_signature(x: Any) -> tuple:
    aval = jax.typeof(x)
    sharding = getattr(x, "sharding", None)
    return (str(aval.dtype), tuple(aval.shape), bool(aval.weak_type), repr(sharding))


class Program:
    """`jax.jit(fn)` whose trace is cached on disk under `key` (which, with `name`, must
    identify everything `fn` closes over: a config, an allocation). Call it like the
    jitted function; pytrees in and out as `fn` takes and returns them."""

    def __init__(self, fn: Callable, name: str, key: Any, directory: str | None = "default"):
        self.fn, self.name = fn, name
        self.key = json.dumps(key, sort_keys=True, default=str)
        self._directory = directory
        # per argument signature: (what runs it, its output tree, the jitted program)
        self._ready: dict[str, tuple[Callable, Any, Any]] = {}
        self.traced = 0  # how many times this process traced `fn` (the tests count them)

    @property
    def directory(self) -> str | None:
        return cache_dir() if self._directory == "default" else self._directory

    def __call__(self, *args: Any) -> Any:
        leaves, in_tree = jax.tree.flatten(args)
        call, out_tree, _ = self._ready_for(leaves, in_tree)
        return jax.tree.unflatten(out_tree, call(*leaves))

    def lower(self, *args: Any) -> jax.stages.Lowered:
        """The program for these arguments, read from the cache (or traced and stored),
        as a `Lowered`: `.compile()` it to time the compilation alone."""
        leaves, in_tree = jax.tree.flatten(args)
        _, _, jitted = self._ready_for(leaves, in_tree)
        return jitted.trace(*leaves).lower()

    def _ready_for(self, leaves: list, in_tree: Any) -> tuple[Callable, Any, Any]:
        signature = repr((str(in_tree), [_leaf_signature(x) for x in leaves]))
        ready = self._ready.get(signature)
        if ready is None:
            ready = self._ready[signature] = self._prepare_in_turn(leaves, in_tree, signature)
        return ready

    def _prepare_in_turn(
        self, leaves: list, in_tree: Any, signature: str
    ) -> tuple[Callable, Any, Any]:
        """In a multi-process run on one machine with the persistent cache on, process
        0 compiles first and the others wait, then read its compiled program from the
        cache (each traces its own: a trace names the process's devices). Why: JAX
        writes the persistent cache from process 0 only, so a program the others
        compiled at the same time was thrown away, and on one machine those compiles
        shared its cores: a cold start did the compile work twice. Across machines
        the others compile at once, as before (their caches may not be process 0's).
        All processes call programs in the same order, so the barriers pair up."""
        if not _compile_in_turn():
            jitted, out_tree = self._prepare(leaves, in_tree, signature)
            return jitted, out_tree, jitted
        from sicm_jax import distributed

        # the name and a count, alike in every process (a signature names its own devices)
        turn = f"program {self.name} #{len(self._ready)}: process 0 compiled it"
        first = jax.process_index() == 0
        if not first:
            distributed.barrier(turn)
        jitted, out_tree = self._prepare(leaves, in_tree, signature)
        compiled = jitted.trace(*leaves).lower().compile()  # what the calls then run
        if first:
            distributed.barrier(turn)
        return compiled, out_tree, jitted

    def digest(self, signature: str) -> str:
        text = "\n".join((environment(), self.name, self.key, signature))
        return hashlib.sha256(text.encode()).hexdigest()

    def _prepare(self, leaves: list, in_tree: Any, signature: str) -> tuple[Callable, Any]:
        directory = self.directory
        path = os.path.join(directory, f"{self.digest(signature)}.pkl") if directory else None
        loaded = _read(path) if path else None
        if loaded is None:
            entry = self._export(leaves, in_tree)
            if path:
                _write(path, entry)
            # run what a later process will read, not the in-memory export
            loaded = jax.export.deserialize(bytearray(entry["module"])), entry["out_tree"]
        exported, out_tree = loaded
        _init_lapack()
        return jax.jit(exported.call), out_tree

    def _export(self, leaves: list, in_tree: Any) -> dict[str, Any]:
        out_tree = []

        def flat(*xs):
            out, tree = jax.tree.flatten(self.fn(*jax.tree.unflatten(in_tree, xs)))
            out_tree.append(tree)
            return out

        global _traced_here
        self.traced += 1
        _traced_here += 1
        exported = jax.export.export(jax.jit(flat))(*leaves)
        return {"format": FORMAT, "module": bytes(exported.serialize()), "out_tree": out_tree[0]}


@functools.cache
def _compile_in_turn() -> bool:
    """Whether this run's processes compile each program in turn (Program's
    _prepare_in_turn): more than one, all on this machine, all with the persistent
    cache on. Every process asks at its first program call (one collective)."""
    if jax.process_count() == 1:
        return False
    from sicm_jax import distributed

    cache_on = int(bool(jax.config.jax_compilation_cache_dir))
    everyone = distributed.allgather([distributed.host_id(), cache_on])
    return bool((everyone[:, 0] == everyone[0, 0]).all() and everyone[:, 1].all())


def _init_lapack() -> None:
    """jaxlib fills in its LAPACK kernels' function pointers only when it lowers a
    linear-algebra op (MJX's Cholesky). A process that runs a deserialised program
    loaded from the compilation cache lowers none, and would call null pointers: a
    segfault (jax issue #29610). So initialise them here, as that lowering would."""
    try:
        from jaxlib import lapack

        lapack.prepare_lapack_call("potrf_ffi", np.float32)
    except (ImportError, AttributeError):  # pragma: no cover - another jaxlib layout
        pass


def _read(path: str) -> tuple[jax.export.Exported, Any] | None:
    """The entry's program and output tree; None if missing, cut short, from another
    format or unreadable by this jax (then it is traced again and rewritten)."""
    try:
        with open(path, "rb") as f:
            entry = pickle.load(f)
        if entry.get("format") != FORMAT:
            return None
        return jax.export.deserialize(bytearray(entry["module"])), entry["out_tree"]
    except Exception:
        return None


def _write(path: str, entry: dict[str, Any]) -> None:
    """Atomic (a reader sees the whole entry or none); a failure is only a lost speed-up."""
    tmp = None
    try:
        os.makedirs(os.path.dirname(path), exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=os.path.dirname(path), suffix=".tmp")
        with os.fdopen(fd, "wb") as f:
            pickle.dump(entry, f, protocol=pickle.HIGHEST_PROTOCOL)
        os.replace(tmp, path)
        tmp = None
    except OSError:
        pass
    finally:
        if tmp is not None:
            try:
                os.remove(tmp)
            except OSError:
                pass
