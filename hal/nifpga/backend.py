"""``nifpga``: the real NI myRIO-1900, through NI's ``nifpga`` package and the default FPGA personality.

What it does with the FPGA
--------------------------
Each wheel (``kinematics.Wheel`` order, the paper's wheels 1..4) gets an encoder, a PWM channel and one
direction output bit, chosen in ``hal/params_nifpga.toml`` (``nifpga.wheelN_*``, checked by :mod:`.settings`
against the connector tables of :mod:`mwomr.firmware.fpga.connector`). At configure time the backend

1. opens ``nifpga.Session(bitfile, resource)`` (``nifpga.bitfile``, ``nifpga.resource``), after taking the
   session lock (below);
2. resolves every register it will touch into a bound ``read``/``write`` once, checking each one's data type
   against the default personality's header (``NiFpga_MyRio1900Fpga60.h``), so the cycle never looks a name up;
3. drives every duty to zero and switches PWM generation off (``PWMx_nCMP = 0``, ``PWMx_nCNFG = 0``) before
   anything else;
4. makes the direction bits outputs, driven low; resets the encoders and enables them in quadrature (x4) mode
   (``ENCxCNFG``); sets the SYSSELECT bits that hand the connector pins to the encoders and PWM channels
   (read-modify-write, other bits kept); sets the PWM clock select and period from ``drive.pwm_frequency_hz``
   (:func:`~mwomr.firmware.fpga.registers.pwm_settings`, 40 MHz base clock);
5. loads the loop timer (``IRQTIMERWRITE`` = ``loop.period_s`` in microseconds).

PWM generation (``PWMx_nCNFG`` = generate) is switched on in :meth:`NiFpgaHal.activate` and off again in
``deactivate`` and ``close``: the FPGA puts out a waveform only while the HAL is ACTIVE, on top of the base
class's rule that only ACTIVE lets a non-zero duty through.

The tick
--------
``nifpga.tick_source = "irq"`` (default): the FPGA's one-shot timer paces the loop. ``wait_tick`` blocks in
``session.wait_on_irqs([nifpga.timer_irq], nifpga.irq_timeout_ms)``, acknowledges the IRQ and re-arms the timer
at once (``IRQTIMERWRITE``, ``IRQTIMERSETTIME``), so the period stretches only by the wake-up latency. With
``nifpga.timer_compensation`` it also reads the FPGA's microsecond counter (``IRQTIMERREAD``) and shortens the
next interval by the lateness, which keeps absolute deadlines. A missed IRQ (timeout) latches
:attr:`Hal.device_fault`: outputs go to zero and every later read reports stale feedback, so the loop's
safety machine stops. ``"host"``: the injected clock paces the loop (a ``MonotonicClock``; a simulated clock is
refused unless the ``nifpga`` module is the in-repo fake).

Safe life cycle
---------------
Zero duty and PWM generation off on configure, deactivate and close; on an exception inside any hook (the
outputs are zeroed best-effort before the exception goes on, and :attr:`Hal.device_fault` latches); at
interpreter exit (an ``atexit`` hook closes the HAL if its owner did not); and on SIGTERM (with
``nifpga.sigterm_stop``, SIGTERM raises ``SystemExit`` so the loop's ``finally`` runs, instead of the default
action that kills the process with the PWM still running). What no software can cover: SIGKILL, a crash of the
interpreter, a power loss of the RT processor. The FPGA then keeps generating the last duty; see the README.

The session lock (:mod:`.lock`)
-------------------------------
NI-RIO lets a second process open a session on the same resource with the same bitfile: both would write the
PWM registers. So before opening, the backend takes an exclusive, non-blocking ``flock`` on
``nifpga.lock_file`` (default ``/var/run/mwomr-nifpga.lock``) and keeps it until ``close``. A second opener
fails at once with :class:`~.lock.SessionBusyError`, which names the owner's pid (written into the file). The kernel
drops the lock when the owner dies, even by SIGKILL, so a stale file never blocks a restart. The lock guards
only against other ``mwomr`` processes: LabVIEW or a C program on the same FPGA does not take it.

Register names
--------------
Names are those of NI's default personality header. ``nifpga.register_names`` renames any of them for a
bitfile whose names differ (``"ENCACNTR=Enc0Count, PWMA_0CMP=Pwm0Compare"``).

The hot path (``_read``, ``_write``, ``_wait_tick``) uses only lists and bound methods built at configure time
and creates no container per cycle. ``nifpga``'s own ``wait_on_irqs`` reserves an IRQ context and builds a
result tuple on every call; that cost is the package's and is to be measured on the target.
"""

