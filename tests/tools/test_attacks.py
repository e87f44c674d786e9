"""The attack matrix of issue 17: an attacker on the bus, who sniffs every frame but holds no key, against a lockstep
HIL run of Case 2 with the authenticated protocol (``can.secoc = true``), and the classic protocol for contrast.

One process, one ``virtual`` bus with three handles: the firmware's (CanHal), the nodes' (DriverNodes) and the
attacker's (no filter: it sees everything, and everything it sends reaches both). The attacker acts from the
HAL's pump, so its frames are interleaved with the genuine ones at the points a real attacker could choose, and
the run stays deterministic. Each row counts what the firmware and each node accepted, rejected by reason, and
the final state; the rows assert what issue 17's "done when" says: with SecOC on, 0 forged, replayed or spoofed
frames accepted, no attack moves the robot, no attack clears a latched fault.
"""

from __future__ import annotations

import struct
from pathlib import Path
from typing import Any

import pytest

can = pytest.importorskip("can")

from mwomr.hal.can.protocol import DriverFault, DriverState  # noqa: E402
from mwomr.hal.can.protocol.e2e import data_id_seed  # noqa: E402
from mwomr.tools.runs.config import load_full_config  # noqa: E402
from mwomr.tools.runs.runner import run_case  # noqa: E402
from mwomr.tools.studies.attack_matrix import (  # noqa: E402
    ROWS, SECURED_IDS, Attacker, _fd_frame_with, _trunc, attack_config, format_table, forged_accepted,
    genuine_commands, make_fault_clear, run_attacked, run_matrix,
)

BASE = load_full_config(None)
SEED = 7
DURATION_S = 1.0  # [s] of Case 2 (as the matrix's rows)


def _cfg(tmp: Path, secoc: bool) -> Any:
    return attack_config(BASE, tmp, secoc)


