"""The firmware's cycle for N robots at once: ``ControlLoop.update`` and its checks, as arrays over robots.

Each step is the scalar loop's, in its order (``firmware/rt/loop.py``): estimate (with the checks on the estimate),
dead-reckon, reference (the caller's), law (:mod:`.laws`), tracking check, saturate. A robot that faults goes to
FAULT (latched, the first reason kept) and its duties to zero, as the scalar loop does.

Which of the loop's checks (``firmware.monitors.CHECKS``) this port runs is declared in :data:`PORTED_CHECKS`; the
rest are in :data:`NOT_PORTED_CHECKS` with the reason. ``tests/host_sim/test_batch_contract.py`` holds the two to
``CHECKS``, so a check added to the loop fails that test until it is ported here or listed as not ported.
"""

from __future__ import annotations

from math import tau as TAU  # 2 pi, the one definition (the standard library's)
from typing import Any, Mapping, Sequence

import numpy as np

from ...firmware.config import Config
from ...firmware.estimation import observer_gains
from ...firmware.monitors import glitch_counts
from ...firmware.rt.loop import F_FAULTED, F_HELD, F_OVERRUN, F_POSE_FROZEN, F_SATURATED
from ...firmware.safety import FaultReason, periods_in
from .laws import BATCH_LAWS, LawOut, Transcendentals, clip, mix_and_compensate, tracking_errors

#: The loop's checks this port runs, with the scalar loop's order and responses.
PORTED_CHECKS: tuple[str, ...] = (
    "missed_periods",  # a stall (BatchFaults) makes missed periods: hold, reseed, dead-reckon over them, OVERRUN
    "encoder_glitch",
    "null_space",
    "wheel_speed",
    "tracking_error",
    "nonfinite_command",
)
#: The loop's checks this port does not run, and why.
NOT_PORTED_CHECKS: Mapping[str, str] = {
    "device_fault": "the loopback HAL has no device of its own that could report a fault (no driver node, no FPGA "
                    "session); the device fault is tested on the scalar loop with the CAN and nifpga backends",
    "stale_feedback": "the loopback HAL's feedback is never stale (no bus, no lost frame), and the batch models "
                      "only the loopback HAL; stale feedback is tested on the scalar loop with the CAN backend",
}

# Flag bits of the telemetry's ``flags`` column: firmware.rt.loop's own (one definition).
__all__ = ["PORTED_CHECKS", "NOT_PORTED_CHECKS", "FaultLatch", "BatchFirmware", "F_SATURATED", "F_HELD", "F_OVERRUN",
           "F_FAULTED", "F_POSE_FROZEN"]


class FaultLatch:
    """``SafetyMachine.fault`` for N robots: FAULT is latched and the first reason kept.

    ``tick`` is the loop time of the fault in periods (cycle + periods missed before it), -1 for none.
    """

    def __init__(self, n: int) -> None:
        self.faulted = np.zeros(n, dtype=bool)
        self.reason = np.zeros(n, dtype=np.int64)
        self.tick = np.full(n, -1, dtype=np.int64)
        self.any = False

    def fault(self, mask: np.ndarray, why: FaultReason, tick: int | np.ndarray) -> None:
        new = mask & ~self.faulted
        if new.any():
            self.reason[new] = int(why)
            if isinstance(tick, np.ndarray) and np.ndim(tick) != 0:
                self.tick[new] = tick[new]
            else:
                self.tick[new] = tick
            self.faulted |= new
            self.any = True


