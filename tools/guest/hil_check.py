"""A lockstep ``mwomr hil`` over socketcan/vcan0, checked against the loopback run and against the bus itself.

Run inside the guest of ``tools/guest/run.py`` (or on any host with vcan0 up)::

    python3 tools/guest/run.py -- .venv/bin/python tools/guest/hil_check.py --duration 3

What it does, in order:

1. starts ``candump -L vcan0`` (can-utils) and waits until a probe frame (ID 0x7FE, outside the protocol) shows
   up in its capture, so the capture provably covers the whole run;
2. runs ``mwomr hil --interface socketcan --channel vcan0 --scenario circle`` (Case 2, NTSM, lockstep) for
   ``--duration`` seconds with ``--seed``, then a second probe, then stops candump;
3. runs ``mwomr run --hal loopback`` with the same seed and duration;
4. decodes every captured frame with the project's DBC (cantools) and counts them by ID;
5. checks, and prints each check with its figures:

   * the HIL run stopped normally, with no stale cycle, no rejected frame and no send error;
   * its steady-state RMS error per axis is within 5 % of the loopback run's (the lockstep design makes them
     equal: that is printed too);
   * candump's count of each command ID equals the command pairs the firmware says it sent and the commands
     each node says it accepted; of each feedback and status ID, what that node says it sent;
   * every frame the firmware logged as received is in the capture with the same ID, data and kernel timestamp
     (socketcan stamps a frame once, in the kernel, for every socket that receives it), and every frame of the
     feedback and status IDs captured while the firmware listened reached it.

With ``--secoc`` the same run is made on the authenticated CAN FD protocol (``can.secoc = true``, a key file
generated for the check in a private temporary folder; vcan0 at MTU 72, as ``tools/guest/run.py`` sets it): the
capture is decoded with the FD DBC (``mwomr_fd.dbc``), the sync exchange's IDs join the counted ones, and every
captured frame and every frame of the firmware's ``frames.log`` has its MAC verified with the keys
(:func:`mwomr.hal.can.secoc.logcheck.verify_frames`): every check must say OK. The loopback run is the same one
(the secured protocol carries the same quantised duties and counts, so the vcan0 run must still equal it).

The lockstep wall-clock bounds (``can.lockstep_timeout_ms``, ``can.lockstep_watchdog_ms``) are widened to 30 s
in the run's configuration (``tools/guest/tcg-bounds.toml``, for both runs): under QEMU's TCG a cycle takes 20 to
40 ms and the default 250 ms node watchdog
tripped on a stall (at period 709 of a 3 s run). They bound waits on the wall clock only; the simulated time,
and so the comparison, is unchanged, and the check still requires zero stale cycles.

Exit status 0 when every check passes, 1 when one fails, 2 when it cannot run (no AF_CAN, no candump).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path
from typing import Any

PROBE_ID = 0x7FE
CANDUMP_RCVBUF = 16 << 20  # [bytes]
REL_TOL = 0.05
#: socketcan's timestamps are nanoseconds; candump prints microseconds and python-can's logger rounds a float.
TS_TOL_S = 2e-6

PROJECT_DIR = Path(__file__).resolve().parents[2]
#: The lockstep wall-clock bounds widened for TCG (30 s each); see the module docstring.
TCG_BOUNDS = Path(__file__).resolve().parent / "tcg-bounds.toml"


def read_candump(path: Path) -> list[tuple[float, int, bytes, str]]:
    """``(t) channel ID#DATA [R|T]`` lines, and CAN FD's ``ID##FDATA`` (``F`` the flags nibble, then the data), as
    (t [s], ID, data, direction or "")."""
    out = []
    for line in path.read_text().splitlines():
        parts = line.split()
        if len(parts) < 3 or "#" not in parts[2]:
            continue
        if "##" in parts[2]:
            ident, rest = parts[2].split("##", 1)
            data = rest[1:]  # rest[0]: the FD flags nibble (BRS, ESI)
        else:
            ident, data = parts[2].split("#", 1)
        flag = parts[3] if len(parts) > 3 else ""
        out.append((float(parts[0].strip("()")), int(ident, 16), bytes.fromhex(data), flag))
    return out


def secoc_config(folder: Path) -> tuple[Path, Path]:
    """A key file in ``folder`` (with its epoch store) and a configuration of the TCG bounds with SecOC on."""
    from mwomr.hal.can.secoc import generate_key_file

    keys = generate_key_file(folder / "keys.toml")
    cfg = folder / "secoc.toml"
    cfg.write_text(TCG_BOUNDS.read_text() + f'secoc = true\nkey_file = "{keys}"\n')
    return keys, cfg


class Checks:
    """Named pass/fail lines; ``ok`` is False once one failed."""

    def __init__(self) -> None:
        self.ok = True
        self.lines: list[str] = []

    def __call__(self, passed: bool, text: str) -> None:
        self.ok &= bool(passed)
        line = f"{'PASS' if passed else 'FAIL'}  {text}"
        self.lines.append(line)
        print(line, flush=True)


def _wait_for_probe(path: Path, data: bytes, timeout_s: float) -> bool:
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if path.exists() and any(i == PROBE_ID and d == data for _, i, d, _ in read_candump(path)):
            return True
        time.sleep(0.1)
    return False


def _cli(args: list[str], timeout_s: float, ok: tuple[int, ...] = (0,)) -> dict[str, Any]:
    """Run ``mwomr ARGS --json`` with this Python; its metrics when its status is in ``ok``, or SystemExit with its
    stderr."""
    t0 = time.monotonic()
    # The node process's start is bounded by the run's own limit, not by mwomr hil's 120 s: under TCG at a host
    # load factor of 10 a secured node took longer than that to start (2026-12-22).
    env = {**os.environ, "MWOMR_NODE_READY_TIMEOUT_S": os.environ.get("MWOMR_NODE_READY_TIMEOUT_S", f"{timeout_s:g}")}
    proc = subprocess.run([sys.executable, "-m", "mwomr.tools.cli", *args, "--json"], capture_output=True,
                          text=True, timeout=timeout_s, env=env)
    if proc.returncode not in ok:
        print(proc.stderr, file=sys.stderr)
        raise SystemExit(f"hil_check: mwomr {' '.join(args)} failed with status {proc.returncode}")
    print(f"      mwomr {args[0]}: {time.monotonic() - t0:.1f} s wall", flush=True)
    metrics: dict[str, Any] = json.loads(proc.stdout)
    return metrics


def _parse(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="tools/guest/hil_check.py", description=(__doc__ or "").split("\n")[0])
    p.add_argument("--duration", type=float, default=3.0, metavar="S", help="simulated run time [s] (default 3)")
    p.add_argument("--seed", type=int, default=7, help="plant seed (default 7)")
    p.add_argument("--channel", default="vcan0", help="socketcan netdev (default vcan0)")
    p.add_argument("--out", type=Path, default=PROJECT_DIR / "build" / "guest" / "hil", help="output folder")
    p.add_argument("--timeout", type=float, default=900.0, metavar="S", help="limit for each run [s] (default 900)")
    p.add_argument("--secoc", action="store_true",
                   help="the authenticated CAN FD protocol (can.secoc = true; vcan0 needs MTU 72), every MAC checked")
    p.add_argument("--localization", choices=("dead_reckoning", "ekf"), default="dead_reckoning",
                   help="ekf: the EKF on the beacon node's BCN_Fix frames, against the loopback run whose fixes pass "
                        "through the frame's codec (host_sim/can_beacon.py frame_quantised_loopback; default "
                        "dead_reckoning)")
    args = p.parse_args(argv)
    if args.secoc and args.localization == "ekf":
        p.error("--secoc with --localization ekf: the beacon frame is not authenticated, so the CAN HAL refuses "
                "can.beacon_frame with can.secoc on")
    if not args.duration > 0:
        p.error(f"--duration {args.duration}: must be > 0 [s]")
    return args


def _refusal(args: argparse.Namespace) -> str | None:
    """Why the check cannot run here (exit status 2), or None."""
    from mwomr.hal.can import socketcan_unavailable_reason

    reason = socketcan_unavailable_reason(args.channel)
    if reason is not None:
        return f"hil_check: socketcan {args.channel} unavailable: {reason}"
    if shutil.which("candump") is None:
        return "hil_check: no candump here: apt-get install can-utils"
    if args.secoc and not _fd_mtu_ok(args.channel):
        return (f"hil_check: {args.channel} cannot carry CAN FD frames (MTU below 72): "
                f"ip link set {args.channel} mtu 72")
    return None


def _capture_hil(args: argparse.Namespace, out: Path, common: list[str], hil_cfg: Path) -> dict[str, Any]:
    """``mwomr hil`` over the channel inside a candump capture that provably covers it (a probe frame before and
    after); its metrics. The capture is ``out/candump.log``."""
    import can

    capture = out / "candump.log"
    candump = shutil.which("candump")
    assert candump is not None  # _refusal checked it
    probe_bus = can.Bus(interface="socketcan", channel=args.channel)
    t0 = time.monotonic()
    with open(capture, "w") as fh:
        # -r: a receive buffer of CANDUMP_RCVBUF bytes (the default, 212992, holds about 278 frames, and candump
        # writing to the 9p share under TCG fell behind by 3 to 7 % of a run's frames); -d: it reports any frame
        # its socket still drops, which the check counts.
        dump = subprocess.Popen([candump, "-L", "-d", "-r", str(CANDUMP_RCVBUF), args.channel], stdout=fh,
                                stderr=subprocess.PIPE, start_new_session=True)
    try:
        start, end = b"mwomr<", b"mwomr>"
        ready = False
        for _ in range(100):  # candump has no "ready" line: probe until the capture shows the frame
            probe_bus.send(can.Message(arbitration_id=PROBE_ID, is_extended_id=False, data=start))
            if _wait_for_probe(capture, start, 0.5):
                ready = True
                break
        if not ready:
            raise SystemExit("hil_check: candump captured no probe frame within 50 s")
        print(f"      candump -L {args.channel}: capturing after {time.monotonic() - t0:.1f} s", flush=True)
        # Status 3 (the run ended in FAULT) still gives its metrics: the checks then say what else held (the first
        # check fails on the end state).
        hil = _cli(["hil", "--interface", "socketcan", "--channel", args.channel, "--out", str(out / "hil"),
                    *common, "--config", str(hil_cfg)], args.timeout, ok=(0, 3))
        probe_bus.send(can.Message(arbitration_id=PROBE_ID, is_extended_id=False, data=end))
        if not _wait_for_probe(capture, end, 30.0):
            raise SystemExit("hil_check: candump did not capture the closing probe frame")
    finally:
        probe_bus.shutdown()
        if dump.poll() is None:
            os.killpg(dump.pid, signal.SIGTERM)
        dump.wait(10)
    return hil


def _loopback(args: argparse.Namespace, out: Path, common: list[str]) -> dict[str, Any]:
    """The loopback run with the same seed and duration: its metrics."""
    if args.localization == "ekf":  # in this process: the loopback HAL with the frame's resolution
        from mwomr.host_sim.can_beacon import frame_quantised_loopback
        from mwomr.tools.runs.config import load_host_config
        from mwomr.tools.runs.runner import run_case

        t_lb = time.monotonic()
        lb: dict[str, Any] = run_case(load_host_config(TCG_BOUNDS, None, "ekf"), "circle", "ntsm", hal="loopback",
                                      seed=args.seed, duration_s=args.duration,
                                      hal_factory=frame_quantised_loopback).metrics
        print(f"      loopback, fixes at the frame's resolution: {time.monotonic() - t_lb:.1f} s wall", flush=True)
        return lb
    return _cli(["run", "--hal", "loopback", "--out", str(out / "loopback"), *common, "--config", str(TCG_BOUNDS)],
                args.timeout)


def _check_runs(chk: Checks, args: argparse.Namespace, hil: dict[str, Any], lb: dict[str, Any], capture: Path,
                refused_genuine: int) -> bool:
    """Both runs' end, cycles, the HIL's rejections and the metrics against loopback; True when bit for bit equal."""
    drops = [line for line in capture.read_text().splitlines() if "DROPCOUNT" in line]
    chk(not drops, f"candump's socket dropped no frame ({len(drops)} DROPCOUNT reports"
                   + (f": {drops[-1].strip()}" if drops else "") + ")")
    hs = hil["hal_stats"]
    n = int(round(args.duration / 0.001))
    chk(hil["final_state"] == "STOPPED" and lb["final_state"] == "STOPPED",
        f"both runs end STOPPED (hil {hil['final_state']}/{hil['fault_reason']}, loopback {lb['final_state']})")
    chk(hil["cycles"] == lb["cycles"] == n, f"cycles: hil {hil['cycles']}, loopback {lb['cycles']}, expected {n}")
    # A start-up request answered late (a loaded machine, TCG) is resent; the answer to the first then comes after
    # the second was sent and is refused as stale: a genuine frame, counted apart (sync_stale), not a rejection.
    # So are the late and superseded genuine data frames the offline check proved the firmware refused.
    late_sync = sum(node["sync_stale"] for node in (hs.get("secoc") or {}).get("nodes", []))
    chk(hs["stale_reads"] == 0 and hs["rejected"] - late_sync - refused_genuine == 0 and hs["send_errors"] == 0,
        f"hil: stale {hs['stale_reads']}, rejected {hs['rejected']} ({late_sync} late sync responses, "
        f"{refused_genuine} late or superseded genuine frames), send errors {hs['send_errors']}, "
        f"own echoes {hs['own_echoes']}; round trip p50 {hs['round_trip_us']['p50']:.0f} us, "
        f"p99 {hs['round_trip_us']['p99']:.0f} us")
    chk(hil.get("node_exit_status") == 0, f"node process exit status {hil.get('node_exit_status')}")
    equal = True
    for block in ("steady_state_rms", "peak"):
        for axis in ("x_m", "y_m", "psi_rad"):
            a, b = float(hil[block][axis]), float(lb[block][axis])
            rel = abs(a - b) / abs(b) if b else (0.0 if a == b else float("inf"))
            equal &= a == b
            chk(rel <= REL_TOL, f"{block}.{axis}: vcan0 {a:.9g}, loopback {b:.9g}, difference {100 * rel:.4f} % "
                                f"(limit {100 * REL_TOL:g} %)")
    print(f"      vcan0 and loopback metrics {'are equal, bit for bit' if equal else 'differ'}", flush=True)
    return equal


def _decode_capture(chk: Checks, capture: Path, secoc: bool, beacon_ids: set[int]
                    ) -> tuple[list[tuple[float, int, bytes, str]], Counter[int]]:
    """The capture's frames (the probes left out), each decoded with the DBC; with their count by ID."""
    import cantools

    from mwomr.hal.can.protocol import CMD_IDS, FEEDBACK_IDS, STATUS_IDS
    from mwomr.hal.can.secoc.endpoints import SYNC_CONFIRM_IDS, SYNC_REQUEST_IDS, SYNC_RESPONSE_IDS

    dbc = "mwomr_fd.dbc" if secoc else "mwomr.dbc"
    db = cantools.database.load_file(str(PROJECT_DIR / "hal" / "can" / "protocol" / dbc))
    assert isinstance(db, cantools.database.can.Database)  # a .dbc file loads as a CAN database
    frames = [f for f in read_candump(capture) if f[1] != PROBE_ID]
    ids = {*CMD_IDS, *FEEDBACK_IDS, *STATUS_IDS}
    if secoc:
        ids |= {*SYNC_REQUEST_IDS, *SYNC_RESPONSE_IDS, *SYNC_CONFIRM_IDS}
    names: Counter[str] = Counter()
    by_id: Counter[int] = Counter()
    undecodable = 0
    for _, ident, data, _ in frames:
        by_id[ident] += 1
        try:
            db.decode_message(ident, data)
            names[db.get_message_by_frame_id(ident).name] += 1
        except (KeyError, ValueError, cantools.database.errors.DecodeError):
            undecodable += 1
    chk(undecodable == 0 and set(by_id) <= ids | beacon_ids,
        f"candump: {len(frames)} frames, all decoded with {dbc} ({undecodable} not): "
        + ", ".join(f"{k} {v}" for k, v in sorted(names.items())))
    return frames, by_id


