"""The ``can`` backend's cycle: the command pair out, the feedback in, every frame through the classic codec.

* ``write``: rounds each duty to the drive's PWM step and packs both command frames into the preallocated
  messages, then sends them (``ENABLE`` while ACTIVE, ``DISABLE`` otherwise);
* ``read``: drains what is queued, waits for what is still missing (lockstep or real-time), counts the missing
  feedback, restarts a lost link's counter window, and runs the COMMAND_ERRORS bucket once;
* the receive path: every frame is recorded, passes the hook, and is decoded by :class:`FirmwareRx` (or, with
  ``can.secoc``, by the secured path, :mod:`.secured_path`);
* the latched device fault (:meth:`ClassicPath._latch`) and a node's FAULT.

Nothing here allocates per cycle beyond transient ints and floats (``tests/hal/test_can_backend.py``'s allocation
test holds it); the module docstring of :mod:`.backend` has the whole cycle and its safety rules.
"""

from __future__ import annotations

import time
from typing import Any, MutableSequence, Sequence

from ...firmware.localization import PositionFix
from ...firmware.safety import FaultReason
from ..base import Lifecycle
from .hook import HookedEnd
from .link import BAD_COUNTER as _BAD_COUNTER
from .link import DISABLE as _DISABLE
from .link import ENABLE as _ENABLE
from .link import FB_CMD_FRESH as _FB_CMD_FRESH
from .link import FB_FAULT as _FB_FAULT
from .link import OK as _OK
from .link import ST_BOOT as _ST_BOOT
from .link import ST_FAULT as _ST_FAULT
from .link import WRONG_ID as _WRONG_ID
from .link import CanLink
from .protocol import N_NODES, DriverFault, pack_command
from .protocol.beacon import BEACON_ID