class BatchFirmware:
    """The firmware state of N robots (robots in the batch's internal order) and its cycle.

    Parameters
    ----------
    cfg : Config
        The shared configuration.
    start_pose : ndarray (n, 3)
        Each robot's start: the dead reckoning's initial pose.
    groups : list of (law name, slice, GroupGains)
        The robots of each law, contiguous.
    ops : Transcendentals
        NumPy's kernels or the scalar code's libm calls.
    """

    def __init__(self, cfg: Config, start_pose: np.ndarray, groups: Sequence[tuple[str, slice, Any]],
                 ops: Transcendentals) -> None:
        n = start_pose.shape[0]
        self.n = n
        self.ops = ops
        rob = cfg.robot
        self.T = T = float(cfg.loop.period_s)
        self.r = float(rob.r_m)
        self.ab = float(rob.a_m + rob.b_m)
        cpr = int(cfg.encoder.counts_per_rev)
        self.kcpr = cpr / TAU  # Plant.encoder_counts: floor(theta * cpr / 2 pi)
        # --- estimator (WheelSpeedEstimator) ----------------------------------------------------------------
        self.method = str(cfg.estimator.method)
        self.rad_per_count = TAU / cpr
        self.window = int(cfg.estimator.window_cycles)
        self.l1, self.l2, self.l3 = observer_gains(float(cfg.estimator.bandwidth_hz), T)
        self.T2h = 0.5 * T * T
        self.invJ0 = 1.0 / float(rob.J0_Vs2_per_rad)
        self.b0 = float(rob.b0_Vs_per_rad)
        # --- checks (firmware.monitors) and saturation ------------------------------------------------------
        self.speed_limit = float(cfg.safety.wheel_speed_limit_rad_s)
        self.pos_limit = float(cfg.safety.position_error_limit_m)
        self.head_limit = float(cfg.safety.heading_error_limit_rad)
        self.glitch = float(glitch_counts(self.speed_limit, T, cpr))
        self.null_limit = float(cfg.safety.null_space_residual_limit_rad_s)
        # The loop's own conversions of its time limits into periods (firmware.safety.periods_in).
        self.null_persist = max(1, periods_in(float(cfg.safety.null_space_persist_ms), float(cfg.loop.period_s)))
        self.max_missed = periods_in(float(cfg.safety.overrun_ride_through_ms), float(cfg.loop.period_s))
        self.full_duty_V = float(cfg.drive.supply_voltage_V)  # duty = v / V_s, as ControlLoop
        self.inv_full = 1.0 / self.full_duty_V
        self.scale_sat = cfg.drive.saturation == "scale"
        # dead_reckon_step's constants for one period, formed in its order: half_T * r4 / ab and half_T * r4.
        r4 = 0.25 * self.r
        self.r4 = r4
        self.dr_c = 0.5 * T * r4 / self.ab
        self.dr_k = 0.5 * T * r4
        # --- laws ----------------------------------------------------------------------------------------------
        self.groups = list(groups)
        self.out = LawOut.empty(n)
        self.views = [(BATCH_LAWS[law], sl, g, self.out.view(sl)) for law, sl, g in self.groups]
        self.g_shared = self.groups[0][2]
        self.a_all = np.empty((3, n))
        # --- state ----------------------------------------------------------------------------------------------
        self.pose = start_pose.T.copy()  # (3, n) dead-reckoned
        self.counts_prev = np.zeros((4, n))
        self.count_base: np.ndarray | None = None  # counts at each robot's last estimator reset (None: all 0)
        self.speed = np.zeros((4, n))
        self.prev_speed = self.speed
        self.applied = np.zeros((4, n))
        self.est_th = np.full((4, n), 0.5 * self.rad_per_count)
        self.est_om = np.zeros((4, n))
        self.est_be = np.zeros((4, n))
        self.win_hist = np.zeros((self.window + 1, 4, n)) if self.method == "window" else None
        self.win_i = 0
        self.win_filled = 0
        self.null_run = np.zeros(n, dtype=np.int64)
        self._null_active = False  # some robot has a null-space run under way
        self.sin0 = ops.sin(self.pose[2])
        self.cos0 = ops.cos(self.pose[2])
        self.duties = np.zeros((4, n))
        self.limited = np.zeros(n, dtype=bool)
        self.frozen: np.ndarray | None = None  # robots whose dead reckoning stopped this cycle (in FAULT)
        self.latch = FaultLatch(n)
        # Event counters (ControlLoop.counters), per robot.
        self.events = {name: np.zeros(n, dtype=np.int64) for name in (
            "encoder_glitches", "null_space_trips", "held_cycles", "missed_periods", "overruns")}

    # -- 1. read + estimate -----------------------------------------------------------------------------------
    def estimate(self, counts: np.ndarray, tick: int | np.ndarray, missed: np.ndarray | None = None) -> None:
        """``ControlLoop.estimate`` on this cycle's counts (4, n) [counts, unwrapped totals].

        ``missed`` (n,) are the periods each robot missed just before this cycle (None: none missed): those robots
        hold their estimate and restart the estimator from this reading, and fault past
        ``safety.overrun_ride_through_ms``.
        """
        latch = self.latch
        delta = counts - self.counts_prev
        self.counts_prev = counts
        self.prev_speed = prev = self.speed
        held = None
        if missed is not None:
            held = missed > 0
            self.events["missed_periods"] += missed
            self.events["overruns"] += held
            self.events["held_cycles"] += held
            latch.fault(missed > self.max_missed, FaultReason.OVERRUN, tick)  # monitors.missed_periods
        T = self.T
        kc = self.rad_per_count
        if self.method == "observer":
            acc = (self.applied - self.b0 * self.est_om) * self.invJ0 + self.est_be
            tpred = self.est_th + T * self.est_om + self.T2h * acc
            wpred = self.est_om + T * acc
            n_counts = counts if self.count_base is None else counts - self.count_base
            err = (n_counts + 0.5) * kc - tpred
            self.est_th = tpred + self.l1 * err
            self.est_om = wpred + self.l2 * err
            self.est_be = self.est_be + self.l3 * err
            speed = self.est_om
        elif self.method == "diff":
            speed = delta * (kc / T)
        else:
            n1 = self.window + 1
            self.win_i = (self.win_i + 1) % n1
            if self.win_filled < self.window:
                self.win_filled += 1
            span = self.win_filled
            hist = self.win_hist
            assert hist is not None  # built for the window method
            hist[self.win_i] = counts
            speed = (counts - hist[(self.win_i - span) % n1]) * (kc / (span * T))
        if held is not None and held.any():
            self._hold_and_reseed(held, counts, prev)
            speed = np.where(held, prev, speed)
            if self.method == "observer":
                self.est_om = speed
        self.speed = speed
        # monitors.encoder_glitch (not on a held cycle: its reading spans the missed periods)
        ad = np.abs(delta)
        if ad.max() > self.glitch:
            bad = np.any(ad > self.glitch, axis=0)
            if held is not None:
                bad &= ~held
            self.events["encoder_glitches"] += bad
            latch.fault(bad, FaultReason.ENCODER, tick)
        self._null_space(speed, held, tick)
        # monitors.wheel_speed
        lim = self.speed_limit
        if not np.abs(speed).max() < lim:  # also true for a NaN
            bad = ~np.all((speed > -lim) & (speed < lim), axis=0)
            finite = np.all(speed == speed, axis=0)
            latch.fault(bad & finite, FaultReason.WHEEL_SPEED, tick)
            latch.fault(bad & ~finite, FaultReason.NONFINITE, tick)

    def _hold_and_reseed(self, held: np.ndarray, counts: np.ndarray, prev: np.ndarray) -> None:
        """``ControlLoop._hold_and_reseed`` for the robots ``held``: the estimator restarts from this reading at
        the held speed (WheelSpeedEstimator.reset, then omega = the held speed)."""
        if self.method == "window":  # pragma: no cover - refused by BatchSim before a run starts
            raise ValueError("the window estimator cannot be restarted per robot")
        if self.count_base is None:
            self.count_base = np.zeros_like(counts)
        self.count_base[:, held] = counts[:, held]
        self.est_th[:, held] = 0.5 * self.rad_per_count
        self.est_be[:, held] = 0.0

    def _null_space(self, speed: np.ndarray, held: np.ndarray | None, tick: int | np.ndarray) -> None:
        """monitors.NullSpaceMonitor: ENCODER once the residual stayed beyond its limit for more than
        ``safety.null_space_persist_ms`` (in periods) updates in a row (a held cycle is no update)."""
        res = 0.25 * (((speed[0] + speed[1]) - speed[2]) - speed[3])
        lim = self.null_limit
        if not self._null_active and np.abs(res).max() <= lim:
            return  # nothing beyond, no run under way (a NaN residual takes the full path below)
        beyond = (res > lim) | (res < -lim)
        run = np.where(beyond, self.null_run + 1, 0)
        if held is not None:
            run = np.where(held, self.null_run, run)
        self.null_run = run
        self._null_active = bool(run.any())
        trip = run > self.null_persist
        if held is not None:
            trip &= ~held
        if trip.any():
            latch = self.latch
            self.events["null_space_trips"] += trip & ~latch.faulted
            latch.fault(trip, FaultReason.ENCODER, tick)

    # -- 2. dead-reckon ---------------------------------------------------------------------------------------
    def dead_reckon(self, missed: np.ndarray | None = None) -> None:
        """eq. 48, psi(k) first (``dead_reckon_step``); over missed + 1 periods for robots that missed some."""
        ops = self.ops
        pose = self.pose
        # The loop stops dead-reckoning in FAULT (ControlLoop.update): a faulted robot's pose stays where it was.
        frozen = self.latch.faulted.copy() if self.latch.any else None
        self.frozen = frozen  # the telemetry's POSE_FROZEN flag
        if frozen is not None:
            held = (pose.copy(), self.sin0, self.cos0)
        dr_c: float | np.ndarray = self.dr_c
        dr_k: float | np.ndarray = self.dr_k
        if missed is not None and missed.any():
            dr_c, dr_k = self._dead_reckon_constants(missed)
        u0, u1, u2, u3 = self.prev_speed
        n0, n1, n2, n3 = self.speed
        p1 = pose[2] + dr_c * ((((u0 - u1) - u2) + u3) + (((n0 - n1) - n2) + n3))
        s1 = ops.sin(p1)
        c1 = ops.cos(p1)
        sin0, cos0 = self.sin0, self.cos0
        A0 = sin0 + cos0
        C0 = cos0 - sin0
        A1 = s1 + c1
        C1 = c1 - s1
        u13 = u0 + u2
        u24 = u1 + u3
        n13 = n0 + n2
        n24 = n1 + n3
        pose[0] += dr_k * ((C0 * u24 - A0 * u13) + (C1 * n24 - A1 * n13))
        pose[1] += dr_k * ((C0 * u13 + A0 * u24) + (C1 * n13 + A1 * n24))
        pose[2] = p1
        # sin/cos of psi(k): the next step's psi(k-1), and the law's sin/cos of the yaw.
        self.sin0, self.cos0 = s1, c1
        if frozen is not None and frozen.any():
            pose[:, frozen] = held[0][:, frozen]
            self.sin0 = np.where(frozen, held[1], s1)
            self.cos0 = np.where(frozen, held[2], c1)

    def _dead_reckon_constants(self, missed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per robot, dead_reckon_step's half_T * r4 / ab and half_T * r4 for period T * (1 + missed)."""
        dr_c = np.full(self.n, self.dr_c)
        dr_k = np.full(self.n, self.dr_k)
        for m in np.unique(missed[missed > 0]).tolist():
            half_T = 0.5 * (self.T * (1 + int(m)))
            sel = missed == m
            dr_c[sel] = half_T * self.r4 / self.ab
            dr_k[sel] = half_T * self.r4
        return dr_c, dr_k

    # -- 3. law ----------------------------------------------------------------------------------------------
    def law(self, ref: Sequence[Any], per_robot_ref: bool, tick: int | np.ndarray) -> None:
        """The laws of every group (tracking_errors and mix_and_compensate once for all robots), then the
        tracking-error check. ``per_robot_ref``: some entries of ``ref`` are arrays over robots."""
        ops = self.ops
        lo = self.out
        tracking_errors(self.pose, self.speed, ref, self.g_shared, lo, ops, (self.sin0, self.cos0))
        a_all = self.a_all
        for law, sl, g, lo_g in self.views:
            ref_g = [x[sl] if isinstance(x, np.ndarray) else x for x in ref] if per_robot_ref else ref
            a_all[:, sl] = law.axis_terms(lo_g, ref_g, g, ops)
        mix_and_compensate(a_all[0], a_all[1], a_all[2], self.g_shared, lo)
        for law, _sl, g, lo_g in self.views:
            if law.finish is not None:
                law.finish(lo_g, g)
        # monitors.tracking_error
        e = lo.e
        self.abs_e = ae = np.abs(e)
        pl, hl = self.pos_limit, self.head_limit
        self.nonfinite_e = None
        if not (ae[0:2].max() < pl and ae[2].max() < hl):
            ok_e = (e[0] > -pl) & (e[0] < pl) & (e[1] > -pl) & (e[1] < pl) & (e[2] > -hl) & (e[2] < hl)
            bad = ~ok_e
            finite = np.all(e == e, axis=0)
            self.latch.fault(bad & finite, FaultReason.TRACKING_ERROR, tick)
            self.latch.fault(bad & ~finite, FaultReason.NONFINITE, tick)
            self.nonfinite_e = ~np.all(np.isfinite(e), axis=0)

    # -- 4. saturate ------------------------------------------------------------------------------------------
    def saturate(self, tick: int | np.ndarray) -> None:
        """``saturate`` (``scale`` or ``clip``) and the non-finite check; faulted robots get zero duty."""
        d = self.out.v * self.inv_full
        m = np.abs(d).max(axis=0)
        # m is NaN or inf exactly when some command is: saturate()'s non-finite check.
        limited = m > 1.0
        if limited.any():
            if self.scale_sat:
                # d * (1/m) where limited, d * 1.0 (the same numbers) elsewhere.
                d *= np.where(limited, 1.0 / np.where(limited, m, 1.0), 1.0)
            else:
                d = np.where(limited, clip(d, -1.0, 1.0), d)
        nonfin = ~np.isfinite(m)
        if nonfin.any():
            limited &= ~nonfin
            d[:, nonfin] = 0.0
            self.latch.fault(nonfin, FaultReason.NONFINITE, tick)  # monitors.nonfinite_command
        # SATURATED only where the saturated duties go out (ControlLoop.write): never for a faulted robot.
        self.limited = limited & ~self.latch.faulted if self.latch.any else limited
        self.duties = np.where(self.latch.faulted, 0.0, d) if self.latch.any else d
        self.applied = self.duties * self.full_duty_V

