"""Hot-path codec of the motor-driver bus frames (layout: ``mwomr.dbc``, rationale: the package docstring).

Two sides use it:

* the **firmware** packs :func:`pack_command` for each node every cycle and decodes what comes back with
  :meth:`FirmwareRx.decode` (or :func:`unpack_feedback` / :func:`unpack_status` directly);
* a **driver node** decodes its command with :meth:`NodeRx.decode` (or :func:`unpack_command`) and answers with
  :func:`pack_feedback` every period and :func:`pack_status` every :data:`STATUS_PERIOD_S`.

Rules of the hot path
---------------------
* Frames are written into ``bytearray`` buffers the caller allocated once (a python-can ``Message.data`` can be
  the buffer itself). Decoded values go into lists and ``__slots__`` objects allocated at construction. No call
  allocates a list, tuple, dict or array; transient ints and floats only. Frames are packed with precompiled
  ``struct.Struct.pack_into`` (measured here: ~160 ns for a command body against ~230 ns for five byte stores)
  and read byte by byte: ``unpack_from`` would build a tuple per frame, and ``int.from_bytes`` needs a slice.
* Nothing here raises on received data. Every receive function returns a :class:`~.e2e.Result`, and only
  ``Result.OK`` means the values were written. For any ``int`` arbitration ID and any bytes-like ``data``
  (``bytes``, ``bytearray``, ``memoryview`` of bytes) of any length, :meth:`FirmwareRx.decode` and
  :meth:`NodeRx.decode` return one of ``OK``, ``WRONG_ID``, ``BAD_LENGTH``, ``BAD_CRC``, ``BAD_COUNTER``.
  A wrong data ID shows as ``BAD_CRC`` (the data ID is inside the CRC, see :mod:`.e2e`).
* The pack functions never raise for any value of the documented types (float fields take any float, NaN and
  infinities included; int fields any int): duties are clamped to [-1, 1] and NaN is sent as 0, counts are
  taken modulo 2^24, other fields are masked or clamped to their width, as documented per function.

Encoder counts
--------------
A feedback frame carries the low 24 bits of each of the node's U32 quadrature counters (two full U32 counters
and the E2E header do not fit in 8 bytes). :class:`FeedbackRx` unwraps them into U32 counters of its own: each
step is the 24-bit difference taken as signed, in [-2^23, 2^23), added modulo 2^32. Absolute low bits, not
per-frame deltas, are sent so that a lost frame loses no counts. The reconstructed counter therefore

* equals the node's counter modulo 2^24 at every accepted frame (its top byte starts at 0), and
* changes by exactly what the node's counter changed by, modulo 2^32, so it wraps at 2^32 like the FPGA's
  ``ENCxCNTR`` registers and a speed estimate built on differences modulo 2^32 is exact,

as long as fewer than 2^23 counts (2048 revolutions at 4096 counts/rev) pass between two accepted frames.
"""

from __future__ import annotations

import enum
import struct
from typing import MutableSequence, Sequence, TypeVar

from ....firmware.fpga.registers import U32_MASK
from ....firmware.kinematics import N_WHEELS, Wheel
from .e2e import (
    BAD_LENGTH,
    DEFAULT_MAX_DELTA,
    OK,
    WRONG_ID,
    Buffer,
    E2ERx,
    E2ETx,
    Result,
    check,
    protect,
)