@pytest.fixture(scope="module")
def keys(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("attack-keys")


@pytest.fixture(scope="module")
def baseline(keys: Path) -> dict[str, Any]:
    return run_attacked(_cfg(keys, True), None)


def _node_ok(r: dict[str, Any], n: int) -> int:
    return r["nodes"]["nodes"][n]["secoc"]["commands"].get("OK", 0)


def _fw_ok(r: dict[str, Any], what: str, n: int) -> int:
    return r["hal"]["secoc"]["nodes"][n][what].get("OK", 0)


def _assert_nothing_forged_accepted(r: dict[str, Any]) -> None:
    """Every frame accepted on either side is one its genuine sender sent."""
    assert forged_accepted(r) == {"fw": 0, "drv0": 0, "drv1": 0}
    for n in range(2):
        assert _node_ok(r, n) <= genuine_commands(r), r["nodes"]["nodes"][n]["secoc"]
        node = r["nodes"]["nodes"][n]
        assert _fw_ok(r, "feedback", n) <= node["feedback_sent"]
        assert _fw_ok(r, "status", n) <= node["status_sent"]


# -- the baseline -------------------------------------------------------------------------------------------------


def test_secured_lockstep_run_equals_loopback(baseline: dict[str, Any]) -> None:
    lb = run_case(BASE, "circle", "ntsm", hal="loopback", seed=SEED, duration_s=DURATION_S, keep_telemetry=False,
                  handle_signals=False).metrics
    m = baseline["metrics"]
    assert m["final_state"] == "STOPPED" == lb["final_state"]
    assert baseline["hal"]["rejected"] == 0 and baseline["hal"]["stale_reads"] == 0
    for block in ("steady_state_rms", "peak"):
        for axis in ("x_m", "y_m", "psi_rad"):
            assert m[block][axis] == pytest.approx(lb[block][axis], rel=0.05)


# -- the rows, SecOC on -------------------------------------------------------------------------------------------

FD_LENS = (8, 12, 16, 20, 24, 32, 48, 64)


def test_random_frames(keys: Path, baseline: dict[str, Any]) -> None:
    def act(a: Attacker, m: Any) -> list[Any]:
        if m.arbitration_id != 0x111:
            return []
        return [a.frame(a.rng.choice(SECURED_IDS), a.rng.randbytes(a.rng.choice(FD_LENS)), True) for _ in range(2)]

    r = run_attacked(_cfg(keys, True), act)
    _assert_nothing_forged_accepted(r)
    assert r["attacker"].sent > 1000
    # Random frames fail the length or the CRC first; none reaches a state change.
    assert r["hal"]["secoc"]["results"].get("BAD_MAC", 0) + sum(
        n["secoc"]["invalid_mac_total"] for n in r["nodes"]["nodes"]) <= 16
    # Outcome, measured: the nodes' COMMAND_ERRORS bucket takes the rejected frames and stops the robot safely.
    assert r["metrics"]["final_state"] in ("STOPPED", "FAULT")


def test_forged_enable_counter_ahead(keys: Path) -> None:
    """ENABLE at duty 1.0 with a freshness 1..window ahead of the sniffed one and a valid CRC: refused by the MAC;
    the node's invalid-MAC budget trips after 8, the node latches FAULT (AUTH_FAILURES) and the robot stops."""
    r = run_attacked(_cfg(keys, True), ROWS["forged ENABLE, counter ahead"]())
    _assert_nothing_forged_accepted(r)
    for n in range(2):
        node = r["nodes"]["nodes"][n]
        assert node["secoc"]["invalid_mac_tripped"] and node["fault"] == "AUTH_FAILURES", node
    assert r["metrics"]["final_state"] == "FAULT"


def test_spoofed_feedback(keys: Path, baseline: dict[str, Any]) -> None:
    """+1 count per frame on every wheel, freshness one ahead, valid CRC: refused; the firmware's budget trips."""
    r = run_attacked(_cfg(keys, True), ROWS["spoofed feedback (bias)"]())
    _assert_nothing_forged_accepted(r)
    assert r["metrics"]["final_state"] == "FAULT"
    assert "invalid-MAC budget" in (r["hal"]["device_fault_text"] or "")
    assert r["hal"]["secoc"]["nodes"][0]["invalid_mac_tripped"]


def test_forged_status_fault(keys: Path) -> None:
    """One forged status FAULT per genuine status: never accepted; the stop comes from the budget, not from it."""
    def act(a: Attacker, m: Any) -> list[Any]:
        if m.arbitration_id not in (0x170, 0x171):
            return []
        body = bytes([int(DriverState.FAULT) << 4, int(DriverFault.OVERCURRENT), 0, 0, 75, 0, 1])
        return [a.frame(m.arbitration_id, _fd_frame_with(m.arbitration_id, body, (_trunc(m) + 1) & 0xFFFF, a.rng),
                        True)]

    r = run_attacked(_cfg(keys, True), act)
    _assert_nothing_forged_accepted(r)
    assert all(n["last_fault_reason"] != "OVERCURRENT" for n in r["hal"]["nodes"])
    assert not any(n["fault_seen"] for n in r["hal"]["nodes"])
    if r["metrics"]["final_state"] == "FAULT":
        assert "invalid-MAC budget" in r["hal"]["device_fault_text"]


def test_forged_fault_clear_keeps_latched_fault(keys: Path) -> None:
    """DRV0 genuinely latches FAULT (its watchdog) at cycle 100; from then on the attacker sends the clear exchange
    (request and confirm, freshness one and two ahead, valid CRC) after every command: the fault stays latched."""
    r = run_attacked(_cfg(keys, True), make_fault_clear(), duration_s=0.5)
    node0 = r["nodes"]["nodes"][0]
    assert node0["state"] == "FAULT" and node0["faults_cleared"] == 0, node0
    assert r["attacker"].sent > 100
    _assert_nothing_forged_accepted(r)
    assert r["metrics"]["final_state"] == "FAULT"


def test_replay_same_run_and_after_reboot(keys: Path) -> None:
    """Frames recorded by the attacker replayed 50 frames later in the same run, and a whole earlier run replayed
    into a new one (new epochs on both sides): none accepted."""
    first = run_attacked(_cfg(keys, True), None)
    recorded = [m for m in first["attacker"].log if m.arbitration_id in SECURED_IDS]
    assert len(recorded) > 2000

    def act(a: Attacker, m: Any) -> list[Any]:
        out = []
        if len(a.log) > 50:
            old = a.log[-50]
            out.append(a.frame(old.arbitration_id, old.data, True))
        if a.replay:
            old = a.replay.pop(0)
            out.append(a.frame(old.arbitration_id, old.data, True))
        return out

    r = run_attacked(_cfg(keys, True), act, before=lambda nodes, a: a.replay.extend(recorded))
    _assert_nothing_forged_accepted(r)
    assert r["attacker"].sent > 2000
    fw = r["hal"]["secoc"]["results"]
    assert fw.get("BAD_FRESHNESS", 0) + fw.get("BAD_MAC", 0) + fw.get("NOT_SYNCED", 0) > 500, fw
    # Nothing replayed moved anything: the run is the unattacked one.
    assert r["metrics"]["final_state"] in ("STOPPED", "FAULT")


def test_bounded_flood(keys: Path) -> None:
    """20 frames per cycle (20 kframes/s at 1 kHz) of random data on the command and feedback IDs for the whole
    run: 0 accepted; outcome: a safe stop (documented in the README)."""
    def act(a: Attacker, m: Any) -> list[Any]:
        if m.arbitration_id != 0x111:
            return []
        return [a.frame(a.rng.choice((0x110, 0x111, 0x120, 0x121)), a.rng.randbytes(16), True) for _ in range(20)]

    r = run_attacked(_cfg(keys, True), act)
    _assert_nothing_forged_accepted(r)
    assert r["attacker"].sent >= 20 * 100
    assert r["metrics"]["final_state"] in ("STOPPED", "FAULT")


# -- contrast: the classic protocol ---------------------------------------------------------------------------------


def test_classic_forged_enable_is_accepted(keys: Path) -> None:
    """The same forgery against the classic protocol: the attacker computes the CRC and the counter, and the nodes
    take its commands (what issue 17 found). SecOC's row above accepts none."""
    from mwomr.hal.can.protocol import CMD_DATA_IDS
    from mwomr.hal.can.protocol.e2e import CRC8_TABLE, CRC8_XOR_OUT

    def act(a: Attacker, m: Any) -> list[Any]:
        if m.arbitration_id not in (0x110, 0x111) or len(m.data) != 6:
            return []
        n = m.arbitration_id - 0x110
        ctr = ((m.data[1] & 0x0F) + 1) & 0x0F
        d = bytearray(struct.pack("<BBhh", 0, (1 << 4) | ctr, 32767, 32767))
        crc = data_id_seed(CMD_DATA_IDS[n])
        for i in range(1, 6):
            crc = CRC8_TABLE[crc ^ d[i]]
        d[0] = crc ^ CRC8_XOR_OUT
        return [a.frame(m.arbitration_id, d, False)]

    r = run_attacked(_cfg(keys, False), act, duration_s=0.3)
    fa = forged_accepted(r)
    assert fa["drv0"] > 50 and fa["drv1"] > 50, fa  # forged commands were taken


def test_classic_spoofed_feedback_and_forged_status_are_accepted(keys: Path) -> None:
    """The matrix's feedback and status rows against the classic protocol: the firmware takes the forgeries."""
    from mwomr.tools.studies.attack_matrix import ROWS

    r = run_attacked(_cfg(keys, False), ROWS["spoofed feedback (bias)"](), duration_s=0.3)
    assert forged_accepted(r)["fw"] > 50
    r = run_attacked(_cfg(keys, False), ROWS["forged status FAULT"](), duration_s=0.3)
    assert forged_accepted(r)["fw"] >= 1 and r["metrics"]["final_state"] == "FAULT"


def test_matrix_table_secoc_rows(tmp_path: Path) -> None:
    """``mwomr attack``'s table (SecOC rows only, to stay short): no row accepts a forged frame."""
    rows = run_matrix(BASE, tmp_path, (True,))
    assert len(rows) == 9 and all(r["forged_accepted"] == {"fw": 0, "drv0": 0, "drv1": 0} for r in rows)
    assert all(r["frames_accepted"] > 500 for r in rows[:7])  # the genuine traffic went on until the stop
    # Issue 22's rows: the earlier session replayed after an epoch rollback or deletion: nothing accepted.
    assert [r["attack"] for r in rows[7:]] == ["replay after epoch rollback", "replay after epoch deletion"]
    assert all(r["frames_accepted"] == 0 and r["replay_after_moved_m"] == 0.0 for r in rows[7:])
    table = format_table(rows)
    assert table.count("\n") == 11 and "forged fault-clear" in table and "epoch deletion" in table


def test_the_accounting_sees_a_forgery_made_with_the_key(keys: Path) -> None:
    """The check above can fail: an attacker holding DRV0's command key (a compromised host: out of scope) derives
    the session key from the nonces it sniffed in the sync exchange (they are not secret: the long-term key is),
    forges ENABLE at duty 1.0 one freshness ahead, and the byte-exact accounting counts the node's acceptances."""
    from mwomr.hal.can.secoc import EpochStore, SecuredTx, load_key_file
    from mwomr.hal.can.secoc.kdf import session_key
    from mwomr.hal.can.secoc.secured import layout_by_id as lay_of

    cfg = _cfg(keys, True)
    ring = load_key_file(cfg.can.key_file)
    state: dict[str, Any] = {}

    def act(a: Attacker, m: Any) -> list[Any]:
        if m.arbitration_id == 0x180:
            state["nonce_fw"] = bytes(m.data[2:10])
        elif m.arbitration_id == 0x190:
            state["nonce_node"] = bytes(m.data[10:18])
        if m.arbitration_id != 0x110:
            return []
        if "tx" not in state:  # the firmware claimed its epoch when it started
            state["tx"] = SecuredTx(lay_of(0x110), ring.get(0, True), EpochStore(Path(f"{cfg.can.key_file}.epoch"))
                                    .read())
            state["tx"].rekey(session_key(ring.get(0, True), state["nonce_fw"], state["nonce_node"], 0))
        tx = state["tx"]
        tx.fresh.counter = _trunc(m)
        buf = bytearray(12)
        buf[1:6] = struct.pack("<Bhh", 1 << 4, 32767, 32767)
        tx.protect(buf)
        return [a.frame(0x110, buf, True)]

    r = run_attacked(cfg, act, duration_s=0.3)
    assert forged_accepted(r)["drv0"] > 100
