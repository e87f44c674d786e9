"""Host-in-the-loop across OS processes over python-can's udp_multicast (hop limit 0, an interface-local IPv6
group of each run's own): the firmware in one process, the driver nodes and the plant in another. The kill and
stop tests also run over socketcan/vcan0 where AF_CAN works (in CI: the QEMU guest of tools/guest/run.py)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mwomr.firmware.safety import periods_in
from mwomr.hal.can.bus import BusSpec
from mwomr.hal.can.log_reader import read_frames_log as log_frames  # the one frames.log reader
from mwomr.hal.can.protocol import (
    CMD_IDS,
    FEEDBACK_IDS,
    STATUS_IDS,
    CommandMode,
    DriverFault,
    DriverState,
    FeedbackFlag,
    FirmwareRx,
    Result,
)
from mwomr.tools.runs.config import load_full_config
from mwomr.tools.runs.hil import NodeProcess, run_hil, write_config_toml
from mwomr.tools.runs.runner import run_case
from mwomr.tools.runs.sim_node import read_events
from socketcan_env import IN_GUEST, WALL_SCALE, require_socketcan

CFG = load_full_config(None)


def udp_spec(cfg=CFG):
    spec = BusSpec.from_config(cfg, interface="udp_multicast")
    assert spec.hop_limit == 0 and spec.channel.startswith("ff01:")  # nothing leaves this machine
    return spec


def bus_spec(bus: str, cfg=CFG) -> BusSpec:
    """The bus of a parametrised test: this run's own udp_multicast group, or vcan0 (skipped without AF_CAN)."""
    if bus == "socketcan":
        require_socketcan("vcan0")
        return BusSpec.from_config(cfg, interface="socketcan", channel="vcan0")
    return udp_spec(cfg)


BUSES = ("udp_multicast", "socketcan")


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


@pytest.mark.slow
def test_lockstep_case2_across_processes_matches_loopback(tmp_path):
    """Case 2, NTSM, the full 15 s: two OS processes over udp_multicast in lockstep reproduce the loopback run with
    the same seed (required: within 5 %; the lockstep design makes it exact), and the frame log holds every
    cycle's frames."""
    seed = 7
    # Lockstep results do not depend on the wall clock, but its liveness bounds do: on a loaded machine a
    # feedback frame can take longer than the 200 ms default, which is then a stale cycle and a different (still
    # safe) run. Widen the bounds, as the guest does under emulation (tools/guest/tcg-bounds.toml).
    bounds_ms = 5000.0 * WALL_SCALE
    cfg = CFG.replace({"can": {"lockstep_timeout_ms": bounds_ms, "lockstep_watchdog_ms": bounds_ms}})
    lb = run_case(cfg, "circle", "ntsm", hal="loopback", seed=seed)
    t0 = time.perf_counter()
    hil = run_hil(cfg, "circle", "ntsm", mode="lockstep", spec=udp_spec(cfg), seed=seed, out_dir=tmp_path)
    wall = time.perf_counter() - t0
    m, ml = hil.metrics, lb.metrics
    assert m["final_state"] == "STOPPED" and ml["final_state"] == "STOPPED"
    # First what would explain a difference: a late feedback frame (stale), or a foreign frame on the bus.
    assert m["hal_stats"]["stale_reads"] == 0, "a feedback frame came later than can.lockstep_timeout_ms"
    assert m["hal_stats"]["rejected"] == 0, m["hal_stats"]
    for block in ("steady_state_rms", "peak"):
        for axis in ("x_m", "y_m", "psi_rad"):
            assert m[block][axis] == pytest.approx(ml[block][axis], rel=0.05), (block, axis)
            assert m[block][axis] == ml[block][axis]  # bit for bit, in fact
    assert m["hal_stats"]["stale_reads"] == 0 and m["hal_stats"]["rejected"] == 0
    # Every cycle's frames are in the log: one command pair sent and one feedback pair received per cycle (plus
    # configure's pair and the four of the controlled stop: finish()'s zero duty, deactivate()'s zero duty and
    # DISABLE, close()'s DISABLE), and a status pair every 10 cycles.
    n = m["cycles"]
    assert n == 15000
    frames = log_frames(tmp_path / "frames.log")
    count = {}
    for ident, direction in ((f.arbitration_id, f.direction) for f in frames):
        count[(ident, direction)] = count.get((ident, direction), 0) + 1
    assert count[(CMD_IDS[0], "T")] == count[(CMD_IDS[1], "T")] == n + 1 + 4
    assert count[(FEEDBACK_IDS[0], "R")] == count[(FEEDBACK_IDS[1], "R")] == n
    # (status also goes out every 10 ms of wall-clock time while no pair comes: before the run, and in a stall)
    assert min(count[(STATUS_IDS[0], "R")], count[(STATUS_IDS[1], "R")]) >= n // 10 - 2
    assert m["frame_log"]["frames"] == len(frames)
    # The node process saw the same: one plant period per cycle, every command accepted.
    node = m["node"]["stats"]
    assert node["periods"] == n + 2  # the loop's n cycles and the two zero-duty pairs sent while still ENABLED
    assert all(nd["commands_rejected"] == 0 and nd["watchdog_trips"] == 0 for nd in node["nodes"])
    assert m["node_exit_status"] == 0
    assert (tmp_path / "telemetry.csv").exists() and (tmp_path / "metrics.json").exists()
    print(f"lockstep 15 s Case 2 over udp_multicast: {wall:.1f} s wall")


