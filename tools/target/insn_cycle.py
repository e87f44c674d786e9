"""N cycles of one target configuration's loop, and nothing else timed or sorted: the guest side of the
instruction counter (:mod:`mwomr.tools.target.insn`), run by ARMv7 CPython in the armhf root under qemu-user.

    python3 -s -P insn_cycle.py --src DIR --config NAME --cycles N [--site DIR] [--lib libNiFpga.so] [--work DIR]

``--src`` holds the ``mwomr`` package; ``--site`` holds what the target bundle ships besides it (``nifpga``,
``future``), put after it on ``sys.path``; ``--lib`` is the armhf build of ``host_sim/nifpga_c`` for the nifpga
configurations. Every non-stdlib package other than those is refused at import (``closed_loop.py``'s blocker).

The loop is :func:`mwomr.firmware.rt.app.assemble`'s, as ``mwomr target doctor --budget`` runs it
(:mod:`mwomr.tools.target.budget`: its wide tracking limits, the drain every ``drain_every`` cycles), on a lockstep
clock: no sleep, no wall clock read by this script, no timing list sorted at the end. That matters for a count:
sorting N measured times costs a number of instructions that depends on the times. The duties are NOT held at
zero here (the budget's ``ZeroDutyHal`` is left out): the nifpga backend skips unchanged compare writes, and a
count with the writes skipped would understate a moving robot's cycle.

The caller runs this twice, with N and 2N cycles, and takes the difference over N: start-up, imports, the world's
construction and the exit cancel (:mod:`mwomr.tools.target.insn`). The last line on stdout is a JSON summary; a
loop that ended in FAULT (a faulted loop skips work) exits 3 so that no count is taken from it.
"""

from __future__ import annotations

import sys
from typing import Any

#: The configurations this script builds, by name: (HAL, localisation mode, telemetry to disk). No EKF on the
#: loopback HAL: with ``localization.mode = "ekf"`` the world carries the beacon sensor, which needs numpy. On the
#: nifpga backend the EKF predicts every cycle and gets no fix (the backend has no position source).
CONFIGS = {
    "loopback": ("loopback", "dead_reckoning", False),
    "nifpga-clib": ("nifpga-clib", "dead_reckoning", False),
    "nifpga-clib-ekf": ("nifpga-clib", "ekf", False),
    "nifpga-clib-disk": ("nifpga-clib", "dead_reckoning", True),
    # The CAN HAL's I/O alone (write, read, tick: tools/target/can_cycle.py, from branch afcan), against the
    # simulated driver nodes answering in the same process over a socketpair, on the two bus drivers.
    "can-stdlib": ("can:stdlib", "dead_reckoning", False),
    "can-python-can": ("can:python-can-socketcan", "dead_reckoning", False),
}


class _NullBlocks:
    """A drain sink that takes the ring's blocks and keeps nothing (the configurations without telemetry on disk):
    ``write_block`` makes the drain hand over at most two memoryviews, as it does to a ``TelemetryStore``."""

    def __call__(self, row: object) -> None:
        """One row (not used: the drain prefers blocks)."""

    def write_block(self, block: object, rows: int) -> None:
        """A block of ``rows`` rows, dropped."""


def _load_blocker(here: str):  # type: ignore[no-untyped-def]
    import importlib.util
    import os

    spec = importlib.util.spec_from_file_location("_mwomr_closed_loop", os.path.join(here, "closed_loop.py"))
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _nifpga_factory(lib_path: str, tmp: str, cfg):  # type: ignore[no-untyped-def]
    """The nifpga backend over NI's real ``nifpga`` package and the C library in memory mode (no timer: every
    IRQ wait returns at once), and the configuration pointing at its bitfile and lock file."""
    import ctypes
    import ctypes.util
    import os

    # ``nifpga`` asks ctypes.util.find_library("NiFpga"), which on Linux runs ldconfig, gcc or ld: under
    # qemu-user those would be the host's x86 programs. The library's path is known here, so it is given.
    real_find = ctypes.util.find_library

    def find_library(name: str):  # type: ignore[no-untyped-def]
        return lib_path if name == "NiFpga" else real_find(name)

    ctypes.util.find_library = find_library
    from mwomr.firmware.rt.app import registry_hal
    from mwomr.host_sim import nifpga_c

    lib = ctypes.CDLL(lib_path, mode=ctypes.RTLD_GLOBAL)
    nifpga_c._LOADED[os.path.realpath(lib_path)] = lib  # noqa: SLF001 - install_library without its find_library
    for name, restype, argtypes in (("NiFpgaSim_SetResource", ctypes.c_int32, [ctypes.c_char_p]),
                                    ("NiFpgaSim_SetTimer", None, [ctypes.c_uint32] * 4),
                                    ("NiFpgaSim_Clear", None, None)):
        fn = getattr(lib, name)
        fn.restype = restype
        if argtypes is not None:
            fn.argtypes = argtypes
    bitfile = os.path.join(tmp, "NiFpga_MyRio1900Fpga60.lvbitx")
    nifpga_c.memory_mode(lib, nifpga_c.write_bitfile(bitfile), timer=False)
    cfg = cfg.replace({"nifpga": {"bitfile": bitfile, "lock_file": os.path.join(tmp, "nifpga.lock"),
                                  "hot_path": "ctypes"}, "app": {"hal": "nifpga"}})
    return cfg, registry_hal("nifpga")


