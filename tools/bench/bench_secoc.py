"""What authenticating the bus costs the firmware per cycle: signing and verifying the four frames of one 1 ms cycle
(issue 17), on both MAC backends side by side, and what the MAC allocates.

Per cycle the firmware signs the two commands (``DRV0_Command``, ``DRV1_Command``: :meth:`SecuredTx.protect`) and
verifies the two feedback frames (``DRV0_Feedback``, ``DRV1_Feedback``: :meth:`SecuredRx.check`, every step of
it: length, CRC, counter, freshness, MAC, commit). The status frames come at 100 Hz, a tenth of a verify per
node and cycle; they are timed apart and added to the budget as their share.

* **Per-cycle cost**, median and p99 [us], for the ``openssl`` backend (``cryptography``, the host's) and the
  ``python`` backend (this project's pure-Python AES, the fallback for the myRIO, where ``cryptography`` does not
  install). The two run in one process, in alternating blocks of cycles, so that both see the same machine; the
  ratio python / openssl is of figures from the same run. The collector is off while timing (as in the RT loop).
* **The 1 ms budget recomputed:** the firmware cycle of ``bench_loop`` (loopback HAL, no plant), measured in the
  same run, plus the MAC work, against the 1000 us period, as medians and as a sum of p99s (a bound, not a
  percentile of the sum).
* **Allocation:** the Python-heap peak of one sign + verify (``tracemalloc``: what the call allocates and frees),
  and, over ``growth_calls`` sign + verify pairs after warm-up, the net change of the traced Python heap, of the
  C heap (glibc's ``mallinfo2``: OpenSSL's contexts live there) and of the resident set (``/proc/self/statm``):
  what would show a leak.

    python -m mwomr.tools.bench.bench_secoc [--quick] [--cycles N] [--json] [--no-loop]

These are benchmark figures: they depend on the machine and on what else runs on it. This machine is not a myRIO
(a 667 MHz Cortex-A9); the ``python`` figures there will be several times these.
"""

from __future__ import annotations

import argparse
import ctypes
import gc
import math
import os
import statistics
import sys
import time
import tracemalloc
from array import array
from typing import Any, Sequence

from ...firmware.config import Config
from ...hal.can.secoc.cmac import BACKENDS, openssl_available
from ...hal.can.secoc.secured import SecResult, SecuredRx, SecuredTx, layout_by_id
from .output import print_figures

PERIOD_US = 1000.0  # [us] the loop period at 1 kHz (loop.period_s = 1 ms)
STATUS_SHARE = 0.1  # status frames per feedback frame (100 Hz against 1 kHz, GenMsgCycleTime 10 ms)
BLOCK = 500  # cycles per alternating block
_K_TX = bytes(range(16))
_K_RX = bytes(range(100, 116))


def _percentile(sorted_ns: Sequence[int], q: float) -> float:
    """Nearest-rank percentile of sorted samples [ns]."""
    if not sorted_ns:
        return float("nan")
    k = max(0, min(len(sorted_ns) - 1, math.ceil(q / 100.0 * len(sorted_ns)) - 1))
    return float(sorted_ns[k])


def _summary(samples_ns: Sequence[int]) -> dict[str, float]:
    ts = sorted(samples_ns)
    return {"median_us": statistics.median(ts) * 1e-3, "p99_us": _percentile(ts, 99.0) * 1e-3,
            "max_us": ts[-1] * 1e-3, "n": len(ts)}


