"""The host stall probe (tools/runs/stall_probe.py, issue 24): cyclictest beside a real-time run, its files read
back, and a FAULT attributed to a host stall only when one longer than the ride-through coincided with it."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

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
