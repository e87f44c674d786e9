"""Start-up freshness synchronisation: an authenticated three-way exchange between the firmware and each node.

A receiver that has just started knows no sender's freshness, and a freshness value it is *told* is only as good
as the proof that the telling is new. Each side therefore learns the other's freshness only in answer to a
random challenge (nonce) of its own::

    FW  -> DRVn  SyncRequest    nonce_fw                                     MAC key fw_to_drvN
    DRVn -> FW   SyncResponse   nonce_fw, nonce_n, FV_feedback, FV_status    MAC key drvN_to_fw
    FW  -> DRVn  SyncConfirm    nonce_n, FV_command                          MAC key fw_to_drvN

* On a valid response echoing its pending ``nonce_fw``, the firmware sets its receivers of the node's feedback and
  status to the reported values (each the last FV the node used) and answers with the confirm.
* On a valid confirm echoing its pending ``nonce_n`` (within ``confirm_timeout_s``), the node sets its receiver of
  the commands to ``FV_command`` (the last FV the firmware used). Its status frames then say ``CmdSynced``; the
  firmware's start-up handshake (issue 14) arms only on an authenticated status that says so.
* Nonces are 64 random bits from the operating system (:func:`secrets.token_bytes`), new for every request and
  every response. Sync frames carry no freshness counter of their own: the nonces make them fresh.

What it protects against
------------------------
* **A replayed response or confirm** from an earlier exchange: its nonce is not the pending one, so it is
  refused (``BAD_FRESHNESS``). Without the nonces an attacker could replay an old, lower freshness and so make a
  rebooted receiver accept every frame recorded after it.
* **A forged sync frame**, or one that sets a freshness far ahead to lock a stream out: refused by its MAC.
* **A replayed request**: it costs the node one response (at most one per ``min_interval_s``), whose fresh
  ``nonce_n`` the firmware never confirms. It never un-synchronises a synchronised node: a node leaves its
  receiver as it is until a valid confirm arrives.
* **A rolled-back sender** (its epoch file restored from a backup): the response and the confirm each spend a
  freshness value never used before, and each side keeps, durably in its epoch file, the highest value it has
  accepted from the other in an exchange (``floor_*``, loaded and persisted by :mod:`.endpoints`). A value at or
  below it is refused (``BAD_FRESHNESS``, counted in ``rollbacks``): that sender's keys must be re-provisioned.
  A deleted epoch file is refused before anything is sent (:class:`~.freshness.EpochStore`).
* **A replayed earlier session** (issue 22), even when every epoch file was rolled back together so that no
  floor can tell: an accepted exchange re-keys the command, feedback and status streams with session keys
  derived from the long-term keys and both nonces (:mod:`.kdf`). The firmware switches when it accepts the
  response, the node when it accepts the confirm; between its response and the confirm the node sends nothing
  (:meth:`SyncResponder.may_send`), so no frame under the old key reaches a firmware that has switched. A frame
  of an earlier session fails the MAC.

What it does not protect against: denial of service. A replayed SyncRequest makes a node answer and fall
silent until a confirm (``confirm_timeout_s``); unconfirmed, it ends its session, so the firmware sees the node's
feedback stop and runs the exchange again after ``can.resync_after_ms``. An attacker who floods or corrupts the
bus can keep the exchange from completing; the firmware then reports the node missing at its boot timeout
(issue 14) and the robot does not arm, which is the safe outcome.

The state machines below do no I/O and read no clock: the caller passes ``now_s`` and sends the frames they
return (buffers they own, reused). Standard library only: this runs on the target.
"""

from __future__ import annotations

import enum
import secrets
import struct

from .freshness import EXHAUSTED, FV_MASK
from .kdf import session_key
from .secured import LAYOUTS, BAD_FRESHNESS, OK, SecResult, SecuredLayout, SecuredRx, SecuredTx

__all__ = [
    "SYNC_VERSION", "SyncLayouts", "sync_layouts", "InitiatorState", "ResponderState",
    "SyncInitiator", "SyncResponder", "pack_request", "pack_response", "pack_confirm",
]