@pytest.mark.slow
def test_lockstep_ekf_over_udp_multicast_equals_loopback_with_the_frames_resolution():
    """Case 2, NTSM, localization.mode = ekf, 5 s: the fixes travel the bus as the beacon node's BCN_Fix frames
    from the node process to the CAN HAL. The run equals, bit for bit, the loopback run with the same seed whose
    fixes pass through the frame's codec (1 mm, 0.1 deg, age at 1 ms: host_sim/can_beacon.py
    frame_quantised_loopback); against the plain loopback run the difference is what that resolution costs, bounded
    here (measured 0.40 mm on the dead-reckoned pose, 0.41 mm on the EKF's, 0.57 mrad on the heading)."""
    import numpy as np

    from mwomr.firmware.rt.telemetry import COL
    from mwomr.host_sim.can_beacon import frame_quantised_loopback
    from mwomr.tools.runs.config import wire_beacons

    seed, dur = 7, 5.0
    bounds_ms = 5000.0 * WALL_SCALE  # as in the dead-reckoning test above: wall-clock liveness only
    cfg = wire_beacons(CFG.replace({"localization": {"mode": "ekf"},
                                    "can": {"lockstep_timeout_ms": bounds_ms, "lockstep_watchdog_ms": bounds_ms}}))
    assert cfg.beacons.enabled and cfg.can.beacon_frame
    hil = run_hil(cfg, "circle", "ntsm", mode="lockstep", spec=udp_spec(cfg), seed=seed, duration_s=dur)
    quantised = run_case(cfg, "circle", "ntsm", hal="loopback", seed=seed, duration_s=dur,
                         hal_factory=frame_quantised_loopback)
    plain = run_case(cfg, "circle", "ntsm", hal="loopback", seed=seed, duration_s=dur)
    m = hil.metrics
    assert m["final_state"] == quantised.metrics["final_state"] == plain.metrics["final_state"] == "STOPPED"
    assert m["hal_stats"]["stale_reads"] == 0 and m["hal_stats"]["rejected"] == 0, m["hal_stats"]
    fixes = m["hal_stats"]["beacon"]
    # ~8 Hz from 0.15 s on (the system's latency): every frame passed its E2E check and reached the EKF
    assert fixes["results"]["OK"] == fixes["delivered"] >= 30 and sum(fixes["results"].values()) == fixes["delivered"]
    assert m["node"]["stats"]["beacon"]["sent"] == fixes["delivered"]
    a, q, p = hil.telemetry, quantised.telemetry, plain.telemetry
    assert a.shape == q.shape == p.shape
    # the firmware's whole view (the CAN HAL sees no true pose) is the quantised loopback's, column by column
    seen = [c for c in COL if not c.startswith("true_")]
    for col in seen:
        np.testing.assert_array_equal(a[:, COL[col]], q[:, COL[col]], err_msg=col)
    for block in ("steady_state_rms", "peak"):
        assert m[block] == quantised.metrics[block]
    # and the plain loopback run: what 1 mm / 0.1 deg / 1 ms cost, within a millimetre and a milliradian
    for col, bound in (("x_m", 1e-3), ("y_m", 1e-3), ("est_x_m", 1e-3), ("est_y_m", 1e-3), ("psi_rad", 1e-3),
                       ("est_psi_rad", 1e-3)):
        diff = float(np.max(np.abs(a[:, COL[col]] - p[:, COL[col]])))
        assert 0.0 < diff <= bound, (col, diff)


