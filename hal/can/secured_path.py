"""The ``can`` backend's secured path (SecOC, ``can.secoc = true``; the protocol is :mod:`.secoc`'s).

* the secured messages, built once: the CAN FD command frames and each node's SyncRequest and SyncConfirm;
* the secured receipt (:meth:`SecuredPath._check_secured`): freshness and MAC first, then only an ``OK`` frame's
  payload is decoded into the receive state the classic codec fills; sync responses answered at once;
* the sync exchange's start and retries (after a lost link, and a confirm the node has not acknowledged);
* the invalid-MAC budget (a latched COMMAND_ERRORS stop), the per-node freshness alarm, and the epoch file.
"""

from __future__ import annotations

import time
from typing import Any, Sequence

from ...firmware.safety import FaultReason
from ..base import HalError
from .classic_path import ClassicPath
from .link import OK as _OK
from .link import SEC_BAD_FRESHNESS as _SEC_BAD_FRESHNESS
from .link import SEC_BAD_MAC as _SEC_BAD_MAC
from .link import SEC_NOT_SYNCED as _SEC_NOT_SYNCED
from .link import SEC_OK as _SEC_OK
from .link import WRONG_ID as _WRONG_ID
from .protocol import CMD_IDS, N_NODES, feedback_body, status_body

_SYNC_CONFIRM_WAIT_S = 0.1  # [s] a synchronised node that has not said CmdSynced by then is asked again


