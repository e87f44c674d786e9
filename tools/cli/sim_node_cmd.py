"""``mwomr sim-node``: the two simulated motor-driver nodes, with the plant behind them, as a process on a CAN bus.

It prints one JSON object per line on stdout (:mod:`mwomr.tools.runs.sim_node` says which), and stops on SIGTERM,
SIGINT, ``--duration``, or the death of ``--parent-pid``.
"""

from __future__ import annotations

import argparse
import sys

from ..errors import CliError
from ..runs.config import load_host_config
from .args import (MAX_RUN_S, add_bus_args, add_command, add_config_args, add_localization_arg, add_mode_arg,
                   add_plant_arg, add_rt_priority_arg, add_seed_arg, float_range, int_range)


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = add_command(
        sub, "sim-node", "run the simulated motor-driver nodes (and the plant) on a CAN bus",
        """The two simulated motor-driver nodes (DRV0: wheels 1-2, DRV1: wheels 3-4) with the plant behind them, as
        a process on a CAN bus: they answer the firmware's command frames with feedback and status frames as real
        drivers would, watchdog included. `mwomr hil` starts one itself; run it by hand for nodes on another machine
        or bus. Prints one JSON object per line; stops on SIGTERM, SIGINT, --duration, or the death of --parent-pid.""")
    add_bus_args(p)
    add_mode_arg(p, "1 kHz on the wall clock (lockstep: one plant period per command pair)")
    add_seed_arg(p)
    p.add_argument("--scenario", default="circle",
                   help="the robot starts at this scenario's start pose (default circle)")
    add_config_args(p)
    add_plant_arg(p)
    add_localization_arg(p)
    p.add_argument("--duration", type=float_range(0.0, MAX_RUN_S, "s", lo_open=True), metavar="S",
                   help=f"stop after S seconds of wall-clock time (at most {MAX_RUN_S:g})")
    p.add_argument("--parent-pid", type=int_range(1, 2**22), metavar="PID",
                   help="stop when process PID is no longer this process's parent (no orphan nodes)")
    add_rt_priority_arg(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ...firmware.references import SCENARIOS
    from ...hal.can.bus import BusSpec
    from ..runs.sim_node import serve_nodes

    if args.scenario not in SCENARIOS:
        raise CliError(f"--scenario {args.scenario!r}: unknown; known: {', '.join(SCENARIOS)}")
    cfg = load_host_config(args.config, args.plant, args.localization)
    from ...hal.can.secoc.endpoints import CLASSIC_WARNING, SecocSetupError, check_keys

    try:
        check_keys(cfg.can, nodes=True)
    except SecocSetupError as exc:
        raise CliError(str(exc)) from None
    # By hand (no --parent-pid), an auto channel is the shared endpoint `mwomr hil --node external` looks on too.
    spec = BusSpec.from_config(cfg, args.interface, args.channel, args.port, args.bitrate,
                               shared=args.parent_pid is None)
    if spec.interface == "virtual":
        raise CliError("--interface virtual works inside one process only; a node process needs socketcan or "
                       "udp_multicast")
    spec.check()  # no vcan, no CAN in the kernel: one line, before the warning
    if not cfg.can.secoc:  # after every input check: a bad input stays one line
        print(f"mwomr sim-node: WARNING: {CLASSIC_WARNING}", file=sys.stderr)
    return serve_nodes(cfg, spec, mode=args.mode, seed=args.seed, scenario=args.scenario, duration_s=args.duration,
                       parent_pid=args.parent_pid, rt_priority=args.rt_priority,
                       warn=lambda message: print(f"mwomr sim-node: {message}", file=sys.stderr))
