"""The benchmark suite behind ``mwomr bench``: timing figures measured on the machine it runs on (medians and
percentiles, after warm-up).

(a) one law evaluation, NTSM and CSM, against the naive numpy baseline in the same run (``bench_law``);
(b) one full firmware cycle on the loopback HAL without the plant, with a per-part budget (``bench_loop``);
    the allocation line over 10,000 cycles; (b') the authenticated bus (issue 17): signing and verifying the four
    frames of a cycle on each MAC backend, median and p99, with the cycle budget recomputed (``bench_secoc``);
(c) the real-time loop at each rate on the wall clock, with the real-time settings of ``[realtime.*]``, and the
    two sleep strategies side by side (``bench_rt``);
(d) the closed-loop simulation's real-time factor for Case 2;
(e) the host-in-the-loop round trip, where a bus backend provides it;
(f) the simulated world's own cost, for every plant installed (ideal; mujoco with the physics extra): one plant
    step alone, median and p99, its real-time factor, and Case 2 in closed loop on it (wall time and real-time
    factor, the firmware included), side by side as a ratio to the ideal plant (``bench_world``);
(g) the localisation EKF (``bench_localization``): predict, a fix on time and delayed, against the budget of a
    10 us predict median; and the cycle of (b) again with ``localization.mode = "ekf"``, side by side as a ratio.
(h) the nifpga backend's register I/O per call and per cycle, NI's nifpga package against the prebound ctypes path,
    over the host's own libNiFpga.so (``bench_nifpga``; skipped with the reason without nifpga or a compiler).
(i) ARMv7 guest instructions per loop cycle of each target configuration, counted under qemu-user with the
    project's TCG plugin, and their projection to a 667 MHz Cortex-A9 (``tools/target/insn.py``; a count of the
    same inputs is reused, it repeats). Without build/armhf-root, qemu-user or a compiler: the committed baseline's
    counts, with the line saying so and why.

:func:`run_benchmarks` measures them all and returns a JSON-ready dict; :func:`format_text` writes it for people.
"""

from __future__ import annotations

import os
import platform
import time
from typing import Any, Callable, Sequence

from ...firmware.config import Config
from . import bench_loop, bench_rt, bench_secoc
from .bench_law import bench_laws


def bench_world(cfg: Config, quick: bool = False) -> dict[str, Any]:
    """(f) Every installed plant: :func:`mwomr.tools.runs.world_runs.step_cost` and Case 2 closed loop on it (the
    faithful world with the firmware's encoder matched to it), and each one's ratio to the ideal plant."""
    from ..runs.config import PLANTS, match_firmware_to_world, require_plant
    from ..runs.runner import run_case
    from ..runs.world_runs import step_cost

    out: dict[str, Any] = {"plants": [], "ratios": {}, "skipped": {}}
    for plant in PLANTS:
        try:
            require_plant(plant)
        except Exception as exc:  # noqa: BLE001 - a missing extra is reported, not raised
            out["skipped"][plant] = str(exc)
            continue
        c = match_firmware_to_world(cfg.replace({"plant": {"model": plant}}))
        row = step_cost(c, steps=2000 if quick else 20000)
        r = run_case(c, "circle", "ntsm", duration_s=3.0 if quick else None)
        row.update({"case2_wall_s": r.wall_s, "case2_simulated_s": float(r.metrics["duration_s"]),
                    "case2_rtf": float(r.metrics["duration_s"]) / r.wall_s,
                    "case2_final_state": r.metrics["final_state"]})
        out["plants"].append(row)
    base = next((p for p in out["plants"] if p["plant"] == "ideal"), None)
    for p in out["plants"]:
        if base is not None and p is not base:
            out["ratios"][f"{p['plant']} / ideal"] = {"step_median": p["step_median_us"] / base["step_median_us"],
                                                      "case2_wall": p["case2_wall_s"] / base["case2_wall_s"]}
    return out


def bench_nifpga_io(cfg: Config, quick: bool) -> dict[str, Any]:
    """(h) :func:`mwomr.tools.bench.bench_nifpga.bench_nifpga`, or ``{"skipped": why}`` without the nifpga package
    (the [myrio] extra) or a C compiler."""
    try:
        import nifpga  # noqa: F401
    except ImportError:
        return {"skipped": "NI's nifpga package is not installed (pip install 'mwomr[myrio]')"}
    from ...host_sim.nifpga_c import CompilerNotFound
    from .bench_nifpga import bench_nifpga

    try:
        return bench_nifpga(cfg, samples=20 if quick else 200, batch=50, cycles=200 if quick else 2000)
    except CompilerNotFound as exc:
        return {"skipped": str(exc)}


