"""Run the cosmic-ray mutation sessions of the hot path, two at a time, each in its own scratch copy of the tree.

Usage (from the repository root; ``run.sh`` sets up ./.venv first)::

    python tools/mutation/run.py [--jobs 2] [--out out/mutation] [SESSION ...]     # fresh sessions
    python tools/mutation/run.py --resume [SESSION ...]             # finish an interrupted run
    python tools/mutation/run.py --rerun-survivors [SESSION ...]    # after adding tests: only the survivors
    python tools/mutation/run.py --rerun-survivors --with-timeouts  # and the mutants killed by a timeout
    python tools/mutation/run.py --report [SESSION ...]             # re-read the databases
    python tools/mutation/run.py --combine A --combine B [SESSION ...]   # killed share per session, both samples
    python tools/mutation/run.py --sample 50 [--seed 25] [SESSION ...]   # a seeded random 50 of each session's

``--sample N`` runs, of each fresh session, N mutants drawn at random (seeded: the same N of the same code every
time); the others are recorded as not sampled (``SKIPPED``, output ``not sampled``) and counted apart. The killed
share of a sample estimates the module's; the summary says it is a sample. A later ``--resume`` does not run the
others: start the session again without ``--sample`` for the whole set.

A session is one ``tools/mutation/<name>.toml``: a cosmic-ray configuration that mutates one module and runs
that module's own tests, with the Hypothesis profile ``mutation`` (tests/conftest.py). Without names, every
session runs, in name order. Each mutant's timeout (a timeout counts as a kill) is the session's, or three times
the unmutated tests' time measured just before, when that is longer (:func:`write_session_config`). Survivors that
a test module argues equivalent (``EQUIVALENT_MUTANTS``, see tests/mutants.py) are counted apart.

Why copies: cosmic-ray writes each mutant into the module file on disk and puts the original back afterwards.
Two sessions must not share a tree, and a run that is killed must not leave a mutant in the work tree. Each
session therefore gets a copy of the tree (the tracked and the untracked-but-not-ignored files, so uncommitted
tests count) in ``<scratch>/<session>/mwomr``; its test command puts ``..`` first on ``PYTHONPATH``, so
``import mwomr`` finds the copy rather than the editable install (whose finder comes after ``sys.path``). The
driver checks that before it starts, and checks that the unmutated tests pass in the copy.

Results: ``<out>/<session>.sqlite`` (cosmic-ray's session database: ``cr-report``, ``cr-html`` read it),
``<out>/summary.md`` (the per-module table and every surviving mutant with its reason) and ``<out>/summary.json``.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import random
import re
import shlex
import shutil
import sqlite3
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import toml  # type: ignore[import-untyped]  # cosmic-ray's own dependency, untyped: read the configs as it does

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent.parent


@dataclass
class Survivor:
    """One mutant whose tests passed."""

    operator: str
    occurrence: int
    line: int
    diff: str
    equivalent: str = ""  # the argument, when the session's tests list the mutant in EQUIVALENT_MUTANTS
    gone: bool = False  # its line is no longer in the module (remap_survivors): not a mutant of the code as it is

    def lines(self) -> tuple[str, str]:
        """The mutated line as written and as the mutant writes it (stripped), from the diff."""
        old = [x[1:].strip() for x in self.diff.splitlines() if x.startswith("-") and not x.startswith("---")]
        new = [x[1:].strip() for x in self.diff.splitlines() if x.startswith("+") and not x.startswith("+++")]
        return " / ".join(old), " / ".join(new)

    def key(self) -> tuple[str, str]:
        """:meth:`lines` without any white space: cosmic-ray re-spaces what it mutates (``[ 1, 0]``, ``- 2``)."""
        return tuple("".join(x.split()) for x in self.lines())  # type: ignore[return-value]


@dataclass
class Tally:
    """One session's figures. ``timeout`` mutants are also killed (cosmic-ray's rule); kept apart here."""

    session: str
    module: str
    mutants: int = 0
    killed: int = 0
    survived: int = 0  # all survivors, the equivalent ones included
    equivalent: int = 0  # survivors argued equivalent in the tests' EQUIVALENT_MUTANTS
    gone: int = 0  # survivors whose line the module no longer has (remap_survivors); not counted as open
    timeout: int = 0
    incompetent: int = 0
    pending: int = 0
    unsampled: int = 0  # left out by ``--sample``: neither run nor counted in ``mutants``
    wall_s: float = 0.0
    survivors: list[Survivor] = field(default_factory=list)

    @property
    def killed_pct(self) -> float:
        done = self.killed + self.timeout + self.survived + self.incompetent
        return 100.0 * (self.killed + self.timeout) / done if done else float("nan")


def sessions(names: list[str]) -> list[Path]:
    """The session configurations to run, by name (all of them when ``names`` is empty)."""
    found = {p.stem: p for p in sorted(HERE.glob("*.toml"))}
    if not names:
        return list(found.values())
    unknown = [n for n in names if n not in found]
    if unknown:
        raise SystemExit(f"mutation: unknown session(s) {', '.join(unknown)}; known: {', '.join(found)}")
    return [found[n] for n in names]


def copy_tree(dst: Path) -> None:
    """Copy the tracked and the untracked-but-not-ignored files of the work tree into ``dst``."""
    files = subprocess.run(
        ["git", "-C", str(ROOT), "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
        check=True, capture_output=True,
    ).stdout.decode().split("\0")
    for rel in filter(None, files):
        src = ROOT / rel
        if src.is_file():  # a file deleted but not yet staged is still listed
            (dst / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst / rel)


def test_files(cfg: dict[str, Any]) -> list[Path]:
    """The test files a session's test command names."""
    return [ROOT / w for w in shlex.split(cfg["test-command"]) if w.startswith("tests/") and w.endswith(".py")]


