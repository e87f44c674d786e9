"""What a flood costs in bus time (issue 22): genuine frames delayed and loop cycles missed, per flood rate and
priority, on a simulated CAN FD bus with arbitration and the worst-case bit timing of ``mwomr busload --fd``.

Why a simulated bus, and why it stands for CAN
----------------------------------------------
On CAN the cost of a flood is bus time: frames are sent one at a time, a frame once started is finished
(non-preemptive), and whenever the bus goes idle the pending frame with the lowest identifier wins arbitration
(bitwise, deterministic). The project's real buses here cannot show that: udp_multicast has no arbitration and no
bit time (every datagram goes at once), vcan forwards frames in software as fast as the kernel runs, and the
attack matrix's flood (``mwomr attack``) measures what the *receivers* do with the frames. So this study models
the wire itself, as CAN's response-time analysis does (Davis, Burns, Bril, Lukkien 2007, "Controller Area Network
(CAN) schedulability analysis: refuted, revisited and revised"): an event-driven bus whose frame times are
:func:`mwomr.tools.bus.fd_load.fd_frame_bits_worst_case` (ISO 11898-1 CAN FD fields, worst-case stuffing, BRS) at
the nominal and data bit rates, and whose arbitration is "lowest pending ID next". Error frames, retransmissions
and controller queueing inside a node are not modelled: a flood on the genuine IDs themselves (the attack matrix's
choice) collides bit by bit with the genuine sender and ends in error frames on a real bus, which this model does
not cover; the three flood IDs below are the clean cases.

The traffic
-----------
Every loop period (1 ms) the firmware queues its two commands (0x110, 0x111: 12-byte secured frames); node ``n``
queues its feedback (0x120 + n, 16 bytes) ``node_latency_us`` after its command has been received whole, and its
status (0x170 + n, 16 bytes) every 10 ms (the FD DBC's ``GenMsgCycleTime``). A command still pending when the next
cycle's command is queued is replaced (the controller's transmit mailbox holds the newest: counted as a command
lost). The loop reads its feedback at the start of the next period: a cycle **misses** when a node's feedback of
that cycle has not been received whole by then. ``safety.stale_ride_through_ms`` (50 ms) of consecutive misses is
the firmware's safe stop (STALE_FEEDBACK); the study gives the first such time.

The flood: an attacker's frames of 16 bytes (BRS) at ``rate`` frames a second, evenly spaced, with one ID: 0x000
(above everything: the worst case), 0x115 (below the commands, above the feedback) or 0x7FF (below everything).
Its controller holds one frame pending at a time (a further frame while one waits is not queued), so above the
bus's capacity for such frames the flood is "always one frame pending". The flood stops at the run's end; the
genuine frames still draining after it are not counted (neither as sent nor in the delays).

    python -m mwomr.tools.studies.flood_bustime [--duration 1] [--nominal 1000000] [--data 5000000] [--png FILE]
"""

from __future__ import annotations

import heapq
import json
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

from ..bus.fd_load import fd_frame_bits_worst_case
from ..cli.main import OneLineParser

PERIOD_NS = 1_000_000  # [ns] the loop period (loop.period_s = 1 ms)
STATUS_EVERY = 10  # [periods] the status frames' GenMsgCycleTime, 10 ms
RIDE_THROUGH_PERIODS = 50  # safety.stale_ride_through_ms = 50 ms
CMD_IDS = (0x110, 0x111)
FB_IDS = (0x120, 0x121)
ST_IDS = (0x170, 0x171)
LENGTHS = {0x110: 12, 0x111: 12, 0x120: 16, 0x121: 16, 0x170: 16, 0x171: 16}
FLOOD_BYTES = 16
FLOOD_IDS = (0x000, 0x115, 0x7FF)
RATES = (0, 1000, 5000, 10000, 13000, 20000)  # [frames/s]


def frame_ns(n_bytes: int, nominal_bps: int, data_bps: int) -> int:
    """[ns] a CAN FD frame (11-bit ID, BRS) on the wire, worst-case stuffing, intermission included."""
    return round(fd_frame_bits_worst_case(n_bytes).time_s(nominal_bps, data_bps) * 1e9)


