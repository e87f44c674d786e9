"""``mwomr target doctor --budget``: does the configured loop fit its period on THIS machine? Measured, not
projected: run it on the myRIO. Standard library only (the target's bundle carries nothing else).

It assembles the target program's loop (:func:`mwomr.firmware.rt.app.assemble`: ``loop.law``, the
localisation mode, the telemetry ring, the configured HAL, the ``realtime.*`` settings), runs ``N`` cycles of it
with every duty held at zero (:class:`ZeroDutyHal`: the law, the estimator and the safety machine run as usual,
only the duties that reach the HAL are zeros), and times each cycle's busy part on ``time.perf_counter_ns``:

    from the return of ``wait_tick`` (the wake-up) to the next call of ``wait_tick``

that is: read the counters, estimate, localise, the law, saturate, write, log, and the telemetry drain on the
cycles where it runs (into the run's telemetry store when ``--out`` is given, else counted and dropped). Not in
it: what ``wait_tick`` itself does after the wake-up (on the nifpga backend, reading the timer, acknowledging the
IRQ and re-arming it: three register calls). With zero duties the nifpga backend writes no compare register after
the first cycle (it skips unchanged values): a moving robot adds up to four compare and the direction writes a
cycle, each one register call (``python -m mwomr.tools.bench.bench_nifpga`` gives their cost).

Beside it, the CPU time of the whole period (``time.thread_time_ns`` from one wake-up to the next): the busy
part plus what ``wait_tick`` spends on the CPU, outside any sleep. On the nifpga backend, whose tick sleeps in
the IRQ wait, that is every CPU microsecond the loop takes per period, the package's own ``wait_on_irqs`` included
(12-21 us a call on this host through the package, 1.3-1.4 us on the prebound path: docs/target-budget.md). On a clock
that spins before its deadline (``MonotonicClock``'s sleep-then-spin, the loopback backend in real time) it
includes the spin, so it says little there.

So that holding the motors still does not trip the tracking-error limit within the run, this one run uses the
schema's widest ``safety.position_error_limit_m`` and ``safety.heading_error_limit_rad`` (the check itself still
runs every cycle). A cycle that ends in FAULT anyway is reported, and the budget then refused: a faulted loop skips
work.

Verdict: exit 0 when p99 <= 60 % of the period (``BUDGET_SHARE``), else 1, naming the fastest of the rates
``RATES_HZ`` whose period the measured p99 would fit by the same rule.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from typing import Any, Callable, MutableSequence, Optional, Sequence

from ...firmware.config import Config
from ...firmware.rt.stats import percentile

#: The share of the period the busy part's p99 may take: the rest is the tick's latency, the logging loop and
#: the kernel's own work on the same core.
BUDGET_SHARE = 0.60
#: Rates [Hz] the verdict proposes, fastest first.
RATES_HZ = (1000, 500, 250, 200, 100, 50)
#: The widest tracking limits of the schema (firmware/params.toml), used for the budget run only.
_WIDE_SAFETY = {"position_error_limit_m": 1.0e3, "heading_error_limit_rad": 3.1416}


class ZeroDutyHal:
    """A HAL whose every ``write`` sends zeros: the rest is the wrapped HAL's (``clock``, ``has_truth``, ...)."""

    def __init__(self, hal: Any) -> None:
        self._hal = hal
        self._zeros = [0.0, 0.0, 0.0, 0.0]

    def write(self, duties: Sequence[float]) -> None:
        self._hal.write(self._zeros)

    def read(self, counts: MutableSequence[int]) -> bool:
        return bool(self._hal.read(counts))

    def wait_tick(self) -> float:
        return float(self._hal.wait_tick())

    def __getattr__(self, name: str) -> Any:
        return getattr(self._hal, name)


@dataclass
class BudgetResult:
    """What one budget run measured (times in microseconds)."""

    hal: str
    hot_path: Optional[str]
    localization: str
    cycles: int
    period_us: float
    p50_us: float
    p99_us: float
    max_us: float
    cpu_p50_us: float
    cpu_p99_us: float
    limit_us: float
    fits: bool
    fitting_rate_hz: Optional[int]
    final_state: str
    realtime: bool
    overruns: int

    def lines(self) -> list[str]:
        """The report for people: the figures, then the verdict."""
        share = 100.0 * self.p99_us / self.period_us
        hp = f", hot path {self.hot_path}" if self.hot_path else ""
        out = [f"budget      {self.cycles} cycles on {self.hal}{hp}, localization {self.localization}, "
               f"{'real time' if self.realtime else 'not real time'}, outputs at zero duty",
               f"            busy p50 {self.p50_us:.1f} us  p99 {self.p99_us:.1f} us  max {self.max_us:.1f} us  "
               f"against a {self.period_us:.0f} us period (p99 = {share:.1f} %; limit {BUDGET_SHARE:.0%} = "
               f"{self.limit_us:.0f} us); overruns {self.overruns}",
               f"            CPU per period p50 {self.cpu_p50_us:.1f} us  p99 {self.cpu_p99_us:.1f} us (the tick's "
               "own work included; a spinning clock's spin too)"]
        if self.final_state == "FAULT":
            out.append("budget      the loop went to FAULT during the run: the figures are not a budget; fix the fault "
                       "(mwomr target doctor, mwomr check) and measure again")
        elif self.fits:
            out.append(f"budget      ok: {1e6 / self.period_us:.0f} Hz fits")
        elif self.fitting_rate_hz is not None:
            out.append(f"budget      p99 over {BUDGET_SHARE:.0%} of the period: {self.fitting_rate_hz} Hz would fit "
                       f"(p99 = {100.0 * self.p99_us * self.fitting_rate_hz / 1e6:.1f} % of its period); set "
                       f"loop.period_s = {1.0 / self.fitting_rate_hz:g} and use a configuration tested at that rate")
        else:
            out.append(f"budget      p99 over {BUDGET_SHARE:.0%} of the period, and none of "
                       f"{', '.join(map(str, RATES_HZ))} Hz would fit")
        return out

    def ok(self) -> bool:
        return self.fits and self.final_state != "FAULT"


