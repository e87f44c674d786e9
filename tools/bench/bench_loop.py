"""Timing of one full firmware cycle on the loopback HAL without the plant, its per-part budget, and the
allocation line.

The loopback HAL steps the simulated plant inside ``wait_tick``; on the target that time belongs to the physical
robot, not to the RT processor. To time the firmware alone, :class:`ReplayHal` replays encoder counts recorded
from a closed-loop run of the same case: its tick advances the FPGA counters by the recorded deltas and does
nothing else, so the counters change exactly as in the closed loop. The firmware is deterministic, so the replayed
cycle computes the same commands as the recorded one and stays RUNNING on the path, with every branch as in a
real run. Only ``loop.step()`` is inside the timed region.
"""

from __future__ import annotations

import copy
import gc
import statistics
import time
import tracemalloc
from array import array
from typing import Any, Callable, Optional, Sequence, Tuple

from ...firmware.config import Config
from ...firmware.dead_reckoning import dead_reckon_step
from ...firmware.fpga.personality import encoder_delta
from ...firmware.fpga.registers import DEFAULT_WHEELS
from ...firmware.references import make_reference
from ...firmware.rt.clock import LockstepClock
from ...firmware.rt.loop import ControlLoop
from ...firmware.rt.telemetry import TelemetryRing
from ...firmware.safety import State
from ...firmware.saturation import saturate
from ...hal.loopback import LoopbackHal
from ...host_sim.world import make_world
from ...firmware.rt.stats import percentile
from .bench_memory import container_counts

#: The cycle's parts, in cycle order, as the budget table lists them.
PARTS: tuple[str, ...] = ("read", "estimate", "dead_reckon", "reference", "law", "saturate", "write", "log")


# -- statistics ----------------------------------------------------------------------------------------------------
def summarise_ns(samples_ns: Sequence[int]) -> dict[str, float]:
    """Median, p99, p99.9 and max [us] of per-cycle times [ns]."""
    ts = sorted(samples_ns)
    us = 1e-3
    return {
        "median_us": statistics.median(ts) * us if ts else float("nan"),
        "p99_us": percentile(ts, 99.0) * us,
        "p999_us": percentile(ts, 99.9) * us,
        "max_us": ts[-1] * us if ts else float("nan"),
        "n": len(ts),
    }


def timer_overhead_ns(samples: int = 20000) -> float:
    """Median cost [ns] of an empty timed region (two ``perf_counter_ns`` calls)."""
    clock = time.perf_counter_ns
    buf = array("q", bytes(8 * samples))
    for i in range(samples):
        t0 = clock()
        buf[i] = clock() - t0
    return float(statistics.median(buf))


# -- a HAL whose tick replays recorded encoder counts ----------------------------------------------------------------
class ReplayHal(LoopbackHal):
    """The loopback HAL with the plant replaced by a recording of its encoder counts.

    Parameters
    ----------
    cfg : Config
        As for :class:`~mwomr.hal.loopback.LoopbackHal`.
    clock : LockstepClock
        The loop clock.
    deltas : array of int
        Counts per tick, four per tick in wheel order, from :func:`record_encoder_deltas`.
    start_pose : sequence of 3 float
        The reference's start pose (the plant is built there but never stepped).
    """

    name = "loopback-replay"
    #: The plant does not run, so there is no ground truth to read; as on the target, the cycle skips it.
    has_truth = False

    def __init__(self, cfg: Config, clock: Any, deltas: Sequence[int], start_pose: Sequence[float]) -> None:
        super().__init__(cfg, clock, world=make_world(cfg, 0, start_pose))
        self._deltas = deltas
        self._pos = 0

    @property
    def ticks_left(self) -> int:
        return (len(self._deltas) - self._pos) // 4

    def _wait_tick(self) -> float:
        f = self.fpga
        d, j = self._deltas, self._pos
        if j + 4 <= len(d):
            # Past the end of the recording the wheels simply stop; the benchmarks never run that far.
            f.advance_encoder(0, d[j])
            f.advance_encoder(1, d[j + 1])
            f.advance_encoder(2, d[j + 2])
            f.advance_encoder(3, d[j + 3])
            self._pos = j + 4
        f.timer_elapse(self._period_us)
        if f.irq_pending:
            f.acknowledge_irq()
            f.write("IRQTIMERSETTIME", 1)
        return self.clock.wait_next()


