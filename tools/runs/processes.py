"""Starting and ending a child process the runs started (the driver-node process, the stall probe's cyclictest).

:func:`dying_with_parent` puts a program behind util-linux's ``setpriv --pdeathsig`` and a one-line ``/bin/sh``
check, so that the kernel ends it when the process that started it dies, SIGKILL included:

* ``setpriv`` asks for the signal (``PR_SET_PDEATHSIG``) and execs; no Python runs between the fork and the exec
  (a ``preexec_fn`` can deadlock in a process with threads).
* The signal comes only if the parent dies *after* that request. A parent SIGKILLed between the fork and setpriv's
  prctl (a window of a millisecond or more on a loaded machine: docs/reliability.md, the stall probe) would leave
  the child with no signal to come. The shell step closes that window: after the request it compares its parent
  (``$PPID``) with the pid that started it and exits 125 instead of running the program when they differ (the
  child was reparented: the parent is gone).
* The kernel sends the signal when the *thread* that forked the child exits, not the process: from a thread other
  than the main one the child would be ended when that thread ends, mid-run. There, and where setpriv (or its
  ``--pdeathsig``) is missing, the program runs unguarded and :func:`dying_with_parent` says why; the caller bounds
  it some other way (the stall probe: cyclictest's own ``--duration``).
"""

from __future__ import annotations

import functools
import os
import shutil
import subprocess
import threading
from typing import Optional

#: The exit status of the guard when the parent was gone before the death signal was in place.
PARENT_GONE_STATUS = 125
#: ``sh -c`` script: run "$@" (after the pid) only when the parent is still the pid that started it.
_GUARD_SH = f'[ "$PPID" = "$1" ] || exit {PARENT_GONE_STATUS}; shift; exec "$@"'


@functools.lru_cache(maxsize=1)
def _setpriv_with_pdeathsig() -> Optional[str]:
    """setpriv's path where it has ``--pdeathsig`` (util-linux 2.33 on), else None (asked once per process)."""
    setpriv = shutil.which("setpriv")
    if setpriv is None or not os.path.exists("/bin/sh"):
        return None
    try:
        ok = subprocess.run([setpriv, "--pdeathsig", "TERM", "--", "/bin/sh", "-c", "exit 0"],
                            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            timeout=10).returncode == 0
    except (OSError, subprocess.TimeoutExpired):
        ok = False
    return setpriv if ok else None


def dying_with_parent(argv: list[str], sig: str = "TERM",
                      parent_pid: Optional[int] = None) -> tuple[list[str], Optional[str]]:
    """``(argv guarded, None)``: ``argv`` behind ``setpriv --pdeathsig sig`` and the shell's parent check, so that
    the child gets ``sig`` when ``parent_pid`` (default: this process, which must start it) dies, or does not run
    at all when it has died already. ``(argv, why)`` unguarded where that cannot be had (``why`` says why: no
    setpriv with --pdeathsig, or not the main thread)."""
    if threading.current_thread() is not threading.main_thread():
        return list(argv), ("started off the main thread (the kernel's parent-death signal follows the thread "
                            "that forked)")
    setpriv = _setpriv_with_pdeathsig()
    if setpriv is None:
        return list(argv), "setpriv (util-linux) with --pdeathsig not found"
    pid = os.getpid() if parent_pid is None else int(parent_pid)
    return [setpriv, "--pdeathsig", sig, "--", "/bin/sh", "-c", _GUARD_SH, "sh", str(pid), *argv], None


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
