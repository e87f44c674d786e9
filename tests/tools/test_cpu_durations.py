"""tools/cpu_durations.py: each test's CPU seconds, its waited-for subprocesses included, in the line format that
tools/slow_tests.py reads."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from mwomr.tools.slow_tests import durations

TESTS = '''
import subprocess, sys

def test_child(tmp_path):
    code = "import time\\nwhile time.process_time() < 0.3: pass\\nprint(time.process_time())"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    (tmp_path.parent.parent / "child_cpu.txt").write_text(out)

def test_nothing():
    pass
'''


def test_a_subprocess_cpu_is_counted_in_its_test(tmp_path: Path) -> None:
    (tmp_path / "test_probe.py").write_text(TESTS, encoding="utf-8")
    out = tmp_path / "cpu.txt"
    env = {**os.environ, "MWOMR_CPU_DURATIONS": str(out)}
    r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:randomly", "-p", "no:xdist", "-p",
                        "mwomr.tools.cpu_durations", "--basetemp", str(tmp_path / "bt"), "-c", os.devnull,
                        str(tmp_path / "test_probe.py")], capture_output=True, text=True, env=env, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    measured = durations(out.read_text(encoding="utf-8").splitlines())
    child_s = float((tmp_path / "child_cpu.txt").read_text())
    nodes = {n.rsplit("::", 1)[1]: d for n, d in measured.items()}
    assert set(nodes) == {"test_child", "test_nothing"}
    assert nodes["test_child"] >= child_s >= 0.3  # the child's own CPU, as it reported it, is in its test's
    assert nodes["test_nothing"] < child_s
