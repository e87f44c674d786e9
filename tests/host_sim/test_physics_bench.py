"""host_sim/physics/bench.py: the faithful world's timing harness (what it reports, and that it refuses bad input
before any run). Its figures are benchmarks, not assertions: nothing here checks a speed."""

from __future__ import annotations

import pytest

pytest.importorskip("mujoco", reason="the physics world needs mujoco (mwomr[physics])")

from mwomr.host_sim.physics import bench

TINY = ["--plant", "mujoco", "--scenario", "circle", "--controller", "ntsm", "--seed", "0", "--duration", "0.01"]


def test_the_summary_is_numpys_median_and_linear_p90():
    """1..10: the median halfway between 5 and 6, the p90 at rank 0.9 * 9 = 8.1 of 0..9, i.e. 9 + 0.1."""
    s = bench.summary([float(x) for x in (7, 1, 10, 3, 2, 9, 4, 8, 6, 5)])
    assert s == {"median": 5.5, "p90": pytest.approx(9.1, abs=1e-12), "n": 10.0}


@pytest.mark.parametrize("argv,says", [
    (["--runs", "0"], "--runs 0: must be >= 1"),
    (["--seed", "-1"], "--seed -1: must be >= 0"),
    (["--duration", "-2"], "--duration -2.0: must be a finite number"),
    (["--duration", "nan"], "--duration nan: must be a finite number"),
    (["--controller", "ntsm,csm"], "--controller 'ntsm,csm': one law"),
    (["--before", "/nonexistent/tree"], "--before /nonexistent/tree: not a checkout"),
])
def test_a_bad_argument_is_one_line_and_exit_2_before_any_run(argv, says, capsys, monkeypatch):
    def no_run(*a, **k):
        raise AssertionError("a run started")

    monkeypatch.setattr(bench, "time_run", no_run)
    with pytest.raises(SystemExit) as exc:
        bench.main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(says), err


def test_a_run_is_timed_and_a_second_checkout_interleaved(tmp_path):
    """Two 10 ms runs, this checkout as the 'before' one too (through the PYTHONPATH link): both timed from their
    metrics.json and the children's rusage, and the ratios of the medians given."""
    said: list[str] = []
    res = bench.compare(TINY, 1, bench.HERE, said.append)
    for name in ("now", "before"):
        (row,) = res[name]["samples"]
        assert 0.0 < row["wall_s"] <= row["process_wall_s"] and row["cpu_s"] > 0.0
        assert res[name]["cpu_s"]["median"] == row["cpu_s"]
    assert set(res["ratio_now_over_before"]) == {"wall_s", "process_wall_s", "cpu_s"}
    assert [line.split()[0] for line in said] == ["now", "before"]
    assert "now / before (medians)" in bench._report(res)


def test_a_failing_run_says_why(tmp_path):
    with pytest.raises(RuntimeError, match="exited 2"):
        bench.time_run(["--plant", "mujoco", "--scenario", "nowhere"], tmp_path / "o")


def test_the_breakdown_splits_the_plants_step_into_mujoco_and_python():
    """Figures per period from CPU time, for this checkout and (the same one again) as 'before' (their sizes are
    not asserted: at 60 periods the load decides them)."""
    b = bench.breakdown(periods=60, repeats=1, before=bench.HERE)
    assert set(b) == {"now", "before"}
    for row in b.values():
        assert row["step_us"] > 0.0 and row["python_us"] > 0.0 and row["periods"] == 60.0
        assert row["mujoco_us"] == pytest.approx(row["step_us"] - row["python_us"])