from __future__ import annotations

import atexit
import os
import signal
import threading
from typing import Any, Callable, MutableSequence, NoReturn, Sequence

from ...firmware.config import Config, ConfigError
from ...firmware.fpga.connector import DEFAULT_TIMER_IRQ, ROUTES, expected_dtype, pin_name
from ...firmware.fpga.registers import U32_HALF, U32_MASK, EncCnfg, PwmCnfg
from ...firmware.rt.clock import LoopClock
from ..base import Hal, HalError, Lifecycle
from .fastpath import FastPath, bind
from .lock import acquire_session_lock, release_session_lock
from .settings import NiFpgaSettings, settings_from_config

# -- the backend ------------------------------------------------------------------------------------------------


_ENC_RESET = int(EncCnfg.RESET)
_ENC_QUADRATURE = int(EncCnfg.ENABLE)  # enabled, STEP_DIRECTION clear: x4 quadrature decoding
_PWM_GENERATE = int(PwmCnfg.GENERATE)
_PWM_OFF = 0


def _import_nifpga() -> Any:
    try:
        import nifpga
    except ImportError as exc:
        raise HalError(
            "the nifpga backend needs NI's nifpga package and NI-RIO, which run on the myRIO (NI Linux RT): "
            "pip install 'mwomr[myrio]' there"
        ) from exc
    return nifpga


def _timer_unbound(*_args: object) -> NoReturn:
    """What the FPGA timer's accessors are until configure binds them to the registers."""
    raise HalError("nifpga: the FPGA timer was used before configure()")


