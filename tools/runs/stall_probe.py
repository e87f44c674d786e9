"""Host stalls measured independently of the loop: ``cyclictest`` (Debian's rt-tests) beside a real-time run.

The loop's own clock can say that it woke late, but not why: a FAULT after a 60 ms gap might be the firmware, or
the whole (shared, virtual) machine not running anything for 60 ms. ``cyclictest`` is the field's standard latency
probe: a thread at a real-time priority that sleeps to absolute 1 ms deadlines and records how late each wake-up
was. Run beside the loop at the loop's priority, a stall of the host shows in both; a stall of the firmware only
in the loop's.

:class:`StallProbe` starts it (``-m -p PRIO -i 1000 --spike=US -h US --histfile --json``, CLOCK_MONOTONIC, pinned
to a CPU of its own when the machine has more CPUs than the run uses), stops it with SIGINT, and reads back:

* its latency histogram (``cyclictest_hist.txt``, 1 us buckets up to ``hist_max_us``; its JSON in
  ``cyclictest.json``), its min / avg / max;
* every wake-up later than ``spike_us`` with its time (cyclictest's ``--spike`` records carry a CLOCK_MONOTONIC
  time stamp in us, the clock the loop's deadlines use), the largest first.

:func:`attribute_faults` then says, for a run's FAULT, whether a host stall longer than the ride-through coincided
with it: a recorded wake-up of latency L at time T stands for the host interval [T - L, T] in which the probe could
not run; it coincides with a FAULT at time F when F lies in [T - L - window, T + window] (window 10 ms).

Where cyclictest is missing (``bash tools/dev.sh rt-tests`` installs it as root) or refused, the probe says why
(``available: False``) and the run goes on without it.

No cyclictest outlives its run by more than a bound (it runs at SCHED_FIFO in a session of its own, waking at
1 kHz: a firmware killed with SIGKILL once left 8 of them behind, up to 53 min old), on every path:

* its own ``--duration`` (``-D``): the run's planned length plus :data:`DURATION_MARGIN_FRACTION` of it plus
  :data:`DURATION_MARGIN_S` (:func:`duration_bound_s`), so that even an orphan nobody signals ends by itself;
* the kernel's parent-death signal (SIGTERM, which cyclictest takes as Ctrl-C) through ``setpriv --pdeathsig``
  and a parent check (:func:`~mwomr.tools.runs.processes.dying_with_parent`), started from the main thread: a
  SIGKILLed starter takes its cyclictest with it within a fraction of a second. Where that cannot be had (no
  setpriv, or started off the main thread) one warning line says so and the duration bounds it alone.

A run of no planned length (``run_s`` None) gets no ``-D``: there the parent-death signal is the only bound, and
without it the probe does not start (``available: False``, saying why) rather than risk an orphan for good.
"""

from __future__ import annotations

import math
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional

from .processes import dying_with_parent, end_child

#: [ms] how far apart a host stall and a FAULT may be and still be called coincident.
COINCIDENCE_WINDOW_MS = 10.0
#: How many of the largest stalls the summary lists.
LARGEST = 10
#: [s] cyclictest's ``--duration`` beyond the run's planned length: the set-up between the probe's start and the
#: loop's first cycle (the nodes' first answers) and the telemetry written after its last, on a loaded machine.
DURATION_MARGIN_S = 60.0
#: ... plus this fraction of the planned length (a real-time run's wall time can exceed it: late cycles).
DURATION_MARGIN_FRACTION = 0.25

_SPIKE = re.compile(r"T:\s*(\d+)\s+Spike:\s*(\d+):\s*TS:\s*(\d+)")
_STAT = re.compile(r"#\s*(Min|Avg|Max) Latencies:\s*(\d+)")
_TOTAL = re.compile(r"#\s*Total:\s*(\d+)")
_OVERFLOWS = re.compile(r"#\s*Histogram Overflows:\s*(\d+)")


def cyclictest_path() -> Optional[str]:
    """The ``cyclictest`` executable, or None."""
    return shutil.which("cyclictest")


def duration_bound_s(run_s: float) -> int:
    """cyclictest's ``--duration`` [s, whole] for a run planned to last ``run_s`` [s]: ``run_s`` plus
    :data:`DURATION_MARGIN_FRACTION` of it plus :data:`DURATION_MARGIN_S`, rounded up."""
    if not (math.isfinite(run_s) and run_s > 0.0):
        raise ValueError(f"run_s {run_s!r}: must be a finite number of seconds > 0")
    return int(math.ceil(run_s * (1.0 + DURATION_MARGIN_FRACTION) + DURATION_MARGIN_S))