def equivalents(cfg: dict[str, Any]) -> dict[tuple[str, str], str]:
    """(line, mutated line), white space removed -> argument, from the ``EQUIVALENT_MUTANTS`` of the session's
    test modules (``tests/mutants.py`` describes them)."""
    # tests/ for ``mutants``; the root for a test module that imports a sibling as ``tests.<layer>.<module>``.
    # And each test file's own folder, for one that imports a sibling by its bare name (as pytest's rootdir-less
    # insertion lets it).
    extra = [str(ROOT / "tests"), str(ROOT)] + sorted({str(p.parent) for p in test_files(cfg)})
    sys.path[:0] = extra
    try:
        out: dict[tuple[str, str], str] = {}
        for path in test_files(cfg):
            spec = importlib.util.spec_from_file_location(f"_mutation_{path.stem}", path)
            assert spec is not None and spec.loader is not None
            mod = importlib.util.module_from_spec(spec)
            spec.loader.exec_module(mod)
            for orig, mutated, why in getattr(mod, "EQUIVALENT_MUTANTS", ()):
                out[("".join(orig.split()), "".join(mutated.split()))] = why
        return out
    finally:
        for x in extra:
            sys.path.remove(x)


def excluded(cfg: dict[str, Any]) -> re.Pattern[str] | None:
    """The operators the session's operators-filter leaves out, as cosmic-ray matches them."""
    pats = cfg.get("filters", {}).get("operators-filter", {}).get("exclude-operators", [])
    return re.compile("|".join(f"(?:{p})" for p in pats)) if pats else None


def tally(session: str, cfg: dict[str, Any], db: Path, equiv: dict[tuple[str, str], str] | None = None) -> Tally:
    """Read a cosmic-ray session database into a :class:`Tally` (timeouts apart from the other kills), the
    survivors labelled with ``equiv`` (:func:`equivalents`). Mutants of operators the configuration leaves out
    are not counted, whether or not an earlier run executed them."""
    equiv = equiv or {}
    skip = excluded(cfg)
    t = Tally(session, cfg["module-path"])
    con = sqlite3.connect(db)
    try:
        rows = con.execute(
            "SELECT m.operator_name, m.occurrence, m.start_pos_row, r.worker_outcome, r.test_outcome, r.output, "
            "r.diff FROM mutation_specs m LEFT JOIN work_results r ON r.job_id = m.job_id "
            "ORDER BY m.start_pos_row, m.operator_name, m.occurrence"
        ).fetchall()
    finally:
        con.close()
    for op, occ, line, worker, test, output, diff in rows:
        if skip is not None and skip.match(op):
            continue
        t.mutants += 1
        if worker is None:
            t.pending += 1
        elif worker.lower() == "skipped":
            t.mutants -= 1  # filtered out by a cosmic-ray filter, or by --sample: not a mutant of this run
            t.unsampled += output == NOT_SAMPLED
        elif worker.lower() != "normal" or test.lower() == "incompetent":
            t.incompetent += 1
        elif test.lower() == "killed":
            if output == "timeout":
                t.timeout += 1
            else:
                t.killed += 1
        else:
            t.survived += 1
            sv = Survivor(op.removeprefix("core/"), occ, line, diff or "")
            sv.equivalent = equiv.get(sv.key(), "")
            sv.gone = not sv.equivalent and (output or "").startswith(GONE)
            t.equivalent += bool(sv.equivalent)
            t.gone += sv.gone
            t.survivors.append(sv)
    return t