def _loopback_loop(cfg: Config, scenario: str, law: str, seed: int,
                   ring_rows: int = 256) -> tuple[ControlLoop, LoopbackHal]:
    ref = make_reference(scenario, cfg)
    hal = LoopbackHal(cfg, LockstepClock(float(cfg.loop.period_s)), world=make_world(cfg, seed, ref.start_pose))
    return ControlLoop(cfg, hal, ref, law=law, ring=TelemetryRing(ring_rows)), hal


def _close_hal(loop: ControlLoop) -> None:
    """Close the loop's HAL: every loop here runs on a :class:`LoopbackHal` (the loop itself sees a ``HalLike``)."""
    hal = loop.hal
    assert isinstance(hal, LoopbackHal), type(hal)
    hal.close()


def _drain_nothing(row: Sequence[float]) -> None:
    pass


def record_encoder_deltas(cfg: Config, n_ticks: int, scenario: str = "circle", law: str = "ntsm",
                          seed: int = 0) -> array[int]:
    """Run the closed loop with the plant for ``n_ticks`` ticks and record the counts of every tick.

    Returns
    -------
    array('q')
        ``4 * n_ticks`` signed counts, tick-major, wheel order.
    """
    loop, hal = _loopback_loop(cfg, scenario, law, seed)
    cntr = [c.counter for c in DEFAULT_WHEELS]
    rd = hal.fpga.read
    out = array("q", bytes(8 * 4 * n_ticks))
    before = [0, 0, 0, 0]
    loop.start()
    try:
        for k in range(n_ticks):
            loop.step()
            if k % 128 == 127:
                loop.ring.drain(_drain_nothing)
            for i in range(4):
                before[i] = rd(cntr[i])
            hal.wait_tick()
            for i in range(4):
                out[4 * k + i] = encoder_delta(rd(cntr[i]), before[i])
    finally:
        loop.finish()
        hal.close()
    return out


def replay_loop(cfg: Config, deltas: Sequence[int], scenario: str = "circle", law: str = "ntsm",
                ring_rows: int = 256) -> ControlLoop:
    """A loop on a :class:`ReplayHal`, started (RUNNING) and ready for its first ``step``."""
    ref = make_reference(scenario, cfg)
    hal = ReplayHal(cfg, LockstepClock(float(cfg.loop.period_s)), deltas, ref.start_pose)
    loop = ControlLoop(cfg, hal, ref, law=law, ring=TelemetryRing(ring_rows))
    loop.start()
    return loop


# -- (b) the full cycle ----------------------------------------------------------------------------------------------
def bench_cycle(cfg: Config, deltas: Sequence[int], passes: int, warmup: int = 1000,
                law: str = "ntsm", scenario: str = "circle") -> dict[str, Any]:
    """Time ``loop.step()`` on the replayed closed loop, ``passes`` times over the recording.

    Each pass starts a fresh loop and skips its first ``warmup`` cycles. The collector is off while timing,
    as it is while RUNNING with the real-time settings (the cycle allocates nothing, so it would not run anyway).

    Returns
    -------
    dict
        ``median_us``, ``p99_us``, ``p999_us``, ``max_us``, ``n`` (timer overhead included, as in a real cycle
        measurement), ``timer_overhead_ns``, and the loop's final ``state`` and ``exceptions``.
    """
    n_ticks = len(deltas) // 4
    per_pass = n_ticks - 1 - warmup
    if per_pass < 1:
        raise ValueError(f"a recording of {n_ticks} ticks is too short for a warm-up of {warmup} cycles")
    samples = array("q", bytes(8 * per_pass * passes))
    clock = time.perf_counter_ns
    states: list[str] = []
    exceptions = 0
    was_enabled = gc.isenabled()
    gc.collect()
    gc.disable()
    try:
        j = 0
        for _ in range(passes):
            loop = replay_loop(cfg, deltas, scenario, law)
            step, tick, ring = loop.step, loop.hal.wait_tick, loop.ring
            for k in range(warmup):
                step()
                if k % 128 == 127:
                    ring.drain(_drain_nothing)
                tick()
            for k in range(per_pass):
                t0 = clock()
                step()
                t1 = clock()
                samples[j] = t1 - t0
                j += 1
                if k % 128 == 127:
                    ring.drain(_drain_nothing)
                tick()
            states.append(loop.safety.state.name)
            exceptions += loop.counters["exceptions"]
            loop.finish()
            _close_hal(loop)
    finally:
        if was_enabled:
            gc.enable()
    res: dict[str, Any] = summarise_ns(samples)
    res["timer_overhead_ns"] = timer_overhead_ns()
    res["states"] = sorted(set(states))
    res["exceptions"] = exceptions
    return res


