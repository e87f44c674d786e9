"""An in-repo fake of the part of NI's ``nifpga`` package that the nifpga backend uses, with the simulated robot
behind its registers, so that the backend's real code runs unchanged in tests and in a closed loop on a laptop
(as ArduPilot's SITL ESC speaks the ESC's wire protocol).

What it mirrors of ``nifpga`` 22.0.0 (``nifpga/session.py``, ``nifpga/status.py``)
---------------------------------------------------------------------------------
* ``Session(bitfile, resource, no_run=False, reset_if_last_session_on_exit=False)``, a context manager whose
  ``__exit__`` closes it and swallows ``InvalidSessionError``. Opening reads the bitfile, so a missing file is a
  ``FileNotFoundError``; the fake does not parse it.
* ``session.registers`` is a plain ``dict``: an unknown name is a ``KeyError``.
* ``register.read()`` returns an ``int`` (``bool`` for a Bool register); ``register.write(data)`` passes ``data``
  through the register's ctypes type as the real call does. So an out-of-range integer is **not** an error: it
  wraps modulo 2**width (ctypes truncates silently; -1 written to a U16 is 65535), and a non-integer (a float,
  ``None``, a string) raises ``ctypes.ArgumentError("argument 3: TypeError: wrong type")``.
  ``register.datatype`` is a ``DataType`` whose ``str`` is ``"U32"``, ``"Bool"``, ...
* ``session.wait_on_irqs(irqs, timeout_ms)`` takes an ordinal or a list of ordinals 0..31 (``AssertionError``
  outside) and returns ``WaitOnIrqsReturnValues(irqs_asserted=[...], timed_out=bool)``;
  ``session.acknowledge_irqs(irqs)`` takes a list.
* Errors: ``Status(BaseException)``, ``WarningStatus(Status, RuntimeWarning)``, ``ErrorStatus(Status,
  RuntimeError)`` and one ``<Name>Error`` class per status code, with the real codes, ``get_code()``,
  ``get_code_string()`` and the real message format. A call on a closed session raises ``InvalidSessionError``.
  (The real package has no ``FpgaError`` class: ``ErrorStatus`` is the base to catch.)

What it adds for tests
----------------------
:class:`FakeMyRio` is the board behind the fake session: a simulated world (:class:`~mwomr.host_sim.world.World`,
the plant behind the FPGA register model, from :func:`~mwomr.host_sim.world.make_world`), the registers of the
default personality beyond what the loop uses, and FPGA time. Time passes only when the timer IRQ is waited on
(or the host-tick clock :class:`FakeMyRioClock` ticks); each ``loop.period_s`` of FPGA time steps the world once
(``World.step``, the same coupling the loopback HAL steps). :class:`FakeWiring` says which connector channels
each physical wheel is wired to, and with which polarity, so that tests can inject a swapped cable or an inverted
encoder. The board also models what the real FPGA does with SYSSELECT: a PWM channel reaches its motor, and an
encoder sees its pins, only when its SYSSELECT bit is set; a direction output on a pin the mux gave to an encoder
or PWM channel does nothing. Both enter the world through its ``duty_of`` and ``count_into`` hooks.
:meth:`FakeMyRio.inject_error` makes a register fail like broken hardware would.

Entry point: ``FakeNifpga(FakeMyRio(make_world(cfg, seed, start_pose)))`` is the ``nifpga_module`` of a
``NiFpgaHal``; :meth:`FakeMyRio.from_config` builds the world too (and wires it as ``wiring`` says).
"""

from __future__ import annotations

import ctypes
import enum
import operator
import os
from collections import namedtuple
from dataclasses import dataclass, replace
from typing import Any, Sequence

from ..firmware.config import Config
from ..firmware.fpga.connector import DIO_BANKS, ENCODERS, PWM_CHANNELS, ROUTES, SYSSELECT_REGISTERS
from ..firmware.fpga.registers import DEFAULT_WHEELS, WheelChannels
from ..firmware.rt.clock import LockstepClock
from .world import World, make_world

# -- errors, as nifpga/status.py defines them ---------------------------------------------------------------------


