"""Seeded fault injection for one run: bus faults as :class:`~mwomr.hal.can.hook.FrameHook` objects, encoder and
overrun faults as small loopback-HAL subclasses, a driver crash as a node-side hook.

Every fault is described by a :class:`FaultSpec` (kind, rate, seed and the kind's own settings) and every injected
event is counted by kind in ``injected`` (a plain dict, stable keys). Times are in loop *cycles*, not seconds, so
that lockstep runs stay deterministic: the firmware-side hook counts a cycle at every command pair it sends.

Kinds (:data:`BUS_KINDS` act on frames, :data:`LOOPBACK_KINDS` on the loopback HAL, ``crash`` on the nodes):

=================  ===============================================================================================
``loss``           each frame dropped with probability ``rate``
``burst``          with probability ``rate`` a burst of ``burst_frames`` consecutive frames is dropped
``delay``          with probability ``rate`` a frame is held for ``delay_cycles`` cycles
``jitter``         with probability ``rate`` a frame is held for a uniform 0..``delay_cycles`` cycles
``duplicate``      with probability ``rate`` a frame is sent twice (the copy repeats the alive counter)
``reorder``        with probability ``rate`` a frame is held until the next frame has passed
``bitflip``        with probability ``rate`` one random bit of the frame's data is flipped (CRC-8 catches every
                   single-bit error)
``wrong_data_id``  with probability ``rate`` the frame is re-protected with the other node's data ID (BAD_CRC)
``replay``         with probability ``rate`` a copy of the same ID's frame ``replay_age`` frames back is resent
                   after the genuine one (its counter is ``16 - replay_age`` ahead: BAD_COUNTER)
``spoof``          with probability ``rate`` an extra frame with random bytes from an ID nobody owns (WRONG_ID)
``bad_mac``        secured frames only: with probability ``rate`` one random bit of the frame's 32-bit MAC is
                   flipped and the E2E CRC computed again over it, so the CRC passes and the MAC check must catch
                   it (BAD_MAC; a corruption past the CRC, or a forger who can compute the CRC but not the tag)
``stale_freshness`` secured frames only: with probability ``rate`` the frame's truncated freshness is set 16
                   values back (its counter nibble still matching) and the CRC computed again, so the frame carries
                   a freshness value the receiver has already passed (BAD_FRESHNESS, refused before the MAC)
``silence``        every frame dropped during cycles ``start_cycle .. start_cycle + duration_cycles``
``crash``          node ``node`` stops talking at ``start_cycle`` (its CAN stack is dead; its motor-control task and
                   watchdog still run), and reboots (:meth:`DriverNodes.restart`) ``duration_cycles`` later
``encoder_glitch`` with probability ``rate`` per cycle wheel ``wheel``'s counter jumps by ``jump_counts``
``encoder_stick``  wheel ``wheel``'s counter freezes from ``start_cycle`` on
``overrun``        at ``start_cycle`` the RT cycle stalls for ``stall_periods`` periods: the plant advances with the
                   last duty held while the firmware does not run (``rate`` > 0: more stalls, at that rate per cycle)
=================  ===============================================================================================

Secured frames (``can.secoc``, CAN FD): the same kinds act on the secured commands, feedback and status frames
(:class:`BusFaultHook` with ``secoc=True``); the classic kinds keep their meaning, and what the receiver answers
is :data:`INTEGRITY_RESULT_SECOC` (a duplicate or a replay is refused for its freshness, not its alive counter).
The sync exchange's frames (requests, responses, confirms) pass untouched: its own losses are tested in
``tests/hal/test_secoc_session.py``.
"""

from __future__ import annotations

import copy
from collections import deque
from dataclasses import asdict, dataclass, field
from typing import Any, MutableSequence

import numpy as np

from ..firmware.fpga.registers import U32_MASK
from ..hal.can.hook import FrameHook
from ..hal.can.protocol import CMD_DATA_IDS, CMD_IDS, FEEDBACK_DATA_IDS, FEEDBACK_IDS, STATUS_DATA_IDS, STATUS_IDS
from ..hal.can.protocol.e2e import e2e_crc
from ..hal.can.secoc.endpoints import SYNC_CONFIRM_IDS, SYNC_REQUEST_IDS, SYNC_RESPONSE_IDS
from ..hal.loopback import LoopbackHal

