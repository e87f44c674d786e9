"""``mwomr identify``: excite the wheels open loop through any HAL and fit eq. 9 in the firmware's command units.

What it does, on any backend (loopback on either plant, ``nifpga`` on the robot, ``can`` over the bus):

1. configure and activate the HAL, and wait (up to ``STILL_TIMEOUT_S``) until every encoder stands still; a robot
   still moving then is recorded (``started_still``, the fastest wheel): the fit starts from any state, and the
   motion at zero duty is part of what it calls d (the ideal plant's disturbance keeps its wheels turning);
2. on the floor, size the excitation from the declared travel envelope ``max_travel_m``: a probe pulse of
   ``PROBE_S`` at the excitation's duty (all wheels forward, then the same pulse reversed) measures the wheels'
   acceleration alpha, and the doublets' pulse length is chosen so that their excursion bound
   ``r alpha hold (hold + gap)`` (:func:`~mwomr.tools.runs.identify_fit.doublet_segments`) is
   ``ENVELOPE_DESIGN_SHARE`` of the envelope, at most ``hold_s``;
3. play the excitation period by period: write the duties, wait for the tick, read the counters. On the floor
   the doublets (forward and back, sideways both ways, turns both ways and the two diagonals) end where they
   began; lifted (``--lifted``), steps and pauses
   (:func:`~mwomr.tools.runs.identify_fit.excitation_segments`) spin the wheels in the air;
4. stop at once (zero duty, HAL closed) when a safe limit is crossed: a wheel faster than
   ``safety.wheel_speed_limit_rad_s``, the robot dead-reckoned farther than ``max_travel_m`` from its start (on the
   floor, checked every period), or the HAL reporting no fresh feedback;
5. fit eq. 9, ``J0 theta_ddot + b0 theta_dot + d = v``, with ``v = duty * drive.supply_voltage_V`` [V], the
   command the firmware's law gives (:func:`~mwomr.tools.runs.identify_fit.fit_eq9`: a state-variable filter, no
   differenced counts), and offer the largest filtered residual as a (lower) bound of ``d_bar``.

The result is a TOML fragment of ``[robot]`` overrides for ``--config`` and the fit quality (R^2, residual RMS
and maximum, the regressor's condition number). The duty limit is ``MAX_DUTY``: identification needs a clean
signal, not the drive's full power.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import numpy as np

from ...firmware.config import Config
from ...firmware.fpga.personality import encoder_delta
from ...firmware.kinematics import wheel_to_pose_rate
from ...hal import Hal
from .identify_fit import Eq9Fit, doublet_segments, excitation_segments, fit_eq9

MAX_DUTY = 0.6  # identification needs a clean signal, not the drive's full power
DEFAULT_DUTY = 0.4
DEFAULT_HOLD_S = 0.4
DEFAULT_MAX_TRAVEL_M = 0.3  # the declared travel envelope: a clear floor of this radius around the robot
STILL_TIMEOUT_S = 2.0
#: The share of the envelope the excitation is designed to use at most (its doublets' bound); the rest is room for
#: what the bound does not cover (a disturbance, the patterns' drift), and the abort guards the whole envelope.
ENVELOPE_DESIGN_SHARE = 0.4
PROBE_S = 0.04  # length of the probe pulse that measures the wheels' acceleration before the excitation [s]
DOUBLET_GAP_S = 0.1  # zero duty between a doublet's pulses [s] (identify_fit.doublet_segments says why)
MIN_HOLD_S = 0.05  # shortest doublet pulse: below it the fit sees too little motion


class IdentifyAborted(RuntimeError):
    """The excitation crossed a safe limit; the HAL was stopped and closed. The message says which."""


@dataclass
class IdentifyResult:
    """What :func:`identify` measured and fitted.

    Attributes
    ----------
    hal : str
        The backend's name.
    lifted : bool
        Whether the wheels were off the ground (as the caller declared; a simulated world was built so).
    duty, hold_s : float
        The excitation's duty and step length.
    supply_V : float
        The firmware's ``drive.supply_voltage_V``: the command is ``duty * supply_V`` [V].
    counts_per_rev : int
        The firmware's ``encoder.counts_per_rev``, used to turn counts into radians.
    periods : int
        Control periods the excitation ran.
    max_speed_rad_s : float
        Largest wheel speed seen (counts differenced over one period) [rad/s].
    max_travel_m : float
        Largest dead-reckoned distance from the start [m] (0 lifted).
    started_still : bool
        The encoders stood still with zero duty before the excitation.
    fit : Eq9Fit
        The eq. 9 fit, in volts.
    envelope_m : float
        The declared travel envelope [m] (the abort limit on the floor).
    probe_accel_rad_s2 : float or None
        The wheels' acceleration the probe pulse measured [rad/s^2] (None lifted).
    true_max_travel_m : float or None
        Largest true distance from the start [m], where the HAL sees the plant (loopback); else None.
    """

    hal: str
    lifted: bool
    duty: float
    hold_s: float
    supply_V: float
    counts_per_rev: int
    periods: int
    max_speed_rad_s: float
    max_travel_m: float
    started_still: bool
    fit: Eq9Fit
    envelope_m: float = DEFAULT_MAX_TRAVEL_M
    probe_accel_rad_s2: float | None = None
    true_max_travel_m: float | None = None
    commands: np.ndarray = field(repr=False, default_factory=lambda: np.zeros((0, 4)))
    counts: np.ndarray = field(repr=False, default_factory=lambda: np.zeros((0, 4)))

    def overrides(self) -> dict[str, dict[str, float]]:
        """``Config.replace`` overrides for the firmware: the fitted J0, b0 and d_bar (volts)."""
        return self.fit.overrides()

    def to_dict(self) -> dict[str, Any]:
        f = self.fit
        return {
            "hal": self.hal, "lifted": self.lifted, "duty": self.duty, "hold_s": self.hold_s,
            "supply_V": self.supply_V, "counts_per_rev": self.counts_per_rev, "periods": self.periods,
            "max_speed_rad_s": self.max_speed_rad_s, "max_travel_m": self.max_travel_m,
            "started_still": self.started_still, "envelope_m": self.envelope_m,
            "probe_accel_rad_s2": self.probe_accel_rad_s2, "true_max_travel_m": self.true_max_travel_m,
            "J0_Vs2_per_rad": f.J0, "b0_Vs_per_rad": f.b0, "d_bar_V": f.residual_max,
            "J0_per_wheel": list(f.J0_per_wheel), "b0_per_wheel": list(f.b0_per_wheel),
            "r_squared": f.r_squared, "residual_rms_V": f.residual_rms, "residual_max_V": f.residual_max,
            "condition": f.condition, "samples": f.samples, "filter_hz": f.filter_hz,
        }

    def toml_fragment(self) -> str:
        """The overrides as TOML for ``--config``, headed by what was run and the fit's quality."""
        where = "lifted" if self.lifted else "on the floor"
        return (f"# mwomr identify: hal {self.hal}, {where}, duty {self.duty:g} x {self.supply_V:g} V, "
                f"{self.periods} periods\n" + self.fit.toml_fragment())


