"""Localisation beyond dead reckoning: an extended Kalman filter on the pose (x, y, psi) that fuses the odometry of
eq. 48 with delayed absolute fixes from an indoor ultrasonic beacon system (simulated in ``host_sim/beacons.py``).

What runs on the target: the standard library only, and nothing in :meth:`Localizer.predict` or
:meth:`Localizer.fix` builds a container (every buffer is made in ``__init__``; ``tests/firmware/test_localization.py``
proves it with tracemalloc, as ``tests/firmware/test_loop.py`` does for the loop).

The filter
----------
State X = [x m, y m, psi rad] in the map frame (the beacons' frame, which is also the reference path's), covariance
P. Inputs per control period: the wheel speeds theta_dot(k-1), theta_dot(k) [rad/s] and the step dt [s].

**Prediction = eq. 48** (exactly ``dead_reckoning.dead_reckon_step``; a test holds them equal bit for bit)::

    psi1 = psi0 + dt/2 * r/4 / (a+b) * d . (w(k-1) + w(k)),            d = [1, -1, -1, 1]
    p1   = p0   + dt/2 * r/4 * [h_xy(psi0) w(k-1) + h_xy(psi1) w(k)]

**State Jacobian.** The third row of h does not depend on psi, so d(psi1)/d(psi0) = 1 and, exactly,
F = dX1/dX0 = I + N(p1 - p0) with N(d) = [[0, 0, -d_y], [0, 0, d_x], [0, 0, 0]]. N(u) N(v) = 0, so F over any
number of steps is I + N(total displacement): the cross-covariance of two poses on the trajectory depends only on
where they are.

**Process noise from the wheels, through the Jacobian of eq. 48.** The mean speed of wheel i over the step, as the
ground sees it, differs from the estimated one by delta_i (slip, encoder quantisation, estimator lag), the same
delta_i in both samples of the step: its input Jacobian is G = df/dw(k-1) + df/dw(k) (3 x 4), column i::

    g_i   = dt/2 * r/4 * [h_xy,i(psi0) + h_xy,i(psi1)]  +  dp1/dpsi1 * g_psi,i
    g_psi,i = dt * r/4 / (a+b) * d_i,      dp1/dpsi1 = dt/2 * r/4 * h'_xy(psi1) w(k)

with h' = dh/dpsi (dA/dpsi = C, dC/dpsi = -A in the notation of ``kinematics.py``). The wheel-speed error is noise
of standard deviation sigma_i = sigma_0 + kappa * |w_i| (``localization.wheel_speed_noise_rad_s`` and
``localization.slip_fraction``: a floor, and a slip that grows with speed) and correlation time tau
(``localization.slip_correlation_s``). Its low-frequency power is 2 tau sigma_i^2, so the mean over one step has the
variance m_i = 2 tau sigma_i^2 / dt, and::

    Q = G diag(m) G^T = sum_i m_i g_i g_i^T             (Q ~ dt: the same covariance per second at any loop rate)

**Fix update.** z = [x, y, psi] (two mobile beacons on the robot give heading) or [x, y] (one beacon: no heading),
H = [I_m 0], innovation nu = z - H X_j with the heading component wrapped to (-pi, pi], S = H P_j H^T + R.
Mahalanobis gate: the fix is rejected when nu^T S^-1 nu > chi2_m(``localization.gate_probability``). Otherwise
K = P_j H^T S^-1, X_j+ = X_j + K nu and, in Joseph form, P_j+ = (I - K H) P_j (I - K H)^T + K R K^T.

Delayed fixes, exactly and in constant time
-------------------------------------------
A fix arrives ``latency`` after it was measured (about 150 ms for the beacon system; the fix carries its
measurement time t_meas). It belongs at history step j, the step nearest t_meas, and must be followed by the
odometry since. Rewinding to j and replaying eq. 48 step by step costs one predict per step of delay (150 steps:
about a millisecond here, several on the myRIO's ARM), so this filter uses a property of eq. 48 instead:

* **The mean.** Each increment of eq. 48 is a rotation by psi of a body-frame increment that depends on the wheel
  speeds only. Replaying from a corrected X_j+ therefore gives the stored trajectory rigidly moved: rotated by
  delta_psi and translated. The filter keeps the pure odometry chain o (eq. 48 from the start, never corrected) and
  a rigid map-from-odometry transform T (as ROS keeps map -> odom); the estimate is X = T o, and a fix updates T
  only. Replay and this give the same mean, to rounding.
* **The covariance.** Replaying the covariance from j gives P_k = F_kj P_j+ F_kj^T + W_kj, where W_kj is the
  odometry noise injected between j and k carried to k (in the odometry frame; rotated by T's angle into the map
  frame, which is also what relinearising Q and F at the corrected heading does, exactly). A fixed ring of
  ``2 D + 2`` history entries (D = steps in ``localization.max_fix_delay_s``) stores per step the odometry pose and
  W accumulated since the start of the entry's *epoch* (epochs are ring-length runs of steps). W between any two
  entries of the ring follows from W_late,s = F W_early,s F^T + W_late,early with one epoch hand-over term, and P_j
  from the *anchor* (the last fused fix's step, carried forward while no fix comes) by P_j = F_ja P_a F_ja^T + W_ja.
  Restarting W every epoch keeps the subtraction well conditioned over any run length.

So a fix delayed by any number of steps costs one update and a handful of 3 x 3 congruences, and gives the same
estimate as the fix delivered on time with the steps after it replayed (a test holds it to 1e-12, and a numpy
full-replay reference to 1e-9). Fixes must arrive in the order they were measured (the beacon system streams them
so); one measured before the last fused fix is rejected (``FIX_OUT_OF_ORDER``), one older than
``localization.max_fix_delay_s`` too (``FIX_TOO_OLD``).

Health and what the loop does with it (``Localizer.status``)
--------------------------------------------------------------
* ``LOC_DEAD_RECKONING``: no fix accepted for ``localization.fix_timeout_s`` (and before the first one). The filter
  goes on with its prediction alone, i.e. dead reckoning from its last corrected pose, and says so.
* ``LOC_SLOW`` / ``LOC_STOP``: the largest position standard deviation (the square root of the largest eigenvalue
  of the 2 x 2 position block) or the heading standard deviation exceeds ``localization.slow_*`` / ``stop_*``.
  ``status.request`` is then ``REQ_SLOW`` or ``REQ_STOP``. What the loop does with them (``firmware/rt/loop.py``,
  ``localization.mode = "ekf"``): SLOW = follow the same path at ``localization.slow_speed_fraction`` of its speed
  (the reference's time slowed, ramped over ``localization.slow_ramp_s``) until the covariance is back under the
  bound; STOP = a safe stop, FAULT with reason ``LOCALIZATION`` (zeros out, latched until an operator reset).
  The covariance is the one signal both come from: a lost, a frozen or a rejected sensor all show as a covariance
  that grows on dead reckoning.
* ``LOC_REJECTING``: the gate rejected more than ``localization.reject_rate_limit`` of the last
  ``localization.reject_window`` fixes (multipath, a frozen sensor, or a filter that has lost itself).
* ``LOC_INPUT_REJECTED``: this cycle's wheel speeds or step were not finite, or beyond the numerical guards; the
  prediction was skipped (the loop faults on such speeds anyway).

Also: ``t_since_fix_s`` (now minus the measurement time of the last accepted fix), ``pos_std_m``, ``psi_std_rad``,
``reject_rate``, counters, and the last fix's result and normalised innovation squared ``last_nis``.
"""