class Status(BaseException):
    """Base of every status the FPGA interface returns (a ``BaseException`` in the real package too)."""

    CODE = 0

    def __init__(self, code: int, code_string: str, function_name: str, argument_names: Sequence[str],
                 function_args: Sequence[Any]) -> None:
        self._code = code
        self._code_string = code_string
        self._function_name = function_name
        self._named_args = [{"name": n, "value": v} for n, v in zip(argument_names, function_args)]
        super().__init__(code, code_string, function_name, self._named_args)

    def get_code(self) -> int:
        return self._code

    def get_code_string(self) -> str:
        return self._code_string

    def get_function_name(self) -> str:
        return self._function_name

    def get_args(self) -> dict[str, Any]:
        return {a["name"]: a["value"] for a in self._named_args}

    def __str__(self) -> str:
        args = "".join(f"\n\t{a['name']}: {a['value']!r}" for a in self._named_args)
        kind = "Error" if self._code < 0 else "Warning"
        return f"{kind}: {self._code_string} ({self._code}) when calling '{self._function_name}' with arguments:{args}"


class WarningStatus(Status, RuntimeWarning):
    """A positive status: the real package issues it with ``warnings.warn``."""


class ErrorStatus(Status, RuntimeError):
    """A negative status: raised."""


class CodedError(ErrorStatus):
    """One status code's error class, raised with the call's name and arguments (the code is the class's)."""

    CODE_STRING = ""

    def __init__(self, function_name: str, argument_names: Sequence[str], function_args: Sequence[Any]) -> None:
        ErrorStatus.__init__(self, self.CODE, self.CODE_STRING, function_name, argument_names, function_args)


def _error_class(code: int, code_string: str) -> type[CodedError]:
    return type(code_string + "Error", (CodedError,), {"CODE": code, "CODE_STRING": code_string})


# The codes the fake can produce, with the real values.
FpgaBusyError = _error_class(-61141, "FpgaBusy")
IrqTimeoutError = _error_class(-61060, "IrqTimeout")
CommunicationTimeoutError = _error_class(-61046, "CommunicationTimeout")
HardwareFaultError = _error_class(-63150, "HardwareFault")
InvalidResourceNameError = _error_class(-63192, "InvalidResourceName")
InvalidSessionError = _error_class(-63195, "InvalidSession")
ResourceNotFoundError = _error_class(-52006, "ResourceNotFound")


class DataType(enum.Enum):
    """``nifpga.DataType``."""

    Bool = 1
    I8 = 2
    U8 = 3
    I16 = 4
    U16 = 5
    I32 = 6
    U32 = 7
    I64 = 8
    U64 = 9
    Sgl = 10
    Dbl = 11

    def __str__(self) -> str:
        return self.name


# The real package passes values through these ctypes types (Bool travels as a uint8).
_CTYPES = {DataType.Bool: ctypes.c_uint8, DataType.U8: ctypes.c_uint8, DataType.U16: ctypes.c_uint16,
           DataType.U32: ctypes.c_uint32}

# -- the registers of the myRIO-1900 default personality that the fake serves (NiFpga_MyRio1900Fpga60.h) --------


def _register_table() -> dict[str, tuple[DataType, bool]]:
    """name -> (data type, host-writable). Indicators (counters, status, inputs) are the FPGA's to write."""
    t: dict[str, tuple[DataType, bool]] = {}
    u8, u16, u32 = DataType.U8, DataType.U16, DataType.U32
    per_channel: tuple[tuple[Sequence[str], tuple[tuple[str, DataType, bool], ...]], ...] = (
        (ENCODERS, (("CNFG", u8, True), ("STAT", u8, False), ("CNTR", u32, False))),
        (PWM_CHANNELS, (("CNFG", u8, True), ("CS", u8, True), ("MAX", u16, True), ("CMP", u16, True),
                        ("CNTR", u16, False))),
        (DIO_BANKS, (("DIR", u8, True), ("OUT", u8, True), ("IN", u8, False))),
    )
    for channels, registers in per_channel:
        for ch in channels:
            for suffix, dtype, writable in registers:
                t[ch + suffix] = (dtype, writable)
    for s in SYSSELECT_REGISTERS:
        t[s] = (DataType.U8, True)
    t["IRQTIMERREAD"] = (DataType.U32, False)
    t["IRQTIMERWRITE"] = (DataType.U32, True)
    t["IRQTIMERSETTIME"] = (DataType.Bool, True)
    return t


