"""The command line as a user meets it: the FAULT exit code, missing optional packages, a closed stdout, the
version, deprecated spellings, progress in a log, the service script and the target subcommands."""

from __future__ import annotations

import io
import json
import os
import stat
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mwomr.tools.cli.main import main


def _cli(*args: str, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mwomr.tools.cli", *args], capture_output=True, text=True,
                          timeout=300, **kw)


# --- FAULT -----------------------------------------------------------------------------------------------------

def test_a_run_that_ends_in_fault_exits_3_with_one_line_naming_the_reason(tmp_path, capsys):
    """Case 2 starts 0.14 m off the path; a 5 cm position-error limit trips TRACKING_ERROR at once."""
    cfg = tmp_path / "tight.toml"
    cfg.write_text("[safety]\nposition_error_limit_m = 0.05\n")
    rc = main(["run", "--scenario", "circle", "--duration", "0.2", "--no-plots", "--config", str(cfg),
               "--out", str(tmp_path / "out"), "--controller", "ntsm,csm"])
    err = capsys.readouterr().err.splitlines()
    assert rc == 3
    fault_lines = [line for line in err if "ended in FAULT" in line]
    assert len(fault_lines) == 1, err
    line = fault_lines[0]
    assert line.startswith("mwomr run: ")
    for law in ("circle/ntsm", "circle/csm"):
        assert f"{law} ended in FAULT: TRACKING_ERROR at t = " in line
    m = json.loads((tmp_path / "out" / "ntsm" / "metrics.json").read_text())
    assert m["final_state"] == "FAULT"


def test_a_run_that_ends_stopped_exits_0(tmp_path):
    assert main(["run", "--scenario", "circle", "--duration", "0.1", "--no-plots", "--out", str(tmp_path)]) == 0


def test_the_fault_time_comes_from_the_telemetry_when_the_metrics_do_not_carry_it():
    import numpy as np

    from mwomr.firmware.rt.telemetry import COL, N_COLS
    from mwomr.firmware.safety import State
    from mwomr.tools.runs.summary import fault_text

    tel = np.zeros((10, N_COLS))
    tel[:, COL["t_s"]] = np.arange(10) * 0.001
    tel[:, COL["state"]] = float(State.RUNNING)
    tel[7:, COL["state"]] = float(State.FAULT)
    m = {"final_state": "FAULT", "fault_reason": "ENCODER"}
    assert fault_text("circle/ntsm", m, tel) == "circle/ntsm ended in FAULT: ENCODER at t = 0.007 s"
    assert fault_text("x", {**m, "fault_t_s": 4.3125}) == "x ended in FAULT: ENCODER at t = 4.312 s"


# --- missing optional packages ---------------------------------------------------------------------------------

