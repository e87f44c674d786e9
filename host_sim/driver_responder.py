"""The simulated driver nodes' SecOC responder (``can.secoc = true``): each node's secured commands (freshness and
MAC before the payload), the sync exchange's responder side (SyncRequest answered, SyncConfirm accepted), the
invalid-MAC budget (FAULT with AUTH_FAILURES past it) and the epoch file."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from ..hal.can.protocol import DriverFault, command_body
from .driver_logic import NodeLogic
from .driver_state import FAULT as _FAULT
from .driver_state import OK as _OK
from .driver_state import SEC_BAD_MAC as _SEC_BAD_MAC
from .driver_state import SEC_OK as _SEC_OK
from .driver_state import DriverNode

if TYPE_CHECKING:
    from ..hal.can.secoc.endpoints import NodeSecurity


class SecocResponder(NodeLogic):
    """SecOC for :class:`~.driver_node.DriverNodes` (see :mod:`.driver_state` for how the jobs stack)."""

    def _security(self, n: int) -> NodeSecurity:
        from ..hal.can.secoc.endpoints import NodeSecurity

        return NodeSecurity(self.cfg.can, n)

    def _check_secured(self, node: DriverNode, data: Any) -> int:
        """A secured command (SecOC): freshness and MAC first; only an OK frame's payload is decoded."""
        sec = node.sec
        assert sec is not None  # only called with can.secoc on
        r = int(sec.cmd_rx.check(data, self.clock()))
        if r == _SEC_OK:
            command_body(data, node.rx.command)
            node.rx.results[_OK] += 1
            node.rx.command.e2e.accepted += 1
            return _OK
        if r == _SEC_BAD_MAC:
            self._auth_failed(node)
        return r

    def _auth_failed(self, node: DriverNode) -> None:
        """A MAC failure under this node's key: past the invalid-MAC budget the node latches FAULT (AUTH_FAILURES)."""
        sec = node.sec
        assert sec is not None  # only called with can.secoc on
        if sec.budget.tripped and node.state != _FAULT:
            self._set_state(node, _FAULT, int(DriverFault.AUTH_FAILURES))
            self._persist(node)  # the lifetime count survives a crash after the trip
            self._send_status(node)

    def _persist(self, node: DriverNode) -> None:
        """The node's SecOC counters to its epoch file; a failure is counted, never raised into the node."""
        from ..hal.can.secoc.endpoints import SecocSetupError

        sec = node.sec
        assert sec is not None  # only called with can.secoc on
        try:
            sec.persist()
        except SecocSetupError as exc:
            self._bus_error(exc)

    def _sync_frame(self, node: DriverNode, aid: int, data: Any) -> None:
        """SyncRequest (0x180+n): answer with a SyncResponse; SyncConfirm (0x1A0+n): the command stream synced."""
        sec = node.sec
        assert sec is not None  # only called with can.secoc on
        now = self.clock()
        if aid & 0xF0 == 0x80:
            r, resp = sec.responder.on_request(data, now, node.state)
            if resp is not None:
                self._send(node.resp_msg)
        else:
            r = sec.responder.on_confirm(data, now)
            if r == _SEC_OK:
                self._persist(node)  # the firmware's accepted freshness, before this session is used
                self._send_status(node)  # CmdSynced at once: the firmware's handshake waits for it
        if int(r) == _SEC_BAD_MAC:
            self._auth_failed(node)

    @staticmethod
    def _secoc_stats(node: DriverNode) -> dict[str, Any]:
        from ..hal.can.secoc.secured import SecResult

        sec = node.sec
        assert sec is not None  # only called with can.secoc on
        resp = sec.responder
        return {
            "epoch": sec.epoch,
            "commands": {r.name: sec.cmd_rx.results[r] for r in SecResult if sec.cmd_rx.results[r]},
            "sync_request": {r.name: resp.request_rx.results[r] for r in SecResult if resp.request_rx.results[r]},
            "sync_confirm": {r.name: resp.confirm_rx.results[r] for r in SecResult if resp.confirm_rx.results[r]},
            "cmd_synced": resp.cmd_synced,
            "sessions": resp.sessions,
            "sync_rollbacks": resp.rollbacks,
            "invalid_mac_total": sec.budget.total,
            "invalid_mac_lifetime_limit": sec.budget.lifetime_limit,
            "invalid_mac_worn_out": sec.budget.worn_out,
            "invalid_mac_tripped": sec.budget.tripped,
        }
