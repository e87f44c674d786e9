"""The simulated driver nodes' watchdog and time: a node with no valid command for ``can.node_command_timeout_ms``
trips to FAULT (WATCHDOG_TIMEOUT); a period is a command pair in lockstep and a tick of the wall clock in real time
(:meth:`Watchdog.service`). The two timing modes are described in :mod:`.driver_node`'s docstring."""

from __future__ import annotations

from ..hal.can.protocol import STATUS_PERIOD_S, DriverFault
from .driver_logic import NodeLogic
from .driver_state import ENABLED as _ENABLED
from .driver_state import FAULT as _FAULT
from .driver_state import DriverNode

MAX_CATCH_UP = 20  # [periods] a real-time tick later than this is an overrun: the plant jumps, not replays
HEARTBEAT_S = STATUS_PERIOD_S  # [s] lockstep idle heartbeat on the wall clock


class Watchdog(NodeLogic):
    """The command watchdog and the nodes' periods (see :mod:`.driver_state` for how the jobs stack)."""

    def _trip(self, node: DriverNode) -> None:
        """The driver watchdog: duty to zero, FAULT / WatchdogTimeout, latched; tell the bus at once."""
        node.watchdog_trips += 1
        self._set_state(node, _FAULT, int(DriverFault.WATCHDOG_TIMEOUT))
        if self.lockstep:
            self._send_feedback(node)  # its FAULT flag, as a cycle would carry it
        self._send_status(node)

    def _watchdog_period(self) -> int:
        """End a period for the watchdog: a node with no valid command in it counts a miss, and an ENABLED node
        that reaches ``watchdog_periods`` misses trips. Returns the limit."""
        wd = self.watchdog_periods
        drain = self.error_drain
        for node in self.nodes:
            if node.error_bucket > 0.0:
                node.error_bucket = node.error_bucket - drain if node.error_bucket > drain else 0.0
            if node.valid_in_period:
                node.missed = 0
            else:
                node.missed += 1
                if node.state == _ENABLED and node.missed >= wd:
                    self._trip(node)
            node.valid_in_period = False
        return wd

    def _complete_pair(self) -> None:
        """Lockstep: one period per command pair: watchdog, plant step, both feedback frames, status when due."""
        self._watchdog_period()
        for node in self.nodes:
            node.pending = False
        nodes = self.nodes
        if nodes[0].state == _ENABLED or nodes[1].state == _ENABLED:
            self._step_plant()
        for node in nodes:
            self._send_feedback(node)
        self._status_due()
        self._last_pair_wall = self.clock()

    def _tick(self) -> None:
        """Real time: one period of the wall clock: watchdog, plant step, status when due."""
        wd = self._watchdog_period()
        self._step_plant()
        for node in self.nodes:
            if node.missed >= wd:
                self._send_feedback(node)  # the firmware is silent: keep telling it where we are
        self._status_due()

    def service(self, now: float | None = None) -> float:
        """Do what is due at wall-clock time ``now``; returns when something is next due."""
        if now is None:
            now = self.clock()
        if not self.lockstep:
            period = self.period_s
            if now >= self._next_tick:
                late = int((now - self._next_tick) / period) + 1
                if late > MAX_CATCH_UP:
                    self.overruns += 1
                    for _ in range(MAX_CATCH_UP):
                        self._tick()
                    self._next_tick = now + period
                else:
                    for _ in range(late):
                        self._tick()
                    self._next_tick += late * period
            return self._next_tick
        # Lockstep: the firmware's command pairs are the clock; the wall clock only guards against its silence.
        for node in self.nodes:
            if node.state == _ENABLED and now - node.last_valid_wall >= self.lockstep_watchdog_s:
                self._trip(node)
        if now - self._last_pair_wall >= HEARTBEAT_S and now - self._last_status_wall >= HEARTBEAT_S:
            self._send_status_all()
        return now + 0.5 * HEARTBEAT_S
