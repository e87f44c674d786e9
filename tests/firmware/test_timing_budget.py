"""The timing budget under hypothesis: for generated states, the extremes of the law property tests included, one
cycle stays inside a generous bound, takes no slow path (no exception raised and caught, no subnormal numbers),
and builds nothing. Then the real-time settings: each step degrades with a reason, and everything is restored.

The bound is 10 x the median cycle measured in this process on ordinary states, never a fixed figure, and each
figure is the median of a small batch, re-measured once (with a fresh ordinary median) before a failure is
declared, so that a noisy machine does not fail the test and a real slow path still does.
"""

from __future__ import annotations

import gc
import math
import os
import statistics
import sys
import time

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mwomr.firmware.estimation import WheelSpeedEstimator
from mwomr.firmware.fpga.registers import DEFAULT_WHEELS
from mwomr.firmware.laws import OUT_ED
from mwomr.firmware.references import make_reference
from mwomr.firmware.rt import realtime as rt
from mwomr.firmware.rt.clock import LockstepClock
from mwomr.firmware.rt.loop import ControlLoop
from mwomr.firmware.rt.telemetry import TelemetryRing
from mwomr.firmware.safety import State
from mwomr.hal import make_hal
from mwomr.host_sim.world import make_world
from mwomr.tools.runs.config import load_full_config

CFG = load_full_config(None)
TINY = sys.float_info.min  # the smallest normal double; anything nonzero below it is subnormal
U32 = 1 << 32
BOUND_FACTOR = 10.0
BATCH = 5  # cycles per timed sample
CNTR = [w.counter for w in DEFAULT_WHEELS]


class FixedReference:
    """A reference that writes whatever values the test put in it."""

    duration_s = 1.0
    start_pose = (0.0, 0.0, 0.0)

    def __init__(self) -> None:
        self.values = [0.0] * 9

    def evaluate(self, t: float, out: list[float]) -> None:
        v = self.values
        for i in range(9):
            out[i] = v[i]


def _loopback_loop(reference) -> ControlLoop:
    hal = make_hal("loopback", CFG, LockstepClock(CFG.loop.period_s), world=make_world(CFG, 5, reference.start_pose))
    return ControlLoop(CFG, hal, reference, law="ntsm", ring=TelemetryRing(512))


def _drain(loop: ControlLoop) -> None:
    loop.ring.tail = loop.ring.head  # the rows are not needed: free them without copying


class Ordinary:
    """Case 2 running normally, the plant stepped outside the timed region: the reference figure."""

    def __init__(self) -> None:
        self.loop = _loopback_loop(make_reference("circle", CFG))
        self.loop.start()
        self.cycles(300)  # past the start transient and the interpreter's warm-up

    def cycles(self, n: int, times: list[int] | None = None) -> None:
        loop, clock = self.loop, time.perf_counter_ns
        for _ in range(n):
            t0 = clock()
            loop.step()
            t1 = clock()
            if times is not None:
                times.append(t1 - t0)
            _drain(loop)
            loop.hal.wait_tick()

    def median_ns(self, n: int) -> float:
        times: list[int] = []
        self.cycles(n, times)
        assert self.loop.safety.state is State.RUNNING
        return statistics.median(times)


@pytest.fixture(scope="module")
def ordinary() -> Ordinary:
    return Ordinary()


@pytest.fixture
def collector_off():
    was = gc.isenabled()
    gc.disable()
    yield
    if was:
        gc.enable()


# -- the generated states: the law property tests' extremes, plus the counter wrap and huge wheel speeds -----------
def _mag(hi: float) -> st.SearchStrategy[float]:
    # Zero, or at least 1e-6 in magnitude: a tiny input may legitimately give a tiny (even subnormal) output,
    # so any subnormal found after the cycle was made by the cycle itself.
    return st.one_of(st.just(0.0), st.floats(1e-6, hi), st.floats(-hi, -1e-6))


