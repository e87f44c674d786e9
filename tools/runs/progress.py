"""Progress on stderr: a tqdm bar on a terminal; in a log, a line at most every :data:`LOG_INTERVAL_S` and one at
the end.

Why a wrapper around tqdm rather than tqdm alone: tqdm writes carriage-return redraws, which a log file keeps as
one ever-growing line (or, with ``disable=None``, writes nothing at all). A log wants a few plain lines: nothing
for a job shorter than the interval, a line per interval for a long one, and the total at the end. The bar on a
terminal is tqdm's (rate, elapsed and remaining time); without tqdm installed (the ``host`` extra) the terminal
gets the log lines too.

``Progress(total, label)``; ``update(done, note)`` sets the count done and what is running now (the note is shown
as what is *running*, so set it before the work, not after); ``close()`` at the end.
"""

from __future__ import annotations

import importlib
import sys
import time
from typing import Any, TextIO

#: [s] a log line at most this often.
LOG_INTERVAL_S = 30.0


class Progress:
    """A progress display on ``stream`` (stderr by default); ``enabled=False`` shows nothing. ``announce``: a first
    line for a log, written at once (a long job's plan, so a log never starts with a silent interval)."""

    def __init__(self, total: float, label: str = "", stream: TextIO | None = None, enabled: bool = True,
                 unit: str = "run", log_interval_s: float = LOG_INTERVAL_S, announce: str | None = None) -> None:
        self._total = max(1.0, float(total))
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = enabled
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.done = 0.0
        self.note = ""
        self.t0 = time.perf_counter()
        self.log_interval_s = log_interval_s
        self._last_log = self.t0
        self._bar: Any = None
        self._closed = False
        if self.enabled and self.tty:
            try:
                # tqdm is optional and ships no type stubs: imported by name, its bar is dynamic (self._bar: Any).
                tqdm: Any = importlib.import_module("tqdm").tqdm
            except ImportError:
                tqdm = None
            if tqdm is not None:
                self._bar = tqdm(total=self._total, desc=label, file=self.stream, unit=unit, leave=True,
                                 dynamic_ncols=True, mininterval=0.2,
                                 bar_format="{desc}: {percentage:3.0f}%|{bar}| {elapsed}<{remaining} {postfix}")
        if self.enabled and self._bar is None and announce:
            # A long job in a log says at once what it is doing, rather than nothing for the first interval.
            self.stream.write(f"{label}: {announce}\n")
            self.stream.flush()

    @property
    def total(self) -> float:
        return self._total

    @total.setter
    def total(self, value: float) -> None:
        self._total = max(1.0, float(value))
        if self._bar is not None:
            self._bar.total = self._total

    def update(self, done: float, note: str | None = None) -> None:
        """``done`` of ``total`` finished; ``note``: what is running now (kept until the next note)."""
        self.done = min(float(done), self._total)
        if note is not None:
            self.note = note
        if not self.enabled:
            return
        if self._bar is not None:
            self._bar.n = self.done
            if note is not None:
                self._bar.set_postfix_str(note, refresh=False)
            self._bar.refresh() if self.done >= self._total else self._bar.update(0)
            return
        now = time.perf_counter()
        if now - self._last_log >= self.log_interval_s and self.done < self._total:
            self._last_log = now
            self._line(now)

    def on_cycle(self, k: int, _n_cycles: int) -> None:
        """A run's progress callback (``run_case(progress=...)``): ``k`` cycles done of ``_n_cycles``."""
        self.update(k)

    def advance(self, n: float = 1, note: str | None = None) -> None:
        self.update(self.done + n, note)

    def _line(self, now: float) -> None:
        frac = self.done / self._total
        elapsed = now - self.t0
        eta = f", about {elapsed / frac - elapsed:.0f} s left" if frac > 0 else ""
        note = f": {self.note}" if self.note else ""
        self.stream.write(f"{self.label} {100 * frac:3.0f}% after {elapsed:.0f} s{eta}{note}\n")
        self.stream.flush()

    def close(self) -> None:
        """End the display: the bar's last state, or one line with the total time in a log."""
        if self._closed or not self.enabled:
            self._closed = True
            return
        self._closed = True
        if self._bar is not None:
            self._bar.close()
            return
        elapsed = time.perf_counter() - self.t0
        # A short job in a log gets no line at all: its result is on the next line anyway.
        if elapsed >= self.log_interval_s:
            self.stream.write(f"{self.label} done in {elapsed:.0f} s\n")
            self.stream.flush()