@pytest.mark.parametrize("bus", BUSES)
def test_killing_the_node_process_faults_the_firmware_with_zero_duty(tmp_path, bus):
    # (wall-clock bounds, widened under emulation; the fault bound below is in cycles. In the guest the feedback
    # wait is 1 s: under TCG on a loaded host 500 ms was too short for the node process's first frames, and the
    # firmware safe-stopped on STALE_FEEDBACK at cycle 51, before the kill. After the kill each of the bound's
    # cycles waits that long, hence not more.)
    cfg = CFG.replace({"can": {"lockstep_timeout_ms": 1000.0 if IN_GUEST else 50.0,
                               "lockstep_watchdog_ms": float(CFG.can.lockstep_watchdog_ms) * WALL_SCALE}})
    killed = {}
    box = {}

    def progress(k, n):
        node = box.get("node")
        if node is not None and k >= 512 and "at" not in killed:
            node.kill(signal.SIGKILL)
            killed["at"] = k

    def started(node):
        box["node"] = node

    res = run_hil(cfg, "circle", "ntsm", mode="lockstep", spec=bus_spec(bus, cfg), duration_s=0.8, out_dir=tmp_path,
                  progress=progress, on_node_started=started)
    k_kill = killed["at"]
    tel = res.telemetry
    state = tel[:, 25]
    faulted = [k for k in range(len(state)) if state[k] == 4]  # State.FAULT
    assert faulted, "the firmware never went to FAULT"
    k_fault = faulted[0]
    if IN_GUEST and k_fault < k_kill and res.metrics["fault_reason"] == "STALE_FEEDBACK":
        # The emulated machine, not the firmware: every feedback frame of the ride-through came later than the
        # 1 s wait before the node was killed. Outside the guest this is a failure like any other.
        pytest.skip(f"the emulated guest was too slow for its 1 s feedback wait: STALE_FEEDBACK at cycle {k_fault} "
                    f"before the kill at {k_kill} ({res.metrics['hal_stats']['stale_reads']} stale reads)")
    # The documented bound (README, Faults and safe stop): the ride-through in periods, +1 for the frame in
    # flight, +1 to fault.
    bound = periods_in(cfg.safety.stale_ride_through_ms, cfg.loop.period_s) + 2
    assert k_kill <= k_fault <= k_kill + bound, (k_kill, k_fault)
    assert res.metrics["final_state"] == "FAULT" and res.metrics["fault_reason"] == "STALE_FEEDBACK"
    assert (tel[k_fault:, 17:21] == 0.0).all()  # zero duty from the fault on
    # ... and on the wire: every command frame sent after the fault carries zero duty.
    cmds = [f for f in log_frames(tmp_path / "frames.log") if f.arbitration_id in CMD_IDS and f.direction == "T"]
    after = cmds[2 * (k_fault + 1):]  # configure's pair, then one pair per cycle
    assert after and all(f.data[2:6] == bytes(4) for f in after)
    assert res.metrics["node_exit_status"] == -signal.SIGKILL
    # The node process ran with the firmware's own configuration, in-memory overrides included.
    assert load_full_config(tmp_path / "config.toml").as_dict() == cfg.as_dict()


STEADY_FRAMES = 10  # feedback frames in a row with ENABLED, per node, before the listener kills the firmware


