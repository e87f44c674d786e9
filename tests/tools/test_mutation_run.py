"""tools/mutation/run.py's --sample: a seeded random N of a session's mutants run, the rest counted apart, the
operators the session leaves out never drawn; the same seed draws the same mutants, and a smaller N the first of
them (so a sample can be cut down without a new draw)."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import pytest

pytest.importorskip("toml", reason="tools/mutation/run.py reads its sessions with toml (mwomr[mutation])")

from mutants import load_runner

run = load_runner("_mutation_run")

CFG = {"module-path": "m.py", "filters": {"operators-filter": {"exclude-operators": ["core/Dropped$"]}}}


def _db(path: Path, kept: int, dropped: int) -> Path:
    """A cosmic-ray session database as `init` and `cr-filter-operators` leave it (the columns run.py reads)."""
    con = sqlite3.connect(path)
    with con:
        con.execute("CREATE TABLE mutation_specs (operator_name, occurrence, start_pos_row, job_id PRIMARY KEY)")
        con.execute("CREATE TABLE work_results (worker_outcome, output, test_outcome, diff, job_id PRIMARY KEY)")
        for i in range(kept + dropped):
            op = "core/Kept" if i < kept else "core/Dropped"
            con.execute("INSERT INTO mutation_specs VALUES (?, 0, ?, ?)", (op, i, f"job{i:04d}"))
        for i in range(kept, kept + dropped):  # what cr-filter-operators records for a left-out operator
            con.execute("INSERT INTO work_results VALUES ('SKIPPED', 'Filtered operator', NULL, NULL, ?)",
                        (f"job{i:04d}",))
    con.close()
    return path


def _pending(db: Path) -> set[str]:
    con = sqlite3.connect(db)
    try:
        return {j for (j,) in con.execute("SELECT m.job_id FROM mutation_specs m LEFT JOIN work_results r "
                                          "ON r.job_id = m.job_id WHERE r.job_id IS NULL")}
    finally:
        con.close()


def test_a_sample_runs_n_mutants_and_counts_the_rest_apart(tmp_path):
    db = _db(tmp_path / "a.sqlite", kept=300, dropped=50)
    assert run.sample(db, CFG, 40, seed=25) == 260
    picked = _pending(db)
    assert len(picked) == 40 and all(int(j[3:]) < 300 for j in picked)  # never a left-out operator
    t = run.tally("a", CFG, db)
    assert (t.mutants, t.pending, t.unsampled) == (40, 40, 260)
    assert "| 260 |" in run.render([t]) and "seeded random sample" in run.render([t])


def test_the_draw_is_seeded_and_a_smaller_sample_is_its_prefix(tmp_path):
    draws = {}
    for n, seed in ((40, 25), (40, 25), (25, 25), (40, 7)):
        db = _db(tmp_path / f"{n}-{seed}-{len(draws)}.sqlite", kept=300, dropped=50)
        run.sample(db, CFG, n, seed=seed)
        draws.setdefault((n, seed), []).append(_pending(db))
    assert draws[(40, 25)][0] == draws[(40, 25)][1]
    assert draws[(25, 25)][0] < draws[(40, 25)][0]
    assert draws[(40, 7)][0] != draws[(40, 25)][0]


def test_a_sample_larger_than_the_session_keeps_every_mutant(tmp_path):
    db = _db(tmp_path / "s.sqlite", kept=10, dropped=5)
    assert run.sample(db, CFG, 40, seed=25) == 0 and len(_pending(db)) == 10


@pytest.mark.parametrize("argv", [["--sample", "0"], ["--sample", "5", "--resume"], ["--sample", "5", "--report"]])
def test_a_bad_sample_is_one_line_and_exit_2(argv, capsys):
    assert run.main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("mutation: --sample")
