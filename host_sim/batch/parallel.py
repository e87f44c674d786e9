"""Running a batch on several cores: a picklable configuration, one part per process, the parts' metrics merged."""

from __future__ import annotations

import time
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from ...firmware.config import Config
from .metrics import BatchResult
from .params import BatchFaults, RobotParams
from .sim import BatchSim


def config_state(cfg: Config) -> tuple[Any, dict[str, dict[str, Any]]]:
    """A picklable form of a validated configuration (``Config`` itself is not picklable)."""
    return cfg.params, cfg.as_dict()


def config_from_state(state: tuple[Any, Mapping[str, Mapping[str, Any]]]) -> Config:
    """Rebuild the configuration :func:`config_state` took apart (already validated: no checks repeated)."""
    params, values = state
    return Config(params, values)


def run_part(state: tuple[Any, Any], scenario: str, robots: RobotParams, duration_s: float | None = None,
             exact: bool = False, faults: BatchFaults | None = None) -> BatchResult:
    """Run one batch from a picklable configuration: the unit of work of :func:`run_batch`, the sweep and Dask."""
    cfg = config_from_state(state)
    return BatchSim(cfg, scenario, robots, exact=exact, faults=faults).run(duration_s)


def merge_results(parts: Sequence[BatchResult], wall_s: float | None = None) -> BatchResult:
    """Concatenate the results of consecutive parts of one robot list, in order."""
    if not parts:
        raise ValueError("no results to merge")
    keys = list(parts[0].metrics)
    metrics = {k: np.concatenate([p.metrics[k] for p in parts]) for k in keys}
    robots = RobotParams.concat([p.robots for p in parts])
    wall = wall_s if wall_s is not None else sum(p.wall_s for p in parts)
    return BatchResult(metrics, {}, parts[0].steps, parts[0].period_s, wall, robots)


def process_context() -> Any:
    """The multiprocessing context for local worker pools: ``fork`` on Linux while this process has a single
    thread (cheap: no re-import), else ``forkserver`` / ``spawn`` (forking a threaded process can copy a lock
    that another thread holds)."""
    import multiprocessing as mp
    import sys
    import threading

    on_linux: bool = sys.platform.startswith("linux")  # a variable: the checker would drop the other branch
    if on_linux:
        return mp.get_context("fork" if threading.active_count() == 1 else "forkserver")
    return mp.get_context("spawn")


def run_batch(cfg: Config, scenario: str, robots: RobotParams, duration_s: float | None = None,
              exact: bool = False, workers: int = 1, parts: int | None = None,
              progress: Callable[[int, int], None] | None = None, faults: BatchFaults | None = None
              ) -> BatchResult:
    """Run ``robots`` split into ``parts`` consecutive groups on ``workers`` processes and merge the metrics.

    Each part is an independent :class:`BatchSim` (robots never interact), so the merged metrics equal those of
    one batch of all robots, bit for bit. ``progress(parts_done, parts)`` is called as parts complete. The
    result's ``wall_s`` is the wall-clock time of the whole call, process start-up included.
    """
    n = len(robots)
    parts = max(1, min(n, parts if parts is not None else workers))
    splits = [idx for idx in np.array_split(np.arange(n), parts) if len(idx)]
    state = config_state(cfg)
    t0 = time.perf_counter()
    results: list[BatchResult | None] = [None] * len(splits)

    def part_faults(idx: np.ndarray) -> BatchFaults | None:
        return faults.take(idx) if faults is not None else None

    if workers <= 1:
        for j, idx in enumerate(splits):
            results[j] = run_part(state, scenario, robots.take(idx), duration_s, exact, part_faults(idx))
            if progress is not None:
                progress(j + 1, len(splits))
    else:
        import concurrent.futures as cf

        with cf.ProcessPoolExecutor(max_workers=workers, mp_context=process_context()) as pool:
            futs = {pool.submit(run_part, state, scenario, robots.take(idx), duration_s, exact, part_faults(idx)): j
                    for j, idx in enumerate(splits)}
            for done, fut in enumerate(cf.as_completed(futs), start=1):
                results[futs[fut]] = fut.result()
                if progress is not None:
                    progress(done, len(splits))
    return merge_results([r for r in results if r is not None], wall_s=time.perf_counter() - t0)
