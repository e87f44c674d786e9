"""The closed-loop localisation study (issue 13, phase 2a): the law on the EKF's pose against the law on dead reckoning.

    python -m mwomr.tools.studies.localization_study --duration 60 --plot out/localization.png --json out/loc.json
    python -m mwomr.tools.studies.localization_study --duration 60 --fault lost --fault-start 20 --fault-duration 5
    python -m mwomr.tools.studies.localization_study --duration 60 --transport serial   # fixes over a pty
    python -m mwomr.tools.studies.localization_study --duration 60 --transport can      # BCN_Fix on the CAN HAL
    python -m mwomr.tools.studies.localization_study --duration 60 --transport nifpga   # nifpga HAL, pty

Each (case, law, seed) is run twice on the same world (``plant.model``, MuJoCo by default, with
``encoder.counts_per_rev`` set to that world's 3200 as ``tools/runs/world_runs.py`` does) and the same seed, as
``mwomr run`` assembles the loop (the firmware app, the loopback HAL): once with ``localization.mode =
"dead_reckoning"`` (the paper's loop) and once with ``"ekf"``, where the world's beacon sensor
(``host_sim/beacons.py``, measuring the true pose) reaches the firmware through ``Hal.read_position_fix`` and the
law sees the fused estimate. Everything is read from the loop's own telemetry (the ``true_*`` columns are the
world's pose; ``x_m, y_m`` the dead reckoning's in both modes; ``est_*`` the EKF's).

Reported per pair (position errors as distances; "ss" = RMS over the last half, as ``tools/runs/metrics.py``
defines steady state):

* ``dr_true_ss``, ``ekf_true_ss``: the **true tracking error** |Q_r - Q_true| of each run, and their ratio (the
  issue's Done-when: at most 1/3);
* ``ekf_est_ss``, ``ekf_est_max``: the EKF run's estimation error |Q_est - Q_true| (max after the first second),
  against twice the fix noise (``localization.fix_position_std_m``, the noise of the fused pair) and twice the
  per-beacon noise (``beacons.position_noise_std_m``, the product's documented +/- 2 cm taken as 2 sigma);
* ``ekf_true_max``: the EKF run's largest true tracking error after the start-up transient (``--settle``);
* ``dr_own_tracking_ss``, ``ekf_own_tracking_ss``: each law's tracking error against the pose it sees (the
  dead-reckoned one, the EKF's): what the law itself leaves, whatever the pose is worth;
* ``ekf_drift_final``: the EKF run's own dead reckoning at the end (what it would have drifted to), and
  ``dr_true_final``: the DR run's true error at the end.

``--transport serial`` sends the ekf run's fixes as the beacon system's packets through a pseudo-terminal, read by
the HAL's serial receiver (``firmware/beacon_serial.py``), as on the myRIO's UART; ``serial_parser`` then gives what
the parser counted. One run with the EKF: ``mwomr run --localization ekf`` (docs/localization.md).

With a beacon fault (``--fault``), the EKF run also reports the fault window's figures (:func:`fault_figures`):
the estimation error in the window and in the 5 s after, when ``LOC_DEAD_RECKONING``, SLOW and STOP came up and
went. ``--slip`` adds the wheel slip statistics of the dead-reckoning run (:func:`slip_statistics`), the
measurement behind ``localization.slip_fraction``:

    python -m mwomr.tools.studies.localization_study --duration 60 --cases circle lateral --laws ntsm --slip
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any, Optional, Sequence

import numpy as np

from ...firmware.config import Config, ConfigError
from ...firmware.localization import LOC_DEAD_RECKONING, LOC_SLOW, LOC_STOP
from ...firmware.references import make_reference
from ...firmware.rt.app import assemble, close_hal
from ...firmware.rt.telemetry import COL, N_COLS
from ...hal import make_hal
from ...host_sim.beacons import FAULT_KINDS
from ...host_sim.world import make_world
from ..runs.config import load_full_config, wire_beacons

CASES = ("lateral", "circle")
LAWS = ("ntsm", "csm", "ntsm-smooth")
MODES = ("dead_reckoning", "ekf")
TRANSPORTS = ("direct", "serial", "can", "nifpga")


class _Rows:
    """A telemetry sink into one preallocated float64 array (the ring's blocks copied as they come)."""

    def __init__(self, n: int) -> None:
        self.a = np.full((n, N_COLS), np.nan)
        self.n = 0

    def write_block(self, block: memoryview, rows: int) -> None:
        self.a[self.n:self.n + rows] = np.frombuffer(block, dtype=np.float64).reshape(rows, N_COLS)
        self.n += rows

    def __call__(self, row: Sequence[float]) -> None:  # the ring's one-row path (not used with write_block)
        self.a[self.n] = row
        self.n += 1


def run_mode(cfg: Config, case: str, law: str, seed: int, duration_s: float, mode: str,
             transport: str = "direct") -> tuple[np.ndarray, Any]:
    """One closed-loop run; its telemetry (rows x N_COLS) and the loop.

    ``transport``: how the ekf run's fixes reach the HAL: ``"direct"`` (the world hands them over) or ``"serial"``
    (the beacon system's packets through a pty, read by the HAL's serial receiver: ``host_sim/serial_beacon.py``).
    """
    key = "lateral_duration_s" if case == "lateral" else "circle_duration_s"
    cfg = wire_beacons(cfg.replace({"reference": {key: duration_s}, "localization": {"mode": mode}}))
    reference = make_reference(case, cfg)
    world = make_world(cfg, seed, reference.start_pose)
    line = None
    hal_cfg = cfg
    if transport in ("serial", "nifpga") and mode == "ekf":
        from ...host_sim.serial_beacon import attach_serial_beacon

        hal_cfg, line = attach_serial_beacon(world, cfg, seed)
    closers: list[Any] = []
    try:
        factory = _hal_factory(transport, world, closers)
        app = assemble(hal_cfg, reference, law=law, hal_factory=factory, realtime=False, duration_s=duration_s)
        sink = _Rows(app.n_cycles)
        try:
            app.loop.run(app.n_cycles, consumer=sink)
        finally:
            close_hal(app.hal)
    finally:
        if line is not None:
            line.close()
        for close in closers:
            close()
    return sink.a[:sink.n], app.loop


def _with_truth(hal: Any, world: Any) -> Any:
    """``hal`` (can, nifpga: no view of the plant on a robot) given the in-process world's true pose for the
    telemetry's ``true_*`` columns, as the loopback HAL has it: the study's figures are true errors."""

    def read_truth(out: Any) -> bool:
        world.read_truth(out)
        return True

    hal.has_truth = True
    hal.read_truth = read_truth
    return hal


def _hal_factory(transport: str, world: Any, closers: list[Any]) -> Any:
    """The HAL of ``transport``: the loopback HAL on ``world`` (``direct``, ``serial``); the CAN HAL on an
    in-process virtual bus with the simulated driver nodes and their beacon node on ``world`` in lockstep
    (``can``: the fixes travel as ``BCN_Fix`` frames, ``hal/can/fixes.py``); or the nifpga HAL on the in-repo
    fake myRIO around ``world`` (``nifpga``: the FPGA registers, the fixes over the pty as on the UART)."""
    if transport in ("direct", "serial"):
        return lambda c, clock: make_hal("loopback", c, clock, world=world)
    if transport == "can":
        import os

        import can

        from ...hal.can.backend import CanHal
        from ...hal.can.secoc.endpoints import fw_receive_ids, node_receive_ids
        from ...host_sim.driver_node import DriverNodes

        def build_can(c: Config, clock: Any) -> Any:
            def flt(ids: Sequence[int]) -> list[dict[str, Any]]:
                return [{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in ids]

            channel = f"loc-study-{os.getpid()}-{time.monotonic_ns()}"
            fw_bus = can.Bus(interface="virtual", channel=channel,
                             can_filters=flt(fw_receive_ids(False, bool(c.can.beacon_frame))))
            node_bus = can.Bus(interface="virtual", channel=channel, can_filters=flt(node_receive_ids(False)))
            closers.extend((fw_bus.shutdown, node_bus.shutdown))
            nodes = DriverNodes(c, node_bus, world, mode="lockstep")
            nodes.poll(0.0)  # the first heartbeat
            return _with_truth(CanHal(c, clock, bus=fw_bus, pump=nodes.poll), world)

        return build_can
    if transport == "nifpga":
        import os
        import tempfile

        from ...host_sim.fake_nifpga import FakeMyRio, FakeNifpga

        def build_nifpga(c: Config, clock: Any) -> Any:
            d = tempfile.TemporaryDirectory(prefix="mwomr-loc-nifpga-")
            closers.append(d.cleanup)
            bitfile = os.path.join(d.name, "NiFpga_MyRio1900Fpga60.lvbitx")
            open(bitfile, "w").close()  # the fake opens the file and does not parse it
            c = c.replace({"nifpga": {"bitfile": bitfile, "lock_file": os.path.join(d.name, "nifpga.lock")}})
            return _with_truth(make_hal("nifpga", c, clock, nifpga_module=FakeNifpga(FakeMyRio(world))), world)

        return build_nifpga
    raise ValueError(f"transport {transport!r}")


def _dist(tel: np.ndarray, a: tuple[str, str], b: tuple[str, str]) -> np.ndarray:
    d: np.ndarray = np.hypot(tel[:, COL[a[0]]] - tel[:, COL[b[0]]], tel[:, COL[a[1]]] - tel[:, COL[b[1]]])
    return d


REF, TRUE, DR, EST = ("xr_m", "yr_m"), ("true_x_m", "true_y_m"), ("x_m", "y_m"), ("est_x_m", "est_y_m")


def run_pair(cfg: Config, case: str, law: str, seed: int, duration_s: float, settle_s: float = 5.0,
             every: int = 10, transport: str = "direct", slip: bool = False) -> dict[str, Any]:
    """Both modes on the same world and seed; the figures of the module docstring and decimated series.
    ``transport``: the ekf run's fix path (:func:`run_mode`); ``slip``: add the dead-reckoning run's
    :func:`slip_statistics` (``slip_*``); a beacon fault in ``cfg`` adds :func:`fault_figures` (``fault_*``)."""
    out: dict[str, Any] = {"case": case, "law": law, "seed": seed, "duration_s": duration_s,
                           "plant": str(cfg.plant.model), "beacon_fault": str(cfg.beacons.fault),
                           "transport": transport}
    fix_std = float(cfg.localization.fix_position_std_m)
    beacon_std = float(cfg.beacons.position_noise_std_m)
    series: dict[str, np.ndarray] = {}
    for mode in MODES:
        t0 = time.perf_counter()
        tel, loop = run_mode(cfg, case, law, seed, duration_s, mode, transport)
        wall = time.perf_counter() - t0
        t = tel[:, COL["t_s"]]
        half = t >= 0.5 * t[-1]
        e_true = _dist(tel, REF, TRUE)
        tag = "dr" if mode == "dead_reckoning" else "ekf"
        out[f"{tag}_final_state"] = loop.safety.state.name
        out[f"{tag}_fault_reason"] = loop.safety.reason.name
        out[f"{tag}_wall_s"] = wall
        out[f"{tag}_true_ss_rms_m"] = float(np.sqrt(np.mean(e_true[half] ** 2)))
        out[f"{tag}_true_final_m"] = float(e_true[-1])
        out[f"{tag}_true_max_after_settle_m"] = float(e_true[t >= settle_s].max())
        # the law's own tracking error: reference minus the pose it sees (dead-reckoned, or the EKF's)
        seen = DR if mode == "dead_reckoning" else EST
        out[f"{tag}_own_tracking_ss_rms_m"] = float(np.sqrt(np.mean(_dist(tel, REF, seen)[half] ** 2)))
        series["t_s"] = t[::every]
        series[f"{tag}_true_m"] = e_true[::every]
        if slip and mode == "dead_reckoning":
            out.update(slip_from_telemetry(cfg, tel))
        if mode == "ekf":
            e_est = _dist(tel, EST, TRUE)
            e_drift = _dist(tel, DR, TRUE)
            lf = tel[:, COL["loc_flags"]].astype(int)
            st = loop.loc.status
            out.update({
                "ekf_est_ss_rms_m": float(np.sqrt(np.mean(e_est[half] ** 2))),
                "ekf_est_max_after_1s_m": float(e_est[t >= 1.0].max()),
                "ekf_drift_final_m": float(e_drift[-1]),
                "ekf_drift_ss_rms_m": float(np.sqrt(np.mean(e_drift[half] ** 2))),
                "ekf_pos_std_ss_mean_m": float(np.mean(tel[half, COL["loc_pos_std_m"]])),
                "fixes_accepted": st.accepted, "fixes_gated": st.gated, "fixes_refused": st.refused,
                "dead_reckoning_share": float(np.mean((lf & LOC_DEAD_RECKONING) > 0)),
                "slow_share": float(np.mean((lf & LOC_SLOW) > 0)),
                "ref_lag_final_s": float(loop.ref_lag_s),
            })
            rx = loop.hal.beacon_serial  # every HAL's (Hal.beacon_serial): None without localization.serial_device
            if rx is not None:  # the serial transport: what the parser counted
                out["serial_parser"] = dict(rx.parser.stats)
            # Only the CAN HAL has a beacon frame queue, and _hal_factory builds it for the can transport alone.
            bus = loop.hal.bus_fixes if transport == "can" else None
            if bus is not None:  # the can transport: the beacon frames the CAN HAL checked and queued
                out["can_fixes"] = bus.stats()
            if str(cfg.beacons.fault) != "none":
                b = cfg.beacons
                out.update(fault_figures(t, e_est, lf, float(b.fault_start_s), float(b.fault_duration_s),
                                         2.0 * fix_std))
            series["ekf_est_m"] = e_est[::every]
            series["ekf_drift_m"] = e_drift[::every]
            series["ekf_pos_std_m"] = tel[::every, COL["loc_pos_std_m"]]
    out["true_ss_ratio_ekf_over_dr"] = out["ekf_true_ss_rms_m"] / out["dr_true_ss_rms_m"]
    out["ekf_est_max_over_2_fix_std"] = out["ekf_est_max_after_1s_m"] / (2.0 * fix_std)
    out["ekf_est_max_over_2_beacon_std"] = out["ekf_est_max_after_1s_m"] / (2.0 * beacon_std)
    out["ekf_true_max_over_2_beacon_std"] = out["ekf_true_max_after_settle_m"] / (2.0 * beacon_std)
    out["series"] = series
    return out


def fault_figures(ts: np.ndarray, e: np.ndarray, flags: np.ndarray, start_s: float, duration_s: float,
                  bound_m: float) -> dict[str, Any]:
    """The beacon fault window [``start_s``, ``start_s + duration_s``) of an EKF run: the estimation error ``e``
    [m] at its largest in the window and in the 5 s after, when ``LOC_DEAD_RECKONING`` came up and went, when SLOW
    and STOP were first requested, and from when the error stayed under ``bound_m`` [m] (``ts`` [s], ``flags``:
    the telemetry's ``loc_flags``)."""
    t0, t1 = start_s, start_s + duration_s
    inside = (ts >= t0) & (ts < t1)
    after = (ts >= t1) & (ts < t1 + 5.0)
    dr = (flags & LOC_DEAD_RECKONING) > 0
    on = ts[(ts >= t0) & dr]
    off = ts[(ts >= t1) & ~dr]
    above = ts[(ts >= t1) & (e > bound_m)]
    slow = ts[(ts >= t0) & ((flags & LOC_SLOW) > 0)]
    stop = ts[(ts >= t0) & ((flags & LOC_STOP) > 0)]
    return {
        "fault_slow_from_s": float(slow[0]) if slow.size else None,
        "fault_stop_from_s": float(stop[0]) if stop.size else None,
        "fault_ekf_est_max_in_window_m": float(e[inside].max()) if inside.any() else None,
        "fault_ekf_est_max_5s_after_m": float(e[after].max()) if after.any() else None,
        "fault_dead_reckoning_from_s": float(on[0]) if on.size else None,
        "fault_dead_reckoning_until_s": float(off[0]) if off.size else None,
        "fault_error_under_bound_from_s": float(above[-1]) if above.size else t1,
        "stop_share": float(np.mean((flags & LOC_STOP) > 0)),
    }


def slip_statistics(cfg: Config, w_used: np.ndarray, true_pose: np.ndarray,
                    windows_s: Sequence[float] = (0.125, 0.5, 2.0)) -> dict[str, Any]:
    """The wheel-speed error as the EKF's process-noise model states it, measured on the world.

    Per cycle, the speeds the dead reckoning integrates (``w_used``, n x 4 [rad/s]: the trapezoid's mean) minus
    the speeds that, through eq. 5, give the world's true motion over that cycle (``true_pose``, n x 3; 4/r h^-1 at
    the mid heading); the null-space component [1, 1, -1, -1], which moves nothing, removed (so the mean square of
    a wheel's error is 3/4 of it for independent errors: scaled back by 4/3). The model's quantity is the
    low-frequency power S = 2 tau sigma^2 [rad^2/s]: measured as L * E[mean over L ^ 2] over windows of L seconds
    (the mean included: a systematic slip is what the filter must cover between fixes). Reported with the mean
    |wheel speed| and the sigma that S gives at the configured ``localization.slip_correlation_s``.
    """
    T = float(cfg.loop.period_s)
    r, ab = float(cfg.robot.r_m), float(cfg.robot.a_m) + float(cfg.robot.b_m)
    d = np.diff(true_pose, axis=0)
    psi_mid = true_pose[:-1, 2] + 0.5 * d[:, 2]
    s, c = np.sin(psi_mid), np.cos(psi_mid)
    A, C = s + c, c - s
    vx, vy, wz = d[:, 0] / T, d[:, 1] / T, d[:, 2] / T * ab
    p13, p24 = -A * vx + C * vy, C * vx + A * vy
    w_eff = np.stack([p13 + wz, p24 - wz, p13 - wz, p24 + wz], axis=1) / r
    res = w_used[1:] - w_eff
    nul = np.array([1.0, 1.0, -1.0, -1.0])
    res = res - np.outer(res @ nul / 4.0, nul)
    skip = int(round(1.0 / T))  # the start-up second (the robot at rest, the law's first transient)
    res = res[skip:]
    out: dict[str, Any] = {"slip_mean_abs_wheel_speed_rad_s": float(np.mean(np.abs(w_used[skip:])))}
    tau = float(cfg.localization.slip_correlation_s)
    for L in windows_s:
        nb = int(round(L / T))
        m = res[: (len(res) // nb) * nb].reshape(-1, nb, 4).mean(axis=1)
        S = L * float(np.mean(m ** 2)) * 4.0 / 3.0
        out[f"slip_S_{L:g}s_rad2_s"] = S
        out[f"slip_sigma_{L:g}s_rad_s"] = math.sqrt(S / (2.0 * tau))
    lc = cfg.localization
    sig_model = float(lc.wheel_speed_noise_rad_s) + float(lc.slip_fraction) * out["slip_mean_abs_wheel_speed_rad_s"]
    out["slip_sigma_model_rad_s"] = sig_model
    return out


def slip_from_telemetry(cfg: Config, tel: np.ndarray) -> dict[str, Any]:
    """:func:`slip_statistics` of one run's telemetry (one row per cycle): the speeds its dead reckoning
    integrated (the trapezoid of this cycle's and the last cycle's estimated speeds, zero before the first) and the
    world's true pose read in the same cycle."""
    w = tel[:, [COL[f"w{j}_rad_s"] for j in range(1, 5)]]
    prev = np.vstack([np.zeros((1, 4)), w[:-1]])
    true_pose = tel[:, [COL["true_x_m"], COL["true_y_m"], COL["true_psi_rad"]]]
    return slip_statistics(cfg, 0.5 * (w + prev), true_pose)


def along_track_bins(tel: np.ndarray, bin_s: float) -> list[dict[str, float]]:
    """The true error split along and across the reference's path, per ``bin_s`` [s] of the run: the means of both
    components (negative along = behind the reference), the largest |error|, the true heading and the mean |s_i|
    of the three sliding variables. How the circle's peak after the start-up was traced (docs/localization.md)."""
    t = tel[:, COL["t_s"]]
    xr, yr = tel[:, COL["xr_m"]], tel[:, COL["yr_m"]]
    dx, dy = np.gradient(xr), np.gradient(yr)
    norm = np.hypot(dx, dy) + 1e-15  # the path's direction (the reference moves: never zero after the start)
    ex, ey = tel[:, COL["true_x_m"]] - xr, tel[:, COL["true_y_m"]] - yr
    along, cross = (ex * dx + ey * dy) / norm, (-ex * dy + ey * dx) / norm
    rows = []
    for a in np.arange(0.0, float(t[-1]), bin_s):
        k = (t >= a) & (t < a + bin_s)
        if not k.any():
            continue
        rows.append({"t0_s": float(a), "t1_s": float(a + bin_s), "along_mean_m": float(along[k].mean()),
                     "cross_mean_m": float(cross[k].mean()), "true_max_m": float(np.hypot(ex[k], ey[k]).max()),
                     "true_psi_deg": float(np.degrees(np.mean(tel[k, COL["true_psi_rad"]])) % 360.0),
                     "max_abs_duty": float(np.abs(tel[k][:, [COL[f"duty{i}"] for i in range(1, 5)]]).max()),
                     **{f"s{i}_mean_abs": float(np.abs(tel[k, COL[f"s{i}"]]).mean()) for i in (1, 2, 3)}})
    return rows


def table(results: list[dict[str, Any]], fix_std: float, beacon_std: float) -> str:
    """The figures as a fixed-width text table (millimetres)."""
    head = (f"{'case':7s} {'law':11s} {'seed':>4s} | {'DR true ss':>10s} {'EKF true ss':>11s} {'ratio':>6s} | "
            f"{'EKF est ss':>10s} {'est max':>8s} {'true max':>8s} | {'own DR':>6s} {'own EKF':>7s} | "
            f"{'DR final':>8s} {'drift fin':>9s} | "
            f"{'fixes ok/gated':>14s} {'states':>17s}")
    lines = [head, "-" * len(head)]
    for r in results:
        lines.append(
            f"{r['case']:7s} {r['law']:11s} {r['seed']:4d} | {1e3 * r['dr_true_ss_rms_m']:10.2f} "
            f"{1e3 * r['ekf_true_ss_rms_m']:11.2f} {r['true_ss_ratio_ekf_over_dr']:6.3f} | "
            f"{1e3 * r['ekf_est_ss_rms_m']:10.2f} {1e3 * r['ekf_est_max_after_1s_m']:8.2f} "
            f"{1e3 * r['ekf_true_max_after_settle_m']:8.2f} | {1e3 * r['dr_own_tracking_ss_rms_m']:6.2f} "
            f"{1e3 * r['ekf_own_tracking_ss_rms_m']:7.2f} | {1e3 * r['dr_true_final_m']:8.1f} "
            f"{1e3 * r['ekf_drift_final_m']:9.1f} | {r['fixes_accepted']:6d}/{r['fixes_gated']:<7d} "
            f"{r['dr_final_state'][:8]:>8s}/{r['ekf_final_state'][:8]:<8s}")
    lines.append(f"[mm] ss = RMS over the last half; ratio = EKF true ss / DR true ss (target <= 0.333); est max "
                 f"after 1 s, true max after the settle time; own = the law's tracking error against the pose it "
                 f"sees (ss); 2 x fix noise = {2e3 * fix_std:.1f} mm, "
                 f"2 x beacon noise = {2e3 * beacon_std:.1f} mm")
    return "\n".join(lines)


def _s(x: float | None) -> str:
    return "-" if x is None else f"{x:.2f}"


def extra_lines(r: dict[str, Any], tau_s: float) -> list[str]:
    """The optional figures of one pair, a line each: the serial parser's counts, the fault window
    (:func:`fault_figures`), the slip statistics (:func:`slip_statistics`, ``tau_s`` the configured correlation
    time)."""
    out = []
    if "serial_parser" in r:
        out.append(f"serial parser {r['serial_parser']}")
    if "fault_error_under_bound_from_s" in r:
        inside, after = r["fault_ekf_est_max_in_window_m"], r["fault_ekf_est_max_5s_after_m"]
        out.append(f"fault {r['beacon_fault']}: EKF estimation error max "
                   f"{'-' if inside is None else f'{1e3 * inside:.1f}'} mm in the window, "
                   f"{'-' if after is None else f'{1e3 * after:.1f}'} mm in the 5 s after; LOC_DEAD_RECKONING "
                   f"from {_s(r['fault_dead_reckoning_from_s'])} s to {_s(r['fault_dead_reckoning_until_s'])} s; "
                   f"under 2 x fix noise from {r['fault_error_under_bound_from_s']:.2f} s; SLOW from "
                   f"{_s(r['fault_slow_from_s'])} s, STOP from {_s(r['fault_stop_from_s'])} s ({r['slow_share']:.1%}"
                   f" and {r['stop_share']:.1%} of the run)")
    if "slip_sigma_model_rad_s" in r:
        out.append(f"slip (dead-reckoning run): mean |w| {r['slip_mean_abs_wheel_speed_rad_s']:.2f} rad/s; sigma at "
                   f"tau = {tau_s:g} s from S over 0.125/0.5/2 s windows: {r['slip_sigma_0.125s_rad_s']:.3f} / "
                   f"{r['slip_sigma_0.5s_rad_s']:.3f} / {r['slip_sigma_2s_rad_s']:.3f} rad/s; the model's "
                   f"{r['slip_sigma_model_rad_s']:.3f} rad/s")
    return out


def plot(results: list[dict[str, Any]], path: Path, fix_std: float, beacon_std: float) -> None:
    """True errors over time, one panel per (case, law, seed): the DR run's, the EKF run's, the EKF's estimation
    error and the EKF run's own dead reckoning (what it would have drifted to), against twice the sensor noise."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(results), 1, figsize=(9, 2.8 * len(results)), sharex=True, squeeze=False)
    for ax, r in zip(axes[:, 0], results):
        s = r["series"]
        t = s["t_s"]
        ax.plot(t, 1e3 * s["dr_true_m"], lw=1.0, color="C3", label="law on dead reckoning: true error")
        ax.plot(t, 1e3 * s["ekf_drift_m"], lw=0.8, color="C1", ls="--", label="its dead reckoning in the EKF run")
        ax.plot(t, 1e3 * s["ekf_true_m"], lw=0.9, color="C0", label="law on the EKF: true error")
        ax.plot(t, 1e3 * s["ekf_est_m"], lw=0.6, color="C2", label="EKF estimation error")
        ax.axhline(2e3 * beacon_std, color="k", lw=0.7, ls="--", label="2 x beacon noise")
        ax.axhline(2e3 * fix_std, color="k", lw=0.6, ls=":", label="2 x fix noise")
        ax.set_yscale("log")
        ax.set_ylim(0.1, None)
        ax.set_ylabel("position error [mm]")
        ax.set_title(f"{r['case']}, {r['law']}, seed {r['seed']} ({r['plant']}): true ss "
                     f"{1e3 * r['ekf_true_ss_rms_m']:.1f} mm with the EKF vs {1e3 * r['dr_true_ss_rms_m']:.1f} mm "
                     f"on dead reckoning "
                     f"(x{r['true_ss_ratio_ekf_over_dr']:.2f})", fontsize=9)
    axes[0, 0].legend(fontsize=7, loc="lower right", ncol=2)
    axes[-1, 0].set_xlabel("t [s]")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: Optional[list[str]] = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cases", nargs="+", default=list(CASES), choices=CASES)
    p.add_argument("--laws", nargs="+", default=["ntsm", "ntsm-smooth"], choices=LAWS)
    p.add_argument("--seeds", type=int, default=1, help="seeds 0..N-1 of the world (the beacons': 10000 + seed)")
    p.add_argument("--duration", type=float, default=60.0, help="run length [s]")
    p.add_argument("--settle", type=float, default=None,
                   help="start-up transient left out of the true max [s] (default: 5 s, at most half the run)")
    p.add_argument("--plant", default="mujoco", choices=("mujoco", "ideal"))
    p.add_argument("--fault", default="none", choices=("none", *FAULT_KINDS), help="beacon fault (both runs)")
    p.add_argument("--fault-start", type=float, default=20.0, help="[s]")
    p.add_argument("--fault-duration", type=float, default=5.0, help="[s]")
    p.add_argument("--config", type=Path, default=None, help="TOML overrides")
    p.add_argument("--transport", default="direct", choices=TRANSPORTS,
                   help="the HAL and the ekf run's fixes: direct (loopback, handed over by the world), serial "
                        "(loopback, the beacon system's packets through a pseudo-terminal and the HAL's serial "
                        "receiver, firmware/beacon_serial.py), can (the CAN HAL on a virtual bus, BCN_Fix frames "
                        "from the simulated beacon node), nifpga (the nifpga HAL on the fake myRIO, the serial "
                        "path); both modes run on the same HAL")
    p.add_argument("--plot", type=Path, default=None, help="write the error-over-time figure here (PNG)")
    p.add_argument("--json", type=Path, default=None, help="write the figures here (without the series)")
    p.add_argument("--slip", action="store_true",
                   help="add the wheel slip statistics of each dead-reckoning run (slip_statistics): the "
                        "measurement behind localization.slip_fraction")
    p.add_argument("--bins", type=float, default=None, metavar="S",
                   help="instead of the pairs: one ekf run per case and law, its true error along and across the "
                        "path per S seconds (along_track_bins)")
    args = p.parse_args(argv)
    if not (math.isfinite(args.duration) and args.duration > 2.0):
        print(f"--duration {args.duration}: must be a number of seconds > 2", file=sys.stderr)
        return 2
    if args.seeds < 1:
        print(f"--seeds {args.seeds}: must be >= 1", file=sys.stderr)
        return 2
    if args.settle is None:
        args.settle = min(5.0, 0.5 * args.duration)
    if not (math.isfinite(args.settle) and 0.0 <= args.settle < args.duration):
        print(f"--settle {args.settle}: must be in [0, --duration)", file=sys.stderr)
        return 2
    try:
        cfg = load_full_config(args.config).replace({"plant": {"model": args.plant}})
        if args.plant == "mujoco":
            from ..runs.config import match_firmware_to_world

            cfg = match_firmware_to_world(cfg)
        if args.fault != "none":
            cfg = cfg.replace({"beacons": {"fault": args.fault, "fault_start_s": args.fault_start,
                                           "fault_duration_s": args.fault_duration}})
    except (ConfigError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.bins is not None and not (math.isfinite(args.bins) and 0.0 < args.bins <= args.duration):
        print(f"--bins {args.bins}: must be in (0, --duration] seconds", file=sys.stderr)
        return 2
    if args.bins is not None:
        for case in args.cases:
            for law in args.laws:
                tel, _ = run_mode(cfg, case, law, 0, args.duration, "ekf", args.transport)
                print(f"{case} {law} ekf: along/cross = mean true error along/across the path [mm] (- = behind)")
                for b in along_track_bins(tel, args.bins):
                    print(f"{b['t0_s']:5.1f}-{b['t1_s']:5.1f} s: along {1e3 * b['along_mean_m']:+7.2f} cross "
                          f"{1e3 * b['cross_mean_m']:+7.2f} max {1e3 * b['true_max_m']:6.2f} mm, psi_true "
                          f"{b['true_psi_deg']:6.1f} deg, max|duty| {b['max_abs_duty']:.3f}, |s| "
                          f"{1e3 * b['s1_mean_abs']:.1f} {1e3 * b['s2_mean_abs']:.1f} {1e3 * b['s3_mean_abs']:.1f}")
        return 0
    fix_std = float(cfg.localization.fix_position_std_m)
    beacon_std = float(cfg.beacons.position_noise_std_m)
    results = []
    for case in args.cases:
        for law in args.laws:
            for seed in range(args.seeds):
                r = run_pair(cfg, case, law, seed, args.duration, args.settle, transport=args.transport,
                             slip=args.slip)
                results.append(r)
                print(f"{case} {law} seed {seed}: DR true ss {1e3 * r['dr_true_ss_rms_m']:.2f} mm, EKF true ss "
                      f"{1e3 * r['ekf_true_ss_rms_m']:.2f} mm (x{r['true_ss_ratio_ekf_over_dr']:.3f}); "
                      f"{r['dr_wall_s'] + r['ekf_wall_s']:.1f} s wall", file=sys.stderr, flush=True)
    print(table(results, fix_std, beacon_std))
    for r in results:
        for line in extra_lines(r, float(cfg.localization.slip_correlation_s)):
            print(f"{r['case']} {r['law']} seed {r['seed']}: {line}")
    if args.plot is not None:
        plot(results, args.plot, fix_std, beacon_std)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps([{k: v for k, v in r.items() if k != "series"} for r in results],
                                        indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
