"""Run metrics accumulated on the fly (nothing stored per step but the recorded robots' telemetry), the telemetry
record in the scalar layout, and :class:`BatchResult`.

The definitions are those of :func:`mwomr.tools.runs.metrics.compute_metrics` (``tests/host_sim/test_batch.py`` checks
them on the recorded telemetry), over every row: a robot that faults keeps its rows after the fault in its figures (the
scalar runner's compute_metrics takes only the rows before the first FAULT; the batch cannot know a fault's time in
advance, so compare with ``compute_metrics(..., before_fault=False)``). "The last half" and the control total variation
are taken over each robot's own loop time, which a stall (missed periods) moves ahead of the cycle count.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from ...firmware.rt.telemetry import COL, N_COLS
from ...firmware.safety import FaultReason, State
from .firmware import F_FAULTED, F_HELD, F_OVERRUN, F_POSE_FROZEN, F_SATURATED, BatchFirmware
from .params import RobotParams

from math import tau as TAU  # 2 pi (the one definition: the standard library's)


@dataclass
class BatchResult:
    """Per-robot metrics (arrays in the robots' order) and the telemetry of the recorded robots.

    ``metrics`` keys follow :func:`mwomr.tools.runs.metrics.compute_metrics` with dots for nesting, e.g.
    ``"steady_state_position_rms_m"``, ``"steady_state_rms.psi_rad"``, ``"peak.x_m"``, ``"control_tv_per_s"``,
    ``"saturated_fraction"``, ``"truth.steady_state_position_rms_m"`` (the truth block without its peaks),
    ``"truth.dead_reckoning_drift_m"``,
    ``"truth.wheel_speed_rms_error_rad_s"``, plus ``"faulted"`` (bool), ``"fault_reason"`` (FaultReason
    value), ``"fault_time_s"`` (NaN if none), and the loop's event counters as ``"events.<name>"``
    (``encoder_glitches``, ``null_space_trips``, ``held_cycles``, ``missed_periods``, ``overruns``).
    """

    metrics: dict[str, np.ndarray]
    telemetry: dict[int, np.ndarray]  # robot index -> (steps, N_COLS), the scalar telemetry layout
    steps: int
    period_s: float
    wall_s: float
    robots: RobotParams

    @property
    def robot_steps_per_s(self) -> float:
        return len(self.robots) * self.steps / self.wall_s if self.wall_s > 0 else float("nan")

    def metrics_of(self, i: int) -> dict[str, Any]:
        """Robot ``i``'s metrics as a nested dict, in the format of ``compute_metrics`` (the keys computed here)."""
        out: dict[str, Any] = {}
        for key, arr in self.metrics.items():
            v = arr[i]
            v = bool(v) if arr.dtype == bool else (int(v) if arr.dtype.kind in "iu" else float(v))
            if isinstance(v, float) and not math.isfinite(v):
                v = None
            d = out
            *head, last = key.split(".")
            for h in head:
                d = d.setdefault(h, {})
            d[last] = v
        out["final_state"] = "FAULT" if out["faulted"] else "STOPPED"
        out["fault_reason"] = FaultReason(out["fault_reason"]).name
        return out


def _wrap(a: np.ndarray) -> np.ndarray:
    """Wrap to (-pi, pi] as ``tools.runs.metrics.wrap_angle`` does for the truth errors (host_sim does not import
    tools)."""
    out = math.pi - np.mod(math.pi - a, TAU)
    return np.where(out <= -math.pi, out + TAU, out)


class Metrics:
    """The accumulators of :func:`compute_metrics`' figures for N robots over ``steps`` cycles.

    Parameters
    ----------
    n, steps : int
        Robots and cycles.
    period_s : float
        Loop period T [s].
    final_ahead : ndarray or None
        Per robot, the periods its loop time is ahead of its cycle count at the last cycle (the periods it missed
        before it); None when no robot misses any. Decides each robot's "last half" and time span.
    ahead_from : ndarray or None
        Per robot, the first cycle at which it is ``final_ahead`` ahead (it is 0 ahead before).
    """

    def __init__(self, n: int, steps: int, period_s: float, final_ahead: np.ndarray | None = None,
                 ahead_from: np.ndarray | None = None) -> None:
        T = period_s
        self.T = T
        self.steps = steps
        t_arr = np.arange(steps, dtype=float) * T
        t_first, t_last = (float(t_arr[0]), float(t_arr[-1])) if steps else (0.0, 0.0)
        self.k_half = int(np.argmax(t_arr >= t_first + 0.5 * (t_last - t_first))) if steps else 0
        self.span = np.full(n, t_last - t_first)
        # Robots whose loop time runs ahead of the cycle count: their own last half and span.
        self.k_half_each: np.ndarray | None = None
        if final_ahead is not None and steps and np.any(final_ahead > 0):
            assert ahead_from is not None  # given with final_ahead (BatchSim.run)
            k_half_each = np.full(n, self.k_half, dtype=np.int64)
            ks = np.arange(steps)
            for i in np.flatnonzero(final_ahead > 0).tolist():
                t_i = (ks + np.where(ks >= ahead_from[i], final_ahead[i], 0)).astype(float) * T
                k_half_each[i] = int(np.argmax(t_i >= t_first + 0.5 * (float(t_i[-1]) - t_first)))
                self.span[i] = float(t_i[-1]) - t_first
            self.k_half_each = k_half_each
            self.k_half = int(k_half_each.min())
        self.ss_sq = np.zeros((3, n))
        self.ss_sum = np.zeros((3, n))
        self.tr_sq = np.zeros((3, n))
        self.tr_sum = np.zeros((3, n))
        self.peak_abs = np.full((3, n), -1.0)
        self.peak_val = np.full((3, n), np.nan)
        self.peak_tick = np.zeros((3, n), dtype=np.int64)
        self.et = np.empty((3, n))
        self.tv = np.zeros((4, n))
        self.prev_duty = np.zeros((4, n))
        self.sat_count = np.zeros(n, dtype=np.int64)
        self.nonfinite_rows = np.zeros(n, dtype=np.int64)
        self.w_err_sq = np.zeros((4, n))
        self.last_pose: np.ndarray | None = None
        self.last_true: np.ndarray | None = None

    def add(self, k: int, tick: int | np.ndarray, fw: BatchFirmware, ref: Sequence[Any], xy_true: np.ndarray,
            psi_true: np.ndarray, omega: np.ndarray) -> None:
        """Cycle ``k`` (loop time ``tick`` periods) of every robot; the truth is the plant before this period."""
        e = fw.out.e
        ae = fw.abs_e
        if fw.nonfinite_e is not None:
            self.nonfinite_rows += fw.nonfinite_e
        upd = ae > self.peak_abs
        if upd.any():
            np.copyto(self.peak_abs, ae, where=upd)
            np.copyto(self.peak_val, e, where=upd)
            np.copyto(self.peak_tick, tick, where=upd)
        if k >= self.k_half:
            et = self.et
            # The truth block's errors: the plant's pose against the reference, e_psi wrapped.
            np.subtract(xy_true[0], ref[0], out=et[0])
            np.subtract(xy_true[1], ref[1], out=et[1])
            et[2] = _wrap(psi_true - ref[2])
            if self.k_half_each is None:
                self.ss_sq += e * e
                self.ss_sum += e
                self.tr_sq += et * et
                self.tr_sum += et
            else:
                w = (k >= self.k_half_each)[None, :]
                np.add(self.ss_sq, e * e, out=self.ss_sq, where=w)
                np.add(self.ss_sum, e, out=self.ss_sum, where=w)
                np.add(self.tr_sq, et * et, out=self.tr_sq, where=w)
                np.add(self.tr_sum, et, out=self.tr_sum, where=w)
        duties = fw.duties
        self.sat_count += fw.limited
        if k:
            self.tv += np.abs(duties - self.prev_duty)
        self.prev_duty = duties
        dw = fw.speed - omega
        self.w_err_sq += dw * dw
        if k == self.steps - 1:
            self.last_pose = fw.pose[:2].copy()
            self.last_true = xy_true.copy()

    def result(self, fw: BatchFirmware, inv_order: np.ndarray) -> dict[str, np.ndarray]:
        """The metrics, in the robots' own order."""
        steps, T, n = self.steps, self.T, fw.n
        if self.k_half_each is None:
            n_half = np.full(n, max(steps - self.k_half, 0))
        else:
            n_half = np.maximum(steps - self.k_half_each, 0)
        inv = inv_order
        with np.errstate(invalid="ignore", divide="ignore"):
            ss_rms = np.sqrt(self.ss_sq / n_half)
            ss_mean = self.ss_sum / n_half
            tr_rms = np.sqrt(self.tr_sq / n_half)
            tr_mean = self.tr_sum / n_half
            pos_rms = np.sqrt((self.ss_sq[0] + self.ss_sq[1]) / n_half)
            tpos_rms = np.sqrt((self.tr_sq[0] + self.tr_sq[1]) / n_half)
            tv_per_s = np.where(self.span > 0, np.mean(self.tv, axis=0) / np.where(self.span > 0, self.span, 1.0),
                                np.nan)
        # compute_metrics' drift: the last telemetry row's dead-reckoned against its true position.
        if steps and self.last_pose is not None and self.last_true is not None:
            drift = np.hypot(self.last_pose[0] - self.last_true[0], self.last_pose[1] - self.last_true[1])
        else:
            drift = np.full(n, np.nan)
        latch = fw.latch
        M: dict[str, np.ndarray] = {}
        for i, ax in enumerate(("x_m", "y_m", "psi_rad")):
            M[f"peak.{ax}"] = self.peak_val[i][inv]
            M[f"peak_time_s.{ax}"] = (self.peak_tick[i] * T)[inv]
            M[f"steady_state_rms.{ax}"] = ss_rms[i][inv]
            M[f"steady_state_mean.{ax}"] = ss_mean[i][inv]
            M[f"truth.steady_state_rms.{ax}"] = tr_rms[i][inv]
            M[f"truth.steady_state_mean.{ax}"] = tr_mean[i][inv]
        M["steady_state_position_rms_m"] = pos_rms[inv]
        M["truth.steady_state_position_rms_m"] = tpos_rms[inv]
        M["truth.dead_reckoning_drift_m"] = drift[inv]
        M["truth.wheel_speed_rms_error_rad_s"] = np.sqrt(self.w_err_sq.sum(axis=0) / (4 * max(steps, 1)))[inv]
        M["control_tv_per_s"] = tv_per_s[inv]
        M["saturated_fraction"] = (self.sat_count / max(steps, 1))[inv]
        M["nonfinite_error_rows"] = self.nonfinite_rows[inv]
        M["faulted"] = latch.faulted[inv]
        M["fault_reason"] = latch.reason[inv]
        M["fault_time_s"] = np.where(latch.tick >= 0, latch.tick * T, np.nan)[inv]
        for name, counts in fw.events.items():
            M[f"events.{name}"] = counts[inv]
        return M


def record_row(row: np.ndarray, t: float | np.ndarray, idx: list[int], fw: BatchFirmware, ref: Sequence[Any],
               xy_true: np.ndarray, psi_true: np.ndarray, omega: np.ndarray, held: np.ndarray | None) -> None:
    """One telemetry row per recorded robot, in the column layout ``ControlLoop.log`` writes."""
    lo = fw.out
    row[:, COL["t_s"]] = t[idx] if isinstance(t, np.ndarray) else t
    row[:, 1:4] = fw.pose[:, idx].T
    for j in range(3):
        r = ref[j]
        row[:, 4 + j] = r[idx] if isinstance(r, np.ndarray) else r
    row[:, 7:10] = lo.e[:, idx].T
    row[:, 10:13] = lo.s[:, idx].T
    row[:, 13:17] = lo.v[:, idx].T
    row[:, 17:21] = fw.duties[:, idx].T
    row[:, 21:25] = fw.speed[:, idx].T
    f = fw.latch.faulted[idx]
    row[:, COL["state"]] = np.where(f, float(State.FAULT), float(State.RUNNING))
    flags = np.where(fw.limited[idx], F_SATURATED, 0) | np.where(f, F_FAULTED, 0)
    if held is not None:
        flags |= np.where(held[idx], F_HELD | F_OVERRUN, 0)
    if fw.frozen is not None:
        flags |= np.where(fw.frozen[idx], F_POSE_FROZEN, 0)
    row[:, COL["flags"]] = flags
    row[:, 27:29] = xy_true[:, idx].T
    row[:, 29] = psi_true[idx]
    row[:, 30:34] = omega[:, idx].T


assert N_COLS == 39 and COL["true_w4_rad_s"] == 33
