"""`mujoco.mjx`, imported without its "Failed to import warp" print: we only use the
JAX backend, so that line (printed when the optional GPU backend is absent) is noise."""

import contextlib
import io
import sys

_captured = io.StringIO()
with contextlib.redirect_stdout(_captured):
    from mujoco import mjx
for _line in _captured.getvalue().splitlines():
    if "import warp" not in _line and "import mujoco_warp" not in _line:
        print(_line, file=sys.stdout)

__all__ = ["mjx"]
