"""The beacon system's position stream over a serial line, in its own protocol: a parser and a UART receiver.

The protocol subset (Marvelmind "Hardware interface and protocol of data exchange with mobile beacon", 2019, the
document ``host_sim/beacons.py`` cites; the byte offsets checked against the vendor's C library ``marvelmind.c`` and
ArduPilot's ``AP_Beacon_Marvelmind.cpp``, which decode the same stream)
----------------------------------------------------------------------------------------------------------------
A mobile beacon ("hedgehog") streams packets, each::

    [0]      0xFF          destination address (broadcast)
    [1]      0x47          packet type: streaming data from the hedgehog
    [2..3]   code          data code, uint16 little-endian
    [4]      N             payload size [bytes]
    [5..5+N) payload
    [5+N..]  CRC-16        two bytes, low byte first

The CRC is CRC-16/MODBUS (polynomial 0x8005 reflected = 0xA001, initial value 0xFFFF, no final XOR) over bytes
[0, 5+N); so the CRC of the whole packet, its own two bytes included, is 0, which is how the receivers above test
it. This module implements two data codes, the hedgehog's position:

* ``0x0011``, high resolution, N = 22 (0x16): timestamp uint32 [ms] (the beacon system's clock), x, y, z int32 [mm],
  flags uint8, address uint8, orientation uint16 (bits 0-11: the paired beacons' heading in tenths of a degree),
  2 bytes not decoded (the libraries above do not read them);
* ``0x0001``, low resolution, N = 16 (0x10): timestamp uint32 [ms], x, y, z int16 [cm], flags, address, orientation
  as above, 2 bytes not decoded.

Flags bit 0 set means "coordinates unavailable" (the protocol document); such a packet is counted and gives no fix.
Every other packet (other data codes, a packet type other than 0x47) is skipped byte by byte as unrecognised data:
the libraries above do the same.

The parser (:class:`BeaconStreamParser`)
-----------------------------------------
A preallocated ring of bytes and a scan index. A candidate packet starts at a 0xFF followed by 0x47, a known code
and that code's size; once all its bytes are in, its CRC decides. A packet whose CRC fails is not skipped whole:
the scan moves on by one byte, so that a valid packet inside the bytes of a truncated or corrupted one is still
found (resynchronisation). Counted, in :attr:`BeaconStreamParser.stats`: ``packets`` (valid), ``crc_errors``
(CRC failed), ``truncated`` (CRC failed and another header starts inside the candidate: the stream lost bytes),
``unavailable`` (flags bit 0), ``skipped_bytes`` (bytes that are no packet's), ``overflowed_bytes`` (bytes lost to
a full ring). After warm-up, feeding and parsing build no container.

The receiver (:class:`SerialBeaconReceiver`)
---------------------------------------------
Opens a serial device with the standard library (``os.open`` and ``termios``): raw mode, 8N1, the configured
rate, no flow control, and a *polling read* (non-canonical, ``VMIN = 0``, ``VTIME = 0``: "If data is available,
read(2) returns immediately, with the lesser of the number of bytes available, or the number of bytes requested.
If no data is available, read(2) returns 0", termios(3)). So a read never blocks the loop and an empty line costs
no exception. On the myRIO the UART is a ``/dev/ttyS*`` node (docs/localization.md gives the node and its source).

A fix's measurement time on the loop's clock: the packet carries the beacon system's own timestamp, on a clock
that is not the loop's. The receiver keeps the smallest (arrival - timestamp) it has seen, which is the clocks'
offset plus the stream's smallest delay, and takes ``t_meas = timestamp + that minimum - serial_latency_s``, the
stream's nominal smallest delay (``localization.serial_latency_s``). The jitter thus costs nothing; an error in
the nominal latency shifts every fix by the same amount. A timestamp that jumps back (the beacon restarted its
clock) by more than :data:`CLOCK_RESET_S` restarts the minimum.
"""

from __future__ import annotations

import os
from typing import Optional

from .localization import PositionFix

