"""The two simulated motor-driver nodes, with the plant behind them, as a process on a CAN bus (``mwomr sim-node``).

:func:`serve_nodes` is that process's body. It prints one JSON object per line on stdout:
``{"event": "ready", ...}`` once the bus is open (with the resolved bus and the flags a firmware needs to reach
it), state changes and watchdog trips as they happen, and ``{"event": "exit", "stats": {...}}`` when it stops
(SIGTERM, SIGINT, ``--duration``, or the death of ``--parent-pid``). :func:`read_events` reads them back
(:class:`mwomr.tools.runs.hil.NodeProcess` does).
"""

from __future__ import annotations

import json
import os
import signal
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable

from ...firmware.config import Config
from ..errors import CliError

if TYPE_CHECKING:
    from ...hal.can.bus import BusSpec

PARENT_CHECK_S = 0.1  # [s] how often the node looks whether --parent-pid is still its parent


def set_rt_priority(priority: int) -> str | None:
    """SCHED_FIFO at ``priority`` for this process (0: nothing). Returns None, or why it could not be done."""
    if not priority:
        return None
    if not 1 <= priority <= 99:
        raise CliError(f"--rt-priority {priority}: must be in 1..99")
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (AttributeError, OSError) as exc:
        return f"SCHED_FIFO {priority} refused ({exc}); running on the normal scheduler"
    return None


def _warn_stderr(message: str) -> None:
    print(message, file=sys.stderr)


def _emit(obj: dict[str, Any]) -> None:
    sys.stdout.write(json.dumps(obj) + "\n")
    sys.stdout.flush()


def _die_with_parent() -> None:
    """Linux: ask the kernel for SIGTERM when the parent dies (the --parent-pid poll covers other systems)."""
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def serve_nodes(
    cfg: Config,
    spec: BusSpec,
    mode: str = "lockstep",
    seed: int = 0,
    scenario: str = "circle",
    duration_s: float | None = None,
    parent_pid: int | None = None,
    rt_priority: int = 0,
    warn: Callable[[str], None] | None = None,
) -> int:
    """Run the driver nodes on the bus ``spec`` until a signal, ``duration_s`` or the parent's death; return 0.

    Parameters
    ----------
    cfg : Config
        Full configuration (plant, ``can`` section).
    spec : BusSpec
        The bus: socketcan or udp_multicast (``virtual`` cannot leave a process).
    mode : {"lockstep", "realtime"}
        Lockstep: one plant period per command pair; realtime: 1 / ``loop.period_s`` on the wall clock.
    seed, scenario
        The plant's seed; the robot starts at ``scenario``'s start pose.
    duration_s : float, optional
        Stop after this much wall-clock time [s].
    parent_pid : int, optional
        Stop when this process is no longer the parent (no orphan nodes).
    rt_priority : int
        SCHED_FIFO priority (0: the normal scheduler); a refusal goes to ``warn`` and the nodes run anyway.
    warn : callable, optional
        Gets a line for people (default: stderr).

    Raises
    ------
    CliError
        When the bus cannot be opened.
    """
    from ...firmware.references import make_reference
    from ...host_sim.driver_node import DriverNodes
    from ...host_sim.world import make_world

    stop = _StopWhen(parent_pid)
    for s in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP):
        signal.signal(s, stop.on_signal)
    if parent_pid is not None:
        _die_with_parent()
        if os.getppid() != parent_pid:
            stop.why = "parent gone"
    bus = _open_node_bus(cfg, spec)
    rt_refused = set_rt_priority(rt_priority)
    if rt_refused:
        (warn or _warn_stderr)(rt_refused)
    elif mode == "realtime" and not rt_priority:
        # A node on the normal scheduler answers late on a loaded host: the firmware sees stale feedback (51.75 %
        # fresh once, against 100 % at --rt-priority 79), and its run ends DEGRADED (exit 4).
        (warn or _warn_stderr)("WARNING: real time without a real-time priority: late answers will read as stale "
                               "feedback on a loaded host; give --rt-priority N (e.g. 79, below the loop's 80)")
    start_pose = make_reference(scenario, cfg).start_pose
    from ...hal.can.secoc.endpoints import SecocSetupError

    try:
        nodes = DriverNodes(cfg, bus, make_world(cfg, seed, start_pose), mode=mode, events=_emit)
    except SecocSetupError as exc:  # an epoch file that cannot be advanced: the node must not send
        bus.shutdown()
        raise CliError(str(exc)) from None
    t0 = stop.start(duration_s)
    firmware_flags = spec.cli_args()
    _emit({"event": "ready", "pid": os.getpid(), "bus": spec.describe(), "mode": mode, "seed": seed,
           "scenario": scenario, "start_pose": list(start_pose), "rt_priority": 0 if rt_refused else rt_priority,
           "firmware_flags": ["--node", "external", *firmware_flags]})
    try:
        nodes.run(stop.should_stop, max_wait_s=0.01 if mode == "lockstep" else 0.002)
    finally:
        bus.shutdown()
        _emit({"event": "exit", "why": stop.why or "error", "wall_s": time.monotonic() - t0,
               "stats": nodes.stats()})
    return 0


class _StopWhen:
    """Why the nodes stop: a signal (its name), ``duration_s`` ("duration") or the parent's death ("parent
    gone", polled every :data:`PARENT_CHECK_S`); ``why`` stays None while they run."""

    def __init__(self, parent_pid: int | None) -> None:
        self.why: str | None = None
        self.parent = parent_pid
        self.deadline: float | None = None  # [s] monotonic
        self.next_parent_check = 0.0  # [s] monotonic

    def on_signal(self, signum: int, _frame: Any) -> None:
        self.why = signal.Signals(signum).name

    def start(self, duration_s: float | None) -> float:
        """The serving starts now: the deadline set, the first parent poll due; returns the start [s, monotonic]."""
        t0 = time.monotonic()
        self.deadline = t0 + duration_s if duration_s is not None else None
        self.next_parent_check = t0 + PARENT_CHECK_S
        return t0

    def should_stop(self) -> bool:
        if self.why is not None:
            return True
        now = time.monotonic()
        if self.deadline is not None and now >= self.deadline:
            self.why = "duration"
            return True
        if self.parent is not None and now >= self.next_parent_check:
            self.next_parent_check = now + PARENT_CHECK_S
            if os.getppid() != self.parent:
                self.why = "parent gone"
                return True
        return False


def _open_node_bus(cfg: Config, spec: BusSpec) -> Any:
    """The nodes' side of the bus (filtered to the IDs they receive where ``can.id_filter``; FD with SecOC)."""
    from ...hal import HalError
    from ...hal.can.secoc.endpoints import node_receive_ids

    try:
        return spec.open(node_receive_ids(bool(cfg.can.secoc)) if cfg.can.id_filter else None, fd=bool(cfg.can.secoc))
    except HalError as exc:
        raise CliError(str(exc)) from None


def read_events(path: Path) -> list[dict[str, Any]]:
    """The JSON events a node process wrote (lines that are not JSON are skipped)."""
    out: list[dict[str, Any]] = []
    try:
        text = path.read_text()
    except FileNotFoundError:
        return out
    for line in text.splitlines():
        line = line.strip()
        if line.startswith("{"):
            try:
                out.append(json.loads(line))
            except ValueError:
                pass
    return out
