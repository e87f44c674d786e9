"""Odometry calibration (issue 21, item 2): the kinematic scale per motion direction, from absolute references.

The model (docs/odometry.md)
----------------------------
Eq. 5 at psi_q = 0 gives the body twist from the wheel speeds, twist_nom = r/4 h(0) theta_dot. A real robot moves
by twist_true = K twist_nom, K = diag(k_x, k_y, k_psi): the sideways (body +X), forward (body +Y) and yaw scales
(``[odometry]`` in firmware/params.toml; the firmware applies them as the wheel-space matrix
``kinematics.odometry_correction``). Over a stretch of motion between two references i and j:

* yaw:         psi_j - psi_i = k_psi * sum(dpsi_nom)
* translation: p_j - p_i = k_x * sum R(psi_mid) [dx_nom, 0] + k_y * sum R(psi_mid) [0, dy_nom]

with dx_nom, dy_nom, dpsi_nom the body increments eq. 5 gives for each period's encoder counts and psi_mid the
period's calibrated heading: the reference heading at the leg's start plus k_psi * the nominal rotation since.
Both are linear in the scales: k_psi is fitted first (least squares through the origin), then (k_x, k_y) on the
translation rows with the headings it gives, one row per leg (:func:`fit_scales` says why legs). Each fit
reports its residual RMS and the standard error of each scale (a sandwich estimate: consecutive legs share a
stop, :func:`_ols`).

The references
--------------
* ``method="beacons"``: the robot drives a pattern (sideways, forward and turns, out and back, ``reps`` times) and
  stops after each leg; at each stop the HAL's absolute fixes (``Hal.read_position_fix``, the world's beacon
  system on loopback) are averaged. Every pair of consecutive stops is a row.
* ``method="hand"``, UMBmark-style: the robot drives one named pattern (``line``, ``sideways``, ``square``,
  ``spin``) from a marked start; the user measures the end pose relative to the start (x to the start's right,
  y ahead, heading counter-clockwise seen from above, in metres and degrees) and gives it as a flag, in a file,
  or at a prompt. On a simulated world without a measurement the world's true pose plays the tape measure.

Safety: the robot drives without a path controller (wheel-speed PI loops on the counts, each leg ended by its
dead-reckoned length) inside a
declared envelope ``max_travel_m``: it stops at once (zero duty, HAL closed) when the dead-reckoned position leaves
the circle of that radius around the start, when two fixes in a row do, when a wheel exceeds
``safety.wheel_speed_limit_rad_s``, or when feedback stops.

Run ``python -m mwomr.tools.commission.odometry --help``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence, Union

import numpy as np

from ...firmware.config import Config, ConfigError
from ...firmware.fpga.personality import encoder_delta
from ...hal import Hal
from ..cli.main import RaisingParser

AXES = ("sideways", "forward", "rotation")
#: The ``[odometry]`` parameter of each direction.
PARAM_OF = {"sideways": "sideways_scale", "forward": "forward_scale", "rotation": "rotation_scale"}
#: Wheel duty signs (W1..W4) that drive each direction positively, from eq. 5 at psi_q = 0 (firmware/kinematics.py:
#: W2, W4 drive +X; all four drive +Y; W1, W4 raise psi).
WHEEL_SIGNS = {"sideways": (-1.0, 1.0, -1.0, 1.0), "forward": (1.0, 1.0, 1.0, 1.0), "rotation": (1.0, -1.0, -1.0, 1.0)}

DEFAULT_MAX_TRAVEL_M = 1.0
MIN_MAX_TRAVEL_M, MAX_MAX_TRAVEL_M = 0.3, 1.0  # the brief's envelope range: a clear floor of this radius
LEG_FRACTION = 0.8  # a leg's length is this share of the envelope, so an open-loop overshoot stays inside it
DEFAULT_DUTY = 0.4  # the speed loops' duty limit
MAX_DUTY = 0.6
LEG_SPEED_MPS = 0.2  # translation legs' cruise speed [m/s]
TURN_RATE_RAD_S = 1.0  # turns' cruise rate [rad/s]
SPEED_KP = 0.02  # the wheel speed loops' gains: duty per rad/s, and per rad
SPEED_KI = 0.2
SPEED_FILTER_S = 0.02  # their speed low-pass [s] (one count a period is ~2 rad/s at 3200 counts/rev)
DEFAULT_DWELL_S = 3.0
DEFAULT_REPS = 3
RAMP_S = 0.3  # duty ramp at a leg's start [s]: no wheel-slip jolt
SLOW_M, SLOW_RAD = 0.08, 0.5  # the duty falls linearly over a leg's last metres / radians ...
MIN_SPEED_SHARE = 0.25  # ... to this share of the cruise speed, so the leg still ends
FIX_SKIP_S = 0.4  # fixes in a stop's first 0.4 s were measured before it (150 ms latency + jitter): dropped
FIX_GATE_M = 0.05  # a fix farther than this from its stop's median is a multipath outlier
HEADING_GATE_RAD = 0.2
HEADING_WINDOW = 2  # a beacon leg's start heading averages the stations this many either side (_start_headings)
STILL_TIMEOUT_S = 2.0
LEG_TIMEOUT_S = 20.0
MIN_EXCITATION = {"sideways": 0.1, "forward": 0.1, "rotation": 1.0}  # [m, m, rad] below this: not estimated
HAND_PATTERNS = ("line", "sideways", "square", "spin")

ZERO4 = (0.0, 0.0, 0.0, 0.0)
EndPose = tuple[float, float, float]  # x_m, y_m, psi_deg


class OdometryAborted(RuntimeError):
    """The calibration drive crossed a safe limit; the HAL was stopped and closed. The message says which."""


@dataclass(frozen=True)
class Leg:
    """One straight motion of a pattern: ``axis`` (sideways, forward, rotation) by ``amount`` [m or rad, signed],
    as the nominal dead reckoning counts it."""

    axis: str
    amount: float


def hand_pattern(name: str, length_m: float) -> list[Leg]:
    """The legs of a UMBmark-style hand pattern: ``line`` (forward), ``sideways``, ``square`` (forward, right,
    back, left, without turning: a Mecanum robot translates; sides of ``length_m / sqrt(2)``, so that its far
    corner is ``length_m`` from the start), ``spin`` (one turn counter-clockwise)."""
    if name == "line":
        return [Leg("forward", length_m)]
    if name == "sideways":
        return [Leg("sideways", length_m)]
    if name == "square":
        length_m /= math.sqrt(2.0)
        return [Leg("forward", length_m), Leg("sideways", length_m), Leg("forward", -length_m),
                Leg("sideways", -length_m)]
    if name == "spin":
        return [Leg("rotation", 2.0 * math.pi)]
    raise ValueError(f"pattern {name!r}: known patterns {', '.join(HAND_PATTERNS)}")


def beacon_pattern(length_m: float, reps: int) -> list[Leg]:
    """Out and back ``reps`` times sideways, then forward, then one turn each way: every leg ends where the one
    before began, so the robot stays near its start."""
    legs: list[Leg] = []
    for axis, amount in (("sideways", length_m), ("forward", length_m), ("rotation", 2.0 * math.pi)):
        for _ in range(reps):
            legs += [Leg(axis, amount), Leg(axis, -amount)]
    return legs


@dataclass
class Station:
    """A reference pose at a stop: period index into the run's increments, map-frame x, y [m], heading [rad] or
    None (no heading reference), and how many fixes made it (0 for a hand measurement)."""

    index: int
    x_m: float
    y_m: float
    psi_rad: float | None
    n_fixes: int = 0
    #: In a simulated world, its true pose at the stop (x m, y m, psi rad): evidence of the references' error.
    truth: tuple[float, float, float] | None = None

    def to_dict(self) -> dict[str, Any]:
        return {"index": self.index, "x_m": self.x_m, "y_m": self.y_m, "psi_rad": self.psi_rad,
                "n_fixes": self.n_fixes, "truth": self.truth}


@dataclass
class PatternRun:
    """What one drive recorded: per period the nominal body increments [dx m, dy m, dpsi rad] of eq. 5, and the
    reference stations along it (the first one is the run's anchor)."""

    name: str
    increments: np.ndarray  # (n, 3)
    stations: list[Station] = field(default_factory=list)
    #: The start pose is a measurement to fit (beacons), not a mark the references are relative to (hand).
    anchor_free: bool = False

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "increments": self.increments.tolist(),
                "stations": [s.to_dict() for s in self.stations], "anchor_free": self.anchor_free}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "PatternRun":
        inc = np.asarray(d["increments"], dtype=float).reshape(-1, 3)
        st = [Station(int(s["index"]), float(s["x_m"]), float(s["y_m"]),
                      None if s.get("psi_rad") is None else float(s["psi_rad"]), int(s.get("n_fixes", 0)))
              for s in d["stations"]]
        return cls(str(d["name"]), inc, st, bool(d.get("anchor_free", False)))


