"""The simulated driver nodes' shared state: one node's protocol record (:class:`DriverNode`) and what every job of
:class:`~.driver_node.DriverNodes` reads and writes (:class:`NodesState`).

:class:`~.driver_node.DriverNodes` stacks one class per job, each in its own file:

* :class:`NodesState` (here): the attributes, declared once with their units;
* :class:`~.driver_world.WorldCoupling`: the FPGA registers and the world behind them (duties in, plant steps);
* :class:`~.driver_logic.NodeLogic`: the node state machine, the clear exchange, the command counter's resync,
  and the feedback and status frames out;
* :class:`~.driver_responder.SecocResponder`: SecOC (secured commands, the sync responder, the invalid-MAC budget);
* :class:`~.driver_watchdog.Watchdog`: the command watchdog and the node's time (command pairs in lockstep, the
  wall clock in real time);
* :class:`~.driver_node.DriverNodes`: construction, the receive loop (``poll``, ``run``), restart and the figures.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Callable, MutableSequence

from ..firmware.config import Config
from ..firmware.fpga.personality import FpgaPersonality
from ..firmware.fpga.registers import WheelChannels
from ..hal.can.hook import FrameHook
from ..hal.can.protocol import (
    FEEDBACK_DLC,
    FEEDBACK_IDS,
    NODE_WHEELS,
    STATUS_DLC,
    STATUS_IDS,
    CommandMode,
    DriverFault,
    DriverState,
    FeedbackFlag,
    NodeRx,
    Result,
    feedback_tx,
    status_tx,
)
from .world import PlantModel, World

if TYPE_CHECKING:
    from ..hal.can.secoc.endpoints import NodeSecurity
    from .can_beacon import CanBeaconNode

OK = int(Result.OK)
BAD_COUNTER = int(Result.BAD_COUNTER)
ENABLE = int(CommandMode.ENABLE)
CLEAR_FAULT = int(CommandMode.CLEAR_FAULT)
BOOT, DISABLED, ENABLED, FAULT = (int(DriverState.BOOT), int(DriverState.DISABLED), int(DriverState.ENABLED),
                                  int(DriverState.FAULT))
SEC_OK, SEC_BAD_MAC = 0, 7  # secoc.SecResult
F_ENABLED, F_FAULT, F_CMD_FRESH = int(FeedbackFlag.ENABLED), int(FeedbackFlag.FAULT), int(FeedbackFlag.CMD_FRESH)


class DriverNode:
    """One node's protocol and state (its FPGA channels and the world are shared, held by :class:`DriverNodes`)."""

    __slots__ = (
        "index", "wheels", "rx", "fb_tx", "st_tx", "fb_msg", "st_msg", "state", "fault", "missed", "pending",
        "valid_in_period", "cmd_fresh", "last_valid_wall", "rejected", "watchdog_trips", "feedback_sent",
        "status_sent", "commands_accepted", "error_bucket", "clear_pending", "clear_deadline", "clears",
        "clear_refused", "resync_candidate", "resyncs", "sec", "resp_msg",
    )

    def __init__(self, index: int, duties: MutableSequence[float], max_delta: int,
                 sec: NodeSecurity | None = None) -> None:
        import can

        self.index = index
        self.wheels = NODE_WHEELS[index]
        self.rx = NodeRx(index, duties, max_delta)
        self.fb_tx = feedback_tx(index)
        self.st_tx = status_tx(index)
        self.sec = sec  # NodeSecurity (hal/can/secoc/endpoints.py) when can.secoc is on
        self.resp_msg = None
        if sec is None:
            self.fb_msg = can.Message(arbitration_id=FEEDBACK_IDS[index], is_extended_id=False, is_rx=False,
                                      dlc=FEEDBACK_DLC, data=bytearray(FEEDBACK_DLC))
            self.st_msg = can.Message(arbitration_id=STATUS_IDS[index], is_extended_id=False, is_rx=False,
                                      dlc=STATUS_DLC, data=bytearray(STATUS_DLC))
        else:
            n_fb, n_st = sec.fb_tx.layout.length, sec.st_tx.layout.length
            self.fb_msg = can.Message(arbitration_id=FEEDBACK_IDS[index], is_extended_id=False, is_rx=False,
                                      dlc=n_fb, data=bytearray(n_fb), is_fd=True, bitrate_switch=True)
            self.st_msg = can.Message(arbitration_id=STATUS_IDS[index], is_extended_id=False, is_rx=False,
                                      dlc=n_st, data=bytearray(n_st), is_fd=True, bitrate_switch=True)
            buf = sec.responder.response_buf
            self.resp_msg = can.Message(arbitration_id=sec.responder.response_tx.layout.frame_id,
                                        is_extended_id=False, is_rx=False, dlc=len(buf), data=buf, is_fd=True,
                                        bitrate_switch=True)
        self.state = BOOT
        self.fault = int(DriverFault.NONE)
        self.missed = 0  # consecutive periods without a valid command
        self.pending = False  # lockstep: this node's frame of the current pair has arrived
        self.valid_in_period = False
        self.cmd_fresh = False  # a valid command since the last feedback frame
        self.last_valid_wall = 0.0
        self.rejected = 0
        self.watchdog_trips = 0
        self.feedback_sent = 0
        self.status_sent = 0
        self.commands_accepted = 0
        self.error_bucket = 0.0  # [frames] rejected commands not yet drained (COMMAND_ERRORS past the limit)
        self.clear_pending = -1  # alive counter of an accepted clear request, -1 when none is pending
        self.clear_deadline = 0.0  # [s, wall clock] the confirmation must come before this
        self.clears = 0  # latched faults cleared by the exchange
        self.clear_refused = 0  # CLEAR_FAULT commands that did not complete an exchange
        self.resync_candidate = -1  # alive counter of a CRC-valid command that jumped the window, -1 when none
        self.resyncs = 0  # command counter windows restarted after a gap (two in-sequence frames past it)


