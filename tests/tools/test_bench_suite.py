"""tools/bench/suite.py's text report: every section once and in order, FAULT said at the head and the foot, and
the lines a missing section prints instead. The input is a `mwomr bench --quick --json` result of this machine
(tests/tools/bench_quick_result.json, floats rounded; its (i) section replaced by a skip)."""

from __future__ import annotations

import copy
import json
from pathlib import Path
from typing import Any

from mwomr.tools.bench.suite import format_text

RESULT = Path(__file__).with_name("bench_quick_result.json")
SECTIONS = ("(a) ", "(b) ", "SecOC MAC work", "(c) ", "(d) ", "(e) ", "(f) ", "(g) ", "(h) ", "(i) ")


def _result() -> dict[str, Any]:
    res: dict[str, Any] = json.loads(RESULT.read_text(encoding="utf-8"))
    return res


def _starts(text: str) -> list[int]:
    lines = text.splitlines()
    return [next(i for i, ln in enumerate(lines) if ln.startswith(s)) for s in SECTIONS]


def test_every_section_once_in_order_with_its_figures() -> None:
    res = _result()
    text = format_text(res)
    starts = _starts(text)
    assert starts == sorted(starts)
    for s in SECTIONS:
        assert sum(ln.startswith(s) for ln in text.splitlines()) == 1, s
    law = res["law"]["ntsm"]
    assert f"  {'ntsm':<22}{law['median_us']:>10.2f}" in text
    assert f"{res['law']['ratio']['naive_over_ntsm']:.1f} x" in text
    assert text.splitlines()[0].endswith("(QUICK: few samples, figures indicative only)")
    assert text.splitlines()[-1] == f"{res['wall_s']:.0f} s in all"
    assert "FAULT" not in text.replace("FAULT)", "")  # no part faulted in this run
    for r in res["realtime_loop"]:
        assert f"{r['rate_hz']:>6.0f}Hz host stall probe" in text


def test_a_fault_is_said_at_the_head_and_at_the_foot() -> None:
    res = _result()
    res["faults"] = ["(c) real-time loop at 1000 Hz: FAULT (STALE_FEEDBACK at 1.2 s)"]
    lines = format_text(res).splitlines()
    assert lines[1].startswith("note: the real-time sections")  # the scheduling notice comes first
    assert lines[2].startswith("FAULT: these parts' closed loop ended in FAULT") and res["faults"][0] in lines[2]
    assert lines[-2] == "FAULT in: " + res["faults"][0]


def test_missing_sections_say_why_or_are_left_out() -> None:
    res = copy.deepcopy(_result())
    res.update(secoc=None, world=None, localization=None, realtime_loop=[], sleep_comparison=[],
               hil={"available": False, "reason": "no udp_multicast here"}, nifpga_io={"skipped": "no libNiFpga"})
    text = format_text(res)
    assert "(e) host-in-the-loop round trip: not available: no udp_multicast here" in text
    assert "(h) nifpga register I/O: not measured: no libNiFpga" in text
    assert "(i) ARMv7 instructions per cycle: not counted: no armhf root (the fixture)" in text
    for gone in ("SecOC MAC work", "(f) ", "(g) ", "real-time settings:", "sleep strategies"):
        assert gone not in text, gone