class _FirmwareSide:
    """The firmware's secured streams for one backend, and the nodes' frames it will verify, made in advance."""

    def __init__(self, backend: str, n_frames: int) -> None:
        self.backend = backend
        self.cmd_tx = [SecuredTx(layout_by_id(0x110 + n), _K_TX, 3, backend) for n in (0, 1)]
        self.cmd_buf = [bytearray(layout_by_id(0x110 + n).length) for n in (0, 1)]
        self.fb_rx = [SecuredRx(layout_by_id(0x120 + n), _K_RX, 64, backend) for n in (0, 1)]
        self.st_rx = SecuredRx(layout_by_id(0x170), _K_RX, 64, backend)
        # The nodes' frames: genuine, in order, each with its own payload bytes.
        self.fb_frames = [self._frames(layout_by_id(0x120 + n), backend, n_frames, n) for n in (0, 1)]
        self.st_frames = self._frames(layout_by_id(0x170), backend, n_frames, 7)
        for rx in (*self.fb_rx, self.st_rx):
            rx.fresh.sync(5 << 40)
        self.i = 0
        self.i_st = 0

    @staticmethod
    def _frames(layout: Any, backend: str, n: int, salt: int) -> list[bytearray]:
        tx = SecuredTx(layout, _K_RX, 5, backend)
        out = []
        for k in range(n):
            buf = bytearray(layout.length)
            buf[2] = (k * 7 + salt) & 0xFF
            buf[3] = (k >> 3) & 0xFF
            tx.protect(buf)
            out.append(buf)
        return out

    def cycle(self) -> None:
        """One cycle's MAC work: sign both commands, verify both feedback frames (nothing else)."""
        i = self.i
        self.cmd_tx[0].protect(self.cmd_buf[0])
        self.cmd_tx[1].protect(self.cmd_buf[1])
        self.fb_rx[0].check(self.fb_frames[0][i])
        self.fb_rx[1].check(self.fb_frames[1][i])
        self.i = i + 1

    def status(self) -> None:
        self.st_rx.check(self.st_frames[self.i_st])
        self.i_st += 1


def _mallinfo_bytes() -> int | None:
    """Bytes in use on the C heap (glibc ``mallinfo2().uordblks``), or None where it is not available."""

    class _Mallinfo2(ctypes.Structure):
        _fields_ = [(name, ctypes.c_size_t) for name in
                    ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks", "fsmblks", "uordblks", "fordblks",
                     "keepcost")]

    try:
        libc = ctypes.CDLL(None)
        fn = libc.mallinfo2
    except (OSError, AttributeError):
        return None
    fn.restype = _Mallinfo2
    info = fn()
    return int(info.uordblks + info.hblkhd)


def _rss_bytes() -> int | None:
    try:
        with open("/proc/self/statm", "rb") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError):
        return None


def bench_allocation(backend: str, growth_calls: int) -> dict[str, Any]:
    """Transient peak of one sign + verify, and the net growth over ``growth_calls`` of them (module docstring)."""
    lay = layout_by_id(0x120)
    tx = SecuredTx(lay, _K_RX, 1, backend)
    rx = SecuredRx(lay, _K_RX, 64, backend)
    rx.fresh.sync(1 << 40)
    buf = bytearray(lay.length)
    for _ in range(2000):
        tx.protect(buf)
        rx.check(buf)
    gc.collect()
    tracemalloc.start()
    try:
        peaks = []
        for _ in range(50):
            base, _ = tracemalloc.get_traced_memory()
            tracemalloc.reset_peak()
            tx.protect(buf)
            rx.check(buf)
            _, peak = tracemalloc.get_traced_memory()
            peaks.append(peak - base)
    finally:
        tracemalloc.stop()
    gc.collect()
    heap0, rss0 = _mallinfo_bytes(), _rss_bytes()
    blocks0 = sys.getallocatedblocks()
    for _ in range(growth_calls):
        tx.protect(buf)
        rx.check(buf)
    gc.collect()
    heap1, rss1 = _mallinfo_bytes(), _rss_bytes()
    blocks1 = sys.getallocatedblocks()
    ok = rx.results[SecResult.OK]
    return {
        "backend": backend,
        "peak_bytes_per_sign_verify": int(statistics.median(peaks)),
        "growth_calls": growth_calls,
        "net_python_blocks": blocks1 - blocks0,
        "net_c_heap_bytes": None if heap0 is None or heap1 is None else heap1 - heap0,
        "net_rss_bytes": None if rss0 is None or rss1 is None else rss1 - rss0,
        "all_accepted": ok == 2000 + 50 + growth_calls,
    }


