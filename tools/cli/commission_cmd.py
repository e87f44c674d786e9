"""``mwomr commission``: identify -> limits -> gains -> verify, and write ``robot.toml`` with its evidence
(:mod:`mwomr.tools.commission`; docs/commissioning.md)."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Callable

from ...hal import BACKENDS
from ..errors import CliError
from .args import (add_command, add_config_args, add_plant_arg, add_seed_arg, check_hal, check_out_file, float_range,
                   path_type)

if TYPE_CHECKING:
    from ...firmware.config import Config
    from ...hal import Hal


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    from ..commission.design import DRIVE_MARGIN, ERROR_SCALE_M, FEEDBACK_SHARE, SWITCHING_MARGIN
    from ..commission.steps import ORDER

    p = add_command(
        sub, "commission", "identify the drive, derive its limits, design the gains, verify; write robot.toml",
        """Commission a robot before its first path, on any HAL: identify eq. 9 open loop inside the travel
        envelope, derive the drive's limits (top wheel speed, voltage headroom, largest acceleration), design the
        switching gain above the identified d_bar with a stated margin and the bandwidth within the voltage budget
        (NTSM, CSM and ntsm-smooth alike), verify the design in closed loop in the simulated world, and write --out
        robot.toml (configuration overrides for --config) with robot.evidence.json beside it. --steps runs some
        steps alone; the others' values then come from --config (docs/commissioning.md).""")
    p.add_argument("--hal", default="loopback", help=f"HAL backend: {', '.join(BACKENDS)} (default loopback)")
    add_config_args(p)
    add_plant_arg(p)
    add_seed_arg(p, "plant seed for --hal loopback")
    p.add_argument("--steps", default=",".join(ORDER), metavar="A,B",
                   help=f"the steps to run, in this order whatever the order given: {', '.join(ORDER)} "
                        "(default all)")
    p.add_argument("--odometry-travel-m", type=float, default=1.0, metavar="M",
                   help="the odometry step's travel envelope [m], 0.2..10 (default 1.0): its legs are 0.8 of it, "
                        "and it stops at once beyond it")
    p.add_argument("--odometry-method", choices=("beacons", "hand"), default="beacons",
                   help="the odometry step's references: the beacon system's fixes (default), or end poses "
                        "measured by hand, asked for at the terminal on a robot (docs/odometry.md; for a "
                        "non-interactive session record and fit with python -m mwomr.tools.commission.odometry)")
    p.add_argument("--out", type=path_type, default=Path("robot.toml"), metavar="FILE.toml",
                   help="write the overrides here and the evidence beside it (FILE.evidence.json); default "
                        "robot.toml")
    p.add_argument("--force", action="store_true", help="overwrite --out (and its evidence) if it exists")
    p.add_argument("--max-travel-m", type=float_range(0.0, 10.0, "m", lo_open=True), default=0.3, metavar="M",
                   help="identify's travel envelope on the floor [m] (default 0.3)")
    p.add_argument("--switching-margin", type=float_range(0.0, 10.0), default=SWITCHING_MARGIN, metavar="M",
                   help=f"the switching covers (1 + M) x the identified d_bar (default {SWITCHING_MARGIN})")
    p.add_argument("--drive-margin", type=float_range(0.0, 0.5), default=DRIVE_MARGIN, metavar="F",
                   help=f"share of the supply kept back for sag and the PWM's ends (default {DRIVE_MARGIN})")
    p.add_argument("--feedback-share", type=float_range(0.01, 0.9), default=FEEDBACK_SHARE, metavar="F",
                   help=f"this share of the drive's voltage is the feedback's budget, which sets the bandwidth "
                        f"(default {FEEDBACK_SHARE})")
    p.add_argument("--error-scale-m", type=float_range(1e-5, 1.0, "m"), default=ERROR_SCALE_M, metavar="M",
                   help=f"the error at which the feedback uses its whole voltage budget [m] (default "
                        f"{ERROR_SCALE_M})")
    p.add_argument("--infeasible", choices=("refuse", "time_scale"), default=None,
                   help="write the choice for paths beyond the commissioned limits into robot.toml "
                        "([preflight] infeasible): refuse them before the run, or slow them to fit; default not "
                        "written (the configuration's, refuse)")
    p.add_argument("--verify-laws", default="ntsm,csm,ntsm-smooth", metavar="A,B",
                   help="the laws verify runs on each case (default ntsm,csm,ntsm-smooth)")
    p.add_argument("--verify-duration", type=float_range(0.0, 3600.0, "s", lo_open=True), default=None,
                   metavar="S", help="length of each verify run [s] (default the scenario's; its last half is the "
                                     "steady state)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace, hal_factory: Callable[[Config], Hal] | None = None) -> int:
    """``mwomr commission``. ``hal_factory(cfg)`` replaces the registry's HAL for the identification (tests inject
    the fake FPGA, as for ``mwomr identify``)."""
    from ...firmware.laws import LAWS
    from ..commission.pipeline import commission, evidence_path, parse_steps
    from ..commission.steps import CommissionError
    from ...firmware.config import read_overrides
    from ..runs.config import load_host_config
    from ..runs.progress import Progress

    check_hal(args.hal)
    if not (math.isfinite(args.odometry_travel_m) and 0.2 <= args.odometry_travel_m <= 10.0):
        raise CliError(f"--odometry-travel-m {args.odometry_travel_m}: must be in [0.2, 10] [m]")
    try:
        steps = parse_steps(args.steps)
    except ValueError as exc:
        raise CliError(f"--steps {args.steps}: {exc}") from None
    laws = [s.strip().lower() for s in args.verify_laws.split(",") if s.strip()]
    bad = [w for w in laws if w not in LAWS]
    if bad or not laws:
        raise CliError(f"--verify-laws {args.verify_laws}: known laws are {', '.join(LAWS)}")
    if args.hal != "loopback" and args.plant is not None:
        raise CliError(f"--plant {args.plant}: only --hal loopback runs a simulated plant")
    out = check_out_file("--out", args.out)
    side = evidence_path(out)
    if not args.force:
        for f in (out, side):
            if f.exists():
                raise CliError(f"--out {args.out}: {f} exists; give --force to overwrite it")
    cfg = load_host_config(args.config, args.plant if args.hal == "loopback" else None)
    base = read_overrides(args.config) if args.config is not None else None
    bar = Progress(len(steps), "commission", unit="step")
    done = {"n": 0}

    def progress(text: str) -> None:
        name = text.split(":", 1)[0]
        if name in steps:
            done["n"] = steps.index(name)
        bar.update(done["n"], text)

    options = {"max_travel_m": args.max_travel_m, "switching_margin": args.switching_margin,
               "drive_margin": args.drive_margin, "feedback_share": args.feedback_share,
               "error_scale_m": args.error_scale_m, "verify_laws": laws,
               "verify_duration_s": args.verify_duration, "odometry_method": args.odometry_method,
               "odometry_travel_m": args.odometry_travel_m, "infeasible": args.infeasible}
    try:
        res = commission(cfg, hal=args.hal, plant=str(cfg.plant.model) if args.hal == "loopback" else None,
                         seed=args.seed, out=out, steps=steps, progress=progress, options=options,
                         base_overrides=base, hal_factory=hal_factory)
    except CommissionError as exc:
        bar.close()
        raise CliError(str(exc)) from None
    bar.update(len(steps))
    bar.close()
    print("\n".join(res.summary))
    print(f"wrote {out} and {side}", file=sys.stderr)
    return 0