__all__ = [
    "N_NODES", "NODE_WHEELS",
    "CMD_IDS", "FEEDBACK_IDS", "STATUS_IDS", "MESSAGE_NAMES",
    "CMD_DLC", "FEEDBACK_DLC", "STATUS_DLC",
    "CMD_DATA_IDS", "FEEDBACK_DATA_IDS", "STATUS_DATA_IDS", "STATUS_PERIOD_S",
    "DUTY_RAW_MAX", "DUTY_LSB", "COUNT_BITS", "COUNT_MASK", "BUS_VOLTAGE_LSB_V", "TEMPERATURE_OFFSET_DEGC",
    "CommandMode", "FeedbackFlag", "DriverState", "DriverFault",
    "command_tx", "feedback_tx", "status_tx",
    "CommandRx", "FeedbackRx", "StatusRx", "FirmwareRx", "NodeRx",
    "pack_command", "unpack_command", "pack_feedback", "unpack_feedback", "pack_status", "unpack_status",
    "command_body", "feedback_body", "status_body",
    "CLEAR_REQUEST_RAW", "CLEAR_CONFIRM_RAW", "clear_words", "pack_command_raw",
]

# --------------------------------------------------------------------------------------------------------------
# Nodes and wheels: node n drives the wheels NODE_WHEELS[n] = (wheel on its channel A, wheel on its channel B).
N_NODES = 2
NODE_WHEELS: tuple[tuple[int, int], ...] = (
    (int(Wheel.W1), int(Wheel.W2)),
    (int(Wheel.W3), int(Wheel.W4)),
)

# Arbitration IDs (11-bit), indexed by node. Lower ID wins arbitration: commands first, then feedback, then
# status. 0x000..0x10F stay free for anything that must outrank the commands (an emergency stop, say).
CMD_IDS: tuple[int, ...] = (0x110, 0x111)
FEEDBACK_IDS: tuple[int, ...] = (0x120, 0x121)
STATUS_IDS: tuple[int, ...] = (0x170, 0x171)
MESSAGE_NAMES: dict[int, str] = {
    0x110: "DRV0_Command", 0x111: "DRV1_Command",
    0x120: "DRV0_Feedback", 0x121: "DRV1_Feedback",
    0x170: "DRV0_Status", 0x171: "DRV1_Status",
}

CMD_DLC = 6  # [bytes]
FEEDBACK_DLC = 8  # [bytes]
STATUS_DLC = 7  # [bytes]

# E2E data IDs (never transmitted; attribute E2EDataID in the DBC). They share the high byte 0x4D, so any two
# differ only in the low byte and the CRC always tells them apart (see e2e.py).
CMD_DATA_IDS: tuple[int, ...] = (0x4D10, 0x4D11)
FEEDBACK_DATA_IDS: tuple[int, ...] = (0x4D20, 0x4D21)
STATUS_DATA_IDS: tuple[int, ...] = (0x4D70, 0x4D71)

STATUS_PERIOD_S = 0.010  # [s] status/heartbeat period (GenMsgCycleTime 10 ms); commands/feedback: loop period

# Scalings, the same as the DBC's (factor, offset).
DUTY_RAW_MAX = 32767  # raw duty of +1; -32767 is -1 and the raw -32768 is clamped to -1 on receipt
DUTY_LSB = 1.0 / DUTY_RAW_MAX  # [1] per raw unit; written in the DBC as repr(1/32767), so cantools agrees bit for bit
COUNT_BITS = 24
COUNT_MASK = (1 << COUNT_BITS) - 1
_COUNT_HALF = 1 << (COUNT_BITS - 1)
_COUNT_MOD = 1 << COUNT_BITS
BUS_VOLTAGE_LSB_V = 0.01  # [V] per raw unit, raw 0..65535
TEMPERATURE_OFFSET_DEGC = -40.0  # [degC] at raw 0, 1 degC per raw unit, raw 0..255


# Bodies of the frames from byte 1 on (byte 0 is the CRC, written by e2e.protect after the body). The 24-bit
# counts go in as a U16 and a U8, struct having no 3-byte type.
_CMD_BODY = struct.Struct("<Bhh")  # counter|mode << 4, duty A, duty B
_FEEDBACK_BODY = struct.Struct("<BHBHB")  # counter|flags << 4, count A bits 0-15, 16-23, count B bits 0-15, 16-23
_STATUS_BODY = struct.Struct("<BBHBB")  # counter|state << 4, fault reason, bus voltage, temperature, rejected


