"""The motor-driver bus protocol: the hand-written codec against cantools decoding the DBC, the CRC table against
crccheck, the E2E rules (bit flips, data IDs, alive counter), fuzzed decoding, and the hot path's allocations."""

import dis
import gc
import math
import tracemalloc

import cantools
import pytest
from crccheck.crc import Crc8SaeJ1850
from hypothesis import assume, given
from hypothesis import strategies as st

from mwomr.hal.can.protocol import DBC_PATH, codec, e2e
from mwomr.hal.can.protocol.codec import (
    CMD_DATA_IDS,
    CMD_DLC,
    CMD_IDS,
    DUTY_LSB,
    FEEDBACK_DATA_IDS,
    FEEDBACK_DLC,
    FEEDBACK_IDS,
    NODE_WHEELS,
    STATUS_DATA_IDS,
    STATUS_DLC,
    STATUS_IDS,
    CommandMode,
    FirmwareRx,
    NodeRx,
    command_tx,
    feedback_tx,
    pack_command,
    pack_feedback,
    pack_status,
    status_tx,
)
from mwomr.hal.can.protocol.e2e import E2ERx, E2ETx, Result

DB = cantools.database.load_file(str(DBC_PATH), strict=True)

DLC = {
    **{i: CMD_DLC for i in CMD_IDS}, **{i: FEEDBACK_DLC for i in FEEDBACK_IDS}, **{i: STATUS_DLC for i in STATUS_IDS}
}
DATA_ID = dict(zip(CMD_IDS + FEEDBACK_IDS + STATUS_IDS, CMD_DATA_IDS + FEEDBACK_DATA_IDS + STATUS_DATA_IDS))
ALL_IDS = tuple(DLC)

nodes = st.sampled_from((0, 1))
duty = st.floats(-1.0, 1.0, allow_nan=False)
u32 = st.integers(0, 0xFFFFFFFF)


def ref_crc(data_id: int, frame: bytes) -> int:
    """The E2E CRC as documented: crccheck's CRC-8 SAE J1850 over data ID (low, high) and bytes 1..DLC-1."""
    return Crc8SaeJ1850.calc(bytes([data_id & 0xFF, data_id >> 8]) + bytes(frame[1:]))


def with_crc(arbitration_id: int, frame: bytes) -> bytes:
    """A frame encoded by cantools with its CRC byte filled in from the reference CRC."""
    frame = bytearray(frame)
    frame[0] = ref_crc(DATA_ID[arbitration_id], frame)
    return bytes(frame)


def names(node: int, kind: str) -> tuple[str, str]:
    w = NODE_WHEELS[node]
    return f"{kind}_W{w[0] + 1}", f"{kind}_W{w[1] + 1}"


# ---------------------------------------------------------------------------------------------------------------
# The DBC and the codec describe the same protocol.


def test_dbc_ids_lengths_data_ids_and_rates_match_the_codec():
    defs = DB.dbc.attribute_definitions["MwomrRateSource"].choices
    for node in (0, 1):
        for ids, data_ids, dlc, kind, sender, loop in (
            (CMD_IDS, CMD_DATA_IDS, CMD_DLC, "Command", "FW", True),
            (FEEDBACK_IDS, FEEDBACK_DATA_IDS, FEEDBACK_DLC, "Feedback", f"DRV{node}", True),
            (STATUS_IDS, STATUS_DATA_IDS, STATUS_DLC, "Status", f"DRV{node}", False),
        ):
            m = DB.get_message_by_frame_id(ids[node])
            assert m.name == f"DRV{node}_{kind}" == codec.MESSAGE_NAMES[ids[node]]
            assert m.length == dlc and not m.is_extended_frame and not m.is_fd
            assert m.senders == [sender]
            assert m.dbc.attributes["E2EDataID"].value == data_ids[node]
            assert (defs[m.dbc.attributes["MwomrRateSource"].value] == "LoopRate") is loop
            assert m.cycle_time == (1 if loop else round(codec.STATUS_PERIOD_S * 1000))
            crc, counter = m.get_signal_by_name("CRC"), m.get_signal_by_name("Counter")
            assert (crc.start, crc.length, counter.start, counter.length) == (0, 8, 8, 4)
    # The six control frames, and the beacon node's fix (tests/hal/test_can_beacon.py checks that one).
    assert len(DB.messages) == 7 and DB.get_message_by_name("BCN_Fix").frame_id == 0x140
    # Priorities: every command outranks every feedback frame, which outranks every status frame.
    assert max(CMD_IDS) < min(FEEDBACK_IDS) and max(FEEDBACK_IDS) < min(STATUS_IDS) and max(STATUS_IDS) < 0x800
    assert len(set(DATA_ID.values())) == 6


# ---------------------------------------------------------------------------------------------------------------
# CRC


def test_crc_check_value_and_table():
    assert e2e.crc8_j1850(b"123456789") == 0x4B == Crc8SaeJ1850.calc(b"123456789")
    assert len(e2e.CRC8_TABLE) == 256 and e2e.CRC8_TABLE[1] == 0x1D


@given(st.binary(max_size=64))
def test_crc_matches_crccheck_on_arbitrary_bytes(data):
    assert e2e.crc8_j1850(data) == Crc8SaeJ1850.calc(data)
    assert e2e.crc8_j1850(bytearray(data)) == Crc8SaeJ1850.calc(data)


@given(st.integers(0, 0xFFFF), st.binary(min_size=2, max_size=8))
def test_e2e_crc_covers_data_id_then_bytes_1_onwards(data_id, frame):
    assert e2e.e2e_crc(data_id, frame, len(frame)) == ref_crc(data_id, frame)
    buf = bytearray(frame)
    tx = E2ETx(data_id)
    e2e.protect(buf, len(buf), tx)
    assert buf[0] == ref_crc(data_id, buf)


# ---------------------------------------------------------------------------------------------------------------
# Round trips: codec -> cantools, cantools -> codec, for every frame type.


@given(nodes, st.lists(duty, min_size=4, max_size=4), st.sampled_from(list(CommandMode)), st.integers(0, 40))
def test_command_codec_to_cantools_and_back(node, duties, mode, n_before):
    tx = command_tx(node)
    buf = bytearray(CMD_DLC)
    rx = NodeRx(node)
    for _ in range(n_before):  # any point of the counter cycle
        pack_command(buf, node, duties, mode, tx)
        assert rx.decode(CMD_IDS[node], buf) == Result.OK
    counter = tx.counter
    pack_command(buf, node, duties, mode, tx)
    dec = DB.decode_message(CMD_IDS[node], bytes(buf), decode_choices=False)
    wa, wb = NODE_WHEELS[node]
    na, nb = names(node, "Duty")
    assert abs(dec[na] - duties[wa]) <= DUTY_LSB / 2 + 1e-15
    assert abs(dec[nb] - duties[wb]) <= DUTY_LSB / 2 + 1e-15
    assert dec["Mode"] == mode and dec["Counter"] == counter
    assert dec["CRC"] == ref_crc(CMD_DATA_IDS[node], buf)
    assert rx.decode(CMD_IDS[node], buf) == Result.OK
    assert rx.command.duties[wa] == dec[na] and rx.command.duties[wb] == dec[nb]
    assert rx.command.mode == mode


