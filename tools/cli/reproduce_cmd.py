"""``mwomr reproduce``: the README's main job. Both cases of the paper with every controller on the ideal plant and
in the faithful world, seed studies and the design studies, written up as one Markdown report with figures
(:mod:`mwomr.tools.runs.reproduce`)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ...firmware.config import ConfigError
from ..errors import CliError
from ..runs.config import load_full_config, require_module, require_plant, wire_beacons
from .args import (DeprecatedAlias, add_command, add_config_args, add_localization_arg, check_out_dir, int_range,
                   path_type)

#: The most seeds the judgement takes (each is four runs per gain column and world).
MAX_SEED_COUNT = 100
#: The most worker processes for the judgement's runs.
MAX_JOBS = 16


def _default_jobs() -> int:
    import os

    return max(1, min(2, os.cpu_count() or 1))


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = add_command(
        sub, "reproduce", "run the paper's two experiments, NTSM against CSM, and write a report",
        """The main job. Run the paper's two cases (Case 1 lateral, Case 2 circle) with NTSM, CSM and ntsm-smooth on
        the ideal plant (the laws' own model) and then in the faithful world (MuJoCo: a rigid chassis on Mecanum
        rollers, DC motors, with J0, b0 and d_bar identified on it first), judge each of the paper's claims on
        --seeds seeds (NTSM and CSM paired on each seed: the median ratio with a bootstrap 95 % interval, the share
        of seeds where it holds, peaks in a declared start-up window, steady errors with their drift separated), run
        the design studies (estimator, saturation, compensation), and write report.md with the figures, the verdicts
        with their confounders, and the reality gap against the paper's hardware. The paper's gains are the first
        column; commissioned gains, from --config robot.toml (written by `mwomr commission`) or commissioned here
        (the default of a full run), a second one in the faithful world; --seeds shortens the judgement.""")
    add_config_args(p)
    add_localization_arg(p)
    p.add_argument("--out", type=path_type, default=Path("out/report"), metavar="DIR", help="report folder")
    p.add_argument("--seeds", type=int_range(2, MAX_SEED_COUNT), default=20, metavar="N",
                   help=f"how many seeds (0..N-1) each claim is judged on, in every world and gain column "
                        f"(default 20; 2..{MAX_SEED_COUNT})")
    for old in ("--seed-count", "--world-seed-count", "--world-seeds"):
        p.add_argument(old, action=DeprecatedAlias, new="--seeds", dest="seeds",
                       convert=int_range(2, MAX_SEED_COUNT), help=argparse.SUPPRESS)
    p.add_argument("--quick", action="store_true", help="2 s runs, 2 seeds and no design studies (a smoke test)")
    p.add_argument("--plant", choices=("both", "ideal", "mujoco"), default="both",
                   help="both (default): the ideal plant, then the faithful world (needs mwomr[physics]); ideal or "
                        "mujoco: that world alone")
    p.add_argument("--commission", action="store_true",
                   help="commission the faithful world first (mwomr commission's pipeline: identification, "
                        "odometry, gains) and judge its gains as a second column, both columns on the calibrated "
                        "odometry; the default of a full run on the faithful world, --quick runs it only when asked; "
                        "not with a --config that sets gains (that file is the second column)")
    p.add_argument("--no-commission", action="store_true",
                   help="the paper's gains alone (no commissioned column)")
    p.add_argument("--jobs", type=int_range(1, MAX_JOBS), default=None, metavar="N",
                   help=f"worker processes for the judgement's runs (default {_default_jobs()}: this machine's "
                        f"cores, at most 2; 1..{MAX_JOBS})")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ...firmware.config import read_overrides
    from ..runs.progress import Progress
    from ..runs.reproduce import plan_runs, reproduce, sets_gains

    out = check_out_dir("--out", args.out)
    worlds = ("ideal", "mujoco") if args.plant == "both" else (args.plant,)
    require_module("matplotlib", "the report's figures")
    if "mujoco" in worlds:
        try:
            require_plant("mujoco")
        except CliError as exc:
            raise CliError(f"{exc} (or --plant ideal for the ideal plant alone)") from None
    cfg = load_full_config(args.config)
    if args.localization is not None:
        cfg = cfg.replace({"localization": {"mode": args.localization}})
    cfg = wire_beacons(cfg, read_overrides(args.config) if args.config is not None else None)
    if "mujoco" in worlds:
        from ...host_sim.world import check_world_config

        # The faithful part runs this configuration on the MuJoCo plant: a plant.* parameter it does not use is
        # refused now, before any run (host_sim/plant_params.py), not at the faithful part's first world.
        try:
            check_world_config(cfg.replace({"plant": {"model": "mujoco"}}))
        except ConfigError as exc:
            raise ConfigError(exc.name, exc.value, f"{exc.rule} (the report's faithful part runs the mujoco "
                                                   "plant; --plant ideal runs the ideal plant alone)") from None
    gains = args.config is not None and sets_gains(read_overrides(args.config))
    if args.commission and args.no_commission:
        raise CliError("--commission and --no-commission: give one of the two")
    if args.commission and gains:
        raise CliError(f"--commission: --config {args.config} already sets gains (the commissioned column); "
                       "give one of the two")
    if args.commission and "mujoco" not in worlds:
        raise CliError("--commission: the commissioning runs on the faithful world; not with --plant ideal")
    from ..commission.pipeline import gains_line

    print(f"mwomr reproduce: {gains_line(cfg, args.config)}", file=sys.stderr)
    # The full main job commissions the faithful world itself unless a --config brings commissioned gains.
    commission = args.commission or (not args.no_commission and not args.quick and not gains and "mujoco" in worlds)
    commissioned: object = "api" if commission else (cfg if gains and "mujoco" in worlds else None)
    total = plan_runs(worlds, args.seeds, args.quick,
                      None if commissioned is None else ("api" if commission else "file"))
    bar = Progress(total, "reproduce", announce=f"{total} closed-loop runs on {' and '.join(worlds)}, claims judged "
                   f"on {args.seeds if not args.quick else min(args.seeds, 2)} seeds; a line every 30 s")

    def progress(done: float, _total: int, note: str | None) -> None:
        bar.update(done, note)

    path = reproduce(cfg, out, seeds=args.seeds, quick=args.quick, progress=progress, worlds=worlds,
                     commissioned=commissioned,  # type: ignore[arg-type]
                     workers=args.jobs if args.jobs is not None else _default_jobs())
    bar.close()
    print(f"report: {path}", file=sys.stderr)
    return 0