# --- the estimator -----------------------------------------------------------------------------------------------
@dataclass
class AxisFit:
    """One scale's estimate: ``value`` (1.0 and ``estimated`` False when the runs did not excite it), its
    standard error (None with no degree of freedom left) and the excitation (sum of |nominal motion|)."""

    value: float
    std_error: float | None
    excitation: float
    estimated: bool


@dataclass
class ScaleFit:
    """The three scales and the residuals of their two least-squares fits."""

    axes: dict[str, AxisFit]
    rotation_residual_rms_rad: float | None
    translation_residual_rms_m: float | None
    rotation_rows: int
    translation_rows: int
    rows: list[dict[str, Any]]

    def scales(self) -> dict[str, float]:
        return {a: self.axes[a].value for a in AXES}


def _wrap(a: float) -> float:
    """a wrapped to (-pi, pi]."""
    return math.pi - (math.pi - a) % (2.0 * math.pi)


def _ols(A: np.ndarray, b: np.ndarray, S: np.ndarray) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
    """Ordinary least squares A x = b + S eps, eps iid: (x, standard errors or None with no degree of freedom
    left, residuals). S maps the stations' independent errors onto the rows (a difference of two stations, or
    one station); the standard errors are the sandwich s^2 P S S^T P^T, P = (A^T A)^-1 A^T, with s^2 from the
    residuals, E[r^T r] = s^2 tr((I - H) S S^T).

    Ordinary, not generalised, least squares: generalised least squares with S S^T would weigh the legs as the
    stations' levels, and carry each leg's heading error (a cross-axis error of the leg alone) into every later
    station, the very thing the legs are there to avoid."""
    x, *_ = np.linalg.lstsq(A, b, rcond=None)
    res = b - A @ x
    m, n = A.shape
    if m <= n:
        return x, None, res
    P = np.linalg.solve(A.T @ A, A.T)
    SS = S @ S.T
    H = A @ P
    s2 = float(res @ res) / float(np.trace((np.eye(m) - H) @ SS))
    return x, np.sqrt(np.diag(s2 * P @ SS @ P.T)), res


def _start_headings(run: PatternRun, k_psi: float) -> list[float]:
    """The heading each leg's features start from, per station: a hand run's marked start is 0 (its frame); a
    beacon run's is the circular mean of the reference headings of the stations within HEADING_WINDOW of it,
    each carried to it by k_psi * the nominal rotation between them (short spans, so the model's missing terms
    cost little), which divides the fixes' heading noise by up to sqrt(2 HEADING_WINDOW + 1)."""
    st = run.stations
    cum = np.concatenate(([0.0], np.cumsum(run.increments[:, 2])))
    out = []
    for i, s0 in enumerate(st):
        if not run.anchor_free:
            out.append(s0.psi_rad if s0.psi_rad is not None else 0.0)
            continue
        near = [(sk.psi_rad - k_psi * float(cum[sk.index] - cum[s0.index]))
                for sk in st[max(0, i - HEADING_WINDOW):i + HEADING_WINDOW + 1] if sk.psi_rad is not None]
        out.append(math.atan2(float(np.mean(np.sin(near))), float(np.mean(np.cos(near)))) if near
                   else (s0.psi_rad or 0.0))
    return out


def _leg_rows(runs: Sequence[PatternRun], k_psi: float) -> tuple[list[list[float]], list[float], list[float],
                                                                  list[float], list[tuple[int, int, int]]]:
    """Per leg (consecutive stations i, i+1 of a run): the nominal rotation, the reference rotation (unwrapped
    around it), the translation features [Fx, Fy] of x and y, the reference displacement; and the leg's stations
    (run, i, i + 1) for the error map. The features' headings start from station i's reference heading (0 at a
    hand run's marked start) and follow k_psi * the nominal rotation within the leg."""
    feats: list[list[float]] = []
    d_ref: list[float] = []
    rot_nom: list[float] = []
    rot_ref: list[float] = []
    legs: list[tuple[int, int, int]] = []
    for n, r in enumerate(runs):
        inc = r.increments
        start = _start_headings(r, k_psi)
        for i in range(len(r.stations) - 1):
            s0, s1 = r.stations[i], r.stations[i + 1]
            seg = inc[s0.index:s1.index]
            nom = float(seg[:, 2].sum())
            psi0 = start[i]
            rot_nom.append(nom)
            rot_ref.append(math.nan if s0.psi_rad is None or s1.psi_rad is None
                           else nom + _wrap(s1.psi_rad - s0.psi_rad - nom))
            dpsi = seg[:, 2] * k_psi
            mid = psi0 + np.concatenate(([0.0], np.cumsum(dpsi)[:-1])) + 0.5 * dpsi
            c, s_ = np.cos(mid), np.sin(mid)
            feats.append([float((c * seg[:, 0]).sum()), float((-s_ * seg[:, 1]).sum()),
                          float((s_ * seg[:, 0]).sum()), float((c * seg[:, 1]).sum())])
            d_ref += [s1.x_m - s0.x_m, s1.y_m - s0.y_m]
            legs.append((n, i, i + 1))
    return feats, d_ref, rot_nom, rot_ref, legs


