"""``mwomr target doctor --budget`` on a host, on the nifpga backend over NI's real package and the host
simulator's C library (``host_sim/nifpga_c``, built with ``cc``; host only) in
memory mode, its one-shot timer pacing the loop on CLOCK_MONOTONIC (the target's path, with no FPGA):

    python -m mwomr.tools.target.clib_budget [--cycles 5000] [--config robot.toml] [--ekf] [--hot-path ctypes|package]
        [--json]

Builds the library (``cc``), writes a bitfile and a lock file in a temporary folder, and runs the budget of
:mod:`mwomr.tools.target.budget` with ``app.hal = "nifpga"``. Exit status as the doctor's: 0 fits, 1 does not,
2 bad input (no compiler, no nifpga package, a bad flag).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m mwomr.tools.target.clib_budget",
                                 description=(__doc__ or "").split("\n\n")[0])
    ap.add_argument("--cycles", type=int, default=5000)
    ap.add_argument("--config", help="the robot's configuration (default: the shipped values)")
    ap.add_argument("--ekf", action="store_true", help="localization.mode = ekf")
    ap.add_argument("--hot-path", choices=("ctypes", "package"), default="ctypes")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    if a.cycles < 100:
        print(f"clib_budget: --cycles {a.cycles}: must be at least 100 (a p99 needs 100)", file=sys.stderr)
        return 2
    from ...host_sim.nifpga_c import CompilerNotFound, build_library, install_library, memory_mode, write_bitfile
    from ..errors import CliError
    from ..runs.config import load_full_config, require_module
    from . import budget

    try:  # the package first: without it the library is of no use
        require_module("nifpga", "clib_budget")
        lib = install_library(build_library())
    except (CliError, CompilerNotFound) as exc:
        print(f"clib_budget: {exc}", file=sys.stderr)
        return 2
    cfg = load_full_config(a.config)
    with tempfile.TemporaryDirectory(prefix="mwomr-nifpga-c-") as d:
        bitfile = os.path.join(d, "NiFpga_MyRio1900Fpga60.lvbitx")
        memory_mode(lib, write_bitfile(bitfile), timer=True)
        over: dict[str, dict[str, object]] = {
            "nifpga": {"bitfile": bitfile, "lock_file": os.path.join(d, "nifpga.lock"), "hot_path": a.hot_path},
            "app": {"hal": "nifpga"}}
        if a.ekf:
            over["localization"] = {"mode": "ekf"}
        return budget.run_budget(cfg.replace(over), a.cycles, "nifpga", a.json)


if __name__ == "__main__":
    sys.exit(main())