def _check_counts(chk: Checks, hil: dict[str, Any], log: list[tuple[float, int, bytes, str]], by_id: Counter[int],
                  refused_by_id: Counter[int], ekf: bool) -> None:
    """Per ID: what candump captured, what each side says it sent, accepted and refused (the late and superseded
    genuine frames the firmware refused, ``refused_by_id``), and frames.log against hal_stats."""
    from mwomr.hal.can.protocol import CMD_IDS, FEEDBACK_IDS, STATUS_IDS
    from mwomr.hal.can.protocol.beacon import BEACON_ID

    hs = hil["hal_stats"]
    node = hil["node"]["stats"]["nodes"]
    fw_tx = Counter(i for _, i, _, d in log if d == "T")
    fw_rx = Counter(i for _, i, _, d in log if d == "R")
    for k in range(len(CMD_IDS)):
        c, f, s = CMD_IDS[k], FEEDBACK_IDS[k], STATUS_IDS[k]
        chk(by_id[c] == hs["command_pairs"] == fw_tx[c] == node[k]["commands_accepted"],
            f"0x{c:03X} DRV{k}_Command: candump {by_id[c]}, firmware sent {fw_tx[c]} "
            f"({hs['command_pairs']} pairs), node {k} accepted {node[k]['commands_accepted']}")
        for ident, what, sent in ((f, "Feedback", "feedback_sent"), (s, "Status", "status_sent")):
            took = hs["nodes"][k][f"{what.lower()}_accepted"]
            chk(by_id[ident] == node[k][sent] and fw_rx[ident] == took + refused_by_id[ident],
                f"0x{ident:03X} DRV{k}_{what}: candump {by_id[ident]}, node {k} sent {node[k][sent]}, "
                f"firmware received {fw_rx[ident]} (accepted {took}, refused as late or superseded "
                f"{refused_by_id[ident]})")
    if ekf:
        sent, got = hil["node"]["stats"]["beacon"]["sent"], hs["beacon"]
        chk(by_id[BEACON_ID] == sent == fw_rx[BEACON_ID] == got["delivered"] == got["results"]["OK"] > 0,
            f"0x{BEACON_ID:03X} BCN_Fix: candump {by_id[BEACON_ID]}, beacon node sent {sent}, firmware received "
            f"{fw_rx[BEACON_ID]}, E2E OK {got['results']['OK']}, delivered to the EKF {got['delivered']}")
    chk(sum(fw_tx.values()) == hs["frames_sent"] and sum(fw_rx.values()) == hs["frames_received"],
        f"frames.log: {sum(fw_tx.values())} sent, {sum(fw_rx.values())} received; hal_stats "
        f"{hs['frames_sent']} sent, {hs['frames_received']} received")


