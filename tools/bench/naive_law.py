"""The NTSM law written the way research code usually is: numpy matrices built on every call.

It is the benchmark's baseline (``mwomr bench`` times it in the same run as the firmware law and reports the
ratio) and an independent statement of eq. 17-29 that the tests compare the firmware law against.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from ...firmware.config import Config


def naive_ntsm(pose: Sequence[float], wheel_speed: Sequence[float], ref: Sequence[float], cfg: Config) -> np.ndarray:
    """v [N*m] for the NTSM law with the corrected compensation, allocating freely."""
    rob, n = cfg.robot, cfg.ntsm
    r, ab, J0, b0, dbar = rob.r_m, rob.a_m + rob.b_m, rob.J0_Vs2_per_rad, rob.b0_Vs_per_rad, rob.d_bar_V
    p, q = n.p, n.q
    lam = np.diag([n.lambda1, n.lambda2, n.lambda3])
    psi = pose[2] + np.pi / 4
    s2, c2 = np.sqrt(2) * np.sin(psi), np.sqrt(2) * np.cos(psi)
    h = np.array([[-s2, c2, -s2, c2], [c2, s2, c2, s2], [1 / ab, -1 / ab, -1 / ab, 1 / ab]])
    h_inv = 0.25 * np.array([[-s2, c2, ab], [c2, s2, -ab], [-s2, c2, -ab], [c2, s2, ab]])
    th_d = np.asarray(wheel_speed, dtype=float)
    Q = np.asarray(pose, dtype=float)
    Qr, Qr_d, Qr_dd = np.asarray(ref[0:3]), np.asarray(ref[3:6]), np.asarray(ref[6:9])
    Q_d = r / 4 * h @ th_d
    e = Q - Qr
    e[2] = (e[2] + np.pi) % (2 * np.pi) - np.pi
    if e[2] == -np.pi:
        e[2] = np.pi
    e_d = Q_d - Qr_d
    s = e + lam @ (np.sign(e_d) * np.abs(e_d) ** (p / q))
    Minv_ed = (q / (p * np.diag(lam))) * np.sign(e_d) * np.abs(e_d) ** (2 - p / q)
    u_eq = 4 * J0 / r * h_inv @ (Qr_dd - Minv_ed)
    B = np.array([8 * dbar, 8 * dbar, 4 * dbar / ab])
    u_r = -h_inv @ (B * np.sign(s))
    H = J0 / 2 * np.array([[0, 1, 0, 1], [-1, 0, -1, 0], [0, 1, 0, 1], [-1, 0, -1, 0]])
    v: np.ndarray = -Q_d[2] * H @ th_d + b0 * th_d + u_eq + u_r
    return v
