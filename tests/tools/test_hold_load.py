"""tools/hold_load.py: runs the command under load, returns its status, logs, refuses bad input."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from mwomr.tools.hold_load import loops_needed

ROOT = Path(__file__).resolve().parents[2]
TOOL = ROOT / "tools" / "hold_load.py"


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, str(TOOL), *args], capture_output=True, text=True, timeout=60)


def test_returns_the_commands_status_and_logs_busy_loops(tmp_path: Path) -> None:
    log = tmp_path / "load.csv"
    r = _run("--load", "2", "--period-s", "0.5", "--log", str(log), "--", sys.executable, "-c",
             "import time, sys; time.sleep(1.6); sys.exit(3)")
    assert r.returncode == 3, r.stderr
    rows = log.read_text().splitlines()
    assert rows[0] == "time_s,load1,busy_loops"
    assert len(rows) >= 3
    assert all(int(row.split(",")[2]) >= 0 and float(row.split(",")[1]) >= 0 for row in rows[1:])
    assert "1-min load average median" in r.stderr
    # With nothing else runnable, it starts busy loops to make up the load; where other work already holds the
    # load at 2 or more (a shared machine), starting none is right, and this part cannot be checked here.
    loops = max(int(row.split(",")[2]) for row in rows[1:])
    others = min(float(row.split(",")[1]) for row in rows[1:])
    if loops == 0 and others >= 1.5:
        pytest.skip(f"the machine's own load ({others:.1f}) already holds --load 2: no busy loops were needed")
    assert loops >= 1


def test_loops_make_up_the_difference_and_never_go_negative() -> None:
    assert loops_needed(8, 0) == 8
    assert loops_needed(8, 2.4) == 6
    assert loops_needed(8, 5.6) == 2
    assert loops_needed(8, 8) == 0
    assert loops_needed(8, 13.9) == 0


def test_bad_input_one_line_exit_2() -> None:
    for args in (["--load", "0"], ["--load", "nan"], ["--period-s", "0.1"]):
        r = _run(*args, "--", "true")
        assert r.returncode == 2, args
        assert "is outside" in r.stderr.strip().splitlines()[-1], r.stderr
