"""The robot plant for N robots at once: ``host_sim.plant.Plant`` and the loopback HAL's PWM, as arrays over robots.

Every operation is the scalar plant's, in its order: true J, b per wheel (seeded spread), the exact solution of
``J w' = f - b w`` over each of ``plant.substeps`` sub-steps as an affine map, the no-slip projection, and the body
integrated with the midpoint rule. :func:`pwm_seen` is ``LoopbackHal._write`` + ``FpgaPersonality.duty_seen``.
"""

from __future__ import annotations

import math

import numpy as np

from ...firmware.config import Config
from .laws import Transcendentals, clip
from .params import RobotParams
from .streams import DisturbanceStreams


class PlantConstants:
    """The plant's constants for a group of robots, formed in Python in the scalar code's order.

    Parameters
    ----------
    cfg : Config
        The shared configuration (``robot``, ``plant``, ``drive``, ``encoder``).
    robots : RobotParams
        Per-robot mismatch and drive gain.
    streams : DisturbanceStreams
        The per-seed wheel spread draws.
    stream_of : ndarray
        Each robot's stream.
    """

    def __init__(self, cfg: Config, robots: RobotParams, streams: DisturbanceStreams, stream_of: np.ndarray) -> None:
        rob, pl = cfg.robot, cfg.plant
        if not pl.wheels_on_ground:
            raise ValueError("plant.wheels_on_ground = false: the batch simulator models robots on the ground only")
        n = len(robots)
        self.T = float(cfg.loop.period_s)
        self.substeps = int(pl.substeps)
        self.h = self.T / self.substeps
        self.r = float(rob.r_m)
        self.ab = float(rob.a_m + rob.b_m)
        self.delay = int(pl.actuation_delay_cycles)
        if self.delay > 1:
            raise ValueError(f"plant.actuation_delay_cycles = {self.delay}: the batch simulator models a delay of "
                             "0 or 1 control period only (the scalar plants take up to 20)")
        h = self.h
        # The exact sub-step solution of J w' = f - b w as the plant writes it, an affine map per wheel:
        # w(h) = a w0 + g f, its integral c w0 + e f (Plant.__init__; the frictionless limits for b = 0).
        J = np.empty((4, n))
        b = np.empty((4, n))
        coef = np.empty((4, 4, n))  # a, g, c, e
        J0, b0 = rob.J0_Vs2_per_rad, rob.b0_Vs_per_rad
        for i in range(n):
            s = int(stream_of[i])
            Js, bs = J0 * float(robots.inertia_scale[i]), b0 * float(robots.friction_scale[i])
            for w in range(4):
                Jw = Js * (1.0 + streams.u_J[s][w])
                bw = bs * (1.0 + streams.u_b[s][w])
                J[w, i], b[w, i] = Jw, bw
                if bw > 0.0:
                    aw = math.exp(-bw * h / Jw)
                    cw = Jw / bw * (1.0 - aw)
                    coef[:, w, i] = (aw, (1.0 - aw) / bw, cw, (h - cw) / bw)
                else:
                    coef[:, w, i] = (1.0, h / Jw, h, 0.5 * h * h / Jw)
        self.J, self.b = J, b
        self.a, self.g, self.c, self.e = coef[0], coef[1], coef[2], coef[3]
        # The no-slip projection of host_sim/plant.py: p_i = (1/J_i) / sum_j(1/J_j), summed in its order.
        inv_J = 1.0 / J
        denom = ((inv_J[0] + inv_J[1]) + inv_J[2]) + inv_J[3]
        self.p = inv_J / denom  # (4, n)
        self.full = np.array([float(cfg.drive.supply_voltage_V * g)  # true volts at full duty, as Plant
                              for g in robots.drive_gain_scale.tolist()])
        # The plant's and the dead reckoning's constants, formed in Python in their code's order.
        self.k3 = 0.25 * self.r / self.ab
        self.hh = 0.5 * h
        self.hr4 = h * 0.25 * self.r

    def take(self, idx: np.ndarray) -> "PlantConstants":
        """The constants of the robots ``idx`` (copies), for stepping a few robots on their own."""
        sub = object.__new__(PlantConstants)
        sub.__dict__.update(self.__dict__)
        for name in ("J", "b", "a", "g", "c", "e", "p"):
            setattr(sub, name, getattr(self, name)[:, idx])
        sub.full = self.full[idx]
        return sub