@dataclass
class StallProbe:
    """A running ``cyclictest`` and what it writes (:meth:`start`, then :meth:`stop`)."""

    out_dir: Path
    priority: int
    cpu: Optional[int]
    spike_us: int
    hist_max_us: int
    proc: Optional[subprocess.Popen[bytes]] = None
    why_not: Optional[str] = None  # set when the probe could not run
    argv: list[str] = field(default_factory=list)
    t_start_mono_s: float = 0.0
    duration_s: Optional[int] = None  # [s] cyclictest's own --duration (None: none, a run of no planned length)
    orphan_bound: str = ""  # what ends it if the run dies without stopping it (metrics: "orphan_bound")
    _stdout: Any = None

    @classmethod
    def start(cls, out_dir: Path, priority: int, spike_us: int = 1000, hist_max_us: int = 20000,
              run_cpus: int = 2, run_s: Optional[float] = None) -> "StallProbe":
        """Start cyclictest at SCHED_FIFO ``priority`` (the loop's), 1 ms interval, recording every wake-up later
        than ``spike_us`` [us] with its time. Pinned to the last CPU when there are more than ``run_cpus`` (the
        loop and the node process); otherwise unpinned, sharing the CPUs with the run. ``run_s`` [s]: the run's
        planned length, which bounds cyclictest's own (:func:`duration_bound_s`); None: no planned length (then
        only with the parent-death signal, see the module's doc)."""
        out_dir.mkdir(parents=True, exist_ok=True)
        ncpu = os.cpu_count() or 1
        cpu = ncpu - 1 if ncpu > run_cpus else None
        probe = cls(out_dir, int(priority), cpu, int(spike_us), int(hist_max_us))
        exe = cyclictest_path()
        if exe is None:
            probe.why_not = "cyclictest not found (Debian's rt-tests: bash tools/dev.sh rt-tests)"
            return probe
        argv = [exe, "-m", "-i", "1000", "-q", f"--spike={probe.spike_us}", "--spike-nodes=100000",
                f"-h{probe.hist_max_us}", f"--histfile={out_dir / 'cyclictest_hist.txt'}",
                f"--json={out_dir / 'cyclictest.json'}"]
        if run_s is not None:
            probe.duration_s = duration_bound_s(float(run_s))
            argv += ["-D", str(probe.duration_s)]
        if probe.priority > 0:
            argv += ["-p", str(probe.priority)]
        if cpu is not None:
            argv += ["-a", str(cpu)]
        probe.argv = argv
        guarded, why_unguarded = dying_with_parent(argv)
        if why_unguarded is not None:
            if probe.duration_s is None:
                probe.why_not = (f"a run of no planned length and no parent-death signal ({why_unguarded}): an "
                                 "orphaned cyclictest would run for good")
                return probe
            print(f"mwomr: warning: stall probe: {why_unguarded}: a cyclictest orphaned by a killed run ends by "
                  f"its --duration {probe.duration_s} s only", file=sys.stderr)
        bound = f"--duration {probe.duration_s} s" if probe.duration_s is not None else ""
        probe.orphan_bound = (f"{bound} only ({why_unguarded})" if why_unguarded is not None
                              else "parent-death signal" + (f" and {bound}" if bound else ""))
        probe._stdout = open(out_dir / "cyclictest.log", "w")
        probe.t_start_mono_s = time.monotonic()
        try:
            # A session of its own (a Ctrl-C at the terminal reaches the run, which stops it in order).
            probe.proc = subprocess.Popen(guarded, stdout=probe._stdout, stderr=subprocess.STDOUT,
                                          stdin=subprocess.DEVNULL, start_new_session=True)
        except OSError as exc:
            probe._stdout.close()
            probe.why_not = f"cyclictest did not start: {exc}"
        return probe

    def stop(self, timeout_s: float = 10.0) -> dict[str, Any]:
        """SIGINT (cyclictest then writes its histogram and JSON), wait, and return :func:`read_results`."""
        if self.proc is None:
            return {"available": False, "why": self.why_not}
        ended_before_stop = self.proc.poll() is not None  # by its --duration (the run outlasted the bound), or died
        try:
            end_child(self.proc, signal.SIGINT, timeout_s)
        finally:
            self._stdout.close()
        res = read_results(self.out_dir)
        res.update({"available": True, "argv": self.argv, "priority": self.priority, "cpu": self.cpu,
                    "exit_status": self.proc.returncode, "spike_us": self.spike_us,
                    "t_start_monotonic_s": self.t_start_mono_s, "duration_s": self.duration_s,
                    "orphan_bound": self.orphan_bound, "ended_before_stop": ended_before_stop})
        if self.proc.returncode not in (0, -signal.SIGINT) and not res.get("samples"):
            res["available"] = False
            res["why"] = f"cyclictest exited with status {self.proc.returncode}: " + (
                (self.out_dir / "cyclictest.log").read_text()[-300:].strip())
        return res


