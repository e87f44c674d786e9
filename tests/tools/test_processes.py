"""tools/runs/processes.py: a child started through dying_with_parent does not outlive a SIGKILLed parent."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time

import pytest

PARENT = """
import os, subprocess, sys, time
from mwomr.tools.runs.processes import dying_with_parent
argv = [sys.executable, "-c", "import time; time.sleep(60)"]
child = subprocess.Popen(dying_with_parent(argv) if sys.argv[1] == "guarded" else argv, start_new_session=True)
# setpriv asks for the signal and then execs: wait for the exec, or a SIGKILL before it would race the request
while b"time.sleep" not in open(f"/proc/{child.pid}/cmdline", "rb").read():
    time.sleep(0.01)
print(child.pid, os.getsid(child.pid), flush=True)
time.sleep(60)
"""


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie (already dead, waiting for init to reap it) counts as gone
    with open(f"/proc/{pid}/stat") as f:
        return f.read().rsplit(")", 1)[1].split()[0] != "Z"


@pytest.mark.skipif(shutil.which("setpriv") is None, reason="setpriv (util-linux) is not installed here")
@pytest.mark.parametrize("how", ["guarded", "unguarded"])
def test_a_child_dies_with_its_sigkilled_parent_only_when_guarded(how):
    parent = subprocess.Popen([sys.executable, "-c", PARENT, how], stdout=subprocess.PIPE, text=True)
    child_pid = -1
    try:
        child_pid, child_sid = (int(x) for x in parent.stdout.readline().split())
        assert child_sid == child_pid  # a session of its own either way
        parent.send_signal(signal.SIGKILL)
        parent.wait(10)
        t_end = time.monotonic() + (10.0 if how == "guarded" else 2.0)
        while _alive(child_pid) and time.monotonic() < t_end:
            time.sleep(0.05)
        assert _alive(child_pid) == (how == "unguarded")  # the unguarded child is the leak this closes
    finally:
        if child_pid > 0 and _alive(child_pid):
            os.kill(child_pid, signal.SIGKILL)
        if parent.poll() is None:
            parent.kill()
