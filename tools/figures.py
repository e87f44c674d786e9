"""The figures the docs quote, rerun: the registry ``docs/figures.toml`` and what recomputes each entry.

Each ``[[figure]]`` of the registry names one deterministic figure as a page prints it (``quoted``: the exact text,
which must stand in ``page``), the command a reader runs to make it (``command``), and how this module recomputes
it (``kind`` and its fields); the recomputed figure is formatted with the entry's ``format`` and must give the
quoted text again, to every printed digit, or within ``tol`` (absolute, in the printed unit) where the entry
allows some. Timing figures (wall times, medians of a benchmark, real-time factors) depend on the machine and its
load: they carry their date and load on their page and are not registered.

Kinds:

* ``run``: one closed-loop run (:func:`~mwomr.tools.runs.runner.run_case`) on the loopback HAL: ``plant``,
  ``scenario``, ``law``, ``seed``, optional ``duration_s`` and ``overrides`` (a table of parameter overrides).
  ``format`` fields: ``x_mm``, ``y_mm``, ``psi_deg`` (true pose, steady-state RMS), ``dr_x_mm``, ``dr_y_mm``,
  ``dr_psi_deg`` (dead-reckoned), ``drift_mm`` (dead reckoning against the truth), ``tv`` (control total
  variation per second), ``saturated_pct``, ``final_state``.
* ``cli``: a ``mwomr`` command line run in this process (``args``; ``{tmp}`` in one is a fresh folder);
  ``pattern`` (a regular expression with named groups, numbers converted) picks the figure from its standard
  output and standard error (one run serves every entry with the same ``args``).
* ``attack``: one row of the bus attack matrix (``mwomr attack``): ``attack`` (its name) and ``secoc``; ``format``
  fields are the row's columns as ``format_table`` prints them: ``row`` (the whole row without its last column).

Run ``python -m mwomr.tools.figures [--id ID ...] [--match GLOB] [--fast]`` to recompute and compare (exit 1 on
a difference); ``tests/tools/test_figures.py`` does the same, the slow entries marked slow. ``--update`` writes
each figure that moved into its page and into the registry's ``quoted`` (and exits 0): the text around a figure
(prose that compares it, a command's printed calibration) is the writer's to reread.
"""

from __future__ import annotations

import contextlib
import fnmatch
import io
import json
import math
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

ROOT = Path(__file__).resolve().parents[1]  # the repository (the package) root
REGISTRY = ROOT / "docs" / "figures.toml"
KINDS = ("run", "cli", "attack")
_NUMBER = re.compile(r"-?\d+(?:\.\d+)?")


class RegistryError(ValueError):
    """An entry of the registry that cannot be checked: the entry's id and what is wrong with it."""


@dataclass(frozen=True)
class Figure:
    """One registered figure (the module docstring says what each field means)."""

    id: str
    page: str
    quoted: str
    kind: str
    command: str
    format: str
    slow: bool = False
    tol: float = 0.0
    spec: dict[str, Any] = field(default_factory=dict)

    def page_text(self, root: Path = ROOT) -> str:
        return (root / self.page).read_text(encoding="utf-8")


def load_registry(path: Path = REGISTRY, root: Path = ROOT) -> list[Figure]:
    """Every entry of the registry, each checked for its fields before anything runs.

    Raises
    ------
    RegistryError
        A missing field, an unknown kind, a repeated id, a page that does not exist.
    """
    if sys.version_info >= (3, 11):
        import tomllib
    else:  # Python < 3.11
        import tomli as tomllib

    doc = tomllib.loads(path.read_text(encoding="utf-8"))
    out: list[Figure] = []
    seen: set[str] = set()
    for raw in doc.get("figure", []):
        entry = dict(raw)
        fid = str(entry.get("id", "?"))
        missing = [k for k in ("id", "page", "quoted", "kind", "command", "format") if k not in entry]
        if missing:
            raise RegistryError(f"figure {fid}: missing {', '.join(missing)}")
        if fid in seen:
            raise RegistryError(f"figure {fid}: the id is used twice")
        seen.add(fid)
        if entry["kind"] not in KINDS:
            raise RegistryError(f"figure {fid}: kind {entry['kind']!r}, not one of {', '.join(KINDS)}")
        if not (root / entry["page"]).is_file():
            raise RegistryError(f"figure {fid}: page {entry['page']} does not exist")
        tol = float(entry.pop("tol", 0.0))
        if not tol >= 0.0:
            raise RegistryError(f"figure {fid}: tol {tol} must be >= 0")
        common = {k: entry.pop(k) for k in ("id", "page", "quoted", "kind", "command", "format")}
        out.append(Figure(**common, slow=bool(entry.pop("slow", False)), tol=tol, spec=entry))
    return out


# -- recomputing -----------------------------------------------------------------------------------------------