from __future__ import annotations

import math
from math import cos, exp, isfinite, lgamma, log, sin, sqrt
from typing import MutableSequence, Optional, Sequence

from .config import Config
from .laws.common import wrap_angle

# -- results of Localizer.fix ----------------------------------------------------------------------------------
FIX_ACCEPTED = 0
FIX_GATED = 1  # the Mahalanobis gate rejected it
FIX_TOO_OLD = 2  # measured more than localization.max_fix_delay_s ago
FIX_OUT_OF_ORDER = 3  # measured at or before the last fused fix
FIX_FUTURE = 4  # measured after now (a clock fault)
FIX_INVALID = 5  # a value or R not finite, R not positive definite or outside the numerical guards
FIX_NUMERIC = 6  # the update lost positive definiteness to rounding (not seen; kept as a guard)
FIX_RESULT_NAMES = ("ACCEPTED", "GATED", "TOO_OLD", "OUT_OF_ORDER", "FUTURE", "INVALID", "NUMERIC")

# -- status flags (a bit mask) and requests ---------------------------------------------------------------------
LOC_DEAD_RECKONING = 1
LOC_SLOW = 2
LOC_STOP = 4
LOC_REJECTING = 8
LOC_INPUT_REJECTED = 16
REQ_NONE, REQ_SLOW, REQ_STOP = 0, 1, 2

# Numerical guards, not tuning: a variance below _VAR_MIN (a 10 um / 10 urad standard deviation) would make S
# nearly singular next to a metre-sized P; above _VAR_MAX (a 1 km / 1000 rad deviation) the estimate means nothing
# and P is scaled back (a scaled positive definite matrix stays one). Inputs beyond _OMEGA_MAX or _DT_MAX are no
# wheel speeds or loop periods of this robot.
_VAR_MIN = 1e-10
_VAR_MAX = 1e6
_OMEGA_MAX = 1e4  # [rad/s]
_DT_MAX = 1.0  # [s]
_NOT_REFUSED = -1  # Localizer._refusal: no FIX_* refusal, the fix goes on to the gate


# -- the chi-square quantile (at construction only) --------------------------------------------------------------
def chi2_cdf(x: float, dof: int) -> float:
    """P(chi2_dof <= x): the regularised lower incomplete gamma function P(dof/2, x/2), by its power series.

    Parameters
    ----------
    x : float
        Argument (>= 0).
    dof : int
        Degrees of freedom (>= 1).
    """
    if x <= 0.0:
        return 0.0
    a = 0.5 * dof
    z = 0.5 * x
    if z > a + 60.0 * sqrt(a) + 60.0:
        return 1.0  # the upper tail is below 1e-300 here, and the series below would overflow
    term = 1.0 / a
    total = term
    n = 1
    # The terms grow while n < z - a and fall geometrically after: enough terms for any z used here.
    while n < 100000:
        term *= z / (a + n)
        total += term
        if term < total * 1e-17:
            break
        n += 1
    return min(1.0, exp(a * log(z) - z - lgamma(a)) * total)


def chi2_quantile(p: float, dof: int) -> float:
    """The x with P(chi2_dof <= x) = p, by bisection on :func:`chi2_cdf` (relative tolerance 1e-13)."""
    if not 0.0 < p < 1.0:
        raise ValueError(f"probability {p!r}: must be in (0, 1)")
    lo, hi = 0.0, max(1.0, float(dof))
    while chi2_cdf(hi, dof) < p:
        lo, hi = hi, 2.0 * hi
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if chi2_cdf(mid, dof) < p:
            lo = mid
        else:
            hi = mid
        if hi - lo <= 1e-13 * hi:
            break
    return 0.5 * (lo + hi)


# -- symmetric 3 x 3 helpers on 6-entry storage [xx, xy, xp, yy, yp, pp] ----------------------------------------
# A covariance is stored as its 6 distinct entries, so it is symmetric by construction.
def _transport(s: Sequence[float], so: int, dx: float, dy: float, out: MutableSequence[float], oo: int) -> None:
    """out = F s F^T for F = I + N((dx, dy)), the pose Jacobian over a displacement (dx, dy)."""
    a, b = -dy, dx
    xx, xy, xp, yy, yp, pp = s[so], s[so + 1], s[so + 2], s[so + 3], s[so + 4], s[so + 5]
    out[oo] = xx + 2.0 * a * xp + a * a * pp
    out[oo + 1] = xy + a * yp + b * xp + a * b * pp
    out[oo + 2] = xp + a * pp
    out[oo + 3] = yy + 2.0 * b * yp + b * b * pp
    out[oo + 4] = yp + b * pp
    out[oo + 5] = pp


