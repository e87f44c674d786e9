"""The host stall probe (tools/runs/stall_probe.py, issue 24): cyclictest beside a real-time run, its files read
back, and a FAULT attributed to a host stall only when one longer than the ride-through coincided with it; no
cyclictest outlives a run SIGKILLed mid-way by more than a bound (the parent-death signal, else its --duration)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from mwomr.tools.runs import processes
from mwomr.tools.runs import stall_probe as sp


def _fake_files(d: Path) -> None:
    # What cyclictest 2.40 writes (-q --spike=1000 -h... --histfile=...): spike lines with a CLOCK_MONOTONIC stamp
    # in us, and the histogram file's summary.
    (d / "cyclictest.log").write_text(
        "T: 0 Spike:    1189: TS:   100500000\n"
        "T: 0 Spike:   61000: TS:   102061000\n"  # a 61 ms stall ending at 102.061 s
        "T: 0 Spike:    2500: TS:   103000000\nspikes = 3\n")
    (d / "cyclictest_hist.txt").write_text(
        "000000 000000\n000010 001500\n# Total: 000029990\n# Min Latencies: 00008\n# Avg Latencies: 00031\n"
        "# Max Latencies: 61000\n# Histogram Overflows: 00003\n")


def test_the_files_read_back_largest_stall_first(tmp_path):
    _fake_files(tmp_path)
    r = sp.read_results(tmp_path)
    assert (r["samples"], r["min_us"], r["avg_us"], r["max_us"], r["histogram_overflows"]) == (29990, 8, 31, 61000, 3)
    assert [s["latency_us"] for s in r["largest"]] == [61000, 2500, 1189]
    assert r["largest"][0]["t_monotonic_s"] == pytest.approx(102.061)


@pytest.mark.parametrize("fault_t,ride_ms,coincides", [
    (102.065, 50.0, True),    # 4 ms after the stall ended: within the 10 ms window
    (102.020, 50.0, True),    # inside the stall
    (101.995, 50.0, True),    # 5 ms before it began (102.000)
    (102.080, 50.0, False),   # 19 ms after it ended
    (102.065, 70.0, False),   # the stall (61 ms) is shorter than this ride-through
    (103.000, 1.0, True),     # a 2.5 ms stall over a 1 ms ride-through, at once
])
def test_a_fault_is_put_down_to_the_host_only_with_a_coinciding_stall_over_the_ride_through(
        tmp_path, fault_t, ride_ms, coincides):
    _fake_files(tmp_path)
    r = {**sp.read_results(tmp_path), "available": True}
    att = sp.attribute_faults(r, fault_t, "OVERRUN", ride_ms)
    assert att["host_stall"] is coincides and att["window_ms"] == sp.COINCIDENCE_WINDOW_MS
    assert (att["stall"] is not None) is coincides
    line = sp.summary_line({**sp.public(r), "priority": 80, "spike_us": 1000, "fault": att}, 82.0)
    assert ("coincided with a host stall" in line) is coincides and "loop's own max wake-up lateness 82 us" in line
    assert sp.attribute_faults(r, None, "NONE", ride_ms) is None  # no FAULT, nothing to attribute


def test_without_cyclictest_the_probe_says_why_and_the_run_goes_on(tmp_path, monkeypatch):
    monkeypatch.setattr(sp.shutil, "which", lambda _name: None)
    probe = sp.StallProbe.start(tmp_path, 80)
    r = probe.stop()
    assert r["available"] is False and "rt-tests" in r["why"]
    assert "none (" in sp.summary_line(r, None)


def test_cyclictest_runs_beside_and_stops_with_its_histogram(tmp_path):
    if sp.cyclictest_path() is None:
        pytest.skip("cyclictest (Debian's rt-tests) is not installed here: bash tools/dev.sh rt-tests")
    probe = sp.StallProbe.start(tmp_path, 0, spike_us=1000)  # priority 0: no SCHED_FIFO needed for this check
    time.sleep(2.0)  # at priority 0 on a loaded machine 0.5 s once gave cyclictest no sample (load 8, 2026-12-22)
    r = probe.stop()
    assert r["available"], r
    assert r["samples"] > 100 and r["max_us"] is not None and r["max_us"] >= r["min_us"]
    assert (tmp_path / "cyclictest_hist.txt").exists() and (tmp_path / "cyclictest.json").exists()
    assert probe.proc.poll() is not None  # stopped, not left running


# -- no cyclictest outlives its run (issue 24) -----------------------------------------------------------------------
#: [s] how soon after its starter's SIGKILL a guarded cyclictest must be gone (the kernel's signal and cyclictest's
#: own stop take ~0.01 s on a quiet machine; the rest is for a loaded one).
GONE_WITHIN_S = 5.0

HELPER = """
import sys, time
from pathlib import Path
from mwomr.tools.runs import processes, stall_probe as sp
out, prio, run_s, how = Path(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3]), sys.argv[4]
if how == "no-setpriv":
    processes._setpriv_with_pdeathsig = lambda: None
