"""The start-up synchronisation's edges that the second mutation sample (issue 25, seed 26:
tools/mutation/secoc_sync.toml) found untested: the first exchange of a node whose freshness starts at 1, a
firmware that restarts with the same freshness (a replayed confirm), and the counters and result tallies."""

from __future__ import annotations

from mwomr.hal.can.secoc.secured import SecResult
from test_secoc_sync import Firmware, Node, handshake


def test_a_node_offering_freshness_1_is_accepted_on_the_first_exchange():
    """A brand-new node (epoch 0) offers the first values of its feedback and status streams; nothing was accepted
    before, so nothing is at or above them: the floors start below every value a sender issues."""
    fw, node = Firmware(0, 0), Node(0, 0)
    handshake(fw, node)
    assert fw.initiator.sessions == 1 and fw.initiator.rollbacks == 0
    assert fw.initiator.floor_status >= 1 and fw.initiator.floor_feedback >= 1


def test_a_firmware_restarted_with_the_same_freshness_is_a_rollback():
    """The confirm's command freshness must be above every one the node accepted: the same value again (a firmware
    restarted without its durable epoch, or a replay) is refused, counted once as a rollback and once as
    BAD_FRESHNESS, and the session of the first firmware is what stays."""
    node = Node(0, 1)
    handshake(Firmware(0, 1), node)
    assert (node.responder.sessions, node.responder.rollbacks) == (1, 0)
    fw2 = Firmware(0, 1)
    req = bytes(fw2.initiator.start(1.0))
    r, resp = node.responder.on_request(req, 1.001)
    assert r is SecResult.OK and resp is not None
    r, conf = fw2.initiator.on_response(bytes(resp), 1.002)
    assert r is SecResult.OK and conf is not None
    results = node.responder.confirm_rx.results
    ok_before, bad_before = results[SecResult.OK], results[SecResult.BAD_FRESHNESS]
    assert node.responder.on_confirm(bytes(conf), 1.003) is SecResult.BAD_FRESHNESS
    assert (node.responder.sessions, node.responder.rollbacks) == (1, 1)
    assert results[SecResult.OK] == ok_before and results[SecResult.BAD_FRESHNESS] == bad_before + 1


def test_the_responders_counters_start_at_zero_and_a_stale_confirm_counts_once():
    fw, node = Firmware(0, 1), Node(0, 1)
    rs = node.responder
    assert (rs.responses, rs.rate_limited, rs.stale, rs.rollbacks, rs.sessions) == (0, 0, 0, 0, 0)
    req = bytes(fw.initiator.start(0.0))
    _, resp = rs.on_request(req, 0.001)
    assert resp is not None
    _, conf = fw.initiator.on_response(bytes(resp), 0.002)
    assert conf is not None
    conf = bytes(conf)
    assert rs.on_confirm(conf, 0.003) is SecResult.OK
    assert (rs.responses, rs.sessions, rs.stale) == (1, 1, 0)
    results = rs.confirm_rx.results
    assert results[SecResult.OK] == 1 and results[SecResult.BAD_FRESHNESS] == 0
    assert rs.on_confirm(conf, 0.004) is SecResult.BAD_FRESHNESS  # its nonce was used up
    assert rs.stale == 1 and results[SecResult.OK] == 1 and results[SecResult.BAD_FRESHNESS] == 1


# Mutants no test can kill (cosmic-ray, tools/mutation/secoc_sync.toml; tests/mutants.py).
_ANNOTATION = "an annotation: the module has `from __future__ import annotations`, so annotations are never evaluated"
_REQ16 = ("check_static refuses a request that is not 16 bytes (the DBC's length), and REQ_NONCE - NONCE_BYTES = -6 "
          "counts from its end: data[2:-6] is data[2:10], the same 8 bytes")
EQUIVALENT_MUTANTS = [
    ("def _checked_layouts(node: int, request: SecuredTx | SecuredRx, confirm: SecuredTx | SecuredRx,",
     "def _checked_layouts(node: int, request: SecuredTx | SecuredRx, confirm: SecuredTx + SecuredRx,", _ANNOTATION),
    ("def _checked_layouts(node: int, request: SecuredTx | SecuredRx, confirm: SecuredTx | SecuredRx,",
     "def _checked_layouts(node: int, request: SecuredTx | SecuredRx, confirm: SecuredTx & SecuredRx,", _ANNOTATION),
    ("response: SecuredTx | SecuredRx) -> SyncLayouts:", "response: SecuredTx & SecuredRx) -> SyncLayouts:",
     _ANNOTATION),
    ('if not 0.0 < retry_s <= timeout_s or timeout_s != timeout_s or timeout_s == float("inf"):',
     'if not 0.0 < retry_s <= timeout_s or timeout_s > timeout_s or timeout_s == float("inf"):',
     "the NaN test is never what decides: with timeout_s NaN, retry_s <= timeout_s is already False, so the "
     "first term raises; for any other value both x != x and x > x are False"),
    ("if r is not OK:", "if r > OK:",
     "SecResult is an IntEnum whose OK is 0 and every other member positive (secured.py), and check_static returns "
     "only members: r > OK is r is not OK"),
    ("self._nonce_fw[:] = data[REQ_NONCE:REQ_NONCE + NONCE_BYTES]",
     "self._nonce_fw[:] = data[REQ_NONCE:REQ_NONCE - NONCE_BYTES]", _REQ16),
    ("pack_response(self.response_buf, node_state, memoryview(data)[REQ_NONCE:REQ_NONCE + NONCE_BYTES],",
     "pack_response(self.response_buf, node_state, memoryview(data)[REQ_NONCE:REQ_NONCE - NONCE_BYTES],", _REQ16),
]


def test_equivalent_mutants_name_lines_of_sync() -> None:
    from mutants import check_equivalents

    check_equivalents("hal/can/secoc/sync.py", EQUIVALENT_MUTANTS)