class ClassicPath(CanLink, HookedEnd):
    """The cycle and the receive path of :class:`~.backend.CanHal` (see :mod:`.link` for how the jobs stack)."""

    # -- the cycle -------------------------------------------------------------------------------------------------
    def _write(self, duties: Sequence[float]) -> None:
        if self.device_fault:
            self._send_pair(self._zeros, _DISABLE)
        else:
            # DISABLE outside ACTIVE and from the cycle the loop faulted in (disable_outputs): zero duty alone
            # would leave the drivers enabled, and DISABLE would follow only at the controlled stop.
            self._send_pair(duties, _ENABLE if self.state is Lifecycle.ACTIVE and not self.outputs_disabled
                            else _DISABLE)

    def _send_pair(self, duties: Sequence[float], mode: int) -> None:
        steps = self._pwm_steps
        if steps:
            # As LoopbackHal and NiFpgaHal do when they write PWMx_nCMP = int(|d| * (MAX + 1) + 0.5): the int16
            # field is 16 times finer than the PWM, so the node's compare value is the same, bit for bit.
            q = self._q
            for i in range(4):
                d = duties[i]
                q[i] = int(d * steps + 0.5) / steps if d >= 0.0 else -int(-d * steps + 0.5) / steps
            duties = q
        msgs, txs = self._cmd_msgs, self._cmd_tx
        fresh, t_sent, rtt_open = self._fresh, self._t_sent, self._rtt_open
        sec = self.sec
        for n in range(N_NODES):
            m = msgs[n]
            pack_command(m.data, n, duties, mode, txs[n])
            if sec is not None and sec.cmd_tx[n].protect(m.data) < 0:
                # 2^40 frames in one boot: never reuse a freshness value; the nodes' watchdogs stop the motors.
                self._latch(FaultReason.HAL_ERROR, f"DRV{n}: command freshness exhausted in this boot; restart")
                continue
            now = time.time()
            m.timestamp = now
            t_sent[n] = now
            rtt_open[n] = True
            fresh[n] = False
            self._send(m)
        self.commands_written += 1

    def _put(self, msg: Any) -> None:
        try:
            self._bus.send(msg, timeout=0.0)
        except Exception as exc:  # noqa: BLE001 - whatever the bus layer raises is counted, never fatal
            self.send_errors += 1
            self._send_errors_run += 1
            self._bus_error(exc)
            if self._send_errors_run > self._max_send_errors and not self.device_fault:
                self._latch(FaultReason.HAL_ERROR, f"{self._send_errors_run} sends failed in a row "
                            f"(longer than can.node_command_timeout_ms): {type(exc).__name__}: {exc}")
            return
        self._send_errors_run = 0
        self.frames_sent += 1
        rec = self.recorder
        if rec is not None:
            rec.record(msg, False)

    def _read(self, counts: MutableSequence[int]) -> bool:
        fresh = self._fresh
        silent = self.silent
        self._poll_all()
        # Wait for the feedback: the whole wait for a node still answering, a quarter of it for a node silent for
        # can.resync_after_ms in lockstep (so a lost node costs a few full waits, not one per remaining cycle, and
        # a node back from a silence, in another process, still gets the time to answer: with no wait at all the
        # loop raced through its ride-through in a millisecond, before the node process was even scheduled).
        if not (fresh[0] and fresh[1]):
            t0 = time.perf_counter()
            full, short = t0 + self._wait_s, t0 + 0.25 * self._wait_s
            while not (fresh[0] and fresh[1]):
                waiting_live = (not fresh[0] and not silent[0]) or (not fresh[1] and not silent[1])
                remaining = (full if waiting_live else short) - time.perf_counter()
                if remaining <= 0.0:
                    break
                self._receive(remaining)
            self._poll_all()
        c = self.rx.counts_u32
        counts[0] = c[0]; counts[1] = c[1]; counts[2] = c[2]; counts[3] = c[3]  # noqa: E702
        missed = self._missed_run
        for n in range(N_NODES):
            if fresh[n]:
                missed[n] = 0
                silent[n] = False
            else:
                self.missing_feedback[n] += 1
                missed[n] += 1
                if self._resync_after and missed[n] >= self._resync_after:
                    # The link was lost: accept the next good frame whatever its counter.
                    self.rx.feedback[n].e2e.reset()
                    self.rx.status[n].e2e.reset()
                    if self.sec is not None and not self._sync_in_progress(n):
                        # A rebooted node's streams start from a new epoch: resynchronise. Not while an exchange
                        # is under way (the node is silent until it ends): a new nonce every resync_after_ms
                        # would refuse each late answer as stale and keep the node silent (_sync_poll retries).
                        self._start_sync(n)
                    self.resyncs[n] += 1
                    missed[n] = 0
                    if self.lockstep:
                        silent[n] = True
        if self.sec is not None:
            self._sync_poll()
        self._command_errors()
        if self.device_fault:
            return False
        return fresh[0] and fresh[1]

    def _command_errors(self) -> None:
        """Once per cycle: the COMMAND_ERRORS bucket takes this cycle's counter errors and the nodes' newly reported
        rejected commands, drains its share, and latches the fault past the limit."""
        # Secured frames failing their counter nibble count as the classic ones do (issue 22): sec_results holds them.
        bad = self.rx.results[_BAD_COUNTER] + self.sec_results[_BAD_COUNTER]
        new = bad - self._bad_counter_seen + self._node_rejects_new
        self._bad_counter_seen = bad
        self._node_rejects_new = 0
        b = self._error_bucket
        b = b - self._error_drain if b > self._error_drain else 0.0
        if new:
            b += new
            if b > self.error_bucket_peak:
                self.error_bucket_peak = b
            if b > self._error_limit and not self.device_fault:
                self._latch(FaultReason.COMMAND_ERRORS,
                            f"more than can.command_error_limit = {self._error_limit:g} frames failing the alive "
                            f"counter or rejected by the nodes within can.command_error_window_ms")
        self._error_bucket = b
        if self.sec is not None:
            sb = self._stale_bucket
            d = self._stale_drain
            for n in range(N_NODES):
                sb[n] = sb[n] - d if sb[n] > d else 0.0

    def _latch(self, reason: FaultReason, text: str) -> None:
        """Latch the device fault the loop stops on (the first reason stays)."""
        if not self.device_fault:
            self.device_fault_reason = reason
            self.device_fault_text = text
        self.device_fault = True

    def _read_fix(self, out: PositionFix) -> bool:
        fixes = self.bus_fixes
        return fixes is not None and fixes.pop(out)

    def _wait_tick(self) -> float:
        rec = self.recorder
        if rec is not None and rec.recorded != rec.written:
            rec.flush(self._flush_per_cycle)
        return self.clock.wait_next()

    # -- receiving -------------------------------------------------------------------------------------------------
    def _poll_all(self) -> None:
        """Take every frame already queued, without waiting."""
        if self.pump is not None:
            self.pump()
        recv = self._bus.recv
        while True:
            try:
                msg = recv(0.0)
            except Exception as exc:  # noqa: BLE001 - a malformed datagram, a bus gone down: counted, survived
                self._bus_error(exc)
                break
            if msg is None:
                break
            self._handle(msg)
        hook = self.hook
        if hook is not None:
            self._hook_pending(hook)

    def _receive(self, timeout_s: float) -> None:
        """Wait up to ``timeout_s`` for one frame and handle it (with a pump: poll once, wait at most 0.2 ms)."""
        if self.pump is not None:
            self.pump()
            if timeout_s > 2e-4:
                timeout_s = 2e-4
        try:
            msg = self._bus.recv(timeout_s)
        except Exception as exc:  # noqa: BLE001 - counted; a short pause keeps a dead bus from a busy loop
            self._bus_error(exc)
            time.sleep(timeout_s if timeout_s < 1e-3 else 1e-3)
            return
        if msg is not None:
            self._handle(msg)
        hook = self.hook
        if hook is not None:
            self._hook_pending(hook)

    def _decode(self, msg: Any) -> None:
        rx = self.rx
        if msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame:
            self.other_frames += 1
            rx.results[_WRONG_ID] += 1
            return
        aid = msg.arbitration_id
        if aid in self._own_ids:
            self.echoes += 1  # our own command, looped back by udp_multicast without an ID filter
            return
        fixes = self.bus_fixes
        if aid == BEACON_ID and fixes is not None:
            fixes.on_frame(msg.data, self.clock.now())
            return
        if self.sec is not None:
            if not self._check_secured(aid, msg.data):
                return
        elif rx.decode(aid, msg.data) != _OK:
            return
        if aid == 0x120 or aid == 0x121:
            n = aid - 0x120
            self._fresh[n] = True
            flags = rx.feedback[n].flags
            if flags & _FB_FAULT:
                self._node_faulted(n)
            if flags & _FB_CMD_FRESH and self._rtt_open[n]:
                self._rtt_open[n] = False
                rtt = msg.timestamp - self._t_sent[n]
                if rtt >= 0.0:
                    buf = self._rtt
                    buf[self.rtt_count % len(buf)] = rtt
                    self.rtt_count += 1
        else:
            n = aid - 0x170
            st = rx.status[n]
            state = st.state
            last = self._last_rejected[n]
            if last >= 0:
                self._node_rejects_new += (st.cmd_rejected - last) & 0xFF
            self._last_rejected[n] = st.cmd_rejected
            if state == _ST_FAULT:
                self._node_faulted(n)
            elif state == _ST_BOOT:
                if self._was_running[n]:
                    # The node restarted: its counters and E2E counters started again from zero.
                    self.node_restarts[n] += 1
                    self.count_epoch += 1
                    rx.feedback[n].reset()
            self._was_running[n] = state != _ST_BOOT

    def _node_faulted(self, n: int) -> None:
        """Node ``n`` reports FAULT: latch HAL_ERROR with its reason (from its status frame, once that has come)."""
        self.node_fault[n] = True
        if not self.device_fault:
            self._latch(FaultReason.HAL_ERROR, self._node_fault_text(n))
        elif self.device_fault_reason == FaultReason.HAL_ERROR and self.device_fault_text.startswith(f"DRV{n} ") \
                and self.rx.status[n].state == _ST_FAULT:
            self.device_fault_text = self._node_fault_text(n)  # the status frame now says why

    def _node_fault_text(self, n: int) -> str:
        st = self.rx.status[n]
        if st.state != _ST_FAULT:
            return f"DRV{n} in FAULT (its feedback says so; the reason follows on its status frame)"
        try:
            reason = DriverFault(st.fault).name
        except ValueError:
            reason = f"reason {st.fault}"
        return f"DRV{n} in FAULT ({reason})"
