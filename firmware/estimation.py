"""Wheel-speed estimation from wrapping U32 encoder counters.

At 1 kHz one count of a 4096-count encoder is 2*pi/4096/1e-3 = 1.53 rad/s: differencing raw counts gives a
speed that jumps by that much from one period to the next, and that noise, multiplied by the law's gains,
dominates the command's chattering (NOTES). Three methods, chosen by ``estimator.method``:

``diff``      raw count differencing, (counts(k) - counts(k-1)) / T. The baseline.
``window``    differencing over N periods, (counts(k) - counts(k-N)) / (N T): N times finer, N/2 periods of lag.
``observer``  (default) a three-state tracking observer per wheel on [angle, speed, acceleration bias]. It
              predicts with the nominal wheel model driven by the voltage actually applied last period,
              alpha = (v - b0 omega) / J0 (eq. 9 in volts), and corrects with the measured angle. The bias state
              absorbs the model error (mismatch and disturbance: the d of eq. 9) so the speed has no steady-state bias.
              Its three poles sit at z = exp(-2 pi f_b T), critically damped, f_b = ``estimator.bandwidth_hz``.

Every method keeps the total count as a Python int, so nothing is lost across the U32 wrap, and allocates no
buffers per update.
"""

from __future__ import annotations

from math import exp
from math import tau as TAU  # 2 pi, the one definition (the standard library's)
from typing import MutableSequence, Sequence

from .config import Config
from .fpga.registers import U32_HALF, U32_MASK


def observer_gains(bandwidth_hz: float, period_s: float) -> tuple[float, float, float]:
    """Gains (l1, l2, l3) of the predict-correct observer that put all three error poles at p = exp(-2 pi f T).

    State [theta, omega, beta]; prediction theta += T omega + T^2/2 (alpha + beta), omega += T (alpha + beta);
    correction x += l * (theta_meas - theta_pred). The error matrix (I - l c) F has the characteristic
    polynomial z^3 + (T^2 l3/2 + T l2 + l1 - 3) z^2 + (T^2 l3/2 - T l2 - 2 l1 + 3) z + (l1 - 1); matching it
    to (z - p)^3 gives the closed form below. tests/firmware/test_estimation.py checks the poles numerically.
    """
    p = exp(-TAU * bandwidth_hz * period_s)
    T = period_s
    q = 1.0 - p
    l1 = 1.0 - p * p * p
    l2 = 1.5 * q * q * (1.0 + p) / T
    l3 = q * q * q / (T * T)
    return l1, l2, l3


