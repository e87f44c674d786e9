"""A seeded closed loop on the standard library alone, with every non-stdlib package blocked at import.

This is what the ARMv7 CI step runs inside the armhf root under qemu-user (``tools/target/armv7.sh``), and what it
runs on the host with the same arguments to compare against. It does not use ``tools.runs.runner`` (which imports
numpy): it builds the clock, the HAL and the loop exactly as ``run_case`` does (lockstep clock, loopback HAL
seeded, ``ControlLoop.run`` with a telemetry sink), so that on the host its telemetry is bit-identical to
``run_case``'s (a test checks that).

    python3 closed_loop.py --src DIR --out tel.f64 [--scenario circle] [--controller ntsm] [--seed 0]
                           [--duration 2.0] [--hal loopback|nifpga-fake] [--libm-probe probe.f64]

``--src`` is the folder that holds the ``mwomr`` package (the project tree under that name). The telemetry file is
the rows as little-endian float64, row after row in ``COLUMNS`` order; the last line on stdout is a JSON summary.

The blocker is installed before anything of mwomr is imported. It refuses numpy, python-can, matplotlib, mujoco
and the other host packages by name, and, where the interpreter knows its standard library
(``sys.stdlib_module_names``, Python >= 3.10), every top-level module that is neither stdlib nor mwomr nor a
package the target bundle ships.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # only for the annotations: nothing is imported before the blocker is installed
    from pathlib import Path

import importlib.abc
import sys

# Host packages refused by name on every Python (a module of the same name never belongs on the target path).
BLOCKED_BY_NAME = ("numpy", "can", "matplotlib", "mujoco", "msgpack", "scipy", "pandas", "dask", "distributed",
                   "cantools", "crccheck", "hypothesis", "pytest")
# Allowed besides the standard library: the project itself and what the bundle ships (firmware/target.py lists
# the bundled distributions; ``future`` is nifpga's own dependency).
ALLOWED_EXTRA = ("mwomr", "tomli", "nifpga", "future", "past", "libfuturize", "libpasteurize")


class ImportBlocker(importlib.abc.MetaPathFinder):
    """Refuses blocked top-level modules; records every refusal in :attr:`refused`."""

    def __init__(self, strict: bool = True) -> None:
        self.refused: list[str] = []
        names = getattr(sys, "stdlib_module_names", None)
        self.stdlib = frozenset(names) if (strict and names is not None) else None

    def find_spec(self, fullname, path=None, target=None):  # type: ignore[no-untyped-def]
        top = fullname.partition(".")[0]
        blocked = top in BLOCKED_BY_NAME
        if not blocked and self.stdlib is not None:
            blocked = top not in self.stdlib and top not in ALLOWED_EXTRA and top not in sys.builtin_module_names
        if blocked:
            self.refused.append(fullname)
            raise ImportError(f"{fullname} is blocked: the target path runs on the standard library alone")
        return None


def _install_blocker() -> ImportBlocker:
    blocker = ImportBlocker()
    sys.meta_path.insert(0, blocker)
    for name in list(sys.modules):  # nothing blocked may already be loaded (site hooks, a .pth file)
        if name.partition(".")[0] in BLOCKED_BY_NAME:
            raise SystemExit(f"closed_loop: {name} was imported before the blocker")
    return blocker


def libm_probe(n: int = 20000, seed: int = 12345) -> list[float]:
    """The libm functions the loop uses, on ``n`` seeded inputs each: sin, cos, exp, atan2, hypot (in that order).

    Run on two machines, the outputs show which functions differ between their libms, and by how many ulps.
    The inputs span what the loop feeds them (headings of a few rad, exponents of -b h / J, unit-scale
    coordinates).
    """
    import math
    import random

    rng = random.Random(seed)
    out: list[float] = []
    xs = [rng.uniform(-8.0, 8.0) for _ in range(n)]
    out += [math.sin(x) for x in xs]
    out += [math.cos(x) for x in xs]
    out += [math.exp(rng.uniform(-2.0, 0.0)) for _ in range(n)]
    out += [math.atan2(rng.uniform(-2.0, 2.0), rng.uniform(-2.0, 2.0)) for _ in range(n)]
    out += [math.hypot(rng.uniform(-2.0, 2.0), rng.uniform(-2.0, 2.0)) for _ in range(n)]
    return out


PROBE_FUNCTIONS = ("sin", "cos", "exp", "atan2", "hypot")


def _schemas(root: Path) -> tuple[Path, ...]:
    """The full host configuration's schema files, found in the tree (as ``tools.runs.config.schemas`` lists them)."""
    from mwomr.firmware.config import FIRMWARE_SCHEMA

    return (FIRMWARE_SCHEMA, root / "host_sim" / "params.toml", *sorted((root / "hal").rglob("params_*.toml")))


