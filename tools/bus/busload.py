"""Worst-case CAN bus load of a DBC-described protocol at a given loop rate.

Frame length
------------
The worst-case length of a classic CAN data frame with ``n`` data bytes, bit stuffing included, is (Davis, Burns,
Bril and Lukkien, "Controller Area Network (CAN) schedulability analysis: Refuted, revisited and revised",
Real-Time Systems 35(3), 2007: their worst-case transmission time C_m = (g + 8 s_m + 13 + floor((g + 8 s_m - 1)/4))
tau_bit, with g = 34 for 11-bit and g = 54 for 29-bit identifiers)::

    11-bit IDs:  47 + 8n + floor((34 + 8n - 1) / 4)  bits
    29-bit IDs:  67 + 8n + floor((54 + 8n - 1) / 4)  bits

34 + 8n (54 + 8n) bits, from the start of frame to the end of the CRC, are subject to stuffing, at worst one stuff
bit per 4 bits after the first 5; the 13 bits after the CRC (delimiter, ACK, end of frame, 3 bits of
inter-frame space) are not stuffed. An 8-byte standard frame is 135 bits.

Rates
-----
A message whose DBC attribute ``MwomrRateSource`` is ``LoopRate`` is sent once per loop cycle, at the rate
given here; any other is sent every ``GenMsgCycleTime`` ms. A message with neither is event-driven: it is
listed with rate 0 and does not count.

Load
----
``load = sum(bits_i * rate_i) / bitrate``. The dominant frames are the fewest, taken by descending share, whose
shares add up to at least half the load.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from ...hal.can.protocol import DBC_PATH

DEFAULT_DBC = DBC_PATH
DEFAULT_RATE_HZ = 1000.0  # [Hz] the firmware's loop rate (loop.period_s = 1 ms)
DEFAULT_BITRATE = 1_000_000  # [bit/s] classic CAN at its highest rate, when the DBC has no Baudrate attribute
MAX_CLASSIC_BITRATE = 1_000_000  # [bit/s] the highest classic CAN bit rate (ISO 11898-1)
LIMIT_PCT = 60.0  # [%] the budget of issue 4: worst-case load at most 60 % of the bus
RATE_ATTRIBUTE = "MwomrRateSource"
LOOP_RATE = "LoopRate"
REFERENCE = (
    "Davis, Burns, Bril, Lukkien (2007), Controller Area Network (CAN) schedulability analysis: "
    "Refuted, revisited and revised, Real-Time Systems 35(3):239-272"
)


class BusLoadError(ValueError):
    """The DBC cannot be used for a classic-CAN load figure (unreadable, CAN FD, more than 8 bytes, ...)."""


def frame_bits_worst_case(dlc: int, extended: bool = False) -> int:
    """Worst-case length [bits] of a classic CAN data frame of ``dlc`` bytes, stuffing and 3-bit IFS included.

    Parameters
    ----------
    dlc : int
        Data bytes, 0..8.
    extended : bool
        29-bit identifier (extended format) instead of 11-bit.

    Returns
    -------
    int
        ``47 + 8n + floor((34 + 8n - 1)/4)`` for 11-bit IDs, ``67 + 8n + floor((54 + 8n - 1)/4)`` for 29-bit.
    """
    if isinstance(dlc, bool) or not isinstance(dlc, int) or not 0 <= dlc <= 8:
        raise BusLoadError(f"DLC = {dlc!r}: a classic CAN frame has 0..8 data bytes")
    if extended:
        return 67 + 8 * dlc + (54 + 8 * dlc - 1) // 4
    return 47 + 8 * dlc + (34 + 8 * dlc - 1) // 4


@dataclass(frozen=True)
class FrameLoad:
    """One message's share of the bus."""

    name: str
    frame_id: int
    extended: bool
    dlc: int
    bits_worst_case: int  # [bits] per frame
    rate_hz: float  # [Hz] frames per second
    rate_source: str  # "loop", "cycle_time" or "event" (not counted)
    bits_per_s: float  # [bit/s]
    share_pct: float  # [%] of the total load