def bench_insn(quick: bool, say: Callable[[str], None]) -> dict[str, Any]:
    """(i) :func:`mwomr.tools.target.insn.count_all` over every configuration, or ``{"skipped": why}``.

    A count does not depend on the machine's load, so ``--quick`` counts as the full run does; it skips (with the
    line) only where there is no armhf root, as there is none before ``tools/target/armv7.sh`` has run."""
    from ..target import insn

    why = None
    if not (insn.DEFAULT_ROOT / "usr" / "bin" / "python3").exists():
        why = f"no armhf root at {insn.DEFAULT_ROOT} (bash tools/target/armv7.sh builds it, as root)"
    else:
        try:
            return insn.count_all(list(insn.CONFIGS), insn.DEFAULT_CYCLES, say=say)
        except insn.Unavailable as exc:
            why = str(exc)
    try:  # no count here: the committed baseline's, said so
        report = insn.report_from_baseline()
    except insn.BaselineError as exc:
        return {"skipped": f"{why}; and no baseline ({exc})"}
    report["source"] = f"{report['source']}, not counted now: {why}"
    return report


def scheduling_notice(settings: Any) -> str | None:
    """What the real-time sections (c)-(e) change in this process's scheduling while they run, from
    ``[realtime.*]``; None when they change nothing. Each step is undone afterwards, and skipped with its reason
    where this user may not take it (firmware/rt/realtime.py)."""
    steps = []
    if settings.priority > 0:
        steps.append(f"SCHED_FIFO priority {settings.priority} (realtime.priority)")
    if settings.mlock:
        steps.append("mlockall of the whole process (realtime.mlock)")
    if settings.cpu_dma_latency_us >= 0:
        steps.append(f"/dev/cpu_dma_latency = {settings.cpu_dma_latency_us} us, no deep CPU idle states "
                     "(realtime.cpu_dma_latency_us)")
    if settings.cpu >= 0:
        steps.append(f"pinned to CPU {settings.cpu} (realtime.cpu)")
    if settings.timer_slack_ns > 0:
        steps.append(f"timer slack {settings.timer_slack_ns} ns (realtime.timer_slack_ns)")
    if settings.gc_mode != "enabled":
        steps.append(f"garbage collector {settings.gc_mode} (realtime.gc_mode)")
    if not steps:
        return None
    return ("the real-time sections (c)-(e) change this process's scheduling while they run: " + "; ".join(steps)
            + ". Each is undone afterwards, and skipped with the reason where not permitted; set them in --config "
            "to change this.")


def fault_parts(res: dict[str, Any]) -> list[str]:
    """The parts of a benchmark whose closed loop ended in FAULT (their timing figures describe a stopped loop)."""
    out = []
    states = (res.get("cycle") or {}).get("states") or []
    if "FAULT" in states:
        out.append("(b) firmware cycle")
    for r in res.get("realtime_loop") or []:
        if r.get("final_state") == "FAULT":
            out.append(f"(c) real-time loop at {r['rate_hz']:g} Hz ({r.get('fault_reason')})")
    h = res.get("hil") or {}
    if h.get("available") and h.get("final_state") == "FAULT":
        out.append(f"(e) host-in-the-loop ({h.get('fault_reason')})")
    for r in (res.get("world") or {}).get("plants") or []:
        if r.get("case2_final_state") == "FAULT":
            out.append(f"(f) Case 2 on the {r['plant']} plant")
    return out


def bench_localization(cfg: Config, quick: bool, deltas: Sequence[int], cycle: dict[str, Any]) -> dict[str, Any]:
    """(g) The EKF's calls (:func:`mwomr.tools.bench.bench_localization.bench_localization`), and the cycle of (b)
    on the same recording with ``localization.mode = "ekf"``. The replay steps no world, so no fix arrives there:
    the covariance bounds are lifted (else the growing covariance would slow and stop the replayed loop) and the
    cycle is timed with its predict and an empty fix poll; a fix's update (``fix_delay_*``) comes on top of one
    cycle in 125 (8 Hz at 1 kHz)."""
    from .bench_localization import bench_localization as calls

    out = calls(cfg, samples=2000 if quick else 20000)
    ekf = cfg.replace({"localization": {"mode": "ekf", "slow_position_std_m": 100.0, "stop_position_std_m": 100.0,
                                        "slow_heading_std_rad": 3.1416, "stop_heading_std_rad": 3.1416}})
    c = bench_loop.bench_cycle(ekf, deltas, passes=1 if quick else 5)
    out["cycle_ekf"] = c
    out["cycle_ekf_over_dead_reckoning"] = c["median_us"] / cycle["median_us"]
    return out


