"""python -m sicm_jax.run env=push [key=value ...]

Trains one method on one task with every TrainConfig field overridable as key=value,
in Hydra's override grammar (parsed by OmegaConf, Hydra's config layer): `env=push
algo=ddpg_her_per seed=3 seeds=5 epochs=50 eta=0.5 hidden=[256,256] out_dir=runs/x`.
Re-running the same command on an existing out_dir resumes from its last complete
checkpoint. `--help` lists every option. With coordinator=HOST:PORT num_processes=N
process_id=K the command is one process of a multi-process run (sicm_jax.distributed;
`python -m sicm_jax.launch` starts N on this machine).
"""

from __future__ import annotations

import dataclasses
import difflib
import os
import sys
import typing
from typing import Any

from envs import platform as _platform  # noqa: F401  (XLA flags before JAX starts)
from envs.registry import GYM_IDS, NAMES
from sicm_jax import run_dir
from sicm_jax.cli import CheckpointWriteError, RunInterrupted, first_line, report_interrupt
from sicm_jax.config import LEARNER_NAMES, SCHEDULES, TrainConfig
from sicm_jax.distributed import DistributedError, ProcessGroup

ALIASES = {"algo": "method"}
RUN_OPTIONS: dict[str, tuple[type, Any, str]] = {
    "out_dir": (str, None, "run directory (default runs/{env}_{method}_seed{seed}[x{seeds}])"),
    "quiet": (bool, False, "no progress bar; one summary line at the end (CI)"),
    "chunk_cycles": (int, 5, "cycles per jitted call between progress updates"),
    "export": (bool, True, "export policy_seed{k}.npz/.json at the end"),
    "keep_checkpoints": (
        int,
        2,
        "epochs' checkpoints kept, the last ones, besides the best by test",
    ),
    "tensorboard": (bool, False, "also write TensorBoard events to out_dir/tensorboard"),
    "coordinator": (
        str,
        None,
        "multi-process run: HOST:PORT of process 0, or slurm (env SICM_COORDINATOR)",
    ),
    "num_processes": (int, None, "multi-process run: processes in all (env SICM_NUM_PROCESSES)"),
    "process_id": (int, None, "multi-process run: this process, 0-based (env SICM_PROCESS_ID)"),
    "heartbeat_timeout_s": (
        int,
        None,
        "multi-process run: declare a silent process dead after this (default 60)",
    ),
}
HELP = {
    "env": f"task: {', '.join(NAMES)} (or {', '.join(GYM_IDS)})",
    "method": "LEARNER[_her][_per][_sicm], LEARNER one of "
    f"{', '.join(LEARNER_NAMES)}: e.g. ddpg_her_sicm, td3_her, sac_her_per_sicm (alias: algo)",
    "polyak": "target averaging (default per learner: DDPG 0.95 per cycle, TD3/SAC 0.995)",
    "action_l2": "actor's action penalty (default: DDPG/TD3 1.0, SAC 0)",
    "noise_eps": "exploration noise std (default: DDPG/TD3 0.2, SAC 0)",
    "random_eps": "probability of a uniform random action (default: DDPG/TD3 0.3, SAC 0)",
    "td3_policy_delay": "TD3: critic updates per actor and target update",
    "sac_target_entropy": "SAC: entropy the temperature tunes for (default: -|A|)",
    "schedule": f"sample budget preset: {', '.join(SCHEDULES)}",
    "seed": "first seed",
    "seeds": "number of seeds, trained vmapped in one program",
    "epochs": "epochs (default: the paper's, 25 Reach / 200 Push, PickAndPlace)",
    "n_cycles": "cycles per epoch (default: from schedule)",
    "n_envs": "episodes per cycle, run as parallel envs",
    "n_batches": "minibatch updates per cycle",
    "batch_size": "minibatch size over all workers",
    "n_test_episodes": "deterministic test episodes per test round (paper: 80)",
    "test_every": "cycles between test rounds; must divide n_cycles (default: n_cycles)",
    "n_workers": "host devices used as workers (gradient-averaged)",
    "buffer_size": "replay capacity in transitions, all workers (paper: 4e6); then random overwrite",
    "clip_return_upper": "upper clip of the critic target, >= 0 (0: original; e.g. eta/(1-gamma))",
    "eta": "S-ICM clip on the intrinsic reward (default: paper's, 0.05 Reach / 0.8 others)",
    "per_beta_updates": "PER beta anneal horizon in updates (default: the run's length at start)",
    "stop_at_success": "stop when mean test success >= this, in (0, 1] (default: never)",
    "stop_patience": "consecutive test rounds stop_at_success must hold, >= 1",
}


