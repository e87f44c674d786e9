"""Fault injection on the secured CAN FD protocol (issue 22): the injector against the real secured receivers,
in-process, and the secured fault rows of ``mwomr faults --secoc`` across processes.

In-process, genuine secured feedback and status frames (``SecuredTx.protect``) go through
:class:`~mwomr.host_sim.fault_injection.BusFaultHook` (``secoc=True``) into the firmware's secured receivers
(``SecuredRx.check``): no injected frame is ever accepted, each is refused under
:data:`~mwomr.host_sim.fault_injection.INTEGRITY_RESULT_SECOC`, and, unlike the classic E2E window, every genuine
frame after a refused one is still accepted (the secured check commits nothing before the MAC has passed).
"""

from __future__ import annotations

import secrets

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mwomr.hal.can.secoc.secured import SecResult, SecuredRx, SecuredTx, layout_by_id
from mwomr.host_sim.fault_injection import (
    INTEGRITY_RESULT,
    INTEGRITY_RESULT_SECOC,
    SECOC_KINDS,
    STALE_FV_STEP,
    BusFaultHook,
    FaultSpec,
    NodeCrashHook,
)

RX_IDS = (0x120, 0x121, 0x170, 0x171)  # secured feedback and status, DRV0 and DRV1
EPOCH = 3


class _Rig:
    """One secured sender and receiver per firmware-bound message, synchronised as a sync exchange leaves them."""

    def __init__(self) -> None:
        import can

        self.tx: dict[int, SecuredTx] = {}
        self.rx: dict[int, SecuredRx] = {}
        self.msgs: dict[int, can.Message] = {}
        self.foreign = 0  # frames of an ID no receiver owns
        for aid in RX_IDS:
            lay = layout_by_id(aid)
            key = secrets.token_bytes(16)
            self.tx[aid] = SecuredTx(lay, key, epoch=EPOCH)
            self.rx[aid] = SecuredRx(lay, key)
            self.rx[aid].fresh.sync(self.tx[aid].fresh.last)
            self.msgs[aid] = can.Message(arbitration_id=aid, is_extended_id=False, is_fd=True,
                                         data=bytearray(lay.length))

    def genuine(self, aid: int, payload: int) -> object:
        m = self.msgs[aid]
        lay = layout_by_id(aid)
        for i in range(2, lay.fv_offset):
            m.data[i] = (payload + i) & 0xFF
        m.data[1] = (payload << 4) & 0xF0
        assert self.tx[aid].protect(m.data) > 0
        return m

    def check(self, msg: object) -> SecResult:
        rx = self.rx.get(msg.arbitration_id)  # type: ignore[attr-defined]
        if rx is None:
            self.foreign += 1
            return SecResult.WRONG_ID  # as the HAL's _check_secured answers a foreign ID
        return rx.check(msg.data)  # type: ignore[attr-defined]

    def results(self, r: SecResult) -> int:
        return sum(rx.results[r] for rx in self.rx.values()) + (self.foreign if r == SecResult.WRONG_ID else 0)


SECURED_INTEGRITY = tuple(INTEGRITY_RESULT_SECOC)


