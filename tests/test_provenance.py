"""starts.jsonl (sicm_jax.provenance): what a run records about the machine, code and
packages at each start, checked against independent sources (tests/ddpg_golden.py's
CPU kind, the packages' own version strings, git), and its crash and resume behaviour.
The runner's use of it (a line per start and resume, none for a finished run) is
asserted on real CLI runs in tests/test_crash.py."""

from __future__ import annotations

import json
import os
import platform
import subprocess

import jax
import mujoco
import pytest
from ddpg_golden import cpu_kind

from sicm_jax import provenance

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _record(**cpu) -> dict:
    devices = [{"platform": "cpu", "kind": "cpu", "count": 1}]
    record = provenance.start_record(0, 0, devices, 1)
    record["cpu"] = {**record["cpu"], **cpu}
    return record


def test_the_record_says_what_this_machine_and_these_packages_are():
    record = _record()
    vendor, widest = cpu_kind().split(" ")
    assert record["cpu"]["vendor"] == vendor and record["cpu"]["cores"] == os.cpu_count()
    features = record["cpu"]["vector_features"]
    assert widest in features  # the golden file's key and this record agree on the CPU kind
    if widest != "avx512f":
        assert "avx512f" not in features
    assert record["packages"]["jax"] == jax.__version__
    assert record["packages"]["mujoco"] == mujoco.__version__
    assert record["python"] == platform.python_version()
    assert record["after_epoch"] == 0 and record["after_cycle"] == 0
    json.dumps(record)  # one JSON line


def test_the_record_names_the_checkout_commit_and_whether_it_is_modified():
    import sicm_jax

    code = provenance.code()
    package_root = os.path.dirname(os.path.dirname(os.path.abspath(sicm_jax.__file__)))
    if os.path.realpath(package_root) != os.path.realpath(ROOT):  # an installed copy
        assert set(code) == {"version"}, code
        return
    head = subprocess.run(
        ["git", "-C", ROOT, "log", "-1", "--format=%H"], capture_output=True, text=True
    )
    if head.returncode != 0:
        pytest.skip(f"{ROOT} is not a git checkout here: {head.stderr.strip()}")
    assert code["commit"] == head.stdout.strip()
    differs = (
        subprocess.run(
            ["git", "-C", ROOT, "diff", "--quiet", "HEAD", "--", "sicm_jax", "envs"]
        ).returncode
        != 0
    )
    assert code["modified"] == differs


def test_a_line_a_crash_cut_short_is_skipped_and_the_next_start_still_lands(tmp_path):
    out = str(tmp_path)
    first, second = _record(), {**_record(), "after_epoch": 3, "after_cycle": 2}
    provenance.append_start(out, first)
    with open(tmp_path / provenance.STARTS_FILE, "a") as f:
        f.write('{"time": "2026-')  # the process died mid-write
    provenance.append_start(out, second)
    assert provenance.read_starts(out) == [first, second]
    assert provenance.read_starts(str(tmp_path / "absent")) == []


def test_a_resume_on_another_cpu_kind_or_jax_is_noted_and_the_same_kind_is_not():
    here = _record()
    assert provenance.resume_note(None, here) is None
    assert provenance.resume_note(here, _record()) is None  # another time, same machine kind
    other = _record(vector_features=["avx", "avx2", "fma", "avx512f"])
    if other["cpu"]["vector_features"] == here["cpu"]["vector_features"]:
        other = _record(vector_features=["avx", "avx2", "fma"])
    note = provenance.resume_note(other, here)
    assert note and "CPU features" in note and "not bit-identical" in note
    older = {**here, "packages": {**here["packages"], "jax": "0.4.30"}}
    note = provenance.resume_note(older, here)
    assert note and "jax" in note and "CPU" not in note