class UsageError(ValueError):
    pass


def _field_types() -> dict[str, Any]:
    hints = typing.get_type_hints(TrainConfig)
    return {f.name: hints[f.name] for f in dataclasses.fields(TrainConfig)}


def _coerce(key: str, value: Any, kind: Any) -> Any:
    """Check and convert one parsed override to the field's type."""
    args = [a for a in typing.get_args(kind) if a is not type(None)]
    optional = type(None) in typing.get_args(kind)
    if value is None:
        if optional or kind is str:
            return None
        raise UsageError(f"{key} cannot be null")
    base = args[0] if optional and len(args) == 1 else kind
    origin = typing.get_origin(base)
    if origin is tuple:
        if not isinstance(value, (list, tuple)) or not all(
            isinstance(v, int) and not isinstance(v, bool) for v in value
        ):
            raise UsageError(f"{key} must be a list of integers like [256,256], got {value!r}")
        return tuple(value)
    if base is bool:
        if not isinstance(value, bool):
            raise UsageError(f"{key} must be true or false, got {value!r}")
        return value
    if base is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise UsageError(f"{key} must be an integer, got {value!r}")
        return value
    if base is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise UsageError(f"{key} must be a number, got {value!r}")
        return float(value)
    if base is str:
        return str(value)
    raise UsageError(f"cannot set {key} from the command line")


def parse(argv: list[str]) -> tuple[TrainConfig, dict[str, Any]]:
    """key=value overrides -> (resolved TrainConfig, run options). Raises UsageError
    naming the valid choices for anything it cannot accept."""
    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    for a in argv:
        if "=" not in a or a.startswith("="):
            raise UsageError(f"expected key=value, got {a!r} (see --help)")
    for a in argv:  # one at a time, so the message names the override that failed
        try:
            OmegaConf.from_dotlist([a])
        except Exception as e:  # OmegaConf's grammar errors, or YAML's for a value
            first = first_line(e)
            raise UsageError(
                f"cannot parse {a!r} ({first}); values are YAML: 3, 0.5, true, [256,256]"
            ) from None
    try:
        parsed = OmegaConf.to_container(OmegaConf.from_dotlist(argv))
    except OmegaConfBaseException as e:
        raise UsageError(f"cannot parse overrides: {e}") from None
    types = _field_types()
    valid = sorted([*types, *RUN_OPTIONS, *ALIASES])
    config_kw, options = {}, {k: v[1] for k, v in RUN_OPTIONS.items()}
    for raw_key, value in parsed.items():
        key = ALIASES.get(raw_key, raw_key)
        if key in RUN_OPTIONS:
            kind = RUN_OPTIONS[key][0]
            options[key] = _coerce(key, value, str | None if kind is str else kind)
        elif key in types:
            config_kw[key] = _coerce(key, value, types[key])
        else:
            close = difflib.get_close_matches(raw_key, valid, n=3)
            hint = f" (did you mean {', '.join(close)}?)" if close else ""
            raise UsageError(f"unknown option {raw_key!r}{hint}; valid options: {', '.join(valid)}")
    try:
        config = TrainConfig(**config_kw).resolve()
    except ValueError as e:
        raise UsageError(str(e)) from None
    if options["out_dir"] is None:
        seeds = f"x{config.seeds}" if config.seeds > 1 else ""
        options["out_dir"] = f"runs/{config.env}_{config.method}_seed{config.seed}{seeds}"
    if options["chunk_cycles"] < 1:
        raise UsageError("chunk_cycles must be >= 1")
    if options["keep_checkpoints"] < 1:
        raise UsageError("keep_checkpoints must be >= 1 (the last checkpoint is what resumes)")
    try:
        options["group"] = ProcessGroup.from_options(options)
    except ValueError as e:
        raise UsageError(str(e)) from None
    if options["group"].active and config.n_workers % max(options["group"].num_processes, 1):
        raise UsageError(
            f"n_workers={config.n_workers} must be a multiple of "
            f"num_processes={options['group'].num_processes} (each process owns its workers)"
        )
    return config, options


