"""A prelude for `python -c` subprocesses that makes importing the heavy libraries an
ImportError: what shows that a path (deployment, option checking) never loads them."""

import os

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
HEAVY = ("jax", "jaxlib", "flax", "mujoco", "optax", "orbax")


def prelude(blocked: tuple[str, ...] = HEAVY) -> str:
    """Code that makes importing any of `blocked` (top-level packages) an ImportError."""
    return (
        "import sys\n"
        "class Block:\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        f"        if name.split('.')[0] in {blocked!r}:\n"
        "            raise ImportError('blocked: ' + name)\n"
        "sys.meta_path.insert(0, Block())\n"
    )


PRELUDE = prelude()


def blocked_argv(target: str, argv: list[str], blocked: tuple[str, ...] = HEAVY) -> list[str]:
    """[python, -c, code] that runs `python -m target *argv` (or `python target *argv` for
    a .py path, with its folder on sys.path as a script has) where importing `blocked`
    fails."""
    import sys

    if target.endswith(".py"):
        run = (
            f"sys.path.insert(0, {os.path.dirname(target)!r})\n"
            f"runpy.run_path({target!r}, run_name='__main__')\n"
        )
    else:
        run = f"runpy.run_module({target!r}, run_name='__main__')\n"
    code = prelude(blocked) + f"import runpy\nsys.argv = [{target!r}, *{list(argv)!r}]\n" + run
    return [sys.executable, "-c", code]


def run_blocked(target: str, argv: list[str], blocked: tuple[str, ...] = HEAVY, cwd: str = ROOT):
    """`blocked_argv(target, argv, blocked)` run in a subprocess in `cwd`."""
    import subprocess

    return subprocess.run(
        blocked_argv(target, argv, blocked), cwd=cwd, capture_output=True, text=True, timeout=120
    )