def _error_map(runs: Sequence[PatternRun], legs: Sequence[tuple[int, int, int]]) -> np.ndarray:
    """S of :func:`_ols` for one row per leg: +1 on the end station's error, -1 on the start's unless the start
    is a marked pose (a hand run's: exact by definition)."""
    base = np.cumsum([0] + [len(r.stations) for r in runs])
    S = np.zeros((len(legs), int(base[-1])))
    for row, (n, i, j) in enumerate(legs):
        S[row, base[n] + j] = 1.0
        if runs[n].anchor_free or i > 0:
            S[row, base[n] + i] = -1.0
    return S


def fit_scales(runs: Sequence[PatternRun]) -> ScaleFit:
    """Least squares of the module docstring's model, one row per leg (per pair of consecutive stations).

    Why legs, not the stations' positions from the start: the robot's true heading also changes in ways the
    model has no term for (the MuJoCo world turns a forward leg by about -2 mrad whichever way it drives), and a
    heading model carried over the whole run would turn those into position errors of every later station. So
    each leg's features start from the reference heading at its own start, and a heading error costs a leg
    only the cross-axis displacement (second order along the leg). The legs share their stations, so the rows'
    errors are correlated (covariance s^2 S S^T, :func:`_error_map`): the standard errors account for it
    (:func:`_ols`).

    Parameters
    ----------
    runs : sequence of PatternRun
        Each with at least two stations.

    Returns
    -------
    ScaleFit
        A direction the runs moved less than :data:`MIN_EXCITATION` in keeps 1.0, marked not estimated.

    Raises
    ------
    ValueError
        When no run has two stations.
    """
    runs = [r for r in runs if len(r.stations) >= 2]
    if not runs:
        raise ValueError("no run has two reference stations: nothing to fit")
    exc = {axis: float(sum(np.abs(r.increments[:, j]).sum() for r in runs)) for j, axis in enumerate(AXES)}
    rows: list[dict[str, Any]] = []
    axes: dict[str, AxisFit] = {}
    # 1. yaw: delta psi_ref = k_psi * delta psi_nom per leg with a heading reference at both ends
    _, _, rot_nom, rot_ref, legs = _leg_rows(runs, 1.0)
    ok = [k for k, v in enumerate(rot_ref) if math.isfinite(v)]
    rot_rms: float | None = None
    if exc["rotation"] >= MIN_EXCITATION["rotation"] and ok:
        A = np.asarray([rot_nom[k] for k in ok])[:, None]
        b = np.asarray([rot_ref[k] for k in ok])
        x, se, res = _ols(A, b, _error_map(runs, [legs[k] for k in ok]))
        axes["rotation"] = AxisFit(float(x[0]), None if se is None else float(se[0]), exc["rotation"], True)
        rot_rms = float(np.sqrt(np.mean(res ** 2)))
        rows += [{"kind": "rotation", "nominal_rad": float(a), "reference_rad": float(bb), "residual_rad": float(e)}
                 for a, bb, e in zip(A[:, 0], b, res)]
    else:
        axes["rotation"] = AxisFit(1.0, None, exc["rotation"], False)
    # 2. translation with the headings of k_psi: x and y rows of every leg
    feats, d_ref, _, _, legs = _leg_rows(runs, axes["rotation"].value)
    A_t = np.array([[f[0], f[1]] for f in feats] + [[f[2], f[3]] for f in feats]).reshape(-1, 2)
    b_t = np.array(d_ref[0::2] + d_ref[1::2])
    S1 = _error_map(runs, legs)
    S_t = np.block([[S1, np.zeros_like(S1)], [np.zeros_like(S1), S1]])
    keep = [j for j, axis in enumerate(("sideways", "forward")) if exc[axis] >= MIN_EXCITATION[axis]]
    for j, axis in enumerate(("sideways", "forward")):
        if j not in keep:
            axes[axis] = AxisFit(1.0, None, exc[axis], False)
            b_t = b_t - A_t[:, j]  # a direction not excited keeps 1.0: its column moves to the right-hand side
    tr_rms: float | None = None
    if keep and len(b_t):
        x, se, res = _ols(A_t[:, keep], b_t, S_t)
        for n, j in enumerate(keep):
            axis = ("sideways", "forward")[j]
            axes[axis] = AxisFit(float(x[n]), None if se is None else float(se[n]), exc[axis], True)
        tr_rms = float(np.sqrt(np.mean(res ** 2)))
        rows += [{"kind": "translation", "reference_m": float(bb), "residual_m": float(e)} for bb, e in zip(b_t, res)]
    return ScaleFit({a: axes[a] for a in AXES}, rot_rms, tr_rms, len(ok), len(b_t), rows)