def _check_frames(chk: Checks, frames: list[tuple[float, int, bytes, str]], log: list[tuple[float, int, bytes, str]],
                  beacon_ids: set[int]) -> None:
    """Frame by frame: what the firmware received is what was on the bus, with the kernel's own timestamp."""
    from mwomr.hal.can.protocol import FEEDBACK_IDS, STATUS_IDS

    captured: dict[tuple[int, bytes], list[float]] = {}
    for t, i, d, _ in frames:
        captured.setdefault((i, d), []).append(t)
    rx = [(t, i, d) for t, i, d, dd in log if dd == "R"]
    unmatched = sum(1 for t, i, d in rx if not any(abs(t - tc) <= TS_TOL_S for tc in captured.get((i, d), ())))
    chk(unmatched == 0, f"every received frame is in the capture with its kernel timestamp (+-{TS_TOL_S * 1e6:g} us): "
                        f"{len(rx) - unmatched} of {len(rx)}")
    # Counted over the feedback, status (and beacon) IDs alone: on the secured protocol the firmware also receives
    # the start-up's sync responses, which are not of those IDs and would be counted on one side only.
    rx_ids = {*FEEDBACK_IDS, *STATUS_IDS, *beacon_ids}
    data_rx = [r for r in rx if r[1] in rx_ids]
    if data_rx:
        t_first, t_last = min(t for t, _, _ in data_rx), max(t for t, _, _ in data_rx)
        window = [f for f in frames if f[1] in rx_ids and t_first - TS_TOL_S <= f[0] <= t_last + TS_TOL_S]
        chk(len(window) == len(data_rx), f"frames of the feedback and status IDs on the bus while the firmware "
                                         f"listened: {len(window)}, received {len(data_rx)} (none lost)")


