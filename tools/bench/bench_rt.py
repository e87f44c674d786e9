"""Real-time figures: the loop at a fixed rate on the wall clock with the real-time settings, the two sleep
strategies side by side, the machine's own noise floor, the simulation's real-time factor, and the place of the
host-in-the-loop round trip.

The real-time loop is the closed loop of Case 2 on the loopback HAL: the firmware cycle, then the plant's step
(the stand-in for the physical robot, about as long as the cycle), then the wait for the next absolute deadline.
Lateness is how long after its deadline the loop's thread woke; an overrun is a deadline that had already passed
when the loop came to wait for it (the clock then skips to the next one).
"""

from __future__ import annotations

import statistics
import sys
import time
from array import array
from typing import Any, Sequence

from ...firmware.config import Config
from ...firmware.references import make_reference
from ...firmware.rt.loop import ControlLoop
from ...firmware.rt.realtime import SLEEP_STRATEGIES, RealtimeSettings
from ...firmware.safety import State
from ...hal import BACKENDS, make_hal
from ...host_sim.world import make_world
from ...firmware.rt.stats import percentile


class TimedLoop(ControlLoop):
    """A :class:`ControlLoop` that also records how long each ``step`` took [ns], into a preallocated array."""

    def __init__(self, *args: Any, capacity: int, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.exec_ns = array("q", bytes(8 * capacity))
        self.n_exec = 0
        self.fault_cycle = -1  # the first cycle that ended in FAULT

    def step(self) -> None:
        clock = time.perf_counter_ns
        t0 = clock()
        ControlLoop.step(self)
        dt = clock() - t0
        n = self.n_exec
        if n < len(self.exec_ns):
            self.exec_ns[n] = dt
            self.n_exec = n + 1
        if self.fault_cycle < 0 and self.safety.state is State.FAULT:
            self.fault_cycle = self.k - 1


def _sink(row: Sequence[float]) -> None:
    pass


def _us_stats(samples_ns: Sequence[int]) -> dict[str, float]:
    ts = sorted(samples_ns)
    return {
        "p50_us": percentile(ts, 50.0) * 1e-3,
        "p99_us": percentile(ts, 99.0) * 1e-3,
        "p999_us": percentile(ts, 99.9) * 1e-3,
        "max_us": (ts[-1] * 1e-3) if ts else float("nan"),
        "n": len(ts),
    }


def _one_run(cfg: Config, rate_hz: float, n_cycles: int, settings: RealtimeSettings, sleep: str,
             seed: int = 0) -> tuple[TimedLoop, Any, float]:
    period = 1.0 / rate_hz
    cfg_r = cfg.replace({"loop": {"period_s": period}})
    clock = settings.make_clock(period, lateness_capacity=n_cycles + 16, sleep=sleep)
    ref = make_reference("circle", cfg_r)
    hal = make_hal("loopback", cfg_r, clock, world=make_world(cfg_r, seed, ref.start_pose))
    loop = TimedLoop(cfg_r, hal, ref, law="ntsm", capacity=n_cycles)
    cpu0 = time.thread_time()
    w0 = time.perf_counter()
    try:
        loop.run(n_cycles, consumer=_sink, realtime=settings)
    finally:
        hal.close()
    cpu_share = (time.thread_time() - cpu0) / max(1e-9, time.perf_counter() - w0)
    return loop, clock, cpu_share


def bench_realtime_loop(cfg: Config, rate_hz: float, duration_s: float, settings: RealtimeSettings,
                        sleep: str | None = None, warmup_s: float = 0.5) -> dict[str, Any]:
    """Run the closed loop at ``rate_hz`` for ``duration_s`` on the wall clock, with ``settings`` entered.

    The first ``warmup_s`` of lateness and execution samples are left out of the percentiles (overruns are
    counted over the whole run).

    Returns
    -------
    dict
        ``lateness`` and ``cycle_exec`` percentiles [us], ``overruns``, ``cycles``, the CPU share of the loop's
        thread, the final safety state and what the real-time settings did.
    """
    how = settings.sleep if sleep is None else sleep
    n = max(1, int(round(duration_s * rate_hz)))
    warm = min(n // 2, int(round(warmup_s * rate_hz)))
    import tempfile
    from pathlib import Path

    from ..runs.stall_probe import StallProbe, attribute_faults, public

    # cyclictest beside the loop, at its priority: the host's stalls measured independently of the loop's clock.
    with tempfile.TemporaryDirectory(prefix="mwomr-bench-probe-") as scratch:
        probe = StallProbe.start(Path(scratch), int(cfg.realtime.priority), spike_us=int(1e6 / rate_hz),
                                 run_s=n / rate_hz)  # bounds an orphan's life (a SIGKILLed bench)
        try:
            loop, clock, cpu_share = _one_run(cfg, rate_hz, n, settings, how)
        finally:
            probe_res = probe.stop()
    n_late = min(clock.n_lateness, len(clock.lateness_ns))
    fault_at = loop.fault_cycle / rate_hz if loop.fault_cycle >= 0 else None
    reason = loop.safety.reason.name
    ride = float(cfg.safety.overrun_ride_through_ms if reason == "OVERRUN" else cfg.safety.stale_ride_through_ms)
    stall = public(probe_res)
    stall["files"] = []  # the probe's files went with the scratch folder
    stall["fault"] = attribute_faults(probe_res, None if fault_at is None else clock.t0_ns * 1e-9 + fault_at,
                                      reason, ride)
    return {
        "stall_probe": stall,
        "loop_max_lateness_us": max(clock.lateness_ns[warm:n_late], default=0) * 1e-3,
        "rate_hz": rate_hz,
        "period_us": 1e6 / rate_hz,
        "duration_s": n / rate_hz,
        "sleep": how,
        "cycles": loop.cycles,
        "overruns": clock.overruns,
        "lateness": _us_stats(clock.lateness_ns[warm:n_late]),
        "cycle_exec": _us_stats(loop.exec_ns[warm:loop.n_exec]),
        "cpu_share": cpu_share,
        "final_state": loop.safety.state.name,
        "fault_reason": loop.safety.reason.name,
        # In FAULT the cycle still estimates and evaluates the law (it only writes zeros): the timing holds.
        "fault_at_s": loop.fault_cycle / rate_hz if loop.fault_cycle >= 0 else None,
        "exceptions": loop.counters["exceptions"],
        "sleep_errors": getattr(clock, "sleep_errors", 0),
        "safe_point_collections": settings.safe_point_collections,
        "realtime": dict(settings.report),
    }


def compare_sleep(cfg: Config, rate_hz: float, total_s: float, settings: RealtimeSettings,
                  chunk_s: float = 1.0) -> dict[str, Any]:
    """Both sleep strategies in one run: alternating chunks of ``chunk_s``, ``total_s`` in all, so that the
    machine's load falls on both alike. Returns each strategy's lateness and overruns and the ratios
    nanosleep / sleep_spin of its percentiles."""
    per = max(1, int(round(chunk_s * rate_hz)))
    chunks = max(2, int(round(total_s / chunk_s)))
    warm = min(per // 4, int(round(0.05 * rate_hz)))
    late: dict[str, list[int]] = {s: [] for s in SLEEP_STRATEGIES}
    overruns = dict.fromkeys(SLEEP_STRATEGIES, 0)
    cpu: dict[str, list[float]] = {s: [] for s in SLEEP_STRATEGIES}
    for c in range(chunks):
        how = SLEEP_STRATEGIES[c % 2]
        settings.safe_point_collections = 0
        loop, clock, cpu_share = _one_run(cfg, rate_hz, per, settings, how, seed=c)
        n_late = min(clock.n_lateness, len(clock.lateness_ns))
        late[how].extend(clock.lateness_ns[warm:n_late])
        overruns[how] += clock.overruns
        cpu[how].append(cpu_share)
    res: dict[str, Any] = {"rate_hz": rate_hz, "chunk_s": per / rate_hz, "chunks": chunks}
    for how in SLEEP_STRATEGIES:
        res[how] = {"lateness": _us_stats(late[how]), "overruns": overruns[how],
                    "cpu_share": statistics.median(cpu[how]) if cpu[how] else float("nan")}
    a, b = res["nanosleep"]["lateness"], res["sleep_spin"]["lateness"]
    res["ratio_nanosleep_over_sleep_spin"] = {
        k: (a[k] / b[k] if b[k] > 0 else float("inf")) for k in ("p50_us", "p99_us", "p999_us", "max_us")
    }
    # The better strategy is the one with the lower tail: p99, then p99.9, then the CPU it burns.
    res["better_p99"] = min(SLEEP_STRATEGIES, key=lambda s: (res[s]["lateness"]["p99_us"],
                                                          res[s]["lateness"]["p999_us"], res[s]["cpu_share"]))
    return res


def noise_floor(duration_s: float, settings: RealtimeSettings, threshold_us: float = 20.0,
                window_ms: float = 8.0, rest_ms: float = 2.0) -> dict[str, Any]:
    """The machine's own interruptions, as a spin loop that does nothing else sees them (as hwlatdetect):
    every gap between two consecutive clock reads longer than ``threshold_us``, with ``settings`` entered.

    The spin runs in windows of ``window_ms`` with ``rest_ms`` of sleep between them, uncounted: a real-time
    thread that never sleeps is throttled by the kernel (``sched_rt_runtime_us``, 95 % by default) for 50 ms of
    every second, which would be counted as the machine's when it is the benchmark's own doing.
    """
    clock = time.perf_counter_ns
    gaps = array("q", bytes(8 * 200_000))
    n = 0
    thr = int(threshold_us * 1e3)
    win = int(window_ms * 1e6)
    spun_ns = 0
    settings.enter()
    try:
        t_end = clock() + int(duration_s * 1e9)
        while clock() < t_end:
            prev = start = clock()
            w_end = start + win
            while prev < w_end:
                now = clock()
                g = now - prev
                if g > thr and n < len(gaps):
                    gaps[n] = g
                    n += 1
                prev = now
            spun_ns += prev - start
            time.sleep(rest_ms * 1e-3)
    finally:
        settings.exit()
    gs = sorted(gaps[:n])
    duration_s = spun_ns * 1e-9  # the rates below are per second of spinning
    return {
        "duration_s": duration_s,
        "threshold_us": threshold_us,
        "gaps_per_s": n / duration_s,
        "gaps_over_50us_per_s": sum(1 for g in gs if g > 50_000) / duration_s,
        "gaps_over_1ms_per_s": sum(1 for g in gs if g > 1_000_000) / duration_s,
        "median_gap_us": statistics.median(gs) * 1e-3 if gs else 0.0,
        "max_gap_us": gs[-1] * 1e-3 if gs else 0.0,
        "lost_fraction": sum(gs) * 1e-9 / duration_s,
    }


def control_chunk(target_ns: float, samples: int) -> dict[str, float]:
    """A fixed piece of busy work calibrated to last ``target_ns``, timed ``samples`` times back to back.

    The control experiment for the cycle's tail: the work never changes, so whatever spread its times show is
    the machine's, not the code's.
    """
    clock = time.perf_counter_ns

    def work(n: int) -> None:
        x = 0.0
        for _ in range(n):
            x += 1.0

    def fastest(n: int) -> int:
        # The fastest of a few runs: one preemption during calibration must not skew the size of the work.
        best = 1 << 62
        for _ in range(7):
            t0 = clock()
            work(n)
            best = min(best, clock() - t0)
        return best

    n = 64
    while True:
        dt = fastest(n)
        if dt >= target_ns / 4 or n > 1 << 24:
            break
        n *= 2
    n = max(1, int(n * target_ns / max(1, dt)))
    # The fastest run sits below the median: scale once more to put the median on the target.
    med = statistics.median(_times(work, n, 201))
    n = max(1, int(n * target_ns / max(1.0, med)))
    buf = array("q", bytes(8 * samples))
    for i in range(samples):
        t0 = clock()
        work(n)
        buf[i] = clock() - t0
    ts = sorted(buf)
    return {"median_us": statistics.median(ts) * 1e-3, "p99_us": percentile(ts, 99.0) * 1e-3,
            "p999_us": percentile(ts, 99.9) * 1e-3, "max_us": ts[-1] * 1e-3, "n": samples}


def _times(fn: Any, n: int, samples: int) -> list[int]:
    clock = time.perf_counter_ns
    out = []
    for _ in range(samples):
        t0 = clock()
        fn(n)
        out.append(clock() - t0)
    return out


def bench_rtf(cfg: Config, runs: int, duration_s: float | None) -> dict[str, Any]:
    """Case 2's closed-loop simulation in lockstep (no wall-clock pacing): simulated seconds per wall second,
    the median of ``runs`` runs (the whole case when ``duration_s`` is None)."""
    from ..runs.runner import run_case

    rtfs = []
    sim_s = 0.0
    for i in range(runs):
        r = run_case(cfg, "circle", "ntsm", seed=i, duration_s=duration_s)
        rtfs.append(float(r.metrics.get("real_time_factor") or r.metrics["duration_s"] / r.wall_s))
        sim_s = float(r.metrics["duration_s"])
    return {"median": statistics.median(rtfs), "runs": [round(x, 2) for x in rtfs], "simulated_s": sim_s}


def bench_hil(cfg: Any, duration_s: float) -> dict[str, Any]:
    """(e) The host-in-the-loop round trip: the firmware and the driver-node process in real time over
    udp_multicast (hop limit 0), through ``tools/bench/bench_hil.py``. Reports why where no bus can be had."""
    if "can" not in BACKENDS:
        return {"available": False, "reason": "no bus backend: the 'can' HAL backend is not registered"}
    try:
        from .bench_hil import bench_hil as run_hil_bench

        res = run_hil_bench(cfg, duration_s=duration_s)
    except Exception as exc:  # noqa: BLE001 - a benchmark section reports, it does not crash the suite
        return {"available": False, "reason": f"{type(exc).__name__}: {exc}"}
    res["available"] = True
    return res


def log_stderr(msg: str) -> None:
    """Progress for the long phases, on stderr so that ``--json`` output stays clean."""
    print(f"mwomr bench: {msg}", file=sys.stderr, flush=True)