def bench_secoc(cycles: int = 20000, growth_calls: int = 1_000_000, loop: bool = True,
                backends: Sequence[str] = BACKENDS, cfg: Config | None = None,
                fw_cycle: dict[str, Any] | None = None) -> dict[str, Any]:
    """Time the four frames' MAC work per cycle on each backend, side by side; recompute the cycle budget.

    Parameters
    ----------
    cycles : int
        Timed cycles per backend (>= 1000), in alternating blocks of :data:`BLOCK`.
    growth_calls : int
        Sign + verify pairs for the growth check on the ``openssl`` backend (a tenth on ``python``).
    loop : bool
        Also time the firmware cycle (``bench_loop``, one pass) for the budget, unless ``fw_cycle`` is given.
    backends : sequence of str
        The backends; ``openssl`` is skipped, with the reason, where ``cryptography`` does not import.
    cfg : Config, optional
        The configuration of the firmware cycle (default: the shipped one, as ``mwomr bench`` loads it).
    fw_cycle : dict, optional
        A firmware cycle already measured in this run (``bench_loop.bench_cycle``'s result: ``mwomr bench``'s
        section (b)), used instead of timing one again.

    Returns
    -------
    dict
        ``per_cycle`` and ``status_check`` by backend, ``ratio``, ``budget``, ``allocation``, ``skipped``.
    """
    if isinstance(cycles, bool) or not isinstance(cycles, int) or cycles < 1000:
        raise ValueError(f"cycles = {cycles!r}: must be an integer >= 1000")
    if isinstance(growth_calls, bool) or not isinstance(growth_calls, int) or growth_calls < 1000:
        raise ValueError(f"growth_calls = {growth_calls!r}: must be an integer >= 1000")
    names, skipped = _available(backends)
    sides = {b: _FirmwareSide(b, cycles + 2 * BLOCK) for b in names}
    samples, st_samples = _time_sides(sides, cycles)
    _check_accepted(sides, cycles)
    per_cycle = {b: _summary(samples[b]) for b in names}
    status_check = {b: _summary(st_samples[b]) for b in names}
    # The control: fixed busy work as long as each backend's median cycle, timed back to back. Its p99 is the
    # machine's (preemption by other processes), not the MAC's: a longer piece of work is preempted more often.
    from .bench_rt import control_chunk

    control = {b: control_chunk(per_cycle[b]["median_us"] * 1e3, min(cycles, 5000)) for b in names}
    res: dict[str, Any] = {"cycles": cycles, "block": BLOCK, "per_cycle": per_cycle, "status_check": status_check,
                           "control": control, "skipped": skipped, "ratio": {},
                           "load_average_1min": os.getloadavg()[0] if hasattr(os, "getloadavg") else None,
                           "cpus": os.cpu_count()}
    if "openssl" in per_cycle and "python" in per_cycle:
        o, p = per_cycle["openssl"], per_cycle["python"]
        res["ratio"] = {"python_over_openssl_median": p["median_us"] / o["median_us"],
                        "python_over_openssl_p99": p["p99_us"] / o["p99_us"]}
    if fw_cycle is None and loop:
        fw_cycle = _firmware_cycle(cfg)
    res["budget"] = _budget(names, per_cycle, status_check, fw_cycle)
    res["allocation"] = [bench_allocation(b, growth_calls if b == "openssl" else max(1000, growth_calls // 10))
                         for b in names]
    return res


def _available(backends: Sequence[str]) -> tuple[list[str], dict[str, str]]:
    """The backends that can run here, and why each other one cannot (``openssl`` without ``cryptography``)."""
    skipped: dict[str, str] = {}
    names = []
    for b in backends:
        why = openssl_available() if b == "openssl" else None
        if why is not None:
            skipped[b] = why
        else:
            names.append(b)
    return names, skipped


def _time_sides(sides: dict[str, _FirmwareSide], cycles: int) -> tuple[dict[str, array[int]], dict[str, array[int]]]:
    """Per-cycle and per-status-check times [ns] of each side, warmed up, in alternating blocks of :data:`BLOCK`
    (so that the machine's load falls on every backend alike), with the garbage collector off."""
    samples = {b: array("q") for b in sides}
    st_samples = {b: array("q") for b in sides}
    clock = time.perf_counter_ns
    was_enabled = gc.isenabled()
    gc.collect()
    gc.disable()
    try:
        for side in sides.values():  # warm-up, untimed
            for _ in range(BLOCK):
                side.cycle()
        done = 0
        while done < cycles:
            n = min(BLOCK, cycles - done)
            for b, side in sides.items():
                out, step = samples[b], side.cycle
                for _ in range(n):
                    t0 = clock()
                    step()
                    out.append(clock() - t0)
                st, status = st_samples[b], side.status
                for _ in range(max(1, n // 10)):
                    t0 = clock()
                    status()
                    st.append(clock() - t0)
            done += n
    finally:
        if was_enabled:
            gc.enable()
    return samples, st_samples


def _check_accepted(sides: dict[str, _FirmwareSide], cycles: int) -> None:
    """Every timed feedback frame (and the warm-up's) was accepted: the bench verified what it timed."""
    for b, side in sides.items():
        accepted = sum(rx.results[SecResult.OK] for rx in side.fb_rx)
        if accepted != 2 * (cycles + BLOCK):
            raise RuntimeError(f"{b}: {accepted} feedback frames accepted of {2 * (cycles + BLOCK)}: the bench "
                               "did not verify what it timed")


def _firmware_cycle(cfg: Config | None) -> dict[str, Any]:
    """The firmware cycle for the budget, timed here (``bench_loop``, one pass) on ``cfg`` or the shipped one."""
    from . import bench_loop

    if cfg is None:
        from ..runs.config import load_host_config

        cfg = load_host_config(None)
    deltas = bench_loop.record_encoder_deltas(cfg, 13100)
    return bench_loop.bench_cycle(cfg, deltas, passes=1)


def _budget(names: Sequence[str], per_cycle: dict[str, dict[str, float]], status_check: dict[str, dict[str, float]],
            fw_cycle: dict[str, Any] | None) -> dict[str, Any]:
    """The period's budget per backend: the MAC work of a cycle (the status check at its share), and with the
    firmware cycle beside it the total and the headroom, by medians and by summed p99s."""
    budget: dict[str, Any] = {"period_us": PERIOD_US, "firmware_cycle": None, "by_backend": {}}
    if fw_cycle is not None:
        budget["firmware_cycle"] = {k: fw_cycle[k] for k in ("median_us", "p99_us", "n")}
    for b in names:
        mac_med = per_cycle[b]["median_us"] + 2 * STATUS_SHARE * status_check[b]["median_us"]
        mac_p99 = per_cycle[b]["p99_us"] + 2 * STATUS_SHARE * status_check[b]["p99_us"]
        row: dict[str, Any] = {"mac_median_us": mac_med, "mac_p99_us": mac_p99,
                               "mac_median_pct_of_period": 100.0 * mac_med / PERIOD_US}
        if fw_cycle is not None:
            tot_med = fw_cycle["median_us"] + mac_med
            tot_p99 = fw_cycle["p99_us"] + mac_p99
            row.update({"cycle_plus_mac_median_us": tot_med, "cycle_plus_mac_p99_sum_us": tot_p99,
                        "headroom_median_us": PERIOD_US - tot_med, "headroom_p99_sum_us": PERIOD_US - tot_p99})
        budget["by_backend"][b] = row
    return budget


def format_text(res: dict[str, Any]) -> str:
    """The figures of :func:`bench_secoc` for people."""
    lines = ["SecOC MAC work of one 1 ms cycle at the firmware: sign 2 commands + verify 2 feedback frames "
             f"(timer included), {res['cycles']} cycles a backend, alternating blocks of {res['block']}",
             f"  {'backend':<10}{'median us':>11}{'p99 us':>10}{'max us':>10}{'control p50/p99 us':>20}"
             "   status verify median / p99 us"]
    for b, s in res["per_cycle"].items():
        st = res["status_check"][b]
        c = res["control"][b]
        lines.append(f"  {b:<10}{s['median_us']:>11.2f}{s['p99_us']:>10.2f}{s['max_us']:>10.1f}"
                     f"{c['median_us']:>10.2f} /{c['p99_us']:>8.2f}   {st['median_us']:.2f} / {st['p99_us']:.2f}")
    lines.append(f"  (control: fixed work as long as the median cycle, the machine's own spread; load average "
                 f"{res['load_average_1min']:.1f} on {res['cpus']} CPUs)" if res["load_average_1min"] is not None
                 else "  (control: fixed work as long as the median cycle, the machine's own spread)")
    for b, why in res["skipped"].items():
        lines.append(f"  {b:<10} skipped: {why}")
    r = res["ratio"]
    if r:
        lines.append(f"  python / openssl, same run: median x{r['python_over_openssl_median']:.1f}, "
                     f"p99 x{r['python_over_openssl_p99']:.1f}")
    bud = res["budget"]
    fc = bud["firmware_cycle"]
    lines.append(f"  budget of the {bud['period_us']:.0f} us period (MAC work with the status frames' 100 Hz share"
                 + (f"; firmware cycle, loopback, median {fc['median_us']:.1f} us, p99 {fc['p99_us']:.1f} us):"
                    if fc else "):"))
    for b, row in bud["by_backend"].items():
        line = f"    {b:<8} MAC median {row['mac_median_us']:.1f} us ({row['mac_median_pct_of_period']:.1f} %)"
        if "headroom_median_us" in row:
            line += (f"; cycle + MAC median {row['cycle_plus_mac_median_us']:.1f} us, headroom "
                     f"{row['headroom_median_us']:.0f} us; sum of p99s {row['cycle_plus_mac_p99_sum_us']:.1f} us, "
                     f"headroom {row['headroom_p99_sum_us']:.0f} us")
        lines.append(line)
    lines.append("  allocation per sign + verify (tracemalloc peak) and net growth after warm-up:")
    for a in res["allocation"]:
        heap = "n/a" if a["net_c_heap_bytes"] is None else f"{a['net_c_heap_bytes']:+d} B"
        rss = "n/a" if a["net_rss_bytes"] is None else f"{a['net_rss_bytes']:+d} B"
        lines.append(f"    {a['backend']:<8} peak {a['peak_bytes_per_sign_verify']} B; over {a['growth_calls']} "
                     f"pairs: Python blocks {a['net_python_blocks']:+d}, C heap {heap}, RSS {rss}; "
                     f"all accepted: {a['all_accepted']}")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m mwomr.tools.bench.bench_secoc", description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="2000 cycles, 10^5 growth calls: checks that it runs")
    p.add_argument("--cycles", type=int, default=None, help="timed cycles per backend (default 20000)")
    p.add_argument("--growth-calls", type=int, default=None, help="sign + verify pairs of the growth check")
    p.add_argument("--no-loop", action="store_true", help="skip the firmware cycle (the budget shows MAC only)")
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    a = p.parse_args(argv)
    cycles = a.cycles if a.cycles is not None else (2000 if a.quick else 20000)
    growth = a.growth_calls if a.growth_calls is not None else (100_000 if a.quick else 1_000_000)
    return print_figures("bench_secoc", lambda: bench_secoc(cycles, growth, loop=not a.no_loop), ValueError, a.json,
                         format_text)


if __name__ == "__main__":
    raise SystemExit(main())