errs = st.one_of(_mag(1e3), st.sampled_from([1e3, -1e3]))
yaws = st.one_of(_mag(1e6), st.sampled_from([math.pi, -math.pi, 1e5 * math.pi, -1e5 * math.pi]))
refvel = _mag(5.0)
refacc = _mag(20.0)
wheel = st.one_of(_mag(300.0), _mag(1e9), st.sampled_from([1e5, -1e5, 1e9, -1e9]))
counter = st.one_of(st.integers(0, U32 - 1), st.integers(U32 - 64, U32 - 1), st.integers(0, 63))
delta = st.one_of(st.just(0), st.integers(-64, 64), st.integers(-(1 << 31), (1 << 31) - 1))
total = st.one_of(st.integers(-(1 << 31), 1 << 31), st.just(0))

state = st.fixed_dictionaries({
    "pose": st.tuples(errs, errs, yaws),
    "ref": st.tuples(errs, errs, yaws, refvel, refvel, refvel, refacc, refacc, refacc),
    "still": st.booleans(),  # wheels exactly at rest: with a zero reference rate, e_dot = 0 exactly
    "zero_rate_axes": st.integers(0, 7),
    "omega": st.tuples(wheel, wheel, wheel, wheel),
    "beta": st.tuples(_mag(1e4), _mag(1e4), _mag(1e4), _mag(1e4)),
    "raw": st.tuples(counter, counter, counter, counter),
    "delta": st.tuples(delta, delta, delta, delta),
    "total": st.tuples(total, total, total, total),
    "k": st.one_of(st.integers(0, 10**6), st.just(10**9)),
})


def _poke(loop: ControlLoop, s: dict) -> None:
    """Put the generated state into the loop, as if the previous cycle had left it there."""
    safety = loop.safety
    if safety.state is not State.RUNNING:  # each cycle starts RUNNING, so the fault checks run every time
        safety.reset()
        safety.arm()
        safety.start()
    p = loop.pose
    p[0], p[1], p[2] = s["pose"]
    vals = loop.reference.values
    for i in range(9):
        vals[i] = s["ref"][i]
    mask = s["zero_rate_axes"]
    for i in range(3):
        if mask >> i & 1:
            vals[3 + i] = 0.0
    est, fpga = loop.estimator, loop.hal.fpga
    k = est.rad_per_count
    for i in range(4):
        est.raw[i] = s["raw"][i]
        est.total[i] = s["total"][i]
        if s["still"]:
            # The observer at rest on its measurement: its prediction error is exactly zero.
            est.theta[i] = (est.total[i] + 0.5) * k
            est.omega[i] = est.beta[i] = 0.0
            loop.applied[i] = 0.0
            d = 0
        else:
            est.omega[i] = s["omega"][i]
            est.beta[i] = s["beta"][i]
            d = s["delta"][i]
        loop.speed[i] = loop.prev_speed[i] = est.omega[i]
        fpga.write(CNTR[i], (s["raw"][i] + d) % U32)
    loop.k = s["k"]


def _subnormals(loop: ControlLoop) -> list[tuple[str, int, float]]:
    est = loop.estimator
    found = []
    for name, values in (("out", loop.out), ("duties", loop.duties), ("speed", loop.speed),
                         ("pose", loop.pose), ("applied", loop.applied), ("ref", loop.ref),
                         ("theta", est.theta), ("omega", est.omega), ("beta", est.beta)):
        for i, x in enumerate(values):
            if x != 0.0 and abs(x) < TINY:
                found.append((name, i, x))
    return found


@pytest.fixture(scope="module")
def extreme() -> ControlLoop:
    loop = _loopback_loop(FixedReference())
    loop.start()
    return loop


def _timed_batch(loop: ControlLoop, s: dict, times: list[int]) -> None:
    clock = time.perf_counter_ns
    for j in range(BATCH):
        _poke(loop, s)
        t0 = clock()
        loop.step()
        times[j] = clock() - t0
        _drain(loop)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(s=state)
