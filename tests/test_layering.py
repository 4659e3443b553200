"""The house rules on imports: envs never imports sicm_jax; sicm_jax.deploy never
imports JAX; the library core does not import the CLI."""

import ast
import os

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _imports(path):
    tree = ast.parse(open(path).read())
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            yield from (a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            yield node.module


def _modules(pkg):
    d = os.path.join(ROOT, pkg)
    for dirpath, _, files in os.walk(d):
        for f in files:
            if f.endswith(".py"):
                yield os.path.join(dirpath, f)


def test_envs_never_imports_sicm_jax():
    for path in _modules("envs"):
        assert not any(m.split(".")[0] == "sicm_jax" for m in _imports(path)), path


def test_deploy_imports_no_jax_flax_mujoco():
    banned = {"jax", "jaxlib", "flax", "mujoco", "optax", "orbax"}
    assert (
        not {m.split(".")[0] for m in _imports(os.path.join(ROOT, "sicm_jax", "deploy.py"))}
        & banned
    )


def test_core_does_not_import_the_cli():
    """The command lines (run, plot, and launch, which starts runs) sit on top."""
    cli = {"sicm_jax.run", "sicm_jax.plot", "sicm_jax.launch"}
    for path in _modules("sicm_jax"):
        if os.path.basename(path) in ("run.py", "plot.py", "launch.py"):
            continue
        assert not set(_imports(path)) & cli, path