def run(scenario: str, controller: str, seed: int, duration_s: float, hal: str, out_path: str | None,
        tmpdir: str) -> dict[str, Any]:
    """Run one closed loop; write its telemetry to ``out_path``; return the summary."""
    import os
    import platform
    import time
    from array import array
    from pathlib import Path

    import mwomr
    from mwomr.firmware.config import load_config
    from mwomr.firmware.references import make_reference
    from mwomr.firmware.rt.clock import LockstepClock
    from mwomr.firmware.rt.loop import ControlLoop
    from mwomr.firmware.rt.telemetry import COL, N_COLS
    from mwomr.hal import make_hal

    root = Path(mwomr.__file__).resolve().parent
    cfg = load_config(None, _schemas(root))
    reference = make_reference(scenario, cfg)
    period = float(cfg.loop.period_s)
    n = int(round(duration_s / period))
    clock = LockstepClock(period)
    if hal == "loopback":
        from mwomr.host_sim.world import make_world

        backend = make_hal("loopback", cfg, clock, world=make_world(cfg, seed, reference.start_pose))
    elif hal == "nifpga-fake":
        from mwomr.host_sim import fake_nifpga as fake

        bitfile = os.path.join(tmpdir, "NiFpga_MyRio1900Fpga60.lvbitx")
        open(bitfile, "w").close()  # the fake opens it, it does not parse it
        cfg = cfg.replace({"nifpga": {"bitfile": bitfile, "lock_file": os.path.join(tmpdir, "nifpga.lock")}})
        board = fake.FakeMyRio.from_config(cfg, seed=seed, start_pose=reference.start_pose)
        backend = make_hal("nifpga", cfg, clock, nifpga_module=fake.FakeNifpga(board))
    else:
        raise SystemExit(f"closed_loop: --hal {hal!r}: must be loopback or nifpga-fake")
    loop = ControlLoop(cfg, backend, reference, law=controller)
    rows = array("d")
    t0 = time.perf_counter()
    try:
        loop.run(n, consumer=rows.extend)
    finally:
        backend.close()
    wall = time.perf_counter() - t0
    if sys.byteorder != "little":
        rows.byteswap()
    if out_path is not None:
        with open(out_path, "wb") as fh:
            fh.write(rows.tobytes())
    if sys.byteorder != "little":
        rows.byteswap()
    last = len(rows) - N_COLS
    return {
        "python": platform.python_version(),
        "machine": platform.machine(),
        "libc": "%s %s" % platform.libc_ver(),
        "scenario": scenario,
        "controller": controller,
        "hal": hal,
        "seed": seed,
        "cycles": loop.cycles,
        "rows": len(rows) // N_COLS,
        "final_state": loop.safety.state.name,
        "final_pose": [rows[last + COL["x_m"]], rows[last + COL["y_m"]], rows[last + COL["psi_rad"]]],
        "wall_s": wall,
    }


def main(argv: list[str] | None = None) -> int:
    import argparse
    import json
    import tempfile

    p = argparse.ArgumentParser(prog="closed_loop.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--src", required=True, help="folder holding the mwomr package")
    p.add_argument("--out", help="telemetry file (little-endian float64 rows)")
    p.add_argument("--scenario", default="circle", help="circle (Case 2, default) or lateral (Case 1)")
    p.add_argument("--controller", default="ntsm")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--duration", type=float, default=2.0, help="simulated time [s]")
    p.add_argument("--hal", default="loopback", help="loopback (default) or nifpga-fake")
    p.add_argument("--libm-probe", metavar="FILE", help="also write the libm probe's outputs (float64, LE)")
    p.add_argument("--no-blocker", action="store_true", help="leave imports alone (for comparison only)")
    args = p.parse_args(argv)
    if not args.duration > 0.0:
        p.error(f"--duration {args.duration}: must be > 0 [s]")
    blocker = None if args.no_blocker else _install_blocker()
    sys.path.insert(0, args.src)
    with tempfile.TemporaryDirectory(prefix="mwomr-closed-loop-") as tmp:
        summary = run(args.scenario, args.controller, args.seed, args.duration, args.hal, args.out, tmp)
    if args.libm_probe:
        from array import array

        probe = array("d", libm_probe())
        if sys.byteorder != "little":
            probe.byteswap()
        with open(args.libm_probe, "wb") as fh:
            fh.write(probe.tobytes())
    summary["blocked_imports"] = sorted(set(blocker.refused)) if blocker is not None else None
    summary["blocker_strict"] = blocker is not None and blocker.stdlib is not None
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
