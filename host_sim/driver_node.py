"""The two simulated motor-driver nodes, with the robot plant behind them, speaking the bus protocol frame by frame.

``DRV0`` drives wheels W1, W2 and ``DRV1`` drives W3, W4 (:data:`~mwomr.hal.can.protocol.NODE_WHEELS`). Each node
decodes its own command frames with the protocol's :class:`~mwomr.hal.can.protocol.NodeRx` (CRC, alive counter,
data ID, length), writes the accepted duties into the same FPGA register model the loopback backend uses (PWM
compare quantisation, direction bits), and answers with feedback frames (its two encoder counters) and status
frames (state, fault reason, bus voltage, temperature, rejected commands). Behind the registers is a world
(:class:`~mwomr.host_sim.world.World`, built by :func:`~mwomr.host_sim.world.make_world`), stepped exactly as
:class:`~mwomr.hal.loopback.LoopbackHal` steps it, so a lockstep run over the bus reproduces the loopback run with
the same seed (the ``can`` HAL rounds duties to the PWM step before packing them, so the compare values are the
loopback's too).

Node state machine (``DriverState``)::

    BOOT --first status frame sent--> DISABLED                       (ready: the firmware's start-up handshake)
    DISABLED/BOOT --valid command, Mode ENABLE--> ENABLED           duties applied
    ENABLED --valid command, Mode DISABLE or CLEAR_FAULT--> DISABLED   duty 0
    ENABLED --no valid command for can.node_command_timeout_ms--> FAULT (WatchdogTimeout), duty 0, latched
    any --rejected commands beyond can.command_error_limit per can.command_error_window_ms--> FAULT (CommandErrors)
    FAULT --the clear exchange: CLEAR_FAULT request, then at once its confirmation--> DISABLED  (the only way out)

The clear exchange (``codec.clear_words``): a valid CLEAR_FAULT command carrying (CLEAR_REQUEST_RAW, the node's
fault code), then, as the very next valid command (alive counter one step on) within
``can.clear_confirm_timeout_ms``, one carrying (CLEAR_CONFIRM_RAW, the code's complement). Anything else in between
cancels it. A single frame, forged or random, cannot complete it; a flood of random frames passes the E2E check
once in about 1365 frames and then matches a request's 32 bits once in 2^32 more.

Two timing modes
----------------
* **lockstep**: the plant advances one period per command frame *pair*, so runs are deterministic. A pair ends
  with DRV1's command frame, or with DRV0's next frame when DRV1's went missing. Both nodes answer each pair with
  a feedback frame after the step; status frames go out every ``STATUS_PERIOD_S / loop.period_s`` pairs. A node
  whose command is missing from a pair counts a missed period. A pair after which neither node is ENABLED (the
  firmware's configure and teardown pairs, or both nodes in FAULT) is answered without a step: no loop cycle is
  running then, as in the loopback backend, whose plant moves only on the loop's tick. So a lockstep run
  reproduces the loopback run with the same seed exactly (``tests/tools/test_hil.py``). With no pairs at all the nodes'
  time stands still, so the watchdog also trips after ``can.lockstep_watchdog_ms`` of wall-clock time without a
  valid command, and status frames go out every 10 ms of wall-clock time as a heartbeat.
* **realtime**: the plant runs at ``1 / loop.period_s`` on the wall clock (absolute deadlines; a late tick is
  caught up, at most 20 periods at once, and counted as an overrun). A node applies an accepted duty at once and
  answers every command frame with a feedback frame at once (the command acts as a SYNC, as CANopen's synchronous
  PDOs do), carrying the counters of the last tick. A node whose commands have stopped for the watchdog time
  sends its feedback every tick instead, so the firmware still sees it and its FAULT flag. Status every 10 ms.

The watchdog counts periods in which a node received no *valid* command (a frame with a bad CRC or counter does
not feed it), as ODrive's axis watchdog and VESC's CAN timeout do; after ``can.node_command_timeout_ms`` (default
100 ms, converted into periods once) an enabled node zeroes its duty, goes to FAULT with reason
``WATCHDOG_TIMEOUT``, sends its status at once and stays there until the clear exchange.

Nothing the bus layer raises stops a node: a send or a receive that raises (python-can's ``CanOperationError`` for
a malformed UDP datagram, ``ENETDOWN`` when vcan0 goes down, any other exception of the interface) is counted in
``bus_errors`` by type, and the node goes on (its watchdog still runs, so a bus that stays down stops the motors).

Fault injection: a :class:`~mwomr.hal.can.hook.FrameHook` sits between the bus and the nodes' codec in both
directions (``hook=``); :meth:`DriverNodes.restart` is a node crash and reboot.

Where each job lives: :mod:`.driver_state` (the shared state, and how the jobs stack), :mod:`.driver_world` (the
registers and the world), :mod:`.driver_logic` (the state machine and the frames out), :mod:`.driver_responder`
(SecOC), :mod:`.driver_watchdog` (the watchdog and the two timing modes); construction, the receive loop, restart
and the figures here.
"""