HEADER_ADDRESS = 0xFF
PACKET_TYPE_STREAM = 0x47
CODE_POSITION_CM = 0x0001
CODE_POSITION_MM = 0x0011
SIZE_POSITION_CM = 0x10
SIZE_POSITION_MM = 0x16
#: Header (5 bytes) + CRC (2 bytes) around the payload.
OVERHEAD = 7
FLAG_UNAVAILABLE = 0x01
#: A (arrival - timestamp) this much above the smallest seen means the beacon's clock restarted [s].
CLOCK_RESET_S = 2.0
#: Bytes the ring holds: a second of the 8 Hz stream is 232 bytes; 1024 rides out a loop stall of several seconds.
RING_BYTES = 1024
#: Bytes one read takes from the device (at most one read per call; under 256, so its count is a cached int).
READ_CHUNK = 255


def _crc_table() -> tuple[int, ...]:
    """The 256-entry table of CRC-16/MODBUS (reflected polynomial 0xA001)."""
    table = []
    for i in range(256):
        c = i
        for _ in range(8):
            c = (c >> 1) ^ 0xA001 if c & 1 else c >> 1
        table.append(c)
    return tuple(table)


CRC_TABLE = _crc_table()


def crc16_modbus(data: bytes | bytearray | memoryview, start: int = 0, end: Optional[int] = None) -> int:
    """CRC-16/MODBUS of ``data[start:end]`` (init 0xFFFF, reflected 0xA001, no final XOR). Allocation-free.

    Parameters
    ----------
    data : bytes-like
        The bytes.
    start, end : int
        The range (``end`` default: the end of ``data``).

    Returns
    -------
    int
        The CRC; transmitted low byte first, after which the CRC of the whole is 0.
    """
    t = CRC_TABLE
    crc = 0xFFFF
    stop = len(data) if end is None else end
    i = start
    while i < stop:
        crc = (crc >> 8) ^ t[(crc ^ data[i]) & 0xFF]
        i += 1
    return crc


def _payload_size(code: int) -> int:
    """The payload size of a position data code, or -1 for a code this module does not decode."""
    if code == CODE_POSITION_MM:
        return SIZE_POSITION_MM
    if code == CODE_POSITION_CM:
        return SIZE_POSITION_CM
    return -1