@given(nodes, st.integers(-32767, 32767), st.integers(-32767, 32767), st.integers(0, 2), st.integers(0, 15))
def test_command_cantools_to_codec(node, raw_a, raw_b, mode, counter):
    na, nb = names(node, "Duty")
    values = {"CRC": 0, "Counter": counter, "Mode": mode, na: raw_a * DUTY_LSB, nb: raw_b * DUTY_LSB}
    frame = with_crc(CMD_IDS[node], DB.encode_message(CMD_IDS[node], values, strict=True))
    rx = NodeRx(node)
    assert rx.decode(CMD_IDS[node], frame) == Result.OK
    dec = DB.decode_message(CMD_IDS[node], frame, decode_choices=False)
    wa, wb = NODE_WHEELS[node]
    assert rx.command.duties[wa] == dec[na] and rx.command.duties[wb] == dec[nb]
    assert rx.command.mode == dec["Mode"] == mode


def test_command_out_of_range_duties_and_reserved_mode():
    buf = bytearray(CMD_DLC)
    rx = NodeRx(0)
    pack_command(buf, 0, [7.0, -math.inf, 0.0, 0.0], CommandMode.ENABLE, command_tx(0))
    assert rx.decode(CMD_IDS[0], buf) == Result.OK and rx.command.duties[:2] == [1.0, -1.0]
    pack_command(buf, 0, [math.nan, -1.5, 0.0, 0.0], CommandMode.ENABLE, tx := command_tx(0))
    rx = NodeRx(0)
    assert rx.decode(CMD_IDS[0], buf) == Result.OK and rx.command.duties[:2] == [0.0, -1.0]
    # raw -32768 (only a foreign sender makes it) is clamped to -1; the reserved mode 3 reads as DISABLE.
    frame = bytearray(DB.encode_message(CMD_IDS[0], {"CRC": 0, "Counter": 1, "Mode": 3, "Duty_W1": -32768 * DUTY_LSB,
                                                      "Duty_W2": 0.0}, strict=False))
    frame = with_crc(CMD_IDS[0], frame)
    assert rx.decode(CMD_IDS[0], frame) == Result.OK
    assert rx.command.duties[0] == -1.0 and rx.command.mode == CommandMode.DISABLE
    assert tx.counter == 1


@given(nodes, st.lists(u32, min_size=4, max_size=4), st.integers(0, 7))
def test_feedback_codec_to_cantools_and_back(node, counts, flags):
    buf = bytearray(FEEDBACK_DLC)
    pack_feedback(buf, node, counts, flags, feedback_tx(node))
    dec = DB.decode_message(FEEDBACK_IDS[node], bytes(buf), decode_choices=False)
    wa, wb = NODE_WHEELS[node]
    na, nb = names(node, "Count")
    assert dec[na] == counts[wa] & 0xFFFFFF and dec[nb] == counts[wb] & 0xFFFFFF
    assert (dec["Enabled"], dec["Fault"], dec["CmdFresh"]) == (flags & 1, flags >> 1 & 1, flags >> 2 & 1)
    assert dec["Counter"] == 0 and dec["CRC"] == ref_crc(FEEDBACK_DATA_IDS[node], buf)
    rx = FirmwareRx()
    assert rx.decode(FEEDBACK_IDS[node], buf) == Result.OK
    # The first accepted frame starts the unwrapped counter at the 24 transmitted bits.
    assert rx.counts_u32[wa] == dec[na] and rx.counts_u32[wb] == dec[nb]
    assert rx.feedback[node].flags == flags


@given(nodes, st.integers(0, 0xFFFFFF), st.integers(0, 0xFFFFFF), st.integers(0, 1), st.integers(0, 1),
       st.integers(0, 1), st.integers(0, 15))
def test_feedback_cantools_to_codec(node, ca, cb, en, fault, fresh, counter):
    na, nb = names(node, "Count")
    values = {"CRC": 0, "Counter": counter, "Enabled": en, "Fault": fault, "CmdFresh": fresh, na: ca, nb: cb}
    frame = with_crc(FEEDBACK_IDS[node], DB.encode_message(FEEDBACK_IDS[node], values, strict=True))
    rx = FirmwareRx()
    assert rx.decode(FEEDBACK_IDS[node], frame) == Result.OK
    wa, wb = NODE_WHEELS[node]
    assert (rx.counts_u32[wa], rx.counts_u32[wb]) == (ca, cb)
    assert rx.feedback[node].flags == en | fault << 1 | fresh << 2


@given(
    nodes, st.integers(0, 15), st.integers(0, 255), st.floats(0.0, 655.35), st.floats(-40.0, 215.0),
    st.integers(0, 10_000),
)
def test_status_codec_to_cantools_and_back(node, state, fault, volts, temp, rejected):
    buf = bytearray(STATUS_DLC)
    pack_status(buf, state, fault, volts, temp, rejected, status_tx(node))
    dec = DB.decode_message(STATUS_IDS[node], bytes(buf), decode_choices=False)
    assert dec["State"] == state and dec["FaultReason"] == fault and dec["CmdRejected"] == rejected % 256
    assert abs(dec["BusVoltage"] - volts) <= 0.005 + 1e-9
    assert abs(dec["Temperature"] - temp) <= 0.5
    assert dec["CRC"] == ref_crc(STATUS_DATA_IDS[node], buf)
    rx = FirmwareRx()
    assert rx.decode(STATUS_IDS[node], buf) == Result.OK
    s = rx.status[node]
    assert (s.state, s.fault, s.cmd_rejected) == (state, fault, rejected % 256)
    assert s.bus_voltage_V == dec["BusVoltage"] and s.temperature_degC == dec["Temperature"]


@given(nodes, st.integers(0, 15), st.integers(0, 255), st.integers(0, 65535), st.integers(0, 255),
       st.integers(0, 255), st.integers(0, 15))
def test_status_cantools_to_codec(node, state, fault, raw_v, raw_t, rejected, counter):
    values = {"CRC": 0, "Counter": counter, "State": state, "FaultReason": fault, "BusVoltage": raw_v * 0.01,
              "Temperature": raw_t - 40, "CmdRejected": rejected}
    frame = with_crc(STATUS_IDS[node], DB.encode_message(STATUS_IDS[node], values, strict=True))
    dec = DB.decode_message(STATUS_IDS[node], frame, decode_choices=False)
    rx = FirmwareRx()
    assert rx.decode(STATUS_IDS[node], frame) == Result.OK
    s = rx.status[node]
    assert (s.state, s.fault, s.cmd_rejected) == (state, fault, rejected)
    assert s.bus_voltage_V == dec["BusVoltage"] and s.temperature_degC == dec["Temperature"]