class CommandMode(enum.IntEnum):
    """``Mode`` of a command frame (2 bits). The wire value 3 is reserved and received as ``DISABLE``."""

    DISABLE = 0  # power stage off; the duties are ignored
    ENABLE = 1  # apply the duties
    CLEAR_FAULT = 2  # one half of the exchange that clears a latched fault (clear_words); no duty is applied


# Clearing a node's latched FAULT is a deliberate exchange, never one frame: a CLEAR_FAULT *request* whose duty
# words are (CLEAR_REQUEST_RAW, the fault code being cleared), then, as the very next valid command to that node
# (alive counter exactly one step on) and within can.clear_confirm_timeout_ms, a CLEAR_FAULT *confirmation* whose
# words are (CLEAR_CONFIRM_RAW, the code's complement). A random frame passes the E2E check about once in 1365
# and then matches a request's 32 bits once in 2^32 more, and one forged frame cannot be both halves.
CLEAR_REQUEST_RAW = 0x4352  # "CR", int16 duty word A of the request
CLEAR_CONFIRM_RAW = 0x434B  # "CK", int16 duty word A of the confirmation


def clear_words(fault_code: int, confirm: bool) -> tuple[int, int]:
    """The two raw int16 duty words of the clear exchange's request or confirmation for ``fault_code``."""
    code = int(fault_code) & 0xFF
    return (CLEAR_CONFIRM_RAW, (~code) & 0x7FFF) if confirm else (CLEAR_REQUEST_RAW, code)


class FeedbackFlag(enum.IntFlag):
    """Bits 7..4 of byte 1 of a feedback frame, as the 4-bit value ``FeedbackRx.flags`` (bit 3 is reserved)."""

    ENABLED = 1  # the power stage is on and applies the last accepted duty
    FAULT = 2  # the node is in FAULT with zero duty; the reason is in its status frame
    CMD_FRESH = 4  # a valid command arrived since the previous feedback frame


class DriverState(enum.IntEnum):
    """``State`` of a status frame (4 bits; 4..15 unused), the node's lifecycle."""

    BOOT = 0
    DISABLED = 1  # ready, power stage off
    ENABLED = 2  # power stage on, duties applied
    FAULT = 3  # duty forced to zero; the status frame's FaultReason signal (DriverFault) says why


class DriverFault(enum.IntEnum):
    """Why a driver node is in FAULT: the ``FaultReason`` signal of its status frame (8 bits; 0 when it is not).

    Named for the driver so that it does not clash with the loop's own ``firmware.safety.FaultReason``.
    """

    NONE = 0
    WATCHDOG_TIMEOUT = 1  # no valid command within the node's watchdog timeout
    UNDERVOLTAGE = 2
    OVERVOLTAGE = 3
    OVERCURRENT = 4
    OVERTEMPERATURE = 5
    COMMAND_ERRORS = 6  # too many rejected command frames (bad CRC, counter or length)
    ENCODER_FAULT = 7
    AUTH_FAILURES = 8  # the invalid-MAC budget tripped: forged frames (secured protocol only, hal/can/secoc)


def _check_node(node: int) -> int:
    if isinstance(node, bool) or not isinstance(node, int) or not 0 <= node < N_NODES:
        raise ValueError(f"node = {node!r}: must be an integer in 0..{N_NODES - 1}")
    return node


def command_tx(node: int) -> E2ETx:
    """Sender state for the command frames to ``node`` (the firmware holds one per node)."""
    return E2ETx(CMD_DATA_IDS[_check_node(node)])


def feedback_tx(node: int) -> E2ETx:
    """Sender state for the feedback frames of ``node`` (held by the node)."""
    return E2ETx(FEEDBACK_DATA_IDS[_check_node(node)])


def status_tx(node: int) -> E2ETx:
    """Sender state for the status frames of ``node`` (held by the node)."""
    return E2ETx(STATUS_DATA_IDS[_check_node(node)])


