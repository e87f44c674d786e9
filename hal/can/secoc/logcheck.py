"""Check a recorded secured bus afterwards: every frame of a frame log (``frames.log``) against the keys (issue 22).

The frame log keeps FD frames whole (:mod:`..recorder`), so a secured run can be audited offline: read it with
python-can (``can.LogReader("frames.log")``) and hand the frames to :func:`verify_frames` with the firmware's key
file. The checker follows each node's sync exchanges as the receivers did:

* a **SyncConfirm** (echoing ``nonce_node``) names the exchange that was accepted: the SyncResponse with that
  ``nonce_node``, which echoes the firmware's ``nonce_fw``. From the two nonces and the long-term keys it derives
  the session keys (:mod:`.kdf`). As the firmware does, the node's feedback and status streams switch to them at
  that **response** (synchronised to the freshness values it carries), and the firmware's command stream at the
  **confirm** (as the node switches). Each exchange is used once: a repeated response or confirm re-keys nothing;
* every **data frame** (command, feedback, status) is then checked as a receiver checks it
  (:meth:`~.secured.SecuredRx.check`: length, CRC, counter, freshness, MAC over the reconstructed value);
* the **sync frames** themselves are checked with the long-term keys over FV = 0.

A data frame that fails is looked at twice more before its failure is counted, because two kinds of genuine frame
must be refused by a receiver and are not attacks:

* :data:`LATE`: its MAC verifies under the stream's current key at a freshness value **at or below** the last one
  accepted. A genuine frame that arrived after a later one of its stream: reordered on the way (socketcan queues
  a received frame on the CPU that ran the sender, ``netif_rx``, so two frames sent from two CPUs can be handed
  on out of order; seen in the QEMU guest's vcan0 at a high load, two DRV0 status frames 41 ms late), or a replay;
* :data:`SUPERSEDED`: its MAC verifies only under the **previous** session's key. A genuine frame of a session that
  a repeated exchange replaced, handed on after the receiver switched.

Both are refusals (never counted as ``OK``) and are counted apart, per message. A frame that verifies under
neither the current nor the previous session key keeps its failure (``BAD_MAC`` for a forgery). What the receivers
did is compared by :func:`reconcile`: the firmware's own counts must show it accepted exactly the frames this check
accepts, and refused exactly the late and superseded ones (a frame the firmware accepted that the check refuses
fails it). Standard library only (the frames are anything with ``arbitration_id``, ``data`` and ``is_fd``).
"""

from __future__ import annotations

import struct
from typing import Any, Iterable, Mapping, Optional

from .freshness import TRUNC_BITS, TRUNC_MASK
from .kdf import session_key
from .keys import KeyRing
from .secured import LAYOUTS, Buffer, SecResult, SecuredLayout, SecuredRx, layout_by_id
from .sync import CONF_FV_COMMAND, CONF_NONCE, NONCE_BYTES, RESP_FV_FEEDBACK, RESP_FV_STATUS, RESP_NONCE_FW, \
    RESP_NONCE_NODE

__all__ = ["verify_frames", "reconcile", "unexplained", "LATE", "SUPERSEDED", "CORRECT_REFUSALS"]

_U64 = struct.Struct("<Q")

#: A genuine frame of the current session at or below the last accepted freshness (reordered or replayed).
LATE = "REFUSED_LATE"
#: A genuine frame of the session before the current one, handed on after the switch.
SUPERSEDED = "REFUSED_SUPERSEDED"
#: The result names that are a receiver's correct refusals of genuine frames.
CORRECT_REFUSALS = (LATE, SUPERSEDED)
_FORMAT = (SecResult.BAD_LENGTH, SecResult.BAD_CRC, SecResult.BAD_COUNTER)


def _verifies_at_or_below(rx: SecuredRx, data: Buffer) -> bool:
    """The frame's MAC is right under ``rx``'s key at the one value at or below its last accepted FV whose low bits
    the frame carries (no state changes)."""
    last = rx.fresh.last
    if last < 0:
        return False
    at = rx.layout.fv_offset
    c = (last & ~TRUNC_MASK) | data[at] | (data[at + 1] << 8)
    if c > last:
        c -= 1 << TRUNC_BITS
    if c < 0:
        return False
    m = rx.layout.mac_offset
    return rx.mac.mac32(data, c) == (data[m] << 24) | (data[m + 1] << 16) | (data[m + 2] << 8) | data[m + 3]


