"""tools/mutation/run.py after the mutated module changed: --rerun-survivors points each survivor at the occurrence
that makes the same mutant of the module as it is now (cosmic-ray applies a mutant by occurrence number, so a line
added above would otherwise re-run another mutant under the old one's name), and leaves one whose line is gone as
it was; and --sample draws the same mutants of the same code from a new database, whose job ids are random."""

from __future__ import annotations

import difflib
import random
import sqlite3
from pathlib import Path

import pytest

pytest.importorskip("toml", reason="tools/mutation/run.py reads its sessions with toml (mwomr[mutation])")
pytest.importorskip("cosmic_ray", reason="the remap applies mutants with cosmic-ray (mwomr[mutation])")

from cosmic_ray.mutating import mutate_code
from cosmic_ray.plugins import get_operator

from mutants import load_runner

ROOT = Path(__file__).resolve().parents[2]
run = load_runner("_mutation_run_remap")

OP = "core/ReplaceBinaryOperator_Add_Mul"
BEFORE = "def f(a, b):\n    x = a + 1\n    y = b + 2\n    return x + y\n"


def _diff(src: str, occurrence: int) -> str:
    mutated = mutate_code(src, get_operator(OP)(), occurrence)
    assert mutated is not None
    return "\n".join(difflib.unified_diff(src.split("\n"), mutated.split("\n"), "a", "b", lineterm=""))


def _db(path: Path, src: str, survivors: list[int], killed: list[int]) -> Path:
    """A session database as cosmic-ray leaves it (the columns run.py reads), the mutants of ``src``."""
    con = sqlite3.connect(path)
    with con:
        con.execute("CREATE TABLE mutation_specs (module_path, operator_name, operator_args, occurrence, "
                    "start_pos_row, end_pos_row, job_id PRIMARY KEY)")
        con.execute("CREATE TABLE work_results (worker_outcome, output, test_outcome, diff, job_id PRIMARY KEY)")
        for occ in survivors + killed:
            con.execute("INSERT INTO mutation_specs VALUES ('m.py', ?, '\"{}\"', ?, ?, ?, ?)",
                        (OP, occ, 2 + occ, 2 + occ, f"job{occ}"))
            outcome = "SURVIVED" if occ in survivors else "KILLED"
            con.execute("INSERT INTO work_results VALUES ('NORMAL', '', ?, ?, ?)",
                        (outcome, _diff(src, occ), f"job{occ}"))
    con.close()
    return path


def _specs(db: Path) -> dict[str, tuple[int, int]]:
    """job -> (occurrence, start row), after checking that each spec ends on its start row (one-line mutants)."""
    con = sqlite3.connect(db)
    try:
        rows = con.execute("SELECT job_id, occurrence, start_pos_row, end_pos_row FROM mutation_specs").fetchall()
        assert all(r == e for _, _, r, e in rows)
        return {j: (o, r) for j, o, r, _ in rows}
    finally:
        con.close()


def test_a_survivor_follows_its_line_when_a_line_is_added_above(tmp_path):
    """`y = b + 2` is occurrence 1; a new first line with a + makes it 2. The survivor moves to 2, so that the
    re-run mutates the same line the same way; the untouched killed one keeps its number."""
    db = _db(tmp_path / "s.sqlite", BEFORE, survivors=[1], killed=[0])
    want = run.Survivor(OP, 1, 3, _diff(BEFORE, 1)).key()
    after = "Z = 1 + 1\n" + BEFORE
    (tmp_path / "m.py").write_text(after)
    notes = run.remap_survivors(db, tmp_path / "m.py")
    assert len(notes) == 1 and "#1 (line 3) is #2 (line 4) now" in notes[0]
    assert _specs(db) == {"job1": (2, 4), "job0": (0, 2)}
    assert run._mutant_key(after, get_operator(OP)(), 2) == want
    assert run._mutant_key(after, get_operator(OP)(), 1) != want  # the old number would mutate another line
    assert run.reset_survivors(db) == 1


def test_an_unchanged_module_moves_nothing(tmp_path):
    db = _db(tmp_path / "s.sqlite", BEFORE, survivors=[0, 2], killed=[1])
    (tmp_path / "m.py").write_text(BEFORE)
    assert run.remap_survivors(db, tmp_path / "m.py") == []
    assert _specs(db) == {"job0": (0, 2), "job1": (1, 3), "job2": (2, 4)}


def test_a_survivor_whose_line_is_gone_is_left_survived_and_named(tmp_path):
    db = _db(tmp_path / "s.sqlite", BEFORE, survivors=[1], killed=[])
    (tmp_path / "m.py").write_text(BEFORE.replace("    y = b + 2\n", "    y = b * 2\n"))
    notes = run.remap_survivors(db, tmp_path / "m.py")
    assert len(notes) == 1 and "no such mutant now" in notes[0]
    assert run.reset_survivors(db) == 0  # not made pending: it would run another mutant
    t = run.tally("s", {"module-path": "m.py"}, db)
    assert t.survived == 1 and t.pending == 0


