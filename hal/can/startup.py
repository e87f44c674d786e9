"""The ``can`` backend's start-up and the lifecycle around it.

* ``configure``: opens the bus (unless one was given), restarts the receive state, and runs the handshake: the
  classic one (every node's status frame has left BOOT, within ``can.boot_timeout_ms``) or, with ``can.secoc``,
  the sync exchange with every node (its authenticated status says CmdSynced);
* ``ready`` and ``activate``: every node reports DISABLED or ENABLED and none is in FAULT, or a :class:`HalError`
  names each node that is not;
* :meth:`StartUp.clear_node_faults`: the operator's clear exchange, outside ACTIVE.
"""

from __future__ import annotations

import time

from ...firmware.safety import FaultReason
from ..base import HalError, Lifecycle
from .link import BAD_COUNTER as _BAD_COUNTER
from .link import CLEAR_FAULT as _CLEAR_FAULT
from .link import DISABLE as _DISABLE
from .link import SEC_OK as _SEC_OK
from .link import ST_BOOT as _ST_BOOT
from .link import ST_DISABLED as _ST_DISABLED
from .link import ST_ENABLED as _ST_ENABLED
from .link import ST_FAULT as _ST_FAULT
from .protocol import N_NODES, STATUS_IDS, DriverState, clear_words, pack_command, pack_command_raw
from .secured_path import SecuredPath


