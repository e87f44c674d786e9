"""Real-time hygiene for the target loop: scheduling, CPU affinity, locked memory, the garbage collector, and the
way the loop sleeps to its absolute deadlines.

Each step is optional and degrades gracefully: a step that the platform or the process's privileges do not
permit is skipped with its reason logged (``logging``, logger ``mwomr.firmware.rt.realtime``) and recorded in
:attr:`RealtimeSettings.report`, and the loop runs without it. With ``strict`` a step that was asked for and not
granted raises :class:`RealtimeError` instead, for a target where running without it would be wrong.

The steps, in the order :meth:`RealtimeSettings.enter` applies them (slow ones first, at normal priority):

1. ``gc``: a full collection, then ``gc.freeze()`` moves every object that exists into the permanent generation
   (no later collection scans it), and with ``disabled`` or ``safe_points`` the collector is switched off while
   RUNNING. The cycle allocates no containers (tests/firmware/test_loop.py), so nothing needs collecting; with
   ``safe_points`` the young generation is collected at the loop's safe points (where telemetry is drained,
   between ticks), never inside a cycle.
2. ``mlockall(MCL_CURRENT | MCL_FUTURE)`` through ctypes: no page fault on the loop's memory after start. Where
   the lock limit (RLIMIT_MEMLOCK) is finite and the process is not root, only MCL_CURRENT is asked for, because
   with MCL_FUTURE every later allocation beyond the limit would fail.
3. CPU affinity (``os.sched_setaffinity``).
4. Timer slack (``prctl(PR_SET_TIMERSLACK)``): a normal thread's sleeps may end up to 50 us late by default so
   that the kernel can batch wake-ups; a real-time thread has no slack, but this helps where SCHED_FIFO is
   refused.
5. CPU idle latency (PM QoS: ``/dev/cpu_dma_latency``, held open while RUNNING, as cyclictest does): keeps the
   CPUs out of idle states that take longer than ``cpu_dma_latency_us`` to leave, so that the wake-up at each
   deadline does not first wait for the CPU (in a virtual machine, for the host to run the virtual CPU again).
6. SCHED_FIFO at ``priority`` (``os.sched_setscheduler``), last, so that the set-up above does not run at
   real-time priority.

:meth:`RealtimeSettings.exit` undoes each step that was applied, in reverse order.

The sleep itself is the clock's job (the clock is injected into the HAL): :meth:`RealtimeSettings.make_clock`
builds either :class:`~mwomr.firmware.rt.clock.MonotonicClock` (``sleep_spin``: ``time.sleep`` to ``spin_us``
before the deadline, then spin) or :class:`ClockNanosleepClock` (``nanosleep``: ``clock_nanosleep`` with
``TIMER_ABSTIME`` on ``CLOCK_MONOTONIC`` to the deadline itself). ``mwomr bench`` measures both side by side; the
default in ``firmware/params.toml`` is the one that measured better (see the README's timing budget).

Standard library only; importing this module does nothing to the process, and on a platform without these
calls (macOS, Windows) every step reports "not available" and the loop runs as before.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import errno
import gc
import logging
import os
import struct
import sys
import time
from typing import TYPE_CHECKING, Any

from .clock import MonotonicClock

if TYPE_CHECKING:
    from ..config import Config

log = logging.getLogger(__name__)

IS_LINUX = sys.platform.startswith("linux")

# Linux ABI constants (asm-generic; the same on x86, x86-64 and 32/64-bit ARM, which the myRIO is).
MCL_CURRENT = 1
MCL_FUTURE = 2
PR_SET_TIMERSLACK = 29
PR_GET_TIMERSLACK = 30
TIMER_ABSTIME = 1
CLOCK_MONOTONIC = int(getattr(time, "CLOCK_MONOTONIC", 1))

GC_MODES = ("enabled", "frozen", "disabled", "safe_points")
SLEEP_STRATEGIES = ("sleep_spin", "nanosleep")


class RealtimeError(RuntimeError):
    """A real-time step that was required (``strict``) and not granted, or an unusable clock."""


class _Timespec(ctypes.Structure):
    # The unversioned clock_nanosleep symbol takes the C library's long-based timespec on every Linux ABI,
    # 32-bit ARM included (the 64-bit time_t variant has its own symbol).
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


_LIBC: Any = None
_LIBC_LOADED = False


def libc() -> Any:
    """The C library through ctypes, or None where it cannot be loaded (loaded once, on first use)."""
    global _LIBC, _LIBC_LOADED
    if not _LIBC_LOADED:
        _LIBC_LOADED = True
        try:
            if IS_LINUX:
                _LIBC = ctypes.CDLL(None, use_errno=True)
            else:
                name = ctypes.util.find_library("c")
                _LIBC = ctypes.CDLL(name, use_errno=True) if name else None
        except OSError:
            _LIBC = None
    return _LIBC


def _clock_nanosleep_fn() -> Any:
    lib = libc()
    fn = getattr(lib, "clock_nanosleep", None) if lib is not None and IS_LINUX else None
    if fn is None:
        return None
    fn.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.POINTER(_Timespec), ctypes.POINTER(_Timespec)]
    fn.restype = ctypes.c_int
    return fn


def clock_nanosleep_available() -> bool:
    """True where ``clock_nanosleep`` on CLOCK_MONOTONIC can be called (Linux)."""
    return _clock_nanosleep_fn() is not None


class ClockNanosleepClock(MonotonicClock):
    """Absolute deadlines slept with ``clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)``, no spinning.

    The same deadlines, overrun accounting and lateness ring as :class:`MonotonicClock` (whose
    ``time.monotonic_ns`` reads CLOCK_MONOTONIC on Linux), but the thread sleeps until the deadline itself: an
    absolute wake-up is not stretched by the time between computing "now" and going to sleep, and it burns no
    CPU. How late the kernel wakes it is what the lateness ring records.

    Parameters
    ----------
    period_s : float
        Loop period [s].
    lateness_capacity : int
        How many lateness samples [ns] the ring keeps.

    Raises
    ------
    RealtimeError
        Where ``clock_nanosleep`` is not available (not Linux).
    """

    def __init__(self, period_s: float, lateness_capacity: int = 1 << 16) -> None:
        super().__init__(period_s, spin_s=0.0, lateness_capacity=lateness_capacity)
        fn = _clock_nanosleep_fn()
        if fn is None:
            raise RealtimeError("clock_nanosleep is not available on this platform")
        self._nanosleep = fn
        # One timespec, reused: the wait allocates nothing that outlives it.
        self._ts = _Timespec()
        self._ts_ptr = ctypes.pointer(self._ts)
        self.sleep_errors = 0

    def wait_next(self) -> float:
        """Sleep until the next absolute deadline; a deadline already passed is an overrun and is skipped."""
        self._next_deadline()
        dl = self.deadline_ns
        ts = self._ts
        sec = dl // 1_000_000_000
        ts.tv_sec = sec
        ts.tv_nsec = dl - sec * 1_000_000_000
        while True:
            rc = self._nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, self._ts_ptr, None)
            # An absolute sleep interrupted by a signal is simply restarted: the deadline has not moved.
            if rc != errno.EINTR:
                break
        now = time.monotonic_ns()
        if rc != 0:
            # Never raise out of the tick: count it and spin to the deadline instead.
            self.sleep_errors += 1
            while now < dl:
                now = time.monotonic_ns()
        cap = len(self.lateness_ns)
        self.lateness_ns[self.n_lateness % cap] = now - dl
        self.n_lateness += 1
        return (dl - self.t0_ns) * 1e-9


class RealtimeSettings:
    """The real-time steps for one loop run, applied by :meth:`enter` and undone by :meth:`exit`.

    Parameters
    ----------
    priority : int
        SCHED_FIFO priority, 1..99; 0 leaves the scheduling policy alone.
    cpu : int
        Pin the loop's thread to this CPU; -1 leaves the affinity alone.
    mlock : bool
        Lock the process's memory with ``mlockall``.
    gc_mode : str
        ``"enabled"`` (leave the collector alone), ``"frozen"`` (``gc.freeze()``, collector on), ``"disabled"``
        (freeze, collector off while RUNNING) or ``"safe_points"`` (as ``disabled``, plus a young-generation
        collection at each :meth:`safe_point`).
    sleep : str
        ``"sleep_spin"`` or ``"nanosleep"``: the clock :meth:`make_clock` builds.
    spin_us : float
        For ``sleep_spin``: how long before each deadline the sleep ends and the spin begins [us].
    timer_slack_ns : int
        The thread's timer slack while RUNNING [ns]; 0 leaves it alone.
    cpu_dma_latency_us : int
        The PM QoS CPU latency request while RUNNING [us] (0: no idle state deeper than polling); -1 leaves it
        alone.
    strict : bool
        Raise :class:`RealtimeError` from :meth:`enter` when a step that was asked for is not granted.
    """

    def __init__(
        self,
        priority: int = 0,
        cpu: int = -1,
        mlock: bool = False,
        gc_mode: str = "enabled",
        sleep: str = "sleep_spin",
        spin_us: float = 200.0,
        timer_slack_ns: int = 0,
        cpu_dma_latency_us: int = -1,
        strict: bool = False,
    ) -> None:
        if gc_mode not in GC_MODES:
            raise ValueError(f"gc_mode = {gc_mode!r}: must be one of {GC_MODES}")
        if sleep not in SLEEP_STRATEGIES:
            raise ValueError(f"sleep = {sleep!r}: must be one of {SLEEP_STRATEGIES}")
        if not 0 <= priority <= 99:
            raise ValueError(f"priority = {priority}: must be in 0..99")
        self.priority = int(priority)
        self.cpu = int(cpu)
        self.mlock = bool(mlock)
        self.gc_mode = gc_mode
        self.sleep = sleep
        self.spin_us = float(spin_us)
        self.timer_slack_ns = int(timer_slack_ns)
        self.cpu_dma_latency_us = int(cpu_dma_latency_us)
        self.strict = bool(strict)
        #: step -> what happened: "off", "applied: ...", "degraded: <reason>" (filled by enter and make_clock)
        self.report: dict[str, str] = {}
        self.active = False
        self._collect_at_safe_points = False
        self.safe_point_collections = 0
        self._undo: list[tuple[str, Any]] = []

    @classmethod
    def from_config(cls, cfg: Config) -> "RealtimeSettings":
        """The settings declared in the ``[realtime.*]`` section of ``firmware/params.toml``."""
        r = cfg.realtime
        return cls(
            priority=r.priority,
            cpu=r.cpu,
            mlock=r.mlock,
            gc_mode=r.gc_mode,
            sleep=r.sleep,
            spin_us=r.spin_us,
            timer_slack_ns=r.timer_slack_ns,
            cpu_dma_latency_us=r.cpu_dma_latency_us,
            strict=r.strict,
        )

    # -- the clock --------------------------------------------------------------------------------------------
    def make_clock(self, period_s: float, lateness_capacity: int = 1 << 16,
                   sleep: str | None = None) -> MonotonicClock:
        """The loop clock for this sleep strategy (``sleep`` overrides the configured one).

        ``nanosleep`` where ``clock_nanosleep`` is missing degrades to ``sleep_spin`` (or raises with ``strict``).
        """
        how = self.sleep if sleep is None else sleep
        if how not in SLEEP_STRATEGIES:
            raise ValueError(f"sleep = {how!r}: must be one of {SLEEP_STRATEGIES}")
        if how == "nanosleep":
            try:
                clock: MonotonicClock = ClockNanosleepClock(period_s, lateness_capacity=lateness_capacity)
            except RealtimeError as exc:
                self._degraded("sleep", f"{exc}; using sleep+spin")
            else:
                self.report["sleep"] = "applied: clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)"
                return clock
        else:
            self.report["sleep"] = f"applied: sleep, then spin the last {self.spin_us:g} us"
        return MonotonicClock(period_s, spin_s=self.spin_us * 1e-6, lateness_capacity=lateness_capacity)

    # -- enter / exit ------------------------------------------------------------------------------------------
    def _libc_with(self, step: str, function: str) -> Any:
        """The C library where it has ``function`` (Linux only); else None, with ``step`` reported degraded."""
        lib = libc() if IS_LINUX else None
        if lib is None or not hasattr(lib, function):
            self._degraded(step, f"{function} is not available on this platform")
            return None
        return lib

    def _degraded(self, step: str, reason: str) -> None:
        self.report[step] = f"degraded: {reason}"
        if self.strict:
            raise RealtimeError(f"realtime {step}: {reason}")
        log.warning("realtime %s not applied: %s", step, reason)

    def _applied(self, step: str, what: str) -> None:
        self.report[step] = f"applied: {what}"
        log.info("realtime %s: %s", step, what)

    def enter(self) -> dict[str, str]:
        """Apply every step that is asked for; returns :attr:`report`.

        Not re-entrant: a second ``enter`` without ``exit`` raises :class:`RealtimeError`.
        """
        if self.active:
            raise RealtimeError("RealtimeSettings.enter() called twice without exit()")
        self.active = True
        self._enter_gc()
        self._enter_mlock()
        self._enter_affinity()
        self._enter_timer_slack()
        self._enter_cpu_latency()
        self._enter_scheduler()
        return self.report

    def exit(self) -> None:
        """Undo every applied step, in reverse order. Safe to call after a failed or partial ``enter``."""
        while self._undo:
            step, state = self._undo.pop()
            try:
                getattr(self, f"_exit_{step}")(state)
            except Exception as exc:  # noqa: BLE001 - restoring one step must not stop the others
                log.warning("realtime %s: could not restore: %s", step, exc)
        self._collect_at_safe_points = False
        self.active = False

    def safe_point(self) -> None:
        """Called by the run loop between ticks where it drains telemetry: collect the young generation when
        ``gc_mode = "safe_points"``, otherwise nothing."""
        if self._collect_at_safe_points:
            gc.collect(0)
            self.safe_point_collections += 1

    def __enter__(self) -> "RealtimeSettings":
        self.enter()
        return self

    def __exit__(self, *exc: object) -> None:
        self.exit()

    # -- the steps ---------------------------------------------------------------------------------------------
    def _enter_gc(self) -> None:
        mode = self.gc_mode
        if mode == "enabled":
            self.report["gc"] = "off"
            return
        was_enabled = gc.isenabled()
        gc.collect()
        gc.freeze()
        self._undo.append(("gc", was_enabled))
        if mode == "frozen":
            self._applied("gc", f"frozen ({gc.get_freeze_count()} objects), collector on")
            return
        gc.disable()
        self._collect_at_safe_points = mode == "safe_points"
        where = "young generation at safe points" if self._collect_at_safe_points else "none while RUNNING"
        self._applied("gc", f"frozen ({gc.get_freeze_count()} objects), collector off, collections: {where}")

    def _exit_gc(self, was_enabled: bool) -> None:
        gc.unfreeze()
        if was_enabled:
            gc.enable()

    def _enter_mlock(self) -> None:
        if not self.mlock:
            self.report["mlock"] = "off"
            return
        lib = self._libc_with("mlock", "mlockall")
        if lib is None:
            return
        flags = MCL_CURRENT | MCL_FUTURE
        note = "MCL_CURRENT | MCL_FUTURE"
        try:
            import resource

            soft, _hard = resource.getrlimit(resource.RLIMIT_MEMLOCK)
            if soft != resource.RLIM_INFINITY and os.geteuid() != 0:
                # With a finite lock limit MCL_FUTURE turns every allocation past it into a failure.
                flags = MCL_CURRENT
                note = f"MCL_CURRENT only (RLIMIT_MEMLOCK = {soft} B: MCL_FUTURE would fail later allocations)"
        except (ImportError, ValueError, OSError):
            pass
        if lib.mlockall(flags) != 0:
            err = ctypes.get_errno()
            self._degraded("mlock", f"mlockall: {os.strerror(err)} (needs CAP_IPC_LOCK or a larger "
                                    "RLIMIT_MEMLOCK)")
            return
        self._undo.append(("mlock", None))
        self._applied("mlock", note)

    def _exit_mlock(self, _state: None) -> None:
        lib = libc()
        if lib is not None:
            lib.munlockall()

    def _enter_affinity(self) -> None:
        if self.cpu < 0:
            self.report["affinity"] = "off"
            return
        if not hasattr(os, "sched_setaffinity"):
            self._degraded("affinity", "os.sched_setaffinity is not available on this platform")
            return
        old = os.sched_getaffinity(0)
        if self.cpu not in old:
            self._degraded("affinity", f"CPU {self.cpu} is not in this process's CPU set {sorted(old)}")
            return
        try:
            os.sched_setaffinity(0, {self.cpu})
        except OSError as exc:
            self._degraded("affinity", f"sched_setaffinity: {exc.strerror}")
            return
        self._undo.append(("affinity", old))
        self._applied("affinity", f"CPU {self.cpu} (of {sorted(old)})")

    def _exit_affinity(self, old: set[int]) -> None:
        os.sched_setaffinity(0, old)

    def _enter_timer_slack(self) -> None:
        if self.timer_slack_ns <= 0:
            self.report["timer_slack"] = "off"
            return
        lib = self._libc_with("timer_slack", "prctl")
        if lib is None:
            return
        z = ctypes.c_ulong(0)  # prctl's arguments are unsigned longs: never pass a bare 32-bit int
        old = lib.prctl(PR_GET_TIMERSLACK, z, z, z, z)
        if old < 0 or lib.prctl(PR_SET_TIMERSLACK, ctypes.c_ulong(self.timer_slack_ns), z, z, z) != 0:
            self._degraded("timer_slack", f"prctl(PR_SET_TIMERSLACK): {os.strerror(ctypes.get_errno())}")
            return
        self._undo.append(("timer_slack", old))
        self._applied("timer_slack", f"{self.timer_slack_ns} ns (was {old} ns)")

    def _exit_timer_slack(self, old: int) -> None:
        lib = libc()
        if lib is not None:
            z = ctypes.c_ulong(0)
            lib.prctl(PR_SET_TIMERSLACK, ctypes.c_ulong(old), z, z, z)

    def _enter_cpu_latency(self) -> None:
        if self.cpu_dma_latency_us < 0:
            self.report["cpu_latency"] = "off"
            return
        path = "/dev/cpu_dma_latency"
        if not IS_LINUX:
            self._degraded("cpu_latency", f"{path} is Linux only")
            return
        try:
            fd = os.open(path, os.O_WRONLY)
        except OSError as exc:
            self._degraded("cpu_latency", f"{path}: {exc.strerror} (writable by root only)")
            return
        try:
            # The request holds for as long as the file stays open.
            os.write(fd, struct.pack("i", self.cpu_dma_latency_us))
        except OSError as exc:
            os.close(fd)
            self._degraded("cpu_latency", f"{path}: {exc.strerror}")
            return
        self._undo.append(("cpu_latency", fd))
        self._applied("cpu_latency", f"{path} = {self.cpu_dma_latency_us} us while RUNNING")

    def _exit_cpu_latency(self, fd: int) -> None:
        os.close(fd)

    def _enter_scheduler(self) -> None:
        if self.priority <= 0:
            self.report["scheduler"] = "off"
            return
        if not hasattr(os, "sched_setscheduler") or not hasattr(os, "SCHED_FIFO"):
            self._degraded("scheduler", "os.sched_setscheduler is not available on this platform")
            return
        lo, hi = os.sched_get_priority_min(os.SCHED_FIFO), os.sched_get_priority_max(os.SCHED_FIFO)
        if not lo <= self.priority <= hi:
            self._degraded("scheduler", f"priority {self.priority} is outside SCHED_FIFO's {lo}..{hi}")
            return
        old_policy = os.sched_getscheduler(0)
        old_param = os.sched_getparam(0)
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.priority))
        except OSError as exc:
            self._degraded("scheduler", f"SCHED_FIFO {self.priority}: {exc.strerror} (needs CAP_SYS_NICE or an "
                                        "RLIMIT_RTPRIO of at least the priority)")
            return
        self._undo.append(("scheduler", (old_policy, old_param)))
        self._applied("scheduler", f"SCHED_FIFO priority {self.priority}")

    def _exit_scheduler(self, state: tuple[int, Any]) -> None:
        policy, param = state
        os.sched_setscheduler(0, policy, param)