NOT_SAMPLED = "not sampled"  # the output of a mutant that --sample left out
GONE = "gone:"  # how the output of a survivor whose line is no longer in the module starts (remap_survivors)


def sample(db: Path, cfg: dict[str, Any], n: int, seed: int) -> int:
    """Keep ``n`` of the session's pending mutants, drawn at random with ``seed``; record the rest as not sampled.
    Returns how many were left out.

    The draw is from the mutants in the order of (operator, occurrence), not of their job ids: ``cosmic-ray init``
    gives each job a random id (uuid4), so an order by id would draw other mutants from every new database, seed
    or no seed. In this order the same seed draws the same mutants of the same code."""
    skip = excluded(cfg)
    con = sqlite3.connect(db)
    try:
        rows = con.execute(
            "SELECT m.job_id, m.operator_name FROM mutation_specs m LEFT JOIN work_results r ON r.job_id = m.job_id "
            "WHERE r.job_id IS NULL ORDER BY m.operator_name, m.occurrence, m.start_pos_row, m.job_id").fetchall()
        ids = [job for job, op in rows if skip is None or not skip.match(op)]
        keep = set(random.Random(seed).sample(ids, min(n, len(ids))))
        out = [job for job in ids if job not in keep]
        with con:
            con.executemany("INSERT INTO work_results (worker_outcome, output, test_outcome, diff, job_id) "
                            "VALUES ('SKIPPED', ?, NULL, NULL, ?)", [(NOT_SAMPLED, job) for job in out])
    finally:
        con.close()
    return len(out)


def _positions(source: str, operator: Any) -> list[int]:
    """The source row of each occurrence of ``operator`` in ``source``, in cosmic-ray's occurrence order."""
    # cosmic-ray (untyped) only where it runs: --report needs no import of it
    from cosmic_ray.ast import Visitor, get_ast  # type: ignore[import-untyped]

    rows: list[int] = []

    class Positions(Visitor):  # type: ignore[misc]  # cosmic-ray is untyped
        def visit(self, node: Any) -> Any:
            rows.extend(start[0] for start, _ in operator.mutation_positions(node))
            return node

    Positions().walk(get_ast(source))
    return rows


def _mutant_key(source: str, operator: Any, occurrence: int) -> tuple[str, str] | None:
    """:meth:`Survivor.key` of the mutant ``occurrence`` of ``operator`` in ``source`` (None: no such mutant)."""
    import difflib

    from cosmic_ray.mutating import mutate_code  # type: ignore[import-untyped]

    mutated = mutate_code(source, operator, occurrence)
    if mutated is None:
        return None
    diff = "\n".join(difflib.unified_diff(source.split("\n"), mutated.split("\n"), "a", "b", lineterm=""))
    return Survivor("", occurrence, 0, diff).key()