BUS_KINDS: tuple[str, ...] = ("loss", "burst", "delay", "jitter", "duplicate", "reorder", "bitflip",
                              "wrong_data_id", "replay", "spoof", "silence")
#: Bus kinds that only the secured protocol has a meaning for (a classic frame has no MAC and no freshness value).
SECOC_KINDS: tuple[str, ...] = ("bad_mac", "stale_freshness")
NODE_KINDS: tuple[str, ...] = ("crash",)
LOOPBACK_KINDS: tuple[str, ...] = ("encoder_glitch", "encoder_stick", "overrun")
KINDS: tuple[str, ...] = ("none", *BUS_KINDS, *SECOC_KINDS, *NODE_KINDS, *LOOPBACK_KINDS)
#: Kinds whose frames must never be accepted: each one is rejected and counted under this receiver result.
INTEGRITY_RESULT: dict[str, str] = {"bitflip": "BAD_CRC", "wrong_data_id": "BAD_CRC", "replay": "BAD_COUNTER",
                                    "spoof": "WRONG_ID"}
#: The same for secured frames (``hal/can/secoc/secured.py``'s check order: length, CRC, counter nibble, freshness,
#: MAC): a copy of an earlier genuine frame is valid but for its freshness.
INTEGRITY_RESULT_SECOC: dict[str, str] = {"bitflip": "BAD_CRC", "wrong_data_id": "BAD_CRC",
                                          "replay": "BAD_FRESHNESS", "spoof": "WRONG_ID", "bad_mac": "BAD_MAC",
                                          "stale_freshness": "BAD_FRESHNESS"}
#: [FV values] how far back ``stale_freshness`` sets a frame's freshness: a multiple of 16 keeps the counter nibble
#: (the low 4 bits of FV) consistent, so the frame passes the stateless checks and meets the freshness window.
STALE_FV_STEP = 16
# The E2E data ID of each protocol frame ID, and the other node's data ID for the same frame kind.
_DATA_ID: dict[int, int] = {**dict(zip(CMD_IDS, CMD_DATA_IDS)), **dict(zip(FEEDBACK_IDS, FEEDBACK_DATA_IDS)),
                            **dict(zip(STATUS_IDS, STATUS_DATA_IDS))}
_OTHER_DATA_ID: dict[int, int] = {CMD_IDS[0]: CMD_DATA_IDS[1], CMD_IDS[1]: CMD_DATA_IDS[0],
                                  FEEDBACK_IDS[0]: FEEDBACK_DATA_IDS[1], FEEDBACK_IDS[1]: FEEDBACK_DATA_IDS[0],
                                  STATUS_IDS[0]: STATUS_DATA_IDS[1], STATUS_IDS[1]: STATUS_DATA_IDS[0]}
#: IDs nobody on this bus owns (the spoofer's): next to ours, so an ID filter built with a wide mask would pass them.
SPOOF_IDS: tuple[int, ...] = (0x112, 0x122, 0x123, 0x172, 0x1FF, 0x0FF)


@dataclass
class FaultSpec:
    """One fault of one run.

    Parameters
    ----------
    kind : str
        One of :data:`KINDS`.
    rate : float
        Probability per frame (bus kinds) or per cycle (``encoder_glitch``, ``overrun`` beyond the first) [1].
    seed : int
        Seed of the injector's own generator (independent of the plant's).
    direction : {"rx", "tx", "both"}
        Bus kinds on the firmware side: frames received by the firmware (feedback, status), sent (commands), or
        both.
    """

    kind: str = "none"
    rate: float = 0.0
    seed: int = 0
    direction: str = "both"
    burst_frames: int = 4  # [frames]
    delay_cycles: int = 2  # [cycles]
    replay_age: int = 8  # [frames of the same ID]
    start_cycle: int = 500  # [cycles]
    duration_cycles: int = 20  # [cycles]
    node: int = 0
    wheel: int = 0
    jump_counts: int = 5000  # [counts]
    stall_periods: int = 3  # [periods]

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"fault kind {self.kind!r}: must be one of {', '.join(KINDS)}")
        if not 0.0 <= self.rate <= 1.0:
            raise ValueError(f"fault rate {self.rate!r}: must be in [0, 1]")
        if self.direction not in ("rx", "tx", "both"):
            raise ValueError(f"fault direction {self.direction!r}: must be rx, tx or both")
        if not 1 <= self.replay_age <= 15 or self.replay_age in (13, 14, 15):
            # An age of 13..15 frames would look like 1..3 frames lost: the E2E window would accept it.
            raise ValueError(f"replay_age {self.replay_age}: must be in 1..12")

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def _copy(msg: Any) -> Any:
    """A frame of our own (the sender reuses its Message and buffer for the next cycle)."""
    m = copy.copy(msg)
    m.data = bytearray(msg.data)
    return m