sp.DURATION_MARGIN_S, sp.DURATION_MARGIN_FRACTION = 0.0, 0.0  # -D = the run's length itself
probe = sp.StallProbe.start(out, prio, run_s=run_s)
print(probe.proc.pid, probe.duration_s, flush=True)
time.sleep(600)
"""


def _need_cyclictest(priority: int) -> None:
    if sp.cyclictest_path() is None:
        pytest.skip("cyclictest (Debian's rt-tests) is not installed here: bash tools/dev.sh rt-tests")
    # cyclictest sets a real-time policy even at priority 0: without a real-time runtime it exits at once
    if subprocess.run(["chrt", "-f", str(max(1, priority)), "true"], capture_output=True).returncode != 0:
        pytest.skip(f"SCHED_FIFO {max(1, priority)} is refused here (no root, or a CPU cgroup with "
                    "cpu.rt_runtime_us = 0): cyclictest cannot run")


def _alive(pid: int) -> bool:
    """Running (a zombie, dead and waiting to be reaped, counts as gone)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def _running_cyclictest(pid: int, timeout_s: float = 30.0) -> list[bytes]:
    """Wait until ``pid`` has exec'd cyclictest (past setpriv and the shell's parent check) and runs on; its argv."""
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        try:
            if os.readlink(f"/proc/{pid}/exe").endswith("cyclictest"):
                break
        except OSError:
            pass
        time.sleep(0.01)
    else:
        pytest.fail(f"pid {pid} did not become cyclictest within {timeout_s} s")
    time.sleep(0.3)
    assert _alive(pid), "cyclictest ended by itself: it did not run (see its log)"
    return open(f"/proc/{pid}/cmdline", "rb").read().split(b"\0")


def _gone_within(pid: int, bound_s: float) -> float:
    """Seconds until ``pid`` is gone; fails (and kills it) past ``bound_s``."""
    t0 = time.monotonic()
    while _alive(pid) and time.monotonic() - t0 < bound_s:
        time.sleep(0.01)
    if _alive(pid):
        os.kill(pid, signal.SIGKILL)
        pytest.fail(f"cyclictest {pid} outlived its SIGKILLed starter by more than {bound_s} s")
    return time.monotonic() - t0