# --- driving a pattern -------------------------------------------------------------------------------------------
@dataclass
class _Drive:
    """The state of one drive through a HAL: counts, nominal pose, recorded increments."""

    hal: Hal
    cfg: Config
    max_travel_m: float
    duty: float
    fixes: bool
    T: float = 0.0
    rad: float = 0.0
    r4: float = 0.0
    ab: float = 0.0
    speed_limit: float = 0.0
    counts: list[int] = field(default_factory=lambda: [0, 0, 0, 0])
    prev: list[int] = field(default_factory=lambda: [0, 0, 0, 0])
    pose: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    inc: list[tuple[float, float, float]] = field(default_factory=list)
    period: int = 0
    start_fix: tuple[float, float] | None = None
    outside_fixes: int = 0
    max_travel_seen_m: float = 0.0
    recent_fixes: list[tuple[float, float, float, float | None]] = field(default_factory=list)
    w_filt: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0, 0.0])  # low-passed wheel speeds [rad/s]
    integ: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0, 0.0])  # the speed loops' integrators
    ff: float = 0.0  # feed-forward duty per rad/s: b0 / V_s
    last_counts: list[int] = field(default_factory=lambda: [0, 0, 0, 0])  # each wheel's counts last period

    def __post_init__(self) -> None:
        cfg = self.cfg
        self.T = float(cfg.loop.period_s)
        self.rad = 2.0 * math.pi / int(cfg.encoder.counts_per_rev)
        self.r4 = 0.25 * float(cfg.robot.r_m)
        self.ab = float(cfg.robot.a_m + cfg.robot.b_m)
        self.speed_limit = float(cfg.safety.wheel_speed_limit_rad_s)
        self.ff = float(cfg.robot.b0_Vs_per_rad) / float(cfg.drive.supply_voltage_V)

    def tick(self, duties: Sequence[float]) -> tuple[float, float, float]:
        """Write, wait, read one period; record its nominal body increment; check the limits. Returns it."""
        hal = self.hal
        hal.write(duties)
        hal.wait_tick()
        if not hal.read(self.counts):
            raise OdometryAborted(f"no fresh encoder feedback at period {self.period}: see the HAL's error")
        d = [0.0, 0.0, 0.0, 0.0]
        for j in range(4):
            dc = encoder_delta(self.counts[j], self.prev[j])
            self.last_counts[j] = dc
            d[j] = dc * self.rad
            self.prev[j] = self.counts[j]
        a = self.T / (self.T + SPEED_FILTER_S)
        for j in range(4):
            self.w_filt[j] += a * (d[j] / self.T - self.w_filt[j])
        w = max(abs(x) for x in d) / self.T
        if w > self.speed_limit:
            raise OdometryAborted(f"a wheel reached {w:.0f} rad/s, beyond safety.wheel_speed_limit_rad_s = "
                                  f"{self.speed_limit:g}: lower --duty")
        r4 = self.r4
        dx = r4 * (-d[0] + d[1] - d[2] + d[3])  # eq. 5 at psi_q = 0, integrated over the period
        dy = r4 * (d[0] + d[1] + d[2] + d[3])
        dp = r4 / self.ab * (d[0] - d[1] - d[2] + d[3])
        self.inc.append((dx, dy, dp))
        self.period += 1
        p = self.pose
        mid = p[2] + 0.5 * dp
        c, s = math.cos(mid), math.sin(mid)
        p[0] += c * dx - s * dy
        p[1] += s * dx + c * dy
        p[2] += dp
        dist = math.hypot(p[0], p[1])
        self.max_travel_seen_m = max(self.max_travel_seen_m, dist)
        if dist > self.max_travel_m:
            raise OdometryAborted(f"the robot dead-reckoned {dist:.3f} m from its start, beyond --max-travel-m "
                                  f"{self.max_travel_m:g}: stopped")
        if self.fixes:
            self._poll_fix()
        return dx, dy, dp

    def _poll_fix(self) -> None:
        f = self.hal.read_position_fix()
        if f is None:
            return
        self.recent_fixes.append((f.t_meas_s, f.x_m, f.y_m, f.psi_rad))
        if self.start_fix is not None:
            d = math.hypot(f.x_m - self.start_fix[0], f.y_m - self.start_fix[1])
            # two fixes in a row outside: one alone may be a multipath outlier (beacons.outlier_probability)
            self.outside_fixes = self.outside_fixes + 1 if d > self.max_travel_m else 0
            if self.outside_fixes >= 2:
                raise OdometryAborted(f"two beacon fixes in a row {d:.3f} m from the start, beyond --max-travel-m "
                                      f"{self.max_travel_m:g}: stopped")

    def wait_still(self) -> None:
        """The speed loops hold zero (an active brake: the ideal plant with the paper's J0/b0 coasts 1.1 s) until
        no wheel moves by more than 2 counts over 100 ms, for at most STILL_TIMEOUT_S."""
        window = max(1, int(round(0.1 / self.T)))
        for _ in range(int(math.ceil(STILL_TIMEOUT_S / (window * self.T)))):
            moved = [0, 0, 0, 0]
            for _ in range(window):
                self.tick(self.speed_duties(ZERO4))
                for j in range(4):
                    moved[j] += self.last_counts[j]
            if max(abs(m) for m in moved) <= 2:
                return

    def drive_leg(self, leg: Leg) -> None:
        """Drive ``leg``: the wheels follow a speed profile (ramp up, cruise, slow down over the last
        SLOW_M / SLOW_RAD) through a PI loop on the counts, until the nominal motion along ``leg.axis`` reaches
        ``|leg.amount|``; then stop. A speed loop, not a fixed duty: the same pattern then drives alike on
        plants whose drive gain differs tenfold (the ideal plant with the paper's b0, the MuJoCo world's motor)."""
        signs = WHEEL_SIGNS[leg.axis]
        sign = 1.0 if leg.amount >= 0 else -1.0
        target = abs(leg.amount)
        if leg.axis == "rotation":
            slow, cruise = SLOW_RAD, TURN_RATE_RAD_S * self.ab / (4.0 * self.r4)
        else:
            slow, cruise = SLOW_M, LEG_SPEED_MPS / (4.0 * self.r4)
        j = AXES.index(leg.axis)
        done = 0.0
        n = 0
        while done < target:
            if n * self.T > LEG_TIMEOUT_S:
                raise OdometryAborted(f"a {leg.axis} leg did not finish in {LEG_TIMEOUT_S:g} s (moved {done:.3f} "
                                      f"of {target:.3f}): is the robot blocked?")
            share = min(1.0, (n + 1) * self.T / RAMP_S, max(MIN_SPEED_SHARE, (target - done) / slow))
            w = sign * share * cruise
            inc = self.tick(self.speed_duties((w * signs[0], w * signs[1], w * signs[2], w * signs[3])))
            done += sign * inc[j]
            n += 1
        self.wait_still()

    def speed_duties(self, target: Sequence[float]) -> tuple[float, float, float, float]:
        """PI on each wheel's speed [rad/s] (low-passed counts), feed-forward b0 * w / V_s, clamped to the duty."""
        out = [0.0, 0.0, 0.0, 0.0]
        for j in range(4):
            e = target[j] - self.w_filt[j]
            integ = self.integ[j] + SPEED_KI * e * self.T
            integ = max(-self.duty, min(self.duty, integ))
            self.integ[j] = integ
            out[j] = max(-self.duty, min(self.duty, self.ff * target[j] + SPEED_KP * e + integ))
        return out[0], out[1], out[2], out[3]

    def station(self, dwell_s: float, truth: bool = False) -> Station:
        """Stand still for ``dwell_s`` and make a station: the average of the fixes measured after the stop
        (median, then the mean of the fixes within FIX_GATE_M of it); with ``truth``, the world's true pose."""
        n = max(1, int(round(dwell_s / self.T)))
        self.recent_fixes.clear()
        skip = int(round(FIX_SKIP_S / self.T))
        for k in range(n):
            if k == skip:
                self.recent_fixes.clear()
            self.tick(self.speed_duties(ZERO4))  # held at rest against a disturbance
        index = len(self.inc)
        if truth:
            out = [math.nan] * 7
            if not self.hal.read_truth(out):
                raise OdometryAborted("the HAL has no true pose to measure with: give the measured end poses")
            return Station(index, out[0], out[1], out[2], 0)
        fx = [f for f in self.recent_fixes if math.isfinite(f[1]) and math.isfinite(f[2])]
        if len(fx) < 3:
            raise OdometryAborted(f"{len(fx)} beacon fixes in a {dwell_s:g} s stop: the HAL gives too few (on can "
                                  "and nifpga none yet); lengthen --dwell-s or use --method hand")
        xy = np.array([[f[1], f[2]] for f in fx])
        med = np.median(xy, axis=0)
        keep = np.hypot(xy[:, 0] - med[0], xy[:, 1] - med[1]) <= FIX_GATE_M
        x, y = (float(v) for v in xy[keep].mean(axis=0))
        heads = [f[3] for f, k in zip(fx, keep) if k and f[3] is not None]
        psi: float | None = None
        if heads:
            c0 = float(np.median(np.cos(heads)))
            s0 = float(np.median(np.sin(heads)))
            centre = math.atan2(s0, c0)
            near = [h for h in heads if abs(_wrap(h - centre)) <= HEADING_GATE_RAD]
            psi = math.atan2(float(np.mean(np.sin(near))), float(np.mean(np.cos(near)))) if near else None
        true: tuple[float, float, float] | None = None
        if self.hal.has_truth:
            out = [math.nan] * 7
            if self.hal.read_truth(out):
                true = (out[0], out[1], out[2])
        return Station(index, x, y, psi, int(keep.sum()), true)

    def increments(self) -> np.ndarray:
        return np.asarray(self.inc, dtype=float).reshape(-1, 3)


