"""The pre-flight wiring check (``mwomr check``), with the wheels off the ground.

Wrong wiring is the first thing that goes wrong on a real robot, and the control law cannot survive it: a
swapped cable or an inverted encoder turns the feedback positive. So before the first run:

1. every encoder is read, and must stand still with zero duty;
2. each motor in turn gets a short positive pulse (``--pulse-duty`` for ``--pulse-ms``), then the same pulse
   reversed to stop it again, and the check waits until every wheel is still;
3. the counts that moved during the forward pulse say what is wired how. The kinematics (eq. 5, the order of
   ``kinematics.Wheel``) want a positive duty on wheel i to raise wheel i's count and no other:

   * wheel i's count rose, no other moved: **ok**;
   * wheel i's count fell: **inverted** (the motor turns backwards, or the encoder counts backwards);
   * another wheel's count moved instead: **swapped** (motor or encoder cables of the two wheels, or the
     configuration maps them the other way);
   * nothing moved: **no_motion**; several counts moved: **crosstalk**.

The pulse is open loop on purpose: a closed-loop stop would accelerate exactly the wheels whose wiring is wrong.

:func:`run_check` does it on any HAL and returns a :class:`CheckReport`; :func:`default_hal` is the HAL, and the
clock it needs, that ``mwomr check --hal NAME`` uses.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any, Callable

from ...firmware.config import Config
from ...firmware.fpga.personality import encoder_delta
from ...firmware.kinematics import Wheel
from ...hal import Hal, make_hal

MAX_PULSE_DUTY = 0.5  # a pre-flight pulse needs little torque; more is a typing error, not a test
STILL_WINDOW_MS = 100.0  # stillness is judged over this window ...
STILL_COUNTS = 2  # ... during which no count may move by more than this

HINTS = {
    "ok": "count rose: direction and encoder sign agree with the kinematics",
    "inverted": ("count fell: the motor turns backwards or the encoder counts backwards. Watch the wheel during "
                 "the pulse: forwards is the way it turns when the robot drives straight ahead (all four duties "
                 "positive, +Y of the body frame). It turned forwards: set nifpga.wheel{n}_encoder_inverted = true "
                 "(or swap encoder A/B); it turned backwards: set nifpga.wheel{n}_motor_inverted = true (or swap "
                 "the motor leads)"),
    "swapped": ("the count of wheel {m} moved instead: the motor or encoder cables of wheels {n} and {m} are "
                "swapped, or nifpga.wheel{n}_* / nifpga.wheel{m}_* map them the other way round"),
    "no_motion": ("no count moved: check the motor supply and driver enable, the PWM and direction wiring "
                  "(nifpga.wheel{n}_pwm, _direction_dio, _direction_bit) and the encoder cable"),
    "crosstalk": ("several counts moved: a wheel touches the ground or another wheel, or encoder lines are "
                  "shorted; lift the robot and check the cables"),
    "no_feedback": "the HAL reported no fresh encoder feedback (device fault); see the HAL's error",
    "not_still": ("encoders moved with zero duty: let the wheels stop, lift the robot off the ground, and check for "
                  "noisy encoder lines"),
}


@dataclass
class WheelResult:
    """What pulsing one wheel showed."""

    wheel: int  # 1..4, as the paper numbers them
    name: str
    channels: str | None
    deltas: list[int]  # count change of every wheel during the forward pulse
    verdict: str
    moved_wheel: int | None  # 1..4: whose count moved, when exactly one did
    hint: str


@dataclass
class CheckReport:
    hal: str
    pulse_duty: float
    pulse_ms: float
    min_counts: int
    idle_still: bool
    idle_deltas: list[int]
    wheels: list[WheelResult] = field(default_factory=list)
    swapped_pairs: list[list[int]] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return self.idle_still and len(self.wheels) == 4 and all(w.verdict == "ok" for w in self.wheels)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["ok"] = self.ok
        return d


def classify(i: int, deltas: list[int], min_counts: int) -> tuple[str, int | None]:
    """Verdict for a positive pulse on wheel ``i`` (0-based) that changed the counts by ``deltas``.

    Returns the verdict and, when exactly one count moved, that wheel's index (0-based).
    """
    movers = [j for j in range(4) if abs(deltas[j]) >= min_counts]
    if not movers:
        return "no_motion", None
    if len(movers) > 1:
        return "crosstalk", None
    j = movers[0]
    if j != i:
        return "swapped", j
    return ("ok" if deltas[i] > 0 else "inverted"), j


def _loopback_channels(i: int) -> str:
    from ...firmware.fpga.registers import DEFAULT_WHEELS

    c = DEFAULT_WHEELS[i]
    return f"{c.encoder} {c.pwm} {c.dio}.{c.dio_bit}"


def _ticks(ms: float, period_s: float) -> int:
    return max(1, int(round(ms * 1e-3 / period_s)))


class _Session:
    """The check's view of an active HAL: counts, ticks, duties."""

    def __init__(self, hal: Hal) -> None:
        self.hal = hal
        self.period_s = float(hal.cfg.loop.period_s)
        self.counts = [0, 0, 0, 0]
        self.zeros = [0.0, 0.0, 0.0, 0.0]

    def snapshot(self) -> list[int] | None:
        if not self.hal.read(self.counts):
            return None
        return list(self.counts)

    def hold(self, duties: list[float], ticks: int) -> None:
        self.hal.write(duties)
        for _ in range(ticks):
            self.hal.wait_tick()

    def wait_still(self, max_s: float) -> tuple[bool, list[int]]:
        """Zero duty until no count moves by more than STILL_COUNTS over STILL_WINDOW_MS, for at most max_s."""
        window = _ticks(STILL_WINDOW_MS, self.period_s)
        budget = max(1, int(math.ceil(max_s / (window * self.period_s))))
        self.hal.write(self.zeros)
        last = [0, 0, 0, 0]
        for _ in range(budget):
            a = self.snapshot()
            self.hold(self.zeros, window)
            b = self.snapshot()
            if a is None or b is None:
                return False, last
            last = [encoder_delta(b[j], a[j]) for j in range(4)]
            if all(abs(d) <= STILL_COUNTS for d in last):
                return True, last
        return False, last