def remap_survivors(db: Path, module: Path, timeouts: bool = False) -> list[str]:
    """Point each survivor of ``db`` at the occurrence that makes the same mutant of ``module`` as it is now.

    cosmic-ray applies a mutant by its operator's occurrence number in the module, so after an edit of the
    module (a line added or removed above it) the same number mutates another place, and a re-run would test
    another mutant under the old one's name. Each survivor's diff gives its line as written and as mutated; when
    its occurrence no longer makes that change, the occurrence of the same operator that does (the one nearest its
    old row) takes its place in ``mutation_specs``. A survivor whose line is gone is left as it was (survived) and
    reported. ``timeouts``: the mutants killed by a timeout too (see :func:`reset_survivors`). Returns one line per
    survivor moved or gone."""
    import cosmic_ray.plugins  # type: ignore[import-untyped]

    source = module.read_text(encoding="utf-8")
    src_rows = ["".join(x.split()) for x in source.split("\n")]
    con = sqlite3.connect(db)
    notes: list[str] = []
    try:
        rows = con.execute(
            "SELECT m.job_id, m.operator_name, m.operator_args, m.occurrence, m.start_pos_row, r.diff "
            "FROM mutation_specs m JOIN work_results r ON r.job_id = m.job_id "
            "WHERE lower(r.test_outcome) = 'survived'" + (" OR r.output = 'timeout'" if timeouts else "")).fetchall()
        for job, op, op_args, occ, row, diff in rows:
            want = Survivor(op, occ, row, diff or "").key()
            args = json.loads(op_args or "{}")
            args = json.loads(args) if isinstance(args, str) else args  # stored as a JSON string of JSON
            operator = cosmic_ray.plugins.get_operator(op)(**args)
            if _mutant_key(source, operator, occ) == want:
                continue
            where = _positions(source, operator)
            cands = sorted((abs(r - row), o, r) for o, r in enumerate(where) if src_rows[r - 1] in want[0])
            hit = next(((o, r) for _, o, r in cands if _mutant_key(source, operator, o) == want), None)
            if hit is None:
                notes.append(f"{module.name}: {op} #{occ} (line {row}) `{want[0]}`: no such mutant now; left as it was")
                con.execute("UPDATE work_results SET output = ? WHERE job_id = ?",
                            (f"{GONE} the line is no longer in the module", job))
                continue
            with con:
                # The end row moves with the start (cosmic-ray refuses a spec that ends before it starts).
                con.execute("UPDATE mutation_specs SET occurrence = ?, start_pos_row = ?, "
                            "end_pos_row = end_pos_row + ? WHERE job_id = ?", (hit[0], hit[1], hit[1] - row, job))
            notes.append(f"{module.name}: {op} #{occ} (line {row}) is #{hit[0]} (line {hit[1]}) now")
        con.commit()
    finally:
        con.close()
    return notes


def reset_survivors(db: Path, timeouts: bool = False) -> int:
    """Make the surviving mutants of a session pending again (with ``timeouts``, the ones killed by a timeout too:
    a run on a loaded machine can time out a mutant that its tests would pass); return how many.

    After tests were only added (no production code changed), the mutants killed before are still killed: the
    test that failed for each is still there and, with the derandomised Hypothesis profile, draws the same
    examples. So re-running the survivors alone gives the figures a full run would.
    """
    con = sqlite3.connect(db)
    try:
        with con:
            n = con.execute("DELETE FROM work_results WHERE (lower(test_outcome) = 'survived' "
                            "AND (output IS NULL OR output NOT LIKE ?)) OR (? AND output = 'timeout')",
                            (GONE + "%", timeouts)).rowcount
    finally:
        con.close()
    return n


