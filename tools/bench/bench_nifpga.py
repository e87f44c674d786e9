"""Per-call cost of the nifpga backend's I/O: NI's ``nifpga`` package against prebound ctypes, over the host's
own ``libNiFpga.so`` (``host_sim/nifpga_c``) in memory mode, where every call returns at once, so what is timed is
the Python side's cost alone: the wrapper, ctypes, the status checks.

    python -m mwomr.tools.bench.bench_nifpga [--samples 200] [--batch 200] [--cycles 2000] [--json]

Rows (median, p99 and max per call, in microseconds, over ``samples`` batches of ``batch`` calls after a warm-up;
the IRQ rows over ``samples * batch`` single calls, the two cycle rows over ``cycles`` single cycles):

* ``python_call``: a plain Python call that returns 0 (the floor of any call);
* ``package_read_u32`` / ``package_write_u16``: ``session.registers[...].read()`` / ``.write(v)``;
* ``package_wait_ack``: ``session.wait_on_irqs([0], 0)`` + ``acknowledge_irqs([0])`` (the IRQ is asserted at once);
* ``ctypes_read_u32`` / ``ctypes_write_u16`` / ``ctypes_wait_ack``: the backend's prebound accessors
  (:mod:`mwomr.hal.nifpga.fastpath`), status check included;
* ``argtypes_read_u32`` / ``argtypes_write_u16``: the bare ctypes call with ``argtypes`` set (why the fast path
  sets none: the conversion costs more than the call);
* ``cycle_package`` / ``cycle_ctypes``: one whole I/O cycle of :class:`~mwomr.hal.nifpga.NiFpgaHal`
  (``read`` + ``write`` of four changing duties + ``wait_tick``), per cycle, with each ``nifpga.hot_path``.

Needs the ``[myrio]`` extra (``nifpga``) and a C compiler; refuses with one line otherwise.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from typing import Any, Callable

from ...firmware.config import Config
from .bench_law import summarise, time_call
from .output import print_figures


def _session(lib: Any, folder: str) -> tuple[Any, Any, Any]:
    import nifpga

    from ...host_sim import nifpga_c as nc

    bitfile = os.path.join(folder, "NiFpga_MyRio1900Fpga60.lvbitx")
    layout = nc.write_bitfile(bitfile)
    nc.memory_mode(lib, layout, timer=False)
    return nifpga, nifpga.Session(bitfile, "RIO0"), bitfile


def _hal_cycle(cfg: Config, folder: str, hot_path: str) -> Callable[[], None]:
    import nifpga

    from ...firmware.rt.clock import MonotonicClock
    from ...hal.nifpga import NiFpgaHal

    sub = os.path.join(folder, hot_path)
    os.makedirs(sub, exist_ok=True)
    c = cfg.replace({"nifpga": {"bitfile": os.path.join(folder, "NiFpga_MyRio1900Fpga60.lvbitx"),
                                "lock_file": os.path.join(sub, "nifpga.lock"), "hot_path": hot_path,
                                "irq_timeout_ms": 1000}})
    hal = NiFpgaHal(c, MonotonicClock(float(c.loop.period_s)), nifpga_module=nifpga)
    hal.configure()
    hal.activate()
    counts = [0, 0, 0, 0]
    duties = [0.1, -0.2, 0.3, -0.4]

    def cycle() -> None:
        hal.read(counts)
        duties[0] = -duties[0]  # a change every cycle: the compare and direction writes happen
        hal.write(duties)
        hal.wait_tick()

    cycle.hal = hal  # type: ignore[attr-defined]
    return cycle


def bench_nifpga(cfg: Config, samples: int = 200, batch: int = 50, cycles: int = 2000) -> dict[str, Any]:
    """Measure the rows of the module docstring; returns ``{"rows": {name: summary}, "calls_per_cycle": ...}``."""
    from ...hal.nifpga.fastpath import bind
    from ...host_sim import nifpga_c as nc

    lib = nc.install_library(nc.build_library())
    rows: dict[str, dict[str, float]] = {}
    with tempfile.TemporaryDirectory(prefix="mwomr-bench-nifpga-") as folder:
        nifpga, s, bitfile = _session(lib, folder)
        try:
            def plain() -> int:
                return 0

            rd = s.registers["ENCACNTR"].read
            wr = s.registers["PWMA_0CMP"].write

            def pkg_wait() -> None:
                s.wait_on_irqs([0], 0)
                s.acknowledge_irqs([0])

            fast = bind(nifpga, s, bitfile)
            if fast is None:
                raise RuntimeError("the prebound path cannot bind this nifpga version")
            frd = fast.reader("ENCACNTR")
            fwr = fast.writer("PWMA_0CMP")
            fwait, fack = fast.irq_waiter(0, 0), fast.irq_acknowledger(0)

            def fast_wait() -> None:
                fwait()
                fack()

            def pkg_write() -> None:
                wr(1234)

            def fast_write() -> None:
                fwr(1234)

            import ctypes

            raw = ctypes.CDLL(str(lib._name))  # noqa: SLF001 - a function object of our own, argtypes set
            a_rd, a_wr = raw.NiFpgaDll_ReadU32, raw.NiFpgaDll_WriteU16
            a_rd.argtypes = [ctypes.c_uint32, ctypes.c_uint32, ctypes.POINTER(ctypes.c_uint32)]
            a_wr.argtypes = [ctypes.c_uint32, ctypes.c_uint32, ctypes.c_uint16]
            a_rd.restype = a_wr.restype = ctypes.c_int32
            a_buf = ctypes.c_uint32()
            a_ref = ctypes.byref(a_buf)
            handle = s._session.value  # noqa: SLF001
            off_cnt = nc.BASE_ADDRESS + nc.write_bitfile(os.path.join(folder, "x.lvbitx")).offsets["ENCACNTR"]
            off_cmp = nc.BASE_ADDRESS + nc.write_bitfile(os.path.join(folder, "x.lvbitx")).offsets["PWMA_0CMP"]

            def typed_read() -> int:
                a_rd(handle, off_cnt, a_ref)
                return a_buf.value

            def typed_write() -> None:
                a_wr(handle, off_cmp, 1234)

            for name, fn in (("argtypes_read_u32", typed_read), ("argtypes_write_u16", typed_write),
                             ("python_call", plain), ("package_read_u32", rd), ("ctypes_read_u32", frd),
                             ("package_write_u16", pkg_write), ("ctypes_write_u16", fast_write),
                             ("package_wait_ack", pkg_wait), ("ctypes_wait_ack", fast_wait)):
                # The IRQ rows one call a sample (a package wait is tens of us: a batch of them is long enough to
                # hold a preemption on a shared machine); the register rows in batches (a call is under 2 us).
                wait = name.endswith("wait_ack")
                rows[name] = summarise(time_call(fn, samples * batch if wait else samples, 1 if wait else batch))
            fast.close()
        finally:
            s.close()
        # Whole cycles of the HAL: the library without a timer asserts the IRQ at once (a free-running tick).
        calls: dict[str, float] = {}
        for hot_path in ("package", "ctypes"):
            nc.memory_mode(lib, nc.write_bitfile(os.path.join(folder, "NiFpga_MyRio1900Fpga60.lvbitx")), timer=False)
            cyc = _hal_cycle(cfg, folder, hot_path)
            try:
                c0 = nc.counters(lib)
                # One cycle a sample: on a shared machine a longer sample is ever more likely to hold a preemption,
                # and the median of single cycles stays the cycle's own cost (the timer adds about 0.1 us).
                rows[f"cycle_{hot_path}"] = summarise(time_call(cyc, cycles, 1))
                c1 = nc.counters(lib)
                n = cycles + 1
                calls[hot_path] = sum(c1[k] - c0[k] for k in c1) / n
                rows[f"cycle_{hot_path}"]["hot_path"] = cyc.hal.stats()["hot_path"]  # type: ignore[attr-defined]
            finally:
                cyc.hal.close()  # type: ignore[attr-defined]
    return {"rows": rows, "library_calls_per_cycle": calls, "samples": samples, "batch": batch}


def format_text(res: dict[str, Any]) -> str:
    """The rows as a table (microseconds)."""
    lines = [f"{'row':<20} {'median_us':>10} {'p99_us':>10} {'max_us':>10}"]
    for name, r in res["rows"].items():
        lines.append(f"{name:<20} {r['median_us']:>10.3f} {r['p99_us']:>10.3f} {r['max_us']:>10.3f}")
    for hp, n in res["library_calls_per_cycle"].items():
        lines.append(f"library calls per cycle ({hp}): {n:.2f}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    from ..runs.config import load_full_config

    ap = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    ap.add_argument("--samples", type=int, default=200)
    ap.add_argument("--batch", type=int, default=50)
    ap.add_argument("--cycles", type=int, default=2000)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    for flag, v in (("--samples", a.samples), ("--batch", a.batch), ("--cycles", a.cycles)):
        if v < 1:
            print(f"bench_nifpga: {flag} {v}: must be >= 1", file=sys.stderr)
            return 2
    from ..errors import CliError
    from ..runs.config import require_module

    try:
        require_module("nifpga", "bench_nifpga")
    except CliError as exc:
        print(f"bench_nifpga: {exc}", file=sys.stderr)
        return 2
    from ...host_sim.nifpga_c import CompilerNotFound

    return print_figures("bench_nifpga", lambda: bench_nifpga(load_full_config(None), a.samples, a.batch, a.cycles),
                         CompilerNotFound, a.json, format_text)


if __name__ == "__main__":
    sys.exit(main())
