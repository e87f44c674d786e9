"""Memory and disk over a long simulated run: is anything growing with the run's length?

:func:`bench_memory` runs one closed-loop case on the loopback HAL in lockstep (simulated time, as fast as the
machine goes) for ``duration_s`` of simulated time, with the telemetry streamed to disk within a budget
(``telemetry.max_bytes``), and samples the process's resident set size (``/proc/self/statm``) and the bytes in
the output folder every ``sample_s`` of simulated time, at the loop's drain points (between cycles). It reports
the RSS at the end of the first minute and the largest after it, their ratio, and the largest disk use against
the budget; then the RSS after the metrics are computed from the files.

These are benchmark figures, not a test (the absolute RSS depends on the Python and library builds); the issue's
criterion is the ratio: RSS flat within 10 % after the first minute, and the disk within its budget.

``python -m mwomr.tools.bench.bench_memory [duration_s] [--budget-mib N] [--format csv|binary] [--out DIR]``
"""

from __future__ import annotations

import gc
import os
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any, Sequence

_PAGE = os.sysconf("SC_PAGE_SIZE") if hasattr(os, "sysconf") else 4096


def rss_bytes() -> int:
    """Resident set size of this process [bytes] (Linux ``/proc/self/statm``; 0 where it does not exist)."""
    try:
        with open("/proc/self/statm", "rb") as fh:
            return int(fh.read().split()[1]) * _PAGE
    except (OSError, IndexError, ValueError):
        return 0


def container_counts(kinds: Sequence[str]) -> dict[str, int]:
    """How many live objects of each named type (``"list"``, ``"dict"``, ...) the garbage collector tracks."""
    counts = dict.fromkeys(kinds, 0)
    for o in gc.get_objects():
        t = type(o).__name__
        if t in counts:
            counts[t] += 1
    return counts


def dir_bytes(path: Path) -> int:
    """Bytes in the regular files directly and below ``path``."""
    total = 0
    for root, _dirs, files in os.walk(path):
        for f in files:
            try:
                total += os.stat(os.path.join(root, f)).st_size
            except OSError:
                pass
    return total


def bench_memory(duration_s: float = 7200.0, sample_s: float = 60.0, budget_bytes: int = 256 << 20,
                 fmt: str = "csv", out_dir: Path | None = None, scenario: str = "circle",
                 controller: str = "ntsm") -> dict[str, Any]:
    """Run ``duration_s`` simulated seconds on the loopback HAL and sample RSS and disk every ``sample_s``.

    Returns
    -------
    dict
        ``samples`` ([t_s, rss_MiB, disk_MiB] every ``sample_s``), ``rss_first_minute_MiB``,
        ``rss_max_after_MiB``, ``rss_min_after_MiB``, ``rss_growth_after_first_minute`` (max / first-minute - 1),
        ``disk_max_MiB``, ``budget_MiB``, ``rss_after_metrics_MiB``, ``cycles``, ``telemetry_rows``,
        ``telemetry_dropped`` (rows rotated out of the budget), ``wall_s``, ``real_time_factor``.
    """
    from ..runs.config import load_full_config
    from ..runs.runner import run_case

    cfg = load_full_config(None).replace({"telemetry": {"max_bytes": int(budget_bytes), "format": fmt,
                                                        "segment_bytes": int(min(64 << 20, budget_bytes // 4))}})
    own = out_dir is None
    out = Path(tempfile.mkdtemp(prefix="mwomr-bench-memory-")) if out_dir is None else Path(out_dir)
    period = float(cfg.loop.period_s)
    every = max(1, int(round(sample_s / period)))
    samples: list[list[float]] = []
    state = {"next": every}

    def progress(k: int, n: int) -> None:
        if k >= state["next"]:
            state["next"] += every
            samples.append([k * period, rss_bytes() / 2**20, dir_bytes(out) / 2**20])

    try:
        t0 = time.perf_counter()
        res = run_case(cfg, scenario, controller, hal="loopback", seed=0, duration_s=duration_s, out_dir=out,
                       progress=progress, keep_telemetry=False)
        wall = time.perf_counter() - t0
        rss_after = rss_bytes() / 2**20
        disk_end = dir_bytes(out) / 2**20
    finally:
        if own:
            shutil.rmtree(out, ignore_errors=True)
    first = samples[0][1] if samples else float("nan")
    after = [s[1] for s in samples[1:]] or [first]
    return {
        "duration_s": duration_s,
        "format": fmt,
        "sample_s": sample_s,
        "samples": samples,
        "rss_first_minute_MiB": first,
        "rss_max_after_MiB": max(after),
        "rss_min_after_MiB": min(after),
        "rss_growth_after_first_minute": max(after) / first - 1.0 if first == first and first > 0 else None,
        "disk_max_MiB": max([s[2] for s in samples] + [disk_end]),
        "disk_end_MiB": disk_end,
        "budget_MiB": budget_bytes / 2**20,
        "rss_after_metrics_MiB": rss_after,
        "cycles": res.cycles,
        "telemetry_rows": res.telemetry_rows,
        "telemetry_dropped": res.telemetry_dropped,
        "final_state": res.final_state,
        "wall_s": wall,
        "real_time_factor": duration_s / wall if wall > 0 else None,
    }


def format_bench_memory(r: dict[str, Any]) -> str:
    """A few lines for people."""
    g = r["rss_growth_after_first_minute"]
    return "\n".join([
        f"loopback lockstep, {r['duration_s']:g} s simulated ({r['cycles']} cycles, {r['final_state']}), "
        f"telemetry {r['format']} within {r['budget_MiB']:.0f} MiB, wall {r['wall_s']:.0f} s "
        f"({r['real_time_factor']:.1f}x real time):",
        f"  RSS at 1 min {r['rss_first_minute_MiB']:.1f} MiB; after it min {r['rss_min_after_MiB']:.1f}, max "
        f"{r['rss_max_after_MiB']:.1f} MiB ({'n/a' if g is None else f'{100 * g:+.2f} %'}); after the metrics "
        f"{r['rss_after_metrics_MiB']:.1f} MiB",
        f"  disk max {r['disk_max_MiB']:.1f} MiB of {r['budget_MiB']:.0f} MiB; rows on disk {r['telemetry_rows']}, "
        f"rotated out {r['telemetry_dropped']}",
    ])


if __name__ == "__main__":  # pragma: no cover - `python -m mwomr.tools.bench.bench_memory [seconds]`
    import argparse
    import json

    ap = argparse.ArgumentParser(prog="python -m mwomr.tools.bench.bench_memory",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("duration_s", type=float, nargs="?", default=7200.0, help="simulated run time [s] (7200)")
    ap.add_argument("--sample-s", type=float, default=60.0, help="sampling interval, simulated [s] (60)")
    ap.add_argument("--budget-mib", type=float, default=256.0, help="telemetry.max_bytes [MiB] (256)")
    ap.add_argument("--format", choices=("csv", "binary"), default="csv")
    ap.add_argument("--out", type=Path, help="keep the output there (default: a temporary folder, removed)")
    a = ap.parse_args()
    result = bench_memory(a.duration_s, a.sample_s, int(a.budget_mib * 2**20), a.format, a.out)
    print(format_bench_memory(result))
    print(json.dumps(result, indent=2))