def _wait_still(hal: Hal, counts: list[int], max_s: float, period_s: float) -> bool:
    """Zero duty until no count moves by more than 2 over 100 ms, for at most ``max_s``."""
    window = max(1, int(round(0.1 / period_s)))
    zeros = [0.0, 0.0, 0.0, 0.0]
    prev = list(counts)
    for _ in range(max(1, int(math.ceil(max_s / (window * period_s))))):
        for _ in range(window):
            hal.write(zeros)  # every period: a CAN driver node advances (lockstep) or stays fed (its watchdog)
            hal.wait_tick()
        if not hal.read(counts):
            return False
        if all(abs(encoder_delta(counts[j], prev[j])) <= 2 for j in range(4)):
            return True
        prev = list(counts)
    return False


def _probe_accel(hal: Hal, counts: list[int], duty: float, period_s: float, rad_per_count: float) -> float:
    """Wheel acceleration [rad/s^2] at ``duty``: a ``PROBE_S`` pulse on all wheels, the same pulse reversed to stop,
    zero duty after. The largest wheel's mean acceleration over the pulse (the speed it reached over the time)."""
    n = max(2, int(round(PROBE_S / period_s)))
    start = list(counts)
    # A command every period, as the loop writes one: over CAN one command pair is one period of the driver
    # nodes (lockstep) and the nodes' watchdog trips on silence (real time); written once, the probe saw one
    # period of motion where n were meant, and the doublets it sized left the envelope.
    for _ in range(n):
        hal.write([duty] * 4)
        hal.wait_tick()
    if not hal.read(counts):
        raise IdentifyAborted("no fresh encoder feedback during the probe pulse: see the HAL's error")
    mid = list(counts)
    for _ in range(n):
        hal.write([-duty] * 4)
        hal.wait_tick()
    hal.write([0.0] * 4)
    if not hal.read(counts):
        raise IdentifyAborted("no fresh encoder feedback during the probe pulse: see the HAL's error")
    # Angle after t = n T under a constant acceleration is alpha t^2 / 2.
    t = n * period_s
    angle = max(abs(encoder_delta(mid[j], start[j])) for j in range(4)) * rad_per_count
    return 2.0 * angle / (t * t)


