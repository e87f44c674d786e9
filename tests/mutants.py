"""Equivalent mutants: the lists kept in the hot path's test modules, and the check that keeps each list in step
with its code.

A hot-path test module may hold ``EQUIVALENT_MUTANTS``: the cosmic-ray mutants of its module (sessions in
``tools/mutation/``) that no test can kill because they compute the same result for every input the code can
see, each as ``(line as written, line as the mutant writes it, the argument)``. The lines are the stripped source
text, so the list survives a change of line numbers. The arguments live here rather than as comments on the
code because these are hot-path lines, shared with other work in progress. ``tools/mutation/run.py`` reads the
lists to label the survivors it reports; :func:`check_equivalents` fails when a listed line no longer exists.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

ROOT = Path(__file__).resolve().parent.parent


def load_runner(name: str) -> ModuleType:
    """``tools/mutation/run.py`` (a script, not a package module) loaded as module ``name``; registered in
    ``sys.modules`` first, since its dataclasses look their module up there."""
    spec = importlib.util.spec_from_file_location(name, ROOT / "tools" / "mutation" / "run.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def check_equivalents(module: str, equivalents: list[tuple[str, str, str]]) -> None:
    """Assert that every listed mutant names a line of ``module`` (a path from the repository root) as written,
    a different mutated line, and a reason; and that no mutant is listed twice."""
    lines = {ln.strip() for ln in (ROOT / module).read_text().splitlines()}
    seen = set()
    for orig, mutated, why in equivalents:
        assert orig in lines, f"{module}: no line reads {orig!r} any more; update EQUIVALENT_MUTANTS"
        assert mutated.strip() and mutated != orig, f"{module}: {orig!r}: the mutant must differ from the line"
        assert len(why) > 20, f"{module}: {orig!r} -> {mutated!r}: say why the mutant is equivalent"
        assert (orig, mutated) not in seen, f"{module}: {orig!r} -> {mutated!r} is listed twice"
        seen.add((orig, mutated))