def _rotate(s: Sequence[float], c: float, sn: float, out: MutableSequence[float]) -> None:
    """out = Rz s Rz^T for the rotation by the angle with cosine c and sine sn about the vertical."""
    xx, xy, xp, yy, yp, pp = s[0], s[1], s[2], s[3], s[4], s[5]
    cc, ss, cs = c * c, sn * sn, c * sn
    out[0] = cc * xx - 2.0 * cs * xy + ss * yy
    out[1] = cs * (xx - yy) + (cc - ss) * xy
    out[2] = c * xp - sn * yp
    out[3] = ss * xx + 2.0 * cs * xy + cc * yy
    out[4] = sn * xp + c * yp
    out[5] = pp


def _cap_variance(P: MutableSequence[float]) -> None:
    """Scale a covariance back (in place) when its largest diagonal entry is beyond ``_VAR_MAX``: a scaled positive
    definite matrix stays one, and the estimate means nothing there anyway."""
    big = P[0] if P[0] > P[3] else P[3]
    if P[5] > big:
        big = P[5]
    if big > _VAR_MAX:
        f = _VAR_MAX / big
        for i in range(6):
            P[i] *= f


def _is_pd(s: Sequence[float]) -> bool:
    """Leading principal minors of the 3 x 3 all positive (Sylvester)."""
    xx, xy, xp, yy, yp, pp = s[0], s[1], s[2], s[3], s[4], s[5]
    if not xx > 0.0:
        return False
    m2 = xx * yy - xy * xy
    if not m2 > 0.0:
        return False
    det = xx * (yy * pp - yp * yp) - xy * (xy * pp - yp * xp) + xp * (xy * yp - yy * xp)
    return det > 0.0


class LocStatus:
    """The filter's health, updated in place (see the module docstring for what the loop does with it).

    Attributes
    ----------
    flags : int
        Bit mask of ``LOC_*``.
    request : int
        ``REQ_NONE``, ``REQ_SLOW`` or ``REQ_STOP``.
    t_since_fix_s : float
        Now minus the measurement time of the last accepted fix [s] (since the start before the first one).
    pos_std_m : float
        Largest position standard deviation [m] (square root of the position block's largest eigenvalue).
    psi_std_rad : float
        Heading standard deviation [rad].
    reject_rate : float
        Share of the last ``localization.reject_window`` fixes the gate rejected.
    last_result : int
        ``FIX_*`` of the last fix offered (-1 before the first).
    last_nis : float
        Normalised innovation squared of the last fix that reached the gate [1].
    accepted, gated, refused : int
        Fixes fused, rejected by the gate, refused before the gate (too old, out of order, future, invalid).
    inputs_rejected : int
        Predictions skipped for bad inputs.
    """

    __slots__ = ("flags", "request", "t_since_fix_s", "pos_std_m", "psi_std_rad", "reject_rate", "last_result",
                 "last_nis", "accepted", "gated", "refused", "inputs_rejected")

    def __init__(self) -> None:
        self.flags = LOC_DEAD_RECKONING
        self.request = REQ_NONE
        self.t_since_fix_s = 0.0
        self.pos_std_m = 0.0
        self.psi_std_rad = 0.0
        self.reject_rate = 0.0
        self.last_result = -1
        self.last_nis = math.nan
        self.accepted = 0
        self.gated = 0
        self.refused = 0
        self.inputs_rejected = 0


class PositionFix:
    """One absolute fix as a HAL hands it to the loop (``Hal.read_position_fix``): a preallocated record that the
    backend overwrites in place, so that a fix costs no allocation on the way in.

    Attributes
    ----------
    t_meas_s : float
        When the fix was measured [s], on the loop's clock (the period index times ``loop.period_s``).
    x_m, y_m : float
        Measured position [m], map frame (the beacons', which is the reference path's).
    psi_rad : float or None
        Measured heading [rad], any branch; None where the sensor gives none (a single mobile beacon).
    """

    __slots__ = ("t_meas_s", "x_m", "y_m", "psi_rad")

    def __init__(self) -> None:
        self.t_meas_s = math.nan
        self.x_m = math.nan
        self.y_m = math.nan
        self.psi_rad: Optional[float] = None


