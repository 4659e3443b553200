"""Put this checkout first on sys.path, so a benchmark measures the code beside it.

A script's own folder (benchmarks/) is what Python puts first, so without this a
`pip install .` (not editable) would run the installed copy of sicm_jax and envs: an
older snapshot once the checkout changes, and one that has no experiments/ folder.
"""

from __future__ import annotations

import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if sys.path[:1] != [ROOT]:
    sys.path.insert(0, ROOT)
