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

from mwomr.hal.can.hook import FrameHook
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


# --- The same on the HAL and the simulated nodes (host reproduction of the guest's run) --------------------------
# The firmware's CanHal and the driver nodes over python-can's virtual bus, the frames.log written by the HAL's
# FrameRecorder and read back with python-can; a hook on the node side (between its codec and the bus) holds
# DRV0's status frames and hands them on after a later frame, so that they reach the bus, the firmware and its log
# out of order, as socketcan's per-CPU receive queues handed them on in the guest.


class HoldStatus(FrameHook):
    """A node-side hook: holds DRV0's status frames from the ``first``-th on (``count`` of them, or every
    one until the release) and hands them on, in order, right after the first later frame ``release`` matches."""

    def __init__(self, first: int, release, count: int | None = None) -> None:
        self.first, self.release, self.count = first, release, count
        self.statuses = 0
        self.held: list = []
        self.go = False
        self.done = False

    def tx(self, msg, now_s):
        import copy

        if msg.arbitration_id == 0x170 and not self.done and not self.go:
            self.statuses += 1
            if self.statuses >= self.first and (self.count is None or len(self.held) < self.count):
                m = copy.copy(msg)
                m.data = bytearray(msg.data)  # the node reuses its message: keep a copy
                self.held.append(m)
                return None
        if self.held and not self.go and self.release(msg):
            self.go = True
        return msg

    def tx_pending(self, now_s):
        if self.go and self.held:
            m = self.held.pop(0)
            self.done = not self.held
            return m
        return None