REGISTER_TABLE = _register_table()

# -- the board behind the registers ----------------------------------------------------------------------------


@dataclass(frozen=True)
class FakeWiring:
    """How the physical robot is wired: physical wheel i (the plant's wheel i) is driven through
    ``channels[i].pwm`` and ``channels[i].dio``/``dio_bit``, and its encoder is connected to ``channels[i].encoder``.
    ``motor_sign[i] = -1`` is a motor with swapped leads, ``encoder_sign[i] = -1`` an encoder with A/B swapped."""

    channels: tuple[WheelChannels, ...] = DEFAULT_WHEELS
    motor_sign: tuple[int, ...] = (1, 1, 1, 1)
    encoder_sign: tuple[int, ...] = (1, 1, 1, 1)

    def swap_encoders(self, i: int, j: int) -> "FakeWiring":
        """The encoder cables of wheels i and j swapped."""
        ch = list(self.channels)
        ci, cj = ch[i], ch[j]
        ch[i], ch[j] = replace(ci, encoder=cj.encoder), replace(cj, encoder=ci.encoder)
        return replace(self, channels=tuple(ch))

    def swap_motors(self, i: int, j: int) -> "FakeWiring":
        """The motor cables (PWM and direction) of wheels i and j swapped."""
        ch = list(self.channels)
        ci, cj = ch[i], ch[j]
        ch[i] = WheelChannels(ci.encoder, cj.pwm, cj.dio, cj.dio_bit)
        ch[j] = WheelChannels(cj.encoder, ci.pwm, ci.dio, ci.dio_bit)
        return replace(self, channels=tuple(ch))

    def invert_encoder(self, i: int) -> "FakeWiring":
        s = list(self.encoder_sign)
        s[i] = -s[i]
        return replace(self, encoder_sign=tuple(s))

    def invert_motor(self, i: int) -> "FakeWiring":
        s = list(self.motor_sign)
        s[i] = -s[i]
        return replace(self, motor_sign=tuple(s))