class PlantState:
    """The plants' state: wheel angles and speeds, true pose, the actuation-delay register, and scratch."""

    def __init__(self, start_pose: np.ndarray, substeps: int) -> None:
        n = start_pose.shape[0]
        S = substeps
        self.theta = np.zeros((4, n))
        self.omega = np.zeros((4, n))
        self.xy = start_pose[:, :2].T.copy()  # (2, n) true position [m]
        self.psi = start_pose[:, 2].copy()  # (n,) true heading [rad]
        self.held = np.zeros((4, n))  # the actuation-delay register
        self.hist = np.empty((S + 1, 4, n))  # wheel speeds at the sub-step boundaries
        self.tbuf = np.empty((S + 1, 4, n))  # theta, then its sub-step increments
        self.mid = np.empty((S, 4, n))  # sub-step midpoint wheel speeds
        self.P = np.empty((S + 1, n))  # heading at the sub-step boundaries
        self.xybuf = np.empty((S + 1, 2, n))  # position, then its sub-step increments

    def take(self, idx: np.ndarray) -> "PlantState":
        """The state of the robots ``idx`` (copies, with scratch of their own)."""
        S = self.P.shape[0] - 1
        pose = np.empty((len(idx), 3))
        sub = PlantState(pose, S)
        sub.theta, sub.omega = self.theta[:, idx], self.omega[:, idx]
        sub.xy, sub.psi, sub.held = self.xy[:, idx], self.psi[idx], self.held[:, idx]
        return sub

    def put(self, idx: np.ndarray, sub: "PlantState") -> None:
        """Write the state of ``sub`` back to the robots ``idx``."""
        self.theta[:, idx] = sub.theta
        self.omega[:, idx] = sub.omega
        self.xy[:, idx] = sub.xy
        self.psi[idx] = sub.psi
        self.held[:, idx] = sub.held


def plant_step(m: PlantConstants, s: PlantState, seen: np.ndarray, dist: np.ndarray, ops: Transcendentals) -> None:
    """``Plant.step`` for every robot of ``s``: one period with the duties ``seen`` (in [-1, 1]) and the disturbance
    ``dist`` [N*m], both (4, n). The plant clips the duty it is given to [-1, 1]; a duty seen is in range already."""
    S = m.substeps
    if m.delay:
        applied = s.held * m.full
        s.held = seen
    else:
        applied = seen * m.full
    force = applied - dist
    gf = m.g * force
    ef = m.e * force
    a_w, c_w, p_w = m.a, m.c, m.p
    hist = s.hist
    hist[0] = s.omega
    for j in range(S):
        hj = hist[j + 1]
        np.multiply(a_w, hist[j], out=hj)
        hj += gf
        # No slip: remove the null-space part n = [1, 1, -1, -1] (as the scalar plant does).
        q = ((hj[0] + hj[1]) - hj[2]) - hj[3]
        hj[0] -= p_w[0] * q
        hj[1] -= p_w[1] * q
        hj[2] += p_w[2] * q
        hj[3] += p_w[3] * q
    # theta += c w_j + e f, sub-step by sub-step: a sum along axis 0 adds the rows in order.
    tbuf = s.tbuf
    tbuf[0] = s.theta
    np.multiply(c_w, hist[:-1], out=tbuf[1:])
    tbuf[1:] += ef
    inc = tbuf[1:]
    q = ((inc[:, 0] + inc[:, 1]) - inc[:, 2]) - inc[:, 3]  # (S, n)
    inc[:, 0] -= p_w[0] * q
    inc[:, 1] -= p_w[1] * q
    inc[:, 2] += p_w[2] * q
    inc[:, 3] += p_w[3] * q
    s.theta = tbuf.sum(axis=0)
    s.omega = hist[S].copy()
    mid = s.mid
    np.add(hist[:-1], hist[1:], out=mid)
    mid *= 0.5
    m0, m1, m2, m3 = mid[:, 0], mid[:, 1], mid[:, 2], mid[:, 3]
    psi_dot = m.k3 * (((m0 - m1) - m2) + m3)  # (S, n)
    hpd = m.h * psi_dot
    P = s.P
    P[0] = s.psi
    for j in range(S):
        np.add(P[j], hpd[j], out=P[j + 1])
    psi_mid = P[:-1] + m.hh * psi_dot
    sp = ops.sin(psi_mid)
    cp = ops.cos(psi_mid)
    A = sp + cp
    C = cp - sp
    m13 = m1 + m3
    m02 = m0 + m2
    xybuf = s.xybuf
    xybuf[0] = s.xy
    np.multiply(m.hr4, C * m13 - A * m02, out=xybuf[1:, 0])
    np.multiply(m.hr4, C * m02 + A * m13, out=xybuf[1:, 1])
    s.xy = xybuf.sum(axis=0)
    s.psi = P[S].copy()


def pwm_seen(duties: np.ndarray, pwm_period: float) -> np.ndarray:
    """The duty each motor sees: ``LoopbackHal._write`` + ``FpgaPersonality.duty_seen``.

    ``Hal.write`` clips to [-1, 1] (a scaled duty can be 1 + 1 ulp); the PWM compare CMP = int(|d| (MAX+1) + 0.5)
    is then at most MAX + 1, so duty_seen's cap at 1 never acts and is left out; the sign comes from the
    direction bit.
    """
    dh = clip(duties, -1.0, 1.0)
    neg = dh < 0.0
    q = np.floor(np.abs(dh) * pwm_period + 0.5) / pwm_period
    seen: np.ndarray = np.where(neg, -q, q)
    return seen


def plant_times(periods: int, period_s: float) -> np.ndarray:
    """The midpoint time of each plant period [s], with the period added one at a time as ``Plant.t`` is."""
    t_mid = np.empty(periods)
    tp = 0.0
    half = 0.5 * period_s
    for k in range(periods):
        t_mid[k] = tp + half
        tp += period_s
    return t_mid


__all__ = ["PlantConstants", "PlantState", "plant_step", "pwm_seen", "plant_times"]
