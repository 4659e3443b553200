"""`pip install .` (a wheel, not only an editable install) ships the scene XMLs."""

import os
import subprocess
import sys
import zipfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_wheel_contains_packages_and_scene_xmls(tmp_path):
    res = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", ROOT, "--no-deps", "-q", "-w", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert res.returncode == 0, res.stderr
    wheel = next(p for p in os.listdir(tmp_path) if p.endswith(".whl"))
    names = set(zipfile.ZipFile(tmp_path / wheel).namelist())
    for xml in ("gripper", "reach", "push", "pick_and_place"):
        assert f"envs/xmls/{xml}.xml" in names
    for mod in (
        "envs/base.py",
        "sicm_jax/train.py",
        "sicm_jax/deploy.py",
        "sicm_jax/examples/robot_loop.py",
    ):
        assert mod in names