class FakeMyRio:
    """The myRIO behind a fake session: a simulated world, the rest of the personality's registers, FPGA time.

    Parameters
    ----------
    world : World
        The plant behind its register model (:func:`~mwomr.host_sim.world.make_world`). Its FPGA's channels must
        be ``wiring.channels``; the board takes over its ``duty_of`` and ``count_into`` hooks.
    wiring : FakeWiring, optional
        Default: wired as the world's FPGA channels say, every polarity normal.
    resource : str
        The one resource name that opens.
    timer_irq : int
        IRQ number the loop timer asserts (0 in the real personality).
    wake_latency_us : float
        FPGA time that passes between the IRQ and the moment ``wait_on_irqs`` returns (a late wake-up).
    renames : mapping, optional
        Standard register name -> the name this "bitfile" gives it (a bitfile other than NI's default).
    """

    def __init__(self, world: World, wiring: FakeWiring | None = None, resource: str = "RIO0", timer_irq: int = 0,
                 wake_latency_us: float = 0.0, renames: dict[str, str] | None = None) -> None:
        self.wiring = wiring if wiring is not None else FakeWiring(channels=tuple(world.fpga.wheels))
        if tuple(world.fpga.wheels) != tuple(self.wiring.channels):
            raise ValueError("FakeMyRio: the world's FPGA channels are not the wiring's; build the world with "
                             "make_world(cfg, seed, start_pose, wheels=wiring.channels) (FakeMyRio.from_config does)")
        self.world = world
        self.plant = world.plant
        self.fpga = world.fpga
        world.duty_of = self.duty_applied
        world.count_into = self._count
        self.extra = {n: 0 for n in REGISTER_TABLE if n not in self.fpga.registers}
        self.resource = resource
        self.timer_irq = timer_irq
        self.wake_latency_us = wake_latency_us
        self.renames = dict(renames or {})
        self.period_us = float(self.plant.period_s) * 1e6
        self.time_us = 0.0
        self.plant_steps = 0
        self.sessions: list[FakeSession] = []
        self.bitfile_open: str | None = None
        self.resets = 0
        self._acc_us = 0.0
        self._faults: dict[str, tuple[type[CodedError], str]] = {}

    @classmethod
    def from_config(cls, cfg: Config, seed: int = 0, start_pose: Sequence[float] = (0.0, 0.0, 0.0),
                    wiring: FakeWiring | None = None, **kwargs: Any) -> "FakeMyRio":
        """A board with a world of its own: ``make_world(cfg, seed, start_pose)`` wired as ``wiring`` says; the
        other keyword arguments as for the constructor."""
        wiring = wiring if wiring is not None else FakeWiring()
        return cls(make_world(cfg, seed, start_pose, wheels=tuple(wiring.channels)), wiring=wiring, **kwargs)

    # -- registers --------------------------------------------------------------------------------------------
    def read(self, name: str) -> int:
        if name in self.fpga.registers:
            return self.fpga.read(name)
        return self.extra[name]

    def write(self, name: str, value: int) -> None:
        if not REGISTER_TABLE[name][1]:
            return  # an indicator: the FPGA writes it on its next iteration, the host's value does not stick
        if name in self.fpga.registers:
            self.fpga.write(name, value)
        else:
            self.extra[name] = value

    def inject_error(self, register: str, error: type[CodedError] = HardwareFaultError, op: str = "both") -> None:
        """From now on, ``op`` (``"read"``, ``"write"`` or ``"both"``) on ``register`` raises ``error``."""
        self._faults[register] = (error, op)

    def clear_errors(self) -> None:
        self._faults.clear()

    def _fault(self, register: str, op: str) -> type[CodedError] | None:
        f = self._faults.get(register)
        if f is not None and f[1] in (op, "both"):
            return f[0]
        return None

    # -- what the hardware does with the registers ----------------------------------------------------------------
    def _selected(self, function: str) -> bool:
        r = ROUTES[function]
        return bool(self.extra[r.select] >> r.bit & 1)

    def _pin_claimed(self, bank: str, bit: int) -> bool:
        for fn, r in ROUTES.items():
            if (bank, bit) in r.pins and self._selected(fn):
                return True
        return False

    def duty_applied(self, wheel: int) -> float:
        """The signed duty physical motor ``wheel`` receives, in [-1, 1]."""
        c = self.wiring.channels[wheel]
        if not self._selected(c.pwm):
            return 0.0  # the pin is still a plain DIO: no waveform reaches the driver
        d = self.fpga.duty_seen(wheel)
        if self._pin_claimed(c.dio, c.dio_bit):
            d = abs(d)  # the direction line belongs to another function: the driver sees it low
        return d * self.wiring.motor_sign[wheel]

    def _count(self, wheel: int, n: int) -> None:
        """``n`` counts of physical wheel ``wheel`` reach its encoder channel, if the mux routes the pins there."""
        if n and self._selected(self.wiring.channels[wheel].encoder):
            self.fpga.advance_encoder(wheel, n * self.wiring.encoder_sign[wheel])

    def advance_us(self, dt_us: float) -> None:
        """Let ``dt_us`` of FPGA time pass: the plant steps once per ``loop.period_s``, then the timer runs."""
        self.time_us += dt_us
        self._acc_us += dt_us
        while self._acc_us >= self.period_us - 1e-6:
            self._acc_us -= self.period_us
            self.world.step()
            self.plant_steps += 1
        self.fpga.timer_elapse(dt_us)

    def wait_timer_irq(self, timer_requested: bool, timeout_ms: float) -> bool:
        """What a wait on the IRQs does to FPGA time; True when the timer IRQ is asserted at its end.

        Time runs to the timer's expiry when it comes within ``timeout_ms`` (plus ``wake_latency_us``), else for
        the whole timeout. Shared by :class:`FakeSession` and the C library's hooks (``host_sim/nifpga_c``), so
        both serve the same FPGA time.
        """
        f = self.fpga
        timeout_us = float(timeout_ms) * 1000.0
        if timer_requested:
            if not f.irq_pending and f.timer_armed:
                remaining = f.timer_interval_us - f.timer_elapsed_us
                if remaining <= timeout_us:
                    self.advance_us(max(remaining, 0.0))
            if f.irq_pending:
                if self.wake_latency_us:
                    self.advance_us(self.wake_latency_us)
                return True
        self.advance_us(timeout_us)
        return False

    def reset(self) -> None:
        """What an FPGA reset does: every register back to its power-on value, the timer stopped."""
        for n in self.fpga._values:  # noqa: SLF001 - the fake owns this model
            self.fpga._values[n] = 0  # noqa: SLF001
        for n in self.extra:
            self.extra[n] = 0
        self.fpga.timer_armed = False
        self.fpga.irq_pending = False
        self.resets += 1

    @property
    def truth(self) -> tuple[float, float, float]:
        """The plant's true pose (x [m], y [m], psi [rad])."""
        p = self.plant.pose
        return (p[0], p[1], p[2])