@settings(max_examples=40, deadline=None)
@given(st.sampled_from(SECURED_INTEGRITY), st.floats(0.0, 0.3), st.integers(0, 2**31 - 1), st.integers(50, 400))
def test_secured_integrity_faults_are_all_refused_under_their_own_result(kind, rate, seed, n_frames):
    hook = BusFaultHook(FaultSpec(kind=kind, rate=rate, seed=seed, direction="rx"), secoc=True)
    rig = _Rig()
    clean = 0
    for f in range(n_frames):
        aid = RX_IDS[f % 4]
        msg = rig.genuine(aid, f)
        genuine = bytes(msg.data)
        out = hook.rx(msg, 0.0)
        if out is not None:
            r = rig.check(out)
            if out is msg:
                clean += 1
                assert r == SecResult.OK  # every genuine frame, also right after a refused one
            else:
                assert r == SecResult[INTEGRITY_RESULT_SECOC[kind]]
                changed = [i for i in range(len(genuine)) if genuine[i] != out.data[i]]
                n = len(genuine)
                if kind == "bad_mac":
                    # One bit of the tag, and the CRC made right again: nothing else touched.
                    assert set(changed) - {0} and set(changed) - {0} <= set(range(n - 4, n))
                    assert sum(bin(genuine[i] ^ out.data[i]).count("1") for i in range(n - 4, n)) == 1
                if kind == "stale_freshness":
                    # The truncated freshness exactly STALE_FV_STEP back, the counter nibble unchanged.
                    old = genuine[n - 6] | (genuine[n - 5] << 8)
                    new = out.data[n - 6] | (out.data[n - 5] << 8)
                    assert new == (old - STALE_FV_STEP) & 0xFFFF
                    assert set(changed) <= {0, n - 6, n - 5} and out.data[1] == genuine[1]
                    assert out.data[n - 4:] == genuine[n - 4:]
        while (extra := hook.rx_pending(0.0)) is not None:
            assert rig.check(extra) == SecResult[INTEGRITY_RESULT_SECOC[kind]]
    n_bad = hook.injected.get(kind, 0)
    assert clean == hook.passed_clean["rx"] and rig.results(SecResult.OK) == clean
    assert rig.results(SecResult[INTEGRITY_RESULT_SECOC[kind]]) == n_bad
    assert sum(sum(rx.results) for rx in rig.rx.values()) + rig.foreign == clean + n_bad


def test_each_secured_kind_changes_frames_at_its_rate_and_a_zero_rate_changes_none():
    """The injector's own counts, so that a mutant that never injects (or always does) cannot pass the test above
    by injecting nothing."""
    n = 400
    for kind in SECURED_INTEGRITY:
        # A replay needs replay_age (8) frames of the ID in its history first: 4 IDs x 8 frames are never eligible.
        eligible = n - 4 * 8 if kind == "replay" else n
        for rate, lo, hi in ((0.0, 0, 0), (0.2, 0.1 * eligible, 0.3 * eligible), (1.0, eligible, eligible)):
            hook = BusFaultHook(FaultSpec(kind=kind, rate=rate, seed=1, direction="rx"), secoc=True)
            rig = _Rig()
            for f in range(n):
                hook.rx(rig.genuine(RX_IDS[f % 4], f), 0.0)
                while hook.rx_pending(0.0) is not None:
                    pass
            got = hook.injected.get(kind, 0)
            assert lo <= got <= hi, (kind, rate, got)


def test_the_secured_kinds_are_refused_on_the_classic_protocol():
    for kind in SECOC_KINDS:
        with pytest.raises(ValueError, match=f"{kind}.*needs the secured protocol"):
            BusFaultHook(FaultSpec(kind=kind, rate=0.1))
        BusFaultHook(FaultSpec(kind=kind, rate=0.1), secoc=True)  # and taken on the secured one
    assert not set(SECOC_KINDS) & set(INTEGRITY_RESULT)  # the classic table names none of them


def test_the_sync_exchange_passes_the_bus_hook_untouched():
    """Requests and confirms (sent) and responses (received) are never dropped or changed, even at rate 1."""
    import can

    hook = BusFaultHook(FaultSpec(kind="loss", rate=1.0), secoc=True)
    for aid in (0x180, 0x181, 0x1A0, 0x1A1):
        m = can.Message(arbitration_id=aid, is_fd=True, is_extended_id=False, data=bytearray(24))
        assert hook.tx(m, 0.0) is m
    for aid in (0x190, 0x191):
        m = can.Message(arbitration_id=aid, is_fd=True, is_extended_id=False, data=bytearray(48))
        assert hook.rx(m, 0.0) is m
    cmd = can.Message(arbitration_id=0x110, is_fd=True, is_extended_id=False, data=bytearray(12))
    assert hook.tx(cmd, 0.0) is None and hook.injected["loss"] == 1  # a command is lost at rate 1


