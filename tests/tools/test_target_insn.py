"""The ARMv7 instruction counter (tools/target/insn.py, insn_plugin.c, insn_cycle.py): the plugin counts a guest
program of known length exactly, the gate's 10 % rule and its refusals, the projection's arithmetic, and (slow,
where the armhf root exists) a configuration's count repeating to the instruction."""

from __future__ import annotations

import json
import shutil
import struct
import subprocess
from pathlib import Path

import pytest

from mwomr.tools.target import insn


def _plugin_or_skip(tmp_path: Path) -> Path:
    if shutil.which("cc") is None:
        pytest.skip("no C compiler (cc): the counting plugin cannot be built here")
    try:
        insn.qemu_arm()
    except insn.Unavailable as exc:
        pytest.skip(str(exc))
    plugin = insn.build_plugin(tmp_path / "plugin")
    # qemu-arm on the PATH may be a build without plugin support: say so instead of failing on it.
    r = subprocess.run([insn.qemu_arm(), "-plugin", str(plugin), "-d", "plugin", "--version"],
                       capture_output=True, text=True, check=False)
    if r.returncode != 0:
        pytest.skip(f"this qemu-arm does not load plugins: {r.stderr.strip()[:200]}")
    return plugin


# -- the plugin on a loop of known length -----------------------------------------------------------------------


@pytest.mark.slow
def test_plugin_counts_a_loop_of_known_length_exactly(tmp_path: Path) -> None:
    plugin = _plugin_or_skip(tmp_path)
    res = insn.selftest(plugin, ns=(1, 7, 1000, 4321), work=tmp_path)
    for row in res["rows"]:
        assert row["exit"] == 0
        assert row["counted"] == 2 * row["n"] + 3, row
    assert res["exact"]


@pytest.mark.slow
def test_plugin_count_repeats_and_is_linear(tmp_path: Path) -> None:
    plugin = _plugin_or_skip(tmp_path)
    a = [insn.selftest(plugin, ns=(3000,), work=tmp_path)["rows"][0]["counted"] for _ in range(2)]
    b = insn.selftest(plugin, ns=(6000,), work=tmp_path)["rows"][0]["counted"]
    assert a[0] == a[1]
    assert b - a[0] == 2 * 3000  # two instructions per extra pass, nothing else


def test_loop_program_is_a_static_arm_executable() -> None:
    elf = insn.loop_program(5)
    assert elf[:4] == b"\x7fELF" and elf[4] == 1 and elf[5] == 1  # ELF32, little-endian
    e_type, e_machine, _, e_entry = struct.unpack_from("<HHII", elf, 16)
    assert (e_type, e_machine) == (2, 40)  # ET_EXEC, EM_ARM
    assert e_entry == 0x10000 + 52 + 32
    words = struct.unpack_from("<5I", elf, 52 + 32)
    assert words[0] == 0xE3000005  # movw r0, #5
    assert insn.loop_program_count(5) == 13
    with pytest.raises(ValueError):
        insn.loop_program(0)
    with pytest.raises(ValueError):
        insn.loop_program(0x10000)


def test_movw_immediate_splits_into_imm4_and_imm12() -> None:
    word = struct.unpack_from("<I", insn.loop_program(0xABCD), 84)[0]
    assert word == 0xE30A0BCD


# -- the gate ---------------------------------------------------------------------------------------------------

BASE = {"qemu": "qemu-arm version 7.2.22", "guest_python": "3.11.2", "cycles": 512,
        "method": "difference", "configs": {"loopback": 100000.0, "nifpga-clib": 50000.0}}


def _report(counts: dict[str, float]) -> dict:
    return {"qemu": BASE["qemu"], "guest_python": BASE["guest_python"], "cycles": 512, "method": "difference",
            "cpu_hz": insn.CPU_HZ, "cpi_band": list(insn.CPI_BAND), "skipped": {},
            "configs": [{"config": k, "insns_per_cycle": v, "repeats": [v], "projection": insn.projection(v)}
                        for k, v in counts.items()]}


