"""The ``can`` backend's state, declared once, and the steps its jobs call across files.

:class:`~.backend.CanHal` is built from one class per job, each in its own file and each extending the one
before it:

* :class:`CanLink` (here): every attribute the jobs share, with its type and unit, and the secured path's steps
  that the classic path calls (abstract here, so that a job never reaches for a method it cannot see);
* :class:`~.classic_path.ClassicPath`: the cycle (write, read, the receive path, the classic E2E decode, the
  COMMAND_ERRORS bucket, the latched device fault);
* :class:`~.secured_path.SecuredPath`: SecOC (the secured receipt, the sync exchange's retries, the invalid-MAC
  budget and the freshness alarm, the epoch file);
* :class:`~.startup.StartUp`: configure and the start-up handshakes (classic and secured), ready and activate,
  and the operator's clear exchange;
* :class:`~.backend.CanHal`: construction from the configuration, close, and the statistics.

The attributes are assigned in :meth:`CanHal.__init__ <.backend.CanHal.__init__>`; the per-cycle methods bind
the ones they use to locals, as before the split, so that the split costs the cycle nothing.
"""

from __future__ import annotations

import abc
from array import array
from typing import TYPE_CHECKING, Any, Callable

from ..base import Hal
from .protocol import CommandMode, DriverState, FeedbackFlag, FirmwareRx, Result

if TYPE_CHECKING:
    from .bus import BusSpec
    from .fixes import BusFixes
    from .hook import FrameHook
    from .protocol.e2e import E2ETx
    from .recorder import FrameRecorder
    from .secoc.endpoints import FirmwareSecurity

OK = int(Result.OK)
WRONG_ID = int(Result.WRONG_ID)
BAD_COUNTER = int(Result.BAD_COUNTER)
ENABLE = int(CommandMode.ENABLE)
DISABLE = int(CommandMode.DISABLE)
CLEAR_FAULT = int(CommandMode.CLEAR_FAULT)
FB_FAULT = int(FeedbackFlag.FAULT)
FB_CMD_FRESH = int(FeedbackFlag.CMD_FRESH)
ST_BOOT = int(DriverState.BOOT)
ST_DISABLED = int(DriverState.DISABLED)
ST_ENABLED = int(DriverState.ENABLED)
ST_FAULT = int(DriverState.FAULT)
SEC_OK = 0
SEC_NOT_SYNCED = 5
SEC_BAD_FRESHNESS = 6
SEC_BAD_MAC = 7
N_SEC_RESULTS = 8  # secoc.SecResult: OK .. BAD_MAC


class CanLink(Hal):
    """What every job of the ``can`` backend reads and writes (assigned by :class:`~.backend.CanHal`)."""

    # -- mode and limits (from the configuration, once) ---------------------------------------------------------
    mode: str  # "lockstep" or "realtime"
    lockstep: bool
    _wait_s: float  # [s] the read's wait for feedback: can.lockstep_timeout_ms or can.receive_budget_us
    _boot_s: float  # [s] can.boot_timeout_ms
    _max_send_errors: int  # [sends] failing in a row before the device fault (can.node_command_timeout_ms)
    _resync_after: int  # [cycles] without a node's feedback before its link counts as lost; 0: never
    _error_limit: float  # [frames] the COMMAND_ERRORS bucket's size
    _error_drain: float  # [frames/cycle] its drain
    _stale_limit: float  # [frames] the freshness alarm's bucket size, per node
    _stale_drain: float  # [frames/cycle] its drain
    _id_filter: bool
    _flush_per_cycle: int | None  # [frames] of the frame log per wait_tick; None: all (lockstep)
    _pwm_steps: float  # the drive's PWM steps per direction; 0.0: no rounding

    # -- the bus and what sits on it -----------------------------------------------------------------------------
    spec: BusSpec | None
    _bus: Any  # python-can's BusABC or the stdlib driver: whatever the interface returns
    _own_bus: bool
    hook: FrameHook | None
    pump: Callable[[], Any] | None
    recorder: FrameRecorder | None
    rx: FirmwareRx
    bus_fixes: BusFixes | None
    _cmd_tx: tuple[E2ETx, ...]
    _cmd_msgs: tuple[Any, ...]  # can.Message or CanFrame, one per node, preallocated
    _own_ids: frozenset[int]
    _q: list[float]  # the duties rounded to the PWM step, reused

    # -- SecOC -------------------------------------------------------------------------------------------------
    secoc: bool
    sec: FirmwareSecurity | None
    cmd_synced: list[bool]  # the nodes' CmdSynced, from their last authenticated status
    node_auth_rejected: list[int]  # the nodes' AuthRejected (their MAC failures), same source
    sec_results: list[int]  # secured frames checked, by secoc.SecResult
    sync_restarts: list[int]
    persist_errors: int
    _sync_t: list[float]  # [s, time.monotonic] when each node's exchange last moved
    _sync_msgs: tuple[tuple[Any, Any], ...]  # (request, confirm) per node
    _stale_bucket: list[float]  # [frames] per node
    freshness_alarm: list[bool]  # latched; reported in stats()["secoc"]
    freshness_alarms: list[int]  # how many times it was raised (re-raised after clear_node_faults)

    # -- receive state and statistics ---------------------------------------------------------------------------
    _error_bucket: float  # [frames]
    error_bucket_peak: float
    _bad_counter_seen: int
    _node_rejects_new: int
    _last_rejected: list[int]
    _fresh: list[bool]  # accepted feedback since the last command pair, by node
    _missed_run: list[int]  # [cycles] without feedback in a row, by node
    _t_sent: list[float]  # [s, time.time] when the last command to each node was sent
    _rtt_open: list[bool]
    _rtt: array[float]  # [s] the round-trip ring
    rtt_count: int
    _was_running: list[bool]
    frames_sent: int
    frames_received: int
    send_errors: int
    _send_errors_run: int
    echoes: int
    other_frames: int  # extended, remote or error frames: never decoded
    missing_feedback: list[int]
    resyncs: list[int]
    node_restarts: list[int]
    node_fault: list[bool]
    commands_written: int
    bus_errors: dict[str, int]  # exceptions from the bus layer, by type: counted, never fatal
    silent: list[bool]  # lockstep: a node that stopped answering is polled, not waited for
    faults_cleared: int

    # -- the secured path's steps the classic path calls (secured_path.py), only with can.secoc on ----------------
    @abc.abstractmethod
    def _check_secured(self, aid: int, data: Any) -> bool:
        """SecOC receipt of one frame; True when it is a feedback or status frame to use."""

    @abc.abstractmethod
    def _start_sync(self, n: int) -> None:
        """Begin the sync exchange with node ``n``."""

    @abc.abstractmethod
    def _sync_in_progress(self, n: int) -> bool:
        """Node ``n``'s exchange is under way."""

    @abc.abstractmethod
    def _sync_poll(self) -> None:
        """Retries of the sync exchange."""
