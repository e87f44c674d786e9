"""``mwomr check``: the pre-flight wiring check, with the wheels off the ground (:mod:`mwomr.tools.runs.preflight`).

Exit status: 0 when every wheel is ok, 1 on any mismatch, 2 for a bad flag, a bad configuration or a HAL that
cannot be opened (one line on stderr).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Callable

from ...firmware.config import Config
from ...hal import BACKENDS, Hal, HalError
from ..errors import CliError
from ..runs.config import load_host_config
from ..runs.preflight import HINTS, MAX_PULSE_DUTY, CheckReport, default_hal, run_check, zero_outputs
from .args import add_command, add_config_args, add_plant_arg, add_seed_arg, check_hal, float_range, int_range


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = add_command(
        sub, "check", "pre-flight wiring check, wheels off the ground: pulse each motor, compare encoder signs",
        """Pulse each motor briefly and report whether its encoder moved, in the direction the kinematics expect,
        and no other, with the fix for each mismatch (inverted, swapped, no motion, crosstalk). The wheels must be
        off the ground. Exit status 0 when every wheel is ok, 1 on any mismatch, 2 for bad input or a HAL that
        cannot be opened.""")
    p.add_argument("--hal", default="nifpga", help=f"HAL backend: {', '.join(BACKENDS)} (default nifpga)")
    add_config_args(p)
    add_plant_arg(p)
    p.add_argument("--pulse-duty", type=float_range(0.0, MAX_PULSE_DUTY, lo_open=True), default=0.2, metavar="D",
                   help=f"duty of each pulse, 0 < D <= {MAX_PULSE_DUTY} (default 0.2)")
    p.add_argument("--pulse-ms", type=float_range(10.0, 2000.0, "ms"), default=200.0, metavar="T",
                   help="length of each pulse [ms], 10..2000 (default 200)")
    p.add_argument("--min-counts", type=int_range(1, 1_000_000), default=20, metavar="N",
                   help="a count that changes by at least N moved (default 20)")
    p.add_argument("--settle-s", type=float_range(0.0, 600.0, "s", lo_open=True), default=20.0, metavar="S",
                   help="longest wait for the wheels to stand still before each pulse [s] (default 20)")
    add_seed_arg(p, "plant seed for --hal loopback")
    p.add_argument("--zero", action="store_true",
                   help="only open the HAL, drive every output to zero, close, and exit (what the service script's "
                        "stop does after the loop, whatever happened to it)")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.set_defaults(func=run)


def _validate(args: argparse.Namespace) -> None:
    check_hal(args.hal)
    if not (math.isfinite(args.pulse_duty) and 0.0 < args.pulse_duty <= MAX_PULSE_DUTY):
        raise CliError(f"--pulse-duty {args.pulse_duty}: must be in (0, {MAX_PULSE_DUTY}]")
    if not (math.isfinite(args.pulse_ms) and 10.0 <= args.pulse_ms <= 2000.0):
        raise CliError(f"--pulse-ms {args.pulse_ms}: must be in [10, 2000] [ms]")
    if args.min_counts < 1:
        raise CliError(f"--min-counts {args.min_counts}: must be >= 1")
    if not (math.isfinite(args.settle_s) and 0.0 < args.settle_s <= 600.0):
        raise CliError(f"--settle-s {args.settle_s}: must be in (0, 600] [s]")
    if args.seed < 0:
        raise CliError(f"--seed {args.seed}: must be >= 0")


def _print_table(r: CheckReport) -> None:
    print(f"mwomr check (hal {r.hal}): +{r.pulse_duty:.2f} duty for {r.pulse_ms:g} ms per wheel; "
          f"a count moved if it changed by >= {r.min_counts}")
    if not r.idle_still:
        print(f"idle: encoders moved with zero duty {r.idle_deltas}: {HINTS['not_still']}")
    cw = max([len(w.channels or "-") for w in r.wheels] + [8])
    print(f"{'wheel':<6} {'channels':<{cw}} {'dW1':>8} {'dW2':>8} {'dW3':>8} {'dW4':>8}  verdict")
    for w in r.wheels:
        ds = " ".join(f"{d:>+8d}" for d in w.deltas)
        print(f"{w.name:<6} {w.channels or '-':<{cw}} {ds}  {w.verdict}")
    for w in r.wheels:
        if w.verdict != "ok":
            print(f"{w.name}: {w.hint}")
    for a, b in r.swapped_pairs:
        print(f"wheels {a} and {b} are swapped with each other")
    bad = sum(w.verdict != "ok" for w in r.wheels) + (0 if r.idle_still else 1)
    print("result: every wheel ok" if r.ok else f"result: {bad} mismatch{'es' if bad != 1 else ''} (exit 1)")


def run(args: argparse.Namespace, hal_factory: Callable[[Config], Hal] | None = None) -> int:
    """``mwomr check``. ``hal_factory(cfg)`` replaces :func:`default_hal` (tests inject the fake FPGA)."""
    _validate(args)
    if args.plant is not None and args.hal != "loopback":
        raise CliError(f"--plant {args.plant}: only --hal loopback runs a simulated plant")
    cfg = load_host_config(args.config, args.plant if args.hal == "loopback" else None)
    try:
        hal = hal_factory(cfg) if hal_factory is not None else default_hal(args.hal, cfg, args.seed)
        if args.zero:
            zero_outputs(hal)
            print(f"mwomr check: {hal.name} outputs zeroed", file=sys.stderr)
            return 0
        report = run_check(hal, args.pulse_duty, args.pulse_ms, args.min_counts, args.settle_s)
    except HalError as exc:
        raise CliError(str(exc)) from None
    if args.json:
        print(json.dumps(report.to_dict(), indent=2))
    else:
        _print_table(report)
    return 0 if report.ok else 1