def drive_pattern(hal: Hal, cfg: Config, name: str, legs: Sequence[Leg], *, references: str,
                  max_travel_m: float = DEFAULT_MAX_TRAVEL_M, duty: float = DEFAULT_DUTY,
                  dwell_s: float = DEFAULT_DWELL_S,
                  progress: Callable[[int, int], None] | None = None) -> tuple[PatternRun, float]:
    """Drive ``legs`` through ``hal`` and record a :class:`PatternRun`; the HAL is always left closed at zero duty.

    Parameters
    ----------
    hal : Hal
        An unconfigured HAL.
    references : str
        ``"beacons"``: a station of averaged fixes before the first leg and after each; ``"truth"``: the world's
        true pose at the start and the end (the simulated tape measure); ``"none"``: a station (0, 0, 0) at the
        start only (the end pose is measured by hand afterwards).
    max_travel_m, duty, dwell_s : float
        The envelope [m], the legs' duty, each stop's length [s].

    Returns
    -------
    (PatternRun, float)
        The run, and the largest dead-reckoned distance from the start [m].

    Raises
    ------
    OdometryAborted
        A safe limit was crossed, or the references were missing.
    """
    drv = _Drive(hal, cfg, max_travel_m, duty, fixes=references == "beacons")
    stations: list[Station] = []
    try:
        hal.configure()
        hal.activate()
        if not hal.read(drv.counts):
            raise OdometryAborted("no encoder feedback after activation: see the HAL's error")
        drv.prev[:] = drv.counts
        drv.wait_still()
        start_index = len(drv.inc)
        if references == "beacons":
            st = drv.station(dwell_s)
            drv.start_fix = (st.x_m, st.y_m)
            stations.append(st)
        elif references == "truth":
            stations.append(drv.station(0.0, truth=True))
        else:
            stations.append(Station(start_index, 0.0, 0.0, 0.0, 0))
        for k, leg in enumerate(legs):
            drv.drive_leg(leg)
            if references == "beacons":
                stations.append(drv.station(dwell_s))
            if progress is not None:
                progress(k + 1, len(legs))
        if references == "truth":
            stations.append(drv.station(0.5, truth=True))
    finally:
        hal.close()
    return PatternRun(name, drv.increments(), stations, references == "beacons"), drv.max_travel_seen_m


def relative_end_pose(run: PatternRun) -> EndPose:
    """The run's end station relative to its first, in the start's frame: (x_m right, y_m ahead, psi_deg ccw)."""
    s0, s1 = run.stations[0], run.stations[-1]
    c, s = math.cos(s0.psi_rad or 0.0), math.sin(s0.psi_rad or 0.0)
    dx, dy = s1.x_m - s0.x_m, s1.y_m - s0.y_m
    return (c * dx + s * dy, -s * dx + c * dy, math.degrees(_wrap((s1.psi_rad or 0.0) - (s0.psi_rad or 0.0))))


def with_measured_end(run: PatternRun, end: EndPose) -> PatternRun:
    """``run`` with its stations replaced by the start (0, 0, 0) and the measured ``end`` (x m, y m, psi deg)."""
    x, y, deg = (float(v) for v in end)
    for v, what in ((x, "x_m"), (y, "y_m"), (deg, "psi_deg")):
        if not math.isfinite(v):
            raise ValueError(f"measured {what} {v}: must be a finite number")
    if abs(x) > 10.0 or abs(y) > 10.0 or abs(deg) > 360.0:
        raise ValueError(f"measured end pose ({x:g} m, {y:g} m, {deg:g} deg): |x|, |y| must be <= 10 m and "
                         f"|psi| <= 360 deg (metres and degrees, relative to the start)")
    n = len(run.increments)
    return PatternRun(run.name, run.increments, [Station(0, 0.0, 0.0, 0.0), Station(n, x, y, math.radians(deg))])


# --- the API the commissioning calls -----------------------------------------------------------------------------
Measured = Union[Mapping[str, Any], Callable[[str, PatternRun], EndPose], None]


def simulated_hal(cfg: Config, seed: int, beacons: bool) -> Hal:
    """A loopback HAL on the simulated world (``plant.model``), with the beacon sensor when asked."""
    from ...firmware.rt.clock import LockstepClock
    from ...hal import make_hal
    from ...host_sim.world import make_world

    wcfg = cfg.replace({"beacons": {"enabled": bool(beacons)}})
    return make_hal("loopback", cfg, LockstepClock(float(cfg.loop.period_s)), world=make_world(wcfg, seed))


def _make_hal(hal: str, cfg: Config, seed: int, beacons: bool) -> Hal:
    if hal == "loopback":
        return simulated_hal(cfg, seed, beacons)
    from ..runs.identify import make_hal_for

    return make_hal_for(hal, cfg, seed)