def test_any_state_one_cycle_within_ten_times_the_ordinary_median(ordinary, extreme, collector_off, s):
    loop = extreme
    base_ns = getattr(ordinary, "base_ns", None)
    if base_ns is None:
        base_ns = ordinary.base_ns = ordinary.median_ns(400)
    times = [0] * BATCH
    _timed_batch(loop, s, times)  # discarded: the first pass over a new path warms the interpreter's caches
    gc.collect(0)
    young = len(gc.get_objects(0))
    _timed_batch(loop, s, times)
    grown = len(gc.get_objects(0)) - young
    med = statistics.median(times)
    if med > BOUND_FACTOR * base_ns:
        # One retry, against a fresh ordinary median: a burst of machine load is not a slow path.
        base_ns = ordinary.base_ns = ordinary.median_ns(100)
        _timed_batch(loop, s, times)
        med = statistics.median(times)
    assert loop.counters["exceptions"] == 0, repr(loop.last_exception)
    assert grown == 0, f"{grown} gc-tracked objects built by {BATCH} cycles"
    assert not _subnormals(loop), _subnormals(loop)
    assert med <= BOUND_FACTOR * base_ns, (
        f"cycle median {med / 1e3:.1f} us > {BOUND_FACTOR:g} x ordinary median {base_ns / 1e3:.1f} us")
    if s["still"]:
        for i in range(3):
            if s["zero_rate_axes"] >> i & 1:
                assert loop.out[OUT_ED + i] == 0.0


def test_a_long_rest_settles_without_subnormals():
    """The observer at rest after motion: its error decays, but it settles on the rounding of its own
    arithmetic (about 1e-13 rad/s) instead of decaying through the subnormals to zero. (Checked for
    3,000,000 cycles once; 20,000 here.)"""
    est = WheelSpeedEstimator(CFG)
    counts = [U32 - 500, 7, 123456, U32 - 1]
    est.reset(counts)
    out = [0.0] * 4
    torque = [0.0] * 4
    for _ in range(300):
        for i in range(4):
            counts[i] = (counts[i] + 9) % U32
        est.update(counts, torque, out)
    for _ in range(20000):
        est.update(counts, torque, out)
        for x in (*est.theta, *est.omega, *est.beta):
            assert not (x != 0.0 and abs(x) < TINY), x
    assert all(abs(w) < 1e-9 for w in out)


# -- the real-time settings ----------------------------------------------------------------------------------------
def test_params_declare_the_realtime_section_with_safe_defaults():
    s = rt.RealtimeSettings.from_config(CFG)
    assert s.strict is False  # degrade, never refuse to run, by default
    assert s.cpu == -1  # no machine-specific CPU number by default
    assert s.gc_mode == "safe_points" and s.sleep in rt.SLEEP_STRATEGIES


def test_all_steps_off_changes_nothing():
    s = rt.RealtimeSettings()
    gc_was = gc.isenabled()
    report = s.enter()
    assert gc.isenabled() == gc_was and gc.get_freeze_count() == 0
    s.exit()
    assert set(report.values()) == {"off"}


@pytest.mark.parametrize("mode", ["disabled", "safe_points", "frozen"])
def test_gc_is_frozen_and_off_while_running_and_restored(mode):
    s = rt.RealtimeSettings(gc_mode=mode)
    assert gc.isenabled()
    s.enter()
    try:
        assert gc.get_freeze_count() > 0
        assert gc.isenabled() == (mode == "frozen")
        s.safe_point()
        assert s.safe_point_collections == (1 if mode == "safe_points" else 0)
    finally:
        s.exit()
    assert gc.isenabled() and gc.get_freeze_count() == 0


def test_a_refused_step_degrades_with_its_reason_or_raises_when_strict(monkeypatch, caplog):
    def refuse(*args):
        raise PermissionError(1, "Operation not permitted")

    if not hasattr(os, "sched_setscheduler"):
        pytest.skip("no os.sched_setscheduler on this platform")
    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    s = rt.RealtimeSettings(priority=10)
    with caplog.at_level("WARNING", logger=rt.__name__):
        report = s.enter()
    s.exit()
    assert report["scheduler"].startswith("degraded:") and "not permitted" in report["scheduler"]
    assert "scheduler" in caplog.text
    strict = rt.RealtimeSettings(priority=10, gc_mode="disabled", strict=True)
    with pytest.raises(rt.RealtimeError, match="scheduler"):
        strict.enter()
    strict.exit()  # undoes what the failed enter had applied
    assert gc.isenabled() and gc.get_freeze_count() == 0


