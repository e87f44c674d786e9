"""The fixed-step RT loop: read -> estimate -> dead-reckon -> localise -> reference -> law -> saturate -> write -> log.

The cycle is three calls in one place (as ros2_control's ``read``/``update``/``write``); scheduling, timing
statistics and telemetry draining sit around them in :meth:`ControlLoop.run` and nowhere else. ``update`` is the
named steps in order (:meth:`ControlLoop.estimate`, ``dead_reckon_step``, :meth:`ControlLoop.localize`,
:meth:`ControlLoop.evaluate_reference`, the law, ``saturate``), and the checks they run are the functions of
:mod:`mwomr.firmware.monitors`.

Localisation (``localization.mode``, issue 13). With ``"dead_reckoning"`` (the default, the paper's) the law sees
the dead-reckoned pose, the localise step does nothing and the reference runs on the loop's time. With ``"ekf"``
the localise step predicts the EKF of :mod:`mwomr.firmware.localization` with the wheel speeds the dead reckoning
integrates (same step; in FAULT, where the dead reckoning stops, with the wheels at rest) and fuses the HAL's
pending absolute fix
(``Hal.read_position_fix``, at most one a cycle), and the law sees the EKF's pose. The filter's health acts:

* ``LOC_DEAD_RECKONING`` (no fix for ``localization.fix_timeout_s``): the estimate runs on odometry alone and the
  telemetry's ``loc_flags`` says so; nothing else changes while the covariance stays under the bounds.
* ``REQ_SLOW`` (a position or heading std beyond ``localization.slow_*``): the reference's time runs at
  ``localization.slow_speed_fraction`` of the loop's (ramped at ``1 / localization.slow_ramp_s`` per second, the
  reference's derivatives scaled to match), so the robot follows the same path more slowly until the covariance
  is back under the bound; the lag it built up is kept (the path is not skipped).
* ``REQ_STOP`` (beyond ``localization.stop_*``): a safe stop, FAULT with reason ``LOCALIZATION`` (zeros out), while
  RUNNING. The filter goes on fusing fixes in FAULT and, after an operator reset, in ARMED, so the covariance
  can come back under the bounds before the next start.

The dead reckoning still runs in ``"ekf"`` mode: its pose is the telemetry's ``x_m, y_m, psi_rad`` in both
modes, and the estimate is in ``est_x_m, est_y_m, est_psi_rad`` (NaN on dead reckoning).

Nothing in a cycle allocates a buffer: every list the cycle touches is built in ``__init__``. The cycle never
raises into the motors: a bad value or an exception sends the safety machine to FAULT and zeros go out.
"""

from __future__ import annotations

import enum
import math
from typing import Any, Callable, MutableSequence, Optional, Protocol, Sequence, Union

from ..config import Config, ConfigError
from ..dead_reckoning import dead_reckon_step
from ..estimation import WheelSpeedEstimator
from ..kinematics import apply_correction, odometry_correction
from ..localization import REQ_SLOW, REQ_STOP, Localizer, PositionFix
from ..laws import OUT_E, OUT_LEN, OUT_S, Law, resolve_law
from ..monitors import (NullSpaceMonitor, device_fault, encoder_glitch, glitch_counts, missed_periods,
                        nonfinite_command, stale_feedback, tracking_error, wheel_speed)
from ..references import REF_LEN, Reference
from ..safety import FaultReason, SafetyMachine, State, periods_in
from ..saturation import SAT_LIMITED, saturate
from .clock import LoopClock
from .telemetry import COL, N_COLS, TelemetryRing

NAN = math.nan


class Flag(enum.IntFlag):
    """Per-cycle flags logged in telemetry."""

    SATURATED = 1  # the drive limit was reached this cycle, and the duties went out (never set when zeros did)
    STALE = 2  # no fresh feedback this cycle
    HELD = 4  # the estimate was held (not updated) this cycle
    OVERRUN = 8  # the previous cycle missed its deadline
    FAULTED = 16  # the safety machine is in FAULT
    PREDICTED = 32  # no fresh feedback: the wheel speeds are the observer's prediction (the ride-through)
    POSE_FROZEN = 64  # the dead reckoning did not integrate this cycle (in FAULT: the pose is no longer valid)


# Plain ints for the cycle (IntFlag arithmetic allocates and is slow), taken from Flag, the one definition.
F_SATURATED, F_STALE, F_HELD, F_OVERRUN, F_FAULTED, F_PREDICTED, F_POSE_FROZEN = (
    int(Flag.SATURATED), int(Flag.STALE), int(Flag.HELD), int(Flag.OVERRUN), int(Flag.FAULTED),
    int(Flag.PREDICTED), int(Flag.POSE_FROZEN))