def test_status_saturates_and_sends_nan_on_the_safe_side():
    buf = bytearray(STATUS_DLC)
    tx = status_tx(1)
    rx = FirmwareRx()
    for volts, temp, want_v, want_t in ((1e9, 1e9, 655.35, 215.0), (-3.0, -300.0, 0.0, -40.0),
                                        (math.nan, math.nan, 0.0, 215.0)):
        pack_status(buf, 3, 2, volts, temp, 0, tx)
        assert rx.decode(STATUS_IDS[1], buf) == Result.OK
        assert rx.status[1].bus_voltage_V == pytest.approx(want_v) and rx.status[1].temperature_degC == want_t


# ---------------------------------------------------------------------------------------------------------------
# Encoder counts across the 24-bit and the U32 wrap.


@given(nodes, u32, u32, st.lists(st.tuples(st.integers(-(2**23) + 1, 2**23 - 1),
                                            st.integers(-(2**23) + 1, 2**23 - 1)), min_size=1, max_size=60))
def test_unwrapped_counts_follow_the_node_counters_through_the_u32_wrap(node, start_a, start_b, steps):
    wa, wb = NODE_WHEELS[node]
    counts = [0, 0, 0, 0]
    counts[wa], counts[wb] = start_a, start_b
    tx, rx, buf = feedback_tx(node), FirmwareRx(), bytearray(FEEDBACK_DLC)
    pack_feedback(buf, node, counts, 0, tx)
    assert rx.decode(FEEDBACK_IDS[node], buf) == Result.OK
    r0 = list(rx.counts_u32)
    for da, db in steps:
        counts[wa] = (counts[wa] + da) & 0xFFFFFFFF  # the node's FPGA counters wrap at 2^32
        counts[wb] = (counts[wb] + db) & 0xFFFFFFFF
        pack_feedback(buf, node, counts, 0, tx)
        assert rx.decode(FEEDBACK_IDS[node], buf) == Result.OK
        for w, start in ((wa, start_a), (wb, start_b)):
            got = rx.counts_u32[w]
            assert 0 <= got <= 0xFFFFFFFF
            assert (got - r0[w]) & 0xFFFFFFFF == (counts[w] - start) & 0xFFFFFFFF
            assert got & 0xFFFFFF == counts[w] & 0xFFFFFF


def test_counts_cross_the_u32_wrap_both_ways_and_survive_lost_frames():
    counts = [0xFFFFFF00, 5, 0, 0]
    tx, rx, buf = feedback_tx(0), FirmwareRx(), bytearray(FEEDBACK_DLC)
    pack_feedback(buf, 0, counts, 0, tx)
    rx.decode(FEEDBACK_IDS[0], buf)
    first = rx.counts_u32[0]
    total = 0
    for k in range(301):  # the last frame (k = 300) is received
        counts[0] = (counts[0] + 3) & 0xFFFFFFFF  # forwards through 2^32 -> 0
        counts[1] = (counts[1] - 7) & 0xFFFFFFFF  # backwards through 0 -> 2^32 - 1
        total += 3
        pack_feedback(buf, 0, counts, 0, tx)
        if k % 3:  # two frames in three are lost; the counter window (max_delta 3) still accepts the third
            continue
        assert rx.decode(FEEDBACK_IDS[0], buf) == Result.OK
        assert (rx.counts_u32[0] - first) & 0xFFFFFFFF == total
    assert counts[0] < 0x1000 and counts[1] > 0xFFFFF000  # both really wrapped
    assert rx.counts_u32[1] & 0xFFFFFF == counts[1] & 0xFFFFFF
    assert rx.feedback[0].e2e.lost > 0 and rx.feedback[0].e2e.bad_counter == 0


# ---------------------------------------------------------------------------------------------------------------
# E2E: corruption, data IDs, counters.


def packed(arbitration_id: int, seed: int = 0) -> bytearray:
    """A valid frame of any of the six messages, with a payload that depends on ``seed``."""
    node = ALL_IDS.index(arbitration_id) % 2
    buf = bytearray(DLC[arbitration_id])
    if arbitration_id in CMD_IDS:
        pack_command(buf, node, [((seed * 37 + k) % 201 - 100) / 100 for k in range(4)], seed % 3, command_tx(node))
    elif arbitration_id in FEEDBACK_IDS:
        pack_feedback(buf, node, [(seed * 2654435761 + k) & 0xFFFFFFFF for k in range(4)], seed % 8,
                      feedback_tx(node))
    else:
        pack_status(buf, seed % 16, seed % 256, seed % 60000 / 100, seed % 250 - 40, seed, status_tx(node))
    return buf


def receiver_for(arbitration_id: int):
    node = ALL_IDS.index(arbitration_id) % 2
    return NodeRx(node) if arbitration_id in CMD_IDS else FirmwareRx()


def snapshot(rx) -> tuple:
    if isinstance(rx, NodeRx):
        return tuple(rx.command.duties) + (rx.command.mode, rx.command.e2e.last_counter)
    return tuple(rx.counts_u32) + tuple((f.flags, f.e2e.last_counter) for f in rx.feedback) + tuple(
        (s.state, s.fault, s.bus_voltage_V, s.temperature_degC, s.cmd_rejected, s.e2e.last_counter)
        for s in rx.status)


