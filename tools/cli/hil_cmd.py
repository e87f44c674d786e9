"""``mwomr hil``: host-in-the-loop over a CAN bus. Starts the driver-node process, runs the firmware against it,
stops both, and writes what ``mwomr run`` writes (telemetry.csv, metrics.json, plots) plus frames.log."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any, Mapping

from ...firmware.laws import LAWS
from ...firmware.references import SCENARIOS
from ..errors import CliError
from ..runs.config import load_host_config, require_module
from ..runs.feasibility import add_infeasible_arg, preflight_for_command
from .args import (add_bus_args, add_command, add_config_args, add_controller_arg, add_duration_arg,
                   add_localization_arg, add_mcap_arg, add_mode_arg, add_output_args, add_plant_arg, add_seed_arg,
                   check_duration, check_out_dir, parse_controllers, plot_runs, print_metrics_json,
                   recording_interruptions, run_guarded, runs_exit, write_mcaps)

if TYPE_CHECKING:
    from ...firmware.config import Config
    from ..runs.runner import RunResult


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = add_command(
        sub, "hil", "host-in-the-loop: firmware and simulated driver nodes over a CAN bus",
        """Run the firmware against the simulated motor-driver nodes over a real CAN bus: it starts `mwomr sim-node`
        as a second process (or uses nodes already on the bus), runs the scenario through the CAN HAL, stops both,
        and writes what `mwomr run` writes plus frames.log (every frame, candump -L format) and the bus figures
        (fresh feedback, round trip). socketcan (vcan0) where the kernel has CAN, udp_multicast with hop limit 0
        elsewhere. Exit status 0 when every run ended STOPPED, 3 when one ended in FAULT (one line naming the
        reason), 4 when a real-time run ended DEGRADED (fresh feedback in fewer than safety.min_fresh_fraction of
        its cycles; one line giving the share), 2 for bad input, 128+N stopped by signal N (SIGINT, SIGTERM, SIGHUP;
        metrics.json still written).""")
    add_mode_arg(p, "the firmware at 1 kHz on the wall clock, the nodes too")
    p.add_argument("--scenario", required=True, choices=SCENARIOS, help="lateral (Case 1) or circle (Case 2)")
    add_controller_arg(p, "ntsm", list(LAWS))
    add_bus_args(p)
    p.add_argument("--node", choices=("spawn", "external"), default="spawn",
                   help="spawn the driver-node process (default), or use nodes already on the bus")
    add_config_args(p)
    add_plant_arg(p)
    add_localization_arg(p)
    add_seed_arg(p)
    add_duration_arg(p)
    add_infeasible_arg(p)
    add_output_args(p, "out/hil")
    add_mcap_arg(p)
    p.add_argument("--no-frame-log", action="store_true", help="do not write frames.log")
    p.add_argument("--no-stall-probe", action="store_true",
                   help="real time: do not run cyclictest beside the loop (by default it does, where installed, and "
                   "metrics.json says whether a host stall coincided with a FAULT; docs/reliability.md)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    return run_guarded(_run, args)


def _run(args: argparse.Namespace, guard: Any) -> int:
    controllers = parse_controllers(args.controller)
    out = check_out_dir("--out", args.out)
    return recording_interruptions(out, controllers[0], lambda: _preflight_and_run(args, guard, controllers, out))


def _preflight_and_run(args: argparse.Namespace, guard: Any, controllers: list[str], out: Path) -> int:
    cfg, duration = _checked_inputs(args)
    results = _run_controllers(args, guard, controllers, out, cfg, duration)
    stopped = next((r for r in results.values() if r.interrupted), None)
    if stopped is not None:  # EXIT_CODES.md: 128 + N, after the telemetry and metrics.json are on disk
        print(f"mwomr hil: interrupted by {stopped.interrupted} after {stopped.cycles} cycles; wrote {out}/",
              file=sys.stderr)
        return stopped.exit_status
    if args.mcap:
        write_mcaps(results, out)
    figures = [] if args.no_plots else plot_runs(args.scenario, results, out)
    if args.json:
        print_metrics_json(results)
        return runs_exit("mwomr hil", args.scenario, results)
    _print_summary(args, cfg, results)
    print(f"wrote {out}/ (per controller: telemetry.csv{', telemetry.mcap' if args.mcap else ''}, metrics.json,"
          " frames.log, and node.log where a node"
          f" process ran; {len(figures)} figures)", file=sys.stderr)
    return runs_exit("mwomr hil", args.scenario, results)


def _checked_inputs(args: argparse.Namespace) -> tuple[Config, float]:
    """Every check before anything starts (keys, run length, optional packages, the bus, the reference's
    feasibility), so that a bad input stays one line: the configuration and the run length [s]."""
    from ...firmware.references import make_reference
    from ...hal.can.bus import BusSpec
    from ...hal.can.secoc.endpoints import SecocSetupError, check_keys

    # The node process loads this very configuration (plant.model included): both sides step the same world.
    cfg = load_host_config(args.config, args.plant, args.localization)
    try:
        check_keys(cfg.can, nodes=args.node == "spawn")
    except SecocSetupError as exc:
        raise CliError(str(exc)) from None
    period = float(cfg.loop.period_s)
    duration = make_reference(args.scenario, cfg).duration_s if args.duration is None else args.duration
    check_duration("--duration", duration, period, not args.no_plots)
    if not args.no_plots:
        require_module("matplotlib", "the figures (or --no-plots)")
    if args.mcap:
        require_module("mcap", "telemetry as MCAP (--mcap)")
    # The bus as given, checked before anything starts (each run then derives its own auto group and port).
    BusSpec.from_config(cfg, args.interface, args.channel, args.port, args.bitrate, shared=_shared(args)).check()
    # The last check (a reference beyond the drive's limits), then the gains line: a bad input stays one line.
    cfg = preflight_for_command("hil", cfg, args.scenario, args.infeasible, args.config, announce_gains=False)
    if args.duration is None:
        duration = make_reference(args.scenario, cfg).duration_s  # a time-scaled reference runs longer
    return cfg, duration


def _shared(args: argparse.Namespace) -> bool:
    """Nodes started by hand (``--node external``): the shared auto endpoint, as `mwomr sim-node` uses."""
    return bool(args.node == "external")


def _run_controllers(args: argparse.Namespace, guard: Any, controllers: list[str], out: Path, cfg: Config,
                     duration: float) -> dict[str, RunResult]:
    """One run per controller, each on a bus and a node process of its own; the first a signal stopped ends the
    series. The classic protocol's warning once the first run's nodes answered."""
    from ...hal import HalError
    from ...hal.can.bus import BusSpec
    from ...hal.can.secoc.endpoints import CLASSIC_WARNING
    from ..runs.hil import run_hil
    from ..runs.progress import Progress

    warned: list[bool] = []

    def warn_classic() -> None:
        # Once the nodes answered and the loop is RUNNING: after every input check and every start-up error
        # (no nodes, no vcan, a bad bus), so a bad input stays one line; before the first cycle.
        if not warned:
            from ..commission.pipeline import gains_line

            warned.append(True)
            print(f"mwomr hil: {gains_line(cfg, args.config)}", file=sys.stderr)
            if not cfg.can.secoc:
                print(f"mwomr hil: WARNING: {CLASSIC_WARNING}", file=sys.stderr)

    period = float(cfg.loop.period_s)
    results: dict[str, RunResult] = {}
    # The guard (run()) takes SIGTERM and SIGHUP as Ctrl-C: zero duty, the node stopped, the outputs written.
    for name in controllers:
        # Each run gets a bus of its own (a fresh auto group/port) and a fresh node process (a fresh plant).
        spec = BusSpec.from_config(cfg, args.interface, args.channel, args.port, args.bitrate, shared=_shared(args))
        bar = Progress(int(round(duration / period)), f"hil {args.mode} {args.scenario}/{name}",
                       enabled=not args.json, unit="cycle")
        try:
            res = run_hil(cfg, args.scenario, name, mode=args.mode, spec=spec, seed=args.seed,
                          duration_s=args.duration, out_dir=out / name, config_path=args.config,
                          node=args.node, frame_log=not args.no_frame_log, guard=guard, on_running=warn_classic,
                          stall_probe=not args.no_stall_probe, progress=bar.on_cycle)
        except HalError as exc:
            if args.node == "external" and ("not ready" in str(exc) or "sync exchange" in str(exc)):
                # Nobody answered: say how the two processes meet (the same bus flags on both sides).
                raise CliError(f"{exc} Start them with `mwomr sim-node {' '.join(spec.cli_args())}`, or pass "
                               "this run the --interface, --channel and --port the nodes use") from None
            raise CliError(str(exc)) from None
        finally:
            bar.close()
        results[name] = res
        if res.interrupted:  # a signal stopped this run (its outputs are written): no further controller
            break
    return results


def _print_summary(args: argparse.Namespace, cfg: Config, results: Mapping[str, RunResult]) -> None:
    """Per run: the summary line over its bus, the bus figures (stale feedback, frames, round trip) and, in real
    time, the stall probe's line."""
    from ..runs.summary import summary_lines

    for k, r in results.items():
        m = r.metrics
        hs = m.get("hal_stats", {})
        rtt = hs.get("round_trip_us", {})
        fl = m.get("frame_log") or {}
        print(summary_lines(f"{args.scenario}/{k} over {hs.get('bus')} ({args.mode}, plant {cfg.plant.model})",
                            m)[0])
        fresh = hs.get("fresh_fraction")
        print(f"  cycles {m['cycles']}, stale {hs.get('stale_reads')} (fresh {100 * fresh:.3f} %),"
              f" frames sent {hs.get('frames_sent')}, received {hs.get('frames_received')},"
              f" rejected {hs.get('rejected')}, logged {fl.get('frames', 0)};"
              f" round trip p50 {_us(rtt.get('p50'))}, p99 {_us(rtt.get('p99'))}, max {_us(rtt.get('max'))}"
              if fresh is not None else f"  cycles {m['cycles']}")
        if m.get("stall_probe") is not None:  # real time: cyclictest's max beside the loop's, and the FAULT's cause
            from ..runs.stall_probe import summary_line

            print(summary_line(m["stall_probe"], m["stall_probe"].get("loop_max_lateness_us")))


def _us(v: float | None) -> str:
    return "n/a" if v is None else f"{v:.0f} us"
