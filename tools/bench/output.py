"""The end of a benchmark's ``main``, which several share: its figures measured, or one line and exit 2."""

from __future__ import annotations

import json
import sys
from typing import Any, Callable


def print_figures(prog: str, measure: Callable[[], dict[str, Any]],
                  errors: type[Exception] | tuple[type[Exception], ...], as_json: bool,
                  format_text: Callable[[dict[str, Any]], str]) -> int:
    """``measure()`` and its figures on stdout, as JSON (``as_json``, indent 2) or ``format_text``'s text: exit 0.

    One of ``errors`` raised by ``measure`` (the benchmark's own refusal: no compiler, a bad size) is one line,
    ``prog: message``, on stderr and exit 2.
    """
    try:
        res = measure()
    except errors as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(res, indent=2) if as_json else format_text(res))
    return 0
