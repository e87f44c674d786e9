"""``mwomr faults``: the fault matrix on Case 2 with NTSM and CSM (see :mod:`mwomr.tools.studies.fault_matrix`)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from ..runs.config import load_host_config
from .args import add_command, add_config_args, add_plant_arg, add_seed_arg, check_out_dir, path_type


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = add_command(
        sub, "faults", "run the fault matrix (Case 2, NTSM and CSM) and write a Markdown + JSON table",
        """Inject each fault (frames lost, delayed, reordered, duplicated, corrupted, replayed or spoofed on the CAN
        bus; bus silence; a driver crash; encoder glitches and a stuck encoder; loop overruns) at each rate into
        Case 2 with NTSM and CSM, and write faults.md and faults.json: the steady-state error against the fault-free
        run, the final state (a FAULT is a safe stop and ends the run), frames accepted and rejected by reason on
        both sides, the firmware's response counters and the injected counts. A safe stop is an expected outcome
        here, so the exit status is 0 whatever the rows say, but 1 when a run raised or the loop caught an exception
        (2 for bad input). --secoc runs every bus and crash row on both protocols, classic and authenticated CAN FD
        (keys generated for the matrix in a private temporary folder), adds the secured protocol's own faults (a bad
        MAC, a stale freshness value) and prints the two side by side.""")
    add_config_args(p)
    add_plant_arg(p)
    p.add_argument("--out", type=path_type, default=Path("out/faults"), metavar="DIR",
                   help="folder for faults.md and faults.json (default out/faults)")
    p.add_argument("--json", action="store_true", help="print the rows as JSON on stdout instead of the table")
    p.add_argument("--quick", action="store_true", help="the reduced matrix for CI (short runs, one rate per kind)")
    p.add_argument("--secoc", action="store_true",
                   help="every bus row on both protocols (classic and can.secoc), side by side, with the secured "
                   "protocol's own faults")
    add_seed_arg(p, "plant and injector seed")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..runs.progress import Progress
    from ..studies.fault_matrix import (
        exceptions_in,
        markdown_table,
        matrix,
        run_matrix,
        runs_in,
        side_by_side_table,
        write_outputs,
    )

    out = check_out_dir("--out", args.out)
    cfg = load_host_config(args.config, args.plant)
    total = runs_in(matrix(args.quick, args.secoc), args.secoc)
    bar = Progress(total, "faults", enabled=not args.json, announce=f"{total} runs")
    rows = run_matrix(cfg, quick=args.quick, seed=args.seed, progress=lambda i, n, note: bar.update(i, note),
                      secoc=args.secoc)
    bar.close()
    j, md = write_outputs(rows, out, args.quick, args.secoc)
    if args.json:
        sys.stdout.write(json.dumps(rows, indent=2) + "\n")
    else:
        sys.stdout.write(side_by_side_table(rows) if args.secoc else markdown_table(rows))
        sys.stdout.write(f"\nwritten: {md} and {j}\n")
    n_exc = exceptions_in(rows)
    if n_exc:
        print(f"mwomr faults: {n_exc} exception(s) in the matrix (rows with final ERROR, or the loop's "
              "exceptions count): see faults.md", file=sys.stderr)
        return 1
    return 0