SYNC_VERSION = 1  # byte 1 [7:4] of request and confirm
NONCE_BYTES = 8
_U64 = struct.Struct("<Q")

# Byte offsets (the DBC mwomr_fd.dbc says the same).
REQ_NONCE = 2  # SyncRequest: 2..9 nonce_fw
RESP_NONCE_FW = 2  # SyncResponse: 2..9 nonce_fw echoed, 10..17 nonce_n, 18..25 FV_feedback, 26..33 FV_status
RESP_NONCE_NODE = 10
RESP_FV_FEEDBACK = 18
RESP_FV_STATUS = 26
CONF_NONCE = 2  # SyncConfirm: 2..9 nonce_n echoed, 10..17 FV_command
CONF_FV_COMMAND = 10


class SyncLayouts:
    """The three sync messages of one node."""

    __slots__ = ("request", "response", "confirm")

    def __init__(self, request: SecuredLayout, response: SecuredLayout, confirm: SecuredLayout) -> None:
        self.request = request
        self.response = response
        self.confirm = confirm


def sync_layouts(node: int) -> SyncLayouts:
    """The SyncRequest, SyncResponse and SyncConfirm layouts of ``node`` (0 or 1)."""
    by_name = {m.name: m for m in LAYOUTS}
    p = f"DRV{node}_"
    try:
        return SyncLayouts(by_name[p + "SyncRequest"], by_name[p + "SyncResponse"], by_name[p + "SyncConfirm"])
    except KeyError:
        raise ValueError(f"node = {node!r}: no sync messages (nodes 0 and 1)") from None


def _checked_layouts(node: int, request: SecuredTx | SecuredRx, confirm: SecuredTx | SecuredRx,
                     response: SecuredTx | SecuredRx) -> SyncLayouts:
    """``node``'s sync layouts, once each side's request, confirm and response endpoints are of them (ValueError)."""
    lay = sync_layouts(node)
    for obj, want in ((request, lay.request), (confirm, lay.confirm), (response, lay.response)):
        if obj.layout != want:
            raise ValueError(f"node {node}: {obj.layout.name} given where {want.name} belongs")
    return lay


def _same(a: bytearray | bytes, data: bytes | bytearray | memoryview, at: int) -> bool:
    return all(a[i] == data[at + i] for i in range(NONCE_BYTES))


def pack_request(buf: bytearray, nonce_fw: bytes, tx: SecuredTx) -> None:
    """Fill and seal a SyncRequest into ``buf`` (16 bytes)."""
    buf[:] = bytes(len(buf))
    buf[1] = SYNC_VERSION << 4
    buf[REQ_NONCE:REQ_NONCE + NONCE_BYTES] = nonce_fw
    tx.protect_static(buf)


def pack_response(buf: bytearray, state: int, nonce_fw: bytes | bytearray | memoryview, nonce_node: bytes,
                  fv_feedback: int, fv_status: int, tx: SecuredTx) -> None:
    """Fill and seal a SyncResponse into ``buf`` (48 bytes); ``state`` is the node's DriverState (4 bits)."""
    buf[:] = bytes(len(buf))
    buf[1] = (state & 0x0F) << 4
    buf[RESP_NONCE_FW:RESP_NONCE_FW + NONCE_BYTES] = bytes(nonce_fw[:NONCE_BYTES])
    buf[RESP_NONCE_NODE:RESP_NONCE_NODE + NONCE_BYTES] = nonce_node
    _U64.pack_into(buf, RESP_FV_FEEDBACK, fv_feedback)
    _U64.pack_into(buf, RESP_FV_STATUS, fv_status)
    tx.protect_static(buf)


def pack_confirm(buf: bytearray, nonce_node: bytes | bytearray | memoryview, fv_command: int, tx: SecuredTx) -> None:
    """Fill and seal a SyncConfirm into ``buf`` (24 bytes)."""
    buf[:] = bytes(len(buf))
    buf[1] = SYNC_VERSION << 4
    buf[CONF_NONCE:CONF_NONCE + NONCE_BYTES] = bytes(nonce_node[:NONCE_BYTES])
    _U64.pack_into(buf, CONF_FV_COMMAND, fv_command)
    tx.protect_static(buf)


