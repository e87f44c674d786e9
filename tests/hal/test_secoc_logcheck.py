"""The offline check of a recorded secured bus (hal/can/secoc/logcheck.py) on synthetic captures built with the
project's own SecOC code: the firmware's and a node's real state machines and receivers, and a list of frames in
the order they were handed on. What a genuine run may show (a repeated start-up exchange whose superseded
session's frame is handed on after the switch, frames reordered on the way, a replay) counts as correct refusals,
apart and counted; a forgery, a frame of a session older than the previous one, and a frame the firmware accepted
while the check refuses it fail."""

from __future__ import annotations

import random
from dataclasses import dataclass

import pytest

from mwomr.hal.can.protocol.e2e import data_id_seed
from mwomr.hal.can.secoc import generate_key_file, load_key_file
from mwomr.hal.can.secoc.keys import KeyRing
from mwomr.hal.can.secoc.logcheck import LATE, SUPERSEDED, reconcile, unexplained, verify_frames
from mwomr.hal.can.secoc.secured import SecResult, SecuredRx, SecuredTx, frame_crc, layout_by_id
from mwomr.hal.can.secoc.sync import SyncInitiator, SyncResponder, sync_layouts

OK = SecResult.OK
WINDOW = 1024  # [frames] the firmware's freshness window (can.secoc_window's default)


@dataclass
class Frame:
    """What verify_frames reads of a can.Message."""

    arbitration_id: int
    data: bytes
    is_fd: bool = True


class Link:
    """The firmware's secured streams with DRV0 and DRV0's own, each side's real SecOC objects, and ``bus``: every
    frame in the order it was handed on (what candump and the firmware's frames.log hold)."""

    def __init__(self, ring: KeyRing, backend: str = "python") -> None:
        k_to, k_from = ring.get(0, True), ring.get(0, False)
        lay = sync_layouts(0)
        self.cmd_tx = SecuredTx(layout_by_id(0x110), k_to, 1, backend)
        self.fb_rx = SecuredRx(layout_by_id(0x120), k_from, WINDOW, backend)
        self.st_rx = SecuredRx(layout_by_id(0x170), k_from, WINDOW, backend)
        self.ini = SyncInitiator(0, SecuredTx(lay.request, k_to, 0, backend), SecuredTx(lay.confirm, k_to, 0, backend),
                                 SecuredRx(lay.response, k_from, None, backend), self.fb_rx, self.st_rx, self.cmd_tx,
                                 keys=(k_to, k_from))
        self.cmd_rx = SecuredRx(layout_by_id(0x110), k_to, WINDOW, backend)
        self.fb_tx = SecuredTx(layout_by_id(0x120), k_from, 1, backend)
        self.st_tx = SecuredTx(layout_by_id(0x170), k_from, 1, backend)
        self.resp = SyncResponder(0, SecuredRx(lay.request, k_to, None, backend),
                                  SecuredRx(lay.confirm, k_to, None, backend),
                                  SecuredTx(lay.response, k_from, 0, backend), self.cmd_rx, self.fb_tx, self.st_tx,
                                  keys=(k_to, k_from))
        self.bus: list[Frame] = []
        self.now = 0.0  # [s] the test's clock
        self.rng = random.Random(5)

    def tick(self) -> float:
        self.now += 0.006  # [s] past the node's 5 ms between two responses
        return self.now

    def put(self, aid: int, data: bytes | bytearray) -> bytes:
        self.bus.append(Frame(aid, bytes(data)))
        return bytes(data)

    def seal(self, tx: SecuredTx) -> bytes:
        """A data frame as its sender makes it (any payload: the MAC covers it)."""
        buf = bytearray(tx.layout.length)
        buf[2] = self.rng.randrange(256)
        assert tx.protect(buf) >= 0
        return bytes(buf)

    def answer(self, req: bytes) -> bytes:
        """The node answers a request (its response is not handed on yet)."""
        r, resp = self.resp.on_request(req, self.tick())
        assert r is OK and resp is not None
        return bytes(resp)

    def fw_takes_response(self, resp: bytes) -> SecResult:
        """The response handed on to the firmware; a confirm it sends goes on the bus (returned with the result)."""
        self.put(0x190, resp)
        r, conf = self.ini.on_response(resp, self.tick())
        if conf is not None:
            self.node_takes_confirm(self.put(0x1A0, conf))
        return r

    def node_takes_confirm(self, conf: bytes) -> None:
        assert self.resp.on_confirm(conf, self.tick()) is OK

    def exchange(self) -> None:
        req = self.put(0x180, self.ini.start(self.tick()))
        assert self.fw_takes_response(self.answer(req)) is OK

    def node_sends(self, tx: SecuredTx) -> bytes:
        assert self.resp.may_send(self.now), "the node sends no secured frame outside a confirmed session"
        return self.seal(tx)

    def fw_receives(self, aid: int, data: bytes) -> SecResult:
        self.put(aid, data)
        return (self.fb_rx if aid == 0x120 else self.st_rx).check(data, self.now)

    def traffic(self, k: int) -> None:
        """``k`` cycles in order: a command to the node, its feedback, a status every fifth."""
        for i in range(k):
            assert self.cmd_rx.check(self.put(0x110, self.seal(self.cmd_tx))) is OK
            assert self.fw_receives(0x120, self.node_sends(self.fb_tx)) is OK
            if i % 5 == 0:
                assert self.fw_receives(0x170, self.node_sends(self.st_tx)) is OK

    def firmware_counts(self) -> dict[str, dict[str, int]]:
        """The firmware's receivers' counts, as the HAL's stats give them."""
        return {name: {r.name: rx.results[r] for r in SecResult if rx.results[r]}
                for name, rx in (("DRV0_Feedback", self.fb_rx), ("DRV0_Status", self.st_rx))}