class SecuredPath(ClassicPath):
    """SecOC for :class:`~.backend.CanHal` (see :mod:`.link` for how the jobs stack)."""

    def _build_secured(self, c: Any, message: Any) -> None:
        """The firmware's keys and secured streams (``c``: the ``can`` section), and the CAN FD messages of the
        command frames and the sync exchange, made once with ``message`` (``can.Message`` or ``CanFrame``)."""
        from .secoc.endpoints import FirmwareSecurity, SecocSetupError

        try:
            self.sec = FirmwareSecurity(c)
        except SecocSetupError as exc:
            raise HalError(f"can: {exc}") from None
        cmd_len = self.sec.cmd_tx[0].layout.length
        self._cmd_msgs = tuple(
            message(arbitration_id=CMD_IDS[n], is_extended_id=False, is_rx=False, dlc=cmd_len,
                    data=bytearray(cmd_len), is_fd=True, bitrate_switch=True)
            for n in range(N_NODES)
        )
        self._sync_msgs = tuple(
            (message(arbitration_id=i.request_tx.layout.frame_id, is_extended_id=False, is_rx=False,
                     dlc=len(i.request_buf), data=i.request_buf, is_fd=True, bitrate_switch=True),
             message(arbitration_id=i.confirm_tx.layout.frame_id, is_extended_id=False, is_rx=False,
                     dlc=len(i.confirm_buf), data=i.confirm_buf, is_fd=True, bitrate_switch=True))
            for i in self.sec.sync
        )

    def _clear_secured(self) -> None:
        """After a completed clear exchange: the invalid-MAC budgets' windows and the freshness alarms start over."""
        if self.sec is None:
            return
        for budget in self.sec.budgets:
            budget.clear()
        for n in range(N_NODES):
            self.freshness_alarm[n] = False
            self._stale_bucket[n] = 0.0

    def _start_sync(self, n: int) -> None:
        """Begin the sync exchange with node ``n`` (a fresh nonce): at start-up, and when its link was lost."""
        now = time.monotonic()
        self._sync_t[n] = now
        self.cmd_synced[n] = False
        assert self.sec is not None  # only called with can.secoc on
        self.sec.sync[n].start(now)
        self._sync_msgs[n][0].timestamp = time.time()
        self._send(self._sync_msgs[n][0])

    def _sync_in_progress(self, n: int) -> bool:
        """Node ``n``'s exchange is under way: its response awaited, or its confirm sent and not yet acknowledged."""
        from .secoc.sync import InitiatorState

        assert self.sec is not None  # only called with can.secoc on
        st = self.sec.sync[n].state
        return st is InitiatorState.AWAIT_RESPONSE or (st is InitiatorState.SYNCED and not self.cmd_synced[n])

    def _sync_poll(self) -> None:
        """Retries of the sync exchange: a request unanswered for its retry time, a confirm not acknowledged."""
        from .secoc.sync import InitiatorState

        now = time.monotonic()
        assert self.sec is not None  # only called with can.secoc on
        for n in range(N_NODES):
            ini = self.sec.sync[n]
            if ini.state is InitiatorState.AWAIT_RESPONSE:
                if ini.poll(now) is not None:
                    self._sync_msgs[n][0].timestamp = time.time()
                    self._send(self._sync_msgs[n][0])
            elif ini.state is InitiatorState.SYNCED and not self.cmd_synced[n] \
                    and now - self._sync_t[n] > _SYNC_CONFIRM_WAIT_S:
                self.sync_restarts[n] += 1
                self._start_sync(n)

    def _check_secured(self, aid: int, data: Any) -> bool:
        """SecOC receipt (issue 17): the secured frame's checks first (``SecuredRx.check``), then only an ``OK``
        frame's payload is decoded, into the same receive state the classic codec fills. Sync responses are
        handled here (their confirm sent at once). True when the frame is a feedback or status frame to use."""
        sec = self.sec
        assert sec is not None  # only called with can.secoc on
        rx = self.rx
        now = time.monotonic()
        r: int  # a SecResult (an IntEnum) or the codec's WRONG_ID: indexes sec_results either way
        if aid == 0x120 or aid == 0x121:
            n = aid - 0x120
            r = sec.fb_rx[n].check(data, now)
            if r == _SEC_OK:
                fb = rx.feedback[n]
                feedback_body(data, fb)
                fb.e2e.accepted += 1
        elif aid == 0x170 or aid == 0x171:
            n = aid - 0x170
            r = sec.st_rx[n].check(data, now)
            if r == _SEC_OK:
                st = rx.status[n]
                status_body(data, st)
                st.e2e.accepted += 1
                self.cmd_synced[n] = bool(data[7] & 1)
                self.node_auth_rejected[n] = data[8] | (data[9] << 8)
        elif aid == 0x190 or aid == 0x191:
            n = aid - 0x190
            r, confirm = sec.sync[n].on_response(data, now)
            r = int(r)
            if confirm is not None:
                self._sync_t[n] = now
                self._sync_msgs[n][1].timestamp = time.time()
                self._send(self._sync_msgs[n][1])
            self.sec_results[r] += 1
            if r == _SEC_BAD_MAC:
                self._auth_budget(n)
            return False
        else:
            n = -1
            r = _WRONG_ID
        self.sec_results[r] += 1
        if r == _SEC_OK:
            rx.results[_OK] += 1
            return True
        if r == _SEC_BAD_MAC:
            self._auth_budget(n)
        elif (r == _SEC_BAD_FRESHNESS or r == _SEC_NOT_SYNCED) and n >= 0:
            self._stale(n)
        return False

    def _auth_budget(self, n: int) -> None:
        """A MAC failure on node ``n``'s key: past the invalid-MAC budget, a latched safe stop."""
        assert self.sec is not None  # only called with can.secoc on
        b = self.sec.budgets[n]
        if b.tripped and not self.device_fault:
            if b.worn_out:
                text = (f"DRV{n}: invalid-MAC lifetime bound reached ({b.total} of {b.lifetime_limit} frames "
                        "failing authentication under these keys): the keys are retired, generate new ones")
            else:
                text = (f"DRV{n}: invalid-MAC budget tripped ({b.limit} frames failing authentication within "
                        f"can.invalid_mac_window_ms: forged frames on the bus)")
            self._latch(FaultReason.COMMAND_ERRORS, text)
            self._persist()  # the lifetime count survives a crash after the trip: at most `limit` lost per trip

    def _stale(self, n: int) -> None:
        """A secured frame of node ``n`` refused for its freshness: past the limit, the node's freshness alarm."""
        b = self._stale_bucket[n] + 1.0
        self._stale_bucket[n] = b
        if b > self._stale_limit and not self.freshness_alarm[n]:
            self.freshness_alarm[n] = True
            self.freshness_alarms[n] += 1

    def _persist(self) -> None:
        """Write the SecOC counters to the epoch file; a failure latches a fault, never raises into the loop."""
        if self.sec is None:
            return
        from .secoc.endpoints import SecocSetupError

        try:
            self.sec.persist()
        except SecocSetupError as exc:
            self.persist_errors += 1
            self._latch(FaultReason.HAL_ERROR, f"can: {exc}")

    def _secoc_stats(self) -> dict[str, Any] | None:
        sec = self.sec
        if sec is None:
            return None
        from .secoc.secured import SecResult

        def by_reason(results: Sequence[int]) -> dict[str, int]:
            return {r.name: results[r] for r in SecResult if results[r]}

        return {
            "epoch": sec.epoch,
            "persist_errors": self.persist_errors,
            "results": by_reason(self.sec_results),
            "nodes": [{
                "feedback": by_reason(sec.fb_rx[n].results),
                "status": by_reason(sec.st_rx[n].results),
                "sync_response": by_reason(sec.sync[n].response_rx.results),
                "sync_requests": sec.sync[n].requests,
                "sync_stale": sec.sync[n].stale,
                "sync_restarts": self.sync_restarts[n],
                "sync_rollbacks": sec.sync[n].rollbacks,
                "refused_for_freshness": {
                    "feedback": {r.name: sec.fb_rx[n].results[r] for r in (SecResult.BAD_FRESHNESS,
                                                                            SecResult.NOT_SYNCED)},
                    "status": {r.name: sec.st_rx[n].results[r] for r in (SecResult.BAD_FRESHNESS,
                                                                        SecResult.NOT_SYNCED)},
                },
                "freshness_alarm": self.freshness_alarm[n],
                "freshness_alarms": self.freshness_alarms[n],
                "sessions": sec.sync[n].sessions,
                "invalid_mac_total": sec.budgets[n].total,
                "invalid_mac_lifetime_limit": sec.budgets[n].lifetime_limit,
                "invalid_mac_worn_out": sec.budgets[n].worn_out,
                "invalid_mac_tripped": sec.budgets[n].tripped,
                "cmd_synced": self.cmd_synced[n],
                "node_auth_rejected": self.node_auth_rejected[n],
            } for n in range(N_NODES)],
        }