class InitiatorState(enum.Enum):
    IDLE = "idle"
    AWAIT_RESPONSE = "await_response"
    SYNCED = "synced"  # response accepted, confirm sent (the node's CmdSynced status flag confirms its side)
    FAILED = "failed"  # no valid response within timeout_s


class SyncInitiator:
    """The firmware's side of the exchange with one node.

    Parameters
    ----------
    node : int
    request_tx, confirm_tx : SecuredTx
        Senders of the node's SyncRequest and SyncConfirm (key ``fw_to_drvN``).
    response_rx : SecuredRx
        Receiver of the node's SyncResponse (key ``drvN_to_fw``).
    feedback_rx, status_rx : SecuredRx
        The firmware's receivers of the node's feedback and status: what a valid response synchronises.
    command_tx : SecuredTx
        The firmware's sender of the node's commands: its last FV goes into the confirm.
    retry_s : float
        [s] a new request (new nonce) when no valid response came within this time; each further unanswered
        request waits twice as long as the one before, up to ``retry_max_s`` (exponential backoff). A fixed
        retry shorter than the node's answer time never synchronises: every answer arrives after the next
        request and is refused as stale (real time at a load of 17 on 2 cores: 117 requests, 116 refused answers).
    retry_max_s : float
        [s] the longest wait between two requests (at least ``retry_s``; at most ``timeout_s``).
    timeout_s : float
        [s] give up (FAILED) after this long without a valid response: the boot timeout's share for this node.
    keys : (bytes, bytes), optional
        The long-term keys ``(fw_to_drvN, drvN_to_fw)``: each accepted exchange re-keys the command, feedback and
        status streams with session keys derived from them and both nonces (:mod:`.kdf`). None keeps the
        long-term keys on the data frames (no session binding: unit tests of the exchange alone).

    Attributes
    ----------
    state : InitiatorState
    requests, stale, rollbacks, sessions : int
        Requests sent; responses refused for their nonce; responses refused as a rollback; exchanges accepted.
    floor_feedback, floor_status : int
        The highest feedback and status freshness values accepted from the node in an exchange, earlier runs
        included (the caller loads and persists them, :class:`~.freshness.EpochStore`): a response offering a
        value at or below them is a rolled-back node and is refused.
    """

    def __init__(self, node: int, request_tx: SecuredTx, confirm_tx: SecuredTx, response_rx: SecuredRx,
                 feedback_rx: SecuredRx, status_rx: SecuredRx, command_tx: SecuredTx,
                 retry_s: float = 0.020, timeout_s: float = 2.0,
                 keys: tuple[bytes, bytes] | None = None, retry_max_s: float = 0.320) -> None:
        if not 0.0 < retry_s <= timeout_s or timeout_s != timeout_s or timeout_s == float("inf"):
            raise ValueError(f"sync retry_s = {retry_s!r}, timeout_s = {timeout_s!r}: need 0 < retry_s <= "
                             "timeout_s < inf [s]")
        if not retry_max_s == retry_max_s or retry_max_s <= 0.0:  # NaN or not positive
            raise ValueError(f"sync retry_max_s = {retry_max_s!r}: must be > 0 [s]")
        lay = _checked_layouts(node, request_tx, confirm_tx, response_rx)
        self.node = node
        self.request_tx = request_tx
        self.confirm_tx = confirm_tx
        self.response_rx = response_rx
        self.feedback_rx = feedback_rx
        self.status_rx = status_rx
        self.command_tx = command_tx
        self.retry_s = float(retry_s)
        self.timeout_s = float(timeout_s)
        self.retry_max_s = min(max(float(retry_max_s), self.retry_s), self.timeout_s)
        self.wait_s = self.retry_s  # [s] the wait after the last request sent
        self.state = InitiatorState.IDLE
        self.request_buf = bytearray(lay.request.length)
        self.confirm_buf = bytearray(lay.confirm.length)
        self._nonce = bytes(NONCE_BYTES)
        self._started_s = 0.0
        self._next_s = 0.0
        self.requests = 0
        self.stale = 0
        self.rollbacks = 0
        self.sessions = 0
        self.keys = keys
        self.floor_feedback = -1
        self.floor_status = -1
        self.node_state = -1  # the DriverState the node reported in its last valid response

    def start(self, now_s: float) -> bytearray:
        """Begin (or begin again): a SyncRequest with a new nonce, to send now."""
        self._started_s = now_s
        self.state = InitiatorState.AWAIT_RESPONSE
        self.wait_s = self.retry_s
        return self._request(now_s)

    def _request(self, now_s: float) -> bytearray:
        self._nonce = secrets.token_bytes(NONCE_BYTES)
        pack_request(self.request_buf, self._nonce, self.request_tx)
        self._next_s = now_s + self.wait_s
        self.requests += 1
        return self.request_buf

    def poll(self, now_s: float) -> bytearray | None:
        """A new request to send when the last one went unanswered for its wait (``retry_s``, doubling up to
        ``retry_max_s``); FAILED after ``timeout_s``."""
        if self.state is not InitiatorState.AWAIT_RESPONSE:
            return None
        if now_s - self._started_s >= self.timeout_s:  # checked first: a long wait must not delay the verdict
            self.state = InitiatorState.FAILED
            return None
        if now_s < self._next_s:
            return None
        w = 2.0 * self.wait_s
        self.wait_s = w if w < self.retry_max_s else self.retry_max_s
        return self._request(now_s)

    def on_response(self, data: bytes | bytearray | memoryview, now_s: float) -> tuple[SecResult, bytearray | None]:
        """Handle a received SyncResponse; on success the streams are synchronised and the confirm is returned."""
        r = self.response_rx.check_static(data, now_s)
        if r is not OK:
            return r, None
        if self.state is not InitiatorState.AWAIT_RESPONSE or not _same(self._nonce, data, RESP_NONCE_FW):
            self.stale += 1
            self.response_rx.results[OK] -= 1
            self.response_rx.results[BAD_FRESHNESS] += 1
            return BAD_FRESHNESS, None
        fv_fb = _U64.unpack_from(data, RESP_FV_FEEDBACK)[0]
        fv_st = _U64.unpack_from(data, RESP_FV_STATUS)[0]
        floor_fb = max(self.feedback_rx.fresh.last, self.floor_feedback)
        floor_st = max(self.status_rx.fresh.last, self.floor_status)
        if fv_fb <= floor_fb or fv_st <= floor_st:
            self.rollbacks += 1
            self.response_rx.results[OK] -= 1
            self.response_rx.results[BAD_FRESHNESS] += 1
            return BAD_FRESHNESS, None
        # The confirm carries a freshness value of its own, never used before: every confirm's is above every
        # earlier one (in this boot by the counter, across boots by the epoch), which is what the node's durable
        # record of the highest one accepted refuses a rolled-back firmware by.
        fv_cmd = self.command_tx.fresh.next()
        if fv_cmd == EXHAUSTED:
            self.state = InitiatorState.FAILED
            return BAD_FRESHNESS, None
        if self.keys is not None:
            nonce_node = memoryview(data)[RESP_NONCE_NODE:RESP_NONCE_NODE + NONCE_BYTES]
            k_to = session_key(self.keys[0], self._nonce, nonce_node, self.node)
            k_from = session_key(self.keys[1], self._nonce, nonce_node, self.node)
            self.command_tx.rekey(k_to)
            self.feedback_rx.rekey(k_from)
            self.status_rx.rekey(k_from)
        self.feedback_rx.fresh.sync(fv_fb & FV_MASK)
        self.status_rx.fresh.sync(fv_st & FV_MASK)
        self.floor_feedback = fv_fb
        self.floor_status = fv_st
        self.sessions += 1
        self.node_state = data[1] >> 4
        self._nonce = bytes(NONCE_BYTES)  # one use
        pack_confirm(self.confirm_buf, memoryview(data)[RESP_NONCE_NODE:RESP_NONCE_NODE + NONCE_BYTES],
                     fv_cmd, self.confirm_tx)
        self.state = InitiatorState.SYNCED
        return OK, self.confirm_buf