_N = TypeVar("_N", int, float)  # a wheel buffer holds counts or duties


def _wheel_buffer(buf: MutableSequence[_N] | None, fill: _N, name: str) -> MutableSequence[_N]:
    if buf is None:
        return [fill] * N_WHEELS
    if len(buf) < N_WHEELS:
        raise ValueError(f"{name} has {len(buf)} entries: needs one per wheel ({N_WHEELS})")
    return buf


# --------------------------------------------------------------------------------------------------------------
# Receive-side state, one object per message and node, owned by the caller.


class _MessageRx:
    """What every receive state has: the node, the message's arbitration ID, its E2E state and length errors."""

    __slots__ = ("node", "arbitration_id", "e2e", "bad_length")

    def __init__(self, node: int, ids: Sequence[int], data_ids: Sequence[int], max_delta: int) -> None:
        self.node = _check_node(node)
        self.arbitration_id = ids[node]
        self.e2e = E2ERx(data_ids[node], max_delta)
        self.bad_length = 0


class CommandRx(_MessageRx):
    """Node-side receive state of the command frames to one node, and the last accepted command.

    Parameters
    ----------
    node : int
        0 or 1.
    duties : mutable sequence of float, optional
        Per-wheel duty buffer, indexed by wheel (length >= 4); an accepted command writes this node's two
        wheels. Pass the same list to both nodes' receivers to get the whole duty vector in one place. A new
        list of zeros when omitted.
    max_delta : int
        E2E counter window (see :class:`~.e2e.E2ERx`).

    Attributes
    ----------
    duties : mutable sequence of float
        Duties in [-1, 1] of the last accepted command, by wheel.
    mode : int
        :class:`CommandMode` of the last accepted command (``DISABLE`` before the first).
    e2e : E2ERx
        Counter state and frame statistics.
    bad_length : int
        Frames rejected for their length.
    """

    __slots__ = ("wheel_a", "wheel_b", "duties", "mode", "raw_a", "raw_b", "counter")

    def __init__(
        self, node: int, duties: MutableSequence[float] | None = None, max_delta: int = DEFAULT_MAX_DELTA
    ) -> None:
        super().__init__(node, CMD_IDS, CMD_DATA_IDS, max_delta)
        self.wheel_a, self.wheel_b = NODE_WHEELS[node]
        self.duties = _wheel_buffer(duties, 0.0, "duties")
        self.mode = int(CommandMode.DISABLE)
        self.raw_a = 0  # the last accepted command's raw int16 duty words and alive counter (the clear exchange)
        self.raw_b = 0
        self.counter = -1


class FeedbackRx(_MessageRx):
    """Firmware-side receive state of one node's feedback frames, and the unwrapped U32 encoder counters.

    Parameters
    ----------
    node : int
        0 or 1.
    counts_u32 : mutable sequence of int, optional
        Per-wheel counter buffer, indexed by wheel (length >= 4); an accepted frame writes this node's two
        wheels. Pass the same list to both nodes' receivers to get all four counters in one place.
    max_delta : int
        E2E counter window (see :class:`~.e2e.E2ERx`).

    Attributes
    ----------
    counts_u32 : mutable sequence of int
        Unwrapped U32 counters [counts] of the last accepted frame, by wheel (see the module docstring).
    flags : int
        :class:`FeedbackFlag` bits of the last accepted frame.
    synced : bool
        False until the first accepted frame, and after :meth:`reset`.
    e2e : E2ERx
    bad_length : int
    """

    __slots__ = ("wheel_a", "wheel_b", "counts_u32", "flags", "synced", "count_a", "count_b")

    def __init__(
        self, node: int, counts_u32: MutableSequence[int] | None = None, max_delta: int = DEFAULT_MAX_DELTA
    ) -> None:
        super().__init__(node, FEEDBACK_IDS, FEEDBACK_DATA_IDS, max_delta)
        self.wheel_a, self.wheel_b = NODE_WHEELS[node]
        self.counts_u32 = _wheel_buffer(counts_u32, 0, "counts_u32")
        self.flags = 0
        self.synced = False
        # Our own copy of the reconstructed counters: the unwrap must not depend on what the caller does with
        # its output list.
        self.count_a = 0
        self.count_b = 0

    def reset(self) -> None:
        """Start the unwrap afresh with the next accepted frame (after a node restart, say)."""
        self.synced = False
        self.e2e.reset()