class NiFpgaHal(Hal):
    """The myRIO-1900 through ``nifpga``.

    Parameters
    ----------
    cfg : Config
        Validated configuration with the ``[nifpga]`` section (``hal/params_nifpga.toml``).
    clock : LockstepClock or MonotonicClock
        With ``tick_source = "irq"`` the FPGA paces the loop: a simulated clock is stepped once per IRQ (time
        bookkeeping only), a real-time clock is not waited on. With ``"host"`` the clock paces the loop.
    nifpga_module : module-like, optional
        Anything with a ``Session(bitfile, resource)`` like ``nifpga``'s; default: ``import nifpga`` inside
        ``configure``. Tests pass :class:`mwomr.host_sim.fake_nifpga.FakeNifpga`.
    """

    name = "nifpga"
    has_truth = False

    def __init__(self, cfg: Config, clock: LoopClock, nifpga_module: Any = None) -> None:
        super().__init__(cfg, clock)
        self._module = nifpga_module
        self.settings: NiFpgaSettings | None = None
        self._session: Any = None
        self._lock_fd = -1
        self._hooks_installed = False
        self._prev_sigterm: Any = None
        # Hot-path state, filled in by _configure; sized here so that the cycle only ever writes into it.
        self._cnt_read: list[Callable[[], int]] = []
        self._cmp_write: list[Callable[[int], None]] = []
        self._cmp_last = [0, 0, 0, 0]
        self._cmp_new = [0, 0, 0, 0]
        self._enc_inv = [False] * 4
        self._mot_inv = [False] * 4
        self._dio_write: list[Callable[[int], None]] = []
        self._dio_base: list[int] = []  # bits of each direction register that are not ours
        self._dio_val: list[int] = []
        self._dio_last: list[int] = []
        self._dio_of = [0, 0, 0, 0]
        self._dio_bit = [0, 0, 0, 0]
        self._pwm_cnfg_write: list[Callable[[int], None]] = []
        self._pwm_cs_write: list[Callable[[int], None]] = []
        self._period_counts = 1
        self._cmp_max = 0
        self._irq = DEFAULT_TIMER_IRQ
        self._irq_list = [DEFAULT_TIMER_IRQ]
        self._timeout_ms = 10
        self._period_us = 1000
        self._interval_us = 1000
        self._deadline_us = 0
        self._compensate = False
        self._irq_mode = True
        # The FPGA timer's register accessors, bound by _configure (the lifecycle runs nothing else before it).
        self._timer_write: Callable[[int], None] = _timer_unbound
        self._timer_set: Callable[[bool], None] = _timer_unbound
        self._timer_read: Callable[[], int] = _timer_unbound
        self._irq_wait: Callable[[], bool] = _timer_unbound
        self._irq_ack: Callable[[], None] = _timer_unbound
        self._module_used: Any = None
        #: The prebound ctypes accessors (``nifpga.hot_path = "ctypes"`` on the real package), else None.
        self.fast: FastPath | None = None
        #: Ticks taken from the FPGA timer, IRQ waits that timed out, and ticks missed (late wake-ups).
        self.irq_ticks = 0
        self.irq_timeouts = 0
        self.overruns = 0
        self._tick_count = 0

    # -- description (for tools) ------------------------------------------------------------------------------
    def describe_wheel(self, i: int) -> str:
        """``"ENCA PWMA_0 DIOA_70.0 (A/DIO0)"``: the channels of wheel ``i`` from the configuration."""
        s = self.settings or settings_from_config(self.cfg)
        c = s.wheels[i]
        return f"{c.encoder} {c.pwm} {c.dio}.{c.dio_bit} ({pin_name(c.dio, c.dio_bit)})"

    def stats(self) -> dict[str, Any]:
        """The backend's own figures, for ``metrics.json`` (``hal_stats``)."""
        return {"tick_source": self.settings.tick_source if self.settings else None,
                "hot_path": "ctypes" if self.fast is not None else "package", "irq_ticks": self.irq_ticks,
                "irq_timeouts": self.irq_timeouts, "overruns": self.overruns, "device_fault": self.device_fault}

    # -- lifecycle hooks ----------------------------------------------------------------------------------------
    def _configure(self) -> None:
        s = settings_from_config(self.cfg)  # every configuration error before anything is touched
        if not os.path.isfile(s.bitfile):
            raise ConfigError("nifpga.bitfile", s.bitfile,
                              "no such file: copy the personality's .lvbitx (NiFpga_MyRio1900Fpga60.lvbitx) there")
        module = self._module if self._module is not None else _import_nifpga()
        if s.tick_source == "host" and not getattr(self.clock, "realtime", False) \
                and not getattr(module, "SIMULATED", False):
            raise ConfigError("nifpga.tick_source", "host",
                              f"needs a real-time clock to pace the real FPGA, got {type(self.clock).__name__}; "
                              "use 'irq' or a MonotonicClock")
        self.settings = s
        self._module_used = module
        self._acquire_lock(s.lock_file)
        try:
            try:
                self._session = module.Session(s.bitfile, s.resource)
            except Exception as exc:
                raise HalError(f"cannot open the FPGA session on {s.resource!r} with {s.bitfile!r}: {exc}") from exc
            self._setup(s)
            self._install_exit_hooks(s)
        except BaseException:
            self._teardown()
            raise

    def _setup(self, s: NiFpgaSettings) -> None:
        """Bring the board to a known state, in the order the hardware needs, then bind the cycle's accessors."""
        regs = self._registers_checked(s)
        banks = self._setup_directions(s, regs)
        self._setup_channels(s, regs)
        self._bind_cycle(s, regs, banks)

    def _registers_checked(self, s: NiFpgaSettings) -> dict[str, Any]:
        """Every register the backend uses, by its standard name; zero every reachable duty before reporting a
        missing register or a wrong data type (ConfigError)."""
        regs: dict[str, Any] = {}
        missing: list[str] = []
        for std in s.origin:
            try:
                regs[std] = self._session.registers[s.actual(std)]
            except KeyError:
                missing.append(std)
        # Whatever the state the last owner left, zero every duty we can reach before reporting anything.
        for c in s.wheels:
            for suffix, value in (("CMP", 0), ("CNFG", _PWM_OFF)):
                reg = regs.get(c.pwm + suffix)
                if reg is not None:
                    reg.write(value)
        if missing:
            std = missing[0]
            raise ConfigError(
                s.origin[std], s.actual(std),
                f"register {s.actual(std)!r} is not in bitfile {s.bitfile!r} "
                "(rename it with nifpga.register_names if the bitfile calls it otherwise)")
        for std, reg in regs.items():
            dtype = getattr(reg, "datatype", None)
            if dtype is not None and str(dtype) != expected_dtype(std):
                raise ConfigError(s.origin[std], s.actual(std), f"register {s.actual(std)!r} is {dtype} in the "
                                                                f"bitfile, expected {expected_dtype(std)}")
        return regs

    def _setup_directions(self, s: NiFpgaSettings, regs: dict[str, Any]) -> list[str]:
        """Direction bits: outputs, driven low; only our bits of each bank are touched. Returns the banks used."""
        banks = sorted({c.dio for c in s.wheels})
        masks = {b: 0 for b in banks}
        for c in s.wheels:
            masks[c.dio] |= 1 << c.dio_bit
        self._dio_write, self._dio_base, self._dio_val, self._dio_last = [], [], [], []
        for b in banks:
            out = regs[b + "OUT"].read() & ~masks[b] & 0xFF
            regs[b + "OUT"].write(out)
            regs[b + "DIR"].write((regs[b + "DIR"].read() | masks[b]) & 0xFF)
            self._dio_write.append(regs[b + "OUT"].write)
            self._dio_base.append(out)
            self._dio_val.append(out)
            self._dio_last.append(out)
        for i, c in enumerate(s.wheels):
            self._dio_of[i] = banks.index(c.dio)
            self._dio_bit[i] = 1 << c.dio_bit
            self._enc_inv[i] = s.encoder_inverted[i]
            self._mot_inv[i] = s.motor_inverted[i]
        return banks

    @staticmethod
    def _setup_channels(s: NiFpgaSettings, regs: dict[str, Any]) -> None:
        """Encoders zeroed and decoding, PWM configured but off, then the pins routed to them and PWM clocked."""
        # Encoders: counter to zero, then x4 quadrature decoding.
        for c in s.wheels:
            regs[c.encoder + "CNFG"].write(_ENC_RESET)
            regs[c.encoder + "CNFG"].write(_ENC_QUADRATURE)
        # PWM: period and clock select, generation still off (CNFG = 0 holds the pin low).
        for c in s.wheels:
            regs[c.pwm + "CS"].write(0)
            regs[c.pwm + "MAX"].write(s.pwm_max)
            regs[c.pwm + "CMP"].write(0)
        # Hand the pins to the encoders and PWM channels: with CMP = 0 and generation off, the switch is quiet.
        select_bits: dict[str, int] = {}
        for c in s.wheels:
            for fn in (c.encoder, c.pwm):
                r = ROUTES[fn]
                select_bits[r.select] = select_bits.get(r.select, 0) | (1 << r.bit)
        for sel, bits in sorted(select_bits.items()):
            regs[sel].write((regs[sel].read() | bits) & 0xFF)
        for c in s.wheels:
            regs[c.pwm + "CS"].write(s.pwm_cs)

    def _bind_cycle(self, s: NiFpgaSettings, regs: dict[str, Any], banks: list[str]) -> None:
        """The cycle's accessors and timing constants, and the timer IRQ in irq mode."""
        # The cycle's accessors: prebound ctypes functions where the package allows it (fastpath.py), else the
        # package's own bound methods. Set-up above always goes through the package.
        self.fast = bind(self._module_used, self._session, s.bitfile) if s.hot_path == "ctypes" else None
        fast = self.fast

        def reader(std: str) -> Callable[[], int]:
            return fast.reader(s.actual(std)) if fast is not None else regs[std].read

        def writer(std: str) -> Callable[[int], None]:
            return fast.writer(s.actual(std)) if fast is not None else regs[std].write

        self._dio_write = [writer(b + "OUT") for b in banks]
        self._cnt_read = [reader(c.encoder + "CNTR") for c in s.wheels]
        self._cmp_write = [writer(c.pwm + "CMP") for c in s.wheels]
        self._pwm_cnfg_write = [writer(c.pwm + "CNFG") for c in s.wheels]
        self._pwm_cs_write = [writer(c.pwm + "CS") for c in s.wheels]
        self._cmp_last[:] = [0, 0, 0, 0]
        self._period_counts = s.pwm_max + 1
        self._cmp_max = min(self._period_counts, 0xFFFF)  # CMP >= MAX + 1 is full duty; U16 caps it
        self._period_us = s.period_us
        self._interval_us = s.period_us
        self._irq = s.timer_irq
        self._irq_list = [s.timer_irq]
        self._timeout_ms = s.irq_timeout_ms
        self._compensate = s.timer_compensation
        self._irq_mode = s.tick_source == "irq"
        if self._irq_mode:
            self._timer_write = writer("IRQTIMERWRITE")
            self._timer_set = writer("IRQTIMERSETTIME")
            self._timer_read = reader("IRQTIMERREAD")
            if fast is not None:
                self._irq_wait = fast.irq_waiter(s.timer_irq, s.irq_timeout_ms)
                self._irq_ack = fast.irq_acknowledger(s.timer_irq)
            else:
                self._irq_wait, self._irq_ack = self._package_irq(s.timer_irq, s.irq_timeout_ms)
            self._timer_write(s.period_us)

    def _package_irq(self, irq: int, timeout_ms: int) -> tuple[Callable[[], bool], Callable[[], None]]:
        """The timer IRQ's wait and acknowledge through the package's ``Session`` (which builds a result tuple and
        reserves an IRQ context on every wait)."""
        session, irq_list = self._session, [irq]

        def wait() -> bool:
            r = session.wait_on_irqs(irq_list, timeout_ms)
            return not r.timed_out and irq in r.irqs_asserted

        def ack() -> None:
            session.acknowledge_irqs(irq_list)

        return wait, ack

    def _activate(self) -> None:
        if self.device_fault:
            raise HalError("nifpga: device fault latched (IRQ timeout or register error); close and reconfigure")
        try:
            for i in range(4):
                self._cmp_write[i](0)
                self._cmp_last[i] = 0
                self._pwm_cnfg_write[i](_PWM_GENERATE)
            if self._irq_mode:
                # An IRQ left pending by an earlier owner would end the first tick at once.
                self._irq_ack()
                self.irq_ticks = 0
                self._tick_count = 0
                self._deadline_us = (self._timer_read() + self._period_us) & U32_MASK
                self._interval_us = self._period_us
                self._timer_write(self._period_us)
                self._timer_set(True)
        except BaseException:
            self._fail_safe()
            raise

    def _deactivate(self) -> None:
        if self.device_fault:
            self._zero_outputs()  # as far as the broken device lets us; raising again helps nobody
            return
        try:
            for i in range(4):
                self._cmp_write[i](0)
                self._cmp_last[i] = 0
                self._pwm_cnfg_write[i](_PWM_OFF)
        except BaseException:
            self._fail_safe()
            raise

    def _close(self) -> None:
        self._teardown()

    # -- the cycle ------------------------------------------------------------------------------------------------
    def _read(self, counts: MutableSequence[int]) -> bool:
        if self.device_fault or not self._cnt_read:
            # Latched fault (or nothing configured): counts keep their last values, the loop sees stale feedback.
            return False
        rd, inv = self._cnt_read, self._enc_inv
        try:
            for i in range(4):
                v = rd[i]()
                # An inverted encoder counts the other way: negate modulo 2**32, so differencing still wraps.
                counts[i] = (-v) & U32_MASK if inv[i] else v
        except BaseException:
            self._fail_safe()
            raise
        return True

    def _write(self, duties: Sequence[float]) -> None:
        if self.device_fault:
            self._zero_outputs()
            return
        if not self._cmp_write:
            return  # not configured: no register to write
        top1, cmax = self._period_counts, self._cmp_max
        dv, base, of, bit, inv = self._dio_val, self._dio_base, self._dio_of, self._dio_bit, self._mot_inv
        new, last = self._cmp_new, self._cmp_last
        try:
            for j in range(len(dv)):
                dv[j] = base[j]
            for i in range(4):
                d = duties[i]
                if inv[i]:
                    d = -d
                if d < 0.0:
                    dv[of[i]] |= bit[i]
                    d = -d
                elif not d == d:  # NaN: the base class never passes one, but never let it reach a register
                    d = 0.0
                c = int(d * top1 + 0.5)
                # The real package wraps an out-of-range integer silently (ctypes): clamp here, never wrap.
                new[i] = c if c < cmax else cmax
            # Direction before compare: a reversal then shows the new magnitude only with the new direction.
            # Registers whose value did not change are not written again: every access crosses to the FPGA.
            dl, dw = self._dio_last, self._dio_write
            for j in range(len(dv)):
                if dv[j] != dl[j]:
                    dw[j](dv[j])
                    dl[j] = dv[j]
            cw = self._cmp_write
            for i in range(4):
                if new[i] != last[i]:
                    cw[i](new[i])
                    last[i] = new[i]
        except BaseException:
            self._fail_safe()
            raise

    def _wait_tick(self) -> float:
        if not self._irq_mode:
            return self.clock.wait_next()
        session = self._session
        if session is None:
            raise HalError("nifpga: wait_tick() before configure(): no FPGA timer to wait on")
        period = self._period_us
        try:
            if not self._irq_wait():
                self.irq_timeouts += 1
                self._fail_safe(f"the timer IRQ did not come within nifpga.irq_timeout_ms = {self._timeout_ms} ms")
                # Keep a cadence for whoever still calls: re-arm from now.
                now = self._timer_read()
                self._timer_write(period)
                self._interval_us = period
                self._timer_set(True)
                self._deadline_us = (now + period) & U32_MASK
                self._tick_count += 1
            else:
                now = self._timer_read()
                self._irq_ack()
                # fpga.personality.encoder_delta, inline: the timer is a wrapping U32 counter too.
                late = ((now - self._deadline_us + U32_HALF) & U32_MASK) - U32_HALF
                if late >= period:
                    # One or more ticks went by while the cycle ran: count it and skip them, as
                    # MonotonicClock does, rather than firing a burst of late cycles.
                    missed = late // period
                    self.overruns += 1
                    if hasattr(self.clock, "overruns"):
                        self.clock.overruns += 1
                    self._tick_count += missed
                    late -= missed * period
                # The one-shot timer counts from the moment it is armed: without compensation each period
                # stretches by the wake-up latency; with it the next interval is shortened by that lateness.
                interval = period - late if self._compensate and late > 0 else period
                if interval != self._interval_us:
                    self._timer_write(interval)
                    self._interval_us = interval
                self._timer_set(True)
                self._deadline_us = (now + interval) & U32_MASK
                self.irq_ticks += 1
                self._tick_count += 1
        except BaseException:
            self._fail_safe()
            raise
        if getattr(self.clock, "realtime", False):
            return self._tick_count * period * 1e-6
        return self.clock.wait_next()

    # -- safety ---------------------------------------------------------------------------------------------------
    def disable_outputs(self) -> None:
        """The loop's FAULT: zero duty (the write that follows) and PWM generation off, as deactivate does, in
        the cycle that faults; PWM comes back only with :meth:`enable_outputs` (the operator's reset)."""
        if self.outputs_disabled:
            return
        super().disable_outputs()
        self._zero_outputs()  # never raises: a register error here must not reach the loop

    def enable_outputs(self) -> None:
        if not self.outputs_disabled:
            return
        super().enable_outputs()
        if self.state is Lifecycle.ACTIVE and not self.device_fault:
            try:
                for i in range(len(self._pwm_cnfg_write)):
                    self._pwm_cnfg_write[i](_PWM_GENERATE)
            except BaseException:  # noqa: BLE001 - latched as a device fault, which the loop then sees
                self._fail_safe()

    def _zero_outputs(self) -> None:
        """Best effort, never raises: every duty to zero, PWM generation off, direction bits low."""
        for i in range(len(self._cmp_write)):
            try:
                self._cmp_write[i](0)
                self._cmp_last[i] = 0
            except BaseException:  # noqa: BLE001 - keep going: the next register may still answer
                pass
            try:
                self._pwm_cnfg_write[i](_PWM_OFF)
            except BaseException:  # noqa: BLE001
                pass
        for j in range(len(self._dio_write)):
            try:
                self._dio_write[j](self._dio_base[j])
                self._dio_last[j] = self._dio_base[j]
            except BaseException:  # noqa: BLE001
                pass

    def _fail_safe(self, why: str = "an FPGA register access failed") -> None:
        """A hook failed or the tick was lost: outputs off, and the fault latches until close."""
        if not self.device_fault:
            self.device_fault_text = f"nifpga: {why}"
        self.device_fault = True
        self._zero_outputs()

    def _teardown(self) -> None:
        """Outputs off, session closed, lock released, exit hooks removed; safe to call in any state."""
        try:
            if self._session is not None:
                self._zero_outputs()
                for w in self._pwm_cs_write:
                    try:
                        w(0)
                    except BaseException:  # noqa: BLE001
                        pass
                if self.fast is not None:
                    self.fast.close()
                    self.fast = None
                try:
                    reset = bool(self.settings.reset_on_close) if self.settings is not None else False
                    self._session.close(reset_if_last_session=reset)
                except Exception:  # noqa: BLE001 - closing is best effort; the lock must still be released
                    pass
                self._session = None
        finally:
            self._remove_exit_hooks()
            self._release_lock()

    # -- the session lock -------------------------------------------------------------------------------------
    def _acquire_lock(self, path: str) -> None:
        self._lock_fd = acquire_session_lock(path)

    def _release_lock(self) -> None:
        fd, self._lock_fd = self._lock_fd, -1
        release_session_lock(fd)

    # -- exit hooks -----------------------------------------------------------------------------------------------
    def _install_exit_hooks(self, s: NiFpgaSettings) -> None:
        atexit.register(self._atexit_stop)
        self._hooks_installed = True
        if s.sigterm_stop and threading.current_thread() is threading.main_thread():
            if signal.getsignal(signal.SIGTERM) is signal.SIG_DFL:
                self._prev_sigterm = signal.signal(signal.SIGTERM, _sigterm_to_exit)

    def _remove_exit_hooks(self) -> None:
        if self._hooks_installed:
            atexit.unregister(self._atexit_stop)
            self._hooks_installed = False
        if self._prev_sigterm is not None:
            if threading.current_thread() is threading.main_thread() \
                    and signal.getsignal(signal.SIGTERM) is _sigterm_to_exit:
                signal.signal(signal.SIGTERM, self._prev_sigterm)
            self._prev_sigterm = None

    def _atexit_stop(self) -> None:
        """At interpreter exit, a HAL its owner did not close: zero, disable, close, unlock."""
        try:
            self.close()
        except BaseException:  # noqa: BLE001 - nothing may escape an exit hook
            self._teardown()


def _sigterm_to_exit(signum: int, frame: object) -> None:
    # systemd stops a service with SIGTERM; its default action would end the process with the PWM running.
    # As SystemExit it unwinds through the loop's finally (zeros, deactivate) and the atexit hook.
    raise SystemExit(128 + signum)