class ResponderState(enum.Enum):
    UNSYNCED = "unsynced"
    AWAIT_CONFIRM = "await_confirm"
    SYNCED = "synced"


class SyncResponder:
    """A node's side of the exchange.

    Parameters
    ----------
    node : int
    request_rx, confirm_rx : SecuredRx
        Receivers of the firmware's SyncRequest and SyncConfirm to this node (key ``fw_to_drvN``).
    response_tx : SecuredTx
        Sender of the node's SyncResponse (key ``drvN_to_fw``).
    command_rx : SecuredRx
        The node's receiver of the commands: what a valid confirm synchronises.
    feedback_tx, status_tx : SecuredTx
        The node's senders of feedback and status: their last FVs go into the response.
    min_interval_s : float
        [s] at most one response per this interval (bounds what replayed requests cost the bus).
    confirm_timeout_s : float
        [s] how long the nonce of a response stays confirmable.
    keys : (bytes, bytes), optional
        The long-term keys ``(fw_to_drvN, drvN_to_fw)``: a valid confirm re-keys the node's streams with the
        session keys of that exchange (:mod:`.kdf`). With keys, the node sends nothing (:meth:`may_send`) from
        its response until the confirm: its frames under the old key would reach a firmware that has already
        switched. A response left unconfirmed past ``confirm_timeout_s`` ends the old session too (silent,
        commands refused as NOT_SYNCED) until an exchange completes.

    Attributes
    ----------
    state : ResponderState
    responses, rate_limited, stale, rollbacks, sessions : int
    floor_command : int
        The highest command freshness value accepted in a confirm, earlier runs included (loaded and persisted
        by the caller): a confirm at or below it is a rolled-back firmware and is refused.
    """

    def __init__(self, node: int, request_rx: SecuredRx, confirm_rx: SecuredRx, response_tx: SecuredTx,
                 command_rx: SecuredRx, feedback_tx: SecuredTx, status_tx: SecuredTx,
                 min_interval_s: float = 0.005, confirm_timeout_s: float = 0.5,
                 keys: tuple[bytes, bytes] | None = None) -> None:
        if not 0.0 <= min_interval_s < confirm_timeout_s < float("inf"):
            raise ValueError(f"sync min_interval_s = {min_interval_s!r}, confirm_timeout_s = "
                             f"{confirm_timeout_s!r}: need 0 <= min_interval_s < confirm_timeout_s < inf [s]")
        lay = _checked_layouts(node, request_rx, confirm_rx, response_tx)
        self.node = node
        self.request_rx = request_rx
        self.confirm_rx = confirm_rx
        self.response_tx = response_tx
        self.command_rx = command_rx
        self.feedback_tx = feedback_tx
        self.status_tx = status_tx
        self.min_interval_s = float(min_interval_s)
        self.confirm_timeout_s = float(confirm_timeout_s)
        self.state = ResponderState.UNSYNCED
        self.response_buf = bytearray(lay.response.length)
        self._nonce = bytes(NONCE_BYTES)
        self._nonce_s = float("-inf")
        self._pending = False
        self.responses = 0
        self.rate_limited = 0
        self.stale = 0
        self.rollbacks = 0
        self.sessions = 0
        self.keys = keys
        self.floor_command = -1
        self._nonce_fw = bytearray(NONCE_BYTES)
        # The response before the pending one: a retried request can be answered while the firmware's confirm of
        # the earlier response is on its way; that confirm stays good (its nonce, its session keys).
        self._prev_nonce = bytes(NONCE_BYTES)
        self._prev_nonce_fw = bytearray(NONCE_BYTES)
        self._prev_s = float("-inf")
        self._session = False  # a confirmed exchange in this boot, not ended by an unconfirmed response

    def may_send(self, now_s: float) -> bool:
        """Whether the node may send its secured feedback and status now (see ``keys``)."""
        if self.keys is None:
            return self.responses > 0
        if self._pending:
            if now_s - self._nonce_s <= self.confirm_timeout_s:
                return False
            self._pending = False
            self._session = False
            self.command_rx.fresh.desync()
        return self._session

    def on_request(self, data: bytes | bytearray | memoryview, now_s: float,
                   node_state: int = 0) -> tuple[SecResult, bytearray | None]:
        """Handle a received SyncRequest: the response to send, or None (refused or rate-limited)."""
        r = self.request_rx.check_static(data, now_s)
        if r is not OK:
            return r, None
        if now_s - self._nonce_s < self.min_interval_s:
            self.rate_limited += 1
            return OK, None
        # One freshness value of each stream spent on the response: each response offers values above every
        # earlier one, which the firmware's durable record of the highest accepted refuses a rolled-back node by.
        fv_fb = self.feedback_tx.fresh.next()
        fv_st = self.status_tx.fresh.next()
        if fv_fb == EXHAUSTED or fv_st == EXHAUSTED:
            return OK, None
        if self._pending:
            self._prev_nonce, self._prev_s = self._nonce, self._nonce_s
            self._prev_nonce_fw[:] = self._nonce_fw
        self._nonce = secrets.token_bytes(NONCE_BYTES)
        self._nonce_s = now_s
        self._pending = True
        self._nonce_fw[:] = data[REQ_NONCE:REQ_NONCE + NONCE_BYTES]
        pack_response(self.response_buf, node_state, memoryview(data)[REQ_NONCE:REQ_NONCE + NONCE_BYTES],
                      self._nonce, fv_fb, fv_st, self.response_tx)
        if self.state is ResponderState.UNSYNCED:
            self.state = ResponderState.AWAIT_CONFIRM
        self.responses += 1
        return OK, self.response_buf

    def on_confirm(self, data: bytes | bytearray | memoryview, now_s: float) -> SecResult:
        """Handle a received SyncConfirm: on success the command stream is synchronised."""
        r = self.confirm_rx.check_static(data, now_s)
        if r is not OK:
            return r
        nonce, nonce_fw = self._nonce, self._nonce_fw
        ok = self._pending and now_s - self._nonce_s <= self.confirm_timeout_s and _same(nonce, data, CONF_NONCE)
        if not ok and self._pending and now_s - self._prev_s <= self.confirm_timeout_s \
                and _same(self._prev_nonce, data, CONF_NONCE):
            nonce, nonce_fw, ok = self._prev_nonce, self._prev_nonce_fw, True
        if not ok:
            self.stale += 1
            self.confirm_rx.results[OK] -= 1
            self.confirm_rx.results[BAD_FRESHNESS] += 1
            return BAD_FRESHNESS
        fv_cmd = _U64.unpack_from(data, CONF_FV_COMMAND)[0]
        if fv_cmd <= max(self.command_rx.fresh.last, self.floor_command):
            self.rollbacks += 1
            self.confirm_rx.results[OK] -= 1
            self.confirm_rx.results[BAD_FRESHNESS] += 1
            return BAD_FRESHNESS
        if self.keys is not None:
            k_to = session_key(self.keys[0], nonce_fw, nonce, self.node)
            k_from = session_key(self.keys[1], nonce_fw, nonce, self.node)
            self.command_rx.rekey(k_to)
            self.feedback_tx.rekey(k_from)
            self.status_tx.rekey(k_from)
        self.command_rx.fresh.sync(fv_cmd)
        self.floor_command = fv_cmd
        self.sessions += 1
        self._session = True
        self._pending = False  # one use (both nonces)
        self._prev_s = float("-inf")
        self.state = ResponderState.SYNCED
        return OK

    @property
    def cmd_synced(self) -> bool:
        """What the node's status frames report as ``CmdSynced``."""
        return self.command_rx.fresh.synced