class _Stream:
    """One data stream's checking receiver, and the one of the session before it (None before a second key)."""

    __slots__ = ("layout", "window", "backend", "rx", "prev")

    def __init__(self, layout: SecuredLayout, key: bytes, window: int, backend: str) -> None:
        self.layout = layout
        self.window = window
        self.backend = backend
        self.rx = SecuredRx(layout, key, window, backend)
        self.prev: Optional[SecuredRx] = None

    def switch(self, key: bytes, fv: int) -> None:
        """A new session: check with ``key`` from the sender's last FV ``fv``; keep the old receiver as previous."""
        self.prev = self.rx
        self.rx = SecuredRx(self.layout, key, self.window, self.backend)
        self.rx.fresh.sync(fv)

    def check(self, data: Buffer) -> str:
        """The result name of one frame (:class:`~.secured.SecResult`'s, :data:`LATE` or :data:`SUPERSEDED`)."""
        r = self.rx.check(data)
        if r is SecResult.OK or r in _FORMAT:
            return r.name
        if _verifies_at_or_below(self.rx, data):
            return LATE
        prev = self.prev
        if prev is not None and (prev.check(data) is SecResult.OK or _verifies_at_or_below(prev, data)):
            return SUPERSEDED
        return r.name


def _confirmed(frames: list[Any], static_rx: Mapping[int, SecuredRx]) -> set[tuple[int, bytes]]:
    """``(node, nonce_node)`` of every authentic SyncConfirm: the responses the firmware accepted."""
    out: set[tuple[int, bytes]] = set()
    for f in frames:
        rx = static_rx.get(f.arbitration_id)
        if rx is None or not rx.layout.name.endswith("SyncConfirm"):
            continue
        data = bytes(f.data)
        if rx.check_static(data) is SecResult.OK:
            out.add((rx.layout.node, data[CONF_NONCE:CONF_NONCE + NONCE_BYTES]))
    return out


def verify_frames(frames: Iterable[Any], ring: KeyRing, nodes: int = 2, window: int = 65535,
                  backend: str = "auto") -> dict[str, dict[str, int]]:
    """Check every secured frame of a log; returns ``{message name: {result name: count}}``.

    Parameters
    ----------
    frames : iterable of can.Message
        The log in its order (python-can's reader of frames.log, or of a candump capture).
    ring : KeyRing
        The firmware's key file (:func:`~.keys.load_key_file`).
    nodes : int
        Driver nodes on the bus.
    window : int
        Freshness window of the checking receivers [frames]: wide, since the log may miss frames.
    backend : str
        MAC backend.

    Returns
    -------
    dict
        Per message, how many frames gave each result: the :class:`~.secured.SecResult` names, and the correct
        refusals :data:`LATE` and :data:`SUPERSEDED`. A genuine log in order gives only ``OK``.
    """
    log = list(frames)
    by_name: dict[str, dict[str, int]] = {}
    streams: dict[int, _Stream] = {}
    static_rx: dict[int, SecuredRx] = {}
    for m in LAYOUTS:
        if m.node >= nodes:
            continue
        key = ring.get(m.node, m.sender == "FW")
        if m.fresh:
            streams[m.frame_id] = _Stream(m, key, window, backend)
        else:
            static_rx[m.frame_id] = SecuredRx(m, key, None, backend)
    confirmed = _confirmed(log, static_rx)
    accepted: dict[tuple[int, bytes], bytes] = {}  # (node, nonce_node) -> nonce_fw of the exchange taken

    def count(name: str, result: str) -> None:
        d = by_name.setdefault(name, {})
        d[result] = d.get(result, 0) + 1

    for f in log:
        aid = f.arbitration_id
        data = bytes(f.data)
        if aid in streams:
            s = streams[aid]
            count(s.layout.name, s.check(data))
        elif aid in static_rx:
            rx = static_rx[aid]
            r = rx.check_static(data)
            count(rx.layout.name, r.name)
            if r is not SecResult.OK:
                continue
            n = rx.layout.node
            if rx.layout.name.endswith("SyncResponse"):
                _on_response(n, data, ring, confirmed, accepted, streams)
            elif rx.layout.name.endswith("SyncConfirm"):
                nonce_node = data[CONF_NONCE:CONF_NONCE + NONCE_BYTES]
                found = accepted.pop((n, nonce_node), None)
                if found is None:
                    count(rx.layout.name + " (no matching response)", SecResult.BAD_FRESHNESS.name)
                    continue
                k_to = session_key(ring.get(n, True), found, nonce_node, n)
                streams[0x110 + n].switch(k_to, _U64.unpack_from(data, CONF_FV_COMMAND)[0])
        else:
            try:
                name = layout_by_id(aid).name
            except KeyError:
                name = f"0x{aid:03X}"
            count(name, SecResult.WRONG_ID.name)
    return by_name