# -- the per-part budget -----------------------------------------------------------------------------------------------
PartCall = Tuple[Callable[[], object], Optional[Callable[[], None]]]


def _part_calls(loop: ControlLoop) -> tuple[dict[str, PartCall], TelemetryRing]:
    """Each part of the cycle as a call on the loop's current state, with an untimed reset where the call
    would otherwise change what the next call sees. Scratch outputs keep the loop's own state intact; ``log``
    writes into the one-row ring returned alongside, which the caller swaps in for the loop's own."""
    est = copy.deepcopy(loop.estimator)
    speed_out = [0.0] * 4
    pose0 = list(loop.pose)
    pose = list(pose0)
    ref_out = [0.0] * len(loop.ref)
    law_out = [0.0] * len(loop.out)
    duties = [0.0] * 4
    t = loop.k * loop.T
    T, r, ab = loop.T, loop.r, loop.ab
    full, scale = loop.full_duty_V, loop.scale
    law, gains, reference = loop.law, loop.gains, loop.reference
    log_ring = TelemetryRing(1)

    def reset_pose() -> None:
        pose[0], pose[1], pose[2] = pose0[0], pose0[1], pose0[2]

    def reset_ring() -> None:
        log_ring.tail = log_ring.head

    def log() -> None:
        loop.log(t)

    calls: dict[str, PartCall] = {
        "read": (loop.read, None),
        "estimate": (lambda: est.update(loop.counts, loop.applied, speed_out), None),
        "dead_reckon": (lambda: dead_reckon_step(pose, loop.prev_speed, loop.speed, T, r, ab), reset_pose),
        "reference": (lambda: reference.evaluate(t, ref_out), None),
        "law": (lambda: law(loop.pose, loop.speed, loop.ref, gains, law_out), None),
        "saturate": (lambda: saturate(loop.out, full, scale, duties), None),
        "write": (loop.write, None),
        "log": (log, reset_ring),
    }
    return calls, log_ring


def bench_parts(cfg: Config, deltas: Sequence[int], snapshots: int, calls_per_snapshot: int,
                warmup: int = 1000, law: str = "ntsm", scenario: str = "circle") -> dict[str, Any]:
    """Time each part of the cycle in isolation, on states of the replayed run.

    The run is paused at ``snapshots`` evenly spaced cycles after warm-up; at each pause every part is called
    ``calls_per_snapshot`` times, the parts interleaved call by call so that machine load affects all alike.
    Each call is timed on its own and the timer's own cost is subtracted.

    Returns
    -------
    dict
        Per part ``median_us`` and ``p99_us``; ``sum_median_us``; ``cycle_median_us``, the median of the whole
        cycles run between the pauses; ``rest_us``, their difference (the safety checks, the calls between the
        parts, and what running the parts in sequence costs over running each on its own).
    """
    loop = replay_loop(cfg, deltas, scenario, law)
    n_ticks = len(deltas) // 4
    span = n_ticks - 1 - warmup
    if span < snapshots:
        raise ValueError(f"a recording of {n_ticks} ticks is too short for {snapshots} snapshots")
    every = span // snapshots
    times = {p: array("q", bytes(8 * snapshots * calls_per_snapshot)) for p in PARTS}
    # The cycles between the pauses are timed too: a cycle median from the same minutes as the parts, so that
    # "rest" (cycle - sum of parts) does not mix two states of a machine whose speed drifts.
    cycle_ns = array("q", bytes(8 * (snapshots * every)))
    n_cycle = 0
    clock = time.perf_counter_ns
    overhead = timer_overhead_ns()
    was_enabled = gc.isenabled()
    gc.collect()
    gc.disable()
    j = 0
    try:
        for k in range(warmup + snapshots * every):
            t0 = clock()
            loop.step()
            t1 = clock()
            if k >= warmup:
                cycle_ns[n_cycle] = t1 - t0
                n_cycle += 1
            if k % 128 == 127:
                loop.ring.drain(_drain_nothing)
            if k >= warmup and (k - warmup) % every == every - 1:
                calls, log_ring = _part_calls(loop)
                own_ring = loop.ring
                loop.ring = log_ring
                try:
                    seq = [(times[p], calls[p][0], calls[p][1]) for p in PARTS]
                    for _ in range(calls_per_snapshot):
                        for buf, fn, reset in seq:
                            if reset is not None:
                                reset()
                            t0 = clock()
                            fn()
                            t1 = clock()
                            buf[j] = t1 - t0
                        j += 1
                finally:
                    loop.ring = own_ring
            loop.hal.wait_tick()
    finally:
        if was_enabled:
            gc.enable()
        loop.finish()
        _close_hal(loop)
    res: dict[str, Any] = {}
    for p in PARTS:
        ts = sorted(times[p][:j])
        res[p] = {"median_us": max(0.0, (statistics.median(ts) - overhead) * 1e-3),
                  "p99_us": max(0.0, (percentile(ts, 99.0) - overhead) * 1e-3)}
    res["sum_median_us"] = sum(res[p]["median_us"] for p in PARTS)
    res["cycle_median_us"] = (statistics.median(cycle_ns[:n_cycle]) - overhead) * 1e-3
    res["rest_us"] = res["cycle_median_us"] - res["sum_median_us"]
    res["timer_overhead_ns"] = overhead
    res["n_per_part"] = j
    return res


