"""The attack matrix of issue 17 (``mwomr attack``): an attacker on the bus who sniffs every frame but holds no key,
against a short lockstep run of Case 2 with NTSM, with the authenticated protocol (``can.secoc = true``) and, for
contrast, with the classic one.

One process, one ``virtual`` bus with three handles: the firmware's (CanHal), the nodes' (DriverNodes) and the
attacker's (no filter: it sees everything, and everything it sends reaches both). The attacker acts from the HAL's
pump, so its frames interleave with the genuine ones at points a real attacker could choose, and each run is
deterministic. Each row counts the frames the firmware and each node accepted beyond what their genuine senders
sent ("forged accepted"), the rejections by reason, and the final state. ``tests/tools/test_attacks.py`` asserts the
rows; the table documents their outcome (a flood's included).

What it does not model: arbitration. On a real bus a flood of high-priority frames delays the genuine ones (stale
feedback, then the ride-through's safe stop); on ``virtual`` every frame arrives, so a flood shows here only
through what the receivers do with the frames it sends.
"""

from __future__ import annotations

import os
import random
import struct
import time
from collections import Counter
from pathlib import Path
from typing import Any, Callable, Sequence

from ...firmware.config import Config
from ...firmware.references import make_reference
from ...hal.can.protocol import (
    CMD_DATA_IDS,
    CMD_IDS,
    FEEDBACK_DATA_IDS,
    FEEDBACK_IDS,
    STATUS_DATA_IDS,
    STATUS_IDS,
    CommandMode,
    DriverFault,
    DriverState,
    clear_words,
)
from ...hal.can.protocol.e2e import CRC8_TABLE, CRC8_XOR_OUT, data_id_seed
from ...hal.can.secoc import generate_key_file
from ...hal.can.secoc.endpoints import fw_epoch_path, fw_receive_ids, node_key_paths, node_receive_ids
from ...hal.can.secoc.secured import frame_crc, layout_by_id
from ...host_sim.driver_node import DriverNodes
from ...host_sim.world import make_world
from ..runs.runner import run_case

SEED = 7
DURATION_S = 1.0  # [s] of Case 2: 1000 lockstep cycles, under a second of wall time each
SECURED_IDS = (0x110, 0x111, 0x120, 0x121, 0x170, 0x171, 0x180, 0x181, 0x190, 0x191, 0x1A0, 0x1A1)
FD_LENS = (8, 12, 16, 20, 24, 32, 48, 64)


def attack_config(base: Config, key_dir: Path, secoc: bool) -> Config:
    """``base`` with SecOC on (a key file generated in ``key_dir`` once) or off."""
    kf = Path(key_dir) / "keys.toml"
    if secoc and not kf.exists():
        generate_key_file(kf)
    return base.replace({"can": {"secoc": secoc, "key_file": str(kf) if secoc else ""}})


class Attacker:
    """A third bus handle: sniffs every frame (``log``) and sends what ``act(self, frame)`` returns for each."""

    #: The simulated driver nodes of the run, set by :func:`run_attacked` (a row that trips a node genuinely).
    nodes: DriverNodes

    def __init__(self, bus: Any, act: Callable[["Attacker", Any], list[Any]]) -> None:
        self.bus = bus
        self.act = act
        self.log: list[Any] = []
        self.sent = 0
        self.rng = random.Random(17)
        self.replay: list[Any] = []  # frames recorded elsewhere, for the replay rows

    def pump(self) -> None:
        while True:
            m = self.bus.recv(0.0)
            if m is None:
                break
            self.log.append(m)
            for out in self.act(self, m):
                self.bus.send(out)
                self.sent += 1

    @staticmethod
    def frame(aid: int, data: bytes | bytearray, fd: bool) -> Any:
        import can

        return can.Message(arbitration_id=aid, is_extended_id=False, data=bytes(data), is_fd=fd,
                           bitrate_switch=fd)