class StartUp(SecuredPath):
    """Configure, the handshakes, activate and the clear exchange of :class:`~.backend.CanHal` (see :mod:`.link`)."""

    # -- configure and the handshakes ----------------------------------------------------------------------------
    def _configure(self) -> None:
        if self._bus is None:
            assert self.spec is not None
            from .secoc.endpoints import fw_receive_ids

            ids = fw_receive_ids(self.secoc, self.bus_fixes is not None) if self._id_filter else None
            self._bus = self.spec.open(ids, fd=self.secoc)
        self._restart_receive_state()
        if self.secoc:
            self._await_sync()
        else:
            self._await_boot()

    def _restart_receive_state(self) -> None:
        """A (re)configure starts the protocol afresh: counter windows, node states and the latched fault."""
        if self.bus_fixes is not None:
            self.bus_fixes.reset()
        for n in range(N_NODES):
            self.rx.feedback[n].reset()
            self.rx.status[n].e2e.reset()
            self.rx.status[n].state = _ST_BOOT
            self._fresh[n] = False
            self._missed_run[n] = 0
            self._was_running[n] = False
            self.node_fault[n] = False
            self.silent[n] = False
            self._last_rejected[n] = -1
        self.device_fault = False
        self.device_fault_reason = FaultReason.HAL_ERROR
        self.device_fault_text = ""
        self._error_bucket = 0.0
        self._bad_counter_seen = self.rx.results[_BAD_COUNTER] + self.sec_results[_BAD_COUNTER]
        self._node_rejects_new = 0

    def _booted(self, n: int) -> bool:
        """Node ``n`` has reported a state other than BOOT on an accepted status frame."""
        st = self.rx.status[n]
        return st.e2e.accepted > 0 and st.state != _ST_BOOT

    def _await_boot(self) -> None:
        """The handshake's first half: wait up to ``can.boot_timeout_ms`` until every node has reported on its
        status frame that it left BOOT (ready, or in FAULT: :meth:`ready` and ``activate`` tell them apart)."""
        st = self.rx.status
        deadline = time.perf_counter() + self._boot_s
        while True:
            if all(self._booted(n) for n in range(N_NODES)):
                return
            remaining = deadline - time.perf_counter()
            if remaining <= 0.0:
                break
            self._receive(remaining if remaining < 0.05 else 0.05)
        missing = []
        for n in range(N_NODES):
            if st[n].e2e.accepted == 0:
                missing.append(f"DRV{n} sent no status frame (0x{STATUS_IDS[n]:03X})")
            elif st[n].state == _ST_BOOT:
                missing.append(f"DRV{n} still reports BOOT")
        where = self.spec.describe() if self.spec is not None else "the given bus"
        raise HalError(
            f"can: driver nodes not ready on {where} within {self._boot_s * 1e3:g} ms (can.boot_timeout_ms): "
            f"{'; '.join(missing)}; is a driver node running there (mwomr sim-node ...)?"
        )

    def _await_sync(self) -> None:
        """The secured start-up handshake: the sync exchange with every node (it replaces the heartbeat wait), done
        when each node's authenticated status has left BOOT and says CmdSynced, within ``can.boot_timeout_ms``."""
        for n in range(N_NODES):
            self._start_sync(n)
        deadline = time.perf_counter() + self._boot_s
        while True:
            if all(self.cmd_synced[n] and self._booted(n) for n in range(N_NODES)):
                # The nodes' accepted freshness, durably, before the loop starts (an fsync here costs no cycle).
                # Exchanges inside the loop (after a lost link) are written at close or at a budget trip.
                self._persist()
                return
            remaining = deadline - time.perf_counter()
            if remaining <= 0.0:
                break
            self._receive(remaining if remaining < 0.01 else 0.01)
            self._sync_poll()
        missing = []
        assert self.sec is not None  # only called with can.secoc on
        for n in range(N_NODES):
            ini = self.sec.sync[n]
            if ini.response_rx.results[_SEC_OK] == 0:
                missing.append(f"DRV{n} sent no valid SyncResponse (0x{ini.response_rx.layout.frame_id:03X}; "
                               f"{ini.requests} requests; wrong keys, or not running with can.secoc = true?)")
            elif not self.cmd_synced[n]:
                missing.append(f"DRV{n} did not report CmdSynced on an authenticated status frame")
            elif not self._booted(n):
                missing.append(f"DRV{n} still reports BOOT")
        where = self.spec.describe() if self.spec is not None else "the given bus"
        raise HalError(
            f"can: secured start-up (sync exchange) with the driver nodes on {where} failed within "
            f"{self._boot_s * 1e3:g} ms (can.boot_timeout_ms): {'; '.join(missing)}")

    def ready(self) -> bool:
        """Every node has reported DISABLED or ENABLED on its status frame, and none is in FAULT."""
        if not super().ready():
            return False
        return all(self.rx.status[n].e2e.accepted > 0 and self.rx.status[n].state in (_ST_DISABLED, _ST_ENABLED)
                   and not self.node_fault[n] for n in range(N_NODES))

    def _activate(self) -> None:
        self._poll_all()
        if self.device_fault:
            what = "; ".join(self._node_fault_text(n) for n in range(N_NODES) if self.node_fault[n]) \
                or self.device_fault_text
            raise HalError(f"can: {what}: restart the node or clear its fault (CanHal.clear_node_faults) "
                           "before activating")
        if not self.ready():
            raise HalError("can: not every driver node reports ready: " + ", ".join(
                f"DRV{n} {self._state_name(n)}" for n in range(N_NODES)))

    # -- the operator's clear exchange ------------------------------------------------------------------------
    def clear_node_faults(self, timeout_s: float | None = None) -> bool:
        """The operator's explicit reset of the drivers: the clear exchange with every node in FAULT, then wait up to
        ``timeout_s`` (default ``can.boot_timeout_ms``) for each to report DISABLED. Only outside ACTIVE.

        To each faulted node a CLEAR_FAULT request carrying its fault code (from its last status frame), then at
        once the confirmation (``codec.clear_words``); DISABLE with zero duty to the others. Returns True when every
        node reports ready afterwards, and only then forgets the latched faults (:attr:`device_fault`).
        """
        if self.state is Lifecycle.ACTIVE:
            raise HalError("can: clear_node_faults() while ACTIVE; deactivate first")
        if self._bus is None:
            raise HalError("can: clear_node_faults() before configure()")
        self._poll_all()
        self._send_clear_exchange()
        if not self._await_nodes_ready(self._boot_s if timeout_s is None else timeout_s):
            return False
        for n in range(N_NODES):
            self.node_fault[n] = False
        self.device_fault = False
        self.device_fault_text = ""
        self._clear_secured()
        self.faults_cleared += 1
        return True

    def _send_clear_exchange(self) -> None:
        """The request, then at once the confirmation, to each node in FAULT; DISABLE with zero duty to the others."""
        for confirm in (False, True):
            for n in range(N_NODES):
                m = self._cmd_msgs[n]
                st = self.rx.status[n]
                if st.state == _ST_FAULT:
                    a, b = clear_words(st.fault, confirm)
                    pack_command_raw(m.data, a, b, _CLEAR_FAULT, self._cmd_tx[n])
                else:
                    pack_command(m.data, n, self._zeros, _DISABLE, self._cmd_tx[n])
                if self.sec is not None and self.sec.cmd_tx[n].protect(m.data) < 0:
                    continue  # freshness exhausted: never send a reused value
                m.timestamp = time.time()
                self._send(m)

    def _await_nodes_ready(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` [s] until every node reports DISABLED or ENABLED; False past it."""
        deadline = time.perf_counter() + timeout_s
        while True:
            self._poll_all()
            if all(self.rx.status[n].state in (_ST_DISABLED, _ST_ENABLED) for n in range(N_NODES)):
                return True
            remaining = deadline - time.perf_counter()
            if remaining <= 0.0:
                return False
            self._receive(remaining if remaining < 0.01 else 0.01)

    def _state_name(self, n: int) -> str:
        st = self.rx.status[n]
        if st.e2e.accepted == 0:
            return "silent"
        try:
            return DriverState(st.state).name
        except ValueError:
            return f"state {st.state}"