@dataclass(frozen=True)
class BusLoad:
    """The load of one DBC at one loop rate and bit rate."""

    dbc: str
    rate_hz: float  # [Hz] loop rate
    bitrate: int  # [bit/s]
    frames: tuple[FrameLoad, ...]
    total_bits_per_s: float  # [bit/s]
    load_pct: float  # [%] of the bit rate
    limit_pct: float  # [%]
    within_limit: bool
    dominant: tuple[str, ...]  # names of the dominant frames (see the module docstring)
    dominant_share_pct: float  # [%] of the load they carry

    def as_dict(self) -> dict[str, Any]:
        """A JSON-ready dictionary, frames as a list of dictionaries."""
        d = asdict(self)
        d["frames"] = [asdict(f) | {"id_hex": f"0x{f.frame_id:03X}"} for f in self.frames]
        d["dominant"] = list(self.dominant)
        d["formula"] = "11-bit: 47 + 8n + floor((34 + 8n - 1)/4); 29-bit: 67 + 8n + floor((54 + 8n - 1)/4)"
        d["reference"] = REFERENCE
        return d


def dbc_attribute(obj: Any, name: str) -> Any:
    """A DBC attribute of a message or database, or None; cantools keeps them under ``.dbc.attributes``."""
    dbc = getattr(obj, "dbc", None)
    attrs = getattr(dbc, "attributes", None) or {}
    attr = attrs.get(name)
    return None if attr is None else attr.value


def enum_attribute(db: Any, obj: Any, name: str) -> Any:
    """An ENUM attribute's choice, or the raw value (a string or number), or None.

    cantools stores an ENUM attribute set in ``BA_`` as the index into the definition's choices.
    """
    value = dbc_attribute(obj, name)
    definition = (getattr(db.dbc, "attribute_definitions", None) or {}).get(name)
    choices = getattr(definition, "choices", None)
    if isinstance(value, int) and choices and 0 <= value < len(choices):
        return choices[value]
    return value


def check_loop_rate(rate_hz: Any) -> None:
    """``rate_hz`` a finite number > 0, or :class:`BusLoadError`."""
    if isinstance(rate_hz, bool) or not isinstance(rate_hz, (int, float)) or not math.isfinite(rate_hz) \
            or rate_hz <= 0:
        raise BusLoadError(f"rate_hz = {rate_hz!r}: must be a finite number > 0 [Hz]")


def check_bitrate(name: str, value: Any, high: int) -> int:
    """``value`` an integer bit rate in 1..``high`` [bit/s], or :class:`BusLoadError` naming it ``name``."""
    if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= high:
        raise BusLoadError(f"{name} = {value!r}: must be an integer in 1..{high} [bit/s]")
    return value


def dbc_bitrate(db: Any, attribute: str, default: int) -> int:
    """The database's bit-rate attribute (``Baudrate``, ``BaudrateCANFD``) when it is a positive integer, else
    ``default``."""
    value = dbc_attribute(db, attribute)
    return int(value) if isinstance(value, int) and value > 0 else default


def message_rate(db: Any, message: Any, rate_hz: float) -> tuple[float, str]:
    """How often ``message`` is sent [Hz] and why (module docstring, "Rates"): ``(rate_hz, "loop")`` when its
    ``MwomrRateSource`` is ``LoopRate``, ``(1000 / GenMsgCycleTime, "cycle_time")``, or ``(0, "event")``."""
    if enum_attribute(db, message, RATE_ATTRIBUTE) == LOOP_RATE:
        return float(rate_hz), "loop"
    if message.cycle_time:
        return 1000.0 / message.cycle_time, "cycle_time"
    return 0.0, "event"


def load_dbc(path: Path) -> Any:
    """Parse a DBC file with cantools; a missing or unreadable file raises :class:`BusLoadError`."""
    import cantools  # only here: the firmware never needs it

    path = Path(path)
    if not path.is_file():
        raise BusLoadError(f"DBC file {str(path)!r}: no such file")
    try:
        return cantools.database.load_file(str(path), database_format="dbc", strict=True)
    except Exception as exc:  # noqa: BLE001 - cantools raises several unrelated types for bad files
        first_line = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise BusLoadError(f"DBC file {str(path)!r}: cannot be parsed: {first_line}") from None


