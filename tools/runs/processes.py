"""Ending a child process the runs started (the driver-node process, the stall probe's cyclictest)."""

from __future__ import annotations

import shutil
import subprocess

def dying_with_parent(argv: list[str], sig: str = "TERM") -> list[str]:
    """``argv`` prefixed so that the kernel sends the child ``sig`` when its parent dies (``PR_SET_PDEATHSIG``,
    through util-linux's ``setpriv --pdeathsig``, which then execs ``argv`` in the same process): a parent killed
    with SIGKILL leaves no child behind (a real-time cyclictest waking at 1 kHz, say). Where ``setpriv`` is
    missing, ``argv`` as it is. Done before the exec rather than in a ``preexec_fn``: Python code between fork and
    exec can deadlock in a process with threads (a test worker's), and did here (the child never ran cyclictest)."""
    setpriv = shutil.which("setpriv")
    return [setpriv, "--pdeathsig", sig, "--", *argv] if setpriv else list(argv)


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