def _start_helper(tmp_path: Path, priority: int, run_s: float, how: str) -> tuple[subprocess.Popen, int, int]:
    helper = subprocess.Popen([sys.executable, "-c", HELPER, str(tmp_path / "probe"), str(priority), str(run_s), how],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    line = helper.stdout.readline().split()
    assert len(line) == 2, helper.communicate(timeout=30)
    return helper, int(line[0]), int(line[1])


@pytest.mark.parametrize("priority", [80, 0])
def test_a_sigkilled_starter_takes_its_cyclictest_with_it(tmp_path, priority):
    _need_cyclictest(priority)
    helper, pid, duration_s = _start_helper(tmp_path, priority, 600.0, "guarded")
    try:
        argv = _running_cyclictest(pid)
        assert argv[argv.index(b"-D") + 1] == b"600" and duration_s == 600  # the run's length (margins zeroed here)
        helper.kill()
        helper.wait(10)
        took_s = _gone_within(pid, GONE_WITHIN_S)
    finally:
        if helper.poll() is None:
            helper.kill()
        if _alive(pid):
            os.kill(pid, signal.SIGKILL)
    assert took_s < GONE_WITHIN_S  # long before its --duration (600 s): the parent-death signal ended it
    assert "warning" not in helper.stderr.read()


def test_without_setpriv_one_warning_and_the_duration_alone_ends_an_orphan(tmp_path):
    _need_cyclictest(80)
    run_s = 5.0
    helper, pid, duration_s = _start_helper(tmp_path, 80, run_s, "no-setpriv")
    t_started = time.monotonic()
    try:
        _running_cyclictest(pid)
        helper.kill()
        helper.wait(10)
        time.sleep(0.3)
        assert _alive(pid), "nothing but its --duration should end this one (no death signal was asked for)"
        _gone_within(pid, duration_s - (time.monotonic() - t_started) + GONE_WITHIN_S)
    finally:
        if helper.poll() is None:
            helper.kill()
        if _alive(pid):
            os.kill(pid, signal.SIGKILL)
    warning = [ln for ln in helper.stderr.read().splitlines() if "warning" in ln]
    assert len(warning) == 1 and "setpriv" in warning[0] and f"--duration {duration_s} s only" in warning[0]


def test_started_off_the_main_thread_it_outlives_that_thread_and_is_bounded_by_its_duration(tmp_path, capsys):
    _need_cyclictest(0)
    box = []

    def start_and_wait_for_the_exec() -> None:
        box.append(sp.StallProbe.start(tmp_path, 0, run_s=30.0))
        _running_cyclictest(box[0].proc.pid)  # past any prctl: this thread's end would now signal a guarded child

    t = threading.Thread(target=start_and_wait_for_the_exec)
    t.start()
    t.join()
    probe = box[0]
    try:
        time.sleep(1.0)  # the thread that forked it has ended: a death signal tied to it would have fired by now
        assert probe.proc.poll() is None, "cyclictest ended with the thread that started it"
    finally:
        r = probe.stop()
    assert r["available"] and r["samples"] > 0 and r["ended_before_stop"] is False
    assert r["orphan_bound"].startswith(f"--duration {sp.duration_bound_s(30.0)} s only (started off the main")
    assert "main thread" in capsys.readouterr().err


def test_the_duration_bound_is_the_run_length_plus_the_stated_margin(tmp_path):
    assert (sp.DURATION_MARGIN_S, sp.DURATION_MARGIN_FRACTION) == (60.0, 0.25)
    assert sp.duration_bound_s(12.0) == 75 and sp.duration_bound_s(0.001) == 61  # 12 * 1.25 + 60; rounded up
    for bad in (0.0, -1.0, float("inf"), float("nan")):
        with pytest.raises(ValueError):
            sp.duration_bound_s(bad)
    _need_cyclictest(0)
    probe = sp.StallProbe.start(tmp_path, 0, run_s=12.0)
    try:
        argv = _running_cyclictest(probe.proc.pid)
    finally:
        probe.stop()
    assert argv[argv.index(b"-D") + 1] == b"75"
    assert probe.orphan_bound == "parent-death signal and --duration 75 s"


def test_a_run_of_no_planned_length_starts_no_unguarded_cyclictest(tmp_path, monkeypatch):
    monkeypatch.setattr(sp, "cyclictest_path", lambda: "/usr/bin/cyclictest")
    monkeypatch.setattr(sp, "dying_with_parent", lambda argv: (list(argv), "setpriv (util-linux) not found"))
    monkeypatch.setattr(sp.subprocess, "Popen", lambda *a, **k: pytest.fail("started an unbounded orphan-to-be"))
    probe = sp.StallProbe.start(tmp_path, 80, run_s=None)
    r = probe.stop()
    assert r["available"] is False and "would run for good" in r["why"] and "-D" not in probe.argv


@pytest.mark.parametrize("parent", ["this process", "another pid"])
def test_the_guard_runs_the_program_only_under_the_pid_that_started_it(tmp_path, parent):
    """The window before setpriv's prctl: a parent already gone (the child reparented) means no program at all."""
    if processes._setpriv_with_pdeathsig() is None:
        pytest.skip("setpriv (util-linux) with --pdeathsig is not installed here")
    marker = tmp_path / "ran"
    pid = None if parent == "this process" else os.getppid()  # a live pid that is not the child's parent
    argv, why = processes.dying_with_parent(["/bin/sh", "-c", f"touch {marker}"], parent_pid=pid)
    assert why is None and argv[:3] == [processes._setpriv_with_pdeathsig(), "--pdeathsig", "TERM"]
    status = subprocess.run(argv, timeout=30).returncode
    assert (status, marker.exists()) == ((0, True) if parent == "this process"
                                         else (processes.PARENT_GONE_STATUS, False))
