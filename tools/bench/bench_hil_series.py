"""Consecutive real-time host-in-the-loop runs through the command users type, and the node-loss timing.

``series``: ``runs`` times ``mwomr hil --mode realtime --interface udp_multicast`` (hop limit 0, a fresh
interface-local group per run) for ``duration_s``, one after the other; per run the exit status, the final state,
the fraction of fresh cycles (both nodes' feedback in the cycle's read), the stall count (runs of stale cycles,
``events.stale_episodes``) and the longest stall (``events.longest_stale_periods`` x the period), and the longest
stall of the loop itself. The issue's criterion: every run STOPPED with at least 99 % fresh cycles.

``kill_firmware``: the firmware process (``mwomr hil --node external``) killed with SIGKILL mid-run; the time
from the kill to each node's WatchdogTimeout status [ms], against ``can.node_command_timeout_ms``.

``kill``: one real-time run in which the driver-node process is killed with SIGKILL at ``kill_at_s``; the time from
the kill to the firmware's first FAULT cycle on the loop's clock [ms], against the documented bound
(``safety.stale_ride_through_ms`` + 2 periods).

Benchmark figures, not a test: they depend on the machine and on what else runs on it.

``python -m mwomr.tools.bench.bench_hil_series [--runs 10] [--duration 30] [--kill]``
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any


def series(runs: int = 10, duration_s: float = 30.0, out: Path | None = None,
           config: Path | None = None) -> list[dict[str, Any]]:
    """``runs`` consecutive ``mwomr hil --mode realtime`` runs (with ``--config config``); one dict per run."""
    base = Path(tempfile.mkdtemp(prefix="mwomr-hil-series-")) if out is None else out
    rows = []
    for i in range(runs):
        d = base / f"run{i + 1}"
        t0 = time.perf_counter()
        proc = subprocess.run(
            [sys.executable, "-m", "mwomr.tools.cli", "hil", "--mode", "realtime", "--interface", "udp_multicast",
             "--scenario", "circle", "--duration", f"{duration_s:g}", "--out", str(d), "--no-plots",
             "--no-frame-log", *(["--config", str(config)] if config is not None else [])],
            capture_output=True, text=True, timeout=duration_s * 4 + 120)
        wall = time.perf_counter() - t0
        row: dict[str, Any] = {"run": i + 1, "exit_status": proc.returncode, "wall_s": wall}
        mpath = d / "ntsm" / "metrics.json"
        if mpath.exists():
            m = json.loads(mpath.read_text())
            period_ms = float(m["period_s"]) * 1e3
            ev = m["events"]
            row.update({
                "final_state": m["final_state"], "fault_reason": m["fault_reason"], "cycles": m["cycles"],
                "fresh_fraction": m["hal_stats"]["fresh_fraction"], "stale_cycles": ev["stale_cycles"],
                "stalls": ev["stale_episodes"], "longest_stall_ms": ev["longest_stale_periods"] * period_ms,
                "longest_loop_stall_ms": ev["longest_missed_periods"] * period_ms,
                "overruns": m["overruns"], "rtt_p99_us": (m["hal_stats"].get("round_trip_us") or {}).get("p99"),
                "fresh_fraction_loop": m.get("fresh_fraction"), "degraded": m.get("degraded"),
            })
            # cyclictest beside the run (tools/runs/stall_probe.py): its max beside the loop's, and the FAULT's
            # attribution to a host stall longer than the ride-through (within 10 ms), or not.
            sp = m.get("stall_probe") or {}
            att = sp.get("fault") or {}
            row.update({
                "cyclictest_max_us": sp.get("max_us") if sp.get("available") else None,
                "cyclictest_samples": sp.get("samples"),
                "cyclictest_largest": (sp.get("largest") or [])[:3],
                "loop_max_lateness_us": sp.get("loop_max_lateness_us"),
                "fault_host_stall": att.get("host_stall") if att else None,
                "fault_stall_ms": (att.get("stall") or {}).get("latency_us", 0) * 1e-3 if att else None,
            })
        else:
            row["stderr"] = proc.stderr.strip().splitlines()[-1:] if proc.stderr else []
        rows.append(row)
    return rows


def kill_node(kill_at_s: float = 5.0, duration_s: float = 15.0) -> dict[str, Any]:
    """One real-time run with the node process killed (SIGKILL) at ``kill_at_s``; the time to the firmware FAULT."""
    import numpy as np

    from ...firmware.rt.telemetry import COL
    from ...firmware.safety import State
    from ...hal.can.bus import BusSpec
    from ..runs.config import load_full_config
    from ..runs.hil import run_hil

    cfg = load_full_config(None)
    period = float(cfg.loop.period_s)
    box: dict[str, Any] = {}

    def started(node: Any) -> None:
        box["node"] = node

    def progress(k: int, n: int) -> None:
        node = box.get("node")
        if node is not None and "k" not in box and k * period >= kill_at_s:
            node.kill(signal.SIGKILL)
            box["k"] = k
            box["t_wall"] = time.monotonic()

    out = Path(tempfile.mkdtemp(prefix="mwomr-hil-kill-"))
    res = run_hil(cfg, "circle", "ntsm", mode="realtime", spec=BusSpec.from_config(cfg, interface="udp_multicast"),
                  duration_s=duration_s, out_dir=out, frame_log=False, progress=progress, on_node_started=started)
    tel = res.telemetry
    assert tel is not None
    k_kill = int(box["k"])
    faulted = np.flatnonzero(tel[:, COL["state"]] == int(State.FAULT))
    k_fault = int(faulted[0]) if len(faulted) else None
    bound_ms = float(cfg.safety.stale_ride_through_ms) + 2 * period * 1e3
    # The progress callback runs at drain points: the kill happens at most one drain interval after k_kill.
    return {"kill_cycle": k_kill, "fault_cycle": k_fault, "fault_reason": res.fault_reason,
            "kill_to_fault_ms": None if k_fault is None else (k_fault - k_kill) * period * 1e3,
            "documented_bound_ms": bound_ms, "final_state": res.final_state,
            "drain_interval_ms": float(cfg.telemetry.drain_period_ms)}


def kill_firmware(steady_frames: int = 200) -> dict[str, Any]:
    """One real-time run with an external node process and the firmware (``mwomr hil --node external``) killed
    with SIGKILL once both nodes have been ENABLED for ``steady_frames`` feedback frames; the wall-clock time from
    the kill to each node's WatchdogTimeout status on the bus [ms], against ``can.node_command_timeout_ms``."""
    from ...hal.can.protocol import CMD_IDS, FEEDBACK_IDS, STATUS_IDS, DriverFault, DriverState, FeedbackFlag
    from ...hal.can.protocol import FirmwareRx, Result
    from ...hal.can.bus import BusSpec
    from ..runs.config import load_full_config
    from ..runs.hil import NodeProcess, write_config_toml

    cfg = load_full_config(None)
    tmp = Path(tempfile.mkdtemp(prefix="mwomr-fw-kill-"))
    cfg_path = write_config_toml(cfg, tmp / "config.toml")
    spec = BusSpec.from_config(cfg, interface="udp_multicast")
    node = NodeProcess.start(spec, tmp / "node.log", mode="realtime", config_path=cfg_path,
                             rt_priority=max(0, int(cfg.realtime.priority) - 1))
    fw = None
    bus = spec.open(None)
    rx = FirmwareRx()
    enabled = [0, 0]
    trip_ms: list[float | None] = [None, None]
    t_kill = None
    try:
        node.wait_ready()
        fw = subprocess.Popen(
            [sys.executable, "-m", "mwomr.tools.cli", "hil", "--node", "external", "--mode", "realtime",
             *spec.cli_args(), "--scenario", "circle", "--duration", "60", "--out", str(tmp / "fw"),
             "--config", str(cfg_path), "--no-plots", "--no-frame-log"],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        t_end = time.monotonic() + 60.0
        while time.monotonic() < t_end and not all(v is not None for v in trip_ms):
            msg = bus.recv(0.05)
            if msg is None or msg.arbitration_id in CMD_IDS:
                continue
            if rx.decode(msg.arbitration_id, msg.data) != Result.OK:
                for fb in rx.feedback:
                    fb.e2e.reset()
                for st in rx.status:
                    st.e2e.reset()
                continue
            if msg.arbitration_id in FEEDBACK_IDS:
                n = FEEDBACK_IDS.index(msg.arbitration_id)
                enabled[n] = enabled[n] + 1 if rx.feedback[n].flags & FeedbackFlag.ENABLED else 0
            elif t_kill is not None:
                n = STATUS_IDS.index(msg.arbitration_id)
                st = rx.status[n]
                if st.state == DriverState.FAULT and st.fault == DriverFault.WATCHDOG_TIMEOUT and trip_ms[n] is None:
                    trip_ms[n] = (time.monotonic() - t_kill) * 1e3
            if t_kill is None and min(enabled) >= steady_frames:
                fw.kill()
                t_kill = time.monotonic()
    finally:
        bus.shutdown()
        if fw is not None:
            if fw.poll() is None:
                fw.kill()
            fw.wait(10)
        node.stop()
    return {"kill_to_watchdog_ms": trip_ms, "node_command_timeout_ms": float(cfg.can.node_command_timeout_ms),
            "period_ms": float(cfg.loop.period_s) * 1e3, "killed": t_kill is not None}


if __name__ == "__main__":  # pragma: no cover
    import argparse

    ap = argparse.ArgumentParser(prog="python -m mwomr.tools.bench.bench_hil_series",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=10)
    ap.add_argument("--duration", type=float, default=30.0, help="each run [s] (30)")
    ap.add_argument("--kill", action="store_true", help="the node-kill timing instead of the series")
    ap.add_argument("--kill-firmware", action="store_true", help="the firmware-kill timing instead of the series")
    ap.add_argument("--out", type=Path)
    ap.add_argument("--config", type=Path, help="a configuration file for the series' runs")
    a = ap.parse_args()
    if a.kill:
        print(json.dumps(kill_node(), indent=2))
    elif a.kill_firmware:
        print(json.dumps(kill_firmware(), indent=2))
    else:
        rs = series(a.runs, a.duration, a.out, a.config)
        for r in rs:
            if "fresh_fraction" in r:
                blame = "" if r.get("fault_host_stall") is None else (
                    f", FAULT {'WITH' if r['fault_host_stall'] else 'WITHOUT'} a coinciding host stall over the "
                    "ride-through" + (f" ({r['fault_stall_ms']:.1f} ms)" if r["fault_host_stall"] else ""))
                ct = "n/a" if r.get("cyclictest_max_us") is None else f"{r['cyclictest_max_us']} us"
                lm = "n/a" if r.get("loop_max_lateness_us") is None else f"{r['loop_max_lateness_us']:.0f} us"
                print(f"run {r['run']}: exit {r['exit_status']}, {r['final_state']} ({r['fault_reason']}), fresh "
                      f"{100 * r['fresh_fraction']:.3f} %, cyclictest max {ct}, loop max lateness {lm}, "
                      f"longest loop stall {r['longest_loop_stall_ms']:.0f} ms, stalls {r['stalls']}, longest "
                      f"stale {r['longest_stall_ms']:.0f} ms{blame}")
            else:
                print(f"run {r['run']}: exit {r['exit_status']}, no metrics.json: {r.get('stderr')}")
        ok = sum(1 for r in rs if r.get("final_state") == "STOPPED" and r.get("fresh_fraction", 0) >= 0.99)
        print(f"{ok} of {len(rs)} runs STOPPED with >= 99 % fresh cycles")
        print(json.dumps(rs, indent=2))
