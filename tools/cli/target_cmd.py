"""``mwomr target bundle`` and ``mwomr target doctor``: the myRIO's runtime, packed on the host and checked on the
target (:mod:`mwomr.tools.target.bundle`, :mod:`mwomr.tools.target.doctor`)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..errors import CliError
from ..target.budget import BUDGET_SHARE
from .args import add_command, check_in_file, check_out_dir, check_out_file, float_range, path_type

#: [s] the longest run ``target doctor --run-seconds`` budgets disk for (a week of telemetry).
MAX_BUDGET_S = 7 * 24 * 3600.0
#: The most cycles ``target doctor --budget`` runs (its timings are kept in a list: 8 bytes a cycle).
MAX_BUDGET_CYCLES = 10_000_000


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = add_command(
        sub, "target", "the myRIO's runtime: pack a bundle (host), ask the doctor (target)",
        """ARM NI Linux RT has Python 3.5 and glibc 2.24, so the target runs a CPython of its own that travels in a
        bundle. `mwomr target bundle` packs it on the development machine; `mwomr target doctor` (also
        `mwomr-target/bin/mwomr doctor` on the myRIO) says whether a machine is ready to run the loop.""")
    tsub = p.add_subparsers(dest="target_command", metavar="SUBCOMMAND", parser_class=type(p))
    tsub.required = True

    from ...firmware.target import TARGET_GLIBC
    from ..target import bundle, elf

    b = add_command(
        tsub, "bundle", "pack a relocatable CPython, the mwomr wheel, the configuration and the service script",
        """Pack one tarball, mwomr-target/, with everything the target needs: the CPython you supply (--python, e.g.
        a python-build-standalone install_only archive for armv7-unknown-linux-gnueabihf), the mwomr wheel (--wheel,
        else built from the source tree, else rebuilt from the installed distribution's files) without its host
        dependencies, the pure-Python wheels the target path needs (nifpga, future; tomli below 3.11), the validated
        robot configuration, the SysV service script and the launcher bin/mwomr. The interpreter's architecture and
        version are read from the archive's metadata (its member names, the ELF header of bin/python3.X) before
        anything is unpacked or copied. Before packing it reads the GNU symbol versions of the interpreter and every
        ELF file under it and refuses anything that needs a glibc newer than the target's (--glibc), naming the
        symbol and the file. Bad input is one line and exit status 2, before anything is built or fetched.""")
    b.add_argument("--python", required=True, type=path_type, metavar="FILE",
                   help="relocatable CPython: an install_only tarball (or its unpacked folder)")
    b.add_argument("--config", required=True, type=path_type, metavar="FILE.toml", help="the robot's configuration")
    b.add_argument("--out", type=path_type, default=Path("dist") / f"{bundle.TOP}.tar.gz", metavar="FILE.tar.gz",
                   help=f"the tarball to write (default dist/{bundle.TOP}.tar.gz)")
    b.add_argument("--glibc", default=elf.fmt_version(TARGET_GLIBC), metavar="X.Y",
                   help=f"the target's glibc (default {elf.fmt_version(TARGET_GLIBC)}, ARM NI Linux RT)")
    b.add_argument("--arch", choices=tuple(bundle.ARCHES), default="armv7hf",
                   help="the target's architecture (default armv7hf, the myRIO)")
    b.set_defaults(cmd_name="target bundle")
    b.add_argument("--wheels", type=path_type, metavar="DIR",
                   help="resolve the dependencies from this folder of wheels, not PyPI")
    b.add_argument("--wheel", type=path_type, metavar="FILE.whl",
                   help="the mwomr wheel to bundle (default: built from the source tree of an editable install, "
                   "else rebuilt from the installed distribution's files)")

    d = add_command(
        tsub, "doctor", "is this machine ready to run the loop? (run it on the target)",
        """Report, each as `ok` or a one-line fix: the Python against the target's floor, glibc against what the
        bundle's interpreter needs, whether the kernel is PREEMPT_RT, whether NI's libNiFpga.so is present, RAM and
        disk free against the telemetry budget, the CPU frequency governor and the clock source. Standard library
        only. Exit status 0 when every finding is ok, 1 when one needs a fix, 2 for bad input.""")
    d.add_argument("--config", type=path_type, metavar="FILE.toml",
                   help="the robot's configuration (telemetry.ring_rows, loop.period_s); default the shipped values")
    d.add_argument("--out", type=path_type, default=Path("."), metavar="DIR",
                   help="where telemetry will be written (default: here)")
    d.add_argument("--run-seconds", type=float_range(0.0, MAX_BUDGET_S, "s", lo_open=True), default=60.0,
                   metavar="S", help="length of the runs to budget disk for [s] (default 60, at most a week)")
    d.add_argument("--json", action="store_true", help="the findings as JSON")
    d.add_argument("--budget", type=int, nargs="?", const=5000, default=None, metavar="CYCLES",
                   help="instead of the findings: run CYCLES cycles (default 5000) of the configured loop on the "
                   "real HAL with every duty held at zero, and report the busy time's p50/p99/max against the "
                   f"period; exit 1 when p99 > {int(BUDGET_SHARE * 100)} %% of it, naming the rate that would fit")
    d.add_argument("--hal", choices=("nifpga", "can", "loopback"), default=None,
                   help="with --budget: the HAL to measure on (default app.hal; loopback needs the host simulator)")
    d.set_defaults(cmd_name="target doctor")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.target_command == "bundle":
        return _bundle(args)
    return _doctor(args)


def _bundle(args: argparse.Namespace) -> int:
    from ..target import bundle, elf

    try:
        glibc = elf.parse_version(args.glibc)
    except ValueError as exc:
        raise CliError(f"--glibc {exc}") from None
    if not str(args.python).strip():
        raise CliError("--python '': an empty name; give the interpreter's archive or folder")
    if not args.python.is_dir():
        check_in_file("--python", args.python)
    check_in_file("--config", args.config)
    out = check_out_file("--out", args.out)
    if args.wheels is not None and not args.wheels.is_dir():
        raise CliError(f"--wheels {args.wheels}: no such folder")
    if args.wheel is not None:
        check_in_file("--wheel", args.wheel)
    spec = bundle.BundleSpec(python=args.python, config=args.config, out=out, glibc=glibc, arch=args.arch,
                             wheels=args.wheels, wheel=args.wheel)
    try:
        bundle.make_bundle(spec, log=lambda line: print(line, file=sys.stderr))
    except bundle.BundleError as exc:
        raise CliError(str(exc)) from None
    return 0


def _doctor(args: argparse.Namespace) -> int:
    from ...firmware.config import load_config
    from ..target.doctor import config_schemas, diagnose, report

    out = check_out_dir("--out", args.out)
    if not out.is_dir():  # the doctor judges the disk the telemetry will go to: that folder must be there
        raise CliError(f"--out {out}: no such folder; create it, or name the folder the telemetry will go to")
    budget = getattr(args, "budget", None)
    if budget is not None and not 100 <= budget <= MAX_BUDGET_CYCLES:
        raise CliError(f"--budget {budget}: must be 100 .. {MAX_BUDGET_CYCLES} cycles (a p99 needs 100)")
    if getattr(args, "hal", None) is not None and budget is None:
        raise CliError(f"--hal {args.hal}: only with --budget")
    if args.config is not None:
        cfg = load_config(args.config, config_schemas())
    else:
        cfg = load_config(None, config_schemas())
    if budget is not None:
        from ..target.budget import run_budget

        # A HAL or configuration error is one line and exit status 2 (tools/cli/main.py), before any cycle runs.
        return run_budget(cfg, budget, args.hal or str(cfg.app.hal), args.json)
    findings = diagnose(ring_rows=int(cfg.telemetry.ring_rows), period_s=float(cfg.loop.period_s),
                        run_s=args.run_seconds, out_dir=str(out) if out.exists() else str(_existing(out)))
    return report(findings, args.json)


def _existing(path: Path) -> Path:
    """The nearest existing folder at or above ``path`` (where the disk's free space is read)."""
    p = path
    while not p.exists() and p.parent != p:
        p = p.parent
    return p