# An enum member looked up on its class costs about 80 ns in CPython 3.11; the cycle uses this one every time.
_FAULT = State.FAULT
_RUNNING = State.RUNNING


class HalLike(Protocol):
    """What the loop needs of a HAL (``mwomr.hal.base.Hal`` provides it)."""

    has_truth: bool
    clock: LoopClock
    device_fault: bool  # the device reported a fault of its own (a driver node in FAULT, a FPGA error)
    device_fault_reason: FaultReason  # what the loop faults with then: HAL_ERROR or COMMAND_ERRORS
    outputs_disabled: bool  # disable_outputs() was called (the loop's FAULT) and not yet undone
    device_fault_text: str  # what the device said of its fault ("" without one)
    count_epoch: int  # incremented when the counters start again from another origin (a driver node rebooted)
    name: str  # the backend's registered name

    def configure(self) -> None: ...
    def activate(self) -> None: ...
    def deactivate(self) -> None: ...
    def read(self, counts: MutableSequence[int]) -> bool: ...
    def write(self, duties: Sequence[float]) -> None: ...
    def wait_tick(self) -> float: ...
    def read_truth(self, out: MutableSequence[float]) -> bool: ...
    def disable_outputs(self) -> None: ...
    def enable_outputs(self) -> None: ...
    def close(self) -> None: ...

    #: The declared capability: True where :meth:`read_position_fix` can return fixes (``mwomr.hal.base.Hal``).
    position_fixes: bool

    def read_position_fix(self) -> Optional[PositionFix]: ...

    #: The declared optional capability: the backend's own figures for ``metrics.json`` (``hal_stats``), or None
    #: where it has none (``mwomr.hal.base.Hal.stats``). The loop never calls it; the tools that run it do.
    def stats(self) -> Optional[dict[str, Any]]: ...


class RealtimeLike(Protocol):
    """What :meth:`ControlLoop.run` needs of its real-time settings (``rt.realtime.RealtimeSettings``)."""

    def enter(self) -> object: ...
    def exit(self) -> None: ...
    def safe_point(self) -> None: ...


