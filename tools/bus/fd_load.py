"""Worst-case CAN FD frame length with bit stuffing, and the bus load of an FD DBC at the loop rate.

Frame length
------------
The field widths and stuffing rules of ISO 11898-1:2015 (the "ISO CAN FD" frame), as Vector's CAN FD learning
module states them ("Bit stuffing for CAN FD", elearning.vector.com) and CiA's CAN FD pages describe the fields:

* **Arbitration phase, at the nominal bit rate:** SOF (1), identifier (11; or 11 + SRR + IDE + 18 for a 29-bit
  ID), RRS (1), IDE (1, base format only), FDF (1), res (1), BRS (1): 17 bits for an 11-bit ID, 36 for 29 bits.
* **Data phase, at the data bit rate when BRS is set:** ESI (1), DLC (4), the data field (8 n), then the CRC
  field: the stuff count (3-bit Gray-coded count of the dynamic stuff bits and a parity bit: 4) and the CRC
  sequence (17 bits for n <= 16, 21 bits for n > 16).
* **Back at the nominal rate:** CRC delimiter (1), ACK slot (1), ACK delimiter (1), EOF (7), and the 3-bit
  intermission (IFS), counted as the classic figure does (Davis et al. 2007), so the two compare.
* **Dynamic stuffing**, from SOF to the end of the data field: a complementary bit after five equal bits. Over
  ``g`` bits this adds at most ``floor((g - 1) / 4)`` bits (the first after 5 bits, then one every 4, each stuff
  bit starting the next run: the bound of Davis et al. 2007 for classic CAN, here over ``g = 22 + 8 n``, or
  ``41 + 8 n`` with 29-bit IDs). Of them at most ``floor((17 - 1) / 4) = 4`` (``floor(35 / 4) = 8``) fall in
  the arbitration phase; the worst case puts exactly those there (nominal bits are the slow ones) and the rest,
  ``floor((5 + 8 n) / 4)``, in the data phase, which adds up to the bound over the whole region.
* **Fixed stuff bits** in the CRC field: one before its first bit and one after every fourth bit, whatever the
  bit values: 6 over the 21 bits of stuff count and CRC-17, 7 over the 25 bits with CRC-21. So the CRC field is
  27 or 32 bits long.
* BRS and the CRC delimiter switch rates at their sample points; both are counted wholly at the nominal rate,
  which overstates a frame by less than two nominal bits.

So, for an 11-bit ID and n data bytes, with BRS::

    nominal bits  N = 17 + 4 + 1 + 12 = 34
    data bits     D = 5 + 8 n + floor((5 + 8 n) / 4) + (27 if n <= 16 else 32)
    time          T = N / f_nominal + D / f_data

(Without BRS, every bit is at the nominal rate.) ``tests/tools/test_secoc_fd_load.py`` checks this against an
independent bit-level encoder of ISO CAN FD frames (every dynamic stuff bit counted on real bit strings): no frame,
random, constant or built to stuff as often as it can, needs more stuff bits or more time than the bound, and the
frame built to stuff reaches the bound but for 2 bits (the fixed RRS..BRS, ESI and DLC bits break the runs), at
every length. So the figure overstates a real worst case by at most 2 stuff bits and 1 nominal bit.

``mwomr busload`` gets this module's section from :func:`fd_busload_section`.

Load
----
``load = sum(T_i * rate_i)``, the fraction of the time the bus is busy, with the rates of :mod:`.busload`
(``MwomrRateSource = LoopRate`` at the loop rate, else ``GenMsgCycleTime``, else event-driven and not counted).

    python -m mwomr.tools.bus.fd_load [--rate HZ] [--nominal BPS] [--data BPS] [--dbc FILE]
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Sequence

from ...hal.can.protocol import DBC_PATH
from .busload import (LIMIT_PCT, BusLoadError, check_bitrate, check_loop_rate, dbc_bitrate, enum_attribute,
                      frame_bits_worst_case, load_dbc, message_rate)

FD_DBC = DBC_PATH.with_name("mwomr_fd.dbc")
FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)  # [bytes] by DLC code
MAX_NOMINAL_BITRATE = 1_000_000  # [bit/s] the arbitration phase is classic CAN's
MAX_DATA_BITRATE = 8_000_000  # [bit/s] the highest data rate of common CAN FD transceivers (ISO 11898-2:2016)
DEFAULT_NOMINAL = 1_000_000
DEFAULT_DATA = 5_000_000
SOURCE = ("ISO 11898-1:2015 field widths and stuffing rules (Vector e-learning 'Bit stuffing for CAN FD'); "
          "dynamic-stuffing bound of Davis, Burns, Bril, Lukkien (2007), Real-Time Systems 35(3):239-272")


@dataclass(frozen=True)
class FdFrameBits:
    """Worst-case length of one CAN FD frame, split by bit rate."""

    n_bytes: int
    nominal_bits: int  # at the nominal (arbitration) rate
    data_bits: int  # at the data rate (or the nominal rate when BRS is off)
    brs: bool

    def time_s(self, nominal_bps: float, data_bps: float) -> float:
        """[s] on the wire at these bit rates (``data_bps`` is ignored without BRS)."""
        if self.brs:
            return self.nominal_bits / nominal_bps + self.data_bits / data_bps
        return (self.nominal_bits + self.data_bits) / nominal_bps


def crc_field_bits(n_bytes: int) -> int:
    """Stuff count, CRC sequence and their fixed stuff bits [bits]: 27 for n <= 16 bytes, else 32."""
    sequence = 4 + (17 if n_bytes <= 16 else 21)  # stuff count (Gray code + parity) + CRC
    fixed_stuff = 1 + (sequence - 1) // 4  # one before the first bit, one after every fourth
    return sequence + fixed_stuff


def fd_frame_bits_worst_case(n_bytes: int, extended: bool = False, brs: bool = True) -> FdFrameBits:
    """Worst-case bits of a CAN FD data frame of ``n_bytes`` (formula: the module docstring).

    Parameters
    ----------
    n_bytes : int
        A CAN FD data length: 0..8, 12, 16, 20, 24, 32, 48 or 64.
    extended : bool
        29-bit identifier.
    brs : bool
        Bit-rate switching (the data phase at the data rate).
    """
    if isinstance(n_bytes, bool) or not isinstance(n_bytes, int) or n_bytes not in FD_LENGTHS:
        raise BusLoadError(f"CAN FD data length {n_bytes!r}: must be one of {', '.join(map(str, FD_LENGTHS))}")
    arb = 36 if extended else 17  # SOF .. BRS
    arb_stuff = (arb - 1) // 4
    tail = 1 + 1 + 1 + 7 + 3  # CRC delimiter, ACK slot, ACK delimiter, EOF, intermission
    data_region = 5 + 8 * n_bytes  # ESI, DLC, data
    data_stuff = data_region // 4  # the run carried over from the arbitration phase: one stuff bit every 4 bits
    return FdFrameBits(
        n_bytes=n_bytes,
        nominal_bits=arb + arb_stuff + tail,
        data_bits=data_region + data_stuff + crc_field_bits(n_bytes),
        brs=brs,
    )


@dataclass(frozen=True)
class FdFrameLoad:
    name: str
    frame_id: int
    n_bytes: int
    nominal_bits: int
    data_bits: int
    time_us: float  # [us] worst case on the wire
    rate_hz: float
    rate_source: str  # "loop", "cycle_time" or "event" (not counted)
    busy_us_per_s: float  # [us/s]
    share_pct: float  # [%] of the load


@dataclass(frozen=True)
class FdBusLoad:
    dbc: str
    rate_hz: float
    nominal_bps: int
    data_bps: int
    frames: tuple[FdFrameLoad, ...]
    load_pct: float  # [%] of the time the bus is busy
    limit_pct: float
    within_limit: bool

    def as_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["frames"] = [asdict(f) | {"id_hex": f"0x{f.frame_id:03X}"} for f in self.frames]
        d["formula"] = ("nominal 34 bits (11-bit ID); data 5 + 8n + floor((5 + 8n)/4) + (27 if n <= 16 else 32); "
                        "T = nominal/f_nominal + data/f_data")
        d["source"] = SOURCE
        return d


def compute_fd_busload(
    dbc_path: Path = FD_DBC,
    rate_hz: float = 1000.0,
    nominal_bps: int | None = None,
    data_bps: int | None = None,
    limit_pct: float = LIMIT_PCT,
) -> FdBusLoad:
    """Worst-case load of the messages of a CAN FD DBC (classic messages in it count at the nominal rate).

    Parameters
    ----------
    dbc_path : Path
        Default: ``hal/can/protocol/mwomr_fd.dbc``.
    rate_hz : float
        Loop rate [Hz] for the ``LoopRate`` messages.
    nominal_bps, data_bps : int, optional
        Bit rates [bit/s]; default: the DBC's ``Baudrate`` and ``BaudrateCANFD`` attributes, else 1 and 5 Mbit/s.
    limit_pct : float
        The budget [%].

    Raises
    ------
    BusLoadError
        Bad rates, or a DBC that is missing, unreadable or has a length CAN FD does not have.
    """
    check_loop_rate(rate_hz)
    db = load_dbc(dbc_path)
    if nominal_bps is None:
        nominal_bps = dbc_bitrate(db, "Baudrate", DEFAULT_NOMINAL)
    if data_bps is None:
        data_bps = dbc_bitrate(db, "BaudrateCANFD", DEFAULT_DATA)
    nominal_bps = check_bitrate("nominal bit rate", nominal_bps, MAX_NOMINAL_BITRATE)
    data_bps = check_bitrate("data bit rate", data_bps, MAX_DATA_BITRATE)
    if data_bps < nominal_bps:
        raise BusLoadError(f"data bit rate {data_bps} below the nominal {nominal_bps}: BRS cannot slow a frame down")
    rows = []
    for m in db.messages:
        fd = bool(getattr(m, "is_fd", False))
        if not fd and m.length > 8:
            raise BusLoadError(f"message {m.name} (0x{m.frame_id:X}): {m.length} bytes but not CAN FD")
        brs = fd and enum_attribute(db, m, "CANFD_BRS") != "0"
        if fd:
            bits = fd_frame_bits_worst_case(m.length, bool(m.is_extended_frame), brs)
        else:  # a classic frame on the FD bus: Davis's length, all at the nominal rate
            bits = FdFrameBits(m.length, frame_bits_worst_case(m.length, bool(m.is_extended_frame)), 0, False)
        rate, source = message_rate(db, m, rate_hz)
        rows.append((m, bits, bits.time_s(nominal_bps, data_bps), rate, source))
    busy = sum(t * r for _, _, t, r, _ in rows)
    frames = tuple(
        FdFrameLoad(m.name, m.frame_id, m.length, b.nominal_bits, b.data_bits, t * 1e6, r, s, t * r * 1e6,
                    100.0 * t * r / busy if busy > 0 else 0.0)
        for m, b, t, r, s in sorted(rows, key=lambda row: row[0].frame_id)
    )
    load_pct = 100.0 * busy
    return FdBusLoad(str(dbc_path), float(rate_hz), nominal_bps, data_bps, frames, load_pct, float(limit_pct),
                     load_pct <= limit_pct)


def format_fd_table(load: FdBusLoad) -> str:
    """One row per frame, then the total and the verdict."""
    lines = [
        f"Worst-case CAN FD bus load ({SOURCE})",
        f"DBC {load.dbc}, loop rate {load.rate_hz:g} Hz, nominal {load.nominal_bps} bit/s, data {load.data_bps} bit/s",
        "",
        f"{'frame':<20}{'ID':>7}{'bytes':>6}{'nom b':>7}{'data b':>7}{'T us':>8}{'rate Hz':>9}{'us/s':>10}"
        f"{'share %':>9}",
    ]
    for f in load.frames:
        rate = f"{f.rate_hz:g}" if f.rate_source != "event" else "event"
        lines.append(f"{f.name:<20}{f'0x{f.frame_id:03X}':>7}{f.n_bytes:>6}{f.nominal_bits:>7}{f.data_bits:>7}"
                     f"{f.time_us:>8.1f}{rate:>9}{f.busy_us_per_s:>10.0f}{f.share_pct:>9.1f}")
    verdict = "OK" if load.within_limit else "OVER THE LIMIT"
    lines += ["", f"bus busy {load.load_pct:.2f} % of the time; limit {load.limit_pct:g} %: {verdict}"]
    return "\n".join(lines)


def fd_busload_section(rate_hz: float = 1000.0, dbc_path: Path = FD_DBC) -> tuple[str, bool]:
    """The FD section of ``mwomr busload``: the table of :func:`format_fd_table` for the FD DBC at ``rate_hz``,
    and whether the load is within the 60 % budget.

    One call for the CLI to print after its classic table (``BusLoadError`` on bad input, as
    :func:`compute_fd_busload`)::

        text, ok = fd_busload_section(rate_hz)
    """
    load = compute_fd_busload(dbc_path, rate_hz)
    return format_fd_table(load), load.within_limit


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m mwomr.tools.bus.fd_load", description=__doc__.splitlines()[0])
    p.add_argument("--dbc", type=Path, default=FD_DBC)
    p.add_argument("--rate", type=float, default=1000.0, help="loop rate [Hz]")
    p.add_argument("--nominal", type=int, default=None, help="nominal bit rate [bit/s]")
    p.add_argument("--data", type=int, default=None, help="data bit rate [bit/s]")
    a = p.parse_args(argv)
    try:
        load = compute_fd_busload(a.dbc, a.rate, a.nominal, a.data)
    except BusLoadError as exc:
        print(f"fd_load: {exc}", file=sys.stderr)
        return 2
    print(format_fd_table(load))
    return 0 if load.within_limit else 1


if __name__ == "__main__":
    raise SystemExit(main())