class BeaconStreamParser:
    """The position packets of the module docstring, out of a byte stream fed in pieces of any size.

    Attributes
    ----------
    stats : dict of str to int
        The counters of the module docstring (updated in place).
    timestamp_ms : int
        The last valid packet's timestamp [ms, the beacon system's clock].
    x_m, y_m : float
        Its position [m].
    heading_rad : float
        Its orientation field [rad], in [0, 2 pi): tenths of a degree, as the stream carries it.
    code : int
        Its data code.
    """

    def __init__(self, capacity: int = RING_BYTES) -> None:
        if capacity < 64 or capacity & (capacity - 1):
            raise ValueError(f"ring capacity {capacity!r}: must be a power of 2 >= 64")
        self._ring = bytearray(capacity)
        self._mask = capacity - 1
        self._w = 0  # bytes written since start (the ring's write position, unmasked)
        self._r = 0  # scan position (unmasked): every byte before it is consumed
        self.stats = {"packets": 0, "crc_errors": 0, "truncated": 0, "unavailable": 0, "skipped_bytes": 0,
                      "overflowed_bytes": 0}
        self.timestamp_ms = 0
        self.x_m = 0.0
        self.y_m = 0.0
        self.heading_rad = 0.0
        self.code = 0

    @property
    def pending(self) -> int:
        """Bytes in the ring not yet consumed."""
        return self._w - self._r

    def feed(self, data: bytes | bytearray | memoryview, n: Optional[int] = None) -> None:
        """Append ``data[:n]`` (default all) to the ring. When the ring is full, the oldest bytes are lost."""
        ring, mask = self._ring, self._mask
        cap = mask + 1
        stop = len(data) if n is None else n
        w = self._w
        i = 0
        while i < stop:
            ring[w & mask] = data[i]
            w += 1
            i += 1
        over = w - self._r - cap
        if over > 0:
            self._r += over
            self.stats["overflowed_bytes"] += over
        self._w = w

    def _at(self, k: int) -> int:
        return self._ring[k & self._mask]

    def _u32(self, k: int) -> int:
        ring, m = self._ring, self._mask
        return ring[k & m] | (ring[(k + 1) & m] << 8) | (ring[(k + 2) & m] << 16) | (ring[(k + 3) & m] << 24)

    def _header_at(self, k: int, end: int) -> int:
        """The payload size of a position header starting at ``k`` (all 5 bytes before ``end``), else -1."""
        if end - k < 5:
            return -1
        ring, m = self._ring, self._mask
        if ring[k & m] != HEADER_ADDRESS or ring[(k + 1) & m] != PACKET_TYPE_STREAM:
            return -1
        size = _payload_size(ring[(k + 2) & m] | (ring[(k + 3) & m] << 8))
        return size if size >= 0 and ring[(k + 4) & m] == size else -1

    def _crc_ok(self, k: int, total: int) -> bool:
        t, ring, m = CRC_TABLE, self._ring, self._mask
        crc = 0xFFFF
        i = k
        stop = k + total
        while i < stop:
            crc = (crc >> 8) ^ t[(crc ^ ring[i & m]) & 0xFF]
            i += 1
        return crc == 0

    def _decode(self, k: int) -> bool:
        """Decode the valid packet at ``k`` into the attributes; False when its flags say 'unavailable'."""
        ring, m = self._ring, self._mask
        code = ring[(k + 2) & m] | (ring[(k + 3) & m] << 8)
        self.code = code
        self.timestamp_ms = self._u32(k + 5)
        # The two position packets differ in their field widths only: signed 32-bit mm, or signed 16-bit cm.
        if code == CODE_POSITION_MM:
            x, y, half, scale, at_flags = self._u32(k + 9), self._u32(k + 13), 0x80000000, 0.001, k + 21
        else:
            x = ring[(k + 9) & m] | (ring[(k + 10) & m] << 8)
            y = ring[(k + 11) & m] | (ring[(k + 12) & m] << 8)
            half, scale, at_flags = 0x8000, 0.01, k + 15
        # two's complement of the field's width (2 * half), then its unit
        self.x_m = (x - 2 * half if x & half else x) * scale
        self.y_m = (y - 2 * half if y & half else y) * scale
        flags = ring[at_flags & m]
        orient = ring[(at_flags + 2) & m] | (ring[(at_flags + 3) & m] << 8)
        # tenths of a degree -> rad (pi / 1800)
        self.heading_rad = (orient & 0x0FFF) * 0.0017453292519943296
        return not flags & FLAG_UNAVAILABLE

    def next_packet(self) -> bool:
        """Scan on to the next valid position packet; True when one was found (its values in the attributes).

        False when the bytes in the ring hold no further complete valid packet: a partial candidate waits in the
        ring for its remaining bytes.
        """
        st = self.stats
        r, w = self._r, self._w
        while r < w:
            if self._at(r) != HEADER_ADDRESS:
                r += 1
                st["skipped_bytes"] += 1
                continue
            if w - r < 5:
                break  # a header may be arriving: wait
            size = self._header_at(r, w)
            if size < 0:
                r += 1
                st["skipped_bytes"] += 1
                continue
            total = OVERHEAD + size
            if w - r < total:
                break  # the rest of the packet has not arrived yet
            if self._crc_ok(r, total):
                ok = self._decode(r)
                r += total
                if ok:
                    st["packets"] += 1
                    self._r = r
                    return True
                st["unavailable"] += 1
                continue
            # Not a packet: a lost byte (truncation) or a corrupted one. Resynchronise one byte on.
            k = r + 1
            cut = False
            while k < r + total:
                if self._header_at(k, w) >= 0:
                    cut = True
                    break
                k += 1
            st["truncated" if cut else "crc_errors"] += 1
            st["skipped_bytes"] += 1
            r += 1
        self._r = r
        return False