@dataclass(order=True)
class Frame:
    can_id: int
    seq: int
    ready_ns: int = field(compare=False)
    dur_ns: int = field(compare=False)
    kind: str = field(compare=False)  # "cmd", "fb", "st", "flood"
    node: int = field(compare=False, default=-1)
    cycle: int = field(compare=False, default=-1)
    start_ns: int = field(compare=False, default=-1)


@dataclass
class BusResult:
    """What one simulated run gives (times in ns, plain types)."""

    delays_ns: dict[str, list[int]]  # by message kind: ready to received whole
    cycles: int
    missed: list[int]  # per node: cycles whose feedback was not received by the next read
    both_fresh: int  # cycles with both nodes' feedback in time
    commands_lost: int
    flood_sent: int
    flood_offered: int
    busy_ns: int
    duration_ns: int
    first_safe_stop_ns: int | None  # the start of the cycle whose read completes RIDE_THROUGH_PERIODS misses


def simulate(duration_s: float = 1.0, flood_rate_hz: float = 0.0, flood_id: int = 0x000,
             nominal_bps: int = 1_000_000, data_bps: int = 5_000_000, node_latency_us: float = 50.0) -> BusResult:
    """One run of the bus (see the module docstring); deterministic."""
    n_cycles = int(round(duration_s * 1e9 / PERIOD_NS))
    end_ns = n_cycles * PERIOD_NS
    dur = {i: frame_ns(n, nominal_bps, data_bps) for i, n in LENGTHS.items()}
    flood_dur = frame_ns(FLOOD_BYTES, nominal_bps, data_bps)
    latency_ns = round(node_latency_us * 1e3)
    seq = 0
    # Future arrivals (ready time, order, frame) and the pending frames (a heap by ID: arbitration).
    arrivals: list[tuple[int, int, Frame]] = []

    def arrive(f: Frame) -> None:
        heapq.heappush(arrivals, (f.ready_ns, f.seq, f))

    for k in range(n_cycles):
        t = k * PERIOD_NS
        for n in (0, 1):
            seq += 1
            arrive(Frame(CMD_IDS[n], seq, t, dur[CMD_IDS[n]], "cmd", n, k))
            if k % STATUS_EVERY == 0:
                seq += 1
                arrive(Frame(ST_IDS[n], seq, t + latency_ns, dur[ST_IDS[n]], "st", n, k))
    offered = 0
    if flood_rate_hz > 0.0:
        step = 1e9 / flood_rate_hz
        i = 0
        while i * step < end_ns:
            seq += 1
            arrive(Frame(flood_id, seq, round(i * step), flood_dur, "flood"))
            i += 1
            offered += 1
    pending: list[Frame] = []
    pending_cmd: list[Frame | None] = [None, None]
    flood_pending = False
    delays: dict[str, list[int]] = {"cmd": [], "fb": [], "st": [], "flood": []}
    fb_done: list[dict[int, int]] = [{}, {}]  # node -> cycle -> time received whole
    commands_lost = flood_sent = busy = 0
    t = 0

    def admit(now: int) -> None:
        nonlocal flood_pending, commands_lost
        while arrivals and arrivals[0][0] <= now:
            f = heapq.heappop(arrivals)[2]
            if f.kind == "flood":
                if flood_pending:
                    continue  # one frame pending at a time
                flood_pending = True
            elif f.kind == "cmd":
                old = pending_cmd[f.node]
                if old is not None:
                    pending.remove(old)  # replaced by the newer command: the old one is lost
                    heapq.heapify(pending)
                    commands_lost += 1
                pending_cmd[f.node] = f
            heapq.heappush(pending, f)

    while t < end_ns + PERIOD_NS:
        admit(t)
        if not pending:
            if not arrivals:
                break
            t = arrivals[0][0]
            continue
        f = heapq.heappop(pending)  # arbitration: the lowest ID wins
        f.start_ns = t
        t += f.dur_ns
        busy += f.dur_ns
        if t <= end_ns:  # the frames still draining after the run's end (the flood stopped) are not counted
            delays[f.kind].append(t - f.ready_ns)
        if f.kind == "flood":
            flood_pending = False
            flood_sent += 1
        elif f.kind == "cmd":
            pending_cmd[f.node] = None
            seq += 1
            arrive(Frame(FB_IDS[f.node], seq, t + latency_ns, dur[FB_IDS[f.node]], "fb", f.node, f.cycle))
        elif f.kind == "fb":
            fb_done[f.node].setdefault(f.cycle, t)
    missed = [0, 0]
    both = 0
    run = 0
    first_stop: int | None = None
    for k in range(n_cycles):
        read_ns = (k + 1) * PERIOD_NS
        ok = [fb_done[n].get(k, end_ns * 2) <= read_ns for n in (0, 1)]
        for n in (0, 1):
            missed[n] += not ok[n]
        if all(ok):
            both += 1
            run = 0
        else:
            run += 1
            if run >= RIDE_THROUGH_PERIODS and first_stop is None:
                first_stop = read_ns
    return BusResult(delays, n_cycles, missed, both, commands_lost, flood_sent, offered, min(busy, end_ns), end_ns,
                     first_stop)