def run_benchmarks(
    cfg: Config,
    quick: bool = False,
    duration: float = 60.0,
    compare: float = 20.0,
    rates: Sequence[float] = (1000.0, 2000.0),
    say: Callable[[str], None] = bench_rt.log_stderr,
) -> dict[str, Any]:
    """Run sections (a) to (g) and return their figures.

    Parameters
    ----------
    cfg : Config
        Full configuration (its ``[realtime.*]`` settings apply to the real-time loop).
    quick : bool
        Few samples and short runs: checks that the benchmarks run; the figures are indicative only.
    duration : float
        Seconds of real-time loop per rate [s].
    compare : float
        Seconds per rate of the sleep-strategy comparison, half each [s]; 0 skips it.
    rates : sequence of float
        Real-time loop rates [Hz].
    say : callable
        Gets a line as each phase starts (default: stderr, so that JSON on stdout stays clean).

    Returns
    -------
    dict
        ``machine``, ``law``, ``cycle``, ``parts``, ``control_chunk``, ``allocation``, ``noise_floor``,
        ``realtime_loop``, ``sleep_comparison``, ``rtf``, ``hil``, ``world``, ``localization``, ``scheduling`` (what
        the real-time sections change, :func:`scheduling_notice`), ``faults`` (:func:`fault_parts`) and ``wall_s``,
        as
        :func:`format_text` reads them.
    """
    from ...firmware.rt.realtime import RealtimeSettings

    t_start = time.perf_counter()
    settings = RealtimeSettings.from_config(cfg)
    notice = scheduling_notice(settings)
    if notice is not None:
        say(notice)

    res: dict[str, Any] = {
        "machine": {"python": platform.python_version(), "implementation": platform.python_implementation(),
                    "processor": platform.machine(), "system": platform.system(), "cpus": os.cpu_count(),
                    "quick": quick},
    }
    say("(a) law evaluation")
    res["law"] = bench_laws(cfg, samples=2000 if quick else 50000)

    say("(b) firmware cycle without the plant")
    deltas = bench_loop.record_encoder_deltas(cfg, 13100 if quick else 20000)
    cycle = bench_loop.bench_cycle(cfg, deltas, passes=1 if quick else 5)
    res["cycle"] = cycle
    res["parts"] = bench_loop.bench_parts(cfg, deltas, snapshots=10 if quick else 50,
                                          calls_per_snapshot=200 if quick else 1000)
    res["control_chunk"] = bench_rt.control_chunk(cycle["median_us"] * 1e3, 5000 if quick else 50000)
    res["allocation"] = bench_loop.bench_allocation(cfg, deltas, cycles=10000)
    say("(b') the authenticated bus: signing and verifying a cycle's four frames")
    # Issue 17: the per-cycle SecOC cost on each MAC backend, the cycle budget recomputed with section (b)'s cycle.
    res["secoc"] = bench_secoc.bench_secoc(2000 if quick else 20000, 10**5 if quick else 10**6, fw_cycle=cycle)

    say("(c) machine noise floor")
    res["noise_floor"] = bench_rt.noise_floor(0.2 if quick else 2.0, settings)
    res["realtime_loop"] = []
    for rate in rates:
        say(f"(c) real-time loop at {rate:g} Hz for {duration:g} s ({settings.sleep})")
        res["realtime_loop"].append(bench_rt.bench_realtime_loop(cfg, rate, duration, settings))
    res["sleep_comparison"] = []
    if compare > 0:
        for rate in rates:
            say(f"(c) sleep strategies side by side at {rate:g} Hz for {compare:g} s")
            res["sleep_comparison"].append(
                bench_rt.compare_sleep(cfg, rate, compare, settings, chunk_s=0.5 if quick else 1.0))

    say("(d) simulation real-time factor, Case 2")
    res["rtf"] = bench_rt.bench_rtf(cfg, runs=3, duration_s=3.0 if quick else None)
    hil_s = 3.0 if quick else 30.0
    say(f"(e) host-in-the-loop round trip over udp_multicast for {hil_s:g} s")
    res["hil"] = bench_rt.bench_hil(cfg, hil_s)
    say("(f) the simulated world: plant step cost and real-time factor, Case 2 closed loop, per plant")
    res["world"] = bench_world(cfg, quick)
    say("(g) the localisation EKF, and the cycle with localization.mode = ekf")
    res["localization"] = bench_localization(cfg, quick, deltas, cycle)
    say("(h) the nifpga backend's register I/O: nifpga's wrapper against prebound ctypes")
    res["nifpga_io"] = bench_nifpga_io(cfg, quick)
    say("(i) ARMv7 instructions per loop cycle under qemu-user, and the Cortex-A9 projection")
    res["insn"] = bench_insn(quick, say)
    res["scheduling"] = notice
    res["faults"] = fault_parts(res)
    res["wall_s"] = time.perf_counter() - t_start
    return res


