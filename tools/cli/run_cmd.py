"""``mwomr run``: one scenario with one or more controllers; telemetry CSV, plots and metrics.json."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from ...firmware.laws import LAWS
from ...firmware.references import SCENARIOS
from ...hal import BACKENDS
from ..errors import CliError
from ..runs.config import load_host_config, require_module
from ..runs.feasibility import add_infeasible_arg, preflight_for_command
from .args import (DeprecatedAlias, add_command, add_config_args, add_controller_arg, add_duration_arg,
                   add_localization_arg, add_mcap_arg, add_mode_arg, add_output_args, add_plant_arg, add_seed_arg,
                   check_duration, check_hal, check_out_dir, parse_controllers, plot_runs, print_metrics_json,
                   recording_interruptions, run_guarded, runs_exit, write_mcaps)


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = add_command(
        sub, "run", "run one scenario in closed loop and write telemetry, plots and metrics",
        """Run one of the paper's scenarios (Case 1 lateral, Case 2 circle) in closed loop with one or more
        controllers on the simulated robot, the firmware's own loop on the loopback HAL (or another backend), and
        write per controller telemetry.csv and metrics.json, the figures of the paper's Figs. 4-9 (controllers
        overlaid), and a summary line per controller: the steady-state error against the true pose first, the
        dead-reckoned one beside it. Exit status 0 when every run ended STOPPED, 3 when one ended in FAULT (one line
        naming the reason), 4 when a real-time run ended DEGRADED (fresh feedback in fewer than
        safety.min_fresh_fraction of its cycles), 2 for bad input, 128+N stopped by signal N (SIGINT, SIGTERM,
        SIGHUP; metrics.json still written).""")
    p.add_argument("--scenario", required=True, choices=SCENARIOS, help="lateral (Case 1) or circle (Case 2)")
    add_controller_arg(p, "ntsm", list(LAWS))
    p.add_argument("--hal", default="loopback", help=f"HAL backend: {', '.join(BACKENDS)} (default loopback)")
    add_config_args(p)
    add_plant_arg(p)
    add_localization_arg(p)
    add_seed_arg(p)
    add_duration_arg(p)
    add_output_args(p, "out/run")
    add_mcap_arg(p)
    add_mode_arg(p, "on the wall clock with the [realtime.*] settings (the target's mode)")
    add_infeasible_arg(p)
    p.add_argument("--realtime", action=DeprecatedAlias, new="--mode realtime", nargs=0, dest="mode",
                   convert=lambda _v: "realtime", help=argparse.SUPPRESS)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    return run_guarded(_run, args)


def _run(args: argparse.Namespace, guard: Any) -> int:
    controllers = parse_controllers(args.controller)
    check_hal(args.hal)
    if args.hal == "can":
        # The CAN HAL talks to driver nodes on a bus, and `run` starts none: it would wait can.boot_timeout_ms for
        # nobody. `mwomr hil` starts the simulated nodes (or uses yours) and writes what `run` writes.
        raise CliError("--hal can: this command starts no driver nodes; run `mwomr hil --scenario "
                       f"{args.scenario}` (it starts them, or uses nodes already on the bus with --node external)")
    out = check_out_dir("--out", args.out)
    return recording_interruptions(out, controllers[0], lambda: _preflight_and_run(args, guard, controllers, out))


def _preflight_and_run(args: argparse.Namespace, guard: Any, controllers: list[str], out: Path) -> int:
    from ...firmware.references import make_reference
    from ..runs.progress import Progress
    from ..runs.runner import run_case
    from ..runs.summary import summary_lines

    cfg = load_host_config(args.config, args.plant, args.localization)
    period = float(cfg.loop.period_s)
    plots = not args.no_plots
    duration = make_reference(args.scenario, cfg).duration_s if args.duration is None else args.duration
    check_duration("--duration", duration, period, plots)
    if plots:
        require_module("matplotlib", "the figures (or --no-plots)")
    if args.mcap:
        require_module("mcap", "telemetry as MCAP (--mcap)")
    cfg = preflight_for_command("run", cfg, args.scenario, args.infeasible, args.config)
    if args.duration is None:
        duration = make_reference(args.scenario, cfg).duration_s  # a time-scaled reference runs longer
    results = {}
    for name in controllers:
        label = f"{args.scenario}/{name}"
        bar = Progress(int(round(duration / period)), label, enabled=not args.json, unit="cycle")
        guard.phase = "preflight"
        try:
            res = run_case(cfg, args.scenario, name, hal=args.hal, seed=args.seed, duration_s=args.duration,
                           out_dir=out / name, realtime=args.mode == "realtime", guard=guard,
                           progress=bar.on_cycle)
        finally:
            bar.close()
        results[name] = res
        if res.interrupted:  # a signal stopped this run (its outputs are written): no further controller
            if args.mcap:  # the telemetry on disk as MCAP too: a stopped run keeps every output it asked for
                write_mcaps(results, out)
            print(f"mwomr run: interrupted by {res.interrupted} after {res.cycles} cycles; wrote {out}/",
                  file=sys.stderr)
            return res.exit_status  # EXIT_CODES.md: 128 + N
    if args.mcap:
        write_mcaps(results, out)
    figures = []
    if plots:
        figures = plot_runs(args.scenario, results, out)
    if args.json:
        print_metrics_json(results)
    else:
        for k, r in results.items():
            print("\n".join(summary_lines(f"{args.scenario}/{k}", r.metrics)))
        print(f"wrote {out}/ (telemetry.csv{', telemetry.mcap' if args.mcap else ''} and metrics.json per"
              f" controller; {len(figures)} figures)",
              file=sys.stderr)
    return runs_exit("mwomr run", args.scenario, results)