def _listen_for_watchdog(spec, deadline_s, enabled_first=True, kill=None):
    """Watch the bus: wait until both nodes have reported ENABLED in their last ``STEADY_FRAMES`` feedback
    frames, call ``kill()``, then wait for both nodes' status to say FAULT / WatchdogTimeout. Returns (killed,
    fault_status_by_node, feedback_fault_flags).

    Both at once, not each at some point: had one node's watchdog tripped before the kill, the firmware would
    have disabled the other node, and a disabled node has no watchdog to trip."""
    bus = spec.open(None)
    rx = FirmwareRx()
    enabled = [0, 0]
    watchdog = [False, False]
    fb_fault = [False, False]
    killed = False
    t_end = time.monotonic() + deadline_s
    try:
        while time.monotonic() < t_end and not all(watchdog):
            msg = bus.recv(0.05)
            if msg is None or msg.arbitration_id in CMD_IDS:
                continue
            if rx.decode(msg.arbitration_id, msg.data) != Result.OK:
                if msg.arbitration_id in FEEDBACK_IDS or msg.arbitration_id in STATUS_IDS:
                    # a gap in the stream (the listener was late): take the next frame as a new start
                    for r in (*rx.feedback, *rx.status):
                        r.e2e.reset()
                continue
            if msg.arbitration_id in FEEDBACK_IDS:
                n = FEEDBACK_IDS.index(msg.arbitration_id)
                flags = rx.feedback[n].flags
                enabled[n] = enabled[n] + 1 if flags & FeedbackFlag.ENABLED else 0
                if killed and flags & FeedbackFlag.FAULT:
                    fb_fault[n] = True
            elif killed:
                n = STATUS_IDS.index(msg.arbitration_id)
                st = rx.status[n]
                if st.state == DriverState.FAULT and st.fault == DriverFault.WATCHDOG_TIMEOUT:
                    watchdog[n] = True
            if not killed and min(enabled) >= STEADY_FRAMES:
                kill()
                killed = True
    finally:
        bus.shutdown()
    return killed, watchdog, fb_fault


