"""XLA settings that MJX needs on CPU, applied before JAX initialises its backend.

Why: with jax 0.7.1-0.10.x, XLA's CPU fusion emitters make MJX kernels ~100x slower
on the machines this project runs on, and several host "devices" let `shard_map`
spread a batch of environments over the cores (about 2x on 2 cores). Both are
XLA_FLAGS, which XLA reads once, when the first computation starts, so this module
must run before that. Flags the user already put in XLA_FLAGS are left untouched.

The persistent compilation cache (~/.cache/sicm_jax/xla) saves the 10-40 s MJX
compiles on every later run. Loading from it makes jaxlib 0.9 log a harmless
"Target machine feature +prefer-no-gather" error or an "Assume version compatibility"
warning per program, so XLA's C++ log level defaults to errors-hidden
(TF_CPP_MIN_LOG_LEVEL=3) unless you set it yourself, also when jax was imported first
(then at run time); Python exceptions still carry XLA's error messages.

Opt-outs: SICM_KEEP_XLA_FLAGS=1 leaves XLA_FLAGS alone; SICM_CPU_DEVICES=N picks the
number of host devices; SICM_NO_COMPILATION_CACHE=1 disables the persistent cache.
"""

from __future__ import annotations

import os
import sys
import warnings

FUSION_FLAG = "--xla_cpu_use_fusion_emitters"
DEVICE_COUNT_FLAG = "--xla_force_host_platform_device_count"


def _has_flag(flags: str, name: str) -> bool:
    return any(tok.split("=", 1)[0] == name for tok in flags.split())


def xla_flags_with_defaults(flags: str, cpu_devices: int) -> str:
    """Return `flags` plus our defaults for every flag the caller did not set."""
    extra = []
    if not _has_flag(flags, FUSION_FLAG):
        extra.append(f"{FUSION_FLAG}=false")
    if cpu_devices > 1 and not _has_flag(flags, DEVICE_COUNT_FLAG):
        extra.append(f"{DEVICE_COUNT_FLAG}={cpu_devices}")
    return " ".join([flags.strip(), *extra]).strip()


def _backend_started() -> bool:
    try:
        from jax._src import xla_bridge

        return bool(getattr(xla_bridge, "_backends", {}))
    except Exception:  # pragma: no cover - private API moved
        return False


def default_cpu_devices() -> int:
    env = os.environ.get("SICM_CPU_DEVICES")
    if env:
        n = int(env)
        if n < 1:
            raise ValueError(f"SICM_CPU_DEVICES must be >= 1, got {env!r}")
        return n
    return max(1, min(os.cpu_count() or 1, 8))


def _set_cpp_log_level(level: int) -> None:
    """XLA's C++ minimum log level, for a jaxlib loaded before us (what
    `jax_logging_level` does; private API, so a failure only leaves the logs on)."""
    try:
        from jax._src.lib import utils

        utils.absl_set_min_log_level(level)
    except Exception:  # pragma: no cover - private API moved
        pass


def _cache_settings() -> dict[str, str]:
    cache = os.environ.get(
        "SICM_COMPILATION_CACHE", os.path.join(os.path.expanduser("~"), ".cache", "sicm_jax", "xla")
    )
    return {
        "JAX_COMPILATION_CACHE_DIR": cache,
        "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "1",
        "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES": "0",
    }


def configure() -> None:
    """Set XLA_FLAGS (respecting the user's) and JAX's persistent compilation cache.

    Only environment variables are touched, so this imports no JAX: `sicm_jax.deploy`
    stays importable with numpy alone."""
    use_cache = os.environ.get("SICM_NO_COMPILATION_CACHE") != "1"
    # jax's own import sets "1" when unset, so after `import jax` a "1" is jax's default.
    level = os.environ.get("TF_CPP_MIN_LOG_LEVEL")
    if use_cache and (level is None or (level == "1" and "jax" in sys.modules)):
        os.environ["TF_CPP_MIN_LOG_LEVEL"] = "3"  # read when jaxlib loads...
        if "jaxlib" in sys.modules:  # ...which already happened: set it at run time
            _set_cpp_log_level(3)
    if os.environ.get("SICM_KEEP_XLA_FLAGS") != "1":
        old = os.environ.get("XLA_FLAGS", "")
        new = xla_flags_with_defaults(old, default_cpu_devices())
        if new != old and "jax" in sys.modules and _backend_started():
            warnings.warn(
                "JAX's backend started before sicm_jax/envs was imported, so the XLA "
                f"flags {new!r} cannot take effect; MJX may be ~100x slower on CPU. "
                "Import envs or sicm_jax before running any JAX computation.",
                RuntimeWarning,
                stacklevel=3,
            )
        os.environ["XLA_FLAGS"] = new
    if use_cache:
        settings = _cache_settings()
        for k, v in settings.items():
            os.environ.setdefault(k, v)
        if "jax" in sys.modules:  # imported before us: env vars were already read
            import jax

            if not jax.config.jax_compilation_cache_dir:
                jax.config.update(
                    "jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"]
                )
                jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
                jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)


configure()
