"""Timing of one law evaluation (kinematics included), against the naive numpy baseline in the same run."""

from __future__ import annotations

import statistics
import time
from typing import Callable

from ...firmware.config import Config
from ...firmware.laws import OUT_LEN, LawFn, LawGains, make_law
from .naive_law import naive_ntsm

# A mid-run state of Case 2: off the path, turning, e_dot != 0 on every axis.
POSE = [0.012, 0.998, 0.731]
WHEELS = [7.9, 9.1, 8.2, 8.8]
REF = [0.01, 1.0, 0.72, -0.28, 0.31, 0.42, -0.12, -0.11, 0.0]


def time_call(fn: Callable[[], object], samples: int, batch: int) -> list[float]:
    """Per-call times [s]: ``samples`` batches of ``batch`` calls each, after a warm-up batch.

    With ``batch = 1`` each sample is one call and includes the timer and the call overhead (about 0.1 us).
    """
    for _ in range(batch):
        fn()
    out = []
    clock = time.perf_counter_ns
    for _ in range(samples):
        t0 = clock()
        for _ in range(batch):
            fn()
        out.append((clock() - t0) * 1e-9 / batch)
    return out


def summarise(times: list[float]) -> dict[str, float]:
    """Median, p99 and max of per-call times, in microseconds."""
    ts = sorted(times)
    p99 = ts[min(len(ts) - 1, int(0.99 * len(ts)))]
    return {"median_us": statistics.median(ts) * 1e6, "p99_us": p99 * 1e6, "max_us": ts[-1] * 1e6, "n": len(ts)}


def _bound_law(fn: LawFn, gains: LawGains) -> Callable[[], object]:
    """One evaluation of a firmware law at the fixed state, into its own output buffer: a call without arguments."""
    out = [0.0] * OUT_LEN

    def call() -> None:
        fn(POSE, WHEELS, REF, gains, out)

    return call


def bench_laws(cfg: Config, samples: int = 20000, batch: int = 1) -> dict[str, dict[str, float]]:
    """Time NTSM, CSM and the naive baseline, interleaved in one run so that machine load affects all alike."""
    results: dict[str, list[float]] = {"ntsm": [], "csm": [], "naive_ntsm": []}
    calls: dict[str, Callable[[], object]] = {}
    for name in ("ntsm", "csm"):
        calls[name] = _bound_law(*make_law(name, cfg))
    calls["naive_ntsm"] = lambda: naive_ntsm(POSE, WHEELS, REF, cfg)
    rounds = 10
    for _ in range(rounds):
        for name, call in calls.items():
            results[name].extend(time_call(call, max(1, samples // rounds), batch))
    summary = {name: summarise(ts) for name, ts in results.items()}
    summary["ratio"] = {"naive_over_ntsm": summary["naive_ntsm"]["median_us"] / summary["ntsm"]["median_us"]}
    return summary