def main(argv: list[str] | None = None) -> int:
    args = _parse(argv)
    from mwomr.hal.can.protocol.beacon import BEACON_ID

    ekf = args.localization == "ekf"
    beacon_ids = {BEACON_ID} if ekf else set()
    why_not = _refusal(args)
    if why_not is not None:
        print(why_not, file=sys.stderr)
        return 2
    out = args.out.resolve()
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    common = ["--scenario", "circle", "--controller", "ntsm", "--seed", str(args.seed), "--duration",
              str(args.duration), "--no-plots", "--localization", args.localization]
    hil_cfg = TCG_BOUNDS
    key_dir = None
    if args.secoc:
        import tempfile

        # Not under --out: the key guard refuses a key file in a folder others may write, anywhere up its path,
        # and the project's own folders are whatever the clone was given; the temporary folder is private (0700).
        key_dir = tempfile.TemporaryDirectory(prefix="mwomr-hil-check-")
        key_file, hil_cfg = secoc_config(Path(key_dir.name))
        print(f"      SecOC: keys {key_file}, configuration {hil_cfg}", flush=True)
    capture = out / "candump.log"
    frames_log = out / "hil" / "ntsm" / "frames.log"
    try:
        hil = _capture_hil(args, out, common, hil_cfg)
        lb = _loopback(args, out, common)
        chk = Checks()
        refused_by_id: Counter[int] = Counter()
        if args.secoc:  # first, while the keys are there: every MAC, and which refusals were of genuine frames
            refused_by_id = _check_macs(chk, capture, frames_log, key_file, hil)
    finally:
        if key_dir is not None:
            key_dir.cleanup()
    equal = _check_runs(chk, args, hil, lb, capture, sum(refused_by_id.values()))
    frames, by_id = _decode_capture(chk, capture, args.secoc, beacon_ids)
    log = read_candump(frames_log)
    _check_counts(chk, hil, log, by_id, refused_by_id, ekf)
    _check_frames(chk, frames, log, beacon_ids)
    summary = {"duration_s": args.duration, "seed": args.seed, "secoc": args.secoc,
               "localization": args.localization, "equal_bit_for_bit": equal,
               "candump_by_id": {f"0x{i:03X}": by_id[i] for i in sorted(by_id)},
               "refused_genuine_by_id": {f"0x{i:03X}": refused_by_id[i] for i in sorted(refused_by_id)},
               "hil_steady_state_rms": hil["steady_state_rms"], "loopback_steady_state_rms": lb["steady_state_rms"],
               "passed": chk.ok, "checks": chk.lines}
    (out / "check.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(f"hil_check: {'all checks passed' if chk.ok else 'FAILED'} ({out / 'check.json'})", flush=True)
    return 0 if chk.ok else 1


def _fd_mtu_ok(channel: str) -> bool:
    """True when the netdev's MTU carries CAN FD frames (72 bytes: CANFD_MTU), read from sysfs."""
    try:
        return int(Path(f"/sys/class/net/{channel}/mtu").read_text()) >= 72
    except (OSError, ValueError):
        return False


def _check_macs(chk: Checks, capture: Path, frames_log: Path, key_file: Path, hil: dict[str, Any]) -> Counter[int]:
    """Every secured frame of the capture and of the firmware's frames.log, whole and with its MAC right, and the
    firmware's own counts reconciled with the offline check of its frames.log; returns, by ID, the frames the
    firmware refused that the check proved genuine (late or superseded)."""
    import can

    from mwomr.hal.can.secoc import load_key_file
    from mwomr.hal.can.secoc.secured import layout_by_id

    ring = load_key_file(key_file)
    logs = {}
    for name, path in (("candump", capture), ("frames.log", frames_log)):
        msgs = [m for m in can.LogReader(str(path)) if m.arbitration_id != PROBE_ID]
        whole = sum(1 for m in msgs if m.is_fd and len(m.data) == layout_by_id(m.arbitration_id).length)
        chk(whole == len(msgs) and bool(msgs), f"{name}: {whole} of {len(msgs)} frames are CAN FD frames of their "
                                               "layout's full length")
        logs[name] = msgs
    sec = hil["hal_stats"].get("secoc") or {}
    return secured_frame_checks(chk, logs["candump"], logs["frames.log"], ring, sec.get("nodes", []))


def secured_frame_checks(chk: Checks, capture: list[Any], frames_log: list[Any], ring: Any,
                         fw_nodes: list[dict[str, Any]]) -> Counter[int]:
    """The MAC checks of a secured run (no I/O: the frames and the firmware's ``hal_stats.secoc.nodes``).

    * Every frame of the capture and of frames.log verifies, or is a genuine frame a receiver must refuse (late:
      reordered on the way or replayed; superseded: of the session a repeated exchange replaced), counted apart;
    * the firmware's own counts agree with the check of its frames.log (:func:`~mwomr.hal.can.secoc.logcheck.
      reconcile`): it accepted exactly what the check accepts and refused exactly the late and superseded frames;
    * every sync response the firmware refused answered a request it had already superseded.

    Returns the late and superseded frames of frames.log by ID (what the firmware refused of genuine frames).
    """
    from mwomr.hal.can.secoc.logcheck import CORRECT_REFUSALS, LATE, SUPERSEDED, reconcile, unexplained, verify_frames
    from mwomr.hal.can.secoc.secured import LAYOUTS

    ids = {m.name: m.frame_id for m in LAYOUTS}
    refused: Counter[int] = Counter()
    for name, msgs in (("candump", capture), ("frames.log", frames_log)):
        res = verify_frames(msgs, ring)
        bad = unexplained(res)
        ok = sum(v.get("OK", 0) for v in res.values())
        genuine = {k: {r: v[r] for r in CORRECT_REFUSALS if v.get(r)} for k, v in res.items()}
        genuine = {k: v for k, v in genuine.items() if v}
        n_genuine = sum(sum(v.values()) for v in genuine.values())
        chk(not bad and ok + n_genuine == len(msgs),
            f"{name}: every MAC verifies with the keys ({ok} of {len(msgs)} OK, {n_genuine} genuine frames refused "
            f"as {LATE} or {SUPERSEDED}" + (f": {genuine}" if genuine else "") + (f"; not OK: {bad}" if bad else "")
            + ")")
        if name == "frames.log":
            for k, v in genuine.items():
                refused[ids[k]] += sum(v.values())
            fw = {}
            for n, node in enumerate(fw_nodes):
                fw[f"DRV{n}_Feedback"] = node["feedback"]
                fw[f"DRV{n}_Status"] = node["status"]
            lines = reconcile(res, fw)
            chk(not lines, "the firmware's secured receivers accepted exactly what the check accepts and refused "
                           "only late or superseded genuine frames: "
                + ("; ".join(lines) if lines else ", ".join(f"{k} {dict(v)}" for k, v in sorted(fw.items()))))
    for n, node in enumerate(fw_nodes):
        late = sum(v for k, v in node["sync_response"].items() if k != "OK")
        chk(late == node["sync_stale"],
            f"DRV{n}: sync responses {node['sync_response']} over {node['sync_requests']} request(s), the {late} "
            f"refused all answers to a request already superseded ({node['sync_stale']})")
    return refused


if __name__ == "__main__":
    sys.exit(main())