def calibrate_odometry(
    cfg: Config,
    *,
    hal: str = "loopback",
    plant: str | None = None,
    seed: int = 0,
    method: str = "beacons",
    measured: Measured = None,
    progress: Callable[[int, int], None] | None = None,
    max_travel_m: float = DEFAULT_MAX_TRAVEL_M,
    duty: float = DEFAULT_DUTY,
    dwell_s: float = DEFAULT_DWELL_S,
    reps: int = DEFAULT_REPS,
    patterns: Sequence[str] = HAND_PATTERNS,
    hal_factory: Callable[[Config, int, bool], Hal] | None = None,
) -> tuple[dict[str, dict[str, Any]], dict[str, Any], list[str]]:
    """Estimate ``[odometry]`` from absolute references (module docstring).

    Parameters
    ----------
    cfg : Config
        The host configuration (its ``plant.model`` chooses the simulated world on loopback).
    hal : str
        The backend the robot is driven through (``loopback``, ``can``, ``nifpga``).
    plant : str, optional
        Over ``plant.model`` (loopback).
    seed : int
        The simulated world's seed.
    method : str
        ``"beacons"`` or ``"hand"``.
    measured : mapping, callable or None
        For ``"hand"``: a mapping pattern name -> {"run": PatternRun dict (a recorded drive), "end": (x_m, y_m,
        psi_deg)} fits recorded drives without driving; a callable ``measured(pattern, run) -> (x_m, y_m,
        psi_deg)`` is asked after each pattern is driven (the CLI's prompt); None on a world with a true pose
        measures with it (a simulated tape measure, rounded to 1 mm and 0.1 deg).
    progress : callable, optional
        ``progress(legs_done, legs_total)``.
    max_travel_m, duty, dwell_s, reps, patterns
        The envelope [m] (0.3..1), the duty (0..0.6], a stop's length [s], the beacon pattern's repetitions, the
        hand patterns to drive.
    hal_factory : callable, optional
        ``hal_factory(cfg, seed, beacons) -> Hal`` instead of ``hal`` (tests: a world unlike the firmware's).

    Returns
    -------
    (overrides, evidence, summary)
        ``{"odometry": {...}}`` for robot.toml (the estimated scales only), JSON-able evidence, and lines for
        people.

    Raises
    ------
    ValueError
        Bad arguments (before the robot moves) or measured poses; an estimate outside ``[odometry]``'s bounds.
    OdometryAborted
        A safe limit was crossed.
    """
    _check_arguments(method, max_travel_m, duty, dwell_s, reps, patterns)
    if plant is not None:
        cfg = cfg.replace({"plant": {"model": plant}})
    make = hal_factory or (lambda c, s, b: _make_hal(hal, c, s, b))
    plan = _Plan(cfg, make, seed, max_travel_m, duty, dwell_s, reps, patterns, progress,
                 LEG_FRACTION * max_travel_m)
    if method == "beacons":
        refs = _drive_beacons(plan)
    elif isinstance(measured, Mapping):
        refs = _recorded_drives(measured)
    else:
        refs = _drive_hand_patterns(plan, measured)
    fit = fit_scales(refs.runs)
    truth_fit = _truth_fit(refs.runs) if method == "beacons" else None
    overrides = _overrides(fit)
    evidence = _evidence(plan, method, "custom" if hal_factory is not None else hal, refs, fit, truth_fit)
    summary = _summary(method, max_travel_m, refs, fit, truth_fit)
    return overrides, evidence, summary


def _check_arguments(method: str, max_travel_m: float, duty: float, dwell_s: float, reps: int,
                     patterns: Sequence[str]) -> None:
    """Refuse bad arguments before the robot moves."""
    if method not in ("beacons", "hand"):
        raise ValueError(f"method {method!r}: must be 'beacons' or 'hand'")
    if not (math.isfinite(max_travel_m) and MIN_MAX_TRAVEL_M <= max_travel_m <= MAX_MAX_TRAVEL_M):
        raise ValueError(f"max_travel_m {max_travel_m}: must be in [{MIN_MAX_TRAVEL_M}, {MAX_MAX_TRAVEL_M}] m")
    if not (math.isfinite(duty) and 0.0 < duty <= MAX_DUTY):
        raise ValueError(f"duty {duty}: must be in (0, {MAX_DUTY}]")
    if not (math.isfinite(dwell_s) and 1.0 <= dwell_s <= 30.0):
        raise ValueError(f"dwell_s {dwell_s}: must be in [1, 30] s")
    if not 1 <= reps <= 20:
        raise ValueError(f"reps {reps}: must be in 1..20")
    for p in patterns:
        if p not in HAND_PATTERNS:
            raise ValueError(f"pattern {p!r}: known patterns {', '.join(HAND_PATTERNS)}")


@dataclass(frozen=True)
class _Plan:
    """What ``calibrate_odometry``'s steps share: the configuration, how to make a HAL, and the drive's envelope."""

    cfg: Config
    make: Callable[[Config, int, bool], Hal]
    seed: int
    max_travel_m: float
    duty: float
    dwell_s: float
    reps: int
    patterns: Sequence[str]
    progress: Callable[[int, int], None] | None
    length: float  # a leg's length [m]


@dataclass
class _References:
    """The runs to fit, the largest dead-reckoned distance driven [m], and how the references were taken."""

    runs: list[PatternRun]
    travel: float
    how: str


def _drive_beacons(plan: _Plan) -> _References:
    """Drive the beacon pattern, its stops referenced by averaged beacon fixes."""
    legs = beacon_pattern(plan.length, plan.reps)
    run, travel = drive_pattern(plan.make(plan.cfg, plan.seed, True), plan.cfg, "beacons", legs,
                                references="beacons", max_travel_m=plan.max_travel_m, duty=plan.duty,
                                dwell_s=plan.dwell_s, progress=plan.progress)
    return _References([run], travel, f"beacon fixes averaged over {plan.dwell_s:g} s stops, {len(legs)} legs")


def _recorded_drives(measured: Mapping[str, Any]) -> _References:
    """Recorded drives with their hand-measured end poses (nothing is driven)."""
    runs: list[PatternRun] = []
    for name, item in measured.items():
        if not isinstance(item, Mapping) or "run" not in item or "end" not in item:
            raise ValueError(f"measured[{name!r}]: needs 'run' (a recorded drive) and 'end' (x_m, y_m, psi_deg)")
        rec = item["run"]
        run = rec if isinstance(rec, PatternRun) else PatternRun.from_dict(rec)
        runs.append(with_measured_end(run, tuple(item["end"])))
    return _References(runs, 0.0, "recorded drives with hand-measured end poses")


def _drive_hand_patterns(plan: _Plan, measured: Callable[[str, PatternRun], EndPose] | None) -> _References:
    """Drive each hand pattern and measure its end pose: by ``measured``, or by the world's true pose if None."""
    runs: list[PatternRun] = []
    travel = 0.0
    patterns = plan.patterns
    for k, name in enumerate(patterns):
        legs = hand_pattern(name, plan.length)
        refs = "truth" if measured is None else "none"
        run, t = drive_pattern(plan.make(plan.cfg, plan.seed + k, False), plan.cfg, name, legs, references=refs,
                               max_travel_m=plan.max_travel_m, duty=plan.duty, dwell_s=plan.dwell_s)
        travel = max(travel, t)
        if measured is None:
            x, y, deg = relative_end_pose(run)
            end: EndPose = (round(x, 3), round(y, 3), round(deg, 1))
        else:
            end = measured(name, run)
        runs.append(with_measured_end(run, end))
        if plan.progress is not None:
            plan.progress(k + 1, len(patterns))
    how = ("hand patterns " + ", ".join(patterns) + (", measured by the world's true pose (simulated tape: "
           "1 mm, 0.1 deg)" if measured is None else ", measured by hand"))
    return _References(runs, travel, how)