class WheelSpeedEstimator:
    """Estimates the four wheel speeds [rad/s] from U32 counter readings."""

    METHODS = ("diff", "window", "observer")

    def __init__(self, cfg: Config) -> None:
        self.method = str(cfg.estimator.method)
        if self.method not in self.METHODS:
            raise ValueError(f"estimator.method = {self.method!r}: must be one of {self.METHODS}")
        self.T = float(cfg.loop.period_s)
        self.rad_per_count = TAU / cfg.encoder.counts_per_rev
        self.J0 = cfg.robot.J0_Vs2_per_rad
        self.b0 = cfg.robot.b0_Vs_per_rad
        self.N = int(cfg.estimator.window_cycles)
        self.l1, self.l2, self.l3 = observer_gains(float(cfg.estimator.bandwidth_hz), self.T)
        # Constants of the observer's prediction, computed once rather than on every update.
        self._half_T2 = 0.5 * self.T * self.T
        self._inv_J0 = 1.0 / self.J0
        self.raw = [0, 0, 0, 0]  # last U32 readings
        self.total = [0, 0, 0, 0]  # unwrapped counts since reset
        self.last_delta = [0, 0, 0, 0]  # counts seen in the last period
        self.hist = [[0] * (self.N + 1) for _ in range(4)]  # window method: ring of totals
        self.hist_i = 0
        self.filled = 0
        self.theta = [0.0] * 4  # observer state [rad]
        self.omega = [0.0] * 4  # [rad/s]
        self.beta = [0.0] * 4  # acceleration bias [rad/s^2]

    def reset(self, counts: Sequence[int]) -> None:
        """Start from a first reading, at rest."""
        for i in range(4):
            self.raw[i] = counts[i] & U32_MASK
            self.total[i] = 0
            self.last_delta[i] = 0
            self.theta[i] = 0.5 * self.rad_per_count  # the middle of the first count, as update measures it
            self.omega[i] = 0.0
            self.beta[i] = 0.0
            h = self.hist[i]
            for j in range(len(h)):
                h[j] = 0
        self.hist_i = 0
        self.filled = 0

    @property
    def can_predict(self) -> bool:
        """True for the observer, whose model can carry the speeds through periods without a reading."""
        return self.method == "observer"

    def predict(self, command_V: Sequence[float], out: MutableSequence[float]) -> None:
        """One period without a reading (stale feedback): the observer's prediction step alone, driven by the
        voltage applied [V]; the speeds go to ``out[0:4]`` [rad/s]. The next :meth:`update` corrects against the
        counts, which then span every period since the last reading (the counters are absolute, so no motion is
        lost). Only for :attr:`can_predict` methods; the others leave ``out`` as it is (a held estimate)."""
        if self.method != "observer":
            return
        T, hT2, invJ, b0 = self.T, self._half_T2, self._inv_J0, self.b0
        th, om, be = self.theta, self.omega, self.beta
        for i in range(4):
            w = om[i]
            acc = (command_V[i] - b0 * w) * invJ + be[i]
            th[i] += T * w + hT2 * acc
            w = w + T * acc
            om[i] = w
            out[i] = w

    def update(self, counts: Sequence[int], command_V: Sequence[float], out: MutableSequence[float]) -> None:
        """Take this period's counter readings; write the speed estimates into ``out[0:4]`` [rad/s].

        ``command_V`` is the voltage command [V] actually applied during the period that just ended
        (after saturation; zero when the drive was off). Only the observer uses it.
        """
        raw, total, last = self.raw, self.total, self.last_delta
        m = self.method
        if m == "observer":
            # Unrolled over the four wheels (this runs every cycle; the loop's own overhead was a fifth of it).
            T = self.T
            hT2 = self._half_T2
            l1, l2, l3 = self.l1, self.l2, self.l3
            k = self.rad_per_count
            invJ = self._inv_J0
            b0 = self.b0
            th, om, be = self.theta, self.omega, self.beta
            # wheel 0
            c = counts[0] & U32_MASK
            d = ((c - raw[0] + U32_HALF) & U32_MASK) - U32_HALF
            raw[0] = c
            n = total[0] + d
            total[0] = n
            last[0] = d
            w = om[0]
            acc = (command_V[0] - b0 * w) * invJ + be[0]
            tp = th[0] + T * w + hT2 * acc
            # Measure at the middle of the count's quantisation interval: an unbiased angle.
            err = (n + 0.5) * k - tp
            th[0] = tp + l1 * err
            w = w + T * acc + l2 * err
            om[0] = w
            be[0] += l3 * err
            out[0] = w
            # wheel 1
            c = counts[1] & U32_MASK
            d = ((c - raw[1] + U32_HALF) & U32_MASK) - U32_HALF
            raw[1] = c
            n = total[1] + d
            total[1] = n
            last[1] = d
            w = om[1]
            acc = (command_V[1] - b0 * w) * invJ + be[1]
            tp = th[1] + T * w + hT2 * acc
            # Measure at the middle of the count's quantisation interval: an unbiased angle.
            err = (n + 0.5) * k - tp
            th[1] = tp + l1 * err
            w = w + T * acc + l2 * err
            om[1] = w
            be[1] += l3 * err
            out[1] = w
            # wheel 2
            c = counts[2] & U32_MASK
            d = ((c - raw[2] + U32_HALF) & U32_MASK) - U32_HALF
            raw[2] = c
            n = total[2] + d
            total[2] = n
            last[2] = d
            w = om[2]
            acc = (command_V[2] - b0 * w) * invJ + be[2]
            tp = th[2] + T * w + hT2 * acc
            # Measure at the middle of the count's quantisation interval: an unbiased angle.
            err = (n + 0.5) * k - tp
            th[2] = tp + l1 * err
            w = w + T * acc + l2 * err
            om[2] = w
            be[2] += l3 * err
            out[2] = w
            # wheel 3
            c = counts[3] & U32_MASK
            d = ((c - raw[3] + U32_HALF) & U32_MASK) - U32_HALF
            raw[3] = c
            n = total[3] + d
            total[3] = n
            last[3] = d
            w = om[3]
            acc = (command_V[3] - b0 * w) * invJ + be[3]
            tp = th[3] + T * w + hT2 * acc
            # Measure at the middle of the count's quantisation interval: an unbiased angle.
            err = (n + 0.5) * k - tp
            th[3] = tp + l1 * err
            w = w + T * acc + l2 * err
            om[3] = w
            be[3] += l3 * err
            out[3] = w
            return
        self._update_counting(counts, out)

    def _update_counting(self, counts: Sequence[int], out: MutableSequence[float]) -> None:
        """:meth:`update` for the two counting methods, ``diff`` and ``window`` (not the default: the observer's
        unrolled body stays in :meth:`update` without a call)."""
        raw, total, last = self.raw, self.total, self.last_delta
        m = self.method
        for i in range(4):
            c = counts[i] & U32_MASK
            d = ((c - raw[i] + U32_HALF) & U32_MASK) - U32_HALF
            raw[i] = c
            total[i] += d
            last[i] = d
        if m == "diff":
            s = self.rad_per_count / self.T
            for i in range(4):
                out[i] = last[i] * s
        else:
            n1 = self.N + 1
            j = self.hist_i = (self.hist_i + 1) % n1
            if self.filled < self.N:
                self.filled += 1
            span = self.filled
            s = self.rad_per_count / (span * self.T)
            for i in range(4):
                h = self.hist[i]
                h[j] = total[i]
                out[i] = (total[i] - h[(j - span) % n1]) * s
