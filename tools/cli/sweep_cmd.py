"""``mwomr sweep``: Monte Carlo over seeds, parameter mismatch, disturbance bound and initial offset for each
controller, on the batch simulator; distributions (box plots, tables of p50/p95/max) and the lambda-p/q trade-off.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from ..errors import CliError
from ..runs.config import load_host_config, require_module
from .args import (MIN_PLOT_CYCLES, add_command, add_config_args, add_controller_arg, add_duration_arg, add_plant_arg,
                   add_seed_arg, check_duration, check_out_dir, int_range, parse_controllers, path_type)

_CASES = {"lateral": ("lateral",), "circle": ("circle",), "both": ("lateral", "circle")}
#: Declared upper bounds of a sweep's size: draws per case on the batch simulator (1,000 take about 40 s here)
#: and on the faithful world (one scalar run per draw and controller, about 1.5 s each), and draws per point of
#: the trade-off grid (5 lambdas x 4 p/q x 2 laws per draw).
MAX_RUNS_BATCH = 100_000
MAX_RUNS_WORLD = 2_000
MAX_TRADEOFF_RUNS = 10_000
MAX_WORKERS = 1024


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = add_command(
        sub, "sweep", "Monte Carlo robustness sweep of NTSM, CSM and ntsm-smooth (batch simulator)",
        """Draw plants (seed, inertia, friction, drive gain, disturbance bound, start offset) and run each draw with
        every controller, paired, on the batch simulator (the ideal plant, vectorised; or scalar runs in the
        faithful world with --plant mujoco), plus a lambda x p/q grid; write sweep.md (the distributions as
        p50/p95/max, the paper's claims judged across the draws), sweep.json and the box and trade-off plots.
        --scheduler runs the chunks on a Dask cluster with the same numbers.""")
    add_config_args(p)
    add_plant_arg(p)
    p.add_argument("--runs", type=int_range(1, MAX_RUNS_BATCH), default=200, metavar="N",
                   help=f"plant draws per case; each draw runs with every controller (default 200; at most "
                        f"{MAX_RUNS_BATCH}, {MAX_RUNS_WORLD} with --plant mujoco)")
    p.add_argument("--case", choices=sorted(_CASES), default="both", help="lateral (Case 1), circle (Case 2) or both")
    # The batch simulator's laws (host_sim/batch/laws.py BATCH_LAWS, checked in run(): importing it needs numpy).
    add_controller_arg(p, "ntsm,csm,ntsm-smooth", ["ntsm", "csm", "ntsm-smooth"])
    add_seed_arg(p, "seed of the draws")
    p.add_argument("--out", type=path_type, default=Path("out/sweep"), metavar="DIR",
                   help="output folder (default out/sweep)")
    p.add_argument("--json", action="store_true", help="print the summary (tables, claims, trade-off) as JSON")
    p.add_argument("--scheduler", metavar="tcp://HOST:PORT",
                   help="run the chunks on an existing Dask distributed cluster (needs mwomr[cluster])")
    p.add_argument("--workers", type=int_range(1, MAX_WORKERS), default=None,
                   help="local worker processes without --scheduler (default: the machine's cores)")
    p.add_argument("--tradeoff-runs", type=int_range(0, MAX_TRADEOFF_RUNS), default=8, metavar="N",
                   help="draws per point of the lambda x p/q grid (default 8; 0 skips the trade-off)")
    add_duration_arg(p, "run time [s]; default each scenario's own")
    p.add_argument("--exact", action="store_true",
                   help="transcendentals through Python's math: bit-identical to the scalar loop, ~10x slower")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    p.set_defaults(func=run)


def _check_scheduler(address: str) -> str:
    if not address.startswith("tcp://") or ":" not in address[len("tcp://"):]:
        raise CliError(f"--scheduler {address!r}: expected tcp://HOST:PORT")
    return address


def run(args: argparse.Namespace) -> int:
    from ...host_sim.batch.laws import BATCH_LAWS
    from ..runs.progress import Progress
    from ..studies.sweep import SweepSpec, markdown, run_sweep, write_outputs

    workers = args.workers if args.workers is not None else (os.cpu_count() or 1)
    scheduler = _check_scheduler(args.scheduler) if args.scheduler else None
    if scheduler is not None:
        require_module("distributed", "--scheduler")
    controllers = tuple(parse_controllers(args.controller, list(BATCH_LAWS)))
    out = check_out_dir("--out", args.out)
    cfg = load_host_config(args.config, args.plant)
    plant = str(cfg.plant.model)
    if plant != "ideal" and args.exact:
        raise CliError(f"--exact: the batch simulator's mode; plant {plant!r} runs scalar runs, which are exact")
    if plant != "ideal" and args.runs > MAX_RUNS_WORLD:
        raise CliError(f"--runs {args.runs}: at most {MAX_RUNS_WORLD} on plant {plant!r} (a scalar run per draw and "
                       "controller)")
    # Every run needs a last half to take its steady state from, so a sweep's runs are held to the figures' floor.
    check_duration("--duration", args.duration, float(cfg.loop.period_s), min_cycles=MIN_PLOT_CYCLES,
                   why=" (each run's steady state is its last half)")
    if not args.no_plots:
        require_module("matplotlib", "the figures (or --no-plots)")
    spec = SweepSpec(runs=args.runs, cases=_CASES[args.case], controllers=controllers, seed=args.seed,
                     tradeoff_runs=args.tradeoff_runs, duration_s=args.duration, exact=args.exact, plant=plant)
    bar = Progress(1, "sweep", enabled=not args.json, unit="robot-step",
                   announce=f"{args.runs} draws per case x {len(controllers)} controllers")

    def progress(done: int, total: int) -> None:
        bar.total = max(1, total)
        bar.update(done)

    try:
        summary, wall = run_sweep(cfg, spec, workers=workers, scheduler=scheduler, progress=progress)
    except RuntimeError as exc:
        raise CliError(str(exc)) from None
    finally:
        bar.close()
    paths = write_outputs(summary, out, wall, plots=not args.no_plots)
    if args.json:
        doc = {k: v for k, v in summary.items() if k != "cases"}
        doc["cases"] = {c: {"table": b["table"]} for c, b in summary["cases"].items()}
        doc["wall_s"] = wall
        print(json.dumps(doc, indent=2))
    else:
        print(markdown(summary, wall))
    print(f"wrote {', '.join(str(p) for p in paths.values())} ({wall:.1f} s)", file=sys.stderr)
    return 0
