"""``mwomr attack``: the attack matrix of the authenticated bus (:mod:`mwomr.tools.studies.attack_matrix`)."""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

from ..runs.config import load_host_config
from .args import add_command, add_config_args, add_plant_arg


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = add_command(
        sub, "attack", "the bus attack matrix (SecOC on, and off for contrast) as a table",
        """An attacker on the bus who sniffs every frame but holds no key (random frames, forged ENABLE with the
        counter ahead, spoofed feedback, forged status, forged fault-clear, replay, a bounded flood) against short
        lockstep runs of Case 2 with NTSM, in one process on a virtual bus, with can.secoc on and off. Prints the
        frames forged and accepted by the firmware and each node, the rejections by reason and the final state. Exit
        status 0 when SecOC accepted no forged frame, 1 otherwise, 2 for bad input.""")
    add_config_args(p)
    add_plant_arg(p)
    p.add_argument("--secoc-only", action="store_true", help="skip the contrast rows with can.secoc = false")
    p.add_argument("--json", action="store_true", help="print the rows as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..studies.attack_matrix import format_table, run_matrix

    cfg = load_host_config(args.config, args.plant)
    with tempfile.TemporaryDirectory(prefix="mwomr-attack-") as d:
        rows = run_matrix(cfg, Path(d), (True,) if args.secoc_only else (True, False))
    if args.json:
        print(json.dumps(rows, indent=2))
    else:
        print(format_table(rows), end="")
    bad = [r for r in rows if r["secoc"] and any(r["forged_accepted"].values())]
    return 1 if bad else 0