# -- the session ------------------------------------------------------------------------------------------------


class _Register:
    """``nifpga.session._Register``: one control or indicator."""

    def __init__(self, session: "FakeSession", name: str, datatype: DataType, bitfile_name: str) -> None:
        self._session = session
        self._name = name  # the standard name: what the board models
        self._bitfile_name = bitfile_name
        self._datatype = datatype
        self._ctype = _CTYPES[datatype]
        self._bool = datatype is DataType.Bool

    def __len__(self) -> int:
        return 1

    @property
    def name(self) -> str:
        return self._bitfile_name

    @property
    def datatype(self) -> DataType:
        return self._datatype

    def read(self) -> int | bool:
        s = self._session
        fn = "NiFpgaDll_Read" + str(self._datatype)
        s._check_open(fn, self._name)
        err = s.board._fault(self._name, "read")
        if err is not None:
            raise err(fn, ["session", "indicator", "value"], [s.handle, self._name, None])
        v = s.board.read(self._name)
        return bool(v) if self._bool else v

    def write(self, data: Any) -> None:
        s = self._session
        fn = "NiFpgaDll_Write" + str(self._datatype)
        # ctypes converts the argument before the C function runs: a non-integer fails here, an integer wraps.
        try:
            self._ctype.from_param(data)
        except TypeError:
            raise ctypes.ArgumentError("argument 3: TypeError: wrong type") from None
        value = self._ctype(operator.index(data)).value
        s._check_open(fn, self._name)
        err = s.board._fault(self._name, "write")
        if err is not None:
            raise err(fn, ["session", "control", "value"], [s.handle, self._name, value])
        s.board.write(self._name, value)


