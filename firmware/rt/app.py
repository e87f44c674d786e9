"""The target program: assembles clock, real-time settings, HAL, loop and telemetry sink, runs, and stops safely.

    python -m mwomr.firmware.rt.app --config robot.toml             # run [app] scenario with loop.law, then stop
    python -m mwomr.firmware.rt.app --config robot.toml --zero      # only drive every output to zero and exit

What it owns (as ``ros2_control_node.cpp`` owns its loop):

* **the configuration**: the firmware's schema and the HAL backends' (``hal/params_*.toml``, read as files), no
  simulator parameters. ``[app]`` says what to run: the backend (``app.hal``), the scenario, how long, whether in
  real time, and where the telemetry goes;
* **the clock and the real-time settings**: ``realtime.*`` (scheduling, locked memory, the collector, the sleep
  strategy; each step degrades with its reason where the platform refuses it), or a lockstep clock;
* **the HAL**, built by backend name through the HAL registry (``mwomr.hal.make_hal``, imported only when the app
  builds one), configured by the backend's own section. The loopback backend needs the host simulator's world, which
  this module never imports: on the host, a caller injects a HAL or a HAL factory (:func:`assemble`, :func:`main`),
  and ``tools/runs/runner.py`` does exactly that;
* **the pre-flight feasibility check** (:func:`~mwomr.firmware.feasibility.preflight`): ``app.scenario``'s
  reference against the commissioned ``[limits]``, before the HAL is built: refused with one line (exit status 2)
  or time-scaled (``preflight.infeasible``), as on the host;
* **the loop** (:class:`~mwomr.firmware.rt.loop.ControlLoop`) with ``loop.law``;
* **the telemetry sink** (:func:`telemetry_sink`): every row of the ring, drained between ticks into a
  :class:`~mwomr.firmware.rt.telemetry.TelemetryStore` within the ``telemetry.*`` disk budget (rotation, a cap,
  decimation, every dropped row counted); a real-time loop drains to binary and a ``csv`` run converts after the
  loop has stopped; and ``metrics.json`` at the end (:func:`run_record`: final state, fault reason and time,
  ``interrupted``, rows and dropped rows, which add up to the cycles);
* **signals** (:class:`StopOnSignals`): SIGINT, SIGTERM and SIGHUP (stop, not reload: parameters never change
  under a running loop) ask the loop to stop between cycles; the run then ends as any run does: the controlled stop
  writes zeros and deactivates the HAL, the ring is drained and the telemetry flushed, the HAL closed,
  ``metrics.json`` written with ``"interrupted": "SIGTERM"`` and ``"interrupted_phase"``. In a set-up phase (the
  HAL's start-up) the signal unwinds it instead, and ``metrics.json`` still says so. A second signal raises
  ``SystemExit`` at once, which unwinds through the same ``finally`` blocks.

Exit status of :func:`main` (the project's contract): 0 when the run ended STOPPED, 3 when it ended in FAULT (one
line naming the reason and the time), 4 when a real-time run ended STOPPED but DEGRADED (fresh feedback in fewer
than ``safety.min_fresh_fraction`` of its cycles; one line giving the share), 128 + N when signal N stopped it
(130 SIGINT, 143 SIGTERM, 129 SIGHUP), 2 for a bad flag, configuration or HAL (one line on stderr, before anything
moves).

Nothing here imports ``mwomr.host_sim`` or ``mwomr.tools`` (``tests/firmware/test_app.py`` runs it with both
unimportable).
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import Any, Callable, Optional, Sequence, Union

from ..config import FIRMWARE_SCHEMA, Config, ConfigError, load_config
from ..feasibility import preflight
from ..laws import Law
from ..references import Reference, make_reference
from .clock import LockstepClock, LoopClock
from .loop import ControlLoop, HalLike, RealtimeLike
from .telemetry import COLUMNS, COLUMNS_NO_TRUTH, TelemetryRing, TelemetryStore, store_rows

#: Exit statuses of the target program and of every mwomr command (the project's contract).
EXIT_OK, EXIT_MISMATCH, EXIT_USAGE, EXIT_FAULT = 0, 1, 2, 3
#: A real-time run that ended STOPPED with too little fresh feedback (``safety.min_fresh_fraction``): not a success.
EXIT_DEGRADED = 4


class Interrupted(KeyboardInterrupt):
    """A signal (SIGINT, SIGTERM, SIGHUP) that arrived before a loop was there to stop: unwinds the set-up.

    ``phase`` is the phase it arrived in (:data:`PHASES`), for the ``metrics.json`` its owner writes.
    """

    def __init__(self, signum: int, phase: str = "preflight") -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum
        self.phase = phase
        self.exit_status = 128 + signum

#: Builds an unconfigured HAL on the app's clock: ``factory(cfg, clock) -> HAL``.
HalFactory = Callable[[Config, LoopClock], HalLike]

# The HAL package's location, as files: its parameter schemas are read from there.
_HAL_DIR = Path(__file__).resolve().parents[2] / "hal"


def schemas() -> tuple[Path, ...]:
    """The schema files of a target configuration: the firmware's and each HAL backend's (no simulator's)."""
    return (FIRMWARE_SCHEMA, *sorted(_HAL_DIR.rglob("params*.toml")))


def load_app_config(path: Union[str, Path, None]) -> Config:
    """Load and validate a target configuration (``None``: the defaults). Raises ConfigError naming the rule."""
    return load_config(path, schemas())


def registry_hal(backend: str, **kwargs: Any) -> HalFactory:
    """A factory for the backend registered as ``backend`` in ``mwomr.hal`` (imported on the first build)."""

    def build(cfg: Config, clock: LoopClock) -> HalLike:
        # The one import of firmware/ from hal/ (tests/test_layering.py allows exactly this edge): the target
        # program assembles the loop and its I/O; the loop itself never sees the HAL package.
        from ... import hal

        return hal.make_hal(backend, cfg, clock, **kwargs)

    build.__qualname__ = f"registry_hal({backend!r})"
    return build


def make_clock(cfg: Config, realtime: bool) -> tuple[LoopClock, Any]:
    """The loop clock and, with ``realtime``, the real-time settings it was made by (else None).

    Real time: ``realtime.*`` settings, absolute deadlines with the configured sleep strategy. Otherwise a
    lockstep clock (simulated time: each tick one period later, at once).
    """
    period = cfg.loop.period_s
    if not realtime:
        return LockstepClock(period), None
    rt = realtime_settings(cfg)
    return rt.make_clock(period), rt


def realtime_settings(cfg: Config) -> Any:
    """The ``realtime.*`` settings (:class:`~mwomr.firmware.rt.realtime.RealtimeSettings`), not yet entered."""
    from .realtime import RealtimeSettings  # ctypes and the C library only when asked for

    return RealtimeSettings.from_config(cfg)


@dataclass
class App:
    """The assembled target program (:func:`assemble`): run it with :func:`run`."""

    cfg: Config
    reference: Reference
    clock: LoopClock
    realtime: Optional[RealtimeLike]  # RealtimeSettings, or None in simulated time
    hal: HalLike
    loop: ControlLoop
    n_cycles: int  # cycles in the configured duration


def assemble(
    cfg: Config,
    reference: Optional[Reference] = None,
    law: Union[str, Law, None] = None,
    hal: Optional[HalLike] = None,
    hal_factory: Optional[HalFactory] = None,
    realtime: Optional[bool] = None,
    duration_s: Optional[float] = None,
    ring: Optional[TelemetryRing] = None,
) -> App:
    """Build clock, real-time settings, HAL and loop from a validated configuration.

    Parameters
    ----------
    cfg : Config
        The configuration (a target one from :func:`load_app_config`, or a host one with the simulator's section).
    reference : Reference, optional
        The path; default ``app.scenario``'s.
    law : str or Law, optional
        A registered name or a law object; default ``loop.law``.
    hal : HAL, optional
        An unconfigured HAL, already built on its own clock (which the loop then uses).
    hal_factory : callable, optional
        ``hal_factory(cfg, clock)`` builds the HAL on the app's clock (host use: the loopback HAL with a world from
        host_sim). Default: the ``app.hal`` backend from the registry.
    realtime : bool, optional
        Wall-clock time with the ``realtime.*`` settings, or lockstep; default ``app.realtime``.
    duration_s : float, optional
        Run length [s]; default ``app.duration_s``, and 0 there means the reference's own duration.
    ring : TelemetryRing, optional
        The loop's telemetry FIFO; default ``telemetry.ring_rows`` rows.

    Raises
    ------
    ValueError
        For both ``hal`` and ``hal_factory``, or a non-positive duration.
    """
    if hal is not None and hal_factory is not None:
        raise ValueError("assemble(): give a HAL or a HAL factory, not both")
    reference = reference if reference is not None else make_reference(cfg.app.scenario, cfg)
    duration = cfg.app.duration_s if duration_s is None else float(duration_s)
    if duration == 0.0:
        duration = float(reference.duration_s)
    if not duration > 0.0:
        raise ValueError(f"duration {duration!r} s: must be > 0")
    n = int(round(duration / cfg.loop.period_s))
    rt_wanted = cfg.app.realtime if realtime is None else realtime
    if hal is not None:
        clock: LoopClock = hal.clock
        rt = realtime_settings(cfg) if rt_wanted else None
    else:
        clock, rt = make_clock(cfg, rt_wanted)
        build = hal_factory if hal_factory is not None else registry_hal(cfg.app.hal)
        hal = build(cfg, clock)
    try:
        loop = ControlLoop(cfg, hal, reference, law=law, ring=ring)
    except BaseException:
        close_hal(hal)  # a HAL built here is not left behind by a law or clock the loop refuses
        raise
    return App(cfg, reference, clock, rt, hal, loop, n)


# The first signal any StopOnSignals received in this process. A run stopped by it returns normally (its telemetry
# and metrics.json written, ``interrupted`` set); a later run in the same process (a sweep's next case, the fault
# matrix's next row) refuses to start (raise_if_signalled), so one Ctrl-C ends the whole command, not one run.
_PENDING_SIGNAL: list[int] = []


def pending_signal() -> Optional[int]:
    """The number of the signal that stopped a run in this process, or None."""
    return _PENDING_SIGNAL[0] if _PENDING_SIGNAL else None


def raise_if_signalled() -> None:
    """Raise :class:`Interrupted` when a signal already stopped a run in this process: call before starting one."""
    s = pending_signal()
    if s is not None:
        raise Interrupted(s)


def clear_pending_signal() -> None:
    """Forget the pending signal (a process that handles it and goes on, e.g. a test)."""
    _PENDING_SIGNAL.clear()


#: The phases of a run, in order, as :class:`StopOnSignals` names them in ``metrics.json``'s ``interrupted_phase``:
#: the checks and assembly before anything is on the bus (``preflight``), a host-in-the-loop run's node process
#: starting (``node start-up``), the HAL's configure and activate (the heartbeat wait, or the secured sync exchange:
#: ``start-up sync``), the loop's cycles (``running``), and the outputs being written after it stopped
#: (``shutdown``).
PHASES = ("preflight", "node start-up", "start-up sync", "running", "shutdown")

#: The signals that stop a run, each handled alike: SIGINT (Ctrl-C), SIGTERM (``kill``, a service manager's stop)
#: and SIGHUP (the terminal or the SSH session went away). SIGHUP means "stop" here, not "reload", even for the
#: target service: a run's parameters are validated once, at load, and never change under a moving loop
#: (docs/reliability.md).
STOP_SIGNALS: tuple[int, ...] = tuple(
    s for s in (signal.SIGINT, signal.SIGTERM, getattr(signal, "SIGHUP", None)) if s is not None)


class StopOnSignals:
    """While active, SIGINT, SIGTERM and SIGHUP stop the run (:data:`STOP_SIGNALS`); a second one exits at once.

    What the first signal does depends on :attr:`phase` (:data:`PHASES`), which the run's owner advances:

    * before the loop runs (``preflight``, ``node start-up``, and ``start-up sync``, which is a ``running`` phase
      whose loop has not reached RUNNING yet) it raises :class:`Interrupted`, which unwinds the set-up; the owner
      writes ``metrics.json`` with the phase (:func:`interrupted_record`) and closes what it opened;
    * while the loop runs it asks the loop to stop between cycles (the controlled stop);
    * in ``shutdown`` it is only recorded: the outputs being written are finished, and the exit status says the
      signal.

    Installed only in the main thread (where Python delivers signals); the previous handlers come back on exit.
    ``received`` names the first signal that arrived, ``signum`` is its number and ``phase_at_signal`` the phase it
    arrived in.
    """

    SIGNALS = STOP_SIGNALS

    def __init__(self, loop: Optional[ControlLoop] = None, phase: Optional[str] = None) -> None:
        self.loop = loop
        # Without a phase, a guard given a loop stands for a running one (the loop's own run), else a set-up.
        self.phase = phase if phase is not None else ("running" if loop is not None else "preflight")
        self.received: Optional[str] = None
        self.signum: Optional[int] = None
        self.phase_at_signal: Optional[str] = None
        self._previous: dict[int, Any] = {}

    def current_phase(self) -> str:
        """The phase now: ``running`` is ``start-up sync`` until the loop has left INIT and ARMED."""
        if self.phase == "running" and self.loop is not None:
            state = getattr(getattr(self.loop, "safety", None), "state", None)
            if state is not None and getattr(state, "name", "") in ("INIT", "ARMED"):
                return "start-up sync"
        return self.phase

    def _handle(self, signum: int, frame: Optional[FrameType]) -> None:
        if self.received is not None:
            # The loop did not come round to stop (a HAL call that hangs): unwind now, through every finally.
            raise SystemExit(128 + signum)
        self.received = signal.Signals(signum).name
        self.signum = signum
        phase = self.phase_at_signal = self.current_phase()
        if not _PENDING_SIGNAL:
            _PENDING_SIGNAL.append(signum)
        if phase == "shutdown":
            return  # already stopping: let the outputs be written whole
        if phase == "running" and self.loop is not None:
            self.loop.request_stop()
            return
        raise Interrupted(signum, phase)

    @property
    def exit_status(self) -> Optional[int]:
        """128 + the signal's number once one arrived (130 SIGINT, 143 SIGTERM, 129 SIGHUP), else None."""
        return None if self.signum is None else 128 + self.signum

    def __enter__(self) -> "StopOnSignals":
        if threading.current_thread() is threading.main_thread():
            for s in self.SIGNALS:
                self._previous[s] = signal.signal(s, self._handle)
        return self

    def __exit__(self, *exc: object) -> None:
        for s, h in self._previous.items():
            signal.signal(s, h)
        self._previous.clear()


def interrupted_record(signame: str, phase: str, final_state: str = "INIT", **extra: Any) -> dict[str, Any]:
    """``metrics.json`` of a run that a signal stopped before its loop ran (a set-up phase): the contract's
    fields, no cycles and no rows, and ``interrupted_phase`` saying where it was."""
    return {"final_state": final_state, "fault_reason": "NONE", "fault_t_s": None, "faulted": False,
            "interrupted": signame, "interrupted_phase": phase, "cycles": 0, "telemetry_rows": 0,
            "telemetry_dropped": 0, **extra}


@dataclass
class RunSummary:
    """What a run of the target program ended with (written as ``metrics.json``, :func:`run_record`)."""

    cycles: int
    final_state: str
    fault_reason: str
    stopped_by: Optional[str]  # the signal that ended the run early, or None
    events: dict[str, int]
    overruns: int
    telemetry_rows: int  # rows on disk (after the telemetry store's budget)
    telemetry_dropped: int  # rows not on disk: ring full, decimated, rotated out (rows + dropped = cycles)
    law: str
    scenario_duration_s: float
    realtime: Optional[dict[str, str]] = None
    files: list[str] = field(default_factory=list)
    fault_t_s: Optional[float] = None
    fault_detail: Optional[str] = None  # the HAL's own words for a device fault (a node's reason)
    pose_valid: bool = True
    telemetry: Optional[dict[str, Any]] = None  # the store's account (format, files, rows by fate)
    interrupted_phase: Optional[str] = None  # the phase (PHASES) the stopping signal arrived in, or None
    fresh_fraction: Optional[float] = None  # cycles with fresh feedback / cycles (None without cycles)
    degraded: bool = False  # real time, and fresh_fraction below safety.min_fresh_fraction
    min_fresh_fraction: Optional[float] = None  # the bound it was judged against

    def as_dict(self) -> dict[str, Any]:
        return run_record(self)


def run_record(s: RunSummary) -> dict[str, Any]:
    """The contract's top-level fields of ``metrics.json`` (``final_state``, ``fault_reason``, ``fault_t_s``,
    ``faulted``, ``interrupted``, ``telemetry_rows``, ``telemetry_dropped``, ``cycles``), then the rest."""
    d = dict(s.__dict__)
    head = {"final_state": s.final_state, "fault_reason": s.fault_reason, "fault_t_s": s.fault_t_s,
            "faulted": s.final_state == "FAULT", "interrupted": s.stopped_by,
            "interrupted_phase": s.interrupted_phase if s.stopped_by else None, "cycles": s.cycles,
            "telemetry_rows": s.telemetry_rows, "telemetry_dropped": s.telemetry_dropped}
    for k in head:
        d.pop(k, None)
    d.pop("stopped_by", None)
    return {**head, **d}


def telemetry_sink(cfg: Config, out_dir: Path, realtime: bool, has_truth: bool,
                   fmt: Optional[str] = None) -> "TelemetrySink":
    """The run's telemetry sink in ``out_dir``: a :class:`TelemetryStore` within ``telemetry.*``'s budget.

    A real-time loop drains into a binary spool (``telemetry.spool.bin``: no cycle waits on text formatting) and
    :meth:`TelemetrySink.finish` converts it when the format asked for is ``csv``; a lockstep loop writes the
    format directly. Without ground truth (``has_truth`` False) the CSV leaves the ``true_*`` columns out.
    """
    return TelemetrySink(cfg, out_dir, realtime, has_truth, fmt)


class TelemetrySink:
    """A run's telemetry on its way to disk (:func:`telemetry_sink`): the drain's sink, then :meth:`finish`."""

    def __init__(self, cfg: Config, out_dir: Path, realtime: bool, has_truth: bool, fmt: Optional[str]) -> None:
        self.cfg = cfg
        self.out_dir = Path(out_dir)
        self.fmt = str(cfg.telemetry.format if fmt is None else fmt)
        self.columns = COLUMNS if has_truth else COLUMNS_NO_TRUTH
        self.spooled = realtime and self.fmt == "csv"
        self.store = TelemetryStore.from_config(cfg, self.out_dir, fmt="binary" if self.spooled else self.fmt,
                                                columns=self.columns,
                                                stem="telemetry.spool" if self.spooled else "telemetry")
        self.final: Optional[TelemetryStore] = None if self.spooled else self.store
        self.spool_dropped = 0  # rows the spool's own budget dropped (rotated out, decimated)

    def __call__(self, row: Any) -> None:
        self.store(row)

    def write_block(self, block: memoryview, rows: int) -> None:
        self.store.write_block(block, rows)

    def finish(self) -> TelemetryStore:
        """Close the store; convert a spool to the final format (bounded memory) and delete it. Idempotent."""
        if self.final is not None and self.final.closed:
            return self.final
        self.store.close()
        if not self.spooled:
            return self.store
        spool = self.store
        self.spool_dropped = spool.rows_dropped
        # The spool kept every row it was allowed to (its decimation is applied); the CSV keeps them all.
        final = TelemetryStore(self.out_dir, "csv", int(self.cfg.telemetry.segment_bytes),
                               int(self.cfg.telemetry.max_bytes), 1, self.columns)
        try:
            for row in store_rows(spool.files()):
                final(row)
        finally:
            final.close()
            for f in spool.files():
                f.unlink(missing_ok=True)
        final.rows_seen += self.spool_dropped
        final.rows_decimated += spool.rows_decimated
        final.rows_rotated_out += spool.rows_rotated_out
        self.final = final
        return final

    @property
    def rows_kept(self) -> int:
        st = self.final if self.final is not None else self.store
        return st.rows_kept

    @property
    def rows_dropped(self) -> int:
        st = self.final if self.final is not None else self.store
        return st.rows_dropped


def close_hal(hal: HalLike) -> None:
    """Close a HAL (``Hal.close``: zeros out, deactivate, release the device)."""
    hal.close()


def run(
    app: App,
    sink: Optional[Callable[[Sequence[float]], None]] = None,
    progress: Optional[Callable[[int, int], None]] = None,
    stop_on_fault: bool = False,
    handle_signals: bool = True,
    guard: Optional[StopOnSignals] = None,
) -> RunSummary:
    """Run the assembled program to its end (or a signal), with the controlled stop, and close the HAL.

    ``sink`` receives every telemetry row, drained between ticks (:func:`telemetry_sink` in :func:`main`; its
    ``finish`` runs once the loop has stopped). The HAL is closed on every way out, an exception included.
    ``guard``: a :class:`StopOnSignals` the caller already installed (the loop is attached to it); otherwise one
    is installed here, in the main thread, unless ``handle_signals`` is False.
    """
    loop = app.loop
    own_guard = guard is None
    if guard is None:
        guard = StopOnSignals(loop)
    else:
        guard.loop = loop
        guard.phase = "running"
    try:
        if handle_signals and own_guard:
            guard.__enter__()
        loop.run(app.n_cycles, consumer=sink, progress=progress, stop_on_fault=stop_on_fault,
                 realtime=app.realtime)
        guard.phase = "shutdown"  # a signal from here on is recorded; the outputs are written whole
    finally:
        try:
            close_hal(app.hal)
        finally:
            try:
                finish = getattr(sink, "finish", None)
                if callable(finish):
                    finish()
            finally:
                if own_guard:
                    guard.__exit__()
    return summarize(app, guard.received, sink, guard.phase_at_signal)


def summarize(app: App, stopped_by: Optional[str], sink: Any = None,
              phase: Optional[str] = None) -> RunSummary:
    """The :class:`RunSummary` of a finished run; with a :class:`TelemetrySink` its rows on disk and dropped rows
    (ring full, decimated, rotated out) make up the cycles."""
    loop = app.loop
    report = getattr(app.realtime, "report", None)
    rows, dropped = loop.ring.rows_written, loop.ring.rows_dropped
    account = None
    if isinstance(sink, TelemetrySink):
        st = sink.final if sink.final is not None else sink.store
        rows = st.rows_kept
        dropped = loop.ring.rows_dropped + st.rows_dropped
        account = {**st.account(), "ring_dropped": loop.ring.rows_dropped}
    return RunSummary(
        cycles=loop.cycles, final_state=loop.safety.state.name, fault_reason=loop.safety.reason.name,
        stopped_by=stopped_by, events=dict(loop.counters), overruns=int(app.clock.overruns),
        telemetry_rows=rows, telemetry_dropped=dropped, law=loop.law_name,
        scenario_duration_s=float(app.reference.duration_s), realtime=dict(report) if report is not None else None,
        fault_t_s=loop.fault_t_s, fault_detail=app.hal.device_fault_text or None,
        pose_valid=loop.pose_valid, telemetry=account, interrupted_phase=phase if stopped_by else None,
        **freshness(app))


def freshness(app: App) -> dict[str, Any]:
    """``fresh_fraction`` (the loop's own count: cycles whose reading was fresh, over cycles) and ``degraded``: a
    real-time run below ``safety.min_fresh_fraction``. Lockstep waits for every reading, so it is never degraded."""
    loop = app.loop
    bound = float(app.cfg.safety.min_fresh_fraction)
    if not loop.cycles:
        return {"fresh_fraction": None, "degraded": False, "min_fresh_fraction": bound}
    fresh = 1.0 - loop.counters["stale_cycles"] / loop.cycles
    return {"fresh_fraction": fresh, "degraded": app.realtime is not None and fresh < bound,
            "min_fresh_fraction": bound}


def zero_outputs(cfg: Config, hal_factory: Optional[HalFactory] = None) -> str:
    """Open the HAL, drive every output to zero (configure does: duties 0, PWM off), close. Returns its name."""
    clock, _ = make_clock(cfg, False)
    build = hal_factory if hal_factory is not None else registry_hal(cfg.app.hal)
    hal = build(cfg, clock)
    try:
        hal.configure()
    finally:
        close_hal(hal)
    return str(hal.name)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m mwomr.firmware.rt.app",
                                description="The mwomr target program: the NTSM/CSM loop on the configured HAL.")
    p.add_argument("--config", type=Path, metavar="FILE.toml", help="TOML file of parameter overrides ([app], "
                   "[nifpga] or [can], [realtime], ...); default the shipped defaults")
    p.add_argument("--out", type=Path, metavar="DIR", help="output folder (default app.out_dir)")
    p.add_argument("--duration", type=float, metavar="S", help="run time [s] (default app.duration_s)")
    p.add_argument("--zero", action="store_true", help="only drive every output to zero, close, and exit")
    return p


