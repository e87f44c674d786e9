"""A pytest plugin that writes each test's CPU seconds, as it finishes, in the ``--durations=0`` line format that
``tools/slow_tests.py`` reads: the slow list can be made from CPU time when the machine is too loaded for wall
time to mean anything (and a run cut short still leaves what it measured).

    MWOMR_CPU_DURATIONS=build/cpu-durations.txt .venv/bin/python -m pytest -p mwomr.tools.cpu_durations \\
        -m "not slow" -n 2 -p no:randomly
    python -m mwomr.tools.slow_tests build/cpu-durations.txt --budget 56 --how "CPU seconds ..."

The CPU time is the test's own process (setup, call and teardown; ``time.process_time``) plus the CPU of the
subprocesses it started and waited for (``RUSAGE_CHILDREN``): a test that runs ``python -m mwomr ...`` pays that
interpreter's start-up and imports, and the quick subset pays them too. Time spent waiting on a clock is not in
it, nor a child still running when the test ends. With pytest-xdist each worker appends its own lines.
"""

from __future__ import annotations

import os
import resource
import time
from pathlib import Path
from typing import Any, Generator

import pytest

_ENV = "MWOMR_CPU_DURATIONS"
_DEFAULT = "build/cpu-durations.txt"


def cpu_s() -> float:
    """CPU seconds of this process so far, user and system, plus those of its waited-for children."""
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time() + kids.ru_utime + kids.ru_stime


def _path() -> Path:
    return Path(os.environ.get(_ENV, _DEFAULT))


def pytest_configure(config: pytest.Config) -> None:
    if not hasattr(config, "workerinput"):  # the controller (or a run without workers) starts the file afresh
        _path().parent.mkdir(parents=True, exist_ok=True)
        _path().write_text("", encoding="utf-8")


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item: pytest.Item, nextitem: Any) -> Generator[None, None, None]:
    c0 = cpu_s()
    yield
    with _path().open("a", encoding="utf-8") as f:
        f.write(f"{cpu_s() - c0:.4f}s call     {item.nodeid}\n")