@pytest.fixture(scope="module")
def ring(tmp_path_factory: pytest.TempPathFactory) -> KeyRing:
    return load_key_file(generate_key_file(tmp_path_factory.mktemp("keys") / "keys.toml"))


def check(link: Link, ring: KeyRing) -> dict[str, dict[str, int]]:
    return verify_frames(link.bus, ring, nodes=1)


def test_a_normal_session_is_all_ok_and_agrees_with_the_firmware(ring, tmp_path):
    link = Link(ring)
    link.exchange()
    link.traffic(20)
    res = check(link, ring)
    assert all(set(d) == {"OK"} for d in res.values()), res
    assert res["DRV0_Feedback"]["OK"] == 20 and res["DRV0_Status"]["OK"] == 4 and res["DRV0_Command"]["OK"] == 20
    assert unexplained(res) == {} and reconcile(res, link.firmware_counts()) == []
    # The check can fail: under another key file nothing of the data streams verifies.
    other = load_key_file(generate_key_file(tmp_path / "other.toml"))
    wrong = verify_frames(link.bus, other, nodes=1)
    assert "OK" not in wrong["DRV0_Feedback"] and reconcile(wrong, link.firmware_counts()) != []


@pytest.mark.parametrize("late_after", ["response", "confirm"])
def test_a_repeated_exchange_refuses_the_superseded_sessions_frame(ring, late_after):
    """The guest's case: the start-up exchange runs twice (answers to superseded requests refused, then a second
    exchange after the firmware waited for CmdSynced); a status frame the node sent under the first session is
    handed on after the firmware took the second response. The firmware refuses it, and so does the check, as a
    superseded genuine frame: counted apart, never OK, and the two agree."""
    link = Link(ring)
    req1 = link.put(0x180, link.ini.start(link.tick()))
    resp1 = link.answer(req1)
    link.now += 0.1
    req2 = link.put(0x180, link.ini.poll(link.now))  # the retry before the first answer arrived
    assert link.fw_takes_response(resp1) is SecResult.BAD_FRESHNESS  # an answer to a superseded request
    assert link.fw_takes_response(link.answer(req2)) is OK  # session 1
    link.traffic(6)
    s_old = link.node_sends(link.st_tx)  # session 1's status: held up on its way
    req3 = link.put(0x180, link.ini.start(link.tick()))  # the firmware asks again (no CmdSynced seen in time)
    resp3 = link.answer(req3)
    if late_after == "response":  # handed on between the response and the confirm
        link.put(0x190, resp3)
        r, conf = link.ini.on_response(resp3, link.tick())
        assert r is OK and conf is not None
        assert link.fw_receives(0x170, s_old) is SecResult.BAD_FRESHNESS
        link.node_takes_confirm(link.put(0x1A0, conf))
    else:
        assert link.fw_takes_response(resp3) is OK
        assert link.fw_receives(0x170, s_old) is SecResult.BAD_FRESHNESS
    link.traffic(11)
    res = check(link, ring)
    assert res["DRV0_Status"] == {"OK": 2 + 3, SUPERSEDED: 1}, res
    assert res["DRV0_SyncResponse"] == {"OK": 3} and res["DRV0_SyncConfirm"] == {"OK": 2}
    assert set(res["DRV0_Feedback"]) == set(res["DRV0_Command"]) == {"OK"}
    assert unexplained(res) == {}
    assert reconcile(res, link.firmware_counts()) == []
    # A firmware that had accepted that frame (as a receiver still on the old key would) fails the check.
    counts = link.firmware_counts()
    counts["DRV0_Status"] = {"OK": counts["DRV0_Status"]["OK"] + 1}
    lines = reconcile(res, counts)
    assert any("accepted 6 frames, the check 5" in s for s in lines) and any("refused 0" in s for s in lines), lines


