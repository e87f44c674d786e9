"""The telemetry writers' and store's edges that the second mutation sample (issue 25, seed 26:
tools/mutation/telemetry.toml) found untested: the bounds their arguments are checked against, the default
budget, a binary file whose header is not ours, a folder reused from an earlier run, and ``closed``."""

from __future__ import annotations

import pytest

from mwomr.firmware.rt.telemetry import BINARY_MAGIC, TelemetryCsvWriter, TelemetryStore, read_binary


def test_a_csv_writer_flushes_every_row_with_flush_rows_1_and_refuses_0(tmp_path):
    with pytest.raises(ValueError, match="flush_rows = 0"):
        TelemetryCsvWriter(tmp_path / "a.csv", flush_rows=0)
    with pytest.raises(ValueError, match="flush_rows = -3"):
        TelemetryCsvWriter(tmp_path / "b.csv", flush_rows=-3)
    w = TelemetryCsvWriter(tmp_path / "c.csv", flush_rows=1)  # the smallest allowed
    w.close()
    assert w.closed


def test_the_store_budget_is_at_least_two_pages_and_1_gib_by_default(tmp_path):
    for sub in "abcd":
        (tmp_path / sub).mkdir()
    with pytest.raises(ValueError, match="max_bytes 8191"):
        TelemetryStore(tmp_path / "a", max_bytes=8191)
    with pytest.raises(ValueError, match="max_bytes -1"):
        TelemetryStore(tmp_path / "b", max_bytes=-1)
    with TelemetryStore(tmp_path / "c", max_bytes=8192) as s:
        assert s.max_bytes == 8192
    with TelemetryStore(tmp_path / "d") as s:
        assert s.max_bytes == 1 << 30  # [B] the documented default, 1 GiB


def test_a_binary_file_with_another_header_is_refused_whatever_its_bytes(tmp_path):
    """Not ours: a header below the magic in byte order and one above it are both refused."""
    for name, head in (("low.bin", b"\x00" * len(BINARY_MAGIC)), ("high.bin", b"\xff" * len(BINARY_MAGIC)),
                       ("near.bin", BINARY_MAGIC[:-1] + b"2")):
        p = tmp_path / name
        p.write_bytes(head + bytes(8))
        with pytest.raises(ValueError, match="not a binary telemetry file"):
            read_binary(p)


def test_a_reused_folder_loses_the_earlier_runs_segments(tmp_path):
    d = tmp_path / "run"
    d.mkdir()
    stale = [d / "telemetry.csv", d / "telemetry.1.csv", d / "telemetry.2.csv"]
    for p in stale:
        p.write_text("t_s\n1.0\n")
    with TelemetryStore(d) as s:
        assert not s.closed
        assert s.files() == [d / "telemetry.csv"]
        assert not (d / "telemetry.1.csv").exists() and not (d / "telemetry.2.csv").exists()
        assert s.path.read_text() != "t_s\n1.0\n"
    assert s.closed is True


# Mutants no test can kill (cosmic-ray, tools/mutation/telemetry.toml; tests/mutants.py).
EQUIVALENT_MUTANTS = [
    ("if len(self._pending) >= self._flush_rows:", "if len(self._pending) == self._flush_rows:",
     "the buffer grows by one row per write and flush() empties it while the file is open, so its length meets "
     "flush_rows exactly before it could pass it; once closed, flush() writes nothing either way"),
]


def test_equivalent_mutants_name_lines_of_telemetry() -> None:
    from mutants import check_equivalents

    check_equivalents("firmware/rt/telemetry.py", EQUIVALENT_MUTANTS)