def test_a_crashed_node_takes_and_sends_no_sync_frame_of_its_own():
    import can

    hook = NodeCrashHook(FaultSpec(kind="crash", start_cycle=1, duration_cycles=5, node=1))

    def m(aid: int) -> can.Message:
        return can.Message(arbitration_id=aid, is_fd=True, is_extended_id=False, data=bytearray(16))

    assert hook.rx(m(0x111), 0.0) is None  # cycle 1: dead from here (its own command, dropped)
    assert hook.rx(m(0x181), 0.0) is None and hook.rx(m(0x1A1), 0.0) is None
    assert hook.tx(m(0x191), 0.0) is None and hook.tx(m(0x121), 0.0) is None and hook.tx(m(0x171), 0.0) is None
    # The other node's frames pass.
    for aid in (0x180, 0x1A0, 0x110):
        assert hook.rx(m(aid), 0.0) is not None
    for aid in (0x190, 0x120, 0x170):
        assert hook.tx(m(aid), 0.0) is not None
    assert hook.injected["crash_frames_dropped"] == 6


# -- across processes: the matrix's secured rows ---------------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("kind", ["bad_mac", "stale_freshness", "replay", "bitflip"])
def test_secured_integrity_faults_over_udp_are_never_accepted(kind, tmp_path):
    """1 % of the secured frames both ways over udp_multicast: every injected frame the firmware received is
    refused under its own result, and the nodes refuse theirs; the run ends STOPPED (1 % of bad MACs is 20 a
    second: over the invalid-MAC budget, so the bad-MAC run ends in the budget's safe stop instead)."""
    from mwomr.tools.runs.config import load_full_config
    from mwomr.tools.studies.fault_matrix import MatrixEntry, fault_config, row_of, run_entry, secoc_config

    cfg = secoc_config(fault_config(load_full_config(None)), tmp_path)
    entry = MatrixEntry(kind, 0.01 if kind != "bad_mac" else 0.001, "udp", 0.6)
    res, inj = run_entry(cfg, entry, "ntsm", stop_on_fault=True)
    row = row_of(entry, "ntsm", res, inj, {}, "secoc")
    assert row["responses"]["exceptions"] == 0
    by_dir = inj["injected_by_direction"]
    # The bad-MAC run ends in the invalid-MAC budget's safe stop after a few injected frames the firmware received,
    # so at 0.1 % the nodes' side may not have drawn one yet (rx 4, tx 0 once at a load of 8, 2026-12-22).
    assert by_dir["rx"] > 0 and (by_dir["tx"] > 0 or kind == "bad_mac"), by_dir
    want = INTEGRITY_RESULT_SECOC[kind]
    if want == "BAD_FRESHNESS":
        # A genuine frame that arrives late on a loaded machine is refused under this same result, so the count is
        # at least the injected frames' (at a load of 15, 19 refusals for 18 injected: 2026-12-22 CI).
        assert row["rejected_by_reason"].get(want, 0) >= by_dir["rx"], row["rejected_by_reason"]
    else:
        assert row["rejected_by_reason"].get(want, 0) == by_dir["rx"], row["rejected_by_reason"]
    # Anything else the firmware refused is a late genuine frame on a loaded machine (its freshness passed).
    assert set(row["rejected_by_reason"]) <= {want, "BAD_FRESHNESS"}
    assert row["node_rejected_by_reason"].get(want, 0) <= by_dir["tx"]
    assert row["node_rejected_by_reason"].get(want, 0) >= by_dir["tx"] - 16  # the closing pairs still in flight
    assert row["final_state"] == "STOPPED", (row["final_state"], row["fault_reason"])
