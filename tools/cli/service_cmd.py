"""``mwomr service install|uninstall|print``: the myRIO's SysV service, from the script shipped in the wheel
(:mod:`mwomr.tools.target.service`)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..errors import CliError
from .args import add_command, path_type


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = add_command(
        sub, "service", "install the myRIO's boot service (SysV init script) that runs the target program",
        """On the myRIO, through the bundle's launcher (mwomr-target/bin/mwomr service install): write
        /etc/init.d/mwomr from the init script shipped in the wheel, with this bundle's launcher and home folder
        filled in, so that the service starts `bin/mwomr app --config HOME/robot.toml` on the bundle's own CPython,
        and enable it at boot with update-rc.d. The service starts the motors' loop at boot: keep the motor supply
        off, or use --no-enable, until the robot has an arm/start input. `print` shows the script without installing
        it; `uninstall` removes it.""")
    p.add_argument("action", choices=("install", "uninstall", "print"), help="what to do")
    p.add_argument("--launcher", type=path_type, metavar="PATH",
                   help="the bundle's bin/mwomr (default: the launcher of the bundle this command runs from)")
    p.add_argument("--home", type=path_type, metavar="DIR",
                   help="the folder with robot.toml and out/ (default: the folder that holds the bundle)")
    p.add_argument("--root", type=path_type, default=Path("/"), metavar="DIR",
                   help="install under this root instead of / (an image being prepared); not enabled there")
    p.add_argument("--no-enable", action="store_true", help="write the script but do not enable it at boot")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..target.service import ServiceError, bundle_launcher, install, render, uninstall

    if not str(args.root).strip() or not args.root.is_dir():
        raise CliError(f"--root {args.root}: no such folder")
    try:
        if args.action == "uninstall":
            for line in uninstall(args.root):
                print(f"mwomr service: {line}", file=sys.stderr)
            return 0
        launcher = args.launcher if args.launcher is not None else bundle_launcher()
        if launcher is None:
            raise CliError("not running from a target bundle: run mwomr-target/bin/mwomr service install on the "
                           "myRIO, or give --launcher PATH of the bundle's bin/mwomr (the service must start "
                           "the program through the bundle's launcher, not this Python)")
        launcher = Path(launcher).absolute()
        if launcher.exists() and not launcher.is_file():
            # print included: a script that execs a folder fails only at boot, on the robot
            raise CliError(f"--launcher {launcher}: is not a regular file; give the bundle's bin/mwomr")
        home = (args.home if args.home is not None else launcher.parents[2]).absolute()
        if args.action == "print":
            sys.stdout.write(render(launcher, home))
            return 0
        for line in install(launcher, home, root=args.root, enable=not args.no_enable):
            print(f"mwomr service: {line}", file=sys.stderr)
    except ServiceError as exc:
        raise CliError(str(exc)) from None
    return 0
