"""N cycles of the CAN HAL's hot path, on the stdlib bus driver or on python-can, against a peer that answers like
the two driver nodes: an entry point for counting instructions per cycle (qemu-user, a TCG plugin), where the
kernel has no AF_CAN.

    python -m mwomr.tools.target.can_cycle [--driver stdlib|python-can-socketcan|python-can-virtual]
        [--cycles 1000] [--warmup 100] [--timestamps auto|SO_TIMESTAMP] [--bytecodes] [--json]

A cycle is what the loop calls on the HAL: ``write`` (pack and send both command frames), ``read`` (drain and
decode both feedback frames and, every tenth cycle, both status frames) and ``wait_tick`` (a lockstep clock: no
wait). The peer is :class:`mwomr.host_sim.answering_nodes.AnsweringNodes`, run from the HAL's own waits (its
``pump``) in this thread, so the process is deterministic.

The drivers, and why they are the fairest like-for-like without AF_CAN:

* ``stdlib``: :class:`mwomr.hal.can.stdlib_bus.StdlibCanBus` on one end of a ``socket.socketpair(AF_UNIX,
  SOCK_SEQPACKET)``; the peer is a ``StdlibCanBus`` on the other end. The same ``can_frame`` structs cross a real
  kernel socket as on vcan0; the receive filter runs in Python (no ``CAN_RAW_FILTER`` on AF_UNIX).
* ``python-can-socketcan``: python-can's own socketcan bus (``SocketcanBus``: its ``build_can_frame``, ``recvmsg``
  with the timestamp, ``Message`` per frame, ``BusABC.recv``'s filtering) on the same socketpair end, with its
  ``create_socket`` and ``bind_socket`` pointed at it (its CAN socket options fail on AF_UNIX and it falls back
  to filtering in Python, as ours does), and the same peer. The like-for-like: the same kernel path, the same peer,
  the filter in Python on both sides; only the HAL's bus driver differs.
* ``python-can-virtual``: python-can's ``virtual`` interface on both sides (no socket, a queue per bus, a copied
  ``Message`` per frame): what the host's tests use, for reference; its peer uses python-can too, so it is not
  like-for-like.

Under qemu-user python-can's socketcan bus cannot have its SO_TIMESTAMPNS (qemu-arm 7.2 refuses the option), so
it runs on SO_TIMESTAMP there (:func:`_python_can_on` says what that changes); ``--timestamps SO_TIMESTAMP`` forces
the same on a kernel, and ``--bytecodes`` counts the byte codes of the measured cycles, to compare the two.

For a count per cycle, count two runs that differ only in ``--cycles`` and divide the difference by the difference
of cycles: start-up (imports, configuration) cancels. Exit status: 0 done (the report on stdout), 1 the HAL saw
stale or rejected feedback (the count would not be of the hot path), 2 bad input.
"""

from __future__ import annotations

import argparse
import errno
import json
import logging
import socket
import sys
from dataclasses import dataclass
from types import FrameType
from typing import TYPE_CHECKING, Any, Callable, Protocol, Sequence

from ..errors import refused

if TYPE_CHECKING:
    from _typeshed import TraceFunction
    from can.typechecking import CanFilter

    from ...hal.can import CanHal
    from ...host_sim.answering_nodes import AnsweringNodes

DRIVERS = ("stdlib", "python-can-socketcan", "python-can-virtual")


#: The receive-timestamp options of <asm-generic/socket.h> (the same numbers on x86-64 and on ARM): python-can's
#: socketcan bus asks for SO_TIMESTAMPNS (nanoseconds, ``struct timespec``); SO_TIMESTAMP is the microsecond one
#: (``struct timeval``), which qemu-user 7.2 translates, options and control messages both.
SO_TIMESTAMPNS = 35
SO_TIMESTAMP = 29


def refuses_timestamp_ns(sock: socket.socket) -> bool:
    """Whether ``sock`` refuses SO_TIMESTAMPNS with ENOPROTOOPT: qemu-user 7.2 (``qemu-arm``) does, for every
    socket, because its setsockopt translation has no case for the option; a Linux kernel takes it. The probe
    sets the option that python-can sets next anyway."""
    try:
        sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
    except OSError as exc:
        if exc.errno == errno.ENOPROTOOPT:
            return True
        raise
    return False