from __future__ import annotations

import time
from typing import Any, Callable

from ..firmware.config import Config
from ..firmware.safety import periods_in
from ..hal.can.hook import FrameHook, HookedEnd
from ..hal.can.protocol import N_NODES, STATUS_PERIOD_S, DriverFault, DriverState, Result
from .driver_responder import SecocResponder
from .driver_state import BAD_COUNTER as _BAD_COUNTER
from .driver_state import ENABLED as _ENABLED
from .driver_state import OK as _OK
from .driver_state import DriverNode
from .driver_watchdog import HEARTBEAT_S, MAX_CATCH_UP, Watchdog
from .world import World

__all__ = ["HEARTBEAT_S", "MAX_CATCH_UP", "MODES", "DriverNode", "DriverNodes"]

MODES = ("lockstep", "realtime")


class DriverNodes(Watchdog, SecocResponder):
    """Both driver nodes and the world behind them, on one python-can bus.

    Parameters
    ----------
    cfg : Config
        Validated configuration (firmware, ``plant`` and ``can`` sections).
    bus : can.BusABC
        Open bus; the caller owns it. Give it a receive filter for :data:`CMD_IDS` (other IDs are ignored anyway).
    world : World
        The plant behind its register model, from :func:`~mwomr.host_sim.world.make_world` (with the seed and the
        scenario's start pose). The nodes configure its registers at once and own it from then on.
    mode : {"lockstep", "realtime"}
    hook : FrameHook, optional
        Between the bus and the nodes' codec (fault injection).
    events : callable, optional
        Called with a dict for each notable event (state changes, watchdog trips).
    clock : callable
        Wall clock [s] (``time.monotonic``); a test may pass its own.
    """

    def __init__(
        self,
        cfg: Config,
        bus: Any,
        world: World,
        mode: str = "lockstep",
        hook: FrameHook | None = None,
        events: Callable[[dict[str, Any]], None] | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if mode not in MODES:
            raise ValueError(f"mode = {mode!r}: must be one of {', '.join(MODES)}")
        c = cfg.can
        self.cfg = cfg
        self.bus = bus
        self.mode = mode
        self.lockstep = mode == "lockstep"
        self.hook = hook
        self.recorder = None  # the nodes keep no frame log (HookedEnd records when there is one)
        self.events = events
        self.clock = clock
        self.period_s = float(cfg.loop.period_s)
        # The command timeout, once in node periods: wall-clock periods in real time, command pairs in lockstep.
        self.watchdog_periods = max(1, periods_in(float(c.node_command_timeout_ms), self.period_s))
        self.error_limit = float(c.command_error_limit)
        # The COMMAND_ERRORS bucket drains error_limit frames per window, one period's share per period.
        self.error_drain = self.error_limit * self.period_s / (float(c.command_error_window_ms) * 1e-3)
        self.clear_timeout_s = float(c.clear_confirm_timeout_ms) * 1e-3
        self.lockstep_watchdog_s = float(c.lockstep_watchdog_ms) * 1e-3
        self.status_every = max(1, int(round(STATUS_PERIOD_S / self.period_s)))
        self.bus_voltage_V = float(cfg.drive.supply_voltage_V)
        self.temperature_degC = float(c.node_temperature_degC)
        self.max_delta = int(c.e2e_max_delta)
        self.world = world
        self.plant = world.plant
        self.fpga = world.fpga
        self._wheels = tuple(world.fpga.wheels)
        self.cmd_duties = [0.0] * 4  # last accepted command duties, by wheel (written by the NodeRx objects)
        # SecOC (issue 17): each node's keys, epoch and secured streams; None for the classic protocol.
        self.secoc = bool(c.secoc)
        self._sec = tuple(self._security(n) for n in range(N_NODES)) if self.secoc else (None,) * N_NODES
        self.nodes = tuple(DriverNode(n, self.cmd_duties, self.max_delta, self._sec[n]) for n in range(N_NODES))
        self._counts = [0] * 4
        self._pwm_top = 0
        self._setup_fpga()
        # The beacon node (host_sim/can_beacon.py): the world's fixes on the bus, where the HAL takes them from it.
        self.beacon = None
        if bool(c.beacon_frame) and world.beacons is not None and world.beacon_link is None:
            from .can_beacon import CanBeaconNode

            self.beacon = CanBeaconNode(world.beacons, self._send)
            world.beacon_link = self.beacon
        self.periods = 0  # plant periods simulated
        self.overruns = 0
        self.frames_received = 0
        self.frames_sent = 0
        self.send_errors = 0
        self.bus_errors = {}  # exceptions from the bus layer (send or receive), by type, survived
        self.ignored_frames = 0
        self._status_countdown = 0
        now = clock()
        self._next_tick = now + self.period_s
        self._last_pair_wall = now
        self._last_status_wall = -1e9

    # -- a node's crash and reboot ------------------------------------------------------------------------------------
    def restart(self, index: int) -> None:
        """A node crash and reboot: its protocol state, counters and duty start again (the plant keeps moving)."""
        old = self.nodes[index]
        sec = old.sec
        if sec is not None:
            sec.reboot()  # a new epoch, claimed durably; the command stream waits for the sync exchange
        node = DriverNode(index, self.cmd_duties, self.max_delta, sec)
        node.rejected = 0
        self.nodes = tuple(node if n == index else self.nodes[n] for n in range(N_NODES))
        self._apply_node(node)
        self._restart_counters(node)
        if self.events is not None:
            self.events({"event": "restart", "node": index, "period": self.periods,
                         "watchdog_trips_before": old.watchdog_trips})
        # The boot announcement (as CANopen's boot-up message): a status frame in BOOT at once, before any feedback,
        # so that the firmware knows the counters restarted and does not read the jump as motion.
        self._send_status(node)

    # -- receiving ---------------------------------------------------------------------------------------------------
    def _recv(self, timeout_s: float) -> Any:
        """``bus.recv`` that never raises: an exception is counted and is no frame (a short pause after it, so that
        a bus that is down does not turn the wait into a busy loop)."""
        try:
            return self.bus.recv(timeout_s)
        except Exception as exc:  # noqa: BLE001 - a malformed datagram, a bus gone down: counted, survived
            self._bus_error(exc)
            if timeout_s > 0.0:
                time.sleep(min(timeout_s, 1e-3))
            return None

    #: One frame from the bus, from outside (a test or a study feeding frames): counted, through the hook, decoded.
    handle = HookedEnd._handle

    def _decode(self, msg: Any) -> None:
        self._frame(msg)  # through the attribute: a study may replace _frame on one instance (attack_matrix)

    def _frame(self, msg: Any) -> None:
        if msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame:
            self.ignored_frames += 1
            return
        aid = msg.arbitration_id
        if aid == 0x110:
            node = self.nodes[0]
        elif aid == 0x111:
            node = self.nodes[1]
        elif self.secoc and 0x180 <= aid <= 0x1A1 and (aid & 0x0F) < N_NODES and (aid & 0xF0) in (0x80, 0xA0):
            self._sync_frame(self.nodes[aid & 0x0F], aid, msg.data)
            return
        else:
            self.ignored_frames += 1  # not a command (our own frames looped back, or another node's traffic)
            return
        if node.sec is not None:
            res = self._check_secured(node, msg.data)
        else:
            res = node.rx.decode(aid, msg.data)
        if node.sec is not None:
            pass  # no E2E resynchronisation: the freshness window and the sync exchange do that job
        elif res == _BAD_COUNTER and node.state == _ENABLED:
            res = self._resync(node, aid, msg.data)
        elif res == _OK:
            node.resync_candidate = -1
        if res != _OK:
            node.rejected += 1
            self._command_error(node)
            if self.lockstep:
                # A rejected frame (corrupted, duplicated, replayed) is no command: it must not count as this
                # node's frame of a pair, or a duplicate would step the plant twice in one firmware cycle.
                return
        else:
            # decode() wrote only the command buffer; the PWM changes in _command(), after the previous pair.
            if self.lockstep and node.pending:
                self._complete_pair()  # the other node's frame of the previous pair never came
            self._command(node)
        if self.lockstep:
            node.pending = True
            if self.nodes[0].pending and self.nodes[1].pending:
                self._complete_pair()
        else:
            self._send_feedback(node)

    def poll(self, timeout_s: float = 0.0) -> None:
        """Handle every queued frame (waiting up to ``timeout_s`` for the first), then what is due."""
        recv = self._recv
        msg = recv(timeout_s)
        while msg is not None:
            self._handle(msg)
            msg = recv(0.0)
        if self.hook is not None:
            self._hook_pending(self.hook)
        self.service()

    def run(self, should_stop: Callable[[], bool], max_wait_s: float = 0.01) -> None:
        """Serve the bus until ``should_stop()`` is true (checked at least every ``max_wait_s``)."""
        clock = self.clock
        recv = self._recv
        hook = self.hook
        while not should_stop():
            due = self.service()
            wait = due - clock()
            if wait > max_wait_s:
                wait = max_wait_s
            msg = recv(wait if wait > 0.0 else 0.0)
            while msg is not None:
                self._handle(msg)
                if not self.lockstep and clock() >= self._next_tick:
                    break  # a tick is due: serve it before the rest of the queue
                msg = recv(0.0)
            if hook is not None:
                self._hook_pending(hook)

    # -- figures -----------------------------------------------------------------------------------------------------
    def stats(self) -> dict[str, Any]:
        nodes = []
        for node in self.nodes:
            r = node.rx.results
            nodes.append({
                "state": DriverState(node.state).name,
                "fault": DriverFault(node.fault).name,
                "commands_accepted": node.commands_accepted,
                "commands_rejected": node.rejected,
                "rejected_by_reason": {res.name: r[res] for res in Result if res is not Result.OK and r[res]},
                "commands_lost": node.rx.command.e2e.lost,
                "watchdog_trips": node.watchdog_trips,
                "faults_cleared": node.clears,
                "command_resyncs": node.resyncs,
                "clears_refused": node.clear_refused,
                "feedback_sent": node.feedback_sent,
                "status_sent": node.status_sent,
                "secoc": None if node.sec is None else self._secoc_stats(node),
            })
        return {
            "mode": self.mode,
            "periods": self.periods,
            "plant_time_s": self.periods * self.period_s,
            "overruns": self.overruns,
            "frames_received": self.frames_received,
            "frames_sent": self.frames_sent,
            "send_errors": self.send_errors,
            "bus_errors": dict(self.bus_errors),
            "watchdog_ms": self.watchdog_periods * self.period_s * 1e3,
            "ignored_frames": self.ignored_frames,
            "pose": list(self.plant.pose),
            "duty_seen": [self.fpga.duty_seen(i) for i in range(4)],
            "nodes": nodes,
            "beacon": None if self.beacon is None else self.beacon.stats(),
        }
