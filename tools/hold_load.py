"""Hold this machine at a load average, to measure ``.ci/run`` (or anything else) on a loaded machine.

    python tools/hold_load.py --load 8 --log build/load.csv -- bash .ci/run

Runs the command while busy-loop processes top the machine's runnable tasks up to ``--load``. Each busy loop runs
at nice 0 in a session of its own, as another user's work would: with the scheduler's autogroups on, the CPU is
shared between sessions first, so loops in the command's own session would load it less than the figure says.
Every ``--period-s`` it counts the runnable tasks that are not its own (``/proc/loadavg``'s fourth field, averaged
over the period) and starts or stops busy loops to make up the difference. It logs
the 1-minute load average and the number of busy loops to ``--log`` (CSV, one row per period), prints the load's
median and range at the end, and exits with the command's status. Without a command it holds the load until
interrupted.
"""

from __future__ import annotations

import argparse
import csv
import multiprocessing as mp
import os
import signal
import statistics
import subprocess
import sys
import time
from pathlib import Path


def _spin() -> None:  # pragma: no cover - a busy loop, killed by its parent
    os.setsid()
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    while True:
        pass


def _runnable() -> int:
    """Runnable tasks now (``/proc/loadavg``'s fourth field counts the reader itself: minus one)."""
    field = Path("/proc/loadavg").read_text().split()[3]
    return int(field.split("/")[0]) - 1


def loops_needed(target: float, others: float) -> int:
    """Busy loops that bring ``others`` runnable tasks (the period's mean) up to the ``target`` load."""
    return max(0, round(target - others))


def _load1() -> float:
    return float(Path("/proc/loadavg").read_text().split()[0])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--load", type=float, default=8.0, help="the load average to hold (runnable tasks; default 8)")
    p.add_argument("--period-s", type=float, default=5.0, help="seconds between adjustments (default 5)")
    p.add_argument("--log", type=Path, default=None, help="CSV of time_s, load1, busy_loops (default: none)")
    p.add_argument("command", nargs=argparse.REMAINDER, help="-- then the command to run under the load")
    a = p.parse_args(argv)
    cmd = a.command[1:] if a.command[:1] == ["--"] else a.command
    if not 0 < a.load <= 256:
        p.error(f"--load {a.load} is outside (0, 256]")
    if not 0.5 <= a.period_s <= 600:
        p.error(f"--period-s {a.period_s} is outside [0.5, 600] s")
    if a.log is not None:
        a.log.parent.mkdir(parents=True, exist_ok=True)
    spinners: list[mp.process.BaseProcess] = []
    ctx = mp.get_context("fork")
    out = open(a.log, "w", newline="") if a.log is not None else None  # before the command: a bad path starts nothing
    got: list[int] = []

    def _stop(signum: int, _frame: object) -> None:  # SIGTERM as Ctrl-C: the busy loops must not outlive this
        got.append(signum)
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, _stop)
    child = subprocess.Popen(cmd) if cmd else None
    loads: list[float] = []
    t0 = time.monotonic()
    writer = csv.writer(out) if out is not None else None
    if writer is not None:
        writer.writerow(["time_s", "load1", "busy_loops"])
    try:
        while child is None or child.poll() is None:
            samples = []
            end = time.monotonic() + a.period_s
            while time.monotonic() < end and (child is None or child.poll() is None):
                samples.append(_runnable() - len(spinners))
                time.sleep(0.25)
            others = statistics.mean(samples) if samples else 0.0
            want = loops_needed(a.load, others)
            while len(spinners) < want:
                s = ctx.Process(target=_spin, daemon=True)
                s.start()
                spinners.append(s)
            while len(spinners) > want:
                spinners.pop().kill()
            loads.append(_load1())
            if writer is not None and out is not None:
                writer.writerow([f"{time.monotonic() - t0:.0f}", f"{loads[-1]:.2f}", len(spinners)])
                out.flush()
    except KeyboardInterrupt:
        if child is not None:
            child.send_signal(got[0] if got else signal.SIGINT)
            child.wait()
    finally:
        for spinner in spinners:
            spinner.kill()
        if out is not None:
            out.close()
    if loads:
        q = statistics.quantiles(loads, n=10) if len(loads) > 1 else [loads[0]] * 9
        print(f"hold_load: 1-min load average median {statistics.median(loads):.1f} (p10 {q[0]:.1f}, p90 {q[-1]:.1f},"
              f" max {max(loads):.1f}) over {time.monotonic() - t0:.0f} s", file=sys.stderr)
    rc = child.returncode if child is not None else 0
    return 128 - rc if rc < 0 else rc  # a command ended by signal N: 128 + N, as a shell gives


if __name__ == "__main__":
    sys.exit(main())
