"""The one error type every part of the tools raises for a user's mistake."""

from __future__ import annotations

import math
import sys


class CliError(Exception):
    """A user error: printed by the CLI as one line, exit status 2."""


class Stopped(KeyboardInterrupt):
    """A run stopped by a signal (SIGINT, SIGTERM): the CLI exits with 128 + ``signum``."""

    def __init__(self, signum: int, message: str = "") -> None:
        super().__init__(message or f"signal {signum}")
        self.signum = signum


def refused(label: str, value: float, rule: str, lo: float, hi: float = math.inf) -> bool:
    """Whether a script's flag value is refused: not a finite number in ``[lo, hi]``. Then one line on stderr,
    ``{label}{value}: {rule}`` (``label`` names the flag as that script writes it, e.g. ``"can_cycle: --cycles "``),
    and the caller exits 2 before any work."""
    if math.isfinite(value) and lo <= value <= hi:
        return False
    print(f"{label}{value}: {rule}", file=sys.stderr)
    return True