@pytest.mark.parametrize("bus", BUSES)
@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_killing_the_firmware_process_trips_the_node_watchdog(tmp_path, mode, bus):
    if mode == "realtime" and IN_GUEST:
        # Not gating in the emulated guest: under QEMU's TCG one firmware cycle takes 20-40 ms against a 1 ms
        # period, so a real-time run there measures the emulator's speed (4 of 4 quiet fresh-clone CI runs: the
        # firmware safe-stopped before the nodes were both enabled), not the firmware. The real-time kill runs on
        # the host over udp_multicast; in the guest, vcan0's part of it (the kernel's socket path) runs lockstep.
        pytest.skip("real time under TCG emulation is the emulator's speed, not the firmware's: the real-time "
                    "kill runs on the host over udp_multicast, and lockstep over vcan0 here")
    # The real-time watchdog is can.node_command_timeout_ms (100 ms: host stalls of a few ms ride through);
    # the lockstep nodes trip on can.lockstep_watchdog_ms of wall-clock silence. In real time the firmware's own
    # ride-throughs are wall-clock bounds too: in the emulated guest (a cycle takes 20-40 ms under TCG) they are
    # widened with the node's, keeping their order (the firmware gives up before the nodes do), or the firmware
    # safe-stops on OVERRUN before the nodes were ever enabled and there is no running firmware to kill.
    cfg = CFG.replace({
        "can": {"node_command_timeout_ms": float(CFG.can.node_command_timeout_ms) * WALL_SCALE,
                "lockstep_watchdog_ms": float(CFG.can.lockstep_watchdog_ms) * WALL_SCALE},
        "safety": {"overrun_ride_through_ms": float(CFG.safety.overrun_ride_through_ms) * WALL_SCALE,
                   "stale_ride_through_ms": float(CFG.safety.stale_ride_through_ms) * WALL_SCALE}})
    cfg_path = write_config_toml(cfg, tmp_path / "config.toml")
    spec = bus_spec(bus, cfg)
    # In real time the node stands in for driver hardware with CPUs of its own: SCHED_FIFO just below the loop's
    # priority, as `mwomr hil` gives the node it spawns (refused without CAP_SYS_NICE: then the normal scheduler).
    # At the normal priority a loaded host starves it and the firmware safe-stops on stale feedback before the nodes
    # were both enabled (CI on a fresh clone at a load of 15, 2026-12-22).
    node_prio = max(0, int(cfg.realtime.priority) - 1) if mode == "realtime" else 0
    node = NodeProcess.start(spec, tmp_path / "node.log", mode=mode, config_path=cfg_path, rt_priority=node_prio)
    fw = None
    try:
        node.wait_ready()
        fw = subprocess.Popen(
            [sys.executable, "-m", "mwomr.tools.cli", "hil", "--node", "external", "--mode", mode,
             *spec.cli_args(), "--scenario", "circle", "--duration", "60", "--out", str(tmp_path / "fw"),
             "--config", str(cfg_path), "--no-plots", "--no-frame-log"],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        killed, watchdog, fb_fault = _listen_for_watchdog(spec, 30.0 * WALL_SCALE, kill=lambda: fw.kill())
        assert killed, f"the nodes were never both ENABLED for {STEADY_FRAMES} frames: the firmware did not start"
        assert all(watchdog), "no WatchdogTimeout status from both nodes after the firmware died"
        if mode == "lockstep":
            assert all(fb_fault)  # lockstep nodes send one feedback frame with the FAULT flag as they trip
    finally:
        if fw is not None and fw.poll() is None:
            fw.kill()
        if fw is not None:
            fw.wait(10)
        node.stop()
        left = _end_leftover_cyclictest(tmp_path)  # a safety net: the product's own bounds should leave none
    assert not left, f"cyclictest(s) {left} outlived the SIGKILLed firmware by more than {ORPHAN_GONE_S} s"
    events = read_events(tmp_path / "node.log")
    trips = [e for e in events if e.get("event") == "state" and e["fault"] == "WATCHDOG_TIMEOUT"]
    assert {e["node"] for e in trips} == {0, 1}
    stats = [e for e in events if e.get("event") == "exit"][-1]["stats"]
    assert stats["duty_seen"] == [0.0, 0.0, 0.0, 0.0]  # the watchdog zeroed every duty
    assert all(n["state"] == "FAULT" and n["watchdog_trips"] >= 1 for n in stats["nodes"])


#: [s] how soon after the SIGKILL of the run that started them its node process and its cyclictest must be gone
#: (0.01 s measured on 2026-12-22 at a load of 8: the kernel's parent-death signal; the rest is for a loaded host).
ORPHAN_GONE_S = 5.0


def _cyclictests_writing_into(folder) -> list[int]:
    found = []
    for proc_dir in Path("/proc").glob("[0-9]*"):
        try:
            cmd = (proc_dir / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if cmd and cmd[0].endswith(b"cyclictest") and any(str(folder).encode() in a for a in cmd):
            found.append(int(proc_dir.name))
    return found


def _end_leftover_cyclictest(folder) -> list[int]:
    """The cyclictests writing into ``folder`` still running :data:`ORPHAN_GONE_S` after a run's SIGKILL, SIGKILLed
    here so that none loads the machine for good (SCHED_FIFO, waking at 1 kHz); the test then fails on them."""
    _wait_for(lambda: not _cyclictests_writing_into(folder), ORPHAN_GONE_S)
    left = _cyclictests_writing_into(folder)
    for pid in left:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    return left


def _gone(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] == "Z"  # a zombie is dead, waiting to be reaped
    except FileNotFoundError:
        return True


def _node_ready_pid(node_log: Path) -> int | None:
    ready = [e for e in read_events(node_log) if e.get("event") == "ready"] if node_log.exists() else []
    return int(ready[0]["pid"]) if ready else None


def test_a_sigkilled_hil_leaves_neither_its_node_process_nor_its_cyclictest(tmp_path):
    """`mwomr hil --node spawn --mode realtime` killed with SIGKILL mid-run: the node it spawned (its own
    PR_SET_PDEATHSIG and --parent-pid poll) and the stall probe's cyclictest (setpriv --pdeathsig) end within
    ORPHAN_GONE_S; the cyclictest was given a --duration from the run's length (60 s: 60 * 1.25 + 60 = 135 s)."""
    from mwomr.tools.runs import stall_probe as sp

    if sp.cyclictest_path() is None:
        pytest.skip("cyclictest (Debian's rt-tests) is not installed here: bash tools/dev.sh rt-tests")
    if subprocess.run(["chrt", "-f", "80", "true"], capture_output=True).returncode != 0:
        pytest.skip("SCHED_FIFO 80 is refused here (no root, or cpu.rt_runtime_us = 0): cyclictest cannot run")
    spec = udp_spec()
    out = tmp_path / "run"
    hil = subprocess.Popen(
        [sys.executable, "-m", "mwomr.tools.cli", "hil", "--mode", "realtime", *spec.cli_args(), "--scenario",
         "circle", "--duration", "60", "--out", str(out), "--no-plots", "--no-frame-log"],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        assert _wait_for(lambda: _node_ready_pid(out / "ntsm" / "node.log") and _cyclictests_writing_into(out),
                         60.0 * WALL_SCALE), "the run never had its node ready and its cyclictest running"
        node_pid, (ct_pid,) = _node_ready_pid(out / "ntsm" / "node.log"), _cyclictests_writing_into(out)
        cmd = Path(f"/proc/{ct_pid}/cmdline").read_bytes().split(b"\0")
        assert cmd[cmd.index(b"-D") + 1] == str(sp.duration_bound_s(60.0)).encode() == b"135"
        assert hil.poll() is None, hil.stderr.read()
        hil.kill()
        hil.wait(10)
        assert _wait_for(lambda: _gone(node_pid), ORPHAN_GONE_S), "the node process outlived the SIGKILLed hil"
    finally:
        if hil.poll() is None:
            hil.kill()
            hil.wait(10)
        left = _end_leftover_cyclictest(out)
    assert not left, f"cyclictest(s) {left} outlived the SIGKILLed hil by more than {ORPHAN_GONE_S} s"


def _wait_for(pred, timeout_s):
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if pred():
            return True
        time.sleep(0.05)
    return False


def _default_sigint() -> None:
    """The child's SIGINT at its default: a shell runs background jobs (``cmd &``, as a CI launcher may) with
    SIGINT ignored, and Python keeps an ignored SIGINT ignored, so the signal this test sends would do nothing."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@pytest.mark.parametrize("bus", BUSES)
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_hil_stops_cleanly_on_a_signal(tmp_path, sig, bus):
    spec = bus_spec(bus)
    proc = subprocess.Popen(
        [sys.executable, "-m", "mwomr.tools.cli", "hil", *spec.cli_args(), "--scenario", "circle",
         "--duration", "120", "--out", str(tmp_path), "--no-plots"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=_default_sigint)
    node_log = tmp_path / "ntsm" / "node.log"

    def enabled():
        return any(e.get("event") == "state" and e.get("state") == "ENABLED" for e in read_events(node_log))

    try:
        assert _wait_for(enabled, 30.0 * WALL_SCALE), "the run never started"
        time.sleep(0.3 * WALL_SCALE)
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=30 * WALL_SCALE)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 128 + int(sig), err  # EXIT_CODES.md: 130 SIGINT, 143 SIGTERM
    assert "interrupted" in err
    m = json.loads((tmp_path / "ntsm" / "metrics.json").read_text())
    assert m["interrupted"] == signal.Signals(sig).name and m["final_state"] == "STOPPED"
    assert m["telemetry_rows"] + m["telemetry_dropped"] == m["cycles"] > 0
    with open(tmp_path / "ntsm" / "telemetry.csv") as f:
        assert sum(1 for _ in f) - 1 == m["telemetry_rows"]
    events = read_events(node_log)
    ready = [e for e in events if e.get("event") == "ready"][0]
    assert not alive(ready["pid"])  # no orphan node process
    assert [e for e in events if e.get("event") == "exit"][-1]["why"] == "SIGTERM"
    # The last command pairs on the wire: zero duty, then DISABLE.
    cmds = [f for f in log_frames(tmp_path / "ntsm" / "frames.log") if f.arbitration_id in CMD_IDS]
    assert len(cmds) > 100
    last = cmds[-2:]
    assert all(f.data[2:6] == bytes(4) for f in cmds[-6:])
    assert all((f.data[1] >> 4) & 3 == CommandMode.DISABLE for f in last)


def test_hil_command_writes_what_run_writes_plus_the_frame_log(tmp_path):
    spec = udp_spec()
    proc = subprocess.run(
        [sys.executable, "-m", "mwomr.tools.cli", "hil", *spec.cli_args(), "--scenario", "lateral",
         "--controller", "ntsm,csm", "--duration", "0.3", "--out", str(tmp_path), "--json"],
        capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    metrics = json.loads(proc.stdout)
    assert set(metrics) == {"ntsm", "csm"}
    for name in ("ntsm", "csm"):
        d = tmp_path / name
        for f in ("telemetry.csv", "metrics.json", "frames.log", "node.log"):
            assert (d / f).exists(), f
        m = json.loads((d / "metrics.json").read_text())
        assert m["hal"] == "can" and m["cycles"] == 300 and m["final_state"] == "STOPPED"
        assert m["hal_stats"]["stale_reads"] == 0
        assert m["frame_log"]["frames"] > 4 * 300
        events = read_events(d / "node.log")
        assert not alive([e for e in events if e.get("event") == "ready"][0]["pid"])
    assert sorted(p.name for p in tmp_path.glob("*.png"))


def test_sim_node_refuses_the_virtual_interface():
    proc = subprocess.run([sys.executable, "-m", "mwomr.tools.cli", "sim-node", "--interface", "virtual"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "one process" in proc.stderr


@pytest.mark.parametrize("code, said", [("import time; time.sleep(60)", "was not ready within 0.5 s (stopped)"),
                                        ("raise SystemExit(3)", "exited with status 3 before it was ready")])
def test_a_node_that_never_gets_ready_is_told_apart_from_one_that_died(tmp_path, code, said):
    """A node still starting at the deadline is stopped (SIGTERM, then SIGKILL): the error says it was not ready
    in time, not that it "exited with status -9" as if it had died by itself (what a slow guest showed)."""
    from mwomr.hal.can.bus import BusSpec
    from mwomr.tools.runs.hil import HilError, NodeProcess

    log_path = tmp_path / "node.log"
    log_file = open(log_path, "w")
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=log_file, stderr=subprocess.STDOUT)
    node = NodeProcess(proc, log_path, BusSpec.from_config(CFG, interface="udp_multicast"), log_file)
    if "SystemExit" in code:
        proc.wait(30)
    with pytest.raises(HilError) as exc:
        node.wait_ready(timeout_s=0.5)
    assert said in str(exc.value)
    assert not node.alive()


@pytest.mark.parametrize("value, said", [("0.5", "was not ready within 0.5 s (stopped)"),
                                         ("soon", "MWOMR_NODE_READY_TIMEOUT_S='soon': must be a number of seconds > 0"),
                                         ("-3", "must be a number of seconds > 0")])
def test_the_node_ready_limit_comes_from_the_environment(tmp_path, monkeypatch, value, said):
    """tools/guest/hil_check.py widens the 120 s for emulated runs through MWOMR_NODE_READY_TIMEOUT_S; a bad
    value is one line."""
    from mwomr.hal.can.bus import BusSpec
    from mwomr.tools.runs.hil import HilError, NodeProcess

    monkeypatch.setenv("MWOMR_NODE_READY_TIMEOUT_S", value)
    log_path = tmp_path / "node.log"
    log_file = open(log_path, "w")
    proc = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"], stdout=log_file,
                            stderr=subprocess.STDOUT)
    node = NodeProcess(proc, log_path, BusSpec.from_config(CFG, interface="udp_multicast"), log_file)
    try:
        with pytest.raises(HilError) as exc:
            node.wait_ready()
        assert said in str(exc.value)
    finally:
        node.stop()
