"""``mwomr identify``: open-loop excitation through a HAL, eq. 9's J0, b0 and a disturbance bound fitted in the
firmware's command units (volts), printed as a TOML fragment of overrides with the fit quality
(:mod:`mwomr.tools.runs.identify`)."""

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
from ..runs.identify import (DEFAULT_DUTY, DEFAULT_HOLD_S, DEFAULT_MAX_TRAVEL_M, MAX_DUTY, IdentifyAborted,
                             identify, make_hal_for)
from .args import add_command, add_config_args, add_plant_arg, add_seed_arg, check_hal, check_out_file, path_type


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = add_command(
        sub, "identify", "excite the wheels open loop and fit eq. 9's J0, b0 and a disturbance bound in volts",
        """Play an open-loop excitation (steps forward and back, sideways, turning, diagonals, each followed by a
        pause) through the HAL, record the encoders, and fit eq. 9, J0 theta_ddot + b0 theta_dot + d = v, with v =
        duty * drive.supply_voltage_V [V]. Prints a TOML fragment of [robot] overrides for --config and the fit
        quality. On the floor the excitation is sized to stay inside the travel envelope --max-travel-m (default 0.3
        m): a 40 ms probe pulse measures the wheels' acceleration and the doublets' pulses are chosen so that their
        excursion bound is 40 % of the envelope; it stops at once (zero duty) in the period the dead-reckoned
        position leaves the envelope, or a wheel passes the speed limit. Measured at the defaults (seeds 0-2): the
        robot went at most 131 mm from its start on the ideal plant and 53 mm on the MuJoCo world (true pose), and
        ends within a few centimetres of it; the summary prints the distance of each run. --lifted: the wheels are
        off the ground.""")
    p.add_argument("--hal", default="loopback", help=f"HAL backend: {', '.join(BACKENDS)} (default loopback)")
    add_config_args(p)
    add_plant_arg(p)
    p.add_argument("--lifted", action="store_true",
                   help="the wheels are off the ground (loopback: the simulated robot is lifted); no travel limit")
    p.add_argument("--duty", type=float, default=DEFAULT_DUTY, metavar="D",
                   help=f"duty of the excitation's steps, 0 < D <= {MAX_DUTY} (default {DEFAULT_DUTY})")
    p.add_argument("--hold", type=float, default=DEFAULT_HOLD_S, metavar="S",
                   help=f"length of each step [s], 0.05..5 (default {DEFAULT_HOLD_S})")
    p.add_argument("--max-travel-m", "--max-travel", dest="max_travel", type=float, default=DEFAULT_MAX_TRAVEL_M,
                   metavar="M",
                   help=f"the travel envelope on the floor: the excitation is sized to stay inside this distance "
                        f"from the start, and stopped (zero duty) beyond it, dead-reckoned [m] (default "
                        f"{DEFAULT_MAX_TRAVEL_M}; --max-travel is the old name)")
    p.add_argument("--filter-hz", type=float, default=10.0, metavar="HZ",
                   help="corner of the fit's state-variable filter [Hz], 1..100 (default 10)")
    add_seed_arg(p, "plant seed for --hal loopback")
    p.add_argument("--out", type=path_type, metavar="FILE.toml", help="also write the TOML fragment to this file")
    p.add_argument("--json", action="store_true", help="print the result as JSON instead")
    p.set_defaults(func=run)


def _validate(args: argparse.Namespace) -> None:
    check_hal(args.hal)
    if args.out is not None:
        check_out_file("--out", args.out)
    if not (math.isfinite(args.duty) and 0.0 < args.duty <= MAX_DUTY):
        raise CliError(f"--duty {args.duty}: must be in (0, {MAX_DUTY}]")
    if not (math.isfinite(args.hold) and 0.05 <= args.hold <= 5.0):
        raise CliError(f"--hold {args.hold}: must be in [0.05, 5] [s]")
    if not (math.isfinite(args.max_travel) and 0.0 < args.max_travel <= 10.0):
        raise CliError(f"--max-travel-m {args.max_travel}: must be in (0, 10] [m]")
    if not (math.isfinite(args.filter_hz) and 1.0 <= args.filter_hz <= 100.0):
        raise CliError(f"--filter-hz {args.filter_hz}: must be in [1, 100] [Hz]")
    if args.seed < 0:
        raise CliError(f"--seed {args.seed}: must be >= 0")
    if args.hal != "loopback" and args.plant is not None:
        raise CliError(f"--plant {args.plant}: only --hal loopback runs a simulated plant")


def run(args: argparse.Namespace, hal_factory: Callable[[Config], Hal] | None = None) -> int:
    """``mwomr identify``. ``hal_factory(cfg)`` replaces the registry's HAL (tests inject the fake FPGA)."""
    _validate(args)
    cfg = load_host_config(args.config, args.plant if args.hal == "loopback" else None)
    try:
        hal = hal_factory(cfg) if hal_factory is not None else make_hal_for(args.hal, cfg, args.seed, args.lifted)
        res = identify(hal, lifted=args.lifted, duty=args.duty, hold_s=args.hold, max_travel_m=args.max_travel,
                       filter_hz=args.filter_hz)
    except (HalError, IdentifyAborted) as exc:
        raise CliError(str(exc)) from None
    fragment = res.toml_fragment()
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(fragment)
    if args.json:
        print(json.dumps(res.to_dict(), indent=2))
        return 0
    f = res.fit
    where = "lifted" if res.lifted else "on the floor"
    plant = f", plant {cfg.plant.model}" if args.hal == "loopback" else ""
    truth = ("" if res.true_max_travel_m is None else
             f" ({1e3 * res.true_max_travel_m:.0f} mm true)")
    envelope = "" if res.lifted else (f", pulses {1e3 * res.hold_s:.0f} ms for the {res.envelope_m:g} m envelope "
                                      f"(probe: {res.probe_accel_rad_s2:.0f} rad/s^2)")
    print(f"mwomr identify (hal {res.hal}{plant}, {where}): {res.periods} periods at duty {res.duty:g} "
          f"({res.duty * res.supply_V:g} V){envelope}, fastest wheel {res.max_speed_rad_s:.1f} rad/s, farthest "
          f"{1e3 * res.max_travel_m:.0f} mm from the start, dead-reckoned{truth}", file=sys.stderr)
    if not res.started_still:
        print("note: the wheels were still turning with zero duty when the excitation began; that motion is part "
              "of the residual d", file=sys.stderr)
    print(f"fit: R^2 = {f.r_squared:.4f}, residual RMS {f.residual_rms:.3g} V, max {f.residual_max:.3g} V, "
          f"condition {f.condition:.3g}, {f.samples} samples; per wheel J0 "
          + ", ".join(f"{j:.4g}" for j in f.J0_per_wheel) + "; b0 " + ", ".join(f"{b:.4g}" for b in f.b0_per_wheel),
          file=sys.stderr)
    sys.stdout.write(fragment)
    if args.out is not None:
        print(f"wrote {args.out}", file=sys.stderr)
    return 0
