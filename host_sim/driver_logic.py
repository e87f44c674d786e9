"""The simulated driver nodes' logic: the state machine (``DriverState``), the clear exchange, the command counter's
resync after a gap, the COMMAND_ERRORS bucket, and the feedback and status frames each node sends.

The state machine and the clear exchange are described in :mod:`.driver_node`'s docstring."""

from __future__ import annotations

import time
from typing import Any

from ..hal.can.hook import HookedEnd
from ..hal.can.protocol import DriverFault, DriverState, clear_words, pack_feedback, pack_status
from .driver_state import BAD_COUNTER as _BAD_COUNTER
from .driver_state import BOOT as _BOOT
from .driver_state import CLEAR_FAULT as _CLEAR_FAULT
from .driver_state import DISABLED as _DISABLED
from .driver_state import ENABLE as _ENABLE
from .driver_state import ENABLED as _ENABLED
from .driver_state import F_CMD_FRESH as _F_CMD_FRESH
from .driver_state import F_ENABLED as _F_ENABLED
from .driver_state import F_FAULT as _F_FAULT
from .driver_state import FAULT as _FAULT
from .driver_state import OK as _OK
from .driver_state import DriverNode
from .driver_world import WorldCoupling


class NodeLogic(WorldCoupling, HookedEnd):
    """Each node's state machine and its frames out (see :mod:`.driver_state` for how the jobs stack)."""

    # -- sending -----------------------------------------------------------------------------------------------------
    def _hook_now(self) -> float:
        return self.clock()

    def _put(self, msg: Any) -> None:
        msg.timestamp = time.time()
        try:
            self.bus.send(msg, timeout=0.0)
        except Exception as exc:  # noqa: BLE001 - whatever the bus layer raises, the node goes on (counted)
            self.send_errors += 1
            self._bus_error(exc)
            return
        self.frames_sent += 1

    def _send_feedback(self, node: DriverNode) -> None:
        if node.sec is not None and not node.sec.responder.may_send(self.clock()):
            return  # silent until a session is confirmed (see _send_status)
        f = self.fpga
        a, b = node.wheels
        counts = self._counts
        counts[a] = f.read(self._wheels[a].counter)
        counts[b] = f.read(self._wheels[b].counter)
        flags = 0
        if node.state == _ENABLED:
            flags |= _F_ENABLED
        elif node.state == _FAULT:
            flags |= _F_FAULT
        if node.cmd_fresh:
            flags |= _F_CMD_FRESH
        node.cmd_fresh = False
        pack_feedback(node.fb_msg.data, node.index, counts, flags, node.fb_tx)
        if node.sec is not None and node.sec.fb_tx.protect(node.fb_msg.data) < 0:
            return  # freshness exhausted in this boot: never reuse a value
        self._send(node.fb_msg)
        node.feedback_sent += 1

    def _send_status(self, node: DriverNode) -> None:
        if node.sec is not None and not node.sec.responder.may_send(self.clock()):
            # SecOC: a node sends no secured frame without a confirmed session (issue 22: from its SyncResponse
            # until the firmware's SyncConfirm, and in a boot before any). Its frames would otherwise reach a
            # firmware that holds another session key (its own new one, or none of this boot's), fail the MAC and
            # trip the invalid-MAC budget: a reboot would read as an attack. Silent, it reads as lost feedback,
            # which the firmware answers with the sync exchange after can.resync_after_ms.
            return
        data = node.st_msg.data
        pack_status(data, node.state, node.fault, self.bus_voltage_V, self.temperature_degC,
                    node.rejected, node.st_tx)
        sec = node.sec
        if sec is not None:
            data[7] = 1 if sec.responder.cmd_synced else 0  # CmdSynced (mwomr_fd.dbc)
            a = sec.auth_rejected
            a = a if a < 0xFFFF else 0xFFFF
            data[8] = a & 0xFF
            data[9] = a >> 8
            if sec.st_tx.protect(data) < 0:
                return
        self._send(node.st_msg)
        node.status_sent += 1
        if node.state == _BOOT:
            self._set_state(node, _DISABLED, int(DriverFault.NONE))

    def _send_status_all(self) -> None:
        for node in self.nodes:
            self._send_status(node)
        self._last_status_wall = self.clock()

    def _status_due(self) -> None:
        self._status_countdown -= 1
        if self._status_countdown <= 0:
            self._status_countdown = self.status_every
            self._send_status_all()

    # -- state -------------------------------------------------------------------------------------------------------
    def _set_state(self, node: DriverNode, state: int, fault: int) -> None:
        if state == node.state and fault == node.fault:
            return
        node.state = state
        node.fault = fault
        self._apply_node(node)
        if self.events is not None:
            self.events({"event": "state", "node": node.index, "state": DriverState(state).name,
                         "fault": DriverFault(fault).name, "period": self.periods})

    def _command(self, node: DriverNode) -> None:
        """A valid command was accepted: the mode moves the state machine; the duties reach the PWM if ENABLED."""
        cmd = node.rx.command
        mode = cmd.mode
        node.commands_accepted += 1
        node.valid_in_period = True
        node.cmd_fresh = True
        node.missed = 0
        now = self.clock()
        node.last_valid_wall = now
        if node.state == _FAULT:
            self._clear_exchange(node, mode, cmd.raw_a, cmd.raw_b, cmd.counter, now)
            return
        self._set_state(node, _ENABLED if mode == _ENABLE else _DISABLED, int(DriverFault.NONE))
        self._apply_node(node)

    def _clear_exchange(self, node: DriverNode, mode: int, raw_a: int, raw_b: int, counter: int, now: float) -> None:
        """A valid command to a node in FAULT: only the clear exchange (module docstring) leaves FAULT."""
        pending = node.clear_pending
        node.clear_pending = -1  # whatever this frame is, a pending request is used up by it
        if mode != _CLEAR_FAULT:
            return
        code = node.fault
        if (raw_a, raw_b) == clear_words(code, confirm=False):
            node.clear_pending = counter
            node.clear_deadline = now + self.clear_timeout_s
            return
        if pending >= 0 and (raw_a, raw_b) == clear_words(code, confirm=True) \
                and counter == (pending + 1) & 0x0F and now <= node.clear_deadline:
            node.clears += 1
            node.error_bucket = 0.0
            if node.sec is not None:
                node.sec.budget.clear()
            self._set_state(node, _DISABLED, int(DriverFault.NONE))
            return
        node.clear_refused += 1

    def _command_error(self, node: DriverNode) -> None:
        """A rejected command: into the COMMAND_ERRORS bucket; past the limit the node latches FAULT."""
        node.error_bucket += 1.0
        if node.error_bucket > self.error_limit and node.state != _FAULT:
            self._set_state(node, _FAULT, int(DriverFault.COMMAND_ERRORS))
            self._send_status(node)

    def _resync(self, node: DriverNode, aid: int, data: Any) -> int:
        """A CRC-valid command whose alive counter jumped the window, to an ENABLED node: after a gap (frames lost
        in a silence, a firmware stall) every later command would fail the counter and trip the watchdog. So,
        as AUTOSAR E2E's resynchronisation does, two frames in sequence past the jump restart the window: the
        second is accepted. A lone random frame that passes the CRC cannot do it (its successor must pass the CRC
        too and carry exactly the next counter), and a node not ENABLED never resyncs (FAULT needs the clear
        exchange, DISABLED waits for the firmware's own counters)."""
        ctr = data[1] & 0x0F
        cand = node.resync_candidate
        if cand >= 0 and ctr == (cand + 1) & 0x0F:
            node.resync_candidate = -1
            node.rx.command.e2e.reset()
            res = node.rx.decode(aid, data)
            if res == _OK:
                node.resyncs += 1
                # One frame, one count: its first decode counted it BAD_COUNTER; it was accepted in the end.
                node.rx.results[_BAD_COUNTER] -= 1
            return res
        node.resync_candidate = ctr
        return _BAD_COUNTER
