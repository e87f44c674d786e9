"""The one interface for the loop's I/O. Backends implement the underscore hooks; the loop calls only the public
methods, which enforce the lifecycle and sanitise what reaches the motors.

Lifecycle (as ros2_control's hardware interfaces): UNCONFIGURED --configure--> INACTIVE --activate--> ACTIVE,
--deactivate--> INACTIVE, --close--> FINALIZED. Duty reaches the motors only while ACTIVE: in every other state
:meth:`Hal.write` sends zeros whatever it is given, and configure, deactivate and close write zeros themselves.
"""

from __future__ import annotations

import abc
import enum
from typing import Any, MutableSequence, Optional, Sequence

from ..firmware.beacon_serial import SerialBeaconReceiver
from ..firmware.config import Config
from ..firmware.localization import PositionFix
from ..firmware.rt.clock import LoopClock
from ..firmware.safety import FaultReason


class Lifecycle(enum.IntEnum):
    UNCONFIGURED = 0
    INACTIVE = 1
    ACTIVE = 2
    FINALIZED = 3


class HalError(RuntimeError):
    """A HAL call that cannot be honoured (wrong lifecycle state, device error)."""


class Hal(abc.ABC):
    """Base class of every backend.

    Parameters
    ----------
    cfg : Config
        The validated configuration.
    clock : LockstepClock or MonotonicClock
        Supplies the loop tick (``wait_tick``) and the timestamps.
    """

    name = "abstract"
    #: True where the backend can see the plant's true state (the loopback simulation).
    has_truth = False
    #: The declared capability (as ros2_control's hardware interfaces declare their state interfaces): True where
    #: :meth:`read_position_fix` can return fixes. A backend sets it in its constructor from what it has; with
    #: ``localization.serial_device`` set it is True on every backend. The loop asks for fixes only where it is.
    #: False here: a backend without a fix source of its own inherits it.
    position_fixes = False

    def __init__(self, cfg: Config, clock: LoopClock) -> None:
        self.cfg = cfg
        self.clock = clock
        self.state = Lifecycle.UNCONFIGURED
        self._zeros = [0.0, 0.0, 0.0, 0.0]
        self._duty = [0.0, 0.0, 0.0, 0.0]
        self.reads = 0
        self.stale_reads = 0
        self.last_read_s = 0.0
        #: True when the device reports a fault of its own (a driver node's status, a FPGA error). The loop faults
        #: on it at once, with :attr:`device_fault_reason`; :attr:`device_fault_text` says what happened.
        self.device_fault = False
        #: Set by :meth:`disable_outputs` (the loop's FAULT): every write sends zeros with the device's own disable
        #: (the CAN protocol's Mode=DISABLE) from that call on, in the same cycle, until :meth:`enable_outputs`.
        self.outputs_disabled = False
        self.device_fault_reason = FaultReason.HAL_ERROR
        self.device_fault_text = ""
        #: Incremented whenever the encoder counters started again from another origin (a driver node rebooted):
        #: the loop then reseeds its estimator instead of reading the jump as motion.
        self.count_epoch = 0
        #: The one record :meth:`read_position_fix` fills and returns (never a new object per fix).
        self._fix = PositionFix()
        #: The beacon stream on ``localization.serial_device`` (firmware/beacon_serial.py), opened at configure;
        #: None when no device is named. When set, it is where every backend's fixes come from.
        loc = cfg.localization
        device = str(loc.serial_device)
        self.beacon_serial: Optional[SerialBeaconReceiver] = (
            SerialBeaconReceiver(device, int(loc.serial_baud), float(loc.serial_latency_s),
                                 bool(loc.serial_heading)) if device else None)
        if self.beacon_serial is not None:
            self.position_fixes = True

    # -- lifecycle ---------------------------------------------------------------------------------------
    def configure(self) -> None:
        if self.state is not Lifecycle.UNCONFIGURED:
            raise HalError(f"{self.name}: configure() in state {self.state.name}")
        rx = self.beacon_serial
        if rx is not None and not rx.is_open:
            try:
                rx.open()
            except OSError as e:
                raise HalError(f"{self.name}: localization.serial_device = {rx.device!r}: cannot open it: "
                               f"{e.strerror or e}") from e
        self._configure()
        self.state = Lifecycle.INACTIVE
        self._write(self._zeros)

    def activate(self) -> None:
        if self.state is not Lifecycle.INACTIVE:
            raise HalError(f"{self.name}: activate() in state {self.state.name}")
        self._activate()
        if not self.ready():  # the start-up handshake: the loop arms only on a device that reported ready
            raise HalError(f"{self.name}: not ready to activate"
                           + (f": {self.device_fault_text}" if self.device_fault_text else ""))
        self.clock.start()
        self.outputs_disabled = False
        self.state = Lifecycle.ACTIVE

    def deactivate(self) -> None:
        if self.state is Lifecycle.ACTIVE:
            self._write(self._zeros)
            self._deactivate()
            self.state = Lifecycle.INACTIVE

    def close(self) -> None:
        if self.state is Lifecycle.FINALIZED:
            return
        try:
            if self.state is not Lifecycle.UNCONFIGURED:
                self._write(self._zeros)
            if self.state is Lifecycle.ACTIVE:
                self._deactivate()
        finally:
            try:
                self._close()
            finally:
                if self.beacon_serial is not None:
                    self.beacon_serial.close()
                self.state = Lifecycle.FINALIZED

    def ready(self) -> bool:
        """The start-up handshake: True once the device is configured and every part of it has reported ready.

        The loop arms only after it (``activate`` refuses otherwise). Trivially True after ``configure`` on a
        backend whose device answers at once (loopback, nifpga); the can backend waits for each node's status.
        """
        return self.state in (Lifecycle.INACTIVE, Lifecycle.ACTIVE) and not self.device_fault

    def __enter__(self) -> "Hal":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- the cycle -----------------------------------------------------------------------------------------
    def read(self, counts: MutableSequence[int]) -> bool:
        """Fill ``counts[0:4]`` with the U32 encoder counters. Returns False when no fresh feedback arrived
        this cycle (``counts`` then holds the last values) and counts that as a stale read."""
        fresh = self._read(counts)
        self.reads += 1
        if not fresh:
            self.stale_reads += 1
        self.last_read_s = self.clock.now()
        return fresh

    def disable_outputs(self) -> None:
        """Zero torque with the device's own disable from the next write on (the write of this very cycle), and
        until :meth:`enable_outputs`: the loop calls it in the cycle that faults, so that cycle's command already
        says DISABLE on a bus (docs/reliability.md). Stays ACTIVE: reads and the tick go on. Allocation-free."""
        self.outputs_disabled = True

    def enable_outputs(self) -> None:
        """Undo :meth:`disable_outputs` (the operator's reset re-arms the loop); :meth:`activate` does it too."""
        self.outputs_disabled = False

    def write(self, duties: Sequence[float]) -> None:
        """Send four duties. Outside ACTIVE, with the outputs disabled (:meth:`disable_outputs`), or for a
        non-finite value, zeros go out instead; values beyond [-1, 1] are clipped. Allocation-free."""
        out = self._duty
        if self.state is Lifecycle.ACTIVE and not self.outputs_disabled:
            # Unrolled: this runs every cycle. The chained comparison is False for NaN, which then goes to 0.
            d = duties[0]
            out[0] = d if -1.0 <= d <= 1.0 else (1.0 if d > 1.0 else (-1.0 if d < -1.0 else 0.0))
            d = duties[1]
            out[1] = d if -1.0 <= d <= 1.0 else (1.0 if d > 1.0 else (-1.0 if d < -1.0 else 0.0))
            d = duties[2]
            out[2] = d if -1.0 <= d <= 1.0 else (1.0 if d > 1.0 else (-1.0 if d < -1.0 else 0.0))
            d = duties[3]
            out[3] = d if -1.0 <= d <= 1.0 else (1.0 if d > 1.0 else (-1.0 if d < -1.0 else 0.0))
        else:
            out[0] = out[1] = out[2] = out[3] = 0.0
        self._write(out)

    def wait_tick(self) -> float:
        """Block until the next loop tick; returns its time [s] since activation."""
        return self._wait_tick()

    def read_truth(self, out: MutableSequence[float]) -> bool:
        """Where available, the plant's true [x, y, psi, w1..w4]; False where the backend cannot see it."""
        return False

    # -- declared optional capabilities (for tools): the defaults here mean "not available" --------------------
    def describe_wheel(self, i: int) -> Optional[str]:
        """The device channels of wheel ``i`` (for the preflight check's table), or None where the backend cannot
        name them (the default). ``nifpga`` names its FPGA channels."""
        return None

    def stats(self) -> Optional[dict[str, Any]]:
        """The backend's own figures (plain Python types), for ``metrics.json`` (``hal_stats``), or None where it
        has none (the default): ``can`` (frames, rejects, round trips, beacon frames), ``nifpga`` (tick source,
        hot path, IRQ counts)."""
        return None

    def read_position_fix(self) -> Optional[PositionFix]:
        """The oldest absolute position fix that has arrived and not been read yet, or None. Allocation-free.

        The record returned is the HAL's own (:class:`~mwomr.firmware.localization.PositionFix`, overwritten by the
        next call): the caller uses it before it asks again. One fix per call; fixes that arrive faster than the
        loop asks wait in the backend, in order. Where they come from: with ``localization.serial_device`` set, on
        every backend, the beacon system's stream on that device (``firmware/beacon_serial.py``: the myRIO's UART,
        or a simulated beacon's pty); otherwise the backend's own: ``loopback``, the beacon sensor of the
        simulated world (``host_sim/beacons.py``, measuring the world's true pose); ``can`` and ``nifpga`` none.
        """
        f = self._fix
        rx = self.beacon_serial
        if rx is not None:
            return f if rx.read_fix(f, self.clock.now()) else None
        return f if self._read_fix(f) else None

    # -- backend hooks -------------------------------------------------------------------------------------
    @abc.abstractmethod
    def _configure(self) -> None: ...

    # Optional hooks, not abstract: a backend with nothing to do on (de)activation inherits the no-op.
    def _activate(self) -> None:  # noqa: B027
        pass

    def _deactivate(self) -> None:  # noqa: B027
        pass

    @abc.abstractmethod
    def _close(self) -> None: ...

    @abc.abstractmethod
    def _read(self, counts: MutableSequence[int]) -> bool: ...

    @abc.abstractmethod
    def _write(self, duties: Sequence[float]) -> None: ...

    def _read_fix(self, out: PositionFix) -> bool:
        """Fill ``out`` with the next arrived fix and return True, or return False (none, or no sensor)."""
        return False

    def _wait_tick(self) -> float:
        return self.clock.wait_next()