def _run_fields(spec: dict[str, Any]) -> dict[str, Any]:
    from .runs.config import load_host_config
    from .runs.runner import run_case

    cfg = load_host_config(None, str(spec.get("plant", "ideal")))
    if spec.get("overrides"):
        cfg = cfg.replace(spec["overrides"])
    m = run_case(cfg, str(spec["scenario"]), str(spec["law"]), seed=int(spec.get("seed", 0)),
                 duration_s=spec.get("duration_s"), keep_telemetry=False, handle_signals=False).metrics
    truth, dr = m["truth"], m["steady_state_rms"]
    return {
        "x_mm": truth["steady_state_rms"]["x_m"] * 1e3, "y_mm": truth["steady_state_rms"]["y_m"] * 1e3,
        "psi_deg": math.degrees(truth["steady_state_rms"]["psi_rad"]),
        "dr_x_mm": dr["x_m"] * 1e3, "dr_y_mm": dr["y_m"] * 1e3, "dr_psi_deg": math.degrees(dr["psi_rad"]),
        "drift_mm": truth["dead_reckoning_drift_m"] * 1e3, "tv": m["control_tv_per_s"],
        "saturated_pct": 100.0 * float(m["saturated_fraction"]), "final_state": m["final_state"],
    }


def _cli_output(args: Sequence[str]) -> str:
    """The standard output, then the standard error (where the commands print their one-line summaries), of
    ``mwomr ARGS`` run in this process; ``{tmp}`` in an argument is a fresh folder."""
    import tempfile

    from .cli.main import main

    out, err = io.StringIO(), io.StringIO()
    with tempfile.TemporaryDirectory(prefix="mwomr-figures-") as d, contextlib.redirect_stdout(out), \
            contextlib.redirect_stderr(err):
        status = main([str(a).replace("{tmp}", d) for a in args])
    return f"{out.getvalue()}\n{err.getvalue()}\n(exit status {status})"


def _cli_fields(spec: dict[str, Any], cache: dict[str, Any]) -> dict[str, Any]:
    key = json.dumps(["cli", spec["args"]])
    if key not in cache:
        cache[key] = _cli_output(spec["args"])
    m = re.search(str(spec["pattern"]), cache[key], re.M)
    if m is None:
        raise RegistryError(f"mwomr {' '.join(spec['args'])}: no match for {spec['pattern']!r}")
    return {k: float(v) if _NUMBER.fullmatch(v) else v for k, v in m.groupdict().items()}


def _attack_rows(secoc: bool) -> dict[str, str]:
    import tempfile

    from .runs.config import load_host_config
    from .studies.attack_matrix import format_table, run_matrix

    with tempfile.TemporaryDirectory(prefix="mwomr-figures-") as d:
        rows = run_matrix(load_host_config(None), Path(d), (secoc,))
    lines = format_table(rows).splitlines()[2:]
    return {r["attack"]: line.rsplit(" | ", 1)[0] + " |" for r, line in zip(rows, lines)}


def _attack_fields(spec: dict[str, Any], cache: dict[str, Any]) -> dict[str, Any]:
    key = json.dumps(["attack", bool(spec["secoc"])])
    if key not in cache:
        cache[key] = _attack_rows(bool(spec["secoc"]))
    rows = cache[key]
    if spec["attack"] not in rows:
        raise RegistryError(f"attack {spec['attack']!r}: not a row of the matrix ({', '.join(rows)})")
    return {"row": rows[spec["attack"]]}


def recompute(fig: Figure, cache: dict[str, Any] | None = None) -> str:
    """The figure as it comes out now, formatted as its page prints it. ``cache`` keeps the runs shared by
    several entries (one run gives the x, y and heading of its row)."""
    cache = {} if cache is None else cache
    if fig.kind == "attack":
        fields = _attack_fields(fig.spec, cache)
    elif fig.kind == "cli":
        fields = _cli_fields(fig.spec, cache)
    else:
        key = json.dumps([fig.kind, fig.spec], sort_keys=True)
        if key not in cache:
            cache[key] = _run_fields(fig.spec)
        fields = cache[key]
    return fig.format.format(**fields)


def differs(fig: Figure, now: str) -> str | None:
    """None when ``now`` gives the quoted text (to every printed digit, or within ``fig.tol`` of each number
    with the words unchanged); else one line saying what the page says and what the run gives."""
    if now == fig.quoted:
        return None
    if fig.tol > 0 and _NUMBER.sub("#", now) == _NUMBER.sub("#", fig.quoted):
        pairs = zip(_NUMBER.findall(now), _NUMBER.findall(fig.quoted))
        if all(abs(float(a) - float(b)) <= fig.tol + 1e-12 for a, b in pairs):  # the printed digits, not a ulp
            return None
    return f"{fig.id} ({fig.page}): the page says {fig.quoted!r}, `{fig.command}` gives {now!r}"


# -- rewriting the quoted figures ---------------------------------------------------------------------------------


def _toml_string(text: str) -> str:
    """``text`` as a TOML basic string (JSON's escapes are TOML's)."""
    return json.dumps(text, ensure_ascii=False)