class Localizer:
    """The EKF of the module docstring: eq. 48 prediction, delayed fixes in constant time, a chi-square gate.

    Parameters
    ----------
    cfg : Config
        Validated configuration: ``robot.r_m``, ``robot.a_m``, ``robot.b_m``, ``loop.period_s`` and the
        ``[localization]`` section.
    start_pose : sequence of 3 float
        Initial pose [x m, y m, psi rad] (the reference's start pose, as the dead reckoning's).
    t0_s : float
        The time of ``start_pose`` on the caller's clock [s], the one fixes are stamped with. The loop's dead
        reckoning takes its first step in cycle 0 (t = 0), so its start pose is at t = -loop.period_s.

    Attributes
    ----------
    pose : list of 3 float
        The estimate [x m, y m, psi rad], updated in place (psi continuous, not wrapped, like the dead reckoning's).
    status : LocStatus
        Health, updated in place.
    t_s : float
        Filter time [s]: ``t0_s`` plus the predicted steps, on the caller's clock.
    """

    def __init__(self, cfg: Config, start_pose: Sequence[float] = (0.0, 0.0, 0.0), t0_s: float = 0.0) -> None:
        loc = cfg.localization
        self.r = float(cfg.robot.r_m)
        self.ab = float(cfg.robot.a_m) + float(cfg.robot.b_m)
        period = float(cfg.loop.period_s)
        self.sigma0 = float(loc.wheel_speed_noise_rad_s)
        self.kappa = float(loc.slip_fraction)
        self.two_tau = 2.0 * float(loc.slip_correlation_s)
        self.p0_pos = float(loc.initial_position_std_m) ** 2
        self.p0_psi = float(loc.initial_heading_std_rad) ** 2
        self.max_delay_s = float(loc.max_fix_delay_s)
        self.fix_timeout_s = float(loc.fix_timeout_s)
        self.slow_pos, self.stop_pos = float(loc.slow_position_std_m), float(loc.stop_position_std_m)
        self.slow_psi, self.stop_psi = float(loc.slow_heading_std_rad), float(loc.stop_heading_std_rad)
        self.reject_limit = float(loc.reject_rate_limit)
        gate_p = float(loc.gate_probability)
        #: Gate thresholds for m = 2 (position) and m = 3 (pose) measured components [1].
        self.gate = (0.0, 0.0, chi2_quantile(gate_p, 2), chi2_quantile(gate_p, 3))
        sp, sh = float(loc.fix_position_std_m), float(loc.fix_heading_std_rad)
        #: R of a fix when the caller gives none: [xx, xy, xpsi, yy, ypsi, psipsi].
        self.default_R = (sp * sp, 0.0, 0.0, sp * sp, 0.0, sh * sh)
        # History: D steps cover the largest accepted delay; the anchor is at most 2 D + 1 steps old; the ring and
        # the epochs are 2 D + 2 long, so every live entry and the anchor are in the current epoch or the last.
        self.D = int(math.ceil(self.max_delay_s / period)) + 1
        self.H = 2 * self.D + 2
        H = self.H
        self._h_t = [0.0] * H
        self._h_o = [0.0] * (3 * H)
        self._h_w = [0.0] * (6 * H)
        self._h_par = [0] * H
        self._win = [0] * int(loc.reject_window)

        self.pose = [0.0, 0.0, 0.0]
        self.status = LocStatus()
        self._o = [0.0, 0.0, 0.0]  # the odometry chain: eq. 48 from the start pose, never corrected
        self._P = [0.0] * 6  # current covariance, odometry frame
        self._W = [0.0] * 6  # odometry noise since the current epoch's start, odometry frame
        self._PW = (self._P, self._W)  # both take the same F . F^T + Q in predict (never rebound: updated in place)
        self._ep_o = [0.0, 0.0, 0.0]  # odometry pose at the current epoch's start
        self._ep_prev = [0.0] * 6  # W of the whole previous epoch (at the current epoch's start)
        self._a_o = [0.0, 0.0, 0.0]  # the anchor: odometry pose, W, epoch parity, step, time, covariance
        self._a_w = [0.0] * 6
        self._a_P = [0.0] * 6
        # scratch for fix()
        self._s1 = [0.0] * 6
        self._s2 = [0.0] * 6
        self._s3 = [0.0] * 6
        self._s4 = [0.0] * 6
        self._K = [0.0] * 9  # gain, 3 x m row-major (m <= 3)
        self._Si = [0.0] * 9  # S^-1, m x m
        self._xj = [0.0] * 3  # the prior mean at the fix's step, map frame
        self._dX = [0.0] * 3  # the update's increment K nu
        self._nu = [0.0] * 3
        self._R = [0.0] * 6
        self._A = [0.0] * 9  # I - K H
        self._M = [0.0] * 9  # scratch 3 x 3
        self._B = [0.0] * 9
        self._Pf = [0.0] * 9
        self._Rf = [0.0] * 9
        self.reset(start_pose, t0_s)

    # -- state --------------------------------------------------------------------------------------------------
    def reset(self, start_pose: Sequence[float], t0_s: float = 0.0) -> None:
        """Restart at ``start_pose`` (at time ``t0_s``) with the initial covariance, an empty history and no fix."""
        o = self._o
        o[0], o[1], o[2] = float(start_pose[0]), float(start_pose[1]), float(start_pose[2])
        self._tc, self._ts, self._tx, self._ty, self._tp = 1.0, 0.0, 0.0, 0.0, 0.0  # T = identity
        P = self._P
        P[0], P[1], P[2], P[3], P[4], P[5] = self.p0_pos, 0.0, 0.0, self.p0_pos, 0.0, self.p0_psi
        for i in range(6):
            self._W[i] = 0.0
            self._ep_prev[i] = 0.0
        self._ep_o[0], self._ep_o[1], self._ep_o[2] = o[0], o[1], o[2]
        self._par = 0
        self._ep_n = 0  # step index of the current epoch's start
        self.t_s = float(t0_s)
        self._n = 0  # step index of the newest history entry
        self._dt = 0.0
        self._write_entry()
        self._set_anchor_from_entry(0)
        self._a_P[:] = P
        self._t_fix = -math.inf  # measurement time of the last fused fix
        self._t_fix_ok = self.t_s  # for t_since_fix_s: the last accepted fix's measurement time (the start)
        self._fused_any = False
        w = self._win
        for i in range(len(w)):
            w[i] = 0
        self._win_i = 0
        self._win_n = 0
        self._win_rej = 0
        st = self.status
        st.accepted = st.gated = st.refused = st.inputs_rejected = 0
        st.last_result = -1
        st.last_nis = math.nan
        st.reject_rate = 0.0
        self._map_pose()
        self._update_status(0)

    def _write_entry(self) -> None:
        n = self._n
        i = n % self.H
        self._h_t[i] = self.t_s
        o, W = self._o, self._W
        ho, hw = self._h_o, self._h_w
        j = 3 * i
        ho[j], ho[j + 1], ho[j + 2] = o[0], o[1], o[2]
        j = 6 * i
        hw[j], hw[j + 1], hw[j + 2], hw[j + 3], hw[j + 4], hw[j + 5] = W[0], W[1], W[2], W[3], W[4], W[5]
        self._h_par[i] = self._par

    def _set_anchor_from_entry(self, n: int) -> None:
        i = n % self.H
        ho, hw, ao, aw = self._h_o, self._h_w, self._a_o, self._a_w
        j = 3 * i
        ao[0], ao[1], ao[2] = ho[j], ho[j + 1], ho[j + 2]
        j = 6 * i
        aw[0], aw[1], aw[2], aw[3], aw[4], aw[5] = hw[j], hw[j + 1], hw[j + 2], hw[j + 3], hw[j + 4], hw[j + 5]
        self._a_par = self._h_par[i]
        self._a_n = n
        self._a_t = self._h_t[i]

    def _map_pose(self) -> None:
        o, c, s, p = self._o, self._tc, self._ts, self.pose
        p[0] = self._tx + c * o[0] - s * o[1]
        p[1] = self._ty + s * o[0] + c * o[1]
        p[2] = self._tp + o[2]

    def covariance(self, out: MutableSequence[float]) -> None:
        """The map-frame covariance of :attr:`pose` into ``out[0:6]``: [xx, xy, xpsi, yy, ypsi, psipsi]."""
        _rotate(self._P, self._tc, self._ts, out)

    # -- the per-cycle prediction -------------------------------------------------------------------------------
    def predict(self, omega_prev: Sequence[float], omega_now: Sequence[float], dt: float) -> bool:
        """One control period of eq. 48 with its covariance; the history entry; health. Allocation-free.

        Parameters
        ----------
        omega_prev, omega_now : sequence of 4 float
            Wheel speeds theta_dot(k-1) and theta_dot(k) [rad/s], as the loop's dead reckoning gets them.
        dt : float
            The step [s]: the loop period, times (1 + missed periods) after an overrun.

        Returns
        -------
        bool
            False when the inputs were not finite or beyond the numerical guards: nothing was predicted and
            ``LOC_INPUT_REJECTED`` is set for this cycle.
        """
        u0, u1, u2, u3 = omega_prev[0], omega_prev[1], omega_prev[2], omega_prev[3]
        n0, n1, n2, n3 = omega_now[0], omega_now[1], omega_now[2], omega_now[3]
        # abs() <= bound is False for NaN, so one test per value covers non-finite inputs too.
        if not (0.0 < dt <= _DT_MAX and abs(u0) <= _OMEGA_MAX and abs(u1) <= _OMEGA_MAX and abs(u2) <= _OMEGA_MAX
                and abs(u3) <= _OMEGA_MAX and abs(n0) <= _OMEGA_MAX and abs(n1) <= _OMEGA_MAX
                and abs(n2) <= _OMEGA_MAX and abs(n3) <= _OMEGA_MAX):
            return self._reject_inputs()
        o = self._o
        r4 = 0.25 * self.r
        half_T = 0.5 * dt
        ab = self.ab
        # eq. 48, written as dead_reckoning.dead_reckon_step writes it (same operations, same order: equal bits)
        p0 = o[2]
        p1 = p0 + half_T * r4 / ab * ((u0 - u1 - u2 + u3) + (n0 - n1 - n2 + n3))
        s0, c0 = sin(p0), cos(p0)
        s1, c1 = sin(p1), cos(p1)
        A0, C0 = s0 + c0, c0 - s0
        A1, C1 = s1 + c1, c1 - s1
        u13, u24 = u0 + u2, u1 + u3
        n13, n24 = n0 + n2, n1 + n3
        k = half_T * r4
        dx = k * ((C0 * u24 - A0 * u13) + (C1 * n24 - A1 * n13))
        dy = k * ((C0 * u13 + A0 * u24) + (C1 * n13 + A1 * n24))
        o[0] += dx
        o[1] += dy
        o[2] = p1
        # G = df/dw(k-1) + df/dw(k), column i = base_i + dp1/dpsi1 * gp * d_i
        gp = dt * r4 / ab
        ex = k * (-A1 * n24 - C1 * n13) * gp
        ey = k * (C1 * n24 - A1 * n13) * gp
        SA = k * (A0 + A1)
        SC = k * (C0 + C1)
        # m_i = 2 tau sigma_i^2 / dt with sigma_i = sigma0 + kappa |mean speed of wheel i|
        sg0, kap, c2 = self.sigma0, 0.5 * self.kappa, self.two_tau / dt
        m0 = sg0 + kap * abs(u0 + n0)
        m1 = sg0 + kap * abs(u1 + n1)
        m2 = sg0 + kap * abs(u2 + n2)
        m3 = sg0 + kap * abs(u3 + n3)
        m0 = c2 * m0 * m0
        m1 = c2 * m1 * m1
        m2 = c2 * m2 * m2
        m3 = c2 * m3 * m3
        gx0, gy0 = ex - SA, SC + ey  # wheel 1 (d = +1)
        gx1, gy1 = SC - ex, SA - ey  # wheel 2 (d = -1)
        gx2, gy2 = -SA - ex, SC - ey  # wheel 3 (d = -1)
        gx3, gy3 = SC + ex, SA + ey  # wheel 4 (d = +1)
        mg = (m0 + m1 + m2 + m3) * gp
        q_xx = m0 * gx0 * gx0 + m1 * gx1 * gx1 + m2 * gx2 * gx2 + m3 * gx3 * gx3
        q_xy = m0 * gx0 * gy0 + m1 * gx1 * gy1 + m2 * gx2 * gy2 + m3 * gx3 * gy3
        q_yy = m0 * gy0 * gy0 + m1 * gy1 * gy1 + m2 * gy2 * gy2 + m3 * gy3 * gy3
        q_xp = (m0 * gx0 - m1 * gx1 - m2 * gx2 + m3 * gx3) * gp
        q_yp = (m0 * gy0 - m1 * gy1 - m2 * gy2 + m3 * gy3) * gp
        q_pp = mg * gp
        # P <- F P F^T + Q and W <- F W F^T + Q, F = I + N((dx, dy)): a = -dy, b = dx. One body for both, in place
        # (a loop over the prebuilt pair, not a call: this runs every cycle).
        a, b = -dy, dx
        aa, bb, ab2 = a * a, b * b, a * b
        for S in self._PW:
            xx, xy, xp, yy, yp, pp = S[0], S[1], S[2], S[3], S[4], S[5]
            S[0] = xx + 2.0 * a * xp + aa * pp + q_xx
            S[1] = xy + a * yp + b * xp + ab2 * pp + q_xy
            S[2] = xp + a * pp + q_xp
            S[3] = yy + 2.0 * b * yp + bb * pp + q_yy
            S[4] = yp + b * pp + q_yp
            S[5] = pp + q_pp
        P = self._P
        if P[0] > _VAR_MAX or P[3] > _VAR_MAX or P[5] > _VAR_MAX:  # the rare case: the cap's own test decides
            _cap_variance(P)
        self.t_s += dt
        self._dt = dt
        n = self._n + 1
        self._n = n
        if n - self._ep_n >= self.H:  # a new epoch: W restarts from zero here
            self._new_epoch(n)
        self._write_entry()
        if n - self._a_n > 2 * self.D:
            self._reanchor(n - self.D)
        self._map_pose()
        self._update_status(0)
        return True

    def _reject_inputs(self) -> bool:
        """:meth:`predict`'s refusal of inputs beyond the guards: counted and flagged for this cycle, no step."""
        self.status.inputs_rejected += 1
        self._update_status(LOC_INPUT_REJECTED)
        return False

    def _new_epoch(self, n: int) -> None:
        """Start the epoch of step ``n``: keep the whole previous epoch's W, restart W from zero, flip the parity."""
        W, o = self._W, self._o
        ep, ee = self._ep_prev, self._ep_o
        ep[0], ep[1], ep[2], ep[3], ep[4], ep[5] = W[0], W[1], W[2], W[3], W[4], W[5]
        W[0] = W[1] = W[2] = W[3] = W[4] = W[5] = 0.0
        ee[0], ee[1], ee[2] = o[0], o[1], o[2]
        self._ep_n = n
        self._par ^= 1

    def _update_status(self, extra: int) -> None:
        st = self.status
        P = self._P
        xx, xy, yy, pp = P[0], P[1], P[3], P[5]
        h = 0.5 * (xx - yy)
        lam = 0.5 * (xx + yy) + sqrt(h * h + xy * xy)
        pos = sqrt(lam) if lam > 0.0 else 0.0
        psi = sqrt(pp) if pp > 0.0 else 0.0
        st.pos_std_m = pos
        st.psi_std_rad = psi
        since = self.t_s - self._t_fix_ok
        st.t_since_fix_s = since
        flags = extra
        if since > self.fix_timeout_s or not self._fused_any:
            flags |= LOC_DEAD_RECKONING
        if pos > self.stop_pos or psi > self.stop_psi:
            flags |= LOC_STOP | LOC_SLOW
            st.request = REQ_STOP
        elif pos > self.slow_pos or psi > self.slow_psi:
            flags |= LOC_SLOW
            st.request = REQ_SLOW
        else:
            st.request = REQ_NONE
        if st.reject_rate > self.reject_limit:
            flags |= LOC_REJECTING
        st.flags = flags

    # -- history queries ----------------------------------------------------------------------------------------
    def _w_between(self, o_l: Sequence[float], ol: int, w_l: Sequence[float], wl: int, par_l: int,
                   o_e: Sequence[float], oe: int, w_e: Sequence[float], we: int, par_e: int,
                   out: MutableSequence[float]) -> None:
        """W from the earlier entry to the later one (odometry frame), from their W since their epochs' starts.

        Both entries are in the current epoch or the last; when they are in different ones the later one is in
        the current epoch, and the previous epoch's total carried to it is added.
        """
        s = self._s4
        if par_l != par_e:
            ee = self._ep_o
            _transport(self._ep_prev, 0, o_l[ol] - ee[0], o_l[ol + 1] - ee[1], s, 0)
            for i in range(6):
                s[i] += w_l[wl + i]
        else:
            for i in range(6):
                s[i] = w_l[wl + i]
        _transport(w_e, we, o_l[ol] - o_e[oe], o_l[ol + 1] - o_e[oe + 1], out, 0)
        for i in range(6):
            out[i] = s[i] - out[i]

    def _cov_at(self, n: int, out: MutableSequence[float]) -> None:
        """Covariance at history step n >= the anchor (odometry frame): F_na P_a F_na^T + W_na."""
        i = n % self.H
        ho, hw = self._h_o, self._h_w
        ao = self._a_o
        w = self._s3
        self._w_between(ho, 3 * i, hw, 6 * i, self._h_par[i], ao, 0, self._a_w, 0, self._a_par, w)
        _transport(self._a_P, 0, ho[3 * i] - ao[0], ho[3 * i + 1] - ao[1], out, 0)
        for k in range(6):
            out[k] += w[k]

    def _reanchor(self, n: int) -> None:
        """Carry the anchor forward to step n while no fix comes (its covariance from the old anchor's)."""
        P = self._s2
        self._cov_at(n, P)
        _cap_variance(P)
        self._set_anchor_from_entry(n)
        aP = self._a_P
        aP[0], aP[1], aP[2], aP[3], aP[4], aP[5] = P[0], P[1], P[2], P[3], P[4], P[5]

    def _find(self, t: float) -> int:
        """The history step nearest t among the anchor's and the later ones (ties to the later one)."""
        ht, H = self._h_t, self.H
        lo, hi = self._a_n, self._n
        if t <= ht[lo % H]:
            return lo
        if t >= ht[hi % H]:
            return hi
        while hi - lo > 1:  # invariant: t(lo) < t < t(hi)
            mid = (lo + hi) >> 1
            if ht[mid % H] < t:
                lo = mid
            else:
                hi = mid
        return lo if t - ht[lo % H] < ht[hi % H] - t else hi

    # -- the fix ------------------------------------------------------------------------------------------------
    def fix(self, t_meas: float, x: float, y: float, psi: Optional[float] = None,
            R: Optional[Sequence[float]] = None) -> int:
        """Fuse an absolute fix measured at ``t_meas`` (on the loop's clock), delayed or not. Allocation-free.

        Parameters
        ----------
        t_meas : float
            When the fix was measured [s], on the filter's clock (:attr:`t_s`).
        x, y : float
            Measured position [m], map frame.
        psi : float or None
            Measured heading [rad] (any branch), or None where the sensor gives none.
        R : sequence of 6 float, optional
            Fix covariance [xx, xy, xpsi, yy, ypsi, psipsi] (the psi entries ignored without psi); default the
            ``localization.fix_*_std`` one.

        Returns
        -------
        int
            ``FIX_ACCEPTED``, ``FIX_GATED`` or a refusal (``FIX_TOO_OLD``, ``FIX_OUT_OF_ORDER``, ``FIX_FUTURE``,
            ``FIX_INVALID``, ``FIX_NUMERIC``); the state changes only on ``FIX_ACCEPTED``.
        """
        res = self._fix(t_meas, x, y, psi, self.default_R if R is None else R)
        st = self.status
        st.last_result = res
        if res == FIX_ACCEPTED or res == FIX_GATED:
            win = self._win
            nw = len(win)
            if nw:
                g = 1 if res == FIX_GATED else 0
                i = self._win_i
                if self._win_n == nw:
                    self._win_rej -= win[i]
                else:
                    self._win_n += 1
                win[i] = g
                self._win_rej += g
                self._win_i = (i + 1) % nw
                st.reject_rate = self._win_rej / self._win_n
            if res == FIX_ACCEPTED:
                st.accepted += 1
            else:
                st.gated += 1
        else:
            st.refused += 1
        self._update_status(0)
        return res

    def _fix(self, t_meas: float, x: float, y: float, psi: Optional[float], R: Sequence[float]) -> int:
        """:meth:`fix`'s steps in order: refuse what cannot be fused, the prior and the innovation at the fix's
        history step, S^-1 and the gate, the Joseph update, and the new map-from-odometry transform."""
        m = 2 if psi is None else 3
        refusal = self._refusal(t_meas, x, y, psi, R, m)
        if refusal != _NOT_REFUSED:
            return refusal
        j = self._find(t_meas)
        self._prior_and_innovation(j, x, y, psi)
        if not self._invert_S(m):
            return FIX_NUMERIC
        nis = self._nis(m)
        self.status.last_nis = nis
        if not nis <= self.gate[m]:
            return FIX_GATED
        if not self._joseph(m):
            return FIX_NUMERIC
        self._move_transform(j, t_meas)
        return FIX_ACCEPTED

    def _refusal(self, t_meas: float, x: float, y: float, psi: Optional[float], R: Sequence[float],
                 m: int) -> int:
        """Copy R into the scratch ``_R`` (the psi entries made neutral without psi) and check the fix: a
        ``FIX_*`` refusal (invalid, future, too old, out of order), or ``_NOT_REFUSED``."""
        Rm = self._R
        for i in range(6):
            Rm[i] = R[i]
        if not (isfinite(t_meas) and isfinite(x) and isfinite(y)):
            return FIX_INVALID
        if psi is not None and not isfinite(psi):
            return FIX_INVALID
        # R: finite, within the guards, positive definite on the measured components
        if m == 2:
            Rm[2] = Rm[4] = 0.0
            Rm[5] = 1.0
        for i in range(6):
            if not abs(Rm[i]) <= _VAR_MAX:
                return FIX_INVALID
        if not (Rm[0] >= _VAR_MIN and Rm[3] >= _VAR_MIN and Rm[5] >= _VAR_MIN and _is_pd(Rm)):
            return FIX_INVALID
        now = self.t_s
        if t_meas > now + 0.5 * self._dt + 1e-9:
            return FIX_FUTURE
        if now - t_meas > self.max_delay_s:
            return FIX_TOO_OLD
        if t_meas <= self._t_fix:
            return FIX_OUT_OF_ORDER
        return _NOT_REFUSED

    def _prior_and_innovation(self, j: int, x: float, y: float, psi: Optional[float]) -> None:
        """The prior at history step j, X_j = T o_j (into ``_xj``) and P_j (map) = Rz (F_ja P_a F_ja^T + W_ja)
        Rz^T (into ``_s2``), and the innovation nu = z - H X_j (into ``_nu``, the heading wrapped)."""
        oj = 3 * (j % self.H)
        ho = self._h_o
        ojx, ojy, ojp = ho[oj], ho[oj + 1], ho[oj + 2]
        Pj = self._s1
        self._cov_at(j, Pj)
        c, s = self._tc, self._ts
        _rotate(Pj, c, s, self._s2)
        X = self._xj
        X[0] = xj = self._tx + c * ojx - s * ojy
        X[1] = yj = self._ty + s * ojx + c * ojy
        X[2] = pj = self._tp + ojp
        nu = self._nu
        nu[0] = x - xj
        nu[1] = y - yj
        if psi is not None:
            nu[2] = wrap_angle(psi - pj)

    def _invert_S(self, m: int) -> bool:
        """S = H P_j H^T + R (m x m, full storage in ``_M``) and S^-1 into ``_Si``; False when det S <= 0."""
        Pm, Rm, M, Si = self._s2, self._R, self._M, self._Si
        # full 3 x 3 views of Pm and Rm: index map of the 6-entry storage
        M[0] = Pm[0] + Rm[0]
        M[1] = Pm[1] + Rm[1]
        M[3] = M[1]
        M[4] = Pm[3] + Rm[3]
        if m == 2:
            det = M[0] * M[4] - M[1] * M[1]
            if not det > 0.0:
                return False
            Si[0] = M[4] / det
            Si[1] = -M[1] / det
            Si[2] = -M[1] / det
            Si[3] = M[0] / det
            return True
        s_xp = Pm[2] + Rm[2]
        s_yp = Pm[4] + Rm[4]
        s_pp = Pm[5] + Rm[5]
        a, b_, c_, d, e, f = M[0], M[1], s_xp, M[4], s_yp, s_pp  # [[a b c] [b d e] [c e f]]
        c00 = d * f - e * e
        c01 = c_ * e - b_ * f
        c02 = b_ * e - c_ * d
        det = a * c00 + b_ * c01 + c_ * c02
        if not det > 0.0:
            return False
        inv = 1.0 / det
        Si[0] = c00 * inv
        Si[1] = c01 * inv
        Si[2] = c02 * inv
        Si[3] = Si[1]
        Si[4] = (a * f - c_ * c_) * inv
        Si[5] = (b_ * c_ - a * e) * inv
        Si[6] = Si[2]
        Si[7] = Si[5]
        Si[8] = (a * d - b_ * b_) * inv
        return True

    def _nis(self, m: int) -> float:
        """The normalised innovation squared nu^T S^-1 nu [1], from ``_nu`` and ``_Si``."""
        nu, Si = self._nu, self._Si
        if m == 2:
            return nu[0] * (Si[0] * nu[0] + Si[1] * nu[1]) + nu[1] * (Si[2] * nu[0] + Si[3] * nu[1])
        nis = 0.0
        for r_ in range(3):
            acc = 0.0
            for q in range(3):
                acc += Si[3 * r_ + q] * nu[q]
            nis += nu[r_] * acc
        return nis

    def _joseph(self, m: int) -> bool:
        """K = P H^T S^-1, the state increment K nu (into ``_dX``) and, in Joseph form, P_j+ (map, into ``_s3``);
        False when P_j+ lost positive definiteness to rounding."""
        Pm, Rm, Si, nu = self._s2, self._R, self._Si, self._nu
        # full 3 x 3 copies of P_j and R (row-major) for the products below
        Pf, Rf = self._Pf, self._Rf
        Pf[0], Pf[1], Pf[2] = Pm[0], Pm[1], Pm[2]
        Pf[3], Pf[4], Pf[5] = Pm[1], Pm[3], Pm[4]
        Pf[6], Pf[7], Pf[8] = Pm[2], Pm[4], Pm[5]
        Rf[0], Rf[1], Rf[2] = Rm[0], Rm[1], Rm[2]
        Rf[3], Rf[4], Rf[5] = Rm[1], Rm[3], Rm[4]
        Rf[6], Rf[7], Rf[8] = Rm[2], Rm[4], Rm[5]
        # K = P H^T S^-1 (3 x m, row-major): P's first m columns times S^-1
        K = self._K
        for r_ in range(3):
            pr = 3 * r_
            for q in range(m):
                acc = 0.0
                for t in range(m):
                    acc += Pf[pr + t] * Si[m * t + q]
                K[m * r_ + q] = acc
        # X_j+ = X_j + K nu
        dxj = dyj = dpj = 0.0
        for q in range(m):
            dxj += K[q] * nu[q]
            dyj += K[m + q] * nu[q]
            dpj += K[2 * m + q] * nu[q]
        dX = self._dX
        dX[0], dX[1], dX[2] = dxj, dyj, dpj
        # Joseph: P+ = A P A^T + K R K^T with A = I - K H (B = A P, then B A^T; C = K R, then C K^T)
        A, B = self._A, self._B
        for r_ in range(3):
            for q in range(3):
                A[3 * r_ + q] = (1.0 if r_ == q else 0.0) - (K[m * r_ + q] if q < m else 0.0)
        for r_ in range(3):
            a0, a1, a2 = A[3 * r_], A[3 * r_ + 1], A[3 * r_ + 2]
            for q in range(3):
                B[3 * r_ + q] = a0 * Pf[q] + a1 * Pf[3 + q] + a2 * Pf[6 + q]
        C = self._M
        for r_ in range(3):
            for q in range(m):
                acc = 0.0
                for t in range(m):
                    acc += K[m * r_ + t] * Rf[3 * t + q]
                C[3 * r_ + q] = acc
        Pn = self._s3
        for r_ in range(3):
            for q in range(r_, 3):
                acc = B[3 * r_] * A[3 * q] + B[3 * r_ + 1] * A[3 * q + 1] + B[3 * r_ + 2] * A[3 * q + 2]
                for t in range(m):
                    acc += C[3 * r_ + t] * K[m * q + t]
                Pn[_IDX[3 * r_ + q]] = acc
        return _is_pd(Pn)

    def _move_transform(self, j: int, t_meas: float) -> None:
        """Fuse: the new map-from-odometry transform T' with T' o_j = X_j+, the anchor moved to j with P_j+ (in
        T''s odometry frame), the current covariance P_k = F_kj P_j+ F_kj^T + W_kj, the fix's time."""
        oj = 3 * (j % self.H)
        ho, X, dX = self._h_o, self._xj, self._dX
        ojx, ojy, ojp = ho[oj], ho[oj + 1], ho[oj + 2]
        xn, yn, pn = X[0] + dX[0], X[1] + dX[1], X[2] + dX[2]
        tp = pn - ojp
        c2, s2 = cos(tp), sin(tp)
        self._tp, self._tc, self._ts = tp, c2, s2
        self._tx = xn - (c2 * ojx - s2 * ojy)
        self._ty = yn - (s2 * ojx + c2 * ojy)
        self._set_anchor_from_entry(j)
        _rotate(self._s3, c2, -s2, self._a_P)
        self._cov_at(self._n, self._P)
        self._t_fix = t_meas
        self._t_fix_ok = t_meas
        self._fused_any = True
        self._map_pose()


# index of (row, col) of a symmetric 3 x 3 in the 6-entry storage
_IDX = (0, 1, 2, 1, 3, 4, 2, 4, 5)

