"""Ending a child process the runs started (the driver-node process, the stall probe's cyclictest)."""

from __future__ import annotations

import ctypes
import os
import signal
import subprocess
from typing import Callable

PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


def own_session_dying_with(parent_pid: int, sig: int = signal.SIGTERM) -> Callable[[], None]:
    """A ``preexec_fn``: the child gets a session of its own (a Ctrl-C at the terminal does not reach it) and
    ``sig`` from the kernel when its parent dies (``PR_SET_PDEATHSIG``), so a parent killed with SIGKILL leaves
    no child behind (a real-time cyclictest at 1 kHz, say). Where the parent ``parent_pid`` died before the
    request took, the child ends at once. Without prctl (not Linux) only the session is set."""
    def preexec() -> None:
        os.setsid()
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(PR_SET_PDEATHSIG, ctypes.c_ulong(sig), ctypes.c_ulong(0), ctypes.c_ulong(0),
                       ctypes.c_ulong(0))
        except (OSError, AttributeError):
            return
        if os.getppid() != parent_pid:
            os._exit(1)
    return preexec


def end_child(proc: subprocess.Popen[bytes], sig: int, grace_s: float) -> None:
    """Send ``sig`` to ``proc`` where it still runs and wait up to ``grace_s`` [s] for it to end; SIGKILL past
    that, and wait ``grace_s`` again (``proc.returncode`` is then set, negative for a signal)."""
    if proc.poll() is not None:
        return
    proc.send_signal(sig)
    try:
        proc.wait(grace_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(grace_s)
