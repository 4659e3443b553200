"""A prelude for `python -c` subprocesses that makes importing the heavy libraries an
ImportError: what shows that a path (deployment, option checking) never loads them."""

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
