"""One closed-loop run, as ``mwomr run`` and ``mwomr reproduce`` do it: build the HAL and the loop, run the
scenario, stream telemetry to disk as the run goes, compute the metrics.

Nothing grows with the run's length: the telemetry goes from the loop's ring to a
:class:`~mwomr.firmware.rt.telemetry.TelemetryStore` (``telemetry.*``'s disk budget) at every drain; a copy stays
in memory only with ``keep_telemetry`` and only up to :data:`KEEP_TELEMETRY_MAX_ROWS` rows (the contract in the
project's EXIT_CODES note); past it the metrics are computed from the files afterwards, in bounded memory.
SIGINT and SIGTERM stop the loop between cycles (:class:`~mwomr.firmware.rt.app.StopOnSignals`): the telemetry is
flushed and ``metrics.json`` written with ``"interrupted"``, and the caller maps that to the exit status.
"""

from __future__ import annotations

import json
import shutil
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from ...firmware.config import Config
from ...firmware.laws import Law
from ...firmware.references import make_reference
from ...firmware.rt.app import (Interrupted, StopOnSignals, TelemetrySink, assemble, close_hal, interrupted_record,
                                raise_if_signalled, summarize, telemetry_sink)
from ...firmware.rt.telemetry import N_COLS
from ...hal import make_hal
from .config import write_run_config
from .metrics import compute_metrics, metrics_from_files
from .plant_stats import PlantRecorder, plant_statistics

#: The most telemetry rows a run keeps in memory with ``keep_telemetry`` (5 min at 1 kHz, 82 MB); a longer run
#: keeps none (``RunResult.telemetry`` is None) and its rows are only on disk.
KEEP_TELEMETRY_MAX_ROWS = 300_000


@dataclass
class RunResult:
    """A finished run: its metrics, its telemetry where kept, and the contract's fields (EXIT_CODES note)."""

    metrics: dict[str, Any]
    telemetry: np.ndarray | None  # (cycles, N_COLS) with keep_telemetry and within KEEP_TELEMETRY_MAX_ROWS; else None
    wall_s: float  # wall-clock time of the run
    out_dir: Path | None
    telemetry_path: Path | None = None  # the newest telemetry file (telemetry.csv or .bin), None without out_dir
    final_state: str = ""
    fault_reason: str = "NONE"
    fault_t_s: float | None = None
    faulted: bool = False
    interrupted: str | None = None  # the signal that stopped the run ("SIGINT", "SIGTERM"), or None
    telemetry_rows: int = 0
    telemetry_dropped: int = 0
    cycles: int = 0

    @property
    def exit_status(self) -> int:
        """The contract's exit status: 0 STOPPED, 3 FAULT, 4 DEGRADED (real time, too little fresh feedback),
        128 + N for signal N."""
        import signal

        if self.interrupted:
            return 128 + int(signal.Signals[self.interrupted])
        if self.faulted:
            return 3
        return 4 if self.metrics.get("degraded") else 0