def help_text() -> str:
    lines = [__doc__.strip(), "", "Options (key=value):"]
    defaults = TrainConfig()
    for f in dataclasses.fields(TrainConfig):
        d = getattr(defaults, f.name)
        lines.append(f"  {f.name:<18} default {d!r:<22} {HELP.get(f.name, '')}".rstrip())
    lines.append("")
    for k, (_, d, h) in RUN_OPTIONS.items():
        lines.append(f"  {k:<18} default {d!r:<22} {h}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if any(a in ("-h", "--help") for a in argv):
        print(help_text())
        return 0
    try:
        config, options = parse(argv)
    except UsageError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    try:  # before JAX loads: a wrong out_dir is refused at once (the runner asks again)
        run_dir.check_before_start(options["out_dir"], config)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if options["group"].active:
        return _run_in_group(argv, config, options)
    return _run(argv, config, options)


def _train(config: TrainConfig, options: dict[str, Any]) -> None:
    from sicm_jax.runner import run

    run(
        config,
        options["out_dir"],
        quiet=options["quiet"],
        chunk_cycles=options["chunk_cycles"],
        export_policies=options["export"],
        keep_checkpoints=options["keep_checkpoints"],
        tensorboard=options["tensorboard"],
    )


def _expected_failure(e: BaseException) -> str | None:
    """The one-line message of a failure the user can fix, or None."""
    if isinstance(e, (CheckpointWriteError, ValueError)):  # e.g. an out_dir of another run
        return f"error: {e}"
    if isinstance(e, OSError):  # a write failed: disk full, quota, permissions
        return (
            f"error: {e.strerror or e} writing {e.filename or 'the run directory'}: fix it, "
            "then rerun the same command to resume"
        )
    return None


def _run(argv: list[str], config: TrainConfig, options: dict[str, Any]) -> int:
    try:
        _train(config, options)
    except RunInterrupted as e:
        return report_interrupt(e, ["python", "-m", "sicm_jax.run", *argv])
    except (CheckpointWriteError, ValueError, OSError) as e:
        print(_expected_failure(e), file=sys.stderr)
        if isinstance(e, CheckpointWriteError):
            # Exit now: orbax's writer threads, dying on their closed event loops, would
            # print tracebacks at a normal exit. Everything written so far is fsynced.
            sys.stderr.flush()
            os._exit(2)
        return 2
    return 0


def _run_in_group(argv: list[str], config: TrainConfig, options: dict[str, Any]) -> int:
    """One process of a multi-process run: join the group and run. Any failure is one
    line and an immediate exit: JAX's exit-time shutdown barrier would otherwise wait
    for, then abort on, a process that is gone."""
    from sicm_jax import distributed

    group = options["group"]
    who = group.process_id  # under SLURM known only once joined
    try:
        distributed.initialize(group)
        who = distributed.process_index()
        _train(config, options)
    except RunInterrupted as e:  # every process stopped at the same chunk
        return report_interrupt(e, ["python", "-m", "sicm_jax.run", *argv])
    except Exception as e:  # noqa: BLE001 - any failure ends this process of the group
        first = first_line(e)
        if isinstance(e, DistributedError) or distributed.lost_contact(e):
            message, code = (
                f"error: process {who} lost contact with the other processes "
                f"of this run ({first[:200]}); restart every process with the same command "
                "to resume from the last checkpoint",
                1,
            )
        else:
            message, code = _expected_failure(e) or f"error: {type(e).__name__}: {first}", 2
        print(message, file=sys.stderr)
        sys.stderr.flush()
        sys.stdout.flush()
        os._exit(code)
    return 0


if __name__ == "__main__":
    sys.exit(main())