def design_hold(envelope_m: float, accel_rad_s2: float, wheel_radius_m: float, hold_max_s: float,
                gap_s: float = DOUBLET_GAP_S) -> float:
    """The doublets' pulse length [s] whose excursion bound ``r alpha hold (hold + gap)`` is
    ``ENVELOPE_DESIGN_SHARE`` of the envelope, within [MIN_HOLD_S, hold_max_s]."""
    reach = max(accel_rad_s2, 1e-9) * wheel_radius_m  # [m/s^2] of body travel per wheel acceleration
    c = ENVELOPE_DESIGN_SHARE * envelope_m / reach  # hold^2 + gap hold = c
    h = 0.5 * (-gap_s + math.sqrt(gap_s * gap_s + 4.0 * c))
    return max(MIN_HOLD_S, min(hold_max_s, h))


def identify(
    hal: Hal,
    *,
    lifted: bool = False,
    duty: float = DEFAULT_DUTY,
    hold_s: float = DEFAULT_HOLD_S,
    max_travel_m: float = DEFAULT_MAX_TRAVEL_M,
    filter_hz: float = 10.0,
    progress: Callable[[int, int], None] | None = None,
) -> IdentifyResult:
    """Excite ``hal`` open loop and fit eq. 9; the HAL is always left closed with zero duty.

    Parameters
    ----------
    hal : Hal
        An unconfigured HAL (any backend).
    lifted : bool
        The wheels are off the ground: no travel limit (the robot does not move).
    duty : float
        Duty of the excitation's steps, in (0, MAX_DUTY].
    hold_s : float
        Length of each step [s] (each is followed by a 0.3 s pause); on the floor, the longest doublet pulse (the
        envelope may choose a shorter one).
    max_travel_m : float
        The travel envelope, on the floor: the excitation is sized to use ``ENVELOPE_DESIGN_SHARE`` of it, and it
        is stopped (zero duty) in the period the dead-reckoned position leaves this circle around the start [m].
    filter_hz : float
        Corner of the fit's state-variable filter [Hz].
    progress : callable, optional
        ``progress(periods_done, periods_total)``.

    Raises
    ------
    ValueError
        For a duty or hold outside its range (before the HAL is touched).
    IdentifyAborted
        When a safe limit was crossed, or feedback stopped.
    """
    if not (math.isfinite(duty) and 0.0 < duty <= MAX_DUTY):
        raise ValueError(f"duty {duty}: must be in (0, {MAX_DUTY}]")
    if not (math.isfinite(hold_s) and 0.05 <= hold_s <= 5.0):
        raise ValueError(f"hold {hold_s} s: must be in [0.05, 5] s")
    if not (math.isfinite(max_travel_m) and max_travel_m > 0.0):
        raise ValueError(f"max_travel_m {max_travel_m}: must be > 0 m")
    drive = _Drive.of(hal.cfg)
    rec = _Record()
    counts = [0, 0, 0, 0]
    truth = [0.0] * 7
    try:
        hal.configure()
        hal.activate()
        if not hal.read(counts):
            raise IdentifyAborted("no encoder feedback after activation: see the HAL's error")
        if hal.has_truth and hal.read_truth(truth):
            rec.true_start = (truth[0], truth[1])
            rec.true_travel = 0.0
        rec.still = _wait_still(hal, counts, STILL_TIMEOUT_S, drive.T)
        if lifted:
            segments = excitation_segments(duty, hold_s)
        else:
            rec.accel = _probe_accel(hal, counts, duty, drive.T, drive.rad)
            _wait_still(hal, counts, STILL_TIMEOUT_S, drive.T)
            hold_s = design_hold(max_travel_m, rec.accel, drive.r, hold_s)
            segments = doublet_segments(duty, hold_s, DOUBLET_GAP_S)
        plan: list[Sequence[float]] = []
        for duties, sec in segments:
            plan += [duties] * int(round(sec / drive.T))
        _excite(hal, counts, truth, plan, drive, rec, None if lifted else max_travel_m, progress)
    finally:
        hal.close()
    fit = fit_eq9(rec.cmd, rec.cnt, drive.T, drive.cpr, filter_hz=filter_hz)
    return IdentifyResult(hal.name, lifted, duty, hold_s, drive.supply, drive.cpr, len(rec.cmd), rec.max_speed,
                          rec.max_travel, rec.still, fit, max_travel_m, rec.accel, rec.true_travel, rec.cmd, rec.cnt)