def _files(tmp_path: Path, counts: dict[str, float]) -> tuple[Path, Path]:
    b = tmp_path / "baseline.json"
    b.write_text(json.dumps(BASE))
    c = tmp_path / "current.json"
    c.write_text(json.dumps(_report(counts)))
    return b, c


def test_gate_fails_on_eleven_percent_and_names_the_configuration(tmp_path: Path, capsys) -> None:
    b, c = _files(tmp_path, {"loopback": 100000.0, "nifpga-clib": 55500.0})
    assert insn.main(["gate", "--baseline", str(b), "--current", str(c)]) == 1
    out = capsys.readouterr().out
    fail = [ln for ln in out.splitlines() if "FAIL" in ln]
    assert len(fail) == 1 and "nifpga-clib" in fail[0] and "+11.0 %" in fail[0]
    assert "gate --refresh" in out  # how to take a new baseline deliberately


def test_gate_passes_on_nine_percent(tmp_path: Path, capsys) -> None:
    b, c = _files(tmp_path, {"loopback": 109000.0, "nifpga-clib": 50000.0})
    assert insn.main(["gate", "--baseline", str(b), "--current", str(c)]) == 0
    out = capsys.readouterr().out
    assert "FAIL" not in out and "+9.0 %" in out and "gate passed" in out


def test_gate_rule_at_its_edges() -> None:
    base = {"a": 1000.0}
    assert insn.gate({"a": 1100.0}, base)[0] == []  # exactly +10 %: not more than 10 %
    assert len(insn.gate({"a": 1100.5}, base)[0]) == 1
    assert insn.gate({"a": 500.0}, base)[0] == []  # a count that shrinks passes
    fails, notes = insn.gate({}, base)  # not counted now (skipped): a note, not a failure
    assert fails == [] and "not counted now" in notes[0]
    assert insn.gate({"a": 1000.0, "b": 5.0}, base)[1][-1].startswith("b:")
    assert len(insn.gate({"a": 1060.0}, base, tolerance=0.05)[0]) == 1