def test_frames_reordered_on_the_way_and_a_replay_are_late_refusals(ring):
    """The guest's frames: three status frames of one session handed on as c, a, b (socketcan's per-CPU receive
    queues under load); the firmware takes c and refuses a and b, the check finds a and b late. A replay of a
    feedback frame is late too."""
    link = Link(ring)
    link.exchange()
    link.traffic(3)
    a, b, c = (link.node_sends(link.st_tx) for _ in range(3))
    assert link.fw_receives(0x170, c) is OK
    assert link.fw_receives(0x170, a) is SecResult.BAD_FRESHNESS
    assert link.fw_receives(0x170, b) is SecResult.BAD_FRESHNESS
    fb = link.node_sends(link.fb_tx)
    assert link.fw_receives(0x120, fb) is OK
    assert link.fw_receives(0x120, fb) is SecResult.BAD_FRESHNESS  # the same frame again
    link.traffic(4)
    res = check(link, ring)
    assert res["DRV0_Status"] == {"OK": 1 + 1 + 1, LATE: 2}, res
    assert res["DRV0_Feedback"] == {"OK": 3 + 1 + 4, LATE: 1}
    assert unexplained(res) == {} and reconcile(res, link.firmware_counts()) == []


def _forge(genuine: bytes, layout_id: int) -> bytes:
    """``genuine`` with another MAC and a right CRC: what a sender without the key can make."""
    lay = layout_by_id(layout_id)
    buf = bytearray(genuine)
    for k in range(4):
        buf[lay.mac_offset + k] ^= 0x5A
    buf[0] = frame_crc(data_id_seed(lay.data_id), buf, lay.length)
    return bytes(buf)


def test_a_forged_frame_fails_the_check(ring):
    link = Link(ring)
    link.exchange()
    link.traffic(3)
    forged = _forge(link.seal(link.st_tx), 0x170)  # the next freshness value, the wrong MAC
    assert link.fw_receives(0x170, forged) is SecResult.BAD_MAC
    link.traffic(3)
    res = check(link, ring)
    assert res["DRV0_Status"] == {"OK": 2, "BAD_MAC": 1}, res
    assert unexplained(res) == {"DRV0_Status": {"BAD_MAC": 1}}
    lines = reconcile(res, link.firmware_counts())
    assert len(lines) == 2 and "BAD_MAC" in lines[0] and "refused 1 frames" in lines[1], lines


def test_a_frame_two_sessions_old_verifies_under_no_key_the_check_keeps(ring):
    """Only the session just replaced explains a late genuine frame: one from the session before that fails."""
    link = Link(ring)
    link.exchange()
    link.traffic(2)
    s_old = link.node_sends(link.st_tx)
    link.exchange()
    link.traffic(2)
    link.exchange()
    assert link.fw_receives(0x170, s_old) is SecResult.BAD_FRESHNESS
    link.traffic(6)
    res = check(link, ring)
    assert res["DRV0_Status"] == {"OK": 1 + 1 + 2, "BAD_MAC": 1}, res
    assert reconcile(res, link.firmware_counts()) != []


def test_a_frame_the_firmware_accepted_under_an_old_key_fails(ring):
    """A firmware that kept checking the status stream with the first session's key after the second exchange
    accepts the superseded frame: its count says OK where the check says superseded, and the check fails."""
    link = Link(ring)
    link.exchange()
    link.traffic(2)
    s_old = link.node_sends(link.st_tx)
    stale_rx = link.st_rx
    fresh_copy = SecuredRx(stale_rx.layout, b"\0" * 16, WINDOW, "python")
    fresh_copy.mac = stale_rx.mac  # the first session's key
    fresh_copy.fresh.sync(stale_rx.fresh.last)
    link.exchange()
    link.put(0x170, s_old)
    assert fresh_copy.check(s_old) is OK  # the buggy receiver takes it
    res = check(link, ring)
    assert res["DRV0_Status"][SUPERSEDED] == 1 and "OK" in res["DRV0_Status"]
    counts = link.firmware_counts()
    counts["DRV0_Status"]["OK"] += 1  # what that firmware reports: one more accepted
    lines = reconcile(res, counts)
    assert lines and "the receiver accepted" in lines[0], lines


def test_a_repeated_confirm_or_response_rekeys_nothing(ring):
    """Each exchange is used once by the check: replaying its response and confirm later neither re-keys the
    streams nor rewinds their freshness, so a replay of that session's early frames stays refused."""
    link = Link(ring)
    link.exchange()
    resp, conf = link.bus[1].data, link.bus[2].data
    first_fb = link.node_sends(link.fb_tx)
    assert link.fw_receives(0x120, first_fb) is OK
    link.traffic(3)
    link.put(0x190, resp)
    link.put(0x1A0, conf)
    link.put(0x120, first_fb)  # the replayed feedback frame
    res = check(link, ring)
    assert res["DRV0_Feedback"] == {"OK": 4, LATE: 1}, res
    assert res["DRV0_SyncConfirm (no matching response)"] == {"BAD_FRESHNESS": 1}
