"""``mwomr busload``: the worst-case CAN bus load of the motor-driver protocol, computed from its DBC.

Exit status: 0 when the load is within the 60 % budget, 1 when it is over it (so a script or CI job can use the
verdict), 2 for a bad flag, value or DBC file (one line on stderr).
"""

from __future__ import annotations

import argparse
import json
import math
from typing import Callable, TypeVar

from ..errors import CliError
from .args import add_command, check_in_file

T = TypeVar("T")


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = add_command(
        sub, "busload", "worst-case CAN bus load of the motor-driver protocol (from the DBC, with bit stuffing)",
        """Worst-case load of the DBC's frames at the loop rate, with bit stuffing at its worst (Davis et al. 2007
        frame lengths), per frame and in total, against the 60 % budget. Exit status 0 within the budget, 1 over it,
        2 for a bad flag, value or DBC file.""")
    # Values are taken as strings and checked in run(), so that a bad one is a one-line CliError.
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    p.add_argument("--rate-hz", metavar="N", default=None,
                   help="loop rate [Hz] of the per-cycle frames (default 1000)")
    p.add_argument("--bitrate", metavar="N", default=None,
                   help="bus bit rate [bit/s], at most 1000000 (default: the DBC's Baudrate, else 1000000)")
    p.add_argument("--dbc", metavar="FILE", default=None, help="DBC file (default: the shipped mwomr.dbc)")
    p.add_argument("--fd", action="store_true",
                   help="also the load of the authenticated CAN FD layout (hal/can/secoc/, mwomr_fd.dbc) at the same "
                   "rate, against the same 60 %% budget: what the CAN HAL and the nodes speak with can.secoc = true")
    p.set_defaults(func=run)



def _max_rate_hz() -> float:
    """The fastest loop rate the firmware's schema allows: 1 / ``loop.period_s``'s lower bound [Hz]."""
    from ...firmware.config import FIRMWARE_SCHEMA, load_schema

    period = next(p for p in load_schema(FIRMWARE_SCHEMA) if p.name == "loop.period_s")
    if period.ge is None:  # the schema declares it (firmware/params.toml); a schema without it is a broken build
        raise RuntimeError("firmware/params.toml: loop.period_s declares no lower bound (ge)")
    return 1.0 / float(period.ge)


MAX_RATE_HZ = _max_rate_hz()  # [Hz] 10 kHz today


def _parsed(text: str, convert: Callable[[str], T], message: str) -> T:
    """``convert(text)``, or a CliError saying ``message`` when it is not a number of that kind."""
    try:
        return convert(text)
    except ValueError:
        raise CliError(message) from None


def _rate(text: str | None) -> float:
    from ..bus.busload import DEFAULT_RATE_HZ

    if text is None:
        return DEFAULT_RATE_HZ
    value = _parsed(text, float, f"--rate-hz = {text!r}: must be a number > 0 [Hz]")
    if not math.isfinite(value) or value <= 0:
        raise CliError(f"--rate-hz = {text!r}: must be a finite number > 0 [Hz]")
    if value > MAX_RATE_HZ:
        raise CliError(f"--rate-hz = {text!r}: at most {MAX_RATE_HZ:g} Hz, the fastest loop.period_s allows "
                       "(1 / its lower bound)")
    return value


def _bitrate(text: str | None) -> int | None:
    from ..bus.busload import MAX_CLASSIC_BITRATE

    if text is None:
        return None
    value = _parsed(text, int, f"--bitrate = {text!r}: must be an integer [bit/s]")
    if not 1 <= value <= MAX_CLASSIC_BITRATE:
        raise CliError(f"--bitrate = {text!r}: must be in 1..{MAX_CLASSIC_BITRATE} [bit/s] (classic CAN)")
    return value


def run(args: argparse.Namespace) -> int:
    from ..bus.busload import DEFAULT_DBC, BusLoadError, compute_busload, format_table
    from ..runs.config import require_module

    require_module("cantools", "reading the DBC")
    rate_hz = _rate(args.rate_hz)
    bitrate = _bitrate(args.bitrate)
    dbc = check_in_file("--dbc", args.dbc) if args.dbc is not None else DEFAULT_DBC
    try:
        load = compute_busload(dbc, rate_hz=rate_hz, bitrate=bitrate)
        fd = None
        if args.fd:
            from ..bus.fd_load import FD_DBC, compute_fd_busload

            fd = compute_fd_busload(FD_DBC, rate_hz)
    except BusLoadError as exc:
        raise CliError(str(exc)) from None
    if args.json:
        out = load.as_dict()
        if fd is not None:
            out["fd"] = fd.as_dict()
        print(json.dumps(out, indent=2))
    else:
        print(format_table(load))
        if fd is not None:
            from ..bus.fd_load import format_fd_table

            print("\nAuthenticated CAN FD layout (hal/can/secoc/: what the CAN HAL and the nodes speak with "
                  "can.secoc = true):")
            print(format_fd_table(fd))
    return 0 if load.within_limit and (fd is None or fd.within_limit) else 1