def prepare(cfg_path: Path, out: Path, scratch: Path, mode: str, env: dict[str, str],
            n_sample: int | None = None, seed: int = 25) -> int:
    """Copy the tree for one session, check the copy, and create (``mode`` "fresh") or reuse ("resume",
    "survivors") the session database; return the mutants still to run."""
    name = cfg_path.stem
    cfg = toml.load(cfg_path)["cosmic-ray"]
    module = cfg["module-path"]
    db = (out / f"{name}.sqlite").resolve()
    if mode != "fresh" and not db.exists():
        raise SystemExit(f"mutation: {name}: no session database {db} to {mode}; run it without --{mode} first")
    work = scratch / name / "mwomr"
    work.mkdir(parents=True)
    copy_tree(work)
    # The copy, not the editable install, must be what the tests import.
    probe = subprocess.run(
        ["env", "PYTHONPATH=..", sys.executable, "-c",
         f"import mwomr.{module[:-3].replace('/', '.')} as m; print(m.__file__)"],
        cwd=work, env=env, capture_output=True, text=True,
    )
    if probe.returncode != 0 or not Path(probe.stdout.strip()).resolve().is_relative_to(work.resolve()):
        raise RuntimeError(f"{name}: the copy does not import its own module: {probe.stdout}{probe.stderr}")
    t0 = time.monotonic()
    base = subprocess.run(shlex.split(cfg["test-command"]), cwd=work, env=env, capture_output=True, text=True)
    base_s = time.monotonic() - t0
    if base.returncode != 0:
        raise RuntimeError(f"{name}: the unmutated tests fail in the copy:\n{base.stdout[-3000:]}")
    write_session_config(cfg_path, scratch / name / "session.toml", base_s)
    if mode == "fresh":
        (out / f"{name}.wall_s").unlink(missing_ok=True)
        (out / f"{name}.log").unlink(missing_ok=True)
        subprocess.run(["cosmic-ray", "init", str(cfg_path), str(db)], cwd=work, env=env, check=True,
                       capture_output=True)
        if excluded(cfg) is not None:
            subprocess.run(["cr-filter-operators", str(db), str(cfg_path)], cwd=work, env=env, check=True,
                           capture_output=True)
        if n_sample is not None:
            sample(db, cfg, n_sample, seed)
    elif mode in ("survivors", "survivors+timeouts"):
        (out / f"{name}.wall_s").unlink(missing_ok=True)  # the figure is then this re-run's own time
        timeouts = mode == "survivors+timeouts"
        for note in remap_survivors(db, ROOT / module, timeouts):
            print(f"mutation: {name}: {note}", flush=True)
        reset_survivors(db, timeouts)
    return tally(name, cfg, db).pending


TIMEOUT_FACTOR = 3.0  # a mutant's tests may run this many times the unmutated tests' time before it is a timeout


def write_session_config(cfg_path: Path, dst: Path, base_s: float) -> float:
    """Write the session's configuration for ``cosmic-ray exec`` to ``dst``, its per-mutant timeout raised to
    :data:`TIMEOUT_FACTOR` times ``base_s`` (the unmutated tests' time, measured just before) when that is longer
    than the configured one; return the timeout [s].

    A timeout counts as a kill. On a loaded machine the unmutated tests alone can outlast the configured timeout
    (localization's took 300 s at a load average of 9 against its 60 s), and then every mutant, the survivors
    too, would be counted as killed."""
    full = toml.load(cfg_path)
    cr = full["cosmic-ray"]
    cr["timeout"] = max(float(cr["timeout"]), round(TIMEOUT_FACTOR * base_s, 1))
    dst.write_text(toml.dumps(full))
    return float(cr["timeout"])


def execute(cfg_path: Path, out: Path, scratch: Path, env: dict[str, str]) -> Tally:
    """Run one prepared session's pending mutants in its copy; return its figures (wall time included)."""
    name = cfg_path.stem
    cfg = toml.load(cfg_path)["cosmic-ray"]
    db = (out / f"{name}.sqlite").resolve()
    t0 = time.monotonic()
    with (out / f"{name}.log").open("a") as log:
        subprocess.run(["cosmic-ray", "exec", str(scratch / name / "session.toml"), str(db)],
                       cwd=scratch / name / "mwomr", env=env, check=True, stdout=log, stderr=subprocess.STDOUT)
    t = tally(name, cfg, db, equivalents(cfg))
    t.wall_s = time.monotonic() - t0 + previous_wall(out, name)
    (out / f"{name}.wall_s").write_text(f"{t.wall_s:.1f}\n")
    return t


def previous_wall(out: Path, name: str) -> float:
    """The wall time [s] recorded for a session so far (a resumed session adds to it)."""
    p = out / f"{name}.wall_s"
    return float(p.read_text()) if p.exists() else 0.0