def run(config: str, cycles: int, lib_path: str | None, tmp: str) -> dict[str, Any]:
    """Build ``config``'s loop, run ``cycles`` cycles, and return the summary."""
    import platform
    from pathlib import Path

    import mwomr
    from mwomr.firmware.config import load_config
    from mwomr.firmware.rt.app import assemble, close_hal, telemetry_sink
    from mwomr.tools.target.budget import budget_config, hal_factory_for

    hal_name, mode, to_disk = CONFIGS[config]
    if hal_name.startswith("can:"):
        return run_can(config, hal_name.partition(":")[2], cycles)
    root = Path(mwomr.__file__).resolve().parent
    schemas = (root / "firmware" / "params.toml", root / "host_sim" / "params.toml",
               *sorted((root / "hal").rglob("params_*.toml")))
    cfg = load_config(None, schemas).replace({"localization": {"mode": mode}})
    if hal_name == "nifpga-clib":
        if lib_path is None:
            raise SystemExit(f"insn_cycle: --config {config} needs --lib (the armhf libNiFpga.so)")
        cfg, factory = _nifpga_factory(lib_path, tmp, cfg)
    else:
        factory = hal_factory_for(hal_name)
    cfg = budget_config(cfg)
    app = assemble(cfg, hal_factory=factory, realtime=False, duration_s=(cycles + 1) * float(cfg.loop.period_s))
    loop, hal = app.loop, app.hal
    # On the target the spool is binary (a real-time loop's sink, app.telemetry_sink): that is what is counted.
    (Path(tmp) / "tel").mkdir()
    sink = telemetry_sink(cfg, Path(tmp) / "tel", realtime=True, has_truth=bool(hal.has_truth)) if to_disk \
        else _NullBlocks()
    drain_every = loop.drain_every
    try:
        loop.start()
        for k in range(cycles):  # as budget.measure and ControlLoop.run: step, drain on its cycles, tick
            loop.step()
            if k % drain_every == drain_every - 1:
                loop.ring.drain(sink)
            hal.wait_tick()
        final = loop.safety.state.name
        stats: dict[str, Any] = hal.stats() or {}  # None: a HAL without figures of its own (Hal.stats)
        loop.finish()
        loop.ring.drain(sink)
    finally:
        close_hal(hal)
        if not isinstance(sink, _NullBlocks):
            sink.store.close()  # the spool's conversion to CSV is after the run, not part of a cycle
    return {"config": config, "cycles": cycles, "drain_every": drain_every, "final_state": final,
            "hal": str(hal.name), "hot_path": stats.get("hot_path"), "localization": mode,
            "telemetry_to_disk": to_disk,
            "python": platform.python_version(), "machine": platform.machine()}


def run_can(config: str, driver: str, cycles: int) -> dict[str, Any]:
    """``cycles`` cycles of the CAN HAL's I/O on ``driver`` (:func:`mwomr.tools.target.can_cycle.run_cycles`)."""
    import platform

    from mwomr.tools.target import can_cycle

    rig = can_cycle.build(driver)
    hal = rig.hal
    counts = [0] * 4
    try:
        fresh = can_cycle.run_cycles(hal, cycles, counts)
        stats = hal.stats()
    finally:
        rig.close()
    ok = fresh == cycles and stats["rejected"] == 0  # else the count would not be of the hot path
    return {"config": config, "cycles": cycles, "final_state": "RUNNING" if ok else "FAULT", "hal": "can",
            "driver": driver, "fresh_reads": fresh, "localization": None, "telemetry_to_disk": False,
            "hot_path": None, "rtt_samples": hal.rtt_count, "timestamp_option": rig.timestamp_option,
            "python": platform.python_version(), "machine": platform.machine()}


def main(argv: list[str] | None = None) -> int:
    import argparse
    import json
    import os
    import tempfile

    p = argparse.ArgumentParser(prog="insn_cycle.py", description=(__doc__ or "").split("\n\n")[0])
    p.add_argument("--src", required=True, help="folder holding the mwomr package")
    p.add_argument("--site", help="folder of the bundled packages (nifpga, future)")
    p.add_argument("--config", required=True, choices=sorted(CONFIGS))
    p.add_argument("--cycles", type=int, required=True)
    p.add_argument("--lib", help="the armhf libNiFpga.so (nifpga configurations)")
    p.add_argument("--work", help="a folder to create for the run's files (default: a temporary one)")
    a = p.parse_args(argv)
    if a.cycles < 1:
        p.error(f"--cycles {a.cycles}: must be >= 1")
    closed_loop = _load_blocker(os.path.dirname(os.path.abspath(__file__)))
    if "python-can" not in CONFIGS[a.config][0]:  # python-can is the host's bus library: not refused there
        closed_loop._install_blocker()  # noqa: SLF001 - the same blocker as the ARMv7 closed loop
    sys.path.insert(0, a.src)
    if a.site:
        sys.path.insert(1, a.site)
    if a.work is not None:  # a fixed, empty folder from the caller: no random name (its draws vary in count)
        os.makedirs(a.work, exist_ok=False)
        summary = run(a.config, a.cycles, a.lib, a.work)
    else:
        with tempfile.TemporaryDirectory(prefix="mwomr-insn-") as tmp:
            summary = run(a.config, a.cycles, a.lib, tmp)
    print(json.dumps(summary))
    return 3 if summary["final_state"] == "FAULT" else 0


if __name__ == "__main__":
    sys.exit(main())
