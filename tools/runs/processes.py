"""Ending a child process the runs started (the driver-node process, the stall probe's cyclictest)."""

from __future__ import annotations

import subprocess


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