@dataclass
class _Held:
    due_cycle: int
    msg: Any = field(compare=False)


class BusFaultHook(FrameHook):
    """The firmware-side fault injector for :data:`BUS_KINDS` (pass as ``CanHal(hook=...)`` or ``run_hil(hook=)``).

    Attributes
    ----------
    injected : dict[str, int]
        Events injected, by kind (``loss`` counts frames dropped, ``burst`` frames dropped in bursts, and so on).
    injected_by_direction : dict[str, int]
        The same events by direction (``rx``: frames to the firmware, ``tx``: commands to the nodes).
    passed_clean : dict[str, int]
        Frames passed unchanged, by direction (``rx``, ``tx``): the most the receiver may accept.
    cycle : int
        Command pairs sent so far (the hook's clock).
    """

    def __init__(self, spec: FaultSpec, secoc: bool = False) -> None:
        if spec.kind not in BUS_KINDS and spec.kind not in SECOC_KINDS and spec.kind != "none":
            raise ValueError(f"BusFaultHook: {spec.kind!r} is not a bus fault")
        if spec.kind in SECOC_KINDS and not secoc:
            raise ValueError(f"BusFaultHook: {spec.kind!r} needs the secured protocol (can.secoc = true): a classic "
                             "frame has no MAC and no freshness value")
        self.spec = spec
        self.secoc = secoc
        self.rng = np.random.default_rng(spec.seed)
        self.injected: dict[str, int] = {spec.kind: 0} if spec.kind != "none" else {}
        self.passed_clean = {"rx": 0, "tx": 0}
        self.injected_by_direction = {"rx": 0, "tx": 0}
        self._dir = "rx"
        self.cycle = 0
        self._burst_left = {"rx": 0, "tx": 0}
        self._held: dict[str, list[_Held]] = {"rx": [], "tx": []}
        self._release_next: dict[str, list[Any]] = {"rx": [], "tx": []}
        self._history: dict[int, deque[Any]] = {}  # the last replay_age frames per ID (python-can messages)
        self._rx_on = spec.direction in ("rx", "both")
        self._tx_on = spec.direction in ("tx", "both")

    # -- FrameHook ---------------------------------------------------------------------------------------------------
    def rx(self, msg: Any, now_s: float) -> Any | None:
        if not self._rx_on or msg.arbitration_id not in _DATA_ID:
            return msg
        return self._apply(msg, "rx")

    def tx(self, msg: Any, now_s: float) -> Any | None:
        if msg.arbitration_id == CMD_IDS[-1]:
            self.cycle += 1  # the last frame of a command pair: one loop cycle
        if not self._tx_on or msg.arbitration_id not in _DATA_ID:  # the sync exchange passes (module docstring)
            return msg
        return self._apply(msg, "tx")

    def rx_pending(self, now_s: float) -> Any | None:
        return self._pending("rx")

    def tx_pending(self, now_s: float) -> Any | None:
        return self._pending("tx")

    # -- the faults --------------------------------------------------------------------------------------------------
    def _count(self, kind: str, n: int = 1) -> None:
        self.injected[kind] = self.injected.get(kind, 0) + n
        self.injected_by_direction[self._dir] += n

    def _pending(self, d: str) -> Any | None:
        rel = self._release_next[d]
        if rel:
            return rel.pop(0)
        held = self._held[d]
        for i, h in enumerate(held):
            if h.due_cycle <= self.cycle:
                return held.pop(i).msg
        return None

    def _apply(self, msg: Any, d: str) -> Any | None:
        s = self.spec
        k = s.kind
        rng = self.rng
        self._dir = d
        if k == "none":
            self.passed_clean[d] += 1
            return msg
        if k == "silence":
            if s.start_cycle <= self.cycle < s.start_cycle + s.duration_cycles:
                self._count(k)
                return None
        elif k == "loss":
            if rng.random() < s.rate:
                self._count(k)
                return None
        elif k == "burst":
            if self._burst_left[d] == 0 and rng.random() < s.rate:
                self._burst_left[d] = s.burst_frames
            if self._burst_left[d] > 0:
                self._burst_left[d] -= 1
                self._count(k)
                return None
        elif k in ("delay", "jitter"):
            if rng.random() < s.rate:
                wait = s.delay_cycles if k == "delay" else int(rng.integers(0, s.delay_cycles + 1))
                self._held[d].append(_Held(self.cycle + wait, _copy(msg)))
                self._count(k)
                return None
        elif k == "duplicate":
            if rng.random() < s.rate:
                self._release_next[d].append(_copy(msg))
                self._count(k)
        elif k == "reorder":
            if rng.random() < s.rate and not self._held[d]:
                # Held until the next frame of this direction has passed, then released after it.
                self._held[d].append(_Held(1 << 62, _copy(msg)))
                self._count(k)
                return None
            if self._held[d] and self._held[d][0].due_cycle == 1 << 62:
                self._release_next[d].append(self._held[d].pop(0).msg)
        elif k == "bitflip":
            if rng.random() < s.rate:
                m = _copy(msg)
                bit = int(rng.integers(0, 8 * len(m.data)))
                m.data[bit >> 3] ^= 1 << (bit & 7)
                self._count(k)
                return m
        elif k == "wrong_data_id":
            if rng.random() < s.rate:
                m = _copy(msg)
                m.data[0] = e2e_crc(_OTHER_DATA_ID[m.arbitration_id], m.data, len(m.data))
                self._count(k)
                return m
        elif k == "replay":
            hist = self._history.setdefault(msg.arbitration_id, deque(maxlen=s.replay_age))
            old = hist[0] if len(hist) == s.replay_age else None
            hist.append(_copy(msg))
            if old is not None and rng.random() < s.rate:
                self._release_next[d].append(_copy(old))
                self._count(k)
        elif k == "spoof":
            if rng.random() < s.rate:
                m = _copy(msg)
                m.arbitration_id = SPOOF_IDS[int(rng.integers(0, len(SPOOF_IDS)))]
                n = int(rng.integers(0, 9))
                m.dlc = n
                m.data = bytearray(rng.integers(0, 256, n, dtype=np.uint8).tobytes())
                self._release_next[d].append(m)
                self._count(k)
        elif k == "bad_mac":
            if rng.random() < s.rate:
                m = _copy(msg)
                n = len(m.data)
                bit = int(rng.integers(0, 32))
                m.data[n - 4 + (bit >> 3)] ^= 1 << (bit & 7)
                m.data[0] = e2e_crc(_DATA_ID[m.arbitration_id], m.data, n)
                self._count(k)
                return m
        elif k == "stale_freshness":
            if rng.random() < s.rate:
                m = _copy(msg)
                n = len(m.data)
                at = n - 6  # the truncated freshness, little-endian (hal/can/secoc/secured.py)
                tfv = (m.data[at] | (m.data[at + 1] << 8)) - STALE_FV_STEP
                m.data[at] = tfv & 0xFF
                m.data[at + 1] = (tfv >> 8) & 0xFF
                m.data[0] = e2e_crc(_DATA_ID[m.arbitration_id], m.data, n)
                self._count(k)
                return m
        self.passed_clean[d] += 1
        return msg

    def stats(self) -> dict[str, Any]:
        return {"spec": self.spec.as_dict(), "secoc": self.secoc, "injected": dict(self.injected),
                "passed_clean": dict(self.passed_clean),
                "injected_by_direction": dict(self.injected_by_direction), "cycles": self.cycle}


