"""The simulated beacon system on a serial line: the world's beacon fixes, as the beacon system's packets, into a
pseudo-terminal, so that the firmware's real serial code path (``firmware/beacon_serial.py``) reads them.

:class:`SerialBeaconLink` takes the fixes of the world's :class:`~mwomr.host_sim.beacons.BeaconSensor` (its noise,
dropouts, outliers, faults and latency) at their arrival times and writes each as a high-resolution position packet
(data code 0x0011) into the master side of a pseudo-terminal (``os.openpty``). The receiver opens the slave side as
it opens the myRIO's UART. The line adds its own faults (``[beacons.serial_*]`` in ``host_sim/params.toml``): bit
errors in a packet's bytes and bursts of random bytes between packets. A packet the pty cannot take (its buffer full:
nobody reads) is lost and counted, never blocks the world.

:func:`encode_position` builds one packet (the byte layout of ``firmware/beacon_serial.py``'s docstring); tests use
it to build streams.

Attach one to a world with :func:`attach_serial_beacon`, which returns the configuration whose
``localization.serial_device`` names the pty: any HAL built with it reads the fixes over the line, and the world
no longer hands them over directly (``World.read_position_fix`` returns False while a link is attached).
"""

from __future__ import annotations

import math
import os
import struct
import sys
import time
from typing import TYPE_CHECKING, Optional

import numpy as np

from ..firmware.beacon_serial import (CODE_POSITION_CM, CODE_POSITION_MM, FLAG_UNAVAILABLE, HEADER_ADDRESS,
                                      PACKET_TYPE_STREAM, SIZE_POSITION_CM, SIZE_POSITION_MM, crc16_modbus)
from ..firmware.config import Config

if TYPE_CHECKING:
    from .beacons import BeaconFix, BeaconSensor
    from .world import World

#: The serial link's seed is the world's plus this (its own stream of line faults).
SERIAL_SEED_OFFSET = 20_000
#: The longest wait for a written packet to reach the pty's other side [s] (then counted as ``late``).
HANDOVER_TIMEOUT_S = 0.5
#: The address the simulated mobile beacon (the pair's) reports.
BEACON_ADDRESS = 7


def encode_position(timestamp_ms: int, x_m: float, y_m: float, z_m: float = 0.0,
                    heading_rad: Optional[float] = None, *, flags: int = 0, address: int = BEACON_ADDRESS,
                    code: int = CODE_POSITION_MM) -> bytes:
    """One position packet of the beacon system's stream.

    Parameters
    ----------
    timestamp_ms : int
        The beacon system's clock [ms], modulo 2**32.
    x_m, y_m, z_m : float
        Position [m]: rounded to mm (code 0x0011) or cm (code 0x0001).
    heading_rad : float or None
        Heading [rad], sent in tenths of a degree in [0, 3600); None sends 0.
    flags : int
        The flags byte (bit 0: coordinates unavailable).
    address : int
        The mobile beacon's address.
    code : int
        ``CODE_POSITION_MM`` (0x0011) or ``CODE_POSITION_CM`` (0x0001).

    Returns
    -------
    bytes
        The packet, CRC-16/MODBUS last, low byte first.
    """
    tenths = 0 if heading_rad is None else int(round(math.degrees(heading_rad) * 10.0)) % 3600
    ts = int(timestamp_ms) & 0xFFFFFFFF
    if code == CODE_POSITION_MM:
        body = struct.pack("<BBHBIiiiBBHH", HEADER_ADDRESS, PACKET_TYPE_STREAM, code, SIZE_POSITION_MM, ts,
                           int(round(x_m * 1000.0)), int(round(y_m * 1000.0)), int(round(z_m * 1000.0)),
                           flags & 0xFF, address & 0xFF, tenths, 0)
    elif code == CODE_POSITION_CM:
        body = struct.pack("<BBHBIhhhBBHH", HEADER_ADDRESS, PACKET_TYPE_STREAM, code, SIZE_POSITION_CM, ts,
                           int(round(x_m * 100.0)), int(round(y_m * 100.0)), int(round(z_m * 100.0)),
                           flags & 0xFF, address & 0xFF, tenths, 0)
    else:
        raise ValueError(f"data code {code:#06x}: only 0x0011 and 0x0001 are position packets")
    return body + struct.pack("<H", crc16_modbus(body))


def open_pty() -> tuple[int, int, str]:
    """A pseudo-terminal: (master fd, slave fd, slave path). The master is non-blocking (a full buffer drops).

    The slave fd is kept open by the caller for the link's life: on Linux, a pty master whose slave side nobody
    holds open reads EIO and its writes are discarded.
    """
    master, slave = os.openpty()
    os.set_blocking(master, False)
    return master, slave, os.ttyname(slave)