def _clock_figures(clock: Any) -> dict[str, Any]:
    """A wall-clock loop's own view of its wake-ups, to set beside an independent probe's (tools/runs/
    stall_probe.py): the CLOCK_MONOTONIC time of its t = 0 [s] and its wake-up lateness [us] (max, p99, p50) over
    the cycles its lateness ring holds. Nothing for a lockstep clock."""
    late = getattr(clock, "lateness_ns", None)
    t0 = getattr(clock, "t0_ns", None)
    if late is None or t0 is None:
        return {}
    n = min(int(clock.n_lateness), len(late))
    if not n:
        return {"clock_t0_monotonic_s": t0 * 1e-9, "loop_lateness_us": None}
    a = np.sort(np.asarray(late[:n], dtype=float)) * 1e-3
    return {"clock_t0_monotonic_s": t0 * 1e-9,
            "loop_lateness_us": {"max": float(a[-1]), "p99": float(a[int(0.99 * (n - 1))]),
                                 "p50": float(a[(n - 1) // 2]), "samples": n}}


def note_late_signal(metrics: dict[str, Any], guard: StopOnSignals) -> None:
    """A signal that arrived after the loop stopped (``shutdown``): into ``metrics`` before it is written."""
    if guard.received and not metrics.get("interrupted"):
        metrics["interrupted"], metrics["interrupted_phase"] = guard.received, guard.phase_at_signal


class _Collector:
    """Telemetry sink: keeps up to ``rows`` rows in a preallocated array and forwards every row (or block of rows,
    the real-time fast path) to the store."""

    def __init__(self, rows: int, store: TelemetrySink | None) -> None:
        self.data = np.empty((rows, N_COLS)) if rows else None
        self.n = 0
        self.store = store
        if store is not None:
            self.write_block = self._write_block

    def __call__(self, row: Any) -> None:
        d = self.data
        if d is not None and self.n < len(d):
            d[self.n] = row
        self.n += 1
        if self.store is not None:
            self.store(row)

    def _write_block(self, block: memoryview, rows: int) -> None:
        d = self.data
        if d is not None and self.n < len(d):
            k = min(rows, len(d) - self.n)
            d[self.n:self.n + k] = np.frombuffer(block, dtype=np.float64, count=k * N_COLS).reshape(k, N_COLS)
        self.n += rows
        assert self.store is not None
        self.store.write_block(block, rows)


def run_case(
    cfg: Config,
    scenario: str,
    controller: str | Law,
    hal: str = "loopback",
    seed: int = 0,
    duration_s: float | None = None,
    out_dir: Path | None = None,
    realtime: bool = False,
    progress: Callable[[int, int], None] | None = None,
    extra_meta: dict[str, Any] | None = None,
    hal_kwargs: dict[str, Any] | None = None,
    hal_factory: Callable[..., Any] | None = None,
    stop_on_fault: bool = False,
    start_pose: Sequence[float] | None = None,
    keep_telemetry: bool = True,
    handle_signals: bool = True,
    guard: StopOnSignals | None = None,
    on_running: Callable[[], None] | None = None,
) -> RunResult:
    """Run one scenario with one controller and return its metrics and telemetry.

    With ``out_dir`` it writes the telemetry there as the run goes (``telemetry.csv``, or the ``telemetry.*``
    format and budget) and ``metrics.json`` at the end. ``hal_kwargs`` go to the backend's constructor (for
    ``hal="can"``: the bus, the frame-log writer; the plant's seed and start pose are then the driver-node
    process's). A backend whose ``stats()`` gives figures has them in ``metrics["hal_stats"]``.
    ``hal_factory(cfg, clock, **kwargs)`` builds the backend instead of the registry (a fault-injecting loopback);
    ``hal`` still names it. ``stop_on_fault`` ends the run at the first FAULT (its cycle is the last row).
    ``start_pose`` [x m, y m, psi rad] replaces the scenario's start, for the robot and for the firmware's dead
    reckoning alike (a sweep's draw). ``keep_telemetry``: keep the rows in memory too (``RunResult.telemetry``),
    up to :data:`KEEP_TELEMETRY_MAX_ROWS`. ``handle_signals``: in the main thread, SIGINT and SIGTERM stop the loop
    between cycles (``guard``: one the caller installed already, as ``run_hil`` does). ``on_running()``: called
    once the HAL has started and the loop is RUNNING (``ControlLoop.run``).
    ``metrics["rejected_by_reason"]`` is the HAL's rejected frames by receiver result and ``frames_accepted`` its
    accepted ones (empty and 0 for a backend without frames).

    Raises :class:`~mwomr.firmware.rt.app.Interrupted` (a KeyboardInterrupt) before any work when a signal
    already stopped a run in this process: one Ctrl-C ends a sweep, not just its current case.
    """
    raise_if_signalled()
    reference = make_reference(scenario, cfg)
    if start_pose is not None:
        reference.start_pose = (float(start_pose[0]), float(start_pose[1]), float(start_pose[2]))
    duration = reference.duration_s if duration_s is None else duration_s
    period = float(cfg.loop.period_s)
    n = int(round(duration / period))
    keep_rows = n if keep_telemetry and n <= KEEP_TELEMETRY_MAX_ROWS else 0
    kwargs, recorder = _hal_kwargs(cfg, hal, seed, reference.start_pose, n, hal_kwargs)

    def build(cfg: Config, clock: Any) -> Any:
        return make_hal(hal, cfg, clock, **kwargs) if hal_factory is None else hal_factory(cfg, clock, **kwargs)

    # The target program's own assembly (clock, real-time settings, loop), with the HAL injected: the loopback
    # backend's world comes from host_sim, which the firmware never imports.
    try:
        app = assemble(cfg, reference, law=controller, hal_factory=build, realtime=realtime, duration_s=duration)
    except Interrupted as exc:  # a signal while the HAL was built (the caller's guard, in its set-up phase)
        write_interrupted(out_dir, exc)
        raise
    backend, loop, rt = app.hal, app.loop, app.realtime
    scratch: Path | None = None
    store_dir = out_dir
    if out_dir is None and not keep_rows:
        # No copy in memory and no folder: the rows still go to disk (a scratch folder) for the metrics.
        scratch = store_dir = Path(tempfile.mkdtemp(prefix="mwomr-run-"))
    store: TelemetrySink | None = None
    try:
        if store_dir is not None:
            store_dir.mkdir(parents=True, exist_ok=True)
            if out_dir is not None:  # the row reproduces from its folder: `mwomr run --config config.toml ...`
                write_run_config(cfg, out_dir, scenario, controller if isinstance(controller, str) else
                                 controller.name, seed, duration, hal)
            store = telemetry_sink(cfg, store_dir, rt is not None, bool(backend.has_truth))
    except BaseException as exc:
        close_hal(backend)
        if isinstance(exc, Interrupted):
            write_interrupted(out_dir, exc)
        raise
    sink = _Collector(keep_rows, store)
    guard, own_guard = _loop_guard(guard, handle_signals, loop)
    try:
        return _run_and_record(cfg, scenario, app, sink, store, guard, out_dir, scratch, keep_rows, recorder, hal,
                               seed, duration, period, progress, rt, stop_on_fault, extra_meta, on_running)
    finally:
        if own_guard:
            guard.__exit__()


def _hal_kwargs(cfg: Config, hal: str, seed: int, start_pose: Sequence[float], n: int,
                hal_kwargs: dict[str, Any] | None) -> tuple[dict[str, Any], PlantRecorder | None]:
    """The backend's constructor arguments, and the recorder of the plant's own figures: the loopback backend
    gets the world of ``cfg`` (its plant recorded for ``n`` periods at most); ``hal_kwargs`` go on top (the
    caller's own world is not recorded)."""
    kwargs: dict[str, Any] = {}
    recorder: PlantRecorder | None = None
    if hal == "loopback":
        from ...host_sim.world import make_world

        world = make_world(cfg, seed, start_pose)
        # Record what only the plant knows (slip, torque, current) for the metrics; the world steps the recorder,
        # which keeps at most as many periods as the telemetry kept in memory.
        recorder = PlantRecorder(world.plant, min(n, KEEP_TELEMETRY_MAX_ROWS), float(cfg.robot.r_m),
                                 str(cfg.plant.model))
        world.plant = recorder
        kwargs = {"world": world}
    if hal_kwargs:
        if "world" in hal_kwargs:
            recorder = None  # the caller's own world: not the one recorded
        kwargs.update(hal_kwargs)
    return kwargs, recorder


def _loop_guard(guard: StopOnSignals | None, handle_signals: bool, loop: Any) -> tuple[StopOnSignals, bool]:
    """The signal guard of the loop (the caller's, now watching ``loop``, or one of our own, entered in the main
    thread when signals are ours): ``(guard, own_guard)``."""
    own_guard = guard is None and handle_signals and threading.current_thread() is threading.main_thread()
    if guard is None:
        guard = StopOnSignals(loop)
    else:
        guard.loop = loop
        guard.phase = "running"  # "start-up sync" until the loop is RUNNING (StopOnSignals.current_phase)
    if own_guard:
        guard.__enter__()
    return guard, own_guard


def write_interrupted(out_dir: Path | None, exc: Interrupted, state: str = "INIT", **extra: Any) -> None:
    """``out_dir/metrics.json`` for a run a signal stopped before its loop ran (its phase in
    ``interrupted_phase``); nothing without ``out_dir``."""
    if out_dir is None:
        return
    import signal

    out_dir.mkdir(parents=True, exist_ok=True)
    record = interrupted_record(signal.Signals(exc.signum).name, exc.phase, state, **extra)
    (out_dir / "metrics.json").write_text(json.dumps(record, indent=2) + "\n")


def _run_and_record(cfg: Config, scenario: str, app: Any, sink: _Collector, store: TelemetrySink | None,
                    guard: StopOnSignals, out_dir: Path | None, scratch: Path | None, keep_rows: int,
                    recorder: PlantRecorder | None, hal: str, seed: int, duration: float, period: float,
                    progress: Callable[[int, int], None] | None, rt: Any, stop_on_fault: bool,
                    extra_meta: dict[str, Any] | None, on_running: Callable[[], None] | None) -> RunResult:
    """:func:`run_case`'s loop, under its guard, and its metrics; a signal in the start-up unwinds from here with
    ``metrics.json`` written (:func:`write_interrupted`)."""
    backend, loop, clock = app.hal, app.loop, app.clock
    t0 = time.perf_counter()
    early: Interrupted | None = None
    try:
        loop.run(app.n_cycles, consumer=sink, progress=progress, realtime=rt, stop_on_fault=stop_on_fault,
                 on_running=on_running)
        guard.phase = "shutdown"  # from here a signal is recorded and the outputs are written whole
    except Interrupted as exc:  # the HAL's start-up (configure, activate): no cycle ran
        early = exc
    finally:
        try:
            backend.close()
        finally:
            if store is not None:
                store.finish()  # a spool is converted and deleted on every way out
    if early is not None:
        if scratch is not None:
            shutil.rmtree(scratch, ignore_errors=True)
        write_interrupted(out_dir, early, loop.safety.state.name)
        raise early
    wall = time.perf_counter() - t0
    summary = summarize(app, guard.received, store, guard.phase_at_signal)
    tel = sink.data[: min(sink.n, keep_rows)] if sink.data is not None and sink.n <= keep_rows else None
    meta: dict[str, Any] = {
        "scenario": scenario,
        "controller": loop.law_name,
        "hal": hal,
        "seed": seed,
        "duration_s": duration,
        "period_s": period,
        # The contract's fields (final_state, fault_reason, fault_t_s, faulted, interrupted, cycles, rows, dropped).
        **{k: v for k, v in summary.as_dict().items()
           if k in ("final_state", "fault_reason", "fault_t_s", "faulted", "interrupted", "interrupted_phase",
                    "cycles", "telemetry_rows", "telemetry_dropped")},
        "fault_detail": summary.fault_detail,
        "pose_valid": summary.pose_valid,
        "fresh_fraction": summary.fresh_fraction,
        "min_fresh_fraction": summary.min_fresh_fraction,
        "degraded": summary.degraded,
        "overruns": clock.overruns,
        "events": dict(loop.counters),
        "telemetry": summary.telemetry,
        "estimator": str(cfg.estimator.method),
        "saturation": str(cfg.drive.saturation),
        "compensation": str(cfg.laws.compensation),
        # The pose the law saw: its own errors (ex, ey, epsi) are against it (tools/runs/metrics.py labels them).
        "localization": str(cfg.localization.mode),
        "plant_model": str(cfg.plant.model) if hal == "loopback" else None,
        "wall_s": wall,
        "realtime": dict(rt.report) if rt is not None else None,
        **_clock_figures(clock),
        "real_time_factor": duration / wall if wall > 0 else None,
    }
    if store is None:  # everything is in memory: the rows are the ring's
        meta["telemetry_rows"], meta["telemetry_dropped"] = loop.ring.rows_written, loop.ring.rows_dropped
    hal_stats = backend.stats()  # None: a backend without figures of its own (Hal.stats)
    if hal_stats is not None:
        meta["hal_stats"] = hal_stats
    results = meta.get("hal_stats", {}).get("results") if isinstance(meta.get("hal_stats"), dict) else None
    meta["rejected_by_reason"] = {k: v for k, v in (results or {}).items() if k != "OK"}
    meta["frames_accepted"] = int((results or {}).get("OK", 0))
    if extra_meta:
        meta.update(extra_meta)
    try:
        if tel is not None and len(tel) == loop.cycles:
            metrics = compute_metrics(tel, meta)
        else:
            assert store is not None
            metrics = metrics_from_files((store.final or store.store).files(), meta)
    finally:
        if scratch is not None:
            shutil.rmtree(scratch, ignore_errors=True)
    metrics["plant"] = plant_statistics(recorder, "the caller's own world" if hal == "loopback" else
                                        f"the plant runs behind the {hal} HAL, out of this process's sight")
    note_late_signal(metrics, guard)
    if out_dir is not None:
        (out_dir / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    final = store.final if store is not None else None
    return RunResult(metrics, tel, wall, out_dir,
                     telemetry_path=final.path if (final is not None and out_dir is not None) else None,
                     final_state=summary.final_state, fault_reason=summary.fault_reason,
                     fault_t_s=summary.fault_t_s, faulted=summary.final_state == "FAULT",
                     interrupted=metrics["interrupted"], telemetry_rows=int(metrics["telemetry_rows"]),
                     telemetry_dropped=int(metrics["telemetry_dropped"]), cycles=loop.cycles)