class NodeCrashHook(FrameHook):
    """The node-side ``crash`` injector (``DriverNodes(hook=...)``; set :attr:`nodes` once the nodes exist).

    From the ``start_cycle``-th command pair the node's CAN stack is dead: its commands (and, on the secured
    protocol, its sync requests and confirms) are not received and its frames not sent. Its motor-control task
    still runs, so its watchdog zeroes the duty after ``can.node_command_timeout_ms``. After ``duration_cycles``
    the node reboots (:meth:`DriverNodes.restart`).
    """

    def __init__(self, spec: FaultSpec) -> None:
        if spec.kind != "crash":
            raise ValueError("NodeCrashHook: kind must be 'crash'")
        self.spec = spec
        self.nodes: Any = None
        self.cycle = 0
        self.injected: dict[str, int] = {"crash": 0, "crash_frames_dropped": 0, "restart": 0}
        self.crash_period: int | None = None  # plant period at the crash
        self.restart_period: int | None = None

    def _dead(self) -> bool:
        s = self.spec
        return s.start_cycle <= self.cycle < s.start_cycle + s.duration_cycles

    def rx(self, msg: Any, now_s: float) -> Any | None:
        s = self.spec
        if msg.arbitration_id == CMD_IDS[-1]:
            self.cycle += 1
            if self.cycle == s.start_cycle and self.nodes is not None:
                self.injected["crash"] += 1
                self.crash_period = self.nodes.periods
            if self.cycle == s.start_cycle + s.duration_cycles and self.nodes is not None:
                self.nodes.restart(s.node)
                self.injected["restart"] += 1
                self.restart_period = self.nodes.periods
        if self._dead() and msg.arbitration_id in (CMD_IDS[s.node], SYNC_REQUEST_IDS[s.node],
                                                    SYNC_CONFIRM_IDS[s.node]):
            self.injected["crash_frames_dropped"] += 1
            return None
        return msg

    def tx(self, msg: Any, now_s: float) -> Any | None:
        s = self.spec
        if self._dead() and msg.arbitration_id in (FEEDBACK_IDS[s.node], STATUS_IDS[s.node],
                                                    SYNC_RESPONSE_IDS[s.node]):
            self.injected["crash_frames_dropped"] += 1
            return None
        return msg

    def stats(self) -> dict[str, Any]:
        return {"spec": self.spec.as_dict(), "injected": dict(self.injected), "cycles": self.cycle,
                "crash_period": self.crash_period, "restart_period": self.restart_period}