def render(tallies: list[Tally]) -> str:
    """The per-module table, the total and every surviving mutant with its diff and reason, as markdown."""
    fields = ("mutants", "killed", "timeout", "survived", "equivalent", "gone", "incompetent", "pending",
              "unsampled")
    lines = [
        "| session | module | " + " | ".join(fields) + " | killed % | wall [s] |",
        "| --- | --- | " + " | ".join("---:" for _ in fields) + " | ---: | ---: |",
    ]
    tot = Tally("total", "")
    for t in tallies:
        lines.append(f"| {t.session} | {t.module} | " + " | ".join(str(getattr(t, f)) for f in fields)
                     + f" | {t.killed_pct:.1f} | {t.wall_s:.0f} |")
        for f in (*fields, "wall_s"):
            setattr(tot, f, getattr(tot, f) + getattr(t, f))
    lines.append("| **total** | | " + " | ".join(str(getattr(tot, f)) for f in fields)
                 + f" | {tot.killed_pct:.1f} | {tot.wall_s:.0f} |")
    lines += ["", "killed % = (killed + timeout) / completed mutants; survived includes the equivalent ones "
              "(argued in the tests' EQUIVALENT_MUTANTS) and the gone ones (of a line the module no longer has); "
              "unsampled = left out by --sample (a session with any is a seeded random sample of its module's "
              "mutants, and its killed % an estimate); wall = the session's own time."]
    for t in tallies:
        if t.survivors:
            n_open = t.survived - t.equivalent - t.gone
            gone = f", {t.gone} of a line no longer in the module" if t.gone else ""
            lines += ["", f"## Survivors in {t.module} ({t.survived}: {t.equivalent} equivalent{gone}, {n_open} not "
                      "explained)", ""]
            for sv in sorted(t.survivors, key=lambda sv: (bool(sv.equivalent), sv.gone, sv.line)):
                old, new = sv.lines()
                why = (f"equivalent: {sv.equivalent}" if sv.equivalent else "gone: the module no longer has this line, "
                       "so this is no mutant of it as it is" if sv.gone else "NOT EXPLAINED")
                lines.append(f"- line {sv.line} {sv.operator}: `{old}` -> `{new}`; {why}")
    return "\n".join(lines) + "\n"


def combine(cfgs: list[Path], dirs: list[Path]) -> str:
    """Per session, the mutants killed of those not argued equivalent in each results folder (each a sample, say)
    and in all of them together, as a markdown table; ``< 90 %`` marks a share under the goal."""
    head = " | ".join(d.name for d in dirs)
    lines = [f"| session | module | {head} | together |", "| --- | --- | " + " | ".join(["---:"] * (len(dirs) + 1))
             + " |"]

    def cell(k: int, n: int) -> str:
        pct = 100.0 * k / n if n else float("nan")
        return f"{k} / {n} ({pct:.0f} %{', < 90 %' if pct < 90.0 else ''})"

    for c in cfgs:
        cfg = toml.load(c)["cosmic-ray"]
        equiv = equivalents(cfg)
        cells, tot_k, tot_n = [], 0, 0
        for d in dirs:
            db = d / f"{c.stem}.sqlite"
            if not db.exists():
                cells.append("-")
                continue
            t = tally(c.stem, cfg, db, equiv)
            k = t.killed + t.timeout
            n = k + t.survived + t.incompetent - t.equivalent - t.gone
            cells.append(cell(k, n) + (f", {t.pending} pending" if t.pending else ""))
            tot_k, tot_n = tot_k + k, tot_n + n
        if any(x != "-" for x in cells):
            lines.append(f"| {c.stem} | {cfg['module-path']} | " + " | ".join(cells) + f" | {cell(tot_k, tot_n)} |")
    return "\n".join(lines) + "\n"


def loadavg() -> str:
    """The 1, 5 and 15 min load averages, from /proc/loadavg ("?" where there is none)."""
    try:
        return " ".join(Path("/proc/loadavg").read_text().split()[:3])
    except OSError:
        return "?"