class FakeSession:
    """``nifpga.Session`` on a :class:`FakeMyRio`."""

    WaitOnIrqsReturnValues = namedtuple("WaitOnIrqsReturnValues", ["irqs_asserted", "timed_out"])
    _next_handle = 1

    def __init__(self, board: FakeMyRio, bitfile: str, resource: str, no_run: bool = False,
                 reset_if_last_session_on_exit: bool = False, **kwargs: Any) -> None:
        if not os.path.isfile(bitfile):
            raise FileNotFoundError(2, "No such file or directory", bitfile)
        if resource != board.resource:
            raise InvalidResourceNameError("NiFpgaDll_Open", ["bitfile path", "signature", "resource",
                                                              "attribute", "session"],
                                           [bitfile, "", resource, 0, None])
        if board.bitfile_open is not None and board.sessions and board.bitfile_open != bitfile:
            raise FpgaBusyError("NiFpgaDll_Open", ["bitfile path", "signature", "resource", "attribute", "session"],
                                [bitfile, "", resource, 0, None])
        self.board = board
        self.bitfile = bitfile
        self.handle = FakeSession._next_handle
        FakeSession._next_handle += 1
        self._open = True
        self._reset_on_exit = reset_if_last_session_on_exit
        self._registers = {}
        for n, (t, _) in REGISTER_TABLE.items():
            actual = board.renames.get(n, n)
            self._registers[actual] = _Register(self, n, t, actual)
        board.sessions.append(self)
        board.bitfile_open = bitfile

    def __enter__(self) -> "FakeSession":
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        try:
            self.close(reset_if_last_session=self._reset_on_exit)
        except InvalidSessionError:
            pass
        except ErrorStatus:
            if exc_type is None:
                raise

    def _check_open(self, function_name: str, what: Any = None) -> None:
        if not self._open:
            raise InvalidSessionError(function_name, ["session", "item"], [self.handle, what])

    @property
    def registers(self) -> dict[str, _Register]:
        return self._registers

    @property
    def fifos(self) -> dict[str, Any]:
        return {}

    def close(self, reset_if_last_session: bool = False) -> None:
        self._check_open("NiFpgaDll_Close")
        self._open = False
        w = self.board
        w.sessions.remove(self)
        if not w.sessions:
            w.bitfile_open = None
            if reset_if_last_session:
                w.reset()

    def run(self, wait_until_done: bool = False) -> None:
        self._check_open("NiFpgaDll_Run")

    def abort(self) -> None:
        self._check_open("NiFpgaDll_Abort")

    def reset(self) -> None:
        self._check_open("NiFpgaDll_Reset")
        self.board.reset()

    @staticmethod
    def _ordinals(irqs: Any) -> list[int]:
        for o in irqs:  # a bare int is a TypeError here, as in the real acknowledge_irqs
            assert 0 <= o <= 31, "Valid IRQs are 0-31: %d is invalid" % o
        ordinals: list[int] = irqs
        return ordinals

    def wait_on_irqs(self, irqs: Any, timeout_ms: int) -> Any:
        """Block (in FPGA time) until the timer asserts one of ``irqs`` or ``timeout_ms`` passes."""
        if type(irqs) is not list:
            irqs = [irqs]
        self._ordinals(irqs)
        self._check_open("NiFpgaDll_WaitOnIrqs")
        if self.board.wait_timer_irq(self.board.timer_irq in irqs, timeout_ms):
            return self.WaitOnIrqsReturnValues(irqs_asserted=[self.board.timer_irq], timed_out=False)
        return self.WaitOnIrqsReturnValues(irqs_asserted=[], timed_out=True)

    def acknowledge_irqs(self, irqs: Any) -> None:
        self._ordinals(irqs)
        self._check_open("NiFpgaDll_AcknowledgeIrqs")
        if self.board.timer_irq in irqs:
            self.board.fpga.acknowledge_irq()


class FakeNifpga:
    """A stand-in for the ``nifpga`` module, bound to one :class:`FakeMyRio` (no process-wide state): pass it
    as ``NiFpgaHal(cfg, clock, nifpga_module=FakeNifpga(board))``."""

    #: Tells the backend that time here is simulated (it then accepts a simulated host clock).
    SIMULATED = True
    Status = Status
    WarningStatus = WarningStatus
    ErrorStatus = ErrorStatus
    FpgaBusyError = FpgaBusyError
    IrqTimeoutError = IrqTimeoutError
    CommunicationTimeoutError = CommunicationTimeoutError
    HardwareFaultError = HardwareFaultError
    InvalidResourceNameError = InvalidResourceNameError
    InvalidSessionError = InvalidSessionError
    ResourceNotFoundError = ResourceNotFoundError
    DataType = DataType

    def __init__(self, board: FakeMyRio) -> None:
        self.board = board

    def Session(self, bitfile: str, resource: str, no_run: bool = False,  # noqa: N802 - nifpga's name
                reset_if_last_session_on_exit: bool = False, **kwargs: Any) -> FakeSession:
        return FakeSession(self.board, bitfile, resource, no_run, reset_if_last_session_on_exit, **kwargs)


class FakeMyRioClock(LockstepClock):
    """Simulated host tick for ``nifpga.tick_source = "host"``: each tick lets one period of FPGA time pass."""

    def __init__(self, board: FakeMyRio, period_s: float) -> None:
        super().__init__(period_s)
        self.board = board

    def wait_next(self) -> float:
        self.board.advance_us(self.period_s * 1e6)
        return super().wait_next()