@pytest.mark.parametrize("module,argv,install", [
    ("matplotlib", ["run", "--scenario", "circle", "--duration", "0.1"], "pip install 'mwomr[host]'"),
    ("matplotlib", ["hil", "--scenario", "circle", "--duration", "0.1"], "pip install 'mwomr[host]'"),
    ("matplotlib", ["sweep", "--runs", "1"], "pip install 'mwomr[host]'"),
    ("matplotlib", ["reproduce", "--quick"], "pip install 'mwomr[host]'"),
    ("cantools", ["busload"], "pip install 'mwomr[host]'"),
    ("mcap", ["run", "--scenario", "circle", "--duration", "0.1", "--no-plots", "--mcap"], "pip install 'mwomr[host]'"),
    ("mcap", ["hil", "--scenario", "circle", "--duration", "0.1", "--no-plots", "--mcap"], "pip install 'mwomr[host]'"),
    ("mujoco", ["run", "--scenario", "circle", "--plant", "mujoco"], "pip install 'mwomr[physics]'"),
    ("mujoco", ["reproduce", "--quick"], "pip install 'mwomr[physics]'"),
    ("distributed", ["sweep", "--scheduler", "tcp://127.0.0.1:9", "--no-plots"], "pip install 'mwomr[cluster]'"),
])
def test_a_missing_optional_package_is_one_line_naming_the_pip_install(module, argv, install, tmp_path,
                                                                        monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setitem(sys.modules, module, None)  # what an install without the extra looks like to import
    if module == "mujoco" and "reproduce" in argv:
        monkeypatch.setitem(sys.modules, "matplotlib", sys.modules.get("matplotlib") or __import__("matplotlib"))
    rc = main(argv)
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert rc == 2 and len(err) == 1, err
    assert module in err[0] and install in err[0], err[0]
    assert not (tmp_path / "out").exists(), "work started before the check"


def test_progress_needs_no_tqdm():
    """Without tqdm (an install without the host extra), a terminal gets the log lines instead of a bar."""
    from mwomr.tools.runs import progress

    class Tty(io.StringIO):
        def isatty(self) -> bool:
            return True

    saved = sys.modules.get("tqdm")
    sys.modules["tqdm"] = None  # type: ignore[assignment]
    try:
        s = Tty()
        p = progress.Progress(4, "job", stream=s, log_interval_s=0.0)
        for k in range(1, 4):
            p.update(k, f"step {k}")
        p.close()
    finally:
        if saved is None:
            del sys.modules["tqdm"]
        else:
            sys.modules["tqdm"] = saved
    assert "job  25% after" in s.getvalue() and "step 1" in s.getvalue()


# --- progress in a log -----------------------------------------------------------------------------------------

def test_a_short_job_writes_nothing_into_a_log_and_a_long_one_a_line_per_interval():
    from mwomr.tools.runs.progress import Progress

    log = io.StringIO()  # not a terminal
    p = Progress(1400, "circle/ntsm", stream=log)
    for k in range(0, 1401, 10):
        p.update(k)
    p.close()
    assert log.getvalue() == ""  # a 1.4 s run: its summary line follows anyway

    log = io.StringIO()
    p = Progress(10, "reproduce", stream=log, log_interval_s=0.0, announce="10 runs")
    p.update(0, "ideal lateral/ntsm seed 0")
    p.update(5, "ideal circle/csm seed 0, estimator diff")
    p.close()
    lines = log.getvalue().splitlines()
    assert lines[0] == "reproduce: 10 runs"
    assert any("50%" in line and "estimator diff" in line for line in lines), lines
    assert lines[-1].startswith("reproduce done in")


def test_a_terminal_gets_a_tqdm_bar_labelled_with_what_runs_now():
    pytest.importorskip("tqdm")
    from mwomr.tools.runs.progress import Progress

    class Tty(io.StringIO):
        def isatty(self) -> bool:
            return True

    s = Tty()
    p = Progress(4, "reproduce", stream=s)
    p.update(2, "faithful circle/csm seed 0")
    p.close()
    out = s.getvalue()
    assert "\r" in out and "reproduce" in out and "faithful circle/csm seed 0" in out and "50%" in out


# --- stdout closed, version, aliases ---------------------------------------------------------------------------

@pytest.mark.parametrize("argv", [["params", "--json"], ["params"], ["busload", "--json"]])
def test_json_into_a_closed_pipe_exits_141_without_a_traceback(argv):
    """``mwomr params --json | head``: the reader has gone when the command writes."""
    r, w = os.pipe()
    os.close(r)
    try:
        p = subprocess.run([sys.executable, "-m", "mwomr.tools.cli", *argv], stdout=w, stderr=subprocess.PIPE,
                           text=True, timeout=120)
    finally:
        os.close(w)
    assert p.returncode == 141, p.stderr
    assert "Traceback" not in p.stderr and "BrokenPipe" not in p.stderr, p.stderr


def test_a_pipe_to_head_reads_the_first_lines():
    p = subprocess.run(f"{sys.executable} -m mwomr.tools.cli params --json | head -n 3", shell=True,
                       capture_output=True, text=True, timeout=120)
    assert p.stdout.splitlines()[0] == "[" and "Traceback" not in p.stderr, p.stderr


def test_version(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    from mwomr import __version__

    assert capsys.readouterr().out.strip() == f"mwomr {__version__}"


def test_every_subcommand_has_a_description_paragraph():
    from mwomr.tools.cli.main import build_parser

    sub = next(a for a in build_parser()._actions if a.dest == "command")
    for name, p in sub.choices.items():
        assert p.description and len(p.description) > 120, f"mwomr {name} has no description paragraph"
        assert "%%" not in p.format_help(), name


def test_the_help_says_what_it_should(capsys):
    def helptext(*argv: str) -> str:
        with pytest.raises(SystemExit):
            main([*argv, "--help"])
        return capsys.readouterr().out

    assert "60 %" in helptext("busload") and "60 %%" not in helptext("busload")
    assert "ntsm-smooth" in helptext("hil")
    assert "ExecStopPost" not in helptext("check")
    assert "--mode" in helptext("run") and "--realtime" not in helptext("run")
    assert "--controller " in helptext("sweep") and "--controllers" not in helptext("sweep")
    assert "--seeds" in helptext("reproduce") and "--seed-count" not in helptext("reproduce")


@pytest.mark.parametrize("old,new,dest,value", [
    (["run", "--scenario", "circle", "--realtime"], "--mode realtime", "mode", "realtime"),
    (["sweep", "--controllers", "ntsm,csm"], "--controller", "controller", "ntsm,csm"),
    (["reproduce", "--seed-count", "3"], "--seeds", "seeds", 3),
    (["reproduce", "--world-seed-count", "4"], "--seeds", "seeds", 4),
    (["reproduce", "--world-seeds", "2"], "--seeds", "seeds", 2),
])
def test_old_spellings_still_work_and_say_they_are_deprecated(old, new, dest, value, capsys):
    from mwomr.tools.cli.main import build_parser

    args = build_parser().parse_args(old)
    assert getattr(args, dest) == value
    err = capsys.readouterr().err
    assert "deprecated" in err and new in err


# --- the service -----------------------------------------------------------------------------------------------

def _fake_bundle(tmp_path: Path) -> Path:
    top = tmp_path / "home" / "mwomr-target"
    (top / "bin").mkdir(parents=True)
    (top / "python" / "bin").mkdir(parents=True)
    launcher = top / "bin" / "mwomr"
    launcher.write_text("#!/bin/sh\nexit 0\n")
    launcher.chmod(0o755)
    (top / "bundle.json").write_text("{}")
    return launcher


def test_service_install_writes_the_shipped_script_with_the_bundles_launcher(tmp_path, capsys):
    from mwomr.tools.target.service import INIT_SCRIPT, bundle_launcher

    launcher = _fake_bundle(tmp_path)
    assert bundle_launcher(str(launcher.parents[1] / "python" / "bin" / "python3")) == launcher.resolve()
    assert bundle_launcher(sys.executable) is None  # this Python is no bundle's
    root = tmp_path / "root"
    (root / "etc" / "init.d").mkdir(parents=True)
    assert main(["service", "install", "--launcher", str(launcher), "--root", str(root)]) == 0
    script = root / "etc" / "init.d" / "mwomr"
    text = script.read_text()
    assert stat.S_IMODE(script.stat().st_mode) == 0o755
    assert f"MWOMR=${{MWOMR:-{launcher}}}" in text
    assert f"HOME_DIR=${{MWOMR_HOME:-{tmp_path / 'home'}}}" in text
    assert 'APP="$MWOMR app"' in text  # through the launcher, never the system's Python
    assert text.replace(str(launcher), "").replace(str(tmp_path / "home"), "") != INIT_SCRIPT.read_text()
    assert subprocess.run(["sh", "-n", str(script)]).returncode == 0
    assert "not enabled" in capsys.readouterr().err
    assert main(["service", "uninstall", "--root", str(root)]) == 0
    assert not script.exists()


def test_the_init_script_is_shipped_in_the_wheel():
    text = (Path(__file__).resolve().parents[2] / "pyproject.toml").read_text()
    assert '"mwomr.tools" = ["myrio/mwomr.init"]' in text
    from mwomr.tools.target.bundle import SERVICE_SCRIPT
    from mwomr.tools.target.service import INIT_SCRIPT

    assert SERVICE_SCRIPT == INIT_SCRIPT and INIT_SCRIPT.is_file()


def test_the_cli_parser_builds_without_numpy_so_the_targets_launcher_can_run_it(tmp_path):
    """On the myRIO the bundle carries no numpy or python-can; its launcher still runs `mwomr service` and
    `mwomr params`, and a command that needs numpy says so in one line."""
    code = ("import sys\n"
            "for m in ('numpy', 'can', 'matplotlib', 'mujoco', 'msgpack', 'tqdm', 'cantools'): sys.modules[m] = None\n"
            "from mwomr.tools.cli.main import main\n"
            f"rc = main(['service', 'print', '--launcher', {str(_fake_bundle(tmp_path))!r}])\n"
            "assert rc == 0, rc\n"
            "sys.exit(main(['sweep']))\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stderr
    assert "MWOMR=" in r.stdout
    assert r.stderr.strip().splitlines() == ["mwomr sweep: error: needs numpy, which is not installed here: "
                                             "pip install mwomr (on a host)"]


# --- target -----------------------------------------------------------------------------------------------------

def test_target_doctor_runs_here_and_reports_each_finding(tmp_path, capsys):
    rc = main(["target", "doctor", "--json", "--out", str(tmp_path)])
    findings = {f["name"]: f for f in json.loads(capsys.readouterr().out)}
    assert rc in (0, 1)
    assert set(findings) == {"python", "glibc", "preempt_rt", "libnifpga", "ram", "disk", "governor",
                             "clocksource"}
    assert all(f["ok"] or f["fix"] for f in findings.values())
    assert rc == (0 if all(f["ok"] for f in findings.values()) else 1)


def test_controller_names_are_case_insensitive_as_the_report_writes_them():
    from mwomr.tools.cli.args import CliError, parse_controllers

    assert parse_controllers("NTSM,Csm,ntsm-SMOOTH") == ["ntsm", "csm", "ntsm-smooth"]
    with pytest.raises(CliError, match="ntsm given more than once"):
        parse_controllers("ntsm,NTSM")
    with pytest.raises(CliError, match="unknown pid"):
        parse_controllers("PID")


@pytest.mark.slow  # two closed-loop runs: 6.7 s at a load of 15
def test_run_telemetry_reads_back_a_run_not_kept_in_memory(tmp_path):
    """A run too long to keep its rows in memory (RunResult.telemetry None) still plots and writes MCAP: its
    rows come back from its telemetry files, the same as a run that kept them."""
    from mwomr.tools.cli.args import run_telemetry
    from mwomr.tools.runs.config import load_full_config
    from mwomr.tools.runs.runner import run_case

    cfg = load_full_config(None)
    kept = run_case(cfg, "circle", "ntsm", seed=3, duration_s=0.3, out_dir=tmp_path / "kept")
    on_disk = run_case(cfg, "circle", "ntsm", seed=3, duration_s=0.3, out_dir=tmp_path / "disk",
                       keep_telemetry=False)
    assert kept.telemetry is not None and on_disk.telemetry is None
    assert run_telemetry(kept) is kept.telemetry
    back = run_telemetry(on_disk)
    assert back.shape == kept.telemetry.shape and back.shape[0] == round(0.3 / float(cfg.loop.period_s))
    np.testing.assert_allclose(back, kept.telemetry, rtol=1e-12, atol=0.0, equal_nan=True)
