"""tools/guest/hil_check.py's secured checks on the host: the gate's own function (secured_frame_checks) on
synthetic captures made with the project's SecOC code (tests/hal/test_secoc_logcheck.py's Link). The guest run
itself needs AF_CAN and vcan0 (tools/guest/run.py); here its exit status 2 when they are missing is checked."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

from mwomr.hal.can.secoc import generate_key_file, load_key_file
from mwomr.hal.can.secoc.secured import SecResult
from tests.hal.test_secoc_logcheck import Link, _forge

HIL_CHECK = Path(__file__).resolve().parents[2] / "tools" / "guest" / "hil_check.py"
_spec = importlib.util.spec_from_file_location("hil_check", HIL_CHECK)
assert _spec is not None and _spec.loader is not None
hil_check = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(hil_check)


@pytest.fixture(scope="module")
def ring(tmp_path_factory):
    return load_key_file(generate_key_file(tmp_path_factory.mktemp("keys") / "keys.toml"))


def _fw_nodes(link: Link) -> list[dict]:
    counts = link.firmware_counts()
    resp = link.ini.response_rx.results
    return [{"feedback": counts["DRV0_Feedback"], "status": counts["DRV0_Status"],
             "sync_response": {r.name: resp[r] for r in SecResult if resp[r]},
             "sync_requests": link.ini.requests, "sync_stale": link.ini.stale}]


def _reordered(ring) -> Link:
    """Three status frames handed on as c, a, b: the firmware takes c and refuses a and b (the guest's case)."""
    link = Link(ring)
    link.exchange()
    link.traffic(3)
    a, b, c = (link.node_sends(link.st_tx) for _ in range(3))
    for f in (c, a, b):
        link.fw_receives(0x170, f)
    link.traffic(3)
    return link


def test_reordered_genuine_frames_pass_the_gate_and_are_counted(ring, capsys):
    link = _reordered(ring)
    chk = hil_check.Checks()
    refused = hil_check.secured_frame_checks(chk, link.bus, link.bus, ring, _fw_nodes(link))
    out = capsys.readouterr().out
    assert chk.ok, out
    assert refused == {0x170: 2}
    assert "2 genuine frames refused" in out and "REFUSED_LATE" in out


def test_a_forged_frame_fails_the_gate(ring, capsys):
    link = _reordered(ring)
    link.fw_receives(0x170, _forge(link.seal(link.st_tx), 0x170))
    link.traffic(2)
    chk = hil_check.Checks()
    hil_check.secured_frame_checks(chk, link.bus, link.bus, ring, _fw_nodes(link))
    out = capsys.readouterr().out
    assert not chk.ok
    assert "FAIL  candump: every MAC verifies" in out and "BAD_MAC" in out


def test_a_frame_the_firmware_should_have_refused_fails_the_gate(ring, capsys):
    """The same capture, with the firmware's counts of one that accepted a late frame."""
    link = _reordered(ring)
    nodes = _fw_nodes(link)
    nodes[0]["status"] = {"OK": nodes[0]["status"]["OK"] + 1, "BAD_FRESHNESS": 1}
    chk = hil_check.Checks()
    hil_check.secured_frame_checks(chk, link.bus, link.bus, ring, nodes)
    out = capsys.readouterr().out
    assert not chk.ok
    assert "the receiver accepted" in out


def test_without_af_can_it_exits_2_in_one_line(tmp_path):
    from mwomr.hal.can import socketcan_unavailable_reason

    if socketcan_unavailable_reason("vcan0") is None:
        pytest.skip("this host has vcan0: the check would run (the guest's run is its test)")
    proc = subprocess.run([sys.executable, str(HIL_CHECK), "--duration", "1", "--secoc", "--out", str(tmp_path)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert "socketcan vcan0 unavailable" in proc.stderr


def test_bad_arguments_exit_2():
    proc = subprocess.run([sys.executable, str(HIL_CHECK), "--duration", "-1"], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 2 and "--duration -1.0: must be > 0 [s]" in proc.stderr