def _truth_fit(runs: Sequence[PatternRun]) -> ScaleFit | None:
    """On a simulated world, the same fit on the true poses of the same stops, to show the beacons' share of the
    error (what the references cost, apart from what the drive does); None when a stop has no true pose."""
    if not all(st.truth is not None for r in runs for st in r.stations):
        return None
    return fit_scales([PatternRun(r.name, r.increments, [
        Station(st.index, st.truth[0], st.truth[1], st.truth[2]) for st in r.stations if st.truth is not None],
        True) for r in runs])


def _overrides(fit: ScaleFit) -> dict[str, dict[str, Any]]:
    """``{"odometry": {...}}`` with the estimated scales, each checked against ``[odometry]``'s bounds."""
    overrides: dict[str, dict[str, Any]] = {"odometry": {}}
    for axis in AXES:
        a = fit.axes[axis]
        if a.estimated:
            if not 0.5 <= a.value <= 1.5:
                raise ValueError(f"odometry.{PARAM_OF[axis]} estimated {a.value:.4f}, outside its bounds "
                                 "[0.5, 1.5]: the references do not match the drive (wrong units? a fix frame "
                                 "rotated?)")
            overrides["odometry"][PARAM_OF[axis]] = round(a.value, 6)
    return overrides


def _evidence(plan: _Plan, method: str, hal: str, refs: _References, fit: ScaleFit,
              truth_fit: ScaleFit | None) -> dict[str, Any]:
    """The JSON-able evidence of the calibration."""
    cfg = plan.cfg
    return {
        "method": method, "references": refs.how, "hal": hal,
        "plant": str(cfg.plant.model) if hasattr(cfg, "plant") else None, "seed": plan.seed,
        "max_travel_m": plan.max_travel_m, "max_dead_reckoned_travel_m": refs.travel, "duty": plan.duty,
        "scales": {axis: {"value": fit.axes[axis].value, "std_error": fit.axes[axis].std_error,
                          "excitation": fit.axes[axis].excitation, "estimated": fit.axes[axis].estimated}
                   for axis in AXES},
        "rotation_residual_rms_rad": fit.rotation_residual_rms_rad,
        "translation_residual_rms_m": fit.translation_residual_rms_m,
        "rotation_rows": fit.rotation_rows, "translation_rows": fit.translation_rows, "rows": fit.rows,
        "scales_from_true_poses": None if truth_fit is None else {
            axis: {"value": truth_fit.axes[axis].value, "std_error": truth_fit.axes[axis].std_error} for axis in AXES},
    }


def _summary(method: str, max_travel_m: float, refs: _References, fit: ScaleFit,
             truth_fit: ScaleFit | None) -> list[str]:
    """The calibration in lines for people."""
    summary = [f"odometry calibration ({method}): {refs.how}; largest dead-reckoned distance {refs.travel:.3f} m "
               f"(envelope {max_travel_m:g} m)"]
    for axis in AXES:
        a = fit.axes[axis]
        if a.estimated:
            se = "n/a (no degree of freedom left)" if a.std_error is None else f"{a.std_error:.4f}"
            summary.append(f"  {PARAM_OF[axis]} = {a.value:.4f}  (standard error {se})")
        else:
            summary.append(f"  {PARAM_OF[axis]}: not estimated (the references moved {a.excitation:.3f} "
                           f"{'rad' if axis == 'rotation' else 'm'} in it), kept 1.0")
    if fit.translation_residual_rms_m is not None:
        summary.append(f"  translation residual RMS {fit.translation_residual_rms_m * 1e3:.2f} mm over "
                       f"{fit.translation_rows} rows")
    if fit.rotation_residual_rms_rad is not None:
        summary.append(f"  rotation residual RMS {math.degrees(fit.rotation_residual_rms_rad):.3f} deg over "
                       f"{fit.rotation_rows} rows")
    if truth_fit is not None:
        summary.append("  (simulated world) the same stops' true poses give " + ", ".join(
            f"{PARAM_OF[a]} {truth_fit.axes[a].value:.4f}" for a in AXES))
    return summary


# --- the command line --------------------------------------------------------------------------------------------
def _parse_pose(flag: str, text: str) -> tuple[str, EndPose]:
    """``PATTERN=X_M,Y_M,PSI_DEG`` (``--measured-pose``)."""
    name, eq, rest = text.partition("=")
    parts = rest.split(",")
    if not eq or name not in HAND_PATTERNS or len(parts) != 3:
        raise ValueError(f"{flag} {text!r}: must be PATTERN=X_M,Y_M,PSI_DEG with PATTERN one of "
                         f"{', '.join(HAND_PATTERNS)}")
    try:
        x, y, d = (float(p) for p in parts)
    except ValueError:
        raise ValueError(f"{flag} {text!r}: X_M, Y_M, PSI_DEG must be numbers (metres, metres, degrees)") from None
    return name, (x, y, d)


def _prompt(name: str, run: PatternRun) -> EndPose:
    """Ask at the terminal for the end pose measured after ``name``."""
    while True:
        text = input(f"{name}: measured end pose relative to the start mark, 'X_M Y_M PSI_DEG': ")
        try:
            _, end = _parse_pose("input", f"{name}=" + ",".join(text.split()))
            with_measured_end(run, end)
            return end
        except ValueError as e:
            print(e, file=sys.stderr)