def set_quoted(registry_text: str, fid: str, quoted: str) -> str:
    """The registry's text with entry ``fid``'s ``quoted`` line replaced; the rest byte for byte as it was.

    Raises
    ------
    RegistryError
        No entry ``fid``, or the entry has no ``quoted = ...`` line of its own.
    """
    lines = registry_text.split("\n")
    start = next((i for i, ln in enumerate(lines) if ln.strip() == f"id = {_toml_string(fid)}"), None)
    if start is None:
        raise RegistryError(f"figure {fid}: no `id = \"{fid}\"` line in the registry")
    for i in range(start + 1, len(lines)):
        if lines[i].startswith("[[figure]]"):
            break
        if lines[i].startswith("quoted = "):
            lines[i] = f"quoted = {_toml_string(quoted)}"
            return "\n".join(lines)
    raise RegistryError(f"figure {fid}: its entry has no `quoted = ...` line")


def update(figs: Sequence[Figure], cache: dict[str, Any] | None = None, registry: Path = REGISTRY,
           root: Path = ROOT) -> list[tuple[Figure, str]]:
    """Recompute ``figs`` and write every one that moved: each place its page holds the old text, and its
    registry entry's ``quoted``. Returns the moved figures with their new text.

    Raises
    ------
    RegistryError
        A quoted text no longer on its page, or two entries quoting the same text on one page that now give
        different texts (one page string cannot hold both); nothing is written then.
    """
    cache = {} if cache is None else cache
    moved: list[tuple[Figure, str]] = []
    new_of: dict[tuple[str, str], str] = {}
    for f in figs:
        now = recompute(f, cache)
        print(f"{'ok' if differs(f, now) is None else 'moved'} {f.id}: {now}", flush=True)
        if differs(f, now) is None:
            continue
        if f.quoted not in f.page_text(root):
            raise RegistryError(f"figure {f.id}: {f.quoted!r} is not on {f.page}")
        key = (f.page, f.quoted)
        if new_of.setdefault(key, now) != now:
            raise RegistryError(f"figure {f.id}: {f.page} quotes {f.quoted!r} for two entries that now differ "
                                f"({new_of[key]!r}, {now!r})")
        moved.append((f, now))
    text = registry.read_text(encoding="utf-8")
    pages: dict[str, str] = {}
    for f, now in moved:
        text = set_quoted(text, f.id, now)
        page = pages.get(f.page, f.page_text(root))
        pages[f.page] = page.replace(f.quoted, now)
    for name, page in pages.items():
        (root / name).write_text(page, encoding="utf-8")
    registry.write_text(text, encoding="utf-8")
    return moved


def main(argv: Sequence[str] | None = None) -> int:
    """Recompute the registry's figures (or ``--id`` ones; ``--fast``: the entries not marked slow) and print
    each difference; exit 1 when one differs, 2 for a bad registry or an unknown id."""
    import argparse

    p = argparse.ArgumentParser(prog="python -m mwomr.tools.figures", description=__doc__.split("\n\n")[0])
    p.add_argument("--id", action="append", default=[], help="only this figure (repeatable)")
    p.add_argument("--match", action="append", default=[], metavar="GLOB",
                   help="only the figures whose id matches this shell pattern, e.g. 'odometry.*' (repeatable)")
    p.add_argument("--fast", action="store_true", help="only the figures not marked slow")
    p.add_argument("--update", action="store_true",
                   help="write each moved figure into its page and the registry (then reread the prose around it)")
    a = p.parse_args(argv)
    try:
        figs = load_registry()
    except (RegistryError, OSError) as e:
        print(f"figures: {e}", file=sys.stderr)
        return 2
    unknown = sorted(set(a.id) - {f.id for f in figs})
    if unknown:
        print(f"figures: --id {', '.join(unknown)}: not in {REGISTRY.name}", file=sys.stderr)
        return 2
    chosen = set(a.id) | {f.id for f in figs for g in a.match if fnmatch.fnmatchcase(f.id, g)}
    unmatched = [g for g in a.match if not any(fnmatch.fnmatchcase(f.id, g) for f in figs)]
    if unmatched:
        print(f"figures: --match {', '.join(unmatched)}: no id of {REGISTRY.name} matches", file=sys.stderr)
        return 2
    figs = [f for f in figs if (not chosen or f.id in chosen) and not (a.fast and f.slow)]
    cache: dict[str, Any] = {}
    if a.update:
        try:
            moved = update(figs, cache)
        except RegistryError as e:
            print(f"figures: {e}", file=sys.stderr)
            return 2
        print(f"{len(moved)} of {len(figs)} figures moved and written; reread the prose of "
              f"{', '.join(sorted({f.page for f, _ in moved})) or 'no page'}")
        return 0
    bad = 0
    for f in figs:
        try:
            msg = differs(f, recompute(f, cache))
        except RegistryError as e:
            print(f"figures: {e}", file=sys.stderr)
            return 2
        print(msg or f"ok {f.id}: {f.quoted}", flush=True)
        bad += msg is not None
    return 1 if bad else 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