def _pct(xs: Sequence[int], q: float) -> float:
    """The ``q``-th percentile of a non-empty sample (the nearest rank at or above it)."""
    s = sorted(xs)
    return float(s[min(len(s) - 1, int(q / 100.0 * len(s)))])


def summary(r: BusResult, rate: float, flood_id: int) -> dict[str, Any]:
    """One row: delays in microseconds (median, 99th percentile, max) by kind, over the frames that got through by
    the run's end (``n`` of them), the misses, the safe stop."""
    us = 1e-3
    row: dict[str, Any] = {"flood_rate_hz": rate, "flood_id": f"0x{flood_id:03X}", "cycles": r.cycles,
                           "bus_busy_fraction": r.busy_ns / r.duration_ns, "flood_sent": r.flood_sent,
                           "flood_offered": r.flood_offered, "commands_lost": r.commands_lost,
                           "cycles_missed": r.cycles - r.both_fresh, "missed_by_node": list(r.missed),
                           "safe_stop_at_s": None if r.first_safe_stop_ns is None else r.first_safe_stop_ns * 1e-9}
    for kind in ("cmd", "fb"):
        d = r.delays_ns[kind]
        row[f"{kind}_delay_us"] = {"n": len(d), "p50": None if not d else _pct(d, 50) * us,
                                   "p99": None if not d else _pct(d, 99) * us,
                                   "max": None if not d else max(d) * us}
    return row


def study(duration_s: float = 1.0, rates: Sequence[float] = RATES, flood_ids: Sequence[int] = FLOOD_IDS,
          nominal_bps: int = 1_000_000, data_bps: int = 5_000_000) -> list[dict[str, Any]]:
    rows = [summary(simulate(duration_s, 0.0, 0x7FF, nominal_bps, data_bps), 0.0, 0x7FF)]
    rows[0]["flood_id"] = "-"
    for fid in flood_ids:
        for rate in rates:
            if rate > 0:
                rows.append(summary(simulate(duration_s, rate, fid, nominal_bps, data_bps), rate, fid))
    return rows


def markdown_table(rows: list[dict[str, Any]]) -> str:
    head = ("| flood ID | flood [frames/s] | flood sent | bus busy | commands sent | command delay p50 / p99 / max "
            "[us] | feedback received | feedback delay p50 / p99 / max [us] | commands lost | cycles missed | "
            "safe stop at [s] |")
    lines = [head, "|" + "---|" * 11]

    def d(x: dict[str, Any]) -> str:
        return " / ".join("-" if x[k] is None else f"{x[k]:.1f}" for k in ("p50", "p99", "max"))

    for r in rows:
        stop = "-" if r["safe_stop_at_s"] is None else f"{r['safe_stop_at_s']:.3f}"
        lines.append(f"| {r['flood_id']} | {r['flood_rate_hz']:g} | {r['flood_sent']} | "
                     f"{100 * r['bus_busy_fraction']:.1f} % | {r['cmd_delay_us']['n']} | {d(r['cmd_delay_us'])} | "
                     f"{r['fb_delay_us']['n']} | {d(r['fb_delay_us'])} | "
                     f"{r['commands_lost']} | {r['cycles_missed']} of {r['cycles']} | {stop} |")
    return "\n".join(lines) + "\n"