# -- the text report ----------------------------------------------------------------------------------------------
def format_text(res: dict[str, Any]) -> str:
    """The figures of :func:`run_benchmarks` as readable tables with units: one named step per section."""
    out = _text_header(res)
    out += _text_law(res["law"])
    out += _text_cycle(res)
    if res.get("secoc") is not None:
        out += [bench_secoc.format_text(res["secoc"]).rstrip("\n"), ""]
    out += _text_realtime(res)
    out += _text_rtf_and_hil(res["rtf"], res["hil"])
    out += _text_world(res.get("world"))
    out += _text_later_sections(res)
    out.append("")
    if res.get("faults"):
        out.append("FAULT in: " + "; ".join(res["faults"]))
    out.append(f"{res['wall_s']:.0f} s in all")
    return "\n".join(out)


def _text_header(res: dict[str, Any]) -> list[str]:
    """The machine line, the scheduling notice and the parts that ended in FAULT."""
    m = res["machine"]
    out = [f"mwomr bench on {m['implementation']} {m['python']}, {m['system']} {m['processor']}, {m['cpus']} CPUs"
           + (" (QUICK: few samples, figures indicative only)" if m["quick"] else "")]
    if res.get("scheduling"):
        out.append(f"note: {res['scheduling']}")
    if res.get("faults"):
        out.append("FAULT: these parts' closed loop ended in FAULT, so their figures describe a stopped loop: "
                   + "; ".join(res["faults"]))
    out.append("")
    return out


def _text_law(law: dict[str, Any]) -> list[str]:
    """(a): one law evaluation per law, and the naive baseline's ratio."""
    out = ["(a) one law evaluation, kinematics included (per call, timer overhead included)",
           f"  {'law':<22}{'median us':>10}{'p99 us':>10}{'max us':>10}{'n':>8}"]
    for name in ("ntsm", "csm", "naive_ntsm"):
        r = law[name]
        out.append(f"  {name:<22}{r['median_us']:>10.2f}{r['p99_us']:>10.2f}{r['max_us']:>10.1f}{r['n']:>8}")
    out.append(f"  naive baseline / firmware NTSM (medians, same run): {law['ratio']['naive_over_ntsm']:.1f} x")
    out.append("")
    return out


def _text_cycle(res: dict[str, Any]) -> list[str]:
    """(b): the firmware cycle beside fixed work of the same length, its budget by part, its allocation."""
    from .bench_loop import PARTS

    c, k, p, a = res["cycle"], res["control_chunk"], res["parts"], res["allocation"]
    return [
        "(b) one firmware cycle, loop.step() on the loopback HAL, the plant replayed outside the timed region",
        f"  {'':<22}{'median us':>10}{'p99 us':>10}{'p99.9 us':>10}{'max us':>10}{'n':>8}",
        f"  {'cycle':<22}{c['median_us']:>10.2f}{c['p99_us']:>10.2f}{c['p999_us']:>10.2f}{c['max_us']:>10.1f}"
        f"{c['n']:>8}",
        f"  {'fixed work, same length':<22}{k['median_us']:>10.2f}{k['p99_us']:>10.2f}{k['p999_us']:>10.2f}"
        f"{k['max_us']:>10.1f}{k['n']:>8}   <- the machine's own spread",
        f"  final states {', '.join(c['states'])}; exceptions {c['exceptions']}; timer overhead "
        f"{c['timer_overhead_ns']:.0f} ns",
        "  budget, each part timed in isolation on states of the run (median us, timer overhead removed):",
        "  " + "".join(f"{name:>12}" for name in PARTS) + f"{'sum':>10}{'rest':>10}{'cycle':>10}",
        "  " + "".join(f"{p[name]['median_us']:>12.2f}" for name in PARTS)
        + f"{p['sum_median_us']:>10.2f}{p['rest_us']:>10.2f}{p['cycle_median_us']:>10.2f}",
        "  (cycle: the median of the cycles run between the parts' pauses, same minutes; rest = cycle - sum: the",
        "  safety checks, the calls between the parts, and the cost of running them in sequence, cache included)",
        f"  allocation over {a['cycles']} steady-state cycles: {a['net_traced_bytes']} B net traced "
        f"(firmware/, hal/), {a['net_gc_objects']} net gc-tracked objects, containers "
        + ", ".join(f"{t} {n:+d}" for t, n in a["net_containers"].items()) + f"; state {a['state']}",
        "",
    ]