# -- allocation line ---------------------------------------------------------------------------------------------------
_TRACKED_TYPES = ("list", "dict", "array", "tuple")


def bench_allocation(cfg: Config, deltas: Sequence[int], cycles: int = 10000, warmup: int = 3000,
                     law: str = "ntsm", scenario: str = "circle") -> dict[str, Any]:
    """Net traced bytes (files under firmware/ and hal/) and net gc-tracked objects over ``cycles`` cycles.

    The method of the allocation test in ``tests/firmware/test_loop.py``, on the replayed loop (the firmware cycle and
    the FPGA register model; the plant's own garbage would only blur the object count): warmed up under
    tracemalloc, which sees only what is allocated after it starts, so that every value the loop holds has
    been replaced once and is traced, then measured. Telemetry is drained every 128 cycles, as by the consumer.

    The traced figure is a few dozen bytes either side of zero, not exactly zero, and does not grow with the
    cycle count: the loop's state values are int and float objects replaced every cycle, an int's size depends
    on its magnitude (28 B below 2**30, 32 B above; none below 257, CPython's small-int cache), and CPython keeps
    freed floats on a free list for reuse, so a trace can outlive its value and be reused by another line.
    """
    if len(deltas) // 4 < warmup + cycles + 1:
        raise ValueError(f"a recording of {len(deltas) // 4} ticks is too short for {warmup} + {cycles} cycles")
    loop = replay_loop(cfg, deltas, scenario, law)

    def run(n: int) -> None:
        for k in range(n):
            loop.step()
            if k % 128 == 127:
                loop.ring.drain(_drain_nothing)
            loop.hal.wait_tick()

    filters = [tracemalloc.Filter(True, "*/firmware/*"), tracemalloc.Filter(True, "*/hal/*")]

    def traced() -> int:
        snap = tracemalloc.take_snapshot().filter_traces(filters)
        return sum(s.size for s in snap.statistics("filename"))

    was_tracing = tracemalloc.is_tracing()
    if not was_tracing:
        tracemalloc.start(1)
    try:
        run(warmup)
        m0 = traced()
        # Count right around the measured cycles, so that the measurement's own objects are not counted.
        gc.collect()
        kinds0 = container_counts(_TRACKED_TYPES)
        objs0 = len(gc.get_objects())
        run(cycles)
        gc.collect()
        objs1 = len(gc.get_objects())
        kinds1 = container_counts(_TRACKED_TYPES)
        m1 = traced()
    finally:
        if not was_tracing:
            tracemalloc.stop()
    state = loop.safety.state
    loop.finish()
    _close_hal(loop)
    return {
        "cycles": cycles,
        "net_traced_bytes": m1 - m0,
        "net_gc_objects": objs1 - objs0,
        "net_containers": {k: kinds1[k] - kinds0[k] for k in _TRACKED_TYPES},
        "state": state.name,
        "running": state is State.RUNNING,
    }