def compute_busload(
    dbc_path: Path = DEFAULT_DBC,
    rate_hz: float = DEFAULT_RATE_HZ,
    bitrate: int | None = None,
    limit_pct: float = LIMIT_PCT,
) -> BusLoad:
    """Worst-case bus load of the messages of a DBC file.

    Parameters
    ----------
    dbc_path : Path
        The DBC file (default: the shipped ``hal/can/protocol/mwomr.dbc``).
    rate_hz : float
        Loop rate [Hz] for the messages sent once per loop cycle (``MwomrRateSource = LoopRate``); > 0.
    bitrate : int, optional
        Bus bit rate [bit/s], 1..1 000 000. Default: the DBC's ``Baudrate`` attribute, else 1 Mbit/s.
    limit_pct : float
        The budget [%] for the verdict.

    Returns
    -------
    BusLoad

    Raises
    ------
    BusLoadError
        A bad rate or bit rate, or a DBC that is missing, unreadable, or not classic CAN.
    """
    check_loop_rate(rate_hz)
    db = load_dbc(dbc_path)
    if bitrate is None:
        bitrate = dbc_bitrate(db, "Baudrate", DEFAULT_BITRATE)
    bitrate = check_bitrate("bitrate", bitrate, MAX_CLASSIC_BITRATE)
    if not db.messages:
        raise BusLoadError(f"DBC file {str(dbc_path)!r}: has no messages")

    rows = []
    for m in db.messages:
        if getattr(m, "is_fd", False) or m.length > 8:
            raise BusLoadError(f"message {m.name} (0x{m.frame_id:X}): {m.length} bytes or CAN FD; classic CAN only")
        bits = frame_bits_worst_case(m.length, extended=bool(m.is_extended_frame))
        rate, source = message_rate(db, m, rate_hz)
        rows.append((m, bits, rate, source))

    total = sum(bits * rate for _, bits, rate, _ in rows)
    frames = tuple(
        FrameLoad(
            name=m.name,
            frame_id=m.frame_id,
            extended=bool(m.is_extended_frame),
            dlc=m.length,
            bits_worst_case=bits,
            rate_hz=rate,
            rate_source=source,
            bits_per_s=bits * rate,
            share_pct=100.0 * bits * rate / total if total > 0 else 0.0,
        )
        for m, bits, rate, source in sorted(rows, key=lambda r: r[0].frame_id)
    )

    dominant: list[str] = []
    acc = 0.0
    for f in sorted(frames, key=lambda f: (-f.bits_per_s, f.frame_id)):
        if acc >= 50.0 or f.bits_per_s == 0.0:
            break
        dominant.append(f.name)
        acc += f.share_pct

    load_pct = 100.0 * total / bitrate
    return BusLoad(
        dbc=str(dbc_path),
        rate_hz=float(rate_hz),
        bitrate=bitrate,
        frames=frames,
        total_bits_per_s=total,
        load_pct=load_pct,
        limit_pct=float(limit_pct),
        within_limit=load_pct <= limit_pct,
        dominant=tuple(dominant),
        dominant_share_pct=acc,
    )


def format_table(load: BusLoad) -> str:
    """The human-readable report: one row per frame, the total, the verdict and the dominant frames."""
    lines = [
        f"Worst-case bus load (bit stuffing included; {REFERENCE})",
        f"DBC {load.dbc}, loop rate {load.rate_hz:g} Hz, bit rate {load.bitrate} bit/s",
        "",
        f"{'frame':<18}{'ID':>7}{'DLC':>5}{'bits wc':>9}{'rate Hz':>10}{'bit/s':>11}{'share %':>9}",
    ]
    for f in load.frames:
        fid = f"0x{f.frame_id:08X}" if f.extended else f"0x{f.frame_id:03X}"
        rate = f"{f.rate_hz:g}" + ("" if f.rate_source != "event" else " (event)")
        lines.append(
            f"{f.name:<18}{fid:>7}{f.dlc:>5}{f.bits_worst_case:>9}{rate:>10}{f.bits_per_s:>11.0f}{f.share_pct:>9.1f}"
        )
    verdict = "OK" if load.within_limit else "OVER THE LIMIT"
    lines += [
        "",
        f"total {load.total_bits_per_s:.0f} bit/s = {load.load_pct:.2f} % of {load.bitrate} bit/s; "
        f"limit {load.limit_pct:g} %: {verdict}",
        f"dominant: {', '.join(load.dominant) or 'none'} ({load.dominant_share_pct:.1f} % of the load)",
    ]
    return "\n".join(lines)
