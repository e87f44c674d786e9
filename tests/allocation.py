"""The allocation harness the hot-path tests share: run a cycle function under :mod:`tracemalloc`, warm up, and
report what the named source files still hold after each measured stretch (and the live containers), so that a
test asserts "nothing retained per cycle" in one line instead of repeating the tracing.

tracemalloc sees only what is allocated after it starts, so the warm-up runs under it: every state value the
code holds has been replaced once and is traced in every snapshot.
"""

from __future__ import annotations

import gc
import tracemalloc
from dataclasses import dataclass
from typing import Callable, Sequence

from mwomr.tools.bench.bench_memory import container_counts as live_counts

# The mutable containers a cycle could leak (tuples and sets come and go with the interpreter's and the test
# machinery's own work).
CONTAINERS = ("list", "dict", "bytearray", "array", "deque")


def container_counts(kinds: Sequence[str] = CONTAINERS) -> dict[str, int]:
    """How many live objects of each named type the garbage collector tracks (the benchmarks' own count)."""
    return live_counts(kinds)


@dataclass
class Retained:
    """What a traced run left: ``sizes[i]`` the bytes the files held after the warm-up (i = 0) and after each
    measured stretch; ``blocks``/``grown`` the blocks and bytes gained from the first snapshot to the last, by
    line; ``containers_before``/``after`` the live containers around the measured stretches (None when not
    counted)."""

    sizes: list[int]
    blocks: int
    grown: int
    diff: tuple[tracemalloc.StatisticDiff, ...]
    containers_before: dict[str, int] | None
    containers_after: dict[str, int] | None

    def steps(self) -> list[int]:
        """The change of ``sizes`` over each measured stretch."""
        return [b - a for a, b in zip(self.sizes, self.sizes[1:])]


def retained(cycles: Callable[[int], None], files: Sequence[str], warmup: int, *stretches: int,
             frames: int = 1, containers: Sequence[str] | None = None) -> Retained:
    """Run ``cycles(warmup)``, then ``cycles(n)`` for each ``n`` of ``stretches``, all under tracemalloc with
    ``frames`` frames, and return what the files matching the ``files`` patterns (fnmatch, e.g.
    ``"*/firmware/*"``) held after each. ``containers``: also count those live types before and after (a
    ``gc.collect()`` before each count)."""
    if not stretches:
        raise ValueError("retained: give at least one measured stretch")
    filters = [tracemalloc.Filter(True, f) for f in files]
    # Every list the harness keeps exists before the first container count, and every snapshot (each holds a
    # list of its traces) is gone before the second, so the counts see only what the cycles left.
    sizes: list[int] = []
    tracemalloc.start(frames)
    try:
        cycles(warmup)
        gc.collect()
        before = container_counts(containers) if containers is not None else None
        first = tracemalloc.take_snapshot().filter_traces(filters)
        sizes.append(sum(s.size for s in first.statistics("filename")))
        last = first
        for n in stretches:
            cycles(n)
            gc.collect()  # as before the first snapshot: garbage a cycle left is not memory it kept
            last = tracemalloc.take_snapshot().filter_traces(filters)
            sizes.append(sum(s.size for s in last.statistics("filename")))
    finally:
        tracemalloc.stop()
    diff = tuple(last.compare_to(first, "lineno"))
    del first, last
    after = None
    if containers is not None:
        gc.collect()
        after = container_counts(containers)
    return Retained(sizes, sum(s.count_diff for s in diff), sum(s.size_diff for s in diff), diff, before, after)