@pytest.mark.parametrize("content, says", [
    (None, "no such file"),
    ("{not json", "not JSON"),
    (json.dumps({"qemu": "q", "guest_python": "p"}), "no \"configs\""),
    (json.dumps({"qemu": "q", "guest_python": "p", "configs": {"loopback": -3}}), "configs.loopback"),
    (json.dumps({"qemu": "q", "guest_python": "p", "configs": {"loopback": True}}), "configs.loopback"),
    (json.dumps({"guest_python": "p", "configs": {"loopback": 3.0}}), "\"qemu\""),
    (json.dumps([1, 2]), "no \"configs\""),
])
def test_bad_baseline_is_one_line_and_exit_2_before_any_work(tmp_path: Path, capsys, monkeypatch,
                                                              content, says) -> None:
    def no_work(*_a, **_k):
        raise AssertionError("counted before the baseline was checked")

    monkeypatch.setattr(insn, "count_all", no_work)
    monkeypatch.setattr(insn, "build_plugin", no_work)
    b = tmp_path / "baseline.json"
    if content is not None:
        b.write_text(content)
    assert insn.main(["gate", "--baseline", str(b)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and says in err and str(b) in err


@pytest.mark.parametrize("argv, says", [
    (["gate", "--tolerance", "0"], "--tolerance"),
    (["count", "--cycles", "0"], "--cycles"),
    (["count", "--repeat", "0"], "--repeat"),
    (["gate", "--refresh", "--current", "x.json"], "--refresh"),
])
def test_bad_flags_are_one_line_and_exit_2(argv, says, capsys, monkeypatch) -> None:
    monkeypatch.setattr(insn, "count_all", lambda *a, **k: (_ for _ in ()).throw(AssertionError("counted")))
    assert insn.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and says in err


def test_the_committed_baseline_loads_and_names_its_versions() -> None:
    if not insn.BASELINE.exists():
        pytest.skip(f"no baseline committed yet at {insn.BASELINE} (python -m mwomr.tools.target.insn gate --refresh)")
    data = insn.load_baseline(insn.BASELINE)
    assert data["qemu"].startswith("qemu-arm version") and data["guest_python"].count(".") == 2
    assert set(data["configs"]) <= set(insn.CONFIGS)


# -- the projection ---------------------------------------------------------------------------------------------


def test_projection_arithmetic() -> None:
    p = insn.projection(667_000.0, cpi_band=(1.0, 3.0), cpu_hz=667e6)
    assert p["us"] == pytest.approx([1000.0, 3000.0])
    assert p["share_of_period"]["1000"] == pytest.approx([1.0, 3.0])
    assert p["share_of_period"]["250"] == pytest.approx([0.25, 0.75])
    assert p["fits_upper"] == [] and p["fits_lower"] == [500, 250]  # 1000 us within 60 % of 2 ms and of 4 ms
    q = insn.projection(100_000.0, cpi_band=(1.0, 2.0), cpu_hz=667e6)  # 150-300 us
    assert q["fits_upper"] == [1000, 500, 250]
    r = insn.projection(250_000.0, cpi_band=(1.0, 2.0), cpu_hz=667e6)  # 375-750 us: 60 % of 1 ms is 600 us
    assert r["fits_upper"] == [500, 250] and r["fits_lower"] == [1000, 500, 250]


# -- in the armhf root ------------------------------------------------------------------------------------------


def _staged_or_skip(tmp_path: Path) -> tuple[Path, insn.Stage]:
    """The plugin and the tree staged in the armhf root, or a skip with the reason."""
    plugin = _plugin_or_skip(tmp_path)
    if not (insn.DEFAULT_ROOT / "usr" / "bin" / "python3").exists():
        pytest.skip(f"no armhf root at {insn.DEFAULT_ROOT} (bash tools/target/armv7.sh builds it, as root)")
    return plugin, insn.stage(insn.DEFAULT_ROOT)


@pytest.mark.slow
def test_a_configuration_counts_the_same_twice_in_the_armhf_root(tmp_path: Path) -> None:
    plugin, st = _staged_or_skip(tmp_path)
    a = insn.count_config(st, "loopback", 64, plugin)
    b = insn.count_config(st, "loopback", 64, plugin)
    assert a["final_state"] != "FAULT"
    assert a["count_n"] == b["count_n"] and a["count_2n"] == b["count_2n"]
    assert a["insns_per_cycle"] > 1000  # a cycle of the interpreter, not an empty loop


# -- what mwomr bench prints --------------------------------------------------------------------------------------


def test_the_text_report_says_its_source_and_puts_stdlib_can_beside_python_can() -> None:
    text = insn.format_text(_report({"loopback": 100000.0, "can-stdlib": 20000.0, "can-python-can": 50000.0}))
    assert "source: counted now" in text
    can = [ln for ln in text.splitlines() if "CAN I/O per cycle" in ln]
    assert len(can) == 1 and "20000" in can[0] and "50000" in can[0] and "2.50x" in can[0]
    reused = dict(_report({"loopback": 1.0}), reused="build/insn/report-x.json")
    assert "reused from build/insn/report-x.json" in insn.format_text(reused)
    assert "CAN I/O per cycle" not in insn.format_text(reused)  # only where both drivers were counted


def test_a_report_from_the_baseline_says_so_and_projects_each_count(tmp_path: Path) -> None:
    b = tmp_path / "baseline.json"
    b.write_text(json.dumps(dict(BASE, skipped={"can-python-can": "no python-can"})))
    rep = insn.report_from_baseline(b)
    assert [r["config"] for r in rep["configs"]] == ["loopback", "nifpga-clib"]
    assert rep["configs"][0]["projection"] == insn.projection(100000.0)
    text = insn.format_text(rep)
    assert "source: the committed baseline baseline.json" in text and "no python-can" in text
    with pytest.raises(insn.BaselineError):
        insn.report_from_baseline(tmp_path / "missing.json")


def test_bench_falls_back_to_the_baseline_where_nothing_can_be_counted(tmp_path: Path, monkeypatch) -> None:
    from mwomr.tools.bench import suite

    b = tmp_path / "baseline.json"
    b.write_text(json.dumps(BASE))
    monkeypatch.setattr(insn, "DEFAULT_ROOT", tmp_path / "no-root")
    monkeypatch.setattr(insn, "BASELINE", b)
    res = suite.bench_insn(True, lambda s: None)
    assert res["skipped"] == {} and res["configs"][0]["insns_per_cycle"] == 100000.0
    assert "source: the committed baseline baseline.json, not counted now: no armhf root" in insn.format_text(res)
    assert res["source"].startswith("the committed baseline") and "no armhf root" in res["source"]
    monkeypatch.setattr(insn, "BASELINE", tmp_path / "missing.json")
    res = suite.bench_insn(True, lambda s: None)
    assert "no armhf root" in res["skipped"] and "no baseline" in res["skipped"]


def test_the_docs_tables_give_both_ends_of_the_band_and_the_rates_that_fit() -> None:
    # 213440 instructions: 320 us at CPI 1, 960 us at CPI 3 (667 MHz)
    md = insn.format_markdown(_report({"nifpga-clib-disk": 213440.0}))
    rows = [ln for ln in md.splitlines() if ln.startswith("| `nifpga-clib-disk`")]
    assert len(rows) == 2
    cells = [c.strip() for c in rows[0].strip("|").split("|")]
    assert cells[1:4] == ["213440", "320", "960"]
    assert cells[4:] == ["32-96 %", "16-48 %", "8-24 %"]  # 1 kHz, 500 Hz, 250 Hz
    fits = [c.strip() for c in rows[1].strip("|").split("|")]
    assert fits[1:] == ["500 Hz, 250 Hz", "500 Hz, 250 Hz", "1000 Hz, 500 Hz, 250 Hz"]


def test_count_from_the_baseline_only_counts_nothing(monkeypatch, capsys, tmp_path: Path) -> None:
    b = tmp_path / "baseline.json"
    b.write_text(json.dumps(BASE))
    monkeypatch.setattr(insn, "BASELINE", b)
    monkeypatch.setattr(insn, "count_all", lambda *a, **k: (_ for _ in ()).throw(AssertionError("counted")))
    assert insn.main(["count", "--baseline-only", "--markdown"]) == 0
    assert "| `loopback` | 100000 |" in capsys.readouterr().out
    monkeypatch.setattr(insn, "BASELINE", tmp_path / "none.json")
    assert insn.main(["count", "--baseline-only"]) == 2
    assert "--baseline-only" in capsys.readouterr().err


def test_a_configuration_that_could_not_be_counted_fails_the_gate(tmp_path: Path, capsys) -> None:
    b, c = _files(tmp_path, {"loopback": 100000.0})
    rep = json.loads(c.read_text())
    rep["failed"] = {"nifpga-clib": "the guest run of 512 cycles exited 3"}
    c.write_text(json.dumps(rep))
    assert insn.main(["gate", "--baseline", str(b), "--current", str(c)]) == 1
    out = capsys.readouterr().out
    assert "FAIL: nifpga-clib: its guest run failed" in out and "exited 3" in out


def _fake_counter(tmp_path: Path, monkeypatch, count_config) -> Path:
    """count_all over a stand-in root and counter: nothing runs, ``count_config`` gives the rows."""
    root = tmp_path / "root"
    (root / "usr" / "bin").mkdir(parents=True)
    (root / "usr" / "bin" / "python3").write_text("")
    monkeypatch.setattr(insn, "build_plugin", lambda: tmp_path / "plugin.so")
    monkeypatch.setattr(insn, "qemu_arm", lambda: "qemu-arm")
    monkeypatch.setattr(insn, "qemu_version", lambda exe: "qemu-arm version 7.2.22")
    monkeypatch.setattr(insn, "inputs_digest", lambda *a: "d")
    monkeypatch.setattr(insn, "stage", lambda r: insn.Stage(r, "s", "t", None, "no cross compiler"))
    monkeypatch.setattr(insn, "count_config", count_config)
    monkeypatch.setattr(insn, "CACHE_DIR", tmp_path / "cache")
    (root / insn.GUEST_DIR / "site" / "can").mkdir(parents=True)
    return root


def test_python_can_refused_by_qemu_user_is_now_a_failure_like_any_other(tmp_path: Path, monkeypatch) -> None:
    # The harness has python-can use SO_TIMESTAMP under qemu-user, so a refusal that still comes through is a
    # fault of the harness: it fails the gate instead of being skipped as it was before.
    refused = ('the guest\'s warm-up run exited 1: File "x/socketcan.py", line 792, in __init__ | '
               "self.socket.setsockopt(socket.SOL_SOCKET, constants.SO_TIMESTAMPNS, 1) | "
               "OSError: [Errno 92] Protocol not available")

    def count_config(st, name, cycles, plugin):
        raise RuntimeError(f"{name}: {refused}")

    root = _fake_counter(tmp_path, monkeypatch, count_config)
    rep = insn.count_all(["can-python-can", "can-stdlib"], 8, root, reuse=False)
    assert set(rep["failed"]) == {"can-python-can", "can-stdlib"} and rep["skipped"] == {}
    assert "Errno 92" in rep["failed"]["can-python-can"] and rep["can_ratio"] is None


def test_both_can_drivers_counted_in_one_run_give_their_ratio(tmp_path: Path, monkeypatch, capsys) -> None:
    per_cycle = {"can-stdlib": 250000.0, "can-python-can": 375000.0}

    def count_config(st, name, cycles, plugin):
        return {"config": name, "insns_per_cycle": per_cycle[name], "guest_python": "3.11.2",
                "timestamp_option": "SO_TIMESTAMP" if name == "can-python-can" else None}

    root = _fake_counter(tmp_path, monkeypatch, count_config)
    rep = insn.count_all(["can-stdlib", "can-python-can"], 8, root, reuse=False)
    assert rep["can_ratio"] == {"stdlib": 250000.0, "python_can": 375000.0, "ratio": 1.5,
                                "timestamp_option": "SO_TIMESTAMP"}
    for text in (insn.format_text(rep), insn.format_markdown(rep)):
        line = [ln for ln in text.splitlines() if "CAN I/O per cycle" in ln]
        assert len(line) == 1 and "(1.50x)" in line[0] and "SO_TIMESTAMP here" in line[0]
    # Where python-can kept its own option (a qemu that takes SO_TIMESTAMPNS), the note is not there.
    rep["configs"][1]["timestamp_option"] = "SO_TIMESTAMPNS"
    assert "SO_TIMESTAMP here" not in insn.format_text(rep)


def _partial_refresh(tmp_path: Path, monkeypatch, counts: dict[str, float], qemu: str = BASE["qemu"]) -> Path:
    b = tmp_path / "baseline.json"
    b.write_text(json.dumps(dict(BASE, skipped={"can-python-can": "was not countable"}, counted="earlier")))
    rep = dict(_report(counts), qemu=qemu, failed={})
    monkeypatch.setattr(insn, "count_all", lambda *a, **k: rep)
    return b


def test_a_partial_refresh_replaces_only_the_configurations_it_counted(tmp_path: Path, monkeypatch,
                                                                       capsys) -> None:
    b = _partial_refresh(tmp_path, monkeypatch, {"nifpga-clib": 51000.0, "can-python-can": 90000.0})
    argv = ["gate", "--refresh", "--baseline", str(b), "--config", "nifpga-clib", "--config", "can-python-can"]
    assert insn.main(argv) == 0
    data = insn.load_baseline(b)
    assert data["configs"] == {"loopback": 100000.0, "nifpga-clib": 51000.0, "can-python-can": 90000.0}
    assert data["skipped"] == {}  # counted now, so no longer skipped
    assert data["timestamp_options"] == {}  # the stand-in rows name none
    assert data["counted"].startswith("earlier; nifpga-clib, can-python-can: ")
    assert "--config nifpga-clib --config can-python-can" in data["counted"]


def test_the_baseline_keeps_python_cans_timestamp_option_for_the_report_made_from_it(tmp_path: Path) -> None:
    rep = _report({"can-stdlib": 250000.0, "can-python-can": 375000.0})
    rep["configs"][1]["timestamp_option"] = "SO_TIMESTAMP"
    record = insn.baseline_record(rep)
    assert record["timestamp_options"] == {"can-python-can": "SO_TIMESTAMP"}
    b = tmp_path / "baseline.json"
    b.write_text(json.dumps(record))
    line = insn.can_ratio_line(insn.report_from_baseline(b))
    assert line is not None and "(1.50x)" in line and "SO_TIMESTAMP here" in line
    # A later partial count of the stdlib row alone keeps python-can's option; one of python-can on a QEMU that
    # takes SO_TIMESTAMPNS drops it.
    std_only = insn.baseline_record(_report({"can-stdlib": 251000.0}))
    assert insn.merge_baseline(record, std_only)["timestamp_options"] == {"can-python-can": "SO_TIMESTAMP"}
    pcan_own = insn.baseline_record(_report({"can-python-can": 377000.0}))
    assert insn.merge_baseline(record, pcan_own)["timestamp_options"] == {}


def test_a_partial_refresh_on_another_qemu_writes_nothing(tmp_path: Path, monkeypatch, capsys) -> None:
    b = _partial_refresh(tmp_path, monkeypatch, {"loopback": 1.0}, qemu="qemu-arm version 8.2.0")
    before = b.read_text()
    assert insn.main(["gate", "--refresh", "--baseline", str(b), "--config", "loopback"]) == 1
    assert b.read_text() == before
    assert "refresh every configuration" in capsys.readouterr().out


def test_a_partial_refresh_with_another_n_is_refused_before_any_work(tmp_path: Path, monkeypatch, capsys) -> None:
    b = _partial_refresh(tmp_path, monkeypatch, {"loopback": 1.0})
    monkeypatch.setattr(insn, "count_all", lambda *a, **k: (_ for _ in ()).throw(AssertionError("counted")))
    assert insn.main(["gate", "--refresh", "--baseline", str(b), "--config", "loopback", "--cycles", "64"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "N = 512" in err


@pytest.mark.slow
def test_python_can_is_counted_in_the_armhf_root_beside_the_stdlib_driver(tmp_path: Path) -> None:
    plugin, st = _staged_or_skip(tmp_path)
    if not (insn.DEFAULT_ROOT / insn.GUEST_DIR / "site" / "can").is_dir():
        pytest.skip("python-can is not installed on this host, so the guest has none")
    std = insn.count_config(st, "can-stdlib", 32, plugin)
    pcan = insn.count_config(st, "can-python-can", 32, plugin)
    assert std["final_state"] == pcan["final_state"] == "RUNNING"  # every cycle read fresh, accepted feedback
    # qemu-arm 7.2 refuses SO_TIMESTAMPNS, so the harness's fallback is what opened the bus there; a QEMU that
    # takes the option keeps python-can's own.
    assert pcan["timestamp_option"] in ("SO_TIMESTAMP", "SO_TIMESTAMPNS")
    assert std["rtt_samples_2n"] > 0
    # python-can builds a Message per frame and filters in Python on top of the same socket calls: it costs more.
    assert pcan["insns_per_cycle"] > 1.1 * std["insns_per_cycle"] > 10000
