"""``can``: the loop's I/O over a CAN bus to the two motor-driver nodes, on python-can or, on the target, on the
standard library's own SocketCAN sockets (``can.driver``: :mod:`.stdlib_bus`).

The firmware sends one command frame per node per cycle (duties) and reads one feedback frame per node per cycle
(the low 24 bits of each encoder counter, unwrapped back into U32 counters), plus each node's status frame at
100 Hz; the layout and the E2E protection are :mod:`mwomr.hal.can.protocol`'s.

The bus
-------
:class:`~.bus.BusSpec` names it (``socketcan``, ``udp_multicast`` with hop limit 0, or ``virtual``); see
:mod:`.bus`.

What a cycle does
-----------------
* ``write``: rounds each duty to the drive's PWM step (``drive.pwm_frequency_hz``: 1/2000, as the loopback and
  ``nifpga`` backends do when they write ``PWMx_nCMP``; ``can.quantize_to_pwm``), packs both command frames into
  two preallocated ``can.Message`` objects (their ``data`` is the bytearray the codec writes into) and sends
  them, mode ``ENABLE`` while ACTIVE and ``DISABLE`` otherwise. The int16 duty field is 16 times finer than the
  PWM, so the node's compare value equals the loopback's and a lockstep run reproduces the loopback run.
* ``read``: drains every frame already queued, then waits for what is still missing: in **real-time** mode at
  most ``can.receive_budget_us``, in **lockstep** mode (a simulated clock) up to ``can.lockstep_timeout_ms`` for
  the feedback that answers the last command pair. Every frame goes through :class:`FirmwareRx`: CRC, alive
  counter, data ID and length are checked, and a rejected frame is counted by reason (``rejected``) and never
  used. Feedback is *fresh* when each node has delivered an accepted feedback frame since the last command pair;
  otherwise ``read`` returns False (the loop then holds its estimate and counts the stale cycle) and the missing
  node is counted in ``missing_feedback``.
* ``wait_tick``: writes at most ``can.log_flush_per_cycle`` frames of the frame log (all of them in lockstep),
  then waits on the clock.

Safety
------
* **The start-up handshake.** ``configure`` waits up to ``can.boot_timeout_ms`` until every node has reported on
  its status frame that it left BOOT; past it, one :class:`HalError` names each node that did not (silent, or
  still booting). :meth:`ready` is True only when every node reports DISABLED or ENABLED, and ``activate``
  refuses otherwise (a node in FAULT is named with its reason), so the loop arms only on ready nodes.
* A node that reports FAULT (feedback flag or status state) latches :attr:`Hal.device_fault` with reason
  HAL_ERROR and the node's own reason in :attr:`Hal.device_fault_text` (``DRV0 in FAULT (WATCHDOG_TIMEOUT)``): the
  loop faults on it in that very cycle; from then on every command pair is ``DISABLE`` with zero duty and every
  read is stale. Clearing a node's fault is :meth:`CanHal.clear_node_faults`' deliberate exchange, outside ACTIVE.
* **COMMAND_ERRORS.** A leaky bucket of ``can.command_error_limit`` frames, drained at that many per
  ``can.command_error_window_ms``, takes the frames that pass the CRC but fail the alive counter (a second sender
  on an ID, replays) and the commands the nodes report rejected (status byte 6); past the limit the HAL latches
  :attr:`Hal.device_fault` with reason COMMAND_ERRORS.
* **Nothing the bus raises is fatal.** A receive or a send that raises (python-can's ``CanOperationError`` for a
  malformed UDP datagram, ``ENETDOWN`` when vcan0 goes down, anything else the interface throws) is counted in
  ``bus_errors`` by type and is no frame; sends failing for longer than ``can.node_command_timeout_ms`` in a row
  latch :attr:`Hal.device_fault` (the nodes' watchdogs have stopped the motors by then).
* Zero duty is commanded on configure, deactivate (then ``DISABLE``) and close, by the base class and here; the
  loop writes zeros itself after any exception.
* A node's link is considered lost after ``can.resync_after_ms`` without its feedback: its E2E counter windows
  restart so that the next good frame is accepted (there is deliberately no automatic resync in the codec). A
  node that reports BOOT after it had been running has restarted: its count unwrap restarts too. In lockstep, a
  node that stayed silent that long is waited for a quarter of ``can.lockstep_timeout_ms`` only, so a lost node
  costs the full wait a few times, not on every remaining cycle.

Fault injection
---------------
A :class:`~.hook.FrameHook` sits between the bus and the codec on both sides (here and in
:mod:`mwomr.host_sim.driver_node`): every frame received passes ``hook.rx`` before it is decoded, every frame
sent passes ``hook.tx`` before it reaches the bus, and the hook may release frames later (``rx_pending``,
``tx_pending``). The default is no hook at all, a plain call path.

Hot path
--------
Our side of a cycle allocates nothing but transient ints and floats: the messages, buffers, receive state and the
round-trip and frame-log rings are built in ``__init__``/``configure``. python-can itself allocates a ``Message``
per received frame on every interface, and ``udp_multicast`` packs each frame with msgpack; that cost is the
library's and is part of the measured round trip. The ``stdlib`` driver (:mod:`.stdlib_bus`, the target's) allocates
nothing that lasts on either side: one reused frame object over a preallocated ``recv_into`` buffer.

Where each job lives
--------------------
:class:`CanHal` stacks one class per job (:mod:`.link` says how): the shared state in :mod:`.link`, the cycle and
the receive path in :mod:`.classic_path`, SecOC in :mod:`.secured_path`, configure and the handshakes in
:mod:`.startup`, and construction, close and the statistics here.
"""