def run_one(cfg_path: Path, out: Path, scratch: Path, mode: str, env: dict[str, str], n_sample: int | None,
            seed: int) -> Tally:
    """:func:`prepare` and :func:`execute` one session, with a line of progress before and after."""
    name = cfg_path.stem
    n = prepare(cfg_path, out, scratch, mode, env, n_sample, seed)
    timeout = toml.load(scratch / name / "session.toml")["cosmic-ray"]["timeout"]
    print(f"mutation: {name}: {n} mutant(s) to run, timeout {timeout} s, {time.strftime('%H:%M:%S', time.gmtime())}"
          f" UTC, load {loadavg()}", flush=True)
    t = execute(cfg_path, out, scratch, env)
    print(f"mutation: {name}: done, {t.killed + t.timeout} of {t.mutants} killed ({t.timeout} by timeout), "
          f"{t.survived} survived ({t.equivalent} equivalent), {t.wall_s:.0f} s, "
          f"{time.strftime('%H:%M:%S', time.gmtime())} UTC, load {loadavg()}", flush=True)
    return t


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("session", nargs="*", help="session names (tools/mutation/<name>.toml); default all")
    ap.add_argument("--jobs", type=int, default=2, help="sessions at once (default 2: this machine's cores)")
    how = ap.add_mutually_exclusive_group()
    how.add_argument("--resume", action="store_true", help="continue the sessions' pending mutants")
    how.add_argument("--rerun-survivors", action="store_true",
                     help="run only the mutants that survived last time (after adding tests; see reset_survivors)")
    how.add_argument("--report", action="store_true", help="only summarise the existing session databases")
    how.add_argument("--combine", type=Path, action="append", metavar="DIR",
                     help="only the killed share of the non-equivalent mutants per session in each results folder "
                     "and together (once per folder: --combine A --combine B; two samples, say)")
    ap.add_argument("--sample", type=int, default=None, metavar="N",
                    help="fresh sessions only: run a seeded random N of each session's mutants (default: all)")
    ap.add_argument("--seed", type=int, default=25, help="the --sample draw's seed (default 25)")
    ap.add_argument("--with-timeouts", action="store_true",
                    help="with --rerun-survivors: the mutants killed by a timeout run again too")
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "mutation", help="results folder")
    a = ap.parse_args(argv)
    if a.jobs < 1:
        print(f"mutation: --jobs {a.jobs}: must be at least 1", file=sys.stderr)
        return 2
    if a.sample is not None and (a.sample < 1 or a.resume or a.rerun_survivors or a.report):
        print(f"mutation: --sample {a.sample}: must be at least 1, and only for fresh sessions", file=sys.stderr)
        return 2
    if a.with_timeouts and not a.rerun_survivors:
        print("mutation: --with-timeouts: only with --rerun-survivors", file=sys.stderr)
        return 2
    cfgs = sessions(a.session)
    if a.combine:
        missing = [str(d) for d in a.combine if not d.is_dir()]
        if missing:
            print(f"mutation: --combine: no results folder {', '.join(missing)}", file=sys.stderr)
            return 2
        print(combine(cfgs, a.combine), end="")
        return 0
    a.out.mkdir(parents=True, exist_ok=True)
    if a.report:
        tallies = []
        for c in cfgs:
            db = a.out / f"{c.stem}.sqlite"
            if db.exists():
                cfg = toml.load(c)["cosmic-ray"]
                t = tally(c.stem, cfg, db, equivalents(cfg))
                t.wall_s = previous_wall(a.out, c.stem)
                tallies.append(t)
    else:
        mode = ("resume" if a.resume else "survivors+timeouts" if a.with_timeouts else "survivors"
                if a.rerun_survivors else "fresh")
        env = dict(os.environ)
        # `python` in the test commands is this interpreter (the venv's), whatever PATH says.
        env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
        env.pop("PYTHONPATH", None)
        t0 = time.monotonic()
        with tempfile.TemporaryDirectory(prefix="mwomr-mutation-") as tmp, \
                ThreadPoolExecutor(max_workers=a.jobs) as pool:
            scratch = Path(tmp)
            # Each session is copied, checked and run in one go, in the order named (all: by name), so that the
            # first one starts without waiting for the others' checks; progress with the load average.
            done = list(pool.map(lambda c: run_one(c, a.out, scratch, mode, env, a.sample, a.seed), cfgs))
        by_name = {t.session: t for t in done}
        tallies = [by_name[c.stem] for c in cfgs]
        print(f"mutation: {len(cfgs)} session(s) in {time.monotonic() - t0:.0f} s wall with {a.jobs} job(s)")
    text = render(tallies)
    (a.out / "summary.md").write_text(text)
    (a.out / "summary.json").write_text(json.dumps(
        [dict(asdict(t), killed_pct=t.killed_pct) for t in tallies], indent=1))
    print(text.split("\n\n## ")[0])
    print(f"survivors and their reasons: {a.out / 'summary.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