def _text_realtime(res: dict[str, Any]) -> list[str]:
    """(c): the noise floor, the real-time loop per rate with its stall probe, the sleep strategies."""
    nf = res["noise_floor"]
    out = [f"(c) noise floor (a spin loop doing nothing, real-time settings on): {nf['gaps_per_s']:.0f} gaps/s over "
           f"{nf['threshold_us']:g} us, {nf['gaps_over_50us_per_s']:.0f}/s over 50 us, "
           f"{nf['gaps_over_1ms_per_s']:.1f}/s over 1 ms, max {nf['max_gap_us']:.0f} us, "
           f"{100 * nf['lost_fraction']:.1f} % of the time lost",
           "    real-time loop, closed loop of Case 2 (firmware cycle + plant step), wake-up lateness after warm-up",
           f"  {'rate':>8}{'sleep':>12}{'s':>6}{'p50 us':>9}{'p99 us':>9}{'p99.9 us':>10}{'max us':>9}"
           f"{'overruns':>10}{'exec p50':>10}{'exec p99.9':>12}{'CPU %':>7}  state"]
    for r in res["realtime_loop"]:
        la, ex = r["lateness"], r["cycle_exec"]
        out.append(f"  {r['rate_hz']:>6.0f}Hz{r['sleep']:>12}{r['duration_s']:>6.0f}{la['p50_us']:>9.1f}"
                   f"{la['p99_us']:>9.1f}{la['p999_us']:>10.1f}{la['max_us']:>9.0f}{r['overruns']:>10}"
                   f"{ex['p50_us']:>10.1f}{ex['p999_us']:>12.1f}{100 * r['cpu_share']:>7.1f}  {r['final_state']}"
                   + (f" ({r['fault_reason']} at {r['fault_at_s']:.1f} s)" if r["fault_at_s"] is not None else ""))
    out += [_text_stall_probe(r) for r in res["realtime_loop"]]
    if res["realtime_loop"]:
        out.append("  real-time settings: "
                   + "; ".join(f"{k}: {v}" for k, v in res["realtime_loop"][0]["realtime"].items()))
    for cmp_ in res["sleep_comparison"]:
        out += _text_sleep_comparison(cmp_)
    out.append("")
    return out


def _text_stall_probe(r: dict[str, Any]) -> str:
    """One real-time rate's host stall probe (cyclictest beside the loop), or why there was none."""
    sp = r.get("stall_probe") or {}
    if not sp.get("available"):
        return f"  {r['rate_hz']:>6.0f}Hz host stall probe: none ({sp.get('why')})"
    att = sp.get("fault")
    blame = "" if att is None else (
        "; the FAULT coincided with a host stall over the ride-through" if att["host_stall"]
        else "; NO host stall over the ride-through coincided with the FAULT")
    return (f"  {r['rate_hz']:>6.0f}Hz host stall probe (cyclictest, SCHED_FIFO {sp['priority']}): max "
            f"{sp['max_us']} us over {sp['samples']} wake-ups (the loop's own max {r['loop_max_lateness_us']:.0f}"
            f" us){blame}")