@pytest.mark.parametrize("arbitration_id", ALL_IDS)
def test_every_single_bit_flip_is_rejected_and_changes_nothing(arbitration_id):
    for seed in range(5):
        frame = packed(arbitration_id, seed)
        for bit in range(8 * len(frame)):
            rx = receiver_for(arbitration_id)
            before = snapshot(rx)
            bad = bytearray(frame)
            bad[bit // 8] ^= 1 << (bit % 8)
            assert rx.decode(arbitration_id, bad) == Result.BAD_CRC
            assert snapshot(rx) == before
        assert receiver_for(arbitration_id).decode(arbitration_id, frame) == Result.OK


@given(st.sampled_from(ALL_IDS), st.integers(0, 10_000), st.integers(0, 63))
def test_single_bit_flips_on_arbitrary_payloads(arbitration_id, seed, bit):
    frame = packed(arbitration_id, seed)
    bit %= 8 * len(frame)
    frame[bit // 8] ^= 1 << (bit % 8)
    assert receiver_for(arbitration_id).decode(arbitration_id, frame) == Result.BAD_CRC


SAME_LAYOUT = [(a, b) for a in ALL_IDS for b in ALL_IDS if a != b and DLC[a] == DLC[b]]


@pytest.mark.parametrize(("protected_as", "received_as"), SAME_LAYOUT)
@given(seed=st.integers(0, 10_000))
def test_a_misrouted_frame_is_rejected_through_its_data_id(protected_as, received_as, seed):
    # A valid frame of one message arriving under the ID of another with the same layout (node 0's command on
    # node 1's ID, say): only the data ID tells them apart.
    frame = packed(protected_as, seed)
    assert receiver_for(received_as).decode(received_as, frame) == Result.BAD_CRC


@given(st.sampled_from(list(DATA_ID.values())), st.sampled_from(list(DATA_ID.values())),
       st.binary(min_size=2, max_size=8))
def test_every_shipped_data_id_rejects_every_other(id_a, id_b, payload):
    buf = bytearray(payload)
    e2e.protect(buf, len(buf), E2ETx(id_a))
    assert e2e.check(buf, len(buf), E2ERx(id_b)) == (Result.OK if id_a == id_b else Result.BAD_CRC)


@given(st.integers(0, 0xFF), st.integers(0, 0xFF), st.integers(0, 0xFF), st.binary(min_size=6, max_size=8))
def test_data_ids_sharing_the_high_byte_are_always_told_apart(high, lo_a, lo_b, payload):
    assume(lo_a != lo_b)
    buf = bytearray(payload)
    e2e.protect(buf, len(buf), E2ETx(high << 8 | lo_a))
    assert e2e.check(buf, len(buf), E2ERx(high << 8 | lo_b)) == Result.BAD_CRC
    assert e2e.check(buf, len(buf), E2ERx(high << 8 | lo_a)) == Result.OK


def test_why_the_data_ids_share_a_high_byte():
    # Two IDs whose difference is the generator x^8+x^4+x^3+x^2+1 itself (0x11D, fed low byte first) give the
    # same CRC for every payload: a CRC-8 cannot tell every pair of 16-bit data IDs apart. The shipped IDs
    # avoid such pairs by construction (the test above), and this is the counter-example that shows it matters.
    buf = bytearray(b"\x00\x05\x10\x20\x30\x40")
    e2e.protect(buf, 6, E2ETx(0x0000))
    assert e2e.check(buf, 6, E2ERx(0x1D01)) == Result.OK
    assert all((a ^ b) >> 8 == 0 for a in DATA_ID.values() for b in DATA_ID.values())


def _stream(n: int, data_id: int = 0x4D10) -> list[bytes]:
    tx = E2ETx(data_id)
    frames = []
    for k in range(n):
        buf = bytearray([0, 0, k & 0xFF, 0x5A, 0xA5, k >> 8 & 0xFF])
        e2e.protect(buf, 6, tx)
        frames.append(bytes(buf))
    return frames


def test_counter_wraps_from_15_to_0():
    frames = _stream(40)
    rx = E2ERx(0x4D10)
    assert [f[1] & 0x0F for f in frames[14:18]] == [14, 15, 0, 1]
    assert all(e2e.check(f, 6, rx) == Result.OK for f in frames)
    assert (rx.accepted, rx.lost, rx.bad_counter, rx.last_counter) == (40, 0, 0, 39 % 16)


def test_repeated_and_replayed_old_frames_are_rejected():
    frames = _stream(20)
    rx = E2ERx(0x4D10, max_delta=3)
    for f in frames[:10]:
        assert e2e.check(f, 6, rx) == Result.OK
    assert e2e.check(frames[9], 6, rx) == Result.BAD_COUNTER  # repeated
    assert e2e.check(frames[9], 6, rx) == Result.BAD_COUNTER  # a stuck sender is never accepted again
    for old in (8, 5, 0, 1, 2, 3, 4):  # replayed, also as a consecutive sequence
        assert e2e.check(frames[old], 6, rx) == Result.BAD_COUNTER
    assert rx.last_counter == 9
    assert e2e.check(frames[10], 6, rx) == Result.OK  # the stream goes on
    assert rx.bad_counter == 9 and rx.lost == 0


@given(st.integers(1, 14), st.integers(0, 15), st.lists(st.integers(0, 15), max_size=40))
def test_only_counters_1_to_max_delta_ahead_of_the_last_accepted_are_accepted(max_delta, first, counters):
    rx = E2ERx(0x4D20, max_delta)
    buf = bytearray(8)
    last = None
    for counter in [first] + counters:
        tx = E2ETx(0x4D20)
        tx.counter = counter
        e2e.protect(buf, 8, tx)
        result = e2e.check(buf, 8, rx)
        if last is None or 1 <= (counter - last) % 16 <= max_delta:
            assert result == Result.OK
            last = counter
        else:
            assert result == Result.BAD_COUNTER
        assert rx.last_counter == last


def test_lost_frames_within_the_window_are_accepted_and_counted_and_a_jump_recovers():
    frames = _stream(40)
    rx = E2ERx(0x4D10, max_delta=3)
    assert e2e.check(frames[0], 6, rx) == Result.OK
    assert e2e.check(frames[3], 6, rx) == Result.OK  # delta 3: two lost
    assert rx.lost == 2
    # A gap of 5 frames (delta 6) is beyond the window: rejected until the counter comes round again, at the
    # latest 16 - max_delta frames later...
    results = [e2e.check(f, 6, rx) for f in frames[9:21]]
    assert results[:-1] == [Result.BAD_COUNTER] * 11 and results[-1] == Result.OK  # frame 20: counter 3 + 1 + 16
    # ... or at once after the caller resets the receiver (it saw a timeout, or the sender's restart).
    rx.reset()
    assert e2e.check(frames[30], 6, rx) == Result.OK


def test_first_frame_is_accepted_at_any_counter_and_the_window_is_validated():
    frames = _stream(16)
    for f in frames:
        assert e2e.check(f, 6, E2ERx(0x4D10)) == Result.OK
    for bad in (0, 15, 2.0, True):
        with pytest.raises(ValueError, match="max_delta"):
            E2ERx(0x4D10, max_delta=bad)
    with pytest.raises(ValueError, match="data_id"):
        E2ETx(0x10000)


# ---------------------------------------------------------------------------------------------------------------
# Fuzzing: any ID, any length, any bytes.

ids = st.one_of(st.sampled_from(ALL_IDS), st.integers(-(2**40), 2**40), st.integers(0, 0x7FF))
payloads = st.one_of(
    st.binary(max_size=64),
    st.sampled_from(ALL_IDS).flatmap(lambda i: st.binary(min_size=DLC[i], max_size=DLC[i])),
)
buffers = st.sampled_from((bytes, bytearray, memoryview))


def _accepted_frame_is_genuine(arbitration_id: int, data) -> None:
    assert arbitration_id in DLC and len(data) == DLC[arbitration_id]
    assert data[0] == ref_crc(DATA_ID[arbitration_id], bytes(data))


@given(st.lists(st.tuples(ids, payloads, buffers), max_size=30))
def test_decode_never_raises_and_never_accepts_a_bad_crc(frames):
    receivers = (FirmwareRx(), NodeRx(0), NodeRx(1))
    for arbitration_id, payload, kind in frames:
        data = kind(payload)
        for rx in receivers:
            result = rx.decode(arbitration_id, data)
            assert isinstance(result, Result)
            if result == Result.OK:
                _accepted_frame_is_genuine(arbitration_id, data)
            elif arbitration_id not in DLC or (isinstance(rx, NodeRx) and arbitration_id != rx.arbitration_id) \
                    or (isinstance(rx, FirmwareRx) and arbitration_id in CMD_IDS):
                assert result == Result.WRONG_ID
            elif len(data) != DLC[arbitration_id]:
                assert result == Result.BAD_LENGTH
    for rx in receivers:
        assert sum(rx.results) == len(frames)


@given(st.sampled_from(ALL_IDS), st.integers(0, 10_000), st.integers(1, 255), st.integers(0, 64))
def test_a_valid_frame_with_a_wrong_crc_or_length_is_rejected(arbitration_id, seed, crc_error, length):
    frame = packed(arbitration_id, seed)
    bad = bytearray(frame)
    bad[0] ^= crc_error
    assert receiver_for(arbitration_id).decode(arbitration_id, bad) == Result.BAD_CRC
    assume(length != len(frame))
    resized = (bytes(frame) * 9)[:length]
    assert receiver_for(arbitration_id).decode(arbitration_id, resized) == Result.BAD_LENGTH


any_float = st.floats(allow_nan=True, allow_infinity=True)
any_int = st.integers(-(2**70), 2**70)


@given(nodes, st.lists(any_float, min_size=4, max_size=4), any_int, st.lists(any_int, min_size=4, max_size=4),
       any_int, any_int, any_int, any_float, any_float, any_int)
def test_pack_functions_never_raise_and_always_make_valid_frames(
    node, duties, mode, counts, flags, state, fault, volts, temp, rejected
):
    cmd, fb, stat = bytearray(CMD_DLC), bytearray(FEEDBACK_DLC), bytearray(STATUS_DLC)
    pack_command(cmd, node, duties, mode, command_tx(node))
    pack_feedback(fb, node, counts, flags, feedback_tx(node))
    pack_status(stat, state, fault, volts, temp, rejected, status_tx(node))
    rx = NodeRx(node)
    assert rx.decode(CMD_IDS[node], cmd) == Result.OK
    assert all(-1.0 <= d <= 1.0 for d in rx.command.duties)
    assert FirmwareRx().decode(FEEDBACK_IDS[node], fb) == Result.OK
    assert FirmwareRx().decode(STATUS_IDS[node], stat) == Result.OK
    for frame_id, frame in ((CMD_IDS[node], cmd), (FEEDBACK_IDS[node], fb), (STATUS_IDS[node], stat)):
        DB.decode_message(frame_id, bytes(frame))  # cantools reads it as well


# ---------------------------------------------------------------------------------------------------------------
# The hot path allocates nothing that lasts.


def test_packing_and_unpacking_10000_frames_allocates_nothing_that_lasts():
    cmd, fb, st_ = bytearray(CMD_DLC), bytearray(FEEDBACK_DLC), bytearray(STATUS_DLC)
    ctx, ftx, stx = command_tx(0), feedback_tx(1), status_tx(0)
    node, fw = NodeRx(0), FirmwareRx()
    duties, counts = [0.25, -0.5, 0.75, -1.0], [0xFFFFF000, 17, 0xFFFFFF00, 3]

    def cycle(k: int) -> None:
        duties[0] = (k % 200 - 100) * 0.01
        counts[2] = (counts[2] + 37) & 0xFFFFFFFF  # through the U32 wrap
        pack_command(cmd, 0, duties, 1, ctx)
        assert node.decode(0x110, cmd) is Result.OK
        pack_feedback(fb, 1, counts, 5, ftx)
        assert fw.decode(0x121, fb) is Result.OK
        pack_status(st_, 2, 0, 12.0 + k % 7, 40.0, k, stx)
        assert fw.decode(0x170, st_) is Result.OK

    for k in range(200):  # warm up: interned constants, method caches
        cycle(k)
    gc.collect()
    gc.disable()
    try:
        objects_before = len(gc.get_objects())
        tracemalloc.start()
        try:
            mem_before = tracemalloc.get_traced_memory()[0]
            for k in range(10_000):
                cycle(k)
            mem_after = tracemalloc.get_traced_memory()[0]
        finally:
            tracemalloc.stop()
        objects_after = len(gc.get_objects())
    finally:
        gc.enable()
    # A per-call allocation that lasted would show as >= 10 000 objects or hundreds of kB.
    assert objects_after - objects_before <= 1  # the list of the first get_objects() call itself
    assert mem_after - mem_before < 1024
    assert fw.results[Result.OK] == 2 * 10_200 and node.results[Result.OK] == 10_200


HOT_PATH = (
    codec._duty_raw, codec.pack_command, codec.unpack_command, codec.pack_feedback, codec.unpack_feedback,
    codec.pack_status, codec.unpack_status, codec.FirmwareRx.decode, codec.NodeRx.decode, e2e.protect, e2e.check,
)
# Opcodes that build a container, an iterator, a function or a class: transient allocations that the net-growth
# test above cannot see because they are freed before the call returns.
ALLOCATING = ("BUILD_", "LIST_", "SET_", "DICT_", "MAP_ADD", "GET_ITER", "FOR_ITER", "MAKE_FUNCTION",
              "LOAD_BUILD_CLASS", "CALL_FUNCTION_EX")


@pytest.mark.parametrize("fn", HOT_PATH, ids=lambda f: f.__qualname__)
def test_hot_path_functions_build_no_containers_or_iterators(fn):
    bad = [i.opname for i in dis.get_instructions(fn) if i.opname.startswith(ALLOCATING)]
    assert not bad, f"{fn.__qualname__} allocates: {bad}"


# -- found by mutation testing (tools/mutation/{e2e,codec}.toml) ------------------------------------------------
from mutants import ROOT, check_equivalents  # noqa: E402

from mwomr.hal.can.protocol.codec import CommandMode, DriverFault, DriverState, FeedbackFlag  # noqa: E402


def test_result_codes_index_the_result_counters():
    """FirmwareRx.results and NodeRx.results are lists indexed by the Result a decode returned: the codes must
    be 0..len - 1, one member each (two members with one value would make the second an alias of the first)."""
    assert [int(r) for r in Result] == list(range(len(Result)))
    assert len(Result) == len(Result.__members__)
    assert Result.OK == 0 and e2e.OK is Result.OK and e2e.BAD_CRC is Result.BAD_CRC
    assert (e2e.WRONG_ID, e2e.BAD_LENGTH, e2e.BAD_COUNTER) == (Result.WRONG_ID, Result.BAD_LENGTH, Result.BAD_COUNTER)


@given(st.integers(0, 0xFFFF), st.binary(min_size=2, max_size=24))
def test_e2e_crc_covers_data_id_then_bytes_1_onwards_at_any_length(data_id, frame):
    """The rule of the module docstring for every length, not only the protocol's 6, 7 and 8 (those are
    unrolled; the others take the loop)."""
    want = Crc8SaeJ1850.calc(bytes([data_id & 0xFF, data_id >> 8]) + frame[1:])
    assert e2e.e2e_crc(data_id, frame, len(frame)) == want


def test_a_receiver_starts_and_resets_without_a_counter_and_keeps_its_statistics():
    """last_counter is -1 before the first accepted frame and after reset() (the attribute's documented value);
    the statistics survive the reset."""
    tx, rx = E2ETx(0x1234), E2ERx(0x1234)
    assert rx.last_counter == -1 and (rx.accepted, rx.lost, rx.bad_crc, rx.bad_counter) == (0, 0, 0, 0)
    buf = bytearray(8)
    for _ in range(3):
        e2e.protect(buf, 8, tx)
    assert e2e.check(buf, 8, rx) is Result.OK and rx.last_counter == 2
    assert e2e.check(buf, 8, rx) is Result.BAD_COUNTER
    rx.reset()
    assert rx.last_counter == -1 and (rx.accepted, rx.bad_counter) == (1, 1)
    assert e2e.check(buf, 8, rx) is Result.OK  # the same frame again: the first after a reset


def test_the_alive_counter_starts_at_0_and_wraps_at_its_modulo():
    """The first frame sent carries counter 0 (E2ETx), and the counter counts modulo COUNTER_MODULO, the 4 bits
    that the inline mask 0x0F keeps."""
    assert e2e.COUNTER_MODULO == 0x0F + 1 == 16
    tx, buf = E2ETx(0x4D10), bytearray(6)
    seen = []
    for _ in range(2 * e2e.COUNTER_MODULO + 1):
        e2e.protect(buf, 6, tx)
        seen.append(buf[1] & 0x0F)
    assert seen == [k % e2e.COUNTER_MODULO for k in range(2 * e2e.COUNTER_MODULO + 1)]


def test_a_restarted_sender_counts_from_0_again():
    tx, buf = E2ETx(0x4D11), bytearray(6)
    for _ in range(5):
        e2e.protect(buf, 6, tx)
    tx.reset()
    e2e.protect(buf, 6, tx)
    assert buf[1] & 0x0F == 0 and tx.counter == 1


def test_the_default_window_tolerates_two_lost_frames_and_not_three():
    """DEFAULT_MAX_DELTA = 3: up to 2 lost frames between two accepted ones, as the codec's receivers use it."""
    assert E2ERx(0x4D20).max_delta == e2e.DEFAULT_MAX_DELTA == 3
    for gap, want in ((0, Result.OK), (1, Result.OK), (2, Result.OK), (3, Result.BAD_COUNTER)):
        tx, rx, buf = E2ETx(0x4D20), E2ERx(0x4D20), bytearray(8)
        e2e.protect(buf, 8, tx)
        assert e2e.check(buf, 8, rx) is Result.OK
        for _ in range(gap):  # frames sent and lost
            e2e.protect(buf, 8, tx)
        e2e.protect(buf, 8, tx)
        assert e2e.check(buf, 8, rx) is want, gap
        assert rx.lost == (gap if want is Result.OK else 0)


@pytest.mark.parametrize("data_id", [-1, -0x10000, 0x10000, 0x1FFFF])
def test_a_data_id_outside_16_bits_is_refused(data_id):
    with pytest.raises(ValueError, match="E2E data_id"):
        e2e.data_id_seed(data_id)
    with pytest.raises(ValueError, match="E2E data_id"):
        E2ERx(data_id)


def test_each_rejected_frame_is_counted_once_under_its_reason():
    tx, rx, buf = E2ETx(0x4D70), E2ERx(0x4D70), bytearray(7)
    e2e.protect(buf, 7, tx)
    bad = bytearray(buf)
    bad[0] ^= 0x01
    for k in range(1, 4):
        assert e2e.check(bad, 7, rx) is Result.BAD_CRC
        assert (rx.bad_crc, rx.bad_counter, rx.accepted) == (k, 0, 0)
    assert e2e.check(buf, 7, rx) is Result.OK and e2e.check(buf, 7, rx) is Result.BAD_COUNTER
    assert (rx.bad_crc, rx.bad_counter, rx.accepted, rx.lost) == (3, 1, 1, 0)


def _camel(name):
    return "".join(w.capitalize() for w in name.split("_"))


@pytest.mark.parametrize("enum_, signal", [(CommandMode, ("DRV0_Command", "Mode")),
                                           (DriverState, ("DRV0_Status", "State")),
                                           (DriverFault, ("DRV0_Status", "FaultReason"))])
def test_the_codec_enums_are_the_dbc_value_tables(enum_, signal):
    """The wire values of the enums are the DBC's value tables (a node built from the DBC must agree), one
    member per value (two members with one value would make the second an alias)."""
    choices = {int(k): str(v) for k, v in DB.get_message_by_name(signal[0]).get_signal_by_name(signal[1])
               .choices.items()}
    assert len(enum_) == len(enum_.__members__)
    for member in enum_:
        assert choices[int(member)] == ("None" if member.name == "NONE" else _camel(member.name))


@pytest.mark.parametrize("node", [-1, 2, 3, True, 0.0, "0"])
def test_a_node_outside_0_1_is_refused_with_the_range(node):
    for make in (codec.command_tx, codec.feedback_tx, codec.status_tx, codec.CommandRx, codec.FeedbackRx,
                 codec.StatusRx):
        with pytest.raises(ValueError, match=r"must be an integer in 0\.\.1$"):
            make(node)


def test_receivers_read_nothing_enabled_before_their_first_frame():
    """Before any accepted frame: no feedback flag (not ENABLED), the status BOOT without a fault, 0 V (the
    undervoltage side, as a NaN voltage is sent), no rejected commands, duties 0 and mode DISABLE."""
    fb, st_, cmd = codec.FeedbackRx(0), codec.StatusRx(1), codec.CommandRx(0)
    assert fb.flags == 0 and not fb.synced and fb.counts_u32 == [0] * 4 and fb.bad_length == 0
    assert (st_.state, st_.fault, st_.bus_voltage_V, st_.cmd_rejected) == (DriverState.BOOT, DriverFault.NONE, 0.0, 0)
    assert st_.temperature_degC == 0.0 and st_.bad_length == 0  # no reading yet: zero, as every other field
    assert cmd.duties == [0.0] * 4 and cmd.mode == CommandMode.DISABLE and cmd.bad_length == 0
    assert codec.FirmwareRx().counts_u32 == [0] * 4


@pytest.mark.parametrize("arbitration_id", ALL_IDS)
def test_each_frame_of_a_wrong_length_is_counted_once(arbitration_id):
    rx, node_rx = codec.FirmwareRx(), codec.NodeRx(arbitration_id & 1)
    target = node_rx if arbitration_id in CMD_IDS else rx
    for k in range(1, 4):
        assert target.decode(arbitration_id, bytes(DLC[arbitration_id] + 1)) is Result.BAD_LENGTH
        if arbitration_id in CMD_IDS:
            assert node_rx.command.bad_length == k
        elif arbitration_id in FEEDBACK_IDS:
            assert rx.feedback[arbitration_id & 1].bad_length == k
        else:
            assert rx.status[arbitration_id & 1].bad_length == k
    assert target.results[Result.BAD_LENGTH] == 3


@pytest.mark.parametrize("node", [0, 1])
def test_the_raw_duty_minus_32768_reads_as_minus_1_on_both_channels(node):
    """pack_command never sends -32768 (it clamps to -32767), but a node built elsewhere may: the DBC's range
    is -1..1, so the raw -32768 (0x8000) reads as -1 exactly, on channel A and on channel B."""
    import struct

    buf, tx, rx = bytearray(CMD_DLC), command_tx(node), NodeRx(node)
    for raw_a, raw_b, want in ((-32768, -32768, (-1.0, -1.0)), (-32768, 32767, (-1.0, 1.0)),
                               (32767, -32768, (1.0, -1.0)), (-32767, 1, (-1.0, 1 / 32767))):
        struct.pack_into("<Bhh", buf, 1, 1 << 4, raw_a, raw_b)
        e2e.protect(buf, CMD_DLC, tx)
        assert rx.decode(CMD_IDS[node], buf) is Result.OK
        a, b = codec.NODE_WHEELS[node]
        assert (rx.command.duties[a], rx.command.duties[b]) == want


@pytest.mark.parametrize("node", [0, 1])
def test_a_24_bit_step_of_exactly_2_23_reads_backwards(node):
    """Each step is the 24-bit difference taken as signed in [-2^23, 2^23) (module docstring): 2^23 - 1 is
    forward, 2^23 backward, on both channels."""
    buf, tx, rx = bytearray(FEEDBACK_DLC), feedback_tx(node), FirmwareRx()
    a, b = codec.NODE_WHEELS[node]
    counts = [0, 0, 0, 0]
    for step_a, step_b in ((0, 0), (2**23 - 1, 2**23), (2**23, 2**23 - 1)):
        counts[a] = (counts[a] + step_a) & 0xFFFFFFFF
        counts[b] = (counts[b] + step_b) & 0xFFFFFFFF
        pack_feedback(buf, node, counts, 0, tx)
        assert rx.decode(FEEDBACK_IDS[node], buf) is Result.OK
    # a: +2^23 - 1, then 2^23 read as -2^23; b: 2^23 read as -2^23, then +2^23 - 1. Both end one count back.
    assert rx.counts_u32[a] == rx.counts_u32[b] == 0xFFFFFFFF


@pytest.mark.parametrize("volts", [655.34, 655.344, 655.346, 655.35, 655.354, 655.356, 655.36, 0.004, 0.005,
                                   0.006, 0.01, 0.0, -0.004, -0.006, -0.01])
@pytest.mark.parametrize("temp", [-40.6, -40.4, -40.0, -39.6, -39.4, 0.0, 214.2, 214.4, 214.6, 215.0, 215.4, 215.6])
def test_status_values_round_to_their_lsb_and_clamp_to_the_field(volts, temp):
    """raw = round(value / LSB) clamped to the field (0..65535 for 0.01 V, 0..255 for 1 degC from -40), at and
    around both ends of each field: the pack never raises and never wraps."""
    buf = bytearray(STATUS_DLC)
    pack_status(buf, 2, 0, volts, temp, 0, status_tx(0))
    assert buf[3] | buf[4] << 8 == min(65535, max(0, round(volts * 100.0)))
    assert buf[5] == min(255, max(0, round(temp + 40.0)))


def test_the_feedback_flags_are_the_dbc_bits():
    """FeedbackRx.flags is byte 1 bits 7..4 as a number: each FeedbackFlag is the bit of its DBC signal."""
    m = DB.get_message_by_name("DRV0_Feedback")
    for flag, name in ((FeedbackFlag.ENABLED, "Enabled"), (FeedbackFlag.FAULT, "Fault"),
                       (FeedbackFlag.CMD_FRESH, "CmdFresh")):
        sig = m.get_signal_by_name(name)
        assert sig.length == 1 and int(flag) == 1 << (sig.start - 12), name


@pytest.mark.parametrize("n, ok", [(3, False), (0, False), (4, True), (6, True)])
def test_a_wheel_buffer_needs_one_entry_per_wheel_and_may_have_more(n, ok):
    for make in (lambda b: codec.CommandRx(0, b), lambda b: codec.FeedbackRx(1, b), lambda b: codec.FirmwareRx(b)):
        if ok:
            make([0] * n)
        else:
            with pytest.raises(ValueError, match=f"has {n} entries: needs one per wheel"):
                make([0] * n)


@pytest.mark.parametrize("node", [0, 1])
def test_the_first_accepted_feedback_frame_is_taken_as_it_is(node):
    """Before the first accepted frame nothing is unwrapped: the counter is the frame's 24 bits, top byte 0,
    however large (a step from 0 would read 0xABCDEF as negative)."""
    buf, tx, rx = bytearray(FEEDBACK_DLC), feedback_tx(node), FirmwareRx()
    a, b = codec.NODE_WHEELS[node]
    counts = [0, 0, 0, 0]
    counts[a], counts[b] = 0x12ABCDEF, 0x00FFFFFF
    pack_feedback(buf, node, counts, 0, tx)
    assert rx.decode(FEEDBACK_IDS[node], buf) is Result.OK
    assert (rx.counts_u32[a], rx.counts_u32[b]) == (0xABCDEF, 0xFFFFFF)


@pytest.mark.parametrize("node", [0, 1])
def test_after_a_reset_the_next_feedback_frame_is_taken_as_it_is(node):
    """reset() (a node restarted): the unwrap starts afresh, so a count far from the last one is not read as a
    step from it."""
    buf, tx, rx = bytearray(FEEDBACK_DLC), feedback_tx(node), FirmwareRx()
    a, b = codec.NODE_WHEELS[node]
    counts = [0, 0, 0, 0]
    pack_feedback(buf, node, counts, 0, tx)
    assert rx.decode(FEEDBACK_IDS[node], buf) is Result.OK
    rx.feedback[node].reset()
    assert not rx.feedback[node].synced
    counts[a], counts[b] = 0xABCDEF, 0x900000  # steps beyond 2^23: read as negative from 0 if unwrapped
    pack_feedback(buf, node, counts, 0, tx)
    assert rx.decode(FEEDBACK_IDS[node], buf) is Result.OK
    assert (rx.counts_u32[a], rx.counts_u32[b]) == (0xABCDEF, 0x900000)


@pytest.mark.parametrize("node", [0, 1])
def test_duties_are_clamped_to_the_raw_range_on_both_channels(node):
    """raw = round(duty * 32767) clamped to +-32767 (never -32768, never a struct overflow), at and around +-1
    and beyond it, on channel A and B."""
    values = [0.0, 0.5, 0.99999, math.nextafter(1.0, 0.0), 1.0, math.nextafter(1.0, 2.0), 1.00002, 1.5, 2.0, 1e9]
    buf = bytearray(CMD_DLC)
    a, b = codec.NODE_WHEELS[node]
    for x in values + [-v for v in values]:
        duties = [0.0] * 4
        duties[a], duties[b] = x, -x
        pack_command(buf, node, duties, CommandMode.ENABLE, command_tx(node))
        raw_a, raw_b = int.from_bytes(buf[2:4], "little", signed=True), int.from_bytes(buf[4:6], "little",
                                                                                      signed=True)
        assert (raw_a, raw_b) == tuple(max(-32767, min(32767, round(d * 32767))) for d in (x, -x)), x


# Mutants that no test can kill, with the argument (see tests/mutants.py).
_ANNOT = "def crc8_j1850(data: Buffer, start: int = 0, end: int | None = None) -> int:"
_UNROLLED = ("the unrolled lengths only speed up the loop below them: a branch that no length reaches leaves its "
             "length to the loop, which computes the same CRC (test_e2e_crc_covers_..._at_any_length)")
EQUIVALENT_MUTANTS = [
    (_ANNOT, _ANNOT.replace("int | None", f"int {op} None"),
     "an annotation: with `from __future__ import annotations` it is a string, never evaluated")
    for op in (">>", "<<", "+", "-", "&", "^")
] + [
    ("buf[1] = (buf[1] & 0xF0) | counter", f"buf[1] = (buf[1] & 0xF0) {op} counter",
     "the low nibble was just cleared and the counter is 0..15: the bits are disjoint, so |, ^ and + agree")
    for op in ("^", "+")
] + [
    ("if d <= -1.0:", "if d < -1.0:", "at d == -1.0 exactly the next branch gives round(-1.0 * 32767), the same "
     "-DUTY_RAW_MAX"),
    ("if result is OK:", "if result == OK:", "Result members are singletons and an IntEnum compares by value"),
    ("if result is OK:", "if result <= OK:", "every Result is >= OK (0): <= OK is is OK"),
    ("if delta == 0 or delta > rx.max_delta:", "if delta <= 0 or delta > rx.max_delta:",
     "delta is masked with 0x0F, so it is never negative"),
    ("return CRC8_TABLE[CRC8_TABLE[CRC8_INIT ^ (data_id & 0xFF)] ^ (data_id >> 8)]",
     "return CRC8_TABLE[CRC8_TABLE[CRC8_INIT - (data_id & 0xFF)] ^ (data_id >> 8)]",
     "CRC8_INIT is 0xFF and the other operand a byte: 0xFF - x is 0xFF ^ x for every x in 0..255"),
    ("crc = ((crc << 1) ^ poly) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF",
     "crc = ((crc << 1) ^ poly) & 0xFF if crc & 0x80 else (crc << 1) & 254",
     "crc << 1 has bit 0 clear, so masking it with 0xFE or 0xFF keeps the same bits"),
    ("rx.mode = 0 if mode == 3 else mode  # reserved -> DISABLE: the safe reading",
     "rx.mode = 0 if mode >= 3 else mode  # reserved -> DISABLE: the safe reading",
     "mode is two bits (& 0x03), so it is never above 3"),
] + [
    (f"rx.duties[rx.wheel_{w}] = -1.0 if raw == -0x8000 else raw * DUTY_LSB",
     f"rx.duties[rx.wheel_{w}] = -1.0 if raw <= -0x8000 else raw * DUTY_LSB",
     "raw is a 16-bit two's-complement value, never below -0x8000") for w in ("a", "b")
] + [
    ("if v >= 65535.0:", "if v > 65535.0:", "at v == 65535.0 the next branch gives round(65535.0), the same 65535"),
    ("elif v > 0.0:", "elif v >= 0.0:", "at v == 0.0 the branch gives round(0.0), the same 0 (NaN fails both)"),
    ("if t <= 0.0:", "if t < 0.0:", "at t == 0.0 the next branch gives round(0.0), the same 0"),
    ("elif t < 255.0:", "elif t <= 255.0:", "at t == 255.0 the branch gives round(255.0), the same 255"),
] + [
    (line, mut, "bytes shifted into disjoint bit ranges: |, ^ and + agree")
    for line, muts in (
        ("raw = data[2] | (data[3] << 8)", ("raw = data[2] ^ (data[3] << 8)", "raw = data[2] + (data[3] << 8)")),
        ("raw = data[4] | (data[5] << 8)", ("raw = data[4] ^ (data[5] << 8)", "raw = data[4] + (data[5] << 8)")),
        ("rx.bus_voltage_V = (data[3] | (data[4] << 8)) * BUS_VOLTAGE_LSB_V",
         ("rx.bus_voltage_V = (data[3] ^ (data[4] << 8)) * BUS_VOLTAGE_LSB_V",
          "rx.bus_voltage_V = (data[3] + (data[4] << 8)) * BUS_VOLTAGE_LSB_V")),
    ) for mut in muts
] + [
    (f"{r} = data[{i}] | (data[{i + 1}] << 8) | (data[{i + 2}] << 16)", m,
     "bytes shifted into disjoint bit ranges: |, ^ and + agree")
    for r, i in (("raw_a", 2), ("raw_b", 5))
    for m in (f"{r} = data[{i}] {o1} (data[{i + 1}] << 8) {o2} (data[{i + 2}] << 16)"
              for o1, o2 in (("^", "|"), ("+", "|"), ("|", "^"), ("|", "+")))
] + [
    (line, line[:k] + op + line[k + 1:],
     "an annotation: with `from __future__ import annotations` it is a string, never evaluated")
    for line in (
        "def _wheel_buffer(buf: MutableSequence[_N] | None, fill: _N, name: str) -> MutableSequence[_N]:",
        "self, node: int, duties: MutableSequence[float] | None = None, max_delta: int = DEFAULT_MAX_DELTA",
        "self, node: int, counts_u32: MutableSequence[int] | None = None, max_delta: int = DEFAULT_MAX_DELTA",
        "def __init__(self, counts_u32: MutableSequence[int] | None = None, max_delta: int = DEFAULT_MAX_DELTA)"
        " -> None:",
    )
    for k in (j for j, ch in enumerate(line) if ch == "|")
    for op in (">>", "<<", "+", "-", "&", "^")
] + [
    ("if d >= 1.0:", "if d > 1.0:", "at d == 1.0 the rounding below gives round(32767.0), the same DUTY_RAW_MAX"),
    ("if d == d:", "if d >= d:", "for every float, d >= d and d <= d are d == d (False only for NaN)"),
    ("if d == d:", "if d <= d:", "for every float, d >= d and d <= d are d == d (False only for NaN)"),
] + [
    (f"self.count_{w} = 0", f"self.count_{w} = {v}",
     "a placeholder: synced is False until the first accepted frame, which writes count_a and count_b "
     "without reading them") for w in ("a", "b") for v in ("1", "-1")
] + [
    ("if length == 7:", "if length == 8:", _UNROLLED + "; length 8 took the branch above"),
    ("if length == 7:", "if length == 6:", _UNROLLED + "; length 6 took the branch above"),
]


def test_equivalent_mutants_are_on_lines_that_exist():
    src = {m: {ln.strip() for ln in (ROOT / m).read_text().splitlines()}
           for m in ("hal/can/protocol/e2e.py", "hal/can/protocol/codec.py")}
    for m, lines in src.items():
        check_equivalents(m, [x for x in EQUIVALENT_MUTANTS if x[0] in lines])
    assert {x[0] for x in EQUIVALENT_MUTANTS} <= set().union(*src.values())