class NodesState:
    """What every job of :class:`~.driver_node.DriverNodes` shares (assigned in its ``__init__``)."""

    cfg: Config
    bus: Any  # python-can's BusABC: whatever the interface returns
    mode: str  # "lockstep" or "realtime"
    lockstep: bool
    hook: FrameHook | None
    events: Callable[[dict[str, Any]], None] | None
    clock: Callable[[], float]  # [s] the wall clock
    period_s: float  # [s] loop.period_s
    watchdog_periods: int  # [periods] can.node_command_timeout_ms
    error_limit: float  # [frames] the COMMAND_ERRORS bucket's size
    error_drain: float  # [frames/period] its drain
    clear_timeout_s: float  # [s] can.clear_confirm_timeout_ms
    lockstep_watchdog_s: float  # [s] can.lockstep_watchdog_ms
    status_every: int  # [periods] between status frames
    bus_voltage_V: float
    temperature_degC: float
    max_delta: int
    world: World
    plant: PlantModel  # the world's plant: the ideal one or the physics one
    fpga: FpgaPersonality
    _wheels: tuple[WheelChannels, ...]  # the FPGA's wheel channels
    cmd_duties: list[float]  # last accepted command duties, by wheel (written by the NodeRx objects)
    secoc: bool
    _sec: tuple[NodeSecurity | None, ...]  # per node (hal/can/secoc/endpoints.py); None without can.secoc
    nodes: tuple[DriverNode, ...]
    _counts: list[int]
    _pwm_top: int  # PWMx_nMAX
    beacon: CanBeaconNode | None  # the world's fixes on the bus (host_sim/can_beacon.py)
    periods: int  # plant periods simulated
    overruns: int
    frames_received: int
    frames_sent: int
    send_errors: int
    bus_errors: dict[str, int]  # exceptions from the bus layer (send or receive), by type, survived
    ignored_frames: int
    _status_countdown: int  # [periods]
    _next_tick: float  # [s, wall clock]
    _last_pair_wall: float  # [s, wall clock]
    _last_status_wall: float  # [s, wall clock]