def read_results(out_dir: Path) -> dict[str, Any]:
    """cyclictest's summary from its files in ``out_dir``: samples, min / avg / max latency [us], histogram
    overflows, and the stalls it recorded (``stalls``: latency [us] and CLOCK_MONOTONIC time [s], largest first)."""
    log = (out_dir / "cyclictest.log").read_text() if (out_dir / "cyclictest.log").exists() else ""
    hist = (out_dir / "cyclictest_hist.txt").read_text() if (out_dir / "cyclictest_hist.txt").exists() else ""
    stalls = [{"latency_us": int(m.group(2)), "t_monotonic_s": int(m.group(3)) * 1e-6}
              for m in _SPIKE.finditer(log)]
    stalls.sort(key=lambda s: -s["latency_us"])
    stats = {name.lower(): int(v) for name, v in _STAT.findall(hist)}
    total = _TOTAL.search(hist)
    over = _OVERFLOWS.search(hist)
    return {"samples": int(total.group(1)) if total else 0, "min_us": stats.get("min"),
            "avg_us": stats.get("avg"), "max_us": stats.get("max"),
            "histogram_overflows": int(over.group(1)) if over else None,
            "stalls_recorded": len(stalls), "largest": stalls[:LARGEST], "_all_stalls": stalls,
            "files": [str(out_dir / n) for n in ("cyclictest_hist.txt", "cyclictest.json", "cyclictest.log")]}


def attribute_faults(probe: dict[str, Any], fault_t_monotonic_s: Optional[float], fault_reason: str,
                     ride_through_ms: float, window_ms: float = COINCIDENCE_WINDOW_MS) -> Optional[dict[str, Any]]:
    """For a FAULT at CLOCK_MONOTONIC time ``fault_t_monotonic_s``: whether a host stall (a cyclictest wake-up
    later than ``ride_through_ms``) coincided with it, within ``window_ms``. None without a FAULT or a probe."""
    if fault_t_monotonic_s is None or not probe.get("available"):
        return None
    w = window_ms * 1e-3
    hits = [s for s in probe.get("_all_stalls", [])
            if s["latency_us"] > ride_through_ms * 1e3
            and s["t_monotonic_s"] - s["latency_us"] * 1e-6 - w <= fault_t_monotonic_s <= s["t_monotonic_s"] + w]
    longest = max(hits, key=lambda s: s["latency_us"]) if hits else None
    near = [s for s in probe.get("_all_stalls", []) if abs(s["t_monotonic_s"] - fault_t_monotonic_s) <= 1.0]
    return {"fault_reason": fault_reason, "fault_t_monotonic_s": fault_t_monotonic_s,
            "ride_through_ms": ride_through_ms, "window_ms": window_ms, "host_stall": longest is not None,
            "stall": longest, "largest_stall_within_1_s": max(near, key=lambda s: s["latency_us"]) if near else None}


def public(probe: dict[str, Any]) -> dict[str, Any]:
    """The probe's summary for metrics.json (without the full list of recorded stalls, which is in its log)."""
    return {k: v for k, v in probe.items() if not k.startswith("_")}


def summary_line(probe: dict[str, Any], loop_max_us: Optional[float]) -> str:
    """One line for a run's summary: cyclictest's max beside the loop's, and the FAULT's attribution."""
    if not probe.get("available"):
        return f"  host stall probe: none ({probe.get('why')})"
    loop = "n/a" if loop_max_us is None else f"{loop_max_us:.0f} us"
    text = (f"  host stall probe (cyclictest, SCHED_FIFO {probe['priority']}): max {probe['max_us']} us over "
            f"{probe['samples']} wake-ups, {probe['stalls_recorded']} over {probe['spike_us']} us; loop's own "
            f"max wake-up lateness {loop}")
    att = probe.get("fault")
    if att is not None:
        if att["host_stall"]:
            s = att["stall"]
            text += (f"; the FAULT ({att['fault_reason']}) coincided with a host stall of {s['latency_us'] / 1e3:.1f}"
                     f" ms (> {att['ride_through_ms']:g} ms ride-through, within {att['window_ms']:g} ms)")
        else:
            near = att["largest_stall_within_1_s"]
            biggest = "none recorded" if near is None else f"at most {near['latency_us'] / 1e3:.1f} ms"
            text += (f"; NO host stall over the {att['ride_through_ms']:g} ms ride-through coincided with the FAULT "
                     f"({att['fault_reason']}; host stalls within 1 s: {biggest})")
    return text

