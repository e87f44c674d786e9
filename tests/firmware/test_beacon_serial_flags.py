"""The flags the beacon receiver hands the kernel, captured at the call rather than read back from a line.

A pseudo-terminal keeps no hardware ``cflag`` bits and has no modem lines, so reading its attributes back cannot
tell whether the receiver asked for ``CLOCAL`` (ignore the modem lines) or opened with ``O_NONBLOCK`` (so that
``open()`` does not wait for carrier on a real UART). These tests capture the arguments of ``os.open`` and
``termios.tcsetattr`` (the real calls still run, on a pty) and assert the exact sets (mutation testing, issue 25:
tools/mutation/beacon_serial.toml)."""

from __future__ import annotations

import os
from typing import Any

import pytest

from mwomr.firmware import beacon_serial
from mwomr.firmware.beacon_serial import SerialBeaconReceiver
from mwomr.host_sim.serial_beacon import SerialBeaconPty

termios = pytest.importorskip("termios")


@pytest.fixture
def captured(monkeypatch: pytest.MonkeyPatch) -> Any:
    """Open a receiver on a fresh pty with ``os.open`` and ``termios.tcsetattr`` wrapped; yield what they got:
    ``opens`` [(path, flags)], ``sets`` [(when, attrs)], ``before`` (the attributes the line had), the receiver."""
    line = SerialBeaconPty()
    got: dict[str, Any] = {"opens": [], "sets": []}
    fd = os.open(line.path, os.O_RDWR | os.O_NOCTTY)
    try:
        got["before"] = termios.tcgetattr(fd)
    finally:
        os.close(fd)
    real_open, real_set = os.open, termios.tcsetattr

    def spy_open(path: Any, flags: int, *rest: Any, **kw: Any) -> int:
        got["opens"].append((path, flags))
        return real_open(path, flags, *rest, **kw)

    def spy_set(fd: int, when: int, attrs: list[Any]) -> None:
        got["sets"].append((when, [list(a) if isinstance(a, list) else a for a in attrs]))
        real_set(fd, when, attrs)

    monkeypatch.setattr(beacon_serial.os, "open", spy_open)
    monkeypatch.setattr(termios, "tcsetattr", spy_set)
    rx = SerialBeaconReceiver(line.path, 500000, latency_s=0.15)
    rx.open()
    monkeypatch.undo()
    got["rx"] = rx
    try:
        yield got
    finally:
        rx.close()
        line.close()


def test_the_device_opens_read_write_without_becoming_the_controlling_tty_and_without_waiting(captured):
    """Exactly O_RDWR | O_NOCTTY | O_NONBLOCK: without O_NONBLOCK, open() on a UART whose carrier line is low
    waits for it; the receiver clears O_NONBLOCK again once CLOCAL is set (the read-back test checks that)."""
    assert [p for p, _ in captured["opens"]] == [captured["rx"].device]
    flags = captured["opens"][0][1]
    assert flags == os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK
    assert flags & os.O_NONBLOCK and flags & os.O_NOCTTY and flags & os.O_ACCMODE == os.O_RDWR


def test_the_control_flags_asked_for_are_8n1_with_the_receiver_on_and_the_modem_lines_ignored(captured):
    """The cflag passed to tcsetattr, bit for bit: the line's own bits with the size, parity, two-stop-bit and
    RTS/CTS bits cleared, then CS8, CREAD and CLOCAL set. Nothing else changes, and each of the three is there."""
    T = termios
    assert len(captured["sets"]) == 1
    when, attrs = captured["sets"][0]
    assert when == T.TCSANOW
    before = captured["before"][2]
    cleared = T.CSIZE | T.PARENB | T.CSTOPB | getattr(T, "CRTSCTS", 0)
    want = (before & ~cleared) | T.CS8 | T.CREAD | T.CLOCAL
    cflag = attrs[2]
    assert cflag == want, f"cflag {cflag:#o}, want {want:#o}"
    assert cflag & T.CLOCAL and cflag & T.CREAD and cflag & T.CSIZE == T.CS8
    assert cflag >= 0  # a flag word, not a negative number the kernel would take as every bit set


def test_the_speed_and_the_other_flag_words_asked_for_are_exact(captured):
    """The same call's other entries: the input, output and local words of the line with the receiver's bits
    cleared (and nothing else), both speeds the rate's constant, and polling reads (VMIN = VTIME = 0)."""
    T = termios
    _, attrs = captured["sets"][0]
    b = captured["before"]
    i_clr = (T.IGNBRK | T.BRKINT | T.PARMRK | T.ISTRIP | T.INLCR | T.IGNCR | T.ICRNL | T.IXON | T.IXOFF | T.IXANY
             | T.INPCK)
    l_clr = T.ECHO | T.ECHONL | T.ICANON | T.ISIG | T.IEXTEN
    assert attrs[0] == b[0] & ~i_clr
    assert attrs[1] == b[1] & ~T.OPOST
    assert attrs[3] == b[3] & ~l_clr
    assert attrs[4] == attrs[5] == T.B500000
    assert attrs[6][T.VMIN] == 0 and attrs[6][T.VTIME] == 0