def _text_sleep_comparison(cmp_: dict[str, Any]) -> list[str]:
    """The two sleep strategies side by side at one rate, and their ratio."""
    out = [f"  sleep strategies side by side at {cmp_['rate_hz']:g} Hz, alternating {cmp_['chunk_s']:g} s chunks:"]
    for how in ("sleep_spin", "nanosleep"):
        la = cmp_[how]["lateness"]
        out.append(f"    {how:<12} p50 {la['p50_us']:7.1f}  p99 {la['p99_us']:7.1f}  p99.9 {la['p999_us']:7.1f}  max "
                   f"{la['max_us']:7.0f} us; overruns {cmp_[how]['overruns']}; "
                   f"CPU {100 * cmp_[how]['cpu_share']:.1f} %")
    rt = cmp_["ratio_nanosleep_over_sleep_spin"]
    out.append(f"    nanosleep / sleep_spin: p50 {rt['p50_us']:.2f}, p99 {rt['p99_us']:.2f}, "
               f"p99.9 {rt['p999_us']:.2f}; lower p99: {cmp_['better_p99']}")
    return out


def _text_rtf_and_hil(f: dict[str, Any], h: dict[str, Any]) -> list[str]:
    """(d) the lockstep simulation's real-time factor and (e) the host-in-the-loop round trip."""
    out = [f"(d) Case 2 simulation in lockstep: {f['median']:.1f} simulated s per wall s (median of "
           f"{len(f['runs'])} runs of {f['simulated_s']:g} s: {f['runs']})"]
    if not h["available"]:
        out.append(f"(e) host-in-the-loop round trip: not available: {h['reason']}")
        return out
    rt = h["round_trip_us"] or {}
    out.append(f"(e) host-in-the-loop, {h['duration_s']:g} s real time over {h['bus']}: command-to-feedback round "
               f"trip p50 {rt.get('p50', float('nan')):.0f} us, p99 {rt.get('p99', float('nan')):.0f} us, "
               f"max {rt.get('max', float('nan')):.0f} us; fresh feedback {100 * h['fresh_fraction']:.2f} %, "
               f"stale cycles {h['stale_cycles']}, final {h['final_state']} ({h['fault_reason']})")
    return out


def _text_world(wd: dict[str, Any] | None) -> list[str]:
    """(f): each plant's step cost and its Case 2 closed loop, the ratios to the ideal plant, what was skipped."""
    if not wd:
        return []
    out = ["(f) the simulated world, per plant: one plant step alone (open loop), and Case 2 in closed loop on it",
           f"  {'plant':<8}{'step p50 us':>12}{'step p99 us':>12}{'plant RTF':>11}{'case 2 wall s':>15}"
           f"{'case 2 RTF':>12}{'state':>9}"]
    for r in wd["plants"]:
        out.append(f"  {r['plant']:<8}{r['step_median_us']:>12.1f}{r['step_p99_us']:>12.1f}{r['rtf']:>11.1f}"
                   f"{r['case2_wall_s']:>15.2f}{r['case2_rtf']:>12.1f}{r['case2_final_state']:>9}")
    for name, ratio in wd.get("ratios", {}).items():
        out.append(f"  {name}: step {ratio['step_median']:.1f} x, Case 2 wall {ratio['case2_wall']:.2f} x the ideal "
                   "plant's")
    for name, why in wd.get("skipped", {}).items():
        out.append(f"  {name}: not measured: {why}")
    return out


def _text_later_sections(res: dict[str, Any]) -> list[str]:
    """(g) the localisation EKF, (h) the nifpga register I/O and (i) the ARMv7 instruction counts, where present."""
    out: list[str] = []
    lo = res.get("localization")
    if lo:
        from .bench_localization import format_text as loc_text

        c = lo["cycle_ekf"]
        out += ["(g) " + loc_text(lo),
                f"  cycle with localization.mode = ekf (no fix in the replay): median {c['median_us']:.2f} us, p99 "
                f"{c['p99_us']:.2f} us, {lo['cycle_ekf_over_dead_reckoning']:.2f} x the dead-reckoning cycle of "
                f"(b); final states {', '.join(c['states'])}"]
    nio = res.get("nifpga_io")
    if nio:
        if "skipped" in nio:
            out.append(f"(h) nifpga register I/O: not measured: {nio['skipped']}")
        else:
            from .bench_nifpga import format_text as nio_text

            out += ["(h) nifpga register I/O per call and per cycle, over the host's libNiFpga.so (memory mode) [us]",
                    "  " + nio_text(nio).replace("\n", "\n  ")]
    ins = res.get("insn")
    if ins:
        if isinstance(ins.get("skipped"), str):  # the whole section; a report holds a dict of skips
            out.append(f"(i) ARMv7 instructions per cycle: not counted: {ins['skipped']}")
        else:
            from ..target.insn import format_text as insn_text

            out.append("(i) " + insn_text(ins).replace("\n", "\n  ").lstrip())
    return out