def test_a_cpu_outside_the_allowed_set_degrades():
    if not hasattr(os, "sched_getaffinity"):
        pytest.skip("no CPU affinity on this platform")
    allowed = os.sched_getaffinity(0)
    s = rt.RealtimeSettings(cpu=max(allowed) + 1)
    report = s.enter()
    s.exit()
    assert report["affinity"].startswith("degraded:") and os.sched_getaffinity(0) == allowed


@pytest.mark.parametrize("have", ["nothing", "no mlockall, no prctl"])
def test_a_c_library_without_the_function_degrades_mlock_and_timer_slack_with_its_name(monkeypatch, have):
    """Both steps need one C function each (mlockall, prctl); without the library, or without the function in it,
    each degrades naming its function, and calls nothing."""

    class Bare:  # a C library that has neither function
        pass

    monkeypatch.setattr(rt, "IS_LINUX", True)
    monkeypatch.setattr(rt, "libc", lambda: None if have == "nothing" else Bare())
    s = rt.RealtimeSettings(mlock=True, timer_slack_ns=1000)
    report = s.enter()
    s.exit()
    assert report["mlock"] == "degraded: mlockall is not available on this platform", report
    assert report["timer_slack"] == "degraded: prctl is not available on this platform", report
    with pytest.raises(rt.RealtimeError, match="realtime mlock: mlockall is not available"):
        rt.RealtimeSettings(mlock=True, strict=True).enter()


def test_run_enters_after_start_collects_at_safe_points_and_exits_before_finish():
    events: list[str] = []
    loop = _loopback_loop(make_reference("circle", CFG))

    class Spy:
        def enter(self):
            events.append(f"enter {loop.safety.state.name}")

        def safe_point(self):
            events.append("safe_point")

        def exit(self):
            events.append(f"exit {loop.safety.state.name}")

    loop.run(600, consumer=lambda row: None, drain_every=256, realtime=Spy())
    assert events == ["enter RUNNING", "safe_point", "safe_point", "exit RUNNING"]
    assert loop.safety.state is State.STOPPED


def test_run_with_the_configured_settings_restores_the_process():
    gc_was = gc.isenabled()
    sched = os.sched_getscheduler(0) if hasattr(os, "sched_getscheduler") else None
    loop = _loopback_loop(make_reference("circle", CFG))
    s = rt.RealtimeSettings.from_config(CFG)
    loop.run(300, consumer=lambda row: None, realtime=s)
    assert loop.safety.state is State.STOPPED and loop.counters["exceptions"] == 0
    assert gc.isenabled() == gc_was and gc.get_freeze_count() == 0 and not s.active
    if sched is not None:
        assert os.sched_getscheduler(0) == sched
    assert all(v == "off" or v.startswith(("applied:", "degraded:")) for v in s.report.values())


@pytest.mark.skipif(not rt.clock_nanosleep_available(), reason="clock_nanosleep is Linux only")
def test_clock_nanosleep_clock_keeps_absolute_deadlines():
    """Ten 1 ms ticks: the returned tick times are exact multiples of the period (absolute deadlines, whatever
    the lateness), and every wake-up is at or after its deadline."""
    clock = rt.ClockNanosleepClock(1e-3, lateness_capacity=16)
    clock.start()
    ticks = [clock.wait_next() for _ in range(10)]
    for t in ticks:
        assert abs(t * 1e3 - round(t * 1e3)) < 1e-9
    assert ticks == sorted(ticks) and len(set(ticks)) == 10
    assert all(x >= 0 for x in clock.lateness_ns[:10]) and clock.sleep_errors == 0


def test_without_clock_nanosleep_the_clock_degrades_to_sleep_spin(monkeypatch):
    monkeypatch.setattr(rt, "_clock_nanosleep_fn", lambda: None)
    s = rt.RealtimeSettings(sleep="nanosleep")
    clock = s.make_clock(1e-3)
    assert type(clock).__name__ == "MonotonicClock" and s.report["sleep"].startswith("degraded:")
    with pytest.raises(rt.RealtimeError):
        rt.RealtimeSettings(sleep="nanosleep", strict=True).make_clock(1e-3)