class StatusRx(_MessageRx):
    """Firmware-side receive state of one node's status frames, and the last accepted status.

    Attributes
    ----------
    state : int
        :class:`DriverState` (raw 4-bit value; ``BOOT`` before the first frame).
    fault : int
        :class:`DriverFault` (raw 8-bit value).
    bus_voltage_V : float
        [V]
    temperature_degC : float
        [degC]
    cmd_rejected : int
        The node's count of rejected command frames, modulo 256.
    e2e : E2ERx
    bad_length : int
    """

    __slots__ = ("state", "fault", "bus_voltage_V", "temperature_degC", "cmd_rejected")

    def __init__(self, node: int, max_delta: int = DEFAULT_MAX_DELTA) -> None:
        super().__init__(node, STATUS_IDS, STATUS_DATA_IDS, max_delta)
        self.state = int(DriverState.BOOT)
        self.fault = int(DriverFault.NONE)
        self.bus_voltage_V = 0.0
        self.temperature_degC = 0.0
        self.cmd_rejected = 0


def _checked(data: Buffer, dlc: int, rx: _MessageRx) -> Result:
    """The checks every received frame passes before its body is read: its length (``BAD_LENGTH``, counted in
    ``rx.bad_length``), then CRC and alive counter (:func:`~.e2e.check`). ``OK`` means the body may be decoded."""
    if len(data) != dlc:
        rx.bad_length += 1
        return BAD_LENGTH
    return check(data, dlc, rx.e2e)


# --------------------------------------------------------------------------------------------------------------
# Commands: firmware -> node.  byte 0 CRC | byte 1 counter, mode << 4 | bytes 2-3 duty A | bytes 4-5 duty B
# (int16, little-endian, raw = duty * 32767).


def _duty_raw(d: float) -> int:
    """Raw int16 of a duty: clamped to [-1, 1] first, NaN as 0 (NaN fails every comparison)."""
    if d >= 1.0:
        return DUTY_RAW_MAX
    if d <= -1.0:
        return -DUTY_RAW_MAX
    if d == d:
        return round(d * DUTY_RAW_MAX)
    return 0


def pack_command(buf: bytearray, node: int, duties: Sequence[float], mode: int, tx: E2ETx) -> None:
    """Pack the command frame to ``node`` into ``buf[0:CMD_DLC]``; send it with ID ``CMD_IDS[node]``.

    Parameters
    ----------
    buf : bytearray
        Preallocated, at least :data:`CMD_DLC` bytes.
    node : int
        0 or 1: which two wheels of ``duties`` go into the frame (:data:`NODE_WHEELS`).
    duties : sequence of float
        Duties by wheel (length 4), in [-1, 1]. Values outside are clamped, NaN is sent as 0.
    mode : int
        :class:`CommandMode`; only its two low bits are sent.
    tx : E2ETx
        From :func:`command_tx` for the same node (a mismatch is caught by the node as ``BAD_CRC``).
    """
    wheels = NODE_WHEELS[node]
    _CMD_BODY.pack_into(buf, 1, (mode & 0x03) << 4, _duty_raw(duties[wheels[0]]), _duty_raw(duties[wheels[1]]))
    protect(buf, CMD_DLC, tx)