class SerialBeaconLink:
    """The world's beacon fixes as packets on a serial line (see the module docstring).

    Parameters
    ----------
    sensor : BeaconSensor
        The world's beacon sensor (its fixes and their arrival times).
    fd : int
        Where the bytes go: a pty master (non-blocking).
    cfg : Config
        The host configuration (``[beacons.serial_*]``).
    seed : int
        The line faults' seed.

    Attributes
    ----------
    stats : dict of str to int
        ``packets`` (written), ``corrupted`` (packets with a flipped bit), ``bursts`` (noise bursts),
        ``noise_bytes``, ``dropped`` (packets the pty could not take), ``late`` (packets not readable on
        ``sync_fd`` within :data:`HANDOVER_TIMEOUT_S`).
    """

    def __init__(self, sensor: "BeaconSensor", fd: int, cfg: Config, seed: int = 0,
                 sync_fd: Optional[int] = None) -> None:
        b = cfg.beacons
        self.sensor = sensor
        self.fd = fd
        # The pty's slave: after a write, wait until the bytes are readable there. Linux hands a pty's bytes to the
        # other side through its tty buffer's work queue; the wait makes sure a packet written in a cycle is
        # readable in that cycle whatever the scheduler does, so that a lockstep run repeats bit for bit (repeated
        # runs here were identical with and without it: it costs a syscall per packet).
        self.sync_fd = sync_fd
        self.p_bit = float(b.serial_byte_error_probability)
        self.p_burst = float(b.serial_noise_burst_probability)
        self.burst_max = int(b.serial_noise_burst_max_bytes)
        self.clock_offset_s = float(b.serial_clock_offset_s)
        self.rng = np.random.default_rng(seed)
        self.stats = {"packets": 0, "corrupted": 0, "bursts": 0, "noise_bytes": 0, "dropped": 0, "late": 0}
        self._count = bytearray(4)

    def _wait_readable(self, n: int) -> None:
        """Wait (at most :data:`HANDOVER_TIMEOUT_S`) until ``n`` bytes are readable on :attr:`sync_fd`."""
        import fcntl
        import termios

        fd = self.sync_fd
        assert fd is not None  # only called with a sync_fd
        deadline = time.monotonic() + HANDOVER_TIMEOUT_S
        while True:
            fcntl.ioctl(fd, termios.FIONREAD, self._count)
            if int.from_bytes(self._count, sys.byteorder) >= n:
                return
            if time.monotonic() > deadline:
                self.stats["late"] += 1
                return
            time.sleep(0)

    def packet(self, f: "BeaconFix") -> bytes:
        """The bytes of one fix (with the line's faults)."""
        ts_ms = int(round((f.t_meas_s + self.clock_offset_s) * 1000.0))
        pkt = bytearray(encode_position(ts_ms, f.x_m, f.y_m, 0.0, f.psi_rad))
        rng = self.rng
        if self.p_bit > 0.0:
            hit = rng.random(len(pkt)) < self.p_bit
            if hit.any():
                for i in np.flatnonzero(hit):
                    pkt[int(i)] ^= 1 << int(rng.integers(0, 8))
                self.stats["corrupted"] += 1
        if self.p_burst > 0.0 and float(rng.random()) < self.p_burst:
            n = int(rng.integers(1, self.burst_max + 1))
            self.stats["bursts"] += 1
            self.stats["noise_bytes"] += n
            pkt[0:0] = rng.integers(0, 256, n, dtype=np.uint8).tobytes()
        return bytes(pkt)

    def pump(self, t_s: float) -> None:
        """Write every fix that has arrived by ``t_s`` [s, the world's clock]."""
        while True:
            f = self.sensor.pop_arrived(t_s)
            if f is None:
                return
            data = self.packet(f)
            try:
                n = os.write(self.fd, data)
            except BlockingIOError:
                n = 0
            if n < len(data):
                self.stats["dropped"] += 1
            else:
                self.stats["packets"] += 1
                if self.sync_fd is not None:
                    self._wait_readable(n)


class SerialBeaconPty:
    """A pty that a :class:`SerialBeaconLink` writes into; :attr:`path` is the device the receiver opens."""

    def __init__(self) -> None:
        self.master, self.slave, self.path = open_pty()

    def close(self) -> None:
        for fd in (self.master, self.slave):
            try:
                os.close(fd)
            except OSError:
                pass


def attach_serial_beacon(world: "World", cfg: Config, seed: int = 0) -> tuple[Config, SerialBeaconPty]:
    """Route ``world``'s beacon fixes over a pty in the beacon system's protocol.

    Parameters
    ----------
    world : World
        A world with a beacon sensor (``beacons.enabled = true``).
    cfg : Config
        Its configuration.
    seed : int
        The world's seed (the line's is ``SERIAL_SEED_OFFSET + seed``).

    Returns
    -------
    (Config, SerialBeaconPty)
        ``cfg`` with ``localization.serial_device`` naming the pty's slave, for the HAL; and the pty, for the
        caller to close after the run.
    """
    if world.beacons is None:
        raise ValueError("attach_serial_beacon: the world has no beacon sensor (beacons.enabled must be true)")
    pty = SerialBeaconPty()
    world.beacon_link = SerialBeaconLink(world.beacons, pty.master, cfg, seed=SERIAL_SEED_OFFSET + seed,
                                         sync_fd=pty.slave)
    return cfg.replace({"localization": {"serial_device": pty.path}}), pty


__all__ = ["CODE_POSITION_CM", "CODE_POSITION_MM", "FLAG_UNAVAILABLE", "SerialBeaconLink", "SerialBeaconPty",
           "attach_serial_beacon", "encode_position", "open_pty"]