def _run(tmp_path, hook, cycles: int = 120, forge_at: int | None = None):
    """A secured lockstep run with ``hook`` on the nodes; (frames.log read back, the HAL's secoc stats, ring)."""
    import os

    can = pytest.importorskip("can")
    from mwomr.firmware.references import make_reference
    from mwomr.firmware.rt.clock import LockstepClock
    from mwomr.hal.can import CanHal, FrameRecorder
    from mwomr.hal.can.secoc.endpoints import fw_receive_ids, node_receive_ids
    from mwomr.host_sim.driver_node import DriverNodes
    from mwomr.host_sim.world import make_world
    from mwomr.tools.runs.config import load_full_config

    kf = generate_key_file(tmp_path / "keys.toml")
    cfg = load_full_config(None).replace({"can": {"secoc": True, "key_file": str(kf)}})
    ch = f"secoc-logcheck-{os.getpid()}-{tmp_path.name}"

    def filters(ids):
        return [{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in ids]

    fw_bus = can.Bus(interface="virtual", channel=ch, can_filters=filters(fw_receive_ids(True)))
    node_bus = can.Bus(interface="virtual", channel=ch, can_filters=filters(node_receive_ids(True)))
    spoof = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    nodes = DriverNodes(cfg, node_bus, make_world(cfg, 0, make_reference("circle", cfg).start_pose), hook=hook)
    nodes.poll(0.0)
    hal = CanHal(cfg, LockstepClock(cfg.loop.period_s), bus=fw_bus, pump=nodes.poll)
    path = tmp_path / "frames.log"
    writer = can.Logger(str(path))
    hal.recorder = FrameRecorder(writer, 8192, "vcan0")
    try:
        hal.configure()
        hal.activate()
        counts = [0] * 4
        for i in range(cycles):
            hal.write([0.1, -0.2, 0.3, -0.4])
            hal.read(counts)
            hal.wait_tick()
            if forge_at is not None and i == forge_at:
                data = bytes(nodes.nodes[0].st_msg.data)  # the last status DRV0 sent
                spoof.send(can.Message(arbitration_id=0x170, data=_forge_next(data), is_fd=True,
                                       bitrate_switch=True, is_extended_id=False))
        stats = hal.stats()["secoc"]
    finally:
        hal.close()
        writer.stop()
        for b in (fw_bus, node_bus, spoof):
            b.shutdown()
    return list(can.LogReader(str(path))), stats, load_key_file(kf)


def _forge_next(genuine: bytes) -> bytes:
    """A status frame at the next freshness value after ``genuine``'s, with a MAC guessed: what a sender without the
    key can make (CRC and counter right)."""
    lay = layout_by_id(0x170)
    buf = bytearray(genuine)
    fv = (buf[lay.fv_offset] | buf[lay.fv_offset + 1] << 8) + 1
    buf[lay.fv_offset], buf[lay.fv_offset + 1] = fv & 0xFF, (fv >> 8) & 0xFF
    buf[1] = (buf[1] & 0xF0) | (fv & 0x0F)
    for k in range(4):
        buf[lay.mac_offset + k] ^= 0xA5
    buf[0] = frame_crc(data_id_seed(lay.data_id), buf, lay.length)
    return bytes(buf)


def _firmware(stats) -> dict[str, dict[str, int]]:
    return {f"DRV{n}_{what.capitalize()}": node[what] for n, node in enumerate(stats["nodes"])
            for what in ("feedback", "status")}


def test_host_run_with_a_status_frame_overtaken_passes_as_one_late_refusal(tmp_path):
    """DRV0's third status frame is handed on after its fourth: the firmware takes the fourth and refuses the
    third (BAD_FRESHNESS); the check of the firmware's frames.log finds it late, and agrees with the firmware."""
    hook = HoldStatus(3, lambda m: m.arbitration_id == 0x170, count=1)
    frames, stats, ring = _run(tmp_path, hook)
    assert hook.done, "the held frame was handed on"
    assert stats["nodes"][0]["status"].get("BAD_FRESHNESS") == 1, stats["nodes"][0]
    res = verify_frames(frames, ring)
    assert res["DRV0_Status"].get(LATE) == 1 and SUPERSEDED not in res["DRV0_Status"], res["DRV0_Status"]
    assert unexplained(res) == {}
    assert reconcile(res, _firmware(stats)) == []


def test_host_run_with_a_repeated_exchange_passes_its_superseded_frames(tmp_path):
    """DRV0's status frames after its first confirm are held until its next SyncResponse: the firmware, without
    CmdSynced for 0.1 s, runs the exchange again, and then receives the first session's frames after the second
    response. It refuses them; the check finds them superseded (not late, not OK) and agrees."""
    hook = HoldStatus(1, lambda m: m.arbitration_id == 0x190)
    frames, stats, ring = _run(tmp_path, hook)
    node = stats["nodes"][0]
    assert hook.done and node["sessions"] == 2 and node["sync_restarts"] >= 1, node
    refused = node["status"].get("BAD_FRESHNESS", 0)
    assert refused >= 1, node
    res = verify_frames(frames, ring)
    assert res["DRV0_Status"].get(SUPERSEDED) == refused and LATE not in res["DRV0_Status"], res["DRV0_Status"]
    assert res["DRV0_SyncConfirm"] == {"OK": 2}
    assert unexplained(res) == {}
    assert reconcile(res, _firmware(stats)) == []


def test_host_run_with_a_forged_status_frame_fails(tmp_path):
    """The same overtaken-frame run with a forged DRV0 status frame sent by a third party: the firmware refuses it
    (BAD_MAC), the check finds it verifies under no key, and the check fails."""
    hook = HoldStatus(3, lambda m: m.arbitration_id == 0x170, count=1)
    frames, stats, ring = _run(tmp_path, hook, forge_at=60)
    assert stats["nodes"][0]["status"].get("BAD_MAC") == 1, stats["nodes"][0]
    res = verify_frames(frames, ring)
    assert res["DRV0_Status"].get("BAD_MAC") == 1 and res["DRV0_Status"].get(LATE) == 1, res["DRV0_Status"]
    assert unexplained(res) == {"DRV0_Status": {"BAD_MAC": 1}}
    lines = reconcile(res, _firmware(stats))
    assert len(lines) == 2 and "BAD_MAC" in lines[0], lines