def pack_command_raw(buf: bytearray, raw_a: int, raw_b: int, mode: int, tx: E2ETx) -> None:
    """Pack a command frame with two raw int16 words instead of duties (the clear exchange, :func:`clear_words`).

    The words are clamped to -32767..32767; the frame is otherwise :func:`pack_command`'s.
    """
    a = max(-DUTY_RAW_MAX, min(DUTY_RAW_MAX, int(raw_a)))
    b = max(-DUTY_RAW_MAX, min(DUTY_RAW_MAX, int(raw_b)))
    _CMD_BODY.pack_into(buf, 1, (mode & 0x03) << 4, a, b)
    protect(buf, CMD_DLC, tx)


def unpack_command(data: Buffer, rx: CommandRx) -> Result:
    """Check and decode one command frame (already known to carry ``rx.arbitration_id``).

    Returns
    -------
    Result
        ``OK`` (``rx.duties`` and ``rx.mode`` written), ``BAD_LENGTH``, ``BAD_CRC`` or ``BAD_COUNTER``
        (nothing written).
    """
    result = _checked(data, CMD_DLC, rx)
    if result is OK:
        command_body(data, rx)
    return result


def command_body(data: Buffer, rx: CommandRx) -> None:
    """Decode the payload of a command frame already checked (classic E2E or the secured frame's MAC); bytes 1..5
    are the same in both formats."""
    mode = (data[1] >> 4) & 0x03
    rx.mode = 0 if mode == 3 else mode  # reserved -> DISABLE: the safe reading
    rx.counter = data[1] & 0x0F
    raw = data[2] | (data[3] << 8)
    if raw >= 0x8000:
        raw -= 0x10000
    rx.raw_a = raw
    rx.duties[rx.wheel_a] = -1.0 if raw == -0x8000 else raw * DUTY_LSB
    raw = data[4] | (data[5] << 8)
    if raw >= 0x8000:
        raw -= 0x10000
    rx.raw_b = raw
    rx.duties[rx.wheel_b] = -1.0 if raw == -0x8000 else raw * DUTY_LSB


# --------------------------------------------------------------------------------------------------------------
# Feedback: node -> firmware.  byte 0 CRC | byte 1 counter, flags << 4 | bytes 2-4 count A | bytes 5-7 count B
# (low 24 bits of the U32 counters, little-endian).


def pack_feedback(buf: bytearray, node: int, counts_u32: Sequence[int], flags: int, tx: E2ETx) -> None:
    """Pack the feedback frame of ``node`` into ``buf[0:FEEDBACK_DLC]``; send it with ID ``FEEDBACK_IDS[node]``.

    Parameters
    ----------
    buf : bytearray
        Preallocated, at least :data:`FEEDBACK_DLC` bytes.
    node : int
        0 or 1: which two wheels of ``counts_u32`` go into the frame.
    counts_u32 : sequence of int
        The node's U32 encoder counters by wheel (length 4) [counts]; only the low 24 bits are sent.
    flags : int
        :class:`FeedbackFlag` bits; only the three defined bits are sent.
    tx : E2ETx
        From :func:`feedback_tx` for the same node.
    """
    wheels = NODE_WHEELS[node]
    a = counts_u32[wheels[0]]
    b = counts_u32[wheels[1]]
    _FEEDBACK_BODY.pack_into(
        buf, 1, (flags & 0x07) << 4, a & 0xFFFF, (a >> 16) & 0xFF, b & 0xFFFF, (b >> 16) & 0xFF
    )
    protect(buf, FEEDBACK_DLC, tx)


def unpack_feedback(data: Buffer, rx: FeedbackRx) -> Result:
    """Check and decode one feedback frame (already known to carry ``rx.arbitration_id``).

    Returns
    -------
    Result
        ``OK`` (``rx.counts_u32`` for the node's wheels and ``rx.flags`` written), ``BAD_LENGTH``, ``BAD_CRC``
        or ``BAD_COUNTER`` (nothing written).
    """
    result = _checked(data, FEEDBACK_DLC, rx)
    if result is OK:
        feedback_body(data, rx)
    return result