class SerialBeaconReceiver:
    """The beacon stream from a serial device (the myRIO's UART) into :class:`PositionFix` records.

    Parameters
    ----------
    device : str
        The device node (``localization.serial_device``), e.g. ``/dev/ttyS1``, or a pseudo-terminal's slave.
    baud : int
        Line rate [bit/s] (``localization.serial_baud``); the beacon system's default is 500 kbps.
    latency_s : float
        The stream's nominal smallest delay from measurement to arrival [s] (``localization.serial_latency_s``).
    heading : bool
        Use the orientation field (paired beacons: ``localization.serial_heading``); else fixes carry no heading.
    """

    def __init__(self, device: str, baud: int, latency_s: float, heading: bool = True) -> None:
        self.device = device
        self.baud = int(baud)
        self.latency_s = float(latency_s)
        self.heading = bool(heading)
        self.parser = BeaconStreamParser()
        self._chunk = bytearray(READ_CHUNK)
        self._bufs = [self._chunk]  # os.readv's buffer list, built once
        self._fd = -1
        self._min_offset_s = float("inf")  # smallest (arrival - timestamp) seen [s]
        self.read_errors = 0
        self.fixes = 0

    @property
    def is_open(self) -> bool:
        return self._fd >= 0

    def open(self) -> None:
        """Open and configure the device: raw 8N1 at :attr:`baud`, polling reads. Raises OSError naming it."""
        import termios  # here, not at module level: the module imports on any platform, the receiver opens on POSIX

        speed = getattr(termios, f"B{self.baud}", None)
        if speed is None:
            raise OSError(f"localization.serial_baud = {self.baud}: this platform's termios has no such rate")
        # O_NONBLOCK only for open() (a modem-control line must not block it); reads poll through VMIN/VTIME.
        fd = os.open(self.device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        try:
            attrs = termios.tcgetattr(fd)
            iflag, oflag, cflag, lflag = attrs[0], attrs[1], attrs[2], attrs[3]
            iflag &= ~(termios.IGNBRK | termios.BRKINT | termios.PARMRK | termios.ISTRIP | termios.INLCR
                       | termios.IGNCR | termios.ICRNL | termios.IXON | termios.IXOFF | termios.IXANY
                       | termios.INPCK)
            oflag &= ~termios.OPOST
            lflag &= ~(termios.ECHO | termios.ECHONL | termios.ICANON | termios.ISIG | termios.IEXTEN)
            cflag &= ~(termios.CSIZE | termios.PARENB | termios.CSTOPB | getattr(termios, "CRTSCTS", 0))
            cflag |= termios.CS8 | termios.CREAD | termios.CLOCAL
            cc = list(attrs[6])
            cc[termios.VMIN] = 0
            cc[termios.VTIME] = 0
            termios.tcsetattr(fd, termios.TCSANOW, [iflag, oflag, cflag, lflag, speed, speed, cc])
            import fcntl

            fl = fcntl.fcntl(fd, fcntl.F_GETFL)
            fcntl.fcntl(fd, fcntl.F_SETFL, fl & ~os.O_NONBLOCK)
        except BaseException:
            os.close(fd)
            raise
        self._fd = fd

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1

    def pump(self) -> int:
        """One polling read from the device into the parser; the number of bytes read (0 when none)."""
        if self._fd < 0:
            return 0
        try:
            n = os.readv(self._fd, self._bufs)
        except OSError:
            # EIO from a pty whose other side closed, or a line error: counted, never raised into the loop.
            self.read_errors += 1
            return 0
        if n > 0:
            self.parser.feed(self._chunk, n)
        return n

    def read_fix(self, out: PositionFix, now_s: float) -> bool:
        """Read what the device has, and fill ``out`` with the next valid fix; False when there is none.

        ``now_s`` is the loop's clock [s] (the HAL's ``clock.now()``): the arrival time of what this call reads.
        """
        self.pump()
        p = self.parser
        if not p.next_packet():
            return False
        ts_s = p.timestamp_ms * 0.001
        offset = now_s - ts_s
        if offset < self._min_offset_s or offset - self._min_offset_s > CLOCK_RESET_S:
            self._min_offset_s = offset
        out.t_meas_s = ts_s + self._min_offset_s - self.latency_s
        out.x_m = p.x_m
        out.y_m = p.y_m
        out.psi_rad = p.heading_rad if self.heading else None
        self.fixes += 1
        return True