def _on_response(n: int, data: bytes, ring: KeyRing, confirmed: set[tuple[int, bytes]],
                 accepted: dict[tuple[int, bytes], bytes], streams: Mapping[int, _Stream]) -> None:
    """An authentic SyncResponse: when a confirm names it (once), the node's streams switch to its session."""
    nonce_node = data[RESP_NONCE_NODE:RESP_NONCE_NODE + NONCE_BYTES]
    if (n, nonce_node) not in confirmed:
        return  # an answer the firmware did not take (to a superseded request): it changes nothing
    confirmed.discard((n, nonce_node))
    nonce_fw = data[RESP_NONCE_FW:RESP_NONCE_FW + NONCE_BYTES]
    accepted[(n, nonce_node)] = nonce_fw
    k_from = session_key(ring.get(n, False), nonce_fw, nonce_node, n)
    streams[0x120 + n].switch(k_from, _U64.unpack_from(data, RESP_FV_FEEDBACK)[0])
    streams[0x170 + n].switch(k_from, _U64.unpack_from(data, RESP_FV_STATUS)[0])


def unexplained(result: Mapping[str, Mapping[str, int]]) -> dict[str, dict[str, int]]:
    """The results of :func:`verify_frames` that are neither ``OK`` nor a correct refusal, by message."""
    out: dict[str, dict[str, int]] = {}
    for name, counts in result.items():
        bad = {r: c for r, c in counts.items() if c and r != "OK" and r not in CORRECT_REFUSALS}
        if bad:
            out[name] = bad
    return out


def reconcile(result: Mapping[str, Mapping[str, int]], receiver: Mapping[str, Mapping[str, int]]) -> list[str]:
    """Where the offline check of a receiver's own log and that receiver's counts disagree: one line each.

    Parameters
    ----------
    result : mapping
        :func:`verify_frames` of the frames the receiver received, in its order (the firmware's ``frames.log``).
    receiver : mapping
        ``{message name: {result name: count}}`` of the receiver's secured receivers (the firmware's
        ``hal_stats.secoc.nodes[n].feedback`` and ``.status``).

    Per message the receiver took: its ``OK`` count must equal the check's (a frame it accepted that the check
    refuses makes its count the larger), every frame it refused must be a correct refusal of the check, and the
    check must find no other failure. Empty when they agree.
    """
    lines = [f"{name}: {bad} (not OK, and not a late or superseded genuine frame)"
             for name, bad in sorted(unexplained(result).items())]
    for name, counts in sorted(receiver.items()):
        mine = result.get(name, {})
        ok_rx, ok_mine = counts.get("OK", 0), mine.get("OK", 0)
        refused_rx = sum(c for r, c in counts.items() if r != "OK")
        refused_mine = sum(mine.get(r, 0) for r in CORRECT_REFUSALS)
        if ok_rx != ok_mine:
            lines.append(f"{name}: the receiver accepted {ok_rx} frames, the check {ok_mine}")
        if refused_rx != refused_mine:
            lines.append(f"{name}: the receiver refused {refused_rx} frames ({dict(counts)}), the check finds "
                         f"{refused_mine} late or superseded genuine frames")
    return lines