def test_the_draw_does_not_depend_on_the_random_job_ids(tmp_path):
    """Two databases of the same mutants, their job ids shuffled as cosmic-ray's uuid4 ids are: the same seed keeps
    the same (operator, occurrence) pairs; another seed keeps others."""
    def draw(name: str, ids: list[str], seed: int) -> set[tuple[str, int]]:
        db = tmp_path / name
        con = sqlite3.connect(db)
        with con:
            con.execute("CREATE TABLE mutation_specs (operator_name, occurrence, start_pos_row, job_id PRIMARY KEY)")
            con.execute("CREATE TABLE work_results (worker_outcome, output, test_outcome, diff, job_id PRIMARY KEY)")
            for i, job in enumerate(ids):
                con.execute("INSERT INTO mutation_specs VALUES (?, ?, ?, ?)", (f"core/Op{i % 3}", i // 3, i, job))
        con.close()
        run.sample(db, {"module-path": "m.py"}, 20, seed)
        con = sqlite3.connect(db)
        try:
            return set(con.execute("SELECT m.operator_name, m.occurrence FROM mutation_specs m LEFT JOIN "
                                   "work_results r ON r.job_id = m.job_id WHERE r.job_id IS NULL").fetchall())
        finally:
            con.close()

    ids = [f"{random.Random(k).getrandbits(128):032x}" for k in range(120)]
    shuffled = [f"{random.Random(1000 + k).getrandbits(128):032x}" for k in range(120)]
    a, b = draw("a.sqlite", ids, 26), draw("b.sqlite", shuffled, 26)
    assert len(a) == 20 and a == b
    assert draw("c.sqlite", ids, 25) != a


def test_the_timeout_is_raised_to_three_times_the_unmutated_tests_time_and_never_lowered(tmp_path):
    """A timeout counts as a kill: on a loaded machine where the unmutated tests take longer than the configured
    timeout, every mutant would be killed. The session's copy of the configuration gets 3 x the measured time."""
    import toml

    src = ROOT / "tools" / "mutation" / "localization.toml"
    configured = toml.load(src)["cosmic-ray"]["timeout"]
    assert run.write_session_config(src, tmp_path / "a.toml", 300.0) == 900.0
    got = toml.load(tmp_path / "a.toml")["cosmic-ray"]
    assert got["timeout"] == 900.0 and got["test-command"] == toml.load(src)["cosmic-ray"]["test-command"]
    assert run.write_session_config(src, tmp_path / "b.toml", 1.0) == configured
    assert toml.load(tmp_path / "b.toml")["cosmic-ray"]["filters"] == toml.load(src)["cosmic-ray"]["filters"]


def test_a_gone_survivor_is_counted_apart_from_the_open_ones_in_the_report(tmp_path):
    db = _db(tmp_path / "s.sqlite", BEFORE, survivors=[1, 2], killed=[0])
    (tmp_path / "m.py").write_text(BEFORE.replace("    y = b + 2\n", "    y = b * 2\n"))
    run.remap_survivors(db, tmp_path / "m.py")
    t = run.tally("s", {"module-path": "m.py"}, db)
    assert (t.survived, t.gone, t.equivalent) == (2, 1, 0)
    text = run.render([t])
    assert "1 of a line no longer in the module, 1 not explained" in text
    assert text.count("NOT EXPLAINED") == 1 and text.count("gone: the module no longer has this line") == 1


def test_combine_counts_the_killed_of_the_non_equivalent_per_folder_and_together(tmp_path, capsys):
    """Two folders (samples) of one session: killed / (completed - equivalent - gone) in each and summed; a folder
    without the session's database shows '-'; a missing folder is one line and exit 2."""
    a, b, c = tmp_path / "a", tmp_path / "b", tmp_path / "c"
    for d in (a, b, c):
        d.mkdir()
    _db(a / "drivetrain.sqlite", BEFORE, survivors=[1], killed=[0, 2])
    _db(b / "drivetrain.sqlite", BEFORE, survivors=[], killed=[0, 1, 2])
    cfgs = run.sessions(["drivetrain"])
    text = run.combine(cfgs, [a, b, c])
    assert "| drivetrain | host_sim/drivetrain.py | 2 / 3 (67 %, < 90 %) | 3 / 3 (100 %) | - | 5 / 6 (83 %, < 90 %) |" \
        in text
    assert run.main(["--combine", str(tmp_path / "nope")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no results folder" in err


def test_with_timeouts_the_mutants_killed_by_a_timeout_run_again(tmp_path, capsys):
    """A timeout counts as a kill, but on a loaded machine the unmutated tests alone can outlast it: with
    ``--with-timeouts`` those mutants are remapped and made pending like the survivors; without, they stay."""
    db = _db(tmp_path / "s.sqlite", BEFORE, survivors=[], killed=[0, 1])
    con = sqlite3.connect(db)
    with con:
        con.execute("UPDATE work_results SET output = 'timeout' WHERE job_id = 'job1'")
    con.close()
    assert run.tally("s", {"module-path": "m.py"}, db).timeout == 1
    after = "Z = 1 + 1\n" + BEFORE
    (tmp_path / "m.py").write_text(after)
    assert run.remap_survivors(db, tmp_path / "m.py") == []  # a timeout is not a survivor
    assert run.reset_survivors(db) == 0
    notes = run.remap_survivors(db, tmp_path / "m.py", timeouts=True)
    assert len(notes) == 1 and "#1 (line 3) is #2 (line 4) now" in notes[0]
    assert run.reset_survivors(db, timeouts=True) == 1
    t = run.tally("s", {"module-path": "m.py"}, db)
    assert (t.killed, t.timeout, t.pending) == (1, 0, 1)
    assert run.main(["--with-timeouts"]) == 2
    assert capsys.readouterr().err.startswith("mutation: --with-timeouts: only with --rerun-survivors")