def build_parser() -> argparse.ArgumentParser:
    """The module's flags (:func:`main`)."""
    p = RaisingParser(
        prog="python -m mwomr.tools.commission.odometry",
        description="Calibrate the odometry: estimate [odometry] sideways_scale, forward_scale and rotation_scale "
                    "from beacon fixes or hand-measured end poses, and print them as robot.toml overrides with "
                    "their standard errors and residuals (docs/odometry.md). The robot drives on wheel-speed loops, "
                    f"legs of {LEG_FRACTION:g} x --max-travel-m, and stops at once if it leaves that circle.")
    p.add_argument("--config", type=Path, metavar="FILE.toml", help="TOML file of parameter overrides")
    p.add_argument("--hal", default="loopback", help="backend: loopback (simulated world), can, nifpga")
    p.add_argument("--plant", choices=("ideal", "mujoco"), help="the simulated world (loopback); default "
                                                                "plant.model")
    p.add_argument("--seed", type=int, default=0, help="the simulated world's seed")
    p.add_argument("--method", choices=("beacons", "hand"), default="beacons")
    p.add_argument("--max-travel-m", type=float, default=DEFAULT_MAX_TRAVEL_M,
                   help=f"radius of clear floor around the start [m], {MIN_MAX_TRAVEL_M}..{MAX_MAX_TRAVEL_M}; "
                        f"default {DEFAULT_MAX_TRAVEL_M}")
    p.add_argument("--duty", type=float, default=DEFAULT_DUTY, help=f"the legs' duty, (0, {MAX_DUTY}]")
    p.add_argument("--dwell-s", type=float, default=DEFAULT_DWELL_S, help="each stop's length [s] (beacons)")
    p.add_argument("--reps", type=int, default=DEFAULT_REPS, help="out-and-back repetitions per direction "
                                                                  "(beacons)")
    p.add_argument("--pattern", action="append", choices=HAND_PATTERNS,
                   help="hand: a pattern to drive (repeatable); default all four")
    p.add_argument("--record", type=Path, metavar="FILE.json",
                   help="hand: drive the --pattern(s) and save the recorded drives to FILE.json; measure the end "
                        "poses, then fit with --fit FILE.json --measured-pose ...")
    p.add_argument("--fit", type=Path, metavar="FILE.json", help="hand: fit the drives recorded by --record")
    p.add_argument("--measured-pose", action="append", default=[], metavar="PATTERN=X_M,Y_M,PSI_DEG",
                   help="hand, with --fit: the end pose measured after PATTERN, relative to its start mark (x to "
                        "the right, y ahead, heading counter-clockwise), metres and degrees")
    p.add_argument("--out", type=Path, metavar="FILE.toml", help="write the overrides (robot.toml fragment)")
    p.add_argument("--evidence", type=Path, metavar="FILE.json", help="write the evidence")
    return p


def _check_flags(a: argparse.Namespace) -> None:
    """Each flag against its rule, before the configuration is loaded or the robot moves."""
    from ...hal import BACKENDS

    if a.hal not in BACKENDS:
        raise ValueError(f"--hal {a.hal!r}: unknown backend; known: {', '.join(BACKENDS)}")
    if not (math.isfinite(a.max_travel_m) and MIN_MAX_TRAVEL_M <= a.max_travel_m <= MAX_MAX_TRAVEL_M):
        raise ValueError(f"--max-travel-m {a.max_travel_m:g}: must be in [{MIN_MAX_TRAVEL_M}, {MAX_MAX_TRAVEL_M}] m")
    if not (math.isfinite(a.duty) and 0.0 < a.duty <= MAX_DUTY):
        raise ValueError(f"--duty {a.duty:g}: must be in (0, {MAX_DUTY}]")
    if not (math.isfinite(a.dwell_s) and 1.0 <= a.dwell_s <= 30.0):
        raise ValueError(f"--dwell-s {a.dwell_s:g}: must be in [1, 30] s")
    if not 1 <= a.reps <= 20:
        raise ValueError(f"--reps {a.reps}: must be in 1..20")
    if not 0 <= a.seed <= 2**32 - 1:
        raise ValueError(f"--seed {a.seed}: must be in 0..2^32-1")
    if a.config is not None and not a.config.is_file():
        raise ValueError(f"--config {str(a.config)!r}: not a file")


def main(argv: Sequence[str] | None = None) -> int:
    """The module's command line: one line and exit 2 on bad input; 3 when the drive was stopped."""
    parser = build_parser()
    try:
        a = parser.parse_args(argv)
    except SystemExit as e:  # --help
        return int(e.code or 0)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    try:
        _check_flags(a)
        poses = dict(_parse_pose("--measured-pose", t) for t in a.measured_pose)
        if a.method == "beacons" and (a.record or a.fit or poses or a.pattern):
            raise ValueError("--record, --fit, --measured-pose and --pattern go with --method hand")
        if poses and not a.fit:
            raise ValueError("--measured-pose needs --fit FILE.json (the recorded drives the poses belong to)")
        if a.record and a.fit:
            raise ValueError("--record and --fit: record first, measure, then fit")
        from ..runs.config import load_host_config

        cfg = load_host_config(a.config, a.plant)
        measured: Measured = None
        if a.fit:
            if not a.fit.is_file():
                raise ValueError(f"--fit {str(a.fit)!r}: not a file")
            recorded = json.loads(a.fit.read_text())
            missing = [r["name"] for r in recorded["runs"] if r["name"] not in poses]
            if missing:
                raise ValueError(f"--measured-pose: none given for the recorded pattern(s) {', '.join(missing)}")
            measured = {r["name"]: {"run": r, "end": poses[r["name"]]} for r in recorded["runs"]}
        elif a.method == "hand" and a.hal != "loopback" and not a.record:
            if not sys.stdin.isatty():
                raise ValueError("--method hand on a robot: --record, measure, then --fit with --measured-pose "
                                 "(or run it at a terminal to be asked)")
            measured = _prompt
        patterns = tuple(a.pattern or HAND_PATTERNS)
        if a.record:
            out = []
            for k, name in enumerate(patterns):
                if k and sys.stdin.isatty():
                    input(f"place the robot on its start mark for {name!r} and press Enter ")
                run, _ = drive_pattern(_make_hal(a.hal, cfg, a.seed + k, False), cfg, name,
                                       hand_pattern(name, LEG_FRACTION * a.max_travel_m), references="none",
                                       max_travel_m=a.max_travel_m, duty=a.duty, dwell_s=1.0)
                out.append(run.to_dict())
                print(f"{name}: driven; measure its end pose relative to the start mark")
            a.record.write_text(json.dumps({"runs": out}))
            print(f"wrote {a.record}; fit with --fit {a.record} " +
                  " ".join(f"--measured-pose {n}=X_M,Y_M,PSI_DEG" for n in patterns))
            return 0
        overrides, evidence, summary = calibrate_odometry(
            cfg, hal=a.hal, seed=a.seed, method=a.method, measured=measured, max_travel_m=a.max_travel_m,
            duty=a.duty, dwell_s=a.dwell_s, reps=a.reps, patterns=patterns)
    except (ValueError, ConfigError, KeyError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except OdometryAborted as e:
        print(f"stopped: {e}", file=sys.stderr)
        return 3
    print("\n".join(summary))
    frag = "[odometry]\n" + "".join(f"{k} = {v!r}\n" for k, v in overrides["odometry"].items())
    print(frag, end="")
    if a.out:
        a.out.write_text(f"# python -m mwomr.tools.commission.odometry --method {a.method}\n" + frag)
    if a.evidence:
        a.evidence.write_text(json.dumps(evidence, indent=1))
    return 0


if __name__ == "__main__":  # pragma: no cover - the module's command line
    sys.exit(main())