def feedback_body(data: Buffer, rx: FeedbackRx) -> None:
    """Decode the payload of a feedback frame already checked (bytes 1..7, the same in both formats)."""
    rx.flags = (data[1] >> 4) & 0x07
    raw_a = data[2] | (data[3] << 8) | (data[4] << 16)
    raw_b = data[5] | (data[6] << 8) | (data[7] << 16)
    if rx.synced:
        # The step since the last accepted frame, as a signed 24-bit number; its sign is what lets the
        # counter run backwards through a wrap.
        step = (raw_a - rx.count_a) & COUNT_MASK
        if step >= _COUNT_HALF:
            step -= _COUNT_MOD
        a = (rx.count_a + step) & U32_MASK
        step = (raw_b - rx.count_b) & COUNT_MASK
        if step >= _COUNT_HALF:
            step -= _COUNT_MOD
        b = (rx.count_b + step) & U32_MASK
    else:
        a = raw_a
        b = raw_b
        rx.synced = True
    rx.count_a = a
    rx.count_b = b
    out = rx.counts_u32
    out[rx.wheel_a] = a
    out[rx.wheel_b] = b


# --------------------------------------------------------------------------------------------------------------
# Status: node -> firmware, every STATUS_PERIOD_S.  byte 0 CRC | byte 1 counter, state << 4 | byte 2 fault
# reason | bytes 3-4 bus voltage (U16, 0.01 V) | byte 5 temperature (U8, 1 degC, offset -40) | byte 6 rejected
# command frames (U8, wrapping).


def pack_status(
    buf: bytearray,
    state: int,
    fault: int,
    bus_voltage_V: float,
    temperature_degC: float,
    cmd_rejected: int,
    tx: E2ETx,
) -> None:
    """Pack a status frame into ``buf[0:STATUS_DLC]``; send it with ID ``STATUS_IDS[node]``.

    Parameters
    ----------
    buf : bytearray
        Preallocated, at least :data:`STATUS_DLC` bytes.
    state : int
        :class:`DriverState` (4 bits sent).
    fault : int
        :class:`DriverFault` (8 bits sent).
    bus_voltage_V : float
        [V], clamped to 0..655.35. NaN is sent as 0 V, which reads as undervoltage: the safe side.
    temperature_degC : float
        [degC], clamped to -40..215. NaN is sent as 215 degC, which reads as overtemperature: the safe side.
    cmd_rejected : int
        Rejected command frames so far; sent modulo 256.
    tx : E2ETx
        From :func:`status_tx` for the node.
    """
    v = bus_voltage_V * 100.0
    if v >= 65535.0:
        raw_v = 65535
    elif v > 0.0:
        raw_v = round(v)
    else:  # negative, zero or NaN
        raw_v = 0
    t = temperature_degC - TEMPERATURE_OFFSET_DEGC
    if t <= 0.0:
        raw_t = 0
    elif t < 255.0:
        raw_t = round(t)
    else:  # too hot or NaN
        raw_t = 255
    _STATUS_BODY.pack_into(buf, 1, (state & 0x0F) << 4, fault & 0xFF, raw_v, raw_t, cmd_rejected & 0xFF)
    protect(buf, STATUS_DLC, tx)


def unpack_status(data: Buffer, rx: StatusRx) -> Result:
    """Check and decode one status frame (already known to carry ``rx.arbitration_id``).

    Returns
    -------
    Result
        ``OK`` (the status attributes of ``rx`` written), ``BAD_LENGTH``, ``BAD_CRC`` or ``BAD_COUNTER``.
    """
    result = _checked(data, STATUS_DLC, rx)
    if result is OK:
        status_body(data, rx)
    return result