def run_check(
    hal: Hal,
    pulse_duty: float = 0.2,
    pulse_ms: float = 200.0,
    min_counts: int = 20,
    settle_s: float = 20.0,
    describe: Callable[[int], str] | None = None,
) -> CheckReport:
    """Configure and activate ``hal``, pulse each wheel, and always leave it closed with zero duty.

    Parameters
    ----------
    hal : Hal
        An unconfigured HAL (any backend).
    pulse_duty : float
        Duty of the forward pulse, in (0, MAX_PULSE_DUTY].
    pulse_ms : float
        Length of the forward pulse [ms] (the stopping pulse is as long).
    min_counts : int
        A count that changes by at least this much during the pulse "moved".
    settle_s : float
        Longest wait [s] for the wheels to stand still before each pulse.
    describe : callable, optional
        ``describe(i)`` -> the channels of wheel i, for the table; default the HAL's ``describe_wheel``.
    """
    describe_of: Callable[[int], str | None] = describe if describe is not None else hal.describe_wheel
    report = CheckReport(hal.name, pulse_duty, pulse_ms, min_counts, False, [0, 0, 0, 0])
    s = _Session(hal)
    pulse = _ticks(pulse_ms, s.period_s)
    try:
        hal.configure()
        hal.activate()
        report.idle_still, report.idle_deltas = s.wait_still(settle_s)
        if not report.idle_still:
            return report
        for i in Wheel:
            n = i.value + 1
            channels = describe_of(i.value)
            if channels is None and describe is None and hal.name == "loopback":
                channels = _loopback_channels(i.value)  # the loopback HAL names none (Hal.describe_wheel): its wiring's
            still, _ = s.wait_still(settle_s)
            before = s.snapshot()
            if not still or before is None:
                verdict = "no_feedback" if before is None else "not_still"
                report.wheels.append(WheelResult(n, i.name, channels, [0, 0, 0, 0], verdict, None,
                                                 HINTS[verdict].format(n=n)))
                break
            duties = [0.0, 0.0, 0.0, 0.0]
            duties[i.value] = pulse_duty
            s.hold(duties, pulse)
            after = s.snapshot()
            # Stop it again open loop: the same pulse reversed, then zero.
            duties[i.value] = -pulse_duty
            s.hold(duties, pulse)
            hal.write(s.zeros)
            if after is None:
                report.wheels.append(WheelResult(n, i.name, channels, [0, 0, 0, 0], "no_feedback", None,
                                                 HINTS["no_feedback"]))
                break
            deltas = [encoder_delta(after[j], before[j]) for j in range(4)]
            verdict, j = classify(i.value, deltas, min_counts)
            m = None if j is None else j + 1
            report.wheels.append(WheelResult(n, i.name, channels, deltas, verdict, m,
                                             HINTS[verdict].format(n=n, m=m)))
        moved = {w.wheel: w.moved_wheel for w in report.wheels if w.verdict == "swapped" and w.moved_wheel is not None}
        report.swapped_pairs = sorted([a, b] for a, b in moved.items() if a < b and moved.get(b) == a)
    finally:
        hal.close()  # zero duty, deactivate, release: whatever happened above
    return report


def default_hal(name: str, cfg: Config, seed: int = 0) -> Hal:
    """The HAL ``mwomr check --hal NAME`` uses, with the clock that backend needs."""
    from ...firmware.rt.clock import LockstepClock, MonotonicClock

    period = float(cfg.loop.period_s)
    if name == "loopback":
        # Off the ground: no load (the plant's lumped disturbance would spin the wheels by itself) and no
        # no-slip constraint coupling the wheels through the body.
        from ...host_sim.world import make_world

        lifted = cfg.replace({"plant": {"wheels_on_ground": False}})
        return make_hal("loopback", lifted, LockstepClock(period), world=make_world(lifted, seed))
    if name == "nifpga":
        # With the timer IRQ the FPGA paces the check; the lockstep clock only keeps the books.
        host = str(cfg.nifpga.tick_source) == "host"
        return make_hal("nifpga", cfg, MonotonicClock(period) if host else LockstepClock(period))
    return make_hal(name, cfg, MonotonicClock(period))


def zero_outputs(hal: Hal) -> None:
    """Open ``hal``, drive every output to zero and close it (``mwomr check --zero``, for a stop script)."""
    try:
        hal.configure()  # configure drives every duty to zero and switches the PWM off
    finally:
        hal.close()