class FaultyLoopbackHal(LoopbackHal):
    """The loopback HAL with the :data:`LOOPBACK_KINDS` faults: encoder glitch or stick, loop overrun.

    Parameters
    ----------
    cfg, clock, world
        As :class:`~mwomr.hal.loopback.LoopbackHal` (the world from ``host_sim.world.make_world``).
    fault : FaultSpec
        The fault (``none`` is a plain loopback run).
    """

    def __init__(self, cfg: Any, clock: Any, fault: FaultSpec | None = None, **kwargs: Any) -> None:
        super().__init__(cfg, clock, **kwargs)
        self.fault = fault if fault is not None else FaultSpec()
        if self.fault.kind not in LOOPBACK_KINDS and self.fault.kind != "none":
            raise ValueError(f"FaultyLoopbackHal: {self.fault.kind!r} is not a loopback fault")
        self.rng = np.random.default_rng(self.fault.seed)
        self.injected: dict[str, int] = {self.fault.kind: 0} if self.fault.kind != "none" else {}
        self.cycle = 0  # reads taken
        self._offset = 0  # [counts] glitch offset added to the faulty wheel's counter (a jump stays)
        self._stuck: int | None = None

    def _read(self, counts: MutableSequence[int]) -> bool:
        ok = super()._read(counts)
        f = self.fault
        self.cycle += 1
        if f.kind == "encoder_glitch" and self.cycle > 1 and self.rng.random() < f.rate:
            self._offset += f.jump_counts
            self.injected["encoder_glitch"] += 1
        elif f.kind == "encoder_stick" and self.cycle >= f.start_cycle:
            if self._stuck is None:
                self._stuck = counts[f.wheel]
                self.injected["encoder_stick"] += 1
            counts[f.wheel] = self._stuck
        if self._offset:
            counts[f.wheel] = (counts[f.wheel] + self._offset) & U32_MASK
        return ok

    def _wait_tick(self) -> float:
        f = self.fault
        if f.kind == "overrun" and (self.cycle == f.start_cycle
                                    or (f.rate > 0.0 and self.cycle > f.start_cycle and self.rng.random() < f.rate)):
            # The RT cycle stalled: the plant runs on for stall_periods periods with the last duty held, and the
            # clock's ticks (the FPGA timer's) go on without the firmware.
            for _ in range(f.stall_periods):
                super()._wait_tick()
            self.clock.overruns += 1
            self.injected["overrun"] += 1
            self.injected["stalled_periods"] = self.injected.get("stalled_periods", 0) + f.stall_periods
        return super()._wait_tick()

    def stats(self) -> dict[str, Any]:
        return {"fault": self.fault.as_dict(), "injected": dict(self.injected), "reads": self.cycle}