class ControlLoop:
    """One robot's control loop.

    Parameters
    ----------
    cfg : Config
        Validated configuration (``loop.law`` picks the law unless ``law`` is given).
    hal : HalLike
        The I/O backend, not yet configured. Its ``clock`` must satisfy :class:`~mwomr.firmware.rt.clock.LoopClock`.
    reference : Reference
        The path; its ``start_pose`` is the dead reckoning's initial pose (eq. 48 needs an accurate start).
    law : str or Law, optional
        A name registered in ``firmware.laws.LAWS`` (``"ntsm"``, ``"csm"``, ``"ntsm-smooth"``), or a law object
        (:class:`~mwomr.firmware.laws.Law`: its own gains and state slot); default ``cfg.loop.law``.
    ring : TelemetryRing, optional
        Telemetry FIFO; default one of ``telemetry.ring_rows`` rows.
    """

    def __init__(
        self,
        cfg: Config,
        hal: HalLike,
        reference: Reference,
        law: Union[str, Law, None] = None,
        ring: TelemetryRing | None = None,
    ) -> None:
        if not isinstance(hal.clock, LoopClock):
            raise TypeError(f"{type(hal).__name__}.clock is a {type(hal.clock).__name__}, not a loop clock "
                            f"(ticks, overruns, start, now, wait_next: mwomr.firmware.rt.clock.LoopClock)")
        self.cfg = cfg
        self.hal = hal
        self.reference = reference
        self.law_object: Law = resolve_law(law or cfg.loop.law, cfg)
        self.law_name = self.law_object.name
        # The callable and gains the cycle uses (for a PureLaw, the registered function itself).
        self.law = self.law_object.evaluate
        self.gains = self.law_object.gains
        self.estimator = WheelSpeedEstimator(cfg)
        self.safety = SafetyMachine()
        self.ring = ring if ring is not None else TelemetryRing(int(cfg.telemetry.ring_rows))
        self._take_limits(cfg)
        self._build_localization(cfg, hal, reference)
        self._build_buffers(cfg, reference)
        self._reset_cycle_state(hal)

    # -- construction, in named steps (every list the cycle touches is built here, never in a cycle) --------------
    def _take_limits(self, cfg: Config) -> None:
        """The period, the geometry and the drive, and the safety limits converted once into loop periods."""
        self.T = float(cfg.loop.period_s)
        self.r = float(cfg.robot.r_m)
        self.ab = float(cfg.robot.a_m + cfg.robot.b_m)
        self.full_duty_V = float(cfg.drive.supply_voltage_V)  # duty = v / V_s
        self.scale = cfg.drive.saturation == "scale"
        self.speed_limit = cfg.safety.wheel_speed_limit_rad_s
        self.pos_limit = cfg.safety.position_error_limit_m
        self.head_limit = cfg.safety.heading_error_limit_rad
        # The time limits, converted once into loop periods (safety.periods_in, the one conversion).
        self.max_stale = periods_in(cfg.safety.stale_ride_through_ms, self.T)
        self.max_missed = periods_in(cfg.safety.overrun_ride_through_ms, self.T)
        # Kinematic redundancy: the measured wheel speeds' null-space residual (w1 + w2 - w3 - w4) / 4 is ~0 when
        # the wheels roll without slip, and ~|w_i| / 4 when one encoder sticks.
        self.null_space = NullSpaceMonitor(cfg.safety.null_space_residual_limit_rad_s,
                                           max(1, periods_in(cfg.safety.null_space_persist_ms, self.T)))
        # The logger drains the ring every drain_every cycles; the ring must hold two intervals (a drain can come
        # one interval late in real time), so that no legal size drops a row in simulated time.
        # (firmware/config.py checks the configured ring at load time; run() checks a ring given here.)
        self.drain_every = max(1, periods_in(cfg.telemetry.drain_period_ms, self.T))
        # An encoder jump worth more than twice the speed limit in one period is a glitch, not motion.
        self.glitch_counts = glitch_counts(self.speed_limit, self.T, cfg.encoder.counts_per_rev)

    def _build_localization(self, cfg: Config, hal: HalLike, reference: Reference) -> None:
        """The EKF, the fix source the HAL declares, and the slow-down's rate state."""
        # Localisation (see the module docstring). The filter is built in both modes (its buffers are all made
        # here); it runs only in "ekf" mode. Its start pose is the dead reckoning's, at t = -T (cycle 0 integrates
        # the first step).
        self.loc_ekf = cfg.localization.mode == "ekf"
        self.loc = Localizer(cfg, reference.start_pose, t0_s=-self.T)
        self._fix_source: Optional[Callable[[], Optional[PositionFix]]] = (
            hal.read_position_fix if hal.position_fixes else None)
        self.slow_fraction = float(cfg.localization.slow_speed_fraction)
        self.rate_slew_per_s = 1.0 / float(cfg.localization.slow_ramp_s)
        self.ref_rate = 1.0  # d(reference time)/dt [1]: 1, or on its way to slow_fraction while REQ_SLOW
        self.ref_lag_s = 0.0  # loop time minus reference time [s] (exactly 0 until the first slow-down)

    def _build_buffers(self, cfg: Config, reference: Reference) -> None:
        """The cycle's buffers: counts, speeds, the odometry calibration's, pose, reference, law output, duties."""
        self.counts = [0, 0, 0, 0]
        self.speed = [0.0] * 4
        self.prev_speed = [0.0] * 4
        # Odometry calibration ([odometry], docs/odometry.md): eq. 48 and the EKF's prediction integrate the wheel
        # speeds through M = h(0)^-1 K h(0), the calibrated kinematics. With the identity K (the defaults) they
        # integrate the measured speeds themselves, the same lists, so the default outputs keep their bits.
        od = cfg.odometry
        k_odo = (float(od.sideways_scale), float(od.forward_scale), float(od.rotation_scale))
        self.odo_calibrated = k_odo != (1.0, 1.0, 1.0)
        self.odo_m = [0.0] * 16
        odometry_correction(k_odo[0], k_odo[1], k_odo[2], self.odo_m)
        #: The wheel speeds the dead reckoning and the EKF integrate: M theta_dot(k-1), M theta_dot(k).
        self.dr_prev = [0.0] * 4 if self.odo_calibrated else self.prev_speed
        self.dr_speed = [0.0] * 4 if self.odo_calibrated else self.speed
        self.pose = list(reference.start_pose)
        #: The pose the law sees: the dead-reckoned one, or the EKF's (its own list, updated in place).
        self.law_pose = self.loc.pose if self.loc_ekf else self.pose
        self.ref = [0.0] * REF_LEN
        self.out = [0.0] * OUT_LEN
        self.duties = [0.0] * 4
        self.applied = [0.0] * 4  # voltage commanded last cycle [V], after saturation, for the observer
        self.truth = [NAN] * 7
        self.zeros = [0.0] * 4

    def _reset_cycle_state(self, hal: HalLike) -> None:
        """The cycle's state before the first cycle: indices, flags, the stale and overrun bookkeeping, counters."""
        self.k = 0  # cycle index
        self.flags = 0
        self.stale_run = 0  # loop periods since the last fresh reading (0 when this one is fresh)
        self._fresh_tick = -1  # period index of the last fresh reading (start()'s reading is period -1)
        self._gap = 1  # periods this cycle's fresh reading spans since the one before (1 without a gap)
        self._limited = False  # this cycle's saturation reached the drive limit (the flag waits for write())
        self.pose_valid = True  # False once the dead reckoning stopped integrating in FAULT (motion went unmeasured)
        self._epoch = hal.count_epoch  # the counters' origin the estimator was seeded from (HalLike.count_epoch)
        self.counters = {  # event counters for metrics (updated in place, never rebuilt)
            "stale_cycles": 0,
            "held_cycles": 0,
            "predicted_cycles": 0,  # stale cycles ridden through on the observer's prediction
            "stale_episodes": 0,  # runs of stale cycles (each ends at the next fresh reading, or with the run)
            "longest_stale_periods": 0,  # the longest time without fresh feedback, in loop periods
            "longest_missed_periods": 0,  # the longest stall of the loop itself (periods missed in a row)
            "pose_frozen_cycles": 0,  # cycles in FAULT in which the dead reckoning did not integrate
            "saturated_cycles": 0,
            "encoder_glitches": 0,
            "exceptions": 0,
            "overruns": 0,  # cycles that followed one or more missed periods
            "missed_periods": 0,  # loop periods the firmware did not run (the plant kept moving)
            "null_space_trips": 0,  # FAULTs from the null-space residual (a stuck encoder)
        }
        self.missed_total = 0  # periods missed since start: keeps the reference time on the plant's clock
        self._missed_now = 0  # periods missed just before this cycle (0 on a normal cycle)
        self._last_ticks = 0
        self._reseed = False  # restart the estimator at the next fresh reading (after a gap, or a stale start)
        self.last_exception: BaseException | None = None
        self._last_overruns = 0
        self._stop_requested = False  # set by request_stop(), e.g. from a signal handler; read by run()
        self._fault_t: float | None = None  # loop time of the first cycle that ended in FAULT

    # -- lifecycle ---------------------------------------------------------------------------------------
    def start(self) -> None:
        """Configure and activate the HAL, take the first reading, and go ARMED -> RUNNING."""
        self.hal.configure()
        self.hal.activate()
        # A stale first reading (its feedback frame lost) is not where the counters are: seed again on the first
        # fresh one. The start's reading is period -1: cycle 0 is one period after it.
        self._reseed = not self.hal.read(self.counts)
        self._fresh_tick = -1
        self.estimator.reset(self.counts)
        self.law_object.reset()
        self.safety.arm()
        self.safety.start()

    def operator_reset(self) -> bool:
        """The explicit operator reset: FAULT or STOPPED -> INIT -> ARMED, from a fresh reading.

        The estimator and the law's state slot restart (either may hold the value that faulted); the
        dead-reckoned pose is kept. RUNNING needs a separate ``safety.start()``: a reset never moves the robot.
        Returns False when there was nothing to reset.
        """
        if not self.safety.reset():
            return False
        self.hal.enable_outputs()  # the FAULT's disable ends with the reset; RUNNING still needs start()
        self.hal.read(self.counts)
        self.estimator.reset(self.counts)
        self.law_object.reset()
        self.stale_run = 0
        self._fresh_tick = self.k + self.missed_total - 1
        self.null_space.reset()
        return self.safety.arm()

    def request_stop(self) -> None:
        """Ask :meth:`run` to end before its next cycle, with the controlled stop (zeros out, HAL deactivated).

        Only sets a flag, so it is safe to call from a signal handler; the cycle under way completes first.
        """
        self._stop_requested = True

    def finish(self) -> None:
        """A controlled stop: STOPPED (a FAULT stays FAULT), zeros out, HAL deactivated."""
        self.safety.stop()
        try:
            self.hal.write(self.zeros)
        finally:
            self.hal.deactivate()

    # -- the cycle -----------------------------------------------------------------------------------------
    def read(self) -> None:
        fresh = self.hal.read(self.counts)
        tick = self.k + self.missed_total  # this cycle's period index on the plant's clock
        if fresh:
            self._gap = tick - self._fresh_tick
            self._fresh_tick = tick
            self.stale_run = 0
            epoch = self.hal.count_epoch
            if epoch != self._epoch:
                # The counters restarted from another origin (a node rebooted during a ride-through): the jump is
                # not motion, so the estimator starts again from this reading.
                self._epoch = epoch
                self._reseed = True
        else:
            # Time since the last fresh reading, in periods: missed periods count, so the limit is a time.
            c = self.counters
            if not self.stale_run:
                c["stale_episodes"] += 1
            run = self.stale_run = tick - self._fresh_tick
            if run > c["longest_stale_periods"]:
                c["longest_stale_periods"] = run
            c["stale_cycles"] += 1
            self.flags |= F_STALE

    def update(self, t: float) -> None:
        """The cycle's computation, as its steps: estimate, dead-reckon, reference, law, saturate.

        The steps run the checks of :mod:`mwomr.firmware.monitors` (in the order of ``monitors.CHECKS``) and send
        the safety machine to FAULT with the reason a check returns. The steps after a FAULT still run, so that
        telemetry shows what the law would have done; :meth:`write` then sends zeros.
        """
        missed = self._missed_now
        safety = self.safety
        # 1. estimate, with the checks on feedback and estimate
        self.estimate(missed)
        # 2. dead-reckon: after missed periods the robot moved for missed + 1 periods since the last reading. In
        # FAULT it stops: the duties are zero and the speeds are held, predicted or implausible, so integrating them
        # would move the pose while the robot stops (1.45 m of drift was seen); the pose is then marked invalid.
        if safety.state is _FAULT:
            self.flags |= F_POSE_FROZEN
            self.counters["pose_frozen_cycles"] += 1
            self.pose_valid = False
        else:
            if self.odo_calibrated:
                apply_correction(self.odo_m, self.prev_speed, self.dr_prev)
                apply_correction(self.odo_m, self.speed, self.dr_speed)
            dead_reckon_step(self.pose, self.dr_prev, self.dr_speed, self.T * (1 + missed), self.r, self.ab)
        # 3. reference; with localization.mode = "ekf" first the localise step, and the reference on its own time
        if self.loc_ekf:
            self.localize(missed)
            self.evaluate_reference(t, self.T * (1 + missed))
        else:
            self.reference.evaluate(t, self.ref)
        # 4. law, and the tracking-error check on the errors it computed
        out = self.out
        self.law(self.law_pose, self.speed, self.ref, self.gains, out)
        fault = tracking_error(out[OUT_E], out[OUT_E + 1], out[OUT_E + 2], self.pos_limit, self.head_limit)
        if fault:
            safety.fault(fault)
        # 5. saturate, and the non-finite command check (SAT_OK is 0: the common case tests nothing more)
        res = saturate(out, self.full_duty_V, self.scale, self.duties)
        if res == SAT_LIMITED:
            self._limited = True  # flagged and counted in write(), only if these duties go out
        elif res:
            fault = nonfinite_command(res)
            if fault:
                safety.fault(fault)

    def localize(self, missed: int) -> None:
        """The EKF's step (``localization.mode = "ekf"``): predict with the speeds the dead reckoning integrated,
        fuse the HAL's pending fix, and act on the filter's health (``REQ_STOP``: FAULT LOCALIZATION).

        In FAULT the wheel speeds are held, predicted or implausible (the dead reckoning stops integrating them), so
        the filter predicts with the wheels at rest: its clock keeps the loop's, fixes go on being fused, and the
        coast to a stop, which no encoder measured, is corrected by the next fix.
        """
        src = self._fix_source
        loc = self.loc
        if self.safety.state is _FAULT:
            z = self.zeros
            loc.predict(z, z, self.T * (1 + missed))
        else:
            loc.predict(self.dr_prev, self.dr_speed, self.T * (1 + missed))  # the calibrated speeds, as eq. 48's
        if src is not None:
            f = src()
            if f is not None:
                loc.fix(f.t_meas_s, f.x_m, f.y_m, f.psi_rad)
        # Only a moving robot is stopped: in ARMED (after an operator reset, say) the filter goes on fusing fixes,
        # and its covariance can come back under the bound before safety.start().
        if loc.status.request == REQ_STOP and self.safety.state is _RUNNING:
            self.safety.fault(FaultReason.LOCALIZATION)

    def evaluate_reference(self, t: float, dt: float) -> None:
        """The reference at its own time tau (``localization.mode = "ekf"``): tau_dot = :attr:`ref_rate`, which
        slews towards ``localization.slow_speed_fraction`` while the filter requests a slow-down and back to 1
        after. Q_r_dot = rate Q_r'(tau), Q_r_ddot = rate^2 Q_r''(tau) + rate_dot Q_r'(tau): the path is the same,
        only slower. ``dt``: this cycle's step [s]."""
        target = self.slow_fraction if self.loc.status.request == REQ_SLOW else 1.0
        rate = self.ref_rate
        rate_dot = 0.0
        if rate != target:
            d = self.rate_slew_per_s * dt
            if rate < target:
                rate = rate + d if rate + d < target else target
            else:
                rate = rate - d if rate - d > target else target
            rate_dot = (rate - self.ref_rate) / dt
            self.ref_rate = rate
        if rate != 1.0:
            self.ref_lag_s += (1.0 - rate) * dt
        ref = self.ref
        self.reference.evaluate(t - self.ref_lag_s, ref)
        if rate != 1.0 or rate_dot != 0.0:
            r2 = rate * rate
            vx, vy, vp = ref[3], ref[4], ref[5]
            ref[3] = rate * vx; ref[4] = rate * vy; ref[5] = rate * vp  # noqa: E702
            ref[6] = r2 * ref[6] + rate_dot * vx
            ref[7] = r2 * ref[7] + rate_dot * vy
            ref[8] = r2 * ref[8] + rate_dot * vp

    def estimate(self, missed: int) -> None:
        """The wheel speeds from this cycle's reading, and the checks on feedback and estimate: the device's own
        fault, missed periods, stale feedback, encoder glitch, null space, wheel speed. ``missed``: periods missed
        before this cycle."""
        safety = self.safety
        sp, prev = self.speed, self.prev_speed
        prev[0], prev[1], prev[2], prev[3] = sp[0], sp[1], sp[2], sp[3]
        hal = self.hal
        fault = device_fault(hal.device_fault, hal.device_fault_reason)
        if fault:
            safety.fault(fault)
        if missed:
            fault = missed_periods(missed, self.max_missed)
            if fault:
                safety.fault(fault)
        if self.stale_run:
            # Ride through a feedback gap: the observer predicts the speeds from the voltages applied (its model
            # and bias), and the first fresh reading corrects it over the whole gap (the counters are absolute).
            # Stop once the gap is longer than safety.stale_ride_through_ms.
            fault = stale_feedback(self.stale_run, self.max_stale)
            if fault:
                safety.fault(fault)
            est = self.estimator
            if est.can_predict and not self._reseed:
                est.predict(self.applied, sp)
                self.counters["predicted_cycles"] += 1
                self.flags |= F_PREDICTED
            else:
                # No model to predict with (diff, window), or nothing fresh yet to predict from: hold, reseed.
                self.counters["held_cycles"] += 1
                self.flags |= F_HELD
                self._reseed = True
        elif missed or self._reseed:
            self._hold_and_reseed()
        else:
            est = self.estimator
            est.update(self.counts, self.applied, sp)
            # After a ridden-through gap the counts moved for every period of it: so may the glitch bound.
            gap = self._gap
            fault = encoder_glitch(est.last_delta, self.glitch_counts if gap <= 1 else self.glitch_counts * gap)
            if fault:
                self.counters["encoder_glitches"] += 1
                safety.fault(fault)
            fault = self.null_space.check(sp)
            if fault:
                if safety.state is not _FAULT:
                    self.counters["null_space_trips"] += 1
                safety.fault(fault)
        fault = wheel_speed(sp, self.speed_limit)
        if fault:
            safety.fault(fault)

    def _hold_and_reseed(self) -> None:
        """Tolerate missed periods or a feedback gap: this reading spans more than one period (or, at start, it is
        the first real one), so a one-period estimator would see a speed spike or a count jump. Hold the estimate
        and restart the estimator from this reading at the held speed."""
        self._reseed = False
        sp = self.speed
        est = self.estimator
        est.reset(self.counts)
        om = est.omega
        om[0], om[1], om[2], om[3] = sp[0], sp[1], sp[2], sp[3]
        self.counters["held_cycles"] += 1
        self.flags |= F_HELD

    def write(self) -> None:
        duties = self.duties
        if not self.safety.duty_allowed():
            duties[0] = duties[1] = duties[2] = duties[3] = 0.0
            if self.safety.state is _FAULT and not self.hal.outputs_disabled:
                # The cycle that faults sends zero duty WITH the device's disable (CAN: Mode=DISABLE), not zero
                # duty on enabled drivers until the controlled stop deactivates them 25-42 ms later.
                self.hal.disable_outputs()
        elif self._limited:
            # Saturated only when the saturated duties go out: zeros forced by the safety state are not a limit.
            self.flags |= F_SATURATED
            self.counters["saturated_cycles"] += 1
        self.hal.write(duties)
        full = self.full_duty_V
        a = self.applied
        a[0], a[1], a[2], a[3] = duties[0] * full, duties[1] * full, duties[2] * full, duties[3] * full

    def log(self, t: float) -> None:
        ring = self.ring
        off = ring.slot()
        if off < 0:
            return
        b = ring.buf
        p, r, o, du, sp, tr = self.pose, self.ref, self.out, self.duties, self.speed, self.truth
        # Straight-line stores in COLUMNS order: unrolled, the row costs about a third less than with loops.
        b[off] = t
        b[off + 1] = p[0]; b[off + 2] = p[1]; b[off + 3] = p[2]  # noqa: E702
        b[off + 4] = r[0]; b[off + 5] = r[1]; b[off + 6] = r[2]  # noqa: E702
        b[off + 7] = o[OUT_E]; b[off + 8] = o[OUT_E + 1]; b[off + 9] = o[OUT_E + 2]  # noqa: E702
        b[off + 10] = o[OUT_S]; b[off + 11] = o[OUT_S + 1]; b[off + 12] = o[OUT_S + 2]  # noqa: E702
        b[off + 13] = o[0]; b[off + 14] = o[1]; b[off + 15] = o[2]; b[off + 16] = o[3]  # noqa: E702
        b[off + 17] = du[0]; b[off + 18] = du[1]; b[off + 19] = du[2]; b[off + 20] = du[3]  # noqa: E702
        b[off + 21] = sp[0]; b[off + 22] = sp[1]; b[off + 23] = sp[2]; b[off + 24] = sp[3]  # noqa: E702
        b[off + 25] = self.safety.state  # an IntEnum is its number; ``.value`` is a slow descriptor (0.15 us)
        b[off + 26] = self.flags
        b[off + 27] = tr[0]; b[off + 28] = tr[1]; b[off + 29] = tr[2]  # noqa: E702
        b[off + 30] = tr[3]; b[off + 31] = tr[4]; b[off + 32] = tr[5]; b[off + 33] = tr[6]  # noqa: E702
        if self.loc_ekf:
            lp, ls = self.loc.pose, self.loc.status
            b[off + 34] = lp[0]; b[off + 35] = lp[1]; b[off + 36] = lp[2]  # noqa: E702
            b[off + 37] = ls.pos_std_m; b[off + 38] = ls.flags  # noqa: E702
        else:
            b[off + 34] = b[off + 35] = b[off + 36] = b[off + 37] = b[off + 38] = NAN
        ring.commit()

    def step(self) -> None:
        """One cycle at t = (k + periods missed so far) * T. Never raises: an exception is a FAULT with zeros written.

        Periods missed (the clock's ticks advanced by more than one since the last cycle) are flagged OVERRUN and
        counted; a stall longer than ``safety.overrun_ride_through_ms`` is a FAULT (OVERRUN).
        """
        self.flags = 0
        self._missed_now = 0
        self._limited = False
        clock = self.hal.clock
        ov = clock.overruns
        # Missed periods from the clock's tick count: a gap of g ticks since the last cycle is g - 1 missed
        # (a clock restarted by run() gives a gap < 1, which is none).
        ticks = clock.ticks
        gap = ticks - self._last_ticks
        self._last_ticks = ticks
        if gap > 1 and self.k > 0:
            self._missed_now = gap - 1
            self.missed_total += gap - 1
            self.counters["missed_periods"] += gap - 1
            if gap - 1 > self.counters["longest_missed_periods"]:
                self.counters["longest_missed_periods"] = gap - 1
        if ov != self._last_overruns or self._missed_now:
            self._last_overruns = ov
            self.flags |= F_OVERRUN
            self.counters["overruns"] += 1
        t = (self.k + self.missed_total) * self.T
        try:
            self.read()
            self.update(t)
            self.write()
            if self.hal.has_truth:
                self.hal.read_truth(self.truth)
        except Exception as exc:  # noqa: BLE001 - the loop must not raise into the motors
            self.counters["exceptions"] += 1
            self.last_exception = exc
            self.safety.fault(FaultReason.INTERNAL)
            d = self.duties
            d[0] = d[1] = d[2] = d[3] = 0.0
            try:
                self.hal.disable_outputs()
                self.hal.write(self.zeros)
            except Exception:  # noqa: BLE001 - nothing more can be done from inside the cycle
                pass
        if self.safety.state is _FAULT:
            self.flags |= F_FAULTED
            if self._fault_t is None:
                self._fault_t = t
        self.log(t)
        self.k += 1

    def run(
        self,
        n_cycles: int,
        consumer: Callable[[Sequence[float]], None] | None = None,
        drain_every: int | None = None,
        progress: Callable[[int, int], None] | None = None,
        stop_on_fault: bool = False,
        realtime: RealtimeLike | None = None,
        on_running: Callable[[], None] | None = None,
    ) -> None:
        """Run ``n_cycles`` cycles from start to a controlled stop.

        The telemetry consumer stands in for the lower-priority logging loop: it drains the ring every
        ``drain_every`` cycles (default: ``telemetry.drain_period_ms``, which the ring holds twice), between ticks.
        A consumer with a ``write_block`` method (:class:`~mwomr.firmware.rt.telemetry.TelemetryStore`) takes the
        pending rows as at most two contiguous blocks of memory, the fast path of a real-time loop.
        ``progress(k, n)`` is called at the same points.

        ``realtime`` (a ``RealtimeSettings``) is entered once the loop is RUNNING and left before the controlled
        stop; its ``safe_point()`` runs where telemetry is drained, between ticks, never inside a cycle.
        :meth:`request_stop` ends the run early, between cycles. ``on_running()`` is called once the HAL has
        started and the loop is RUNNING, before real time is entered and before the first cycle (a caller's notice
        that must follow every start-up error, such as the classic protocol's warning).
        """
        if drain_every is None:
            drain_every = self.drain_every
            check_ring_holds(self.ring.capacity, drain_every, self.cfg)
        elif not 1 <= drain_every <= self.ring.capacity // 2:
            raise ValueError(f"drain_every = {drain_every}: the ring ({self.ring.capacity} rows) must hold two "
                             "drain intervals")
        self.start()
        try:
            if on_running is not None:
                on_running()
            if realtime is not None:
                realtime.enter()
                # Meanwhile a node on a bus kept sending: drain that backlog (hundreds of feedback frames, 5-8 ms
                # of the CAN HAL's read here) now, before the clock starts, so that cycle 0's read holds one
                # period's frames and cycle 0 ends within its period (docs/reliability.md, the first cycle).
                self.hal.read(self.counts)
                # Setting up (mlockall above all) can take longer than a period: count deadlines from here.
                self.hal.clock.start()
                # ... and the start's reading is that long ago too (0.5 s and more on a loaded host): the wheels
                # may have moved meanwhile, so cycle 0's counts span an unknown time. Seed the estimator again from
                # them instead of reading their change as one period's motion (an ENCODER glitch at t = 0).
                self._reseed = True
            for k in range(n_cycles):
                if self._stop_requested:
                    break
                self.step()
                if k % drain_every == drain_every - 1:
                    if consumer is not None:
                        self.ring.drain(consumer)
                    if progress is not None:
                        progress(k + 1, n_cycles)
                    if realtime is not None:
                        realtime.safe_point()
                if stop_on_fault and self.safety.state is State.FAULT:
                    break
                self.hal.wait_tick()
        finally:
            if realtime is not None:
                realtime.exit()
            self.finish()
            if consumer is not None:
                self.ring.drain(consumer)
            if progress is not None:
                progress(n_cycles, n_cycles)

    @property
    def fault_t_s(self) -> float | None:
        """Loop time of the first FAULT [s] (None if the loop never faulted): the first cycle flagged FAULTED."""
        return self._fault_t

    @property
    def cycles(self) -> int:
        return self.k

    @property
    def telemetry_ok(self) -> bool:
        """Every cycle is a row, or its drop was counted."""
        return self.ring.rows_written + self.ring.rows_dropped == self.k


def check_ring_holds(capacity: int, drain_every: int, cfg: Config) -> None:
    """Raise ConfigError when a ring of ``capacity`` rows cannot hold two drain intervals of ``drain_every`` rows.

    The one rule, used by the loop for the ring it is given and by the configuration's cross-checks at load time.
    """
    if capacity < 2 * drain_every:
        raise ConfigError("telemetry.ring_rows", capacity,
                          f"must hold two drain intervals (telemetry.drain_period_ms = "
                          f"{cfg.telemetry.drain_period_ms:g} ms = {drain_every} rows at loop.period_s = "
                          f"{cfg.loop.period_s:g} s): at least {2 * drain_every} rows")


assert COL["t_s"] == 0 and COL["state"] == 25 and COL["true_x_m"] == 27 and COL["est_x_m"] == 34 and N_COLS == 39