def _error(msg: object) -> int:
    print(f"mwomr app: error: {msg}", file=sys.stderr)
    return 2


def main(argv: Optional[Sequence[str]] = None, hal_factory: Optional[HalFactory] = None) -> int:
    """The target program's command line (module docstring). ``hal_factory`` injects the HAL (host use, tests)."""
    args = _parser().parse_args(argv)
    if args.duration is not None and not args.duration > 0:
        return _error(f"--duration {args.duration}: must be > 0 [s]")
    # From here every stop signal is ours (SIGHUP too: stop, not reload; module docstring): none loses data.
    with StopOnSignals(phase="preflight") as guard:
        try:
            return _main(args, guard, hal_factory)
        except Interrupted as exc:
            print(f"mwomr app: stopped by {signal.Signals(exc.signum).name} during {exc.phase}", file=sys.stderr)
            return exc.exit_status


def _main(args: argparse.Namespace, guard: StopOnSignals, hal_factory: Optional[HalFactory]) -> int:
    """:func:`main` under its signal guard: a signal before the loop runs unwinds to there (:class:`Interrupted`),
    after ``metrics.json`` is written here with the phase once ``--out`` exists."""
    out: Optional[Path] = args.out
    try:
        cfg = load_app_config(args.config)
        out = args.out if args.out is not None else Path(cfg.app.out_dir)
        if args.zero:
            name = zero_outputs(cfg, hal_factory)
            print(f"mwomr app: {name} outputs zeroed", file=sys.stderr)
            return 0
        # The commissioned [limits], before anything is built: refuse (one line, exit 2) or time-scale the path.
        cfg, note = preflight(cfg, str(cfg.app.scenario))
        if note is not None:
            print(f"mwomr app: {note}", file=sys.stderr)
        app = assemble(cfg, hal_factory=hal_factory, duration_s=args.duration)
    except (ConfigError, KeyError, ValueError, OSError, RuntimeError) as exc:
        return _error(exc.args[0] if isinstance(exc, KeyError) and exc.args else exc)
    except Interrupted as exc:
        if out is not None and not args.zero:
            _write_interrupted(out, exc, "INIT")
        raise
    assert out is not None
    try:
        out.mkdir(parents=True, exist_ok=True)
        sink = telemetry_sink(cfg, out, app.realtime is not None, bool(app.hal.has_truth))
    except (OSError, ValueError) as exc:
        close_hal(app.hal)
        return _error(f"--out {out}: {exc}")
    except Interrupted as exc:
        close_hal(app.hal)
        _write_interrupted(out, exc, "INIT")
        raise
    try:
        summary = run(app, sink=sink, guard=guard)
    except Interrupted as exc:
        # Before the loop ran (the HAL's start-up): run() closed the HAL and finished the (empty) telemetry.
        _write_interrupted(out, exc, app.loop.safety.state.name)
        raise
    except (ConfigError, RuntimeError, OSError) as exc:
        # The HAL refused to configure or activate (its device, its bus, its settings), or a strict real-time
        # step was not granted: nothing has moved; the HAL is closed.
        sink.finish()
        return _error(exc)
    summary.files = [*(str(p) for p in (sink.final or sink.store).files()), str(out / "metrics.json")]
    if guard.received and not summary.stopped_by:  # a signal during shutdown: recorded, the outputs finished
        summary.stopped_by, summary.interrupted_phase = guard.received, guard.phase_at_signal
    (out / "metrics.json").write_text(json.dumps(summary.as_dict(), indent=2) + "\n")
    return exit_status(summary, "mwomr app", out)