@dataclass(frozen=True)
class _Drive:
    """The configuration's figures the excitation uses."""

    T: float  # [s] loop period
    supply: float  # [V]
    cpr: int  # encoder counts per wheel revolution
    r: float  # [m] wheel radius
    ab: float  # [m] a + b
    speed_limit: float  # [rad/s] safety.wheel_speed_limit_rad_s
    rad: float  # [rad] per count

    @classmethod
    def of(cls, cfg: Config) -> _Drive:
        cpr = int(cfg.encoder.counts_per_rev)
        return cls(T=float(cfg.loop.period_s), supply=float(cfg.drive.supply_voltage_V), cpr=cpr,
                   r=float(cfg.robot.r_m), ab=float(cfg.robot.a_m + cfg.robot.b_m),
                   speed_limit=float(cfg.safety.wheel_speed_limit_rad_s), rad=2.0 * math.pi / cpr)


@dataclass
class _Record:
    """What the excitation recorded: the commands [V] and cumulative counts the fit takes, and its limits' figures."""

    cmd: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))  # (n, 4) [V]
    cnt: np.ndarray = field(default_factory=lambda: np.zeros((1, 4)))  # (n + 1, 4) cumulative counts
    max_speed: float = 0.0  # [rad/s] the fastest wheel
    max_travel: float = 0.0  # [m] dead-reckoned, from the start
    still: bool = False  # the robot was still before the excitation
    accel: float | None = None  # [rad/s^2] the probed wheel acceleration (on the floor)
    true_start: tuple[float, float] = (0.0, 0.0)  # [m]
    true_travel: float | None = None  # [m] where the HAL knows the truth