def _python_can_on(sock: socket.socket, receive_ids: Sequence[int], substitute: bool = False
                   ) -> tuple[Any, str, Callable[[], None]]:
    """python-can's SocketcanBus on ``sock`` (an AF_UNIX end) instead of a new AF_CAN socket, and the receive
    timestamp option it runs with (``"SO_TIMESTAMPNS"``, its own, or ``"SO_TIMESTAMP"`` where the socket refuses
    that one (under qemu-user) or where ``substitute`` asks for it (to compare the two on a kernel)), and what
    undoes the substitution once the bus is shut down.

    The substitution, for counting only: python-can reads the option's number from its module
    ``can.interfaces.socketcan.constants`` both where it sets the option (``SocketcanBus.__init__``) and where it
    checks the control message's type (``capture_message``), so that one constant is set to SO_TIMESTAMP for the
    process. Every line of python-can's send and receive path runs as it does on a kernel: ``recvmsg`` with the
    same ancillary buffer, one control message of the same size (8 bytes on armhf: two 32-bit fields) unpacked by
    the same struct. What differs is the value: microseconds read as nanoseconds, so a frame's ``timestamp``
    loses its fraction of a second, and the HAL's round-trip sample (``msg.timestamp - t_sent``) is negative and
    not stored (docs/target-budget.md says what that leaves out of the count).
    """
    from can.interfaces.socketcan import constants as pc_constants
    from can.interfaces.socketcan import socketcan as pc_socketcan

    option, own = "SO_TIMESTAMPNS", pc_constants.SO_TIMESTAMPNS

    def restore() -> None:
        pc_constants.SO_TIMESTAMPNS = own

    if substitute or refuses_timestamp_ns(sock):
        pc_constants.SO_TIMESTAMPNS = SO_TIMESTAMP
        option = "SO_TIMESTAMP"
    logging.getLogger("can").setLevel(logging.CRITICAL)  # its CAN socket options fail on AF_UNIX, by design here
    made, bound = pc_socketcan.create_socket, pc_socketcan.bind_socket

    def create_socket() -> socket.socket:
        return sock

    def bind_socket(sock: socket.socket, channel: str = "can0") -> None:
        """Already connected: the socketpair has no address to bind."""

    pc_socketcan.create_socket, pc_socketcan.bind_socket = create_socket, bind_socket
    try:
        filters: list[CanFilter] = [{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in receive_ids]
        return (pc_socketcan.SocketcanBus(channel="sp0", can_filters=filters, ignore_rx_error_frames=True), option,
                restore)
    finally:
        pc_socketcan.create_socket, pc_socketcan.bind_socket = made, bound


class _Bus(Protocol):
    """What this module needs of a bus besides what the HAL does with it: a python-can bus or the stdlib one."""

    def shutdown(self) -> None: ...


@dataclass
class Rig:
    """The CAN HAL (configured and active) on one driver, its peer, the buses to shut down, and the receive
    timestamp option python-can's socketcan bus runs with (None for the other drivers)."""

    hal: CanHal
    nodes: AnsweringNodes
    buses: list[_Bus]
    timestamp_option: str | None = None
    undo: Callable[[], None] | None = None

    def close(self) -> None:
        """The HAL, then every bus, then python-can's timestamp option back to its own."""
        try:
            self.hal.close()
            for bus in self.buses:
                bus.shutdown()
        finally:
            if self.undo is not None:
                self.undo()


def build(driver: str, substitute_timestamps: bool = False) -> Rig:
    """The rig of ``driver``: the HAL on its bus, against the simulated driver nodes (``substitute_timestamps``:
    python-can's socketcan bus on SO_TIMESTAMP even where the socket takes SO_TIMESTAMPNS)."""
    from ...firmware.rt.clock import LockstepClock
    from ...hal.can import CanHal
    from ...hal.can.protocol import CMD_IDS, FEEDBACK_IDS, STATUS_IDS
    from ...hal.can.stdlib_bus import StdlibCanBus
    from ...host_sim.answering_nodes import AnsweringNodes
    from ..runs.config import load_full_config

    cfg = load_full_config(None)
    rx_ids = (*FEEDBACK_IDS, *STATUS_IDS)
    option: str | None = None
    undo: Callable[[], None] | None = None
    fw: _Bus
    peer_bus: _Bus
    if driver == "python-can-virtual":
        import can

        channel = "can-cycle"
        flt: list[CanFilter] = [{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in rx_ids]
        fw = can.Bus(interface="virtual", channel=channel, can_filters=flt)
        peer_bus = can.Bus(interface="virtual", channel=channel,
                           can_filters=[{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in CMD_IDS])
        nodes = AnsweringNodes(peer_bus, message=can.Message)
    else:
        a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        if driver == "stdlib":
            fw = StdlibCanBus("sp0", rx_ids, sock=a)
        else:
            fw, option, undo = _python_can_on(a, rx_ids, substitute_timestamps)
        peer_bus = StdlibCanBus("sp0", CMD_IDS, sock=b)
        nodes = AnsweringNodes(peer_bus)
    nodes.heartbeat()
    hal = CanHal(cfg, LockstepClock(cfg.loop.period_s), bus=fw, pump=nodes.poll)
    hal.configure()
    hal.activate()
    return Rig(hal, nodes, [fw, peer_bus], option, undo)


def bytecodes_of(fn: Callable[[], object]) -> int:
    """The byte codes CPython executes in Python frames while ``fn`` runs (``sys.settrace`` with opcode events;
    C code is not seen, and the trace makes it many times slower): a count of the interpreter's work that, unlike
    a time, the load of the machine does not move."""
    n = 0

    def tracer(frame: FrameType, event: str, arg: object) -> TraceFunction:
        nonlocal n
        frame.f_trace_opcodes = True
        if event == "opcode":
            n += 1
        return tracer

    old = sys.gettrace()
    sys.settrace(tracer)
    try:
        fn()
    finally:
        sys.settrace(old)
    return n


def run_cycles(hal: CanHal, n: int, counts: list[int]) -> int:
    """``n`` cycles; returns how many read fresh feedback."""
    duties = [0.1, -0.2, 0.3, -0.4]
    write, read, tick = hal.write, hal.read, hal.wait_tick
    fresh = 0
    for _ in range(n):
        write(duties)
        if read(counts):
            fresh += 1
        tick()
    return fresh


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m mwomr.tools.target.can_cycle",
                                 description=(__doc__ or "").split("\n\n")[0])
    ap.add_argument("--driver", choices=DRIVERS, default="stdlib")
    ap.add_argument("--cycles", type=int, default=1000, help="[cycles] measured (>= 1)")
    ap.add_argument("--warmup", type=int, default=100, help="[cycles] before them (>= 0)")
    ap.add_argument("--timestamps", choices=("auto", "SO_TIMESTAMP"), default="auto",
                    help="python-can-socketcan's receive timestamps: auto (its own SO_TIMESTAMPNS unless the socket "
                         "refuses it, as under qemu-user) or SO_TIMESTAMP (the count's substitute, forced)")
    ap.add_argument("--bytecodes", action="store_true",
                    help="also count the byte codes per measured cycle (sys.settrace; slow)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    if (refused("can_cycle: --cycles ", a.cycles, "must be at least 1", 1)
            or refused("can_cycle: --warmup ", a.warmup, "must be 0 or more", 0)):
        return 2
    if a.timestamps != "auto" and a.driver != "python-can-socketcan":
        print(f"can_cycle: --timestamps {a.timestamps}: only for --driver python-can-socketcan", file=sys.stderr)
        return 2
    if a.driver.startswith("python-can"):
        import importlib.util

        if importlib.util.find_spec("can") is None:
            print(f"can_cycle: --driver {a.driver} needs python-can (pip install python-can)", file=sys.stderr)
            return 2
    rig = build(a.driver, substitute_timestamps=a.timestamps == "SO_TIMESTAMP")
    hal = rig.hal
    counts = [0] * 4
    measured = [0]
    try:
        run_cycles(hal, a.warmup, counts)

        def cycles() -> None:
            measured[0] = run_cycles(hal, a.cycles, counts)

        codes = bytecodes_of(cycles) if a.bytecodes else None
        if codes is None:
            cycles()
        fresh = measured[0]
        stats = hal.stats()
    finally:
        rig.close()
    report = {"driver": a.driver, "cycles": a.cycles, "warmup": a.warmup, "fresh_reads": fresh,
              "frames_sent": stats["frames_sent"], "frames_received": stats["frames_received"],
              "rejected": stats["rejected"], "pairs_answered": rig.nodes.pairs, "counts": counts,
              "rtt_samples": hal.rtt_count, "timestamp_option": rig.timestamp_option}
    if codes is not None:
        report["bytecodes_per_cycle"] = codes / a.cycles
    if a.json:
        print(json.dumps(report))
    else:
        print(" ".join(f"{k}={v}" for k, v in report.items()))
    return 0 if fresh == a.cycles and stats["rejected"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