def _write_interrupted(out: Path, exc: Interrupted, state: str) -> None:
    """``metrics.json`` for a run a signal stopped in a set-up phase (best effort: the folder may be the problem)."""
    try:
        out.mkdir(parents=True, exist_ok=True)
        record = interrupted_record(signal.Signals(exc.signum).name, exc.phase, state)
        (out / "metrics.json").write_text(json.dumps(record, indent=2) + "\n")
    except OSError:
        pass


def degraded_text(fresh: Optional[float], cycles: int, min_fresh: Optional[float] = None) -> str:
    """The one line's words for a degraded run: the fresh share, and the bound it fell below."""
    bound = "" if min_fresh is None else f" {100 * min_fresh:g} %"
    return (f"fresh feedback in {100 * (fresh or 0.0):.2f} % of {cycles} cycles, below "
            f"safety.min_fresh_fraction{bound}")


def exit_status(summary: RunSummary, prog: str, out: Path) -> int:
    """The contract's exit status of a finished run, with its one line on stderr."""
    if summary.stopped_by:
        print(f"{prog}: stopped by {summary.stopped_by} after {summary.cycles} cycles; wrote {out}/", file=sys.stderr)
        return 128 + int(signal.Signals[summary.stopped_by])
    if summary.final_state == "FAULT":
        t = "" if summary.fault_t_s is None else f" at t = {summary.fault_t_s:.3f} s"
        detail = f" ({summary.fault_detail})" if summary.fault_detail else ""
        print(f"{prog}: ended in FAULT: {summary.fault_reason}{detail}{t}; wrote {out}/", file=sys.stderr)
        return EXIT_FAULT
    if summary.degraded:
        text = degraded_text(summary.fresh_fraction, summary.cycles, summary.min_fresh_fraction)
        print(f"{prog}: DEGRADED: {text}; wrote {out}/", file=sys.stderr)
        return EXIT_DEGRADED
    print(f"{prog}: {summary.cycles} cycles, final {summary.final_state}; wrote {out}/", file=sys.stderr)
    return EXIT_OK


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