def _excite(hal: Hal, counts: list[int], truth: list[float], plan: Sequence[Sequence[float]], drive: _Drive,
            rec: _Record, max_travel_m: float | None, progress: Callable[[int, int], None] | None) -> None:
    """Write ``plan`` one duty set per period and record the counts into ``rec``; abort (zero duty first) past
    the wheel speed limit or, on the floor (``max_travel_m`` given), the travel envelope."""
    T, rad, supply, speed_limit = drive.T, drive.rad, drive.supply, drive.speed_limit
    n = len(plan)
    cmd = np.zeros((n, 4))
    cnt = np.zeros((n + 1, 4))
    rec.cmd, rec.cnt = cmd, cnt
    total = [0, 0, 0, 0]
    prev = list(counts)
    pose = [0.0, 0.0, 0.0]
    rate = [0.0, 0.0, 0.0]
    speed = [0.0, 0.0, 0.0, 0.0]
    for k, duties in enumerate(plan):
        hal.write(duties)
        hal.wait_tick()
        if not hal.read(counts):
            raise IdentifyAborted(f"no fresh encoder feedback at period {k}: see the HAL's error")
        for j in range(4):
            dc = encoder_delta(counts[j], prev[j])
            prev[j] = counts[j]
            total[j] += dc
            speed[j] = dc * rad / T
            cmd[k, j] = duties[j] * supply
        cnt[k + 1] = total
        w = max(abs(s) for s in speed)
        rec.max_speed = max(rec.max_speed, w)
        if w > speed_limit:
            raise IdentifyAborted(f"a wheel reached {w:.0f} rad/s at period {k}, beyond "
                                  f"safety.wheel_speed_limit_rad_s = {speed_limit:g}: lower --duty")
        if rec.true_travel is not None and hal.read_truth(truth):
            rec.true_travel = max(rec.true_travel, math.hypot(truth[0] - rec.true_start[0],
                                                              truth[1] - rec.true_start[1]))
        if max_travel_m is not None:
            wheel_to_pose_rate(pose[2], speed, drive.r, drive.ab, rate)
            pose[0] += rate[0] * T
            pose[1] += rate[1] * T
            pose[2] += rate[2] * T
            d = math.hypot(pose[0], pose[1])
            rec.max_travel = max(rec.max_travel, d)
            if d > max_travel_m:
                hal.write([0.0, 0.0, 0.0, 0.0])  # at once, in this period: the close below zeroes it again
                raise IdentifyAborted(f"the robot travelled {d:.2f} m from its start, beyond the envelope "
                                      f"--max-travel-m {max_travel_m:g}: give it room, lower --duty or "
                                      "--hold, or identify it lifted")
        if progress is not None and (k % 500 == 0 or k == n - 1):
            progress(k + 1, n)


def simulated_hal(cfg: Config, seed: int = 0, lifted: bool = False) -> Hal:
    """A loopback HAL on the world of ``cfg`` (``plant.model`` chooses the plant), lifted when asked."""
    from ...firmware.rt.clock import LockstepClock
    from ...hal import make_hal
    from ...host_sim.world import make_world

    if lifted:
        cfg = cfg.replace({"plant": {"wheels_on_ground": False}})
    return make_hal("loopback", cfg, LockstepClock(float(cfg.loop.period_s)), world=make_world(cfg, seed))


def identify_world(cfg: Config, seed: int = 0, lifted: bool = False, **kwargs: Any) -> IdentifyResult:
    """:func:`identify` through a loopback HAL on the simulated world of ``cfg``."""
    return identify(simulated_hal(cfg, seed, lifted), lifted=lifted, **kwargs)


def make_hal_for(name: str, cfg: Config, seed: int = 0, lifted: bool = False) -> Hal:
    """The HAL ``mwomr identify --hal NAME`` uses: a loopback HAL on the simulated world (``plant.model``), lifted
    when asked; on ``nifpga`` the FPGA's timer paces the excitation (``nifpga.tick_source``); others on the wall
    clock."""
    from ...firmware.rt.clock import LockstepClock, MonotonicClock
    from ...hal import make_hal

    period = float(cfg.loop.period_s)
    if name == "loopback":
        return simulated_hal(cfg, seed, lifted)
    if name == "nifpga":
        host = str(cfg.nifpga.tick_source) == "host"
        return make_hal("nifpga", cfg, MonotonicClock(period) if host else LockstepClock(period))
    return make_hal(name, cfg, MonotonicClock(period))