def fitting_rate(p99_us: float, rates_hz: Sequence[int] = RATES_HZ, share: float = BUDGET_SHARE) -> Optional[int]:
    """The fastest of ``rates_hz`` whose period holds ``p99_us`` within ``share`` of it, or None."""
    for r in rates_hz:
        if p99_us <= share * 1e6 / r:
            return int(r)
    return None


def budget_config(cfg: Config) -> Config:
    """``cfg`` with the widest tracking limits of the schema (see the module docstring)."""
    return cfg.replace({"safety": dict(_WIDE_SAFETY)})


def measure(cfg: Config, cycles: int, hal_factory: Optional[Callable[[Config, Any], Any]] = None,
            realtime: Optional[bool] = None, consumer: Optional[Callable[[Any], None]] = None,
            clock_ns: Callable[[], int] = time.perf_counter_ns,
            cpu_ns: Callable[[], int] = time.thread_time_ns) -> BudgetResult:
    """Run ``cycles`` cycles of the configured loop at zero duty and time each one's busy part.

    Parameters
    ----------
    cfg : Config
        The robot's configuration (the target program's: ``app.hal``, ``loop.*``, ``realtime.*``).
    cycles : int
        How many cycles to time (after the start-up reading).
    hal_factory : callable, optional
        ``hal_factory(cfg, clock)``; default the ``app.hal`` backend from the registry (on the myRIO: nifpga).
    realtime : bool, optional
        Wall-clock time with ``realtime.*``; default ``app.realtime``.
    consumer : callable, optional
        Where the telemetry drain puts rows (the run's telemetry store); default: nowhere (rows are dropped by
        the drain, which still runs).
    """
    from ...firmware.rt.app import assemble, close_hal

    c = budget_config(cfg)

    def build(cfg_: Config, clock: Any) -> Any:
        if hal_factory is not None:
            return ZeroDutyHal(hal_factory(cfg_, clock))
        from ...firmware.rt.app import registry_hal

        return ZeroDutyHal(registry_hal(str(cfg_.app.hal))(cfg_, clock))

    app = assemble(c, hal_factory=build, realtime=realtime, duration_s=cycles * float(c.loop.period_s))
    loop, hal = app.loop, app.hal
    sink = consumer if consumer is not None else _drop
    busy = [0] * cycles
    cpu = [0] * cycles
    drain_every = loop.drain_every
    n = 0
    try:
        loop.start()
        rt = app.realtime
        if rt is not None:
            rt.enter()
            hal.clock.start()
        try:
            c0 = cpu_ns()
            for k in range(cycles):  # as ControlLoop.run: the first cycle right after the start-up reading
                t0 = clock_ns()
                loop.step()
                if k % drain_every == drain_every - 1:
                    loop.ring.drain(sink)
                    if rt is not None:
                        rt.safe_point()
                busy[k] = clock_ns() - t0
                n = k + 1
                hal.wait_tick()
                c1 = cpu_ns()
                cpu[k] = c1 - c0
                c0 = c1
        finally:
            if rt is not None:
                rt.exit()
            final = loop.safety.state.name
            loop.finish()
            loop.ring.drain(sink)
    finally:
        stats: dict[str, Any] = hal.stats() or {}  # None: a HAL without figures of its own (Hal.stats)
        close_hal(hal)
    ts = sorted(x / 1000.0 for x in busy[:n])
    period_us = float(c.loop.period_s) * 1e6
    p99 = percentile(ts, 99.0)
    cs = sorted(x / 1000.0 for x in cpu[:n])
    return BudgetResult(
        hal=str(hal.name), hot_path=stats.get("hot_path"), localization=str(c.localization.mode),
        cycles=n, period_us=period_us, p50_us=percentile(ts, 50.0), p99_us=p99, max_us=ts[-1],
        cpu_p50_us=percentile(cs, 50.0), cpu_p99_us=percentile(cs, 99.0),
        limit_us=BUDGET_SHARE * period_us, fits=p99 <= BUDGET_SHARE * period_us, fitting_rate_hz=fitting_rate(p99),
        final_state=final, realtime=app.realtime is not None, overruns=int(loop.counters["overruns"]))


def _drop(_row: Any) -> None:
    """The drain's sink when no telemetry is kept."""


def hal_factory_for(hal: str) -> Callable[[Config, Any], Any]:
    """The HAL factory of ``--hal``: a registry backend, or ``loopback`` on the host simulator's world."""
    if hal == "loopback":
        from ...hal import make_hal
        from ...host_sim.world import make_world

        def loopback(c: Config, clock: Any) -> Any:
            return make_hal("loopback", c, clock, world=make_world(c))

        return loopback
    from ...firmware.rt.app import registry_hal

    return registry_hal(hal)


def run_budget(cfg: Config, cycles: int, hal: str, as_json: bool) -> int:
    """``--budget`` of ``mwomr target doctor`` and of ``python -m mwomr.tools.target.doctor``: measure, report,
    and return the exit status."""
    return report(measure(cfg, cycles, hal_factory=hal_factory_for(hal)), as_json)


def report(result: BudgetResult, as_json: bool) -> int:
    """Print the budget; exit status 0 when it fits, 1 when not (or the loop faulted)."""
    if as_json:
        print(json.dumps(asdict(result), indent=2))
    else:
        for line in result.lines():
            print(line)
    return 0 if result.ok() else 1