def plot(rows: list[dict[str, Any]], path: Path, title: str) -> None:
    """Two panels over the flood rate, one line per flood ID: the feedback's worst delay [us] (the loop reads it
    one period after the command, 1000 us; a starved case is drawn as x at the top) and the cycles missed [%]."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_d, ax_m) = plt.subplots(1, 2, figsize=(10, 4))
    base = rows[0]
    top = max(PERIOD_NS / 1e3, *(r["fb_delay_us"]["max"] or 0.0 for r in rows)) * 2.0
    for fid in sorted({r["flood_id"] for r in rows[1:]}):
        sel = [base] + [r for r in rows[1:] if r["flood_id"] == fid]
        x = [r["flood_rate_hz"] / 1e3 for r in sel]
        # Starved (under 99 % of the cycles' feedback got through at all): drawn at the top, not as a delay.
        starved = [r["fb_delay_us"]["n"] < 0.99 * 2 * r["cycles"] for r in sel]
        d = [top if s else r["fb_delay_us"]["max"] for r, s in zip(sel, starved)]
        m = [100.0 * r["cycles_missed"] / r["cycles"] for r in sel]
        (line,) = ax_d.plot(x, d, marker="o", label=f"flood ID {fid}")
        ax_d.plot([xi for xi, s in zip(x, starved) if s], [top for s in starved if s], linestyle="none",
                  marker="x", markersize=10, color=line.get_color())
        ax_m.plot(x, m, marker="o", label=f"flood ID {fid}")
    ax_d.axhline(top, color="black", linewidth=0.5)
    ax_d.text(0.0, top * 0.8, "x: starved (under 99 % of the feedback sent)", fontsize=7, va="top")
    ax_d.axhline(PERIOD_NS / 1e3, color="grey", linestyle="--", linewidth=1, label="loop period")
    ax_d.set_xlabel("flood rate [thousand frames/s]")
    ax_d.set_ylabel("feedback delay, max [us]")
    ax_d.set_yscale("log")
    ax_m.set_xlabel("flood rate [thousand frames/s]")
    ax_m.set_ylabel("cycles missed [%]")
    ax_m.set_ylim(-5, 105)
    for ax in (ax_d, ax_m):
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    p = OneLineParser(prog="python -m mwomr.tools.studies.flood_bustime",
                      description="A flood's cost in bus time on a simulated CAN FD bus.")
    p.add_argument("--duration", type=float, default=1.0, metavar="S", help="simulated time per case [s] (1)")
    p.add_argument("--nominal", type=int, default=1_000_000, metavar="BPS", help="nominal bit rate [bit/s]")
    p.add_argument("--data", type=int, default=5_000_000, metavar="BPS", help="data bit rate [bit/s]")
    p.add_argument("--json", action="store_true", help="the rows as JSON instead of the table")
    p.add_argument("--png", type=Path, default=None, metavar="FILE", help="also draw the figure to FILE (.png)")
    a = p.parse_args(argv)
    if not 0.01 <= a.duration <= 60.0:
        p.error(f"--duration {a.duration}: must be in 0.01..60 [s]")
    for name, v in (("--nominal", a.nominal), ("--data", a.data)):
        if not 10_000 <= v <= 20_000_000:
            p.error(f"{name} {v}: must be in 10000..20000000 [bit/s]")
    if a.data < a.nominal:
        p.error(f"--data {a.data}: must be at least --nominal {a.nominal} [bit/s]")
    if a.png is not None and (a.png.suffix != ".png" or not a.png.resolve().parent.is_dir()):
        p.error(f"--png {a.png}: must be a .png file in an existing folder")
    rows = study(a.duration, nominal_bps=a.nominal, data_bps=a.data)
    if a.json:
        sys.stdout.write(json.dumps(rows, indent=2) + "\n")
    else:
        f16 = frame_ns(FLOOD_BYTES, a.nominal, a.data)
        sys.stdout.write(f"CAN FD at {a.nominal:g} / {a.data:g} bit/s: a 16-byte frame takes {f16 / 1e3:.1f} us "
                         f"worst case (at most {1e9 / f16:.0f} a second); {a.duration:g} s simulated per case\n\n")
        sys.stdout.write(markdown_table(rows))
    if a.png is not None:
        plot(rows, a.png, f"CAN FD {a.nominal / 1e6:g} / {a.data / 1e6:g} Mbit/s, worst-case stuffing: "
                          f"a flood of 16-byte frames against the secured loop (1 ms)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