def status_body(data: Buffer, rx: StatusRx) -> None:
    """Decode the payload of a status frame already checked (bytes 1..6, the same in both formats)."""
    rx.state = data[1] >> 4
    rx.fault = data[2]
    rx.bus_voltage_V = (data[3] | (data[4] << 8)) * BUS_VOLTAGE_LSB_V
    rx.temperature_degC = data[5] + TEMPERATURE_OFFSET_DEGC
    rx.cmd_rejected = data[6]


# --------------------------------------------------------------------------------------------------------------
# Dispatch by arbitration ID: what each side receives.


class FirmwareRx:
    """Everything the firmware receives: both nodes' feedback and status, dispatched by arbitration ID.

    Parameters
    ----------
    counts_u32 : mutable sequence of int, optional
        Per-wheel counter buffer (length >= 4), shared by both nodes' :class:`FeedbackRx`.
    max_delta : int
        E2E counter window for every message.

    Attributes
    ----------
    feedback : tuple of FeedbackRx
        By node.
    status : tuple of StatusRx
        By node.
    counts_u32 : mutable sequence of int
        The unwrapped U32 counters of all four wheels, by wheel.
    results : list of int
        How many :meth:`decode` calls returned each :class:`~.e2e.Result`, indexed by it.
    """

    __slots__ = ("feedback", "status", "counts_u32", "results")

    def __init__(self, counts_u32: MutableSequence[int] | None = None, max_delta: int = DEFAULT_MAX_DELTA) -> None:
        self.counts_u32 = _wheel_buffer(counts_u32, 0, "counts_u32")
        self.feedback = tuple(FeedbackRx(n, self.counts_u32, max_delta) for n in range(N_NODES))
        self.status = tuple(StatusRx(n, max_delta) for n in range(N_NODES))
        self.results = [0] * len(Result)

    def decode(self, arbitration_id: int, data: Buffer) -> Result:
        """Check and decode one received frame; only ``OK`` means values were written.

        Parameters
        ----------
        arbitration_id : int
            Any integer; IDs other than :data:`FEEDBACK_IDS` and :data:`STATUS_IDS` give ``WRONG_ID``.
        data : bytes-like
            The frame's data, any length (the DLC is ``len(data)``).

        Returns
        -------
        Result
            Never raises for an ``int`` ID and a bytes-like ``data``.
        """
        if arbitration_id == 0x120:
            result = unpack_feedback(data, self.feedback[0])
        elif arbitration_id == 0x121:
            result = unpack_feedback(data, self.feedback[1])
        elif arbitration_id == 0x170:
            result = unpack_status(data, self.status[0])
        elif arbitration_id == 0x171:
            result = unpack_status(data, self.status[1])
        else:
            result = WRONG_ID
        self.results[result] += 1
        return result


class NodeRx:
    """What one driver node receives: its own command frames, dispatched by arbitration ID.

    Parameters
    ----------
    node : int
        0 or 1.
    duties : mutable sequence of float, optional
        Per-wheel duty buffer (length >= 4), see :class:`CommandRx`.
    max_delta : int
        E2E counter window.

    Attributes
    ----------
    command : CommandRx
        The last accepted command and its receive state.
    results : list of int
        How many :meth:`decode` calls returned each :class:`~.e2e.Result`, indexed by it.
    """

    __slots__ = ("node", "arbitration_id", "command", "results")

    def __init__(
        self, node: int, duties: MutableSequence[float] | None = None, max_delta: int = DEFAULT_MAX_DELTA
    ) -> None:
        self.command = CommandRx(node, duties, max_delta)
        self.node = node
        self.arbitration_id = CMD_IDS[node]
        self.results = [0] * len(Result)

    def decode(self, arbitration_id: int, data: Buffer) -> Result:
        """Check and decode one received frame: ``WRONG_ID`` unless it is this node's command.

        Never raises for an ``int`` ID and a bytes-like ``data``; only ``OK`` means values were written.
        """
        if arbitration_id == self.arbitration_id:
            result = unpack_command(data, self.command)
        else:
            result = WRONG_ID
        self.results[result] += 1
        return result