from __future__ import annotations

from array import array
from typing import Any, Callable

from ...firmware.config import Config, ConfigError
from ...firmware.fpga.registers import pwm_settings
from ...firmware.rt.clock import LoopClock
from ...firmware.rt.stats import percentile
from ...firmware.safety import periods_in
from .bus import BusSpec
from .fixes import BusFixes
from .frame import CanFrame
from .hook import FrameHook
from .link import DISABLE as _DISABLE
from .link import N_SEC_RESULTS as _N_SEC_RESULTS
from .protocol import (
    CMD_DLC,
    CMD_IDS,
    N_NODES,
    DriverFault,
    DriverState,
    FirmwareRx,
    Result,
    command_tx,
)
from .recorder import FrameRecorder
from .startup import StartUp

__all__ = ["CanHal"]


class CanHal(StartUp):
    """The ``can`` backend: commands out, feedback and status in, over python-can or the stdlib driver.

    Parameters
    ----------
    cfg : Config
        Validated configuration with the ``can`` section (``hal/params_can.toml``).
    clock : LockstepClock or MonotonicClock
        A clock whose ``realtime`` is False selects lockstep mode, unless ``mode`` says otherwise.
    bus : can.BusABC, optional
        An open bus to use (a ``virtual`` one in tests); it is not shut down by :meth:`close`. Without it the HAL
        opens :class:`BusSpec` from ``cfg`` and the arguments below at configure time, and owns it.
    interface, channel, port, bitrate : optional
        Override ``can.interface``, ``can.channel``, ``can.udp_port``, ``can.bitrate``.
    spec : BusSpec, optional
        The bus, already resolved (then the four above are ignored).
    mode : {"lockstep", "realtime"}, optional
        Default: from ``clock.realtime``.
    hook : FrameHook, optional
        Between the bus and the codec, both directions (fault injection).
    log_writer : can.Listener, optional
        Receives every frame sent and received (before the hook on receive, after it on send: what was on the
        wire), through a :class:`FrameRecorder`. The caller stops it after :meth:`close`.
    pump : callable, optional
        Called whenever the HAL is about to wait for frames: lets a peer in the same thread (an in-process
        driver-node simulation on a ``virtual`` bus) answer. Waits then poll instead of blocking.
    """

    name = "can"
    has_truth = False

    def __init__(
        self,
        cfg: Config,
        clock: LoopClock,
        bus: Any = None,
        interface: str | None = None,
        channel: str | None = None,
        port: int | None = None,
        bitrate: int | None = None,
        mode: str | None = None,
        hook: FrameHook | None = None,
        log_writer: Any = None,
        pump: Callable[[], Any] | None = None,
        spec: BusSpec | None = None,
    ) -> None:
        super().__init__(cfg, clock)
        self._init_mode(cfg, clock, mode)
        self._init_limits(cfg)
        self._init_bus(cfg, bus, spec, (interface, channel, port, bitrate), hook, pump, log_writer)
        self._init_frames(cfg, self._message_type(bus))
        self._init_counters(cfg)

    # -- construction, in steps (each reads its part of the can section; the order is the checks' order) ---------
    def _init_mode(self, cfg: Config, clock: LoopClock, mode: str | None) -> None:
        """Lockstep or real time, and the read's wait: refused here when the budget does not fit the period."""
        c = cfg.can
        if mode is None:
            mode = "realtime" if getattr(clock, "realtime", False) else "lockstep"
        if mode not in ("lockstep", "realtime"):
            raise ValueError(f"mode = {mode!r}: must be 'lockstep' or 'realtime'")
        self.mode = mode
        self.lockstep = mode == "lockstep"
        period_us = cfg.loop.period_s * 1e6
        budget_us = c.receive_budget_us
        if not self.lockstep and budget_us >= period_us:
            raise ConfigError("can.receive_budget_us", budget_us,
                              f"must be < loop.period_s = {period_us:g} us in real-time mode")
        self._wait_s = c.lockstep_timeout_ms * 1e-3 if self.lockstep else budget_us * 1e-6
        self._boot_s = c.boot_timeout_ms * 1e-3

    def _init_limits(self, cfg: Config) -> None:
        """The link's limits in cycles and its two leaky buckets, converted from the configuration once."""
        c = cfg.can
        T = float(cfg.loop.period_s)
        # Sends failing for as long as a node's command timeout: the nodes have stopped by then.
        self._max_send_errors = max(1, N_NODES * periods_in(c.node_command_timeout_ms, T))
        self._resync_after = periods_in(c.resync_after_ms, T) if c.resync_after_ms > 0 else 0
        if c.resync_after_ms > 0 and self._resync_after < 1:
            self._resync_after = 1
        # COMMAND_ERRORS: a leaky bucket of error_limit frames that drains error_limit per window, per cycle.
        self._error_limit = float(c.command_error_limit)
        self._error_drain = self._error_limit * T / (c.command_error_window_ms * 1e-3)
        # The freshness alarm (issue 22): a leaky bucket per node of secured frames refused for their freshness.
        self._stale_limit = float(c.stale_alarm_limit)
        self._stale_drain = self._stale_limit * T / (c.stale_alarm_window_ms * 1e-3)
        self._stale_bucket = [0.0] * N_NODES
        self.freshness_alarm = [False] * N_NODES
        self.freshness_alarms = [0] * N_NODES
        self._error_bucket = 0.0
        self.error_bucket_peak = 0.0
        self._bad_counter_seen = 0
        self._node_rejects_new = 0
        self._last_rejected = [-1] * N_NODES
        self._id_filter = c.id_filter
        self._flush_per_cycle = None if self.lockstep else c.log_flush_per_cycle
        # The drive's PWM steps per direction (PWMx_nMAX + 1): duties are rounded to them before packing.
        self._pwm_steps = float(pwm_settings(cfg.drive.pwm_frequency_hz)[1] + 1) if c.quantize_to_pwm else 0.0
        self._q = [0.0] * 4

    def _init_bus(self, cfg: Config, bus: Any, spec: BusSpec | None,
                  overrides: tuple[str | None, str | None, int | None, int | None], hook: FrameHook | None,
                  pump: Callable[[], Any] | None, log_writer: Any) -> None:
        """The bus (given, or resolved from the configuration and ``overrides``: interface, channel, port,
        bitrate), the hook, the pump and the frame log."""
        self.spec = spec
        if bus is None and spec is None:
            self.spec = BusSpec.from_config(cfg, *overrides)
        self._bus = bus
        self._own_bus = bus is None
        self.hook = hook
        self.pump = pump
        self.recorder = None
        if log_writer is not None:
            ch = self.spec.log_channel if self.spec is not None else "virtual0"
            self.recorder = FrameRecorder(log_writer, cfg.can.log_capacity_frames, ch)

    def _init_frames(self, cfg: Config, message: Any) -> None:
        """The receive state, the beacon's fixes and the preallocated messages: classic, or SecOC's CAN FD ones."""
        c = cfg.can
        self.rx = FirmwareRx(max_delta=c.e2e_max_delta)
        # The beacon node's fixes (hal/can/fixes.py): the declared capability, unless a serial device is the source.
        self.bus_fixes = None
        if bool(c.beacon_frame):
            if bool(c.secoc):
                raise ConfigError("can.beacon_frame", True, "the beacon frame is not authenticated: with can.secoc = "
                                  "true give the fixes over localization.serial_device")
            if self.beacon_serial is None:
                self.bus_fixes = BusFixes(int(c.e2e_max_delta))
                self.position_fixes = True
        self._cmd_tx = tuple(command_tx(n) for n in range(N_NODES))
        # SecOC (issue 17): authenticated CAN FD frames; the classic protocol otherwise (hal/can/secoc/).
        self.secoc = bool(c.secoc)
        self.sec = None  # built by _build_secured when can.secoc is on
        self.cmd_synced = [False] * N_NODES
        self.node_auth_rejected = [0] * N_NODES
        self.sec_results = [0] * _N_SEC_RESULTS
        self.sync_restarts = [0] * N_NODES
        self.persist_errors = 0
        self._sync_t = [0.0] * N_NODES
        self._sync_msgs = ()
        if self.secoc:
            self._build_secured(c, message)
        else:
            self._cmd_msgs = tuple(
                message(arbitration_id=CMD_IDS[n], is_extended_id=False, is_rx=False, dlc=CMD_DLC,
                        data=bytearray(CMD_DLC))
                for n in range(N_NODES)
            )
        # Our own frames, looped back by udp_multicast without an ID filter: the commands, and the sync requests
        # and confirms with SecOC on.
        sync: tuple[tuple[Any, Any], ...] = self._sync_msgs
        self._own_ids = frozenset(CMD_IDS) | frozenset(m.arbitration_id for pair in sync for m in pair)

    def _init_counters(self, cfg: Config) -> None:
        """The per-node receive state and the statistics (plain attributes: incremented in place, read by stats())."""
        self._fresh = [False] * N_NODES
        self._missed_run = [0] * N_NODES
        self._t_sent = [0.0] * N_NODES
        self._rtt_open = [False] * N_NODES
        self._rtt = array("d", bytes(8 * cfg.can.rtt_samples))
        self.rtt_count = 0
        self._was_running = [False] * N_NODES
        self.frames_sent = 0
        self.frames_received = 0
        self.send_errors = 0
        self._send_errors_run = 0
        self.echoes = 0
        self.other_frames = 0
        self.missing_feedback = [0] * N_NODES
        self.resyncs = [0] * N_NODES
        self.node_restarts = [0] * N_NODES
        self.node_fault = [False] * N_NODES
        self.commands_written = 0
        self.bus_errors = {}
        self.silent = [False] * N_NODES
        self.faults_cleared = 0

    def _message_type(self, bus: Any) -> Any:
        """The frame class the bus driver sends: :class:`~.frame.CanFrame` on the stdlib driver (no python-can
        needed), ``can.Message`` otherwise."""
        from .stdlib_bus import StdlibCanBus

        if isinstance(bus, StdlibCanBus) or (bus is None and self.spec is not None and self.spec.driver == "stdlib"):
            return CanFrame
        import can

        return can.Message

    # -- lifecycle hooks (configure and activate: .startup) ---------------------------------------------------
    def _deactivate(self) -> None:
        self._send_pair(self._zeros, _DISABLE)

    def _close(self) -> None:
        try:
            self._persist()
            if self.recorder is not None:
                self.recorder.flush()
        finally:
            if self._own_bus and self._bus is not None:
                self._bus.shutdown()
                self._bus = None

    # -- figures -----------------------------------------------------------------------------------------------------
    def rtt_samples_s(self) -> list[float]:
        """The recorded command-to-feedback round trips [s], oldest first (the ring keeps the latest)."""
        buf = self._rtt
        n = min(self.rtt_count, len(buf))
        start = self.rtt_count - n
        return [buf[(start + i) % len(buf)] for i in range(n)]

    def stats(self) -> dict[str, Any]:
        """Frame and link statistics for ``metrics.json`` (plain Python types)."""
        rx = self.rx
        rtt = sorted(self.rtt_samples_s())
        us = 1e6
        nodes = [self._node_stats(n) for n in range(N_NODES)]
        return {
            "bus": self.spec.describe() if self.spec is not None else str(getattr(self._bus, "channel_info", "given")),
            "mode": self.mode,
            "frames_sent": self.frames_sent,
            "frames_received": self.frames_received,
            "command_pairs": self.commands_written,
            "send_errors": self.send_errors,
            "bus_errors": dict(self.bus_errors),
            "command_error_bucket_peak": self.error_bucket_peak,
            "device_fault_reason": self.device_fault_reason.name if self.device_fault else None,
            "device_fault_text": self.device_fault_text or None,
            "faults_cleared": self.faults_cleared,
            "results": {r.name: rx.results[r] for r in Result},
            "rejected": sum(rx.results[r] for r in Result if r is not Result.OK) + (
                sum(self.sec_results[1:]) if self.sec is not None else 0),
            "secoc": self._secoc_stats(),
            "own_echoes": self.echoes,
            "device_fault": self.device_fault,
            "reads": self.reads,
            "stale_reads": self.stale_reads,
            "fresh_fraction": (1.0 - self.stale_reads / self.reads) if self.reads else None,
            "round_trip_us": {
                "n": len(rtt),
                "p50": percentile(rtt, 50.0) * us if rtt else None,
                "p99": percentile(rtt, 99.0) * us if rtt else None,
                "max": rtt[-1] * us if rtt else None,
            },
            "frame_log": None if self.recorder is None else {
                "written": self.recorder.written, "dropped": self.recorder.dropped,
            },
            "nodes": nodes,
            "beacon": None if self.bus_fixes is None else self.bus_fixes.stats(),
        }

    def _node_stats(self, n: int) -> dict[str, Any]:
        """One node's figures for :meth:`stats`."""
        rx = self.rx
        fb, st = rx.feedback[n], rx.status[n]
        try:
            state = DriverState(st.state).name
        except ValueError:
            state = str(st.state)
        try:
            fault = DriverFault(st.fault).name
        except ValueError:
            fault = str(st.fault)
        return {
            "feedback_accepted": fb.e2e.accepted,
            "feedback_lost": fb.e2e.lost,
            "feedback_bad_crc": fb.e2e.bad_crc,
            "feedback_bad_counter": fb.e2e.bad_counter,
            "feedback_bad_length": fb.bad_length,
            "status_accepted": st.e2e.accepted,
            "status_rejected": st.e2e.bad_crc + st.e2e.bad_counter + st.bad_length,
            "missing_feedback_cycles": self.missing_feedback[n],
            "resyncs": self.resyncs[n],
            "restarts_seen": self.node_restarts[n],
            "fault_seen": self.node_fault[n],
            "last_state": state,
            "last_fault_reason": fault,
            "cmd_rejected_reported": st.cmd_rejected,
            "bus_voltage_V": st.bus_voltage_V,
        }