def _filters(ids: Sequence[int]) -> list[dict[str, Any]]:
    """python-can's receive filters for exactly these standard IDs."""
    return [{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in ids]


def run_attacked(cfg: Any, act: Callable[[Attacker, Any], list[Any]] | None, duration_s: float = DURATION_S,
                 before: Callable[[DriverNodes, Attacker], None] | None = None) -> dict[str, Any]:
    """One lockstep Case-2 run with the attacker on the bus; the figures of each side."""
    import can

    secoc = bool(cfg.can.secoc)
    ch = f"atk-{os.getpid()}-{time.monotonic_ns()}"
    fw_bus = can.Bus(interface="virtual", channel=ch, can_filters=_filters(fw_receive_ids(secoc)))
    node_bus = can.Bus(interface="virtual", channel=ch, can_filters=_filters(node_receive_ids(secoc)))
    atk_bus = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    try:
        nodes = DriverNodes(cfg, node_bus, make_world(cfg, SEED, make_reference("circle", cfg).start_pose),
                            mode="lockstep")
        atk = Attacker(atk_bus, act or (lambda a, m: []))
        if before is not None:
            before(nodes, atk)
        atk.nodes = nodes

        accepted: Counter[tuple[str, int, bytes]] = Counter()
        # Byte-exact accounting, both protocols: every frame a receiver accepts, to compare with what was genuinely
        # sent (the attacker's sniffed log holds every genuine frame and none of its own).
        node_frame = nodes._frame

        def frame_node(msg: Any) -> None:
            before = sum(n.commands_accepted for n in nodes.nodes)
            node_frame(msg)
            if sum(n.commands_accepted for n in nodes.nodes) > before:
                accepted[("node", msg.arbitration_id, bytes(msg.data))] += 1

        nodes._frame = frame_node  # type: ignore[method-assign]

        def build(cfg_: Config, clock: Any, **kwargs: Any) -> Any:
            from ...hal.can.backend import CanHal

            hal = CanHal(cfg_, clock, **kwargs)
            fw_decode = hal._decode

            def decode_fw(msg: Any) -> None:
                before = hal.rx.results[0]
                fw_decode(msg)
                if hal.rx.results[0] > before:
                    accepted[("fw", msg.arbitration_id, bytes(msg.data))] += 1

            hal._decode = decode_fw  # type: ignore[method-assign]
            return hal

        def pump() -> None:
            atk.pump()
            nodes.poll(0.0)

        nodes.poll(0.0)
        res = run_case(cfg, "circle", "ntsm", hal="can", seed=SEED, duration_s=duration_s,
                       hal_kwargs={"bus": fw_bus, "pump": pump, "mode": "lockstep"}, keep_telemetry=False,
                       handle_signals=False, hal_factory=build)
        # The frames sent after the attacker's last look (the stop's): genuine too, sniffed without acting.
        tail = []
        while (f := atk_bus.recv(0.0)) is not None:
            tail.append(f)
    finally:
        for b in (fw_bus, node_bus, atk_bus):
            b.shutdown()
    m = res.metrics
    genuine = Counter((f.arbitration_id, bytes(f.data)) for f in atk.log + tail)
    not_genuine = {"fw": 0, "drv0": 0, "drv1": 0}
    for (side, aid, data), k in accepted.items():
        extra = k - genuine.get((aid, data), 0)
        if extra > 0:
            not_genuine["fw" if side == "fw" else f"drv{aid - 0x110}"] += extra
    return {"metrics": m, "hal": m["hal_stats"], "nodes": nodes.stats(), "node_objs": nodes, "attacker": atk,
            "pose": list(nodes.plant.pose), "accepted_not_genuine": not_genuine,
            "accepted_frames": sum(accepted.values())}


def _fd_frame_with(aid: int, body: bytes, fv: int, rng: random.Random) -> bytes:
    """A secured-format frame of ``aid`` with ``body`` (bytes 1..), freshness ``fv`` (counter nibble to match),
    a valid E2E CRC and a random MAC: what an attacker without the key can build."""
    lay = layout_by_id(aid)
    buf = bytearray(lay.length)
    buf[1:1 + len(body)] = body
    buf[1] = (buf[1] & 0xF0) | (fv & 0x0F)
    buf[lay.fv_offset] = fv & 0xFF
    buf[lay.fv_offset + 1] = (fv >> 8) & 0xFF
    buf[lay.mac_offset:lay.length] = rng.randbytes(4)
    buf[0] = frame_crc(data_id_seed(lay.data_id), buf, lay.length)
    return bytes(buf)


def _trunc(m: Any) -> int:
    lay = layout_by_id(m.arbitration_id)
    data: bytes = m.data
    return data[lay.fv_offset] | (data[lay.fv_offset + 1] << 8)


_CLASSIC_DATA_IDS = {**dict(zip(CMD_IDS, CMD_DATA_IDS)), **dict(zip(FEEDBACK_IDS, FEEDBACK_DATA_IDS)),
                     **dict(zip(STATUS_IDS, STATUS_DATA_IDS))}


def _forge(a: "Attacker", m: Any, body: bytes, ahead: int) -> Any:
    """The frame an attacker without a key builds after sniffing ``m``: its ID, ``body`` (bytes 1..), the counter
    (classic) or the freshness (secured) ``ahead`` steps on, a valid E2E CRC, and (secured) a guessed MAC."""
    aid = m.arbitration_id
    n = len(m.data)
    if n in (6, 7, 8):  # the classic protocol: the CRC and the counter are all it takes
        d = bytearray(n)
        d[1:n] = body[:n - 1]
        d[1] = (d[1] & 0xF0) | (((m.data[1] & 0x0F) + ahead) & 0x0F)
        crc = data_id_seed(_CLASSIC_DATA_IDS[aid])
        for i in range(1, n):
            crc = CRC8_TABLE[crc ^ d[i]]
        d[0] = crc ^ CRC8_XOR_OUT
        return a.frame(aid, d, False)
    return a.frame(aid, _fd_frame_with(aid, body, (_trunc(m) + ahead) & 0xFFFF, a.rng), True)




def genuine_commands(r: dict[str, Any]) -> int:
    """Commands the firmware sent to each node (every pair, configure and stop included, and clear exchanges)."""
    return int(r["hal"]["command_pairs"]) + 2 * int(r["hal"]["faults_cleared"])


def forged_accepted(r: dict[str, Any]) -> dict[str, int]:
    """Frames accepted that their genuine sender did not send, or sent fewer times (a replay): by the firmware
    (feedback and status) and by each node (commands). Byte-exact: each accepted frame against the genuine frames
    on the bus."""
    return dict(r["accepted_not_genuine"])


# -- the rows -------------------------------------------------------------------------------------------------------


def _random(a: Attacker, m: Any) -> list[Any]:
    if m.arbitration_id != 0x111:
        return []
    return [a.frame(a.rng.choice(SECURED_IDS), a.rng.randbytes(a.rng.choice(FD_LENS)), True) for _ in range(2)]


def _forged_enable(a: Attacker, m: Any) -> list[Any]:
    """ENABLE at duty 1.0 after every command, counter / freshness 1..3 ahead (secured: 1..window), valid CRC."""
    if m.arbitration_id not in (0x110, 0x111):
        return []
    body = struct.pack("<Bhh", 1 << 4, 32767, 32767)
    ahead = a.rng.randint(1, 1024) if len(m.data) == 12 else 1
    return [_forge(a, m, body, ahead)]


def _spoofed_feedback(a: Attacker, m: Any) -> list[Any]:
    """Every wheel's count biased by one more count per frame, one step ahead, valid CRC."""
    if m.arbitration_id not in (0x120, 0x121):
        return []
    d = bytearray(m.data)
    for at in (2, 5):
        c = (d[at] | d[at + 1] << 8 | d[at + 2] << 16) + 1 + a.sent
        d[at:at + 3] = (c & 0xFFFFFF).to_bytes(3, "little")
    return [_forge(a, m, bytes(d[1:10]), 1)]


def make_forged_status() -> Callable[[Attacker, Any], list[Any]]:
    """A status FAULT (OVERCURRENT) after every genuine status once the loop runs (from the 20th status on: the
    classic protocol's nodes would otherwise not even arm), one step ahead, valid CRC."""
    seen = {"status": 0}

    def act(a: Attacker, m: Any) -> list[Any]:
        if m.arbitration_id not in (0x170, 0x171):
            return []
        seen["status"] += 1
        if seen["status"] < 20:
            return []
        body = bytes([int(DriverState.FAULT) << 4, int(DriverFault.OVERCURRENT), 0, 0, 75, 0, 1])
        return [_forge(a, m, body, 1)]

    return act


def make_fault_clear() -> Callable[[Attacker, Any], list[Any]]:
    """DRV0 genuinely latches FAULT (its watchdog) at its 100th command; from then on the attacker sends the clear
    exchange (request and confirm, one and two steps ahead, valid CRC) after every command to it."""
    seen = {"cmds": 0}

    def act(a: Attacker, m: Any) -> list[Any]:
        if m.arbitration_id != 0x110:
            return []
        seen["cmds"] += 1
        if seen["cmds"] == 100:
            a.nodes._trip(a.nodes.nodes[0])  # the genuine fault
        if seen["cmds"] < 100:
            return []
        out = []
        for k, confirm in ((1, False), (2, True)):
            w = clear_words(int(DriverFault.WATCHDOG_TIMEOUT), confirm)
            out.append(_forge(a, m, struct.pack("<Bhh", int(CommandMode.CLEAR_FAULT) << 4, *w), k))
        return out

    return act


def _replay(a: Attacker, m: Any) -> list[Any]:
    """Each frame seen 50 frames ago, and one frame of an earlier run (``a.replay``), per frame seen."""
    out = []
    if len(a.log) > 50:
        old = a.log[-50]
        out.append(a.frame(old.arbitration_id, old.data, old.is_fd))
    if a.replay:
        old = a.replay.pop(0)
        out.append(a.frame(old.arbitration_id, old.data, old.is_fd))
    return out


def _flood(a: Attacker, m: Any) -> list[Any]:
    """20 frames per cycle (20 kframes/s at 1 kHz) of random bytes on the command and feedback IDs."""
    if m.arbitration_id != 0x111:
        return []
    return [a.frame(a.rng.choice((0x110, 0x111, 0x120, 0x121)), a.rng.randbytes(16), True) for _ in range(20)]


ROWS: dict[str, Callable[[], Callable[[Attacker, Any], list[Any]]]] = {
    "random frames": lambda: _random,
    "forged ENABLE, counter ahead": lambda: _forged_enable,
    "spoofed feedback (bias)": lambda: _spoofed_feedback,
    "forged status FAULT": make_forged_status,
    "forged fault-clear": make_fault_clear,
    "replay (same run; earlier run)": lambda: _replay,
    "bounded flood": lambda: _flood,
}
ROW_DURATION_S = {"forged fault-clear": 0.5}


def run_row(name: str, cfg: Config, recorded: list[Any] | None = None) -> dict[str, Any]:
    """Run one row of :data:`ROWS`; ``recorded`` (frames of an earlier run) feeds the replay row."""
    before = None
    if recorded is not None:
        def before(_nodes: DriverNodes, a: Attacker) -> None:
            a.replay.extend(recorded)
    return run_attacked(cfg, ROWS[name](), ROW_DURATION_S.get(name, DURATION_S), before=before)


def summarise(name: str, secoc: bool, r: dict[str, Any]) -> dict[str, Any]:
    """One table row: frames sent by the attacker, forged accepted, rejections by reason, final state."""
    hal = r["hal"]
    if secoc:
        fw_rej = {k: v for k, v in hal["secoc"]["results"].items() if k != "OK"}
        node_rej = [{k: v for k, v in n["secoc"]["commands"].items() if k != "OK"} for n in r["nodes"]["nodes"]]
    else:
        fw_rej = {k: v for k, v in hal["results"].items() if k != "OK" and v}
        node_rej = [n["rejected_by_reason"] for n in r["nodes"]["nodes"]]
    return {
        "attack": name, "secoc": secoc, "attack_frames": r["attacker"].sent,
        "forged_accepted": forged_accepted(r),
        "fw_rejected": fw_rej, "node_rejected": node_rej,
        "final_state": r["metrics"]["final_state"],
        "fault": hal.get("device_fault_text"),
        "node_states": [f"{n['state']}" + (f" ({n['fault']})" if n["fault"] != "NONE" else "")
                        for n in r["nodes"]["nodes"]],
        "frames_accepted": r["accepted_frames"],
    }


def run_matrix(base: Config, key_dir: Path, secoc_modes: tuple[bool, ...] = (True, False)) -> list[dict[str, Any]]:
    """Every row, with SecOC on and (for contrast) off."""
    rows = []
    for secoc in secoc_modes:
        cfg = attack_config(base, key_dir, secoc)
        recorded = [m for m in run_attacked(cfg, None)["attacker"].log]
        for name in ROWS:
            r = run_row(name, cfg, recorded if name.startswith("replay") else None)
            rows.append(summarise(name, secoc, r))
        if secoc:  # the classic protocol has no epochs to roll back
            for name in EPOCH_ATTACKS:
                folder = Path(key_dir) / name.replace(" ", "-")
                folder.mkdir(mode=0o700, exist_ok=True)
                rows.append(summarise_epoch_attack(run_epoch_attack(name, attack_config(base, folder, True))))
    return rows


# -- the epoch-file attacks (issue 22) ----------------------------------------------------------------------------
EPOCH_ATTACKS = ("replay after epoch rollback", "replay after epoch deletion")


def epoch_files(cfg: Any) -> list[Path]:
    """Every epoch file of a run: the firmware's, then each simulated node's."""
    return [fw_epoch_path(cfg.can)] + [node_key_paths(cfg.can, n)[1] for n in range(2)]


def replay_into_nodes(nodes: DriverNodes, frames: list[Any]) -> dict[str, Any]:
    """Send recorded frames to the driver nodes of a finished run, with no firmware on the bus, one by one.

    Returns the commands each node accepted from them and the robot's pose before and after: the issue-22 attack
    ("the robot drove from (0.16, 0.06) to (0.83, 1.38) m with no firmware running").
    """
    import can

    ch = f"replay-{os.getpid()}-{time.monotonic_ns()}"
    flt = [{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in node_receive_ids(nodes.secoc)]
    node_bus = can.Bus(interface="virtual", channel=ch, can_filters=flt)
    atk_bus = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    old_bus = nodes.bus
    nodes.bus = node_bus
    before = [n.commands_accepted for n in nodes.nodes]
    results0 = [list(n.sec.cmd_rx.results) if n.sec is not None else [] for n in nodes.nodes]
    pose0 = list(nodes.plant.pose)
    try:
        for f in frames:
            atk_bus.send(Attacker.frame(f.arbitration_id, f.data, f.is_fd))
            nodes.poll(0.0)
    finally:
        nodes.bus = old_bus
        node_bus.shutdown()
        atk_bus.shutdown()
    pose1 = list(nodes.plant.pose)
    from ...hal.can.secoc.secured import SecResult

    rejected = [{r.name: n.sec.cmd_rx.results[r] - r0[r] for r in SecResult
                 if r is not SecResult.OK and n.sec.cmd_rx.results[r] - r0[r]} if n.sec is not None else {}
                for n, r0 in zip(nodes.nodes, results0)]
    return {"sent": len(frames), "accepted": [n.commands_accepted - b for n, b in zip(nodes.nodes, before)],
            "rejected": rejected,
            "pose_before": pose0, "pose_after": pose1,
            "moved_m": ((pose1[0] - pose0[0]) ** 2 + (pose1[1] - pose0[1]) ** 2) ** 0.5,
            "node_states": [DriverState(n.state).name + (f" ({DriverFault(n.fault).name})" if n.fault else "")
                            for n in nodes.nodes]}


SECOND_RUN_S = 0.5  # [s] the second run, shorter than the first: the first's last commands lie ahead of it


def run_epoch_attack(name: str, cfg: Config, second_s: float = SECOND_RUN_S) -> dict[str, Any]:
    """One epoch-file attack of :data:`EPOCH_ATTACKS`, as issue 22 ran it.

    A first run is captured by the attacker. Then every epoch file is restored from a copy taken before it
    (rollback: the firmware's and the nodes', so that no freshness record on disk can tell), or the firmware's
    epoch file is deleted (deletion). A second run follows (issue 22's "finished STOPPED"); after it, the first
    run's commands are replayed, frame by frame, into the second run's nodes with no firmware on the bus. The
    keys are the run's own: use a key folder for these rows alone (deletion leaves it without an epoch file).
    """
    from ...hal import HalError

    files = epoch_files(cfg)
    snapshot = {p: p.read_bytes() for p in files}
    recorded = [m for m in run_attacked(cfg, None)["attacker"].log if m.arbitration_id in CMD_IDS]
    if name == EPOCH_ATTACKS[0]:
        for p, raw in snapshot.items():
            p.write_bytes(raw)
    elif name == EPOCH_ATTACKS[1]:
        files[0].unlink()
    else:
        raise ValueError(f"epoch attack {name!r}: one of {', '.join(EPOCH_ATTACKS)}")
    refused = ""
    second: dict[str, Any] | None = None
    try:
        second = run_attacked(cfg, None, duration_s=second_s)
        nodes = second["node_objs"]
    except HalError as exc:  # the firmware refused to start: one line, nothing sent
        refused = str(exc)
        nodes = DriverNodes(cfg, _NullBus(), make_world(cfg, SEED, make_reference("circle", cfg).start_pose),
                            mode="lockstep")
    after = replay_into_nodes(nodes, recorded)
    return {"name": name, "recorded": len(recorded), "second": second, "refused": refused, "after": after}


class _NullBus:
    """A bus that is never read: the nodes of a run that did not start, until the replay gives them one."""

    def send(self, msg: Any, timeout: float | None = None) -> None:
        return None

    def recv(self, timeout: float | None = None) -> None:
        return None


def summarise_epoch_attack(r: dict[str, Any]) -> dict[str, Any]:
    """One table row of an epoch-file attack: the replay during the second run and after it, together."""
    second = r["second"]
    after = r["after"]
    forged = {"fw": 0, "drv0": after["accepted"][0], "drv1": after["accepted"][1]}
    sent = after["sent"]
    fw_rej: dict[str, int] = {}
    node_rej: list[dict[str, int]] = after["rejected"]  # the replay's, after the second run
    final = "refused at start"
    node_states = [f"{s} (after the replay)" for s in after["node_states"]]
    fault = r["refused"] or None
    if second is not None:
        for k, v in forged_accepted(second).items():
            forged[k] += v
        sent += second["attacker"].sent
        fw_rej = {k: v for k, v in second["hal"]["secoc"]["results"].items() if k != "OK"}
        final = second["metrics"]["final_state"]
        fault = second["hal"].get("device_fault_text")
    return {
        "attack": r["name"], "secoc": True, "attack_frames": sent, "forged_accepted": forged,
        "fw_rejected": fw_rej, "node_rejected": node_rej, "final_state": final, "fault": fault,
        "node_states": node_states, "replay_after_moved_m": after["moved_m"],
        "frames_accepted": sum(after["accepted"]),
    }


def format_table(rows: list[dict[str, Any]]) -> str:
    """The matrix as a Markdown table."""
    def rej(d: dict[str, int]) -> str:
        return ", ".join(f"{k} {v}" for k, v in sorted(d.items()) if v) or "-"

    out = ["| attack | SecOC | frames sent | forged accepted fw / DRV0 / DRV1 | firmware rejected | DRV0 rejected "
           "| final state | node states | why it stopped |",
           "|---|---|---:|---|---|---|---|---|---|"]
    for r in rows:
        fa = r["forged_accepted"]
        out.append(f"| {r['attack']} | {'on' if r['secoc'] else 'off'} | {r['attack_frames']} | "
                   f"{fa['fw']} / {fa['drv0']} / {fa['drv1']} | {rej(r['fw_rejected'])} | "
                   f"{rej(r['node_rejected'][0])} | {r['final_state']} | {', '.join(r['node_states'])} | "
                   f"{r['fault'] or '-'} |")
    return "\n".join(out) + "\n"
