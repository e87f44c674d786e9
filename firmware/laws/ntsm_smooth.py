"""A chattering-free NTSM: the paper's surface and equivalent control, with a boundary layer whose width follows
the discrete-time gain of the sliding dynamics, and damping of the wheels' null-space mode.

Equations (per axis i = x, y, psi; everything not defined here is as in :mod:`.ntsm`)
------------------------------------------------------------------------------------
::

    s_i    = e_i + lambda_i sig(e_dot_i)^(p/q)                                  (eq. 19, unchanged)
    M_i    = lambda_i (p/q) max(|e_dot_i|, sigma_i)^(p/q - 1)                   (eq. 22, floored at the noise)
    phi_i  = M_i max(r B_i T / (4 J0 rho),                                      (layer width [m or rad]:
                     sigma_i kappa_i B_i / (c min(kappa_i B_i, V_s)))           the rate rule, the noise rule)
    u      = 4 J0/r h^-1 [Q_r_ddot - M^-1 e_dot] - h^-1 diag(B) sat(s / phi)    (eq. 24, 27 with sign -> sat)
             - k_n n (n^T theta_dot) / 4,       n = [1, 1, -1, -1]              (null-space damping)
    v      = -psi_dot H theta_dot + b0 theta_dot + u                           (eq. 29, corrected per NOTES 1)

sat(x) = min(1, max(-1, x)). sigma_i, rho, c (``noise_share``) and k_n are ``ntsm_smooth.*`` parameters; T is
``loop.period_s``, V_s ``drive.supply_voltage_V``; kappa_i is axis i's largest share on one wheel in h^-1 (eq. 25):
sqrt(2)/4 for x and y, (a+b)/4 for psi.

Why this design
---------------
**The layer's width.** Inside the layer, with the nominal model and d = 0, the sliding variable obeys
s_dot_i = e_dot_i + M_i e_ddot_i = -gamma_i s_i with gamma_i = r B_i M_i / (4 J0 phi_i) (substitute eq. 16 into
eq. 21). A loop sampled at T is stable only for gamma_i T < 2 and stops ringing for gamma_i T <= 1. M_i grows as
|e_dot|^(p/q - 1), so a fixed width that is safe near the surface at steady state (|e_dot| ~ mm/s) is about 20
times too narrow while the robot closes Case 2's 0.1 m offset (|e_dot| ~ 0.2 m/s). Measured with a fixed
phi = 2 mm (NOTES' "small simulation"; Case 2, seed 0): total variation (TV) 958 /s during its first second against
19 /s afterwards. Choosing phi_i so that gamma_i T = rho holds the discrete s-dynamics at one decay rate
everywhere; that is the formula above. At e_dot -> 0, M_i -> 0 and the layer would close to nothing, so M_i is
evaluated at no less than sigma_i, the RMS error of the e_dot estimate: below it the sign of e_dot is noise.

**The noise rule** (since the firmware reads B in volts). Inside the layer an e_dot estimation error of sigma_i
moves s_i by M_i sigma_i and a wheel's command by kappa_i B_i M_i sigma_i / phi_i. NTSM's switching moves that
wheel by kappa_i B_i, or by the supply V_s where that is less (the duty saturates). With the paper's B = 200 V
the rate rule alone gave a layer so thin that the noise drove the command from rail to rail through it: TV
0.44-0.53 x NTSM's on the ideal plant (issue 21). The noise rule keeps the layer at least wide enough that the
noise moves a wheel by c of what NTSM's switching moves it; the wider of the two rules is used. c trades the
TV ratio (about proportional to c) against the steady error (about proportional to 1/c); measured on the ideal
plant with the paper's gains (``smooth_study check --seeds 2 --laws ntsm,ntsm-smooth`` with
``[ntsm_smooth] noise_share`` set, worst seed, Case 1 / Case 2): c = 0.2: TV 0.231 / 0.190, error 1.18 / 1.22;
c = 0.15: TV 0.183 / 0.135, error 1.61 / 1.52 (dead-reckoned). The dead-reckoned error is not what the
promise is judged on: both laws hold their own estimate to a few um there, under one encoder count of wheel rim
(77 um), and its ratio is the quantisation's, 0.8-2.4 from seed to seed; the true error's is what counts.
c = 0.12 is the default, from the faithful world: with beacons (``localization.mode = "ekf"``, so that the true
error is the law's and not the dead reckoning's heading drift) and the commissioned gains, c = 0.15 gave a Case 2
TV ratio of 0.206 on one seed of 100-119 (0.13: 0.188; 0.12: 0.179). Measured on seeds 100-119, worst seed,
Case 1 / Case 2 (``smooth_study check --seeds 20 --first-seed 100 --laws ntsm,ntsm-smooth``; for the faithful
world with ``--plant mujoco --config F``, F a commissioned robot.toml with ``[localization] mode = "ekf"`` added):
ideal plant, paper's gains: TV 0.146 / 0.125, true error 1.141 / 0.967;
faithful world, commissioned gains, beacons: TV 0.138 / 0.179, true error 1.094 / 1.068.
With dead reckoning alone the faithful world's Case 2 true error is the heading drift, which no law sets: NTSM
against itself with B x 0.95 breaks 1.5 x on some seeds just as this law does (docs/commissioning.md).

**sigma_i, measured** (``python -m mwomr.tools.studies.smooth_study noise --seeds 3``): the closed-loop RMS of
(estimated - true) e_dot above 20 Hz (a 50 ms moving mean removed: the encoder quantisation the observer lets
through), over the last half of both cases, seeds 0-2, default 4096-count encoder and 40 Hz observer:
1.7e-3 m/s (x, y) and 4.9e-3 rad/s (psi) with this law, 3.0e-3 and 6.2e-3 under the switching NTSM. The
defaults are 2e-3 m/s and 5e-3 rad/s, giving phi_min = 1.0 mm and 2.7 mrad at rho = 1.

**rho = 1, measured** on the scalar closed loop (``python -m mwomr.tools.studies.smooth_study candidates --seeds 3``:
both cases, seeds 0-2, default plant; position = steady-state RMS of the dead-reckoned position error, true =
the plant's; TV = control total variation). Switching NTSM: 0.123 / 0.146 mm (Case 1 / Case 2), TV 968 / 1058.

=============  =================  ===========  =========================================================
rho            position [mm]      TV [1/s]     note
=============  =================  ===========  =========================================================
0.5            0.061 / 0.062      14.4 / 14.5
1.0 (chosen)   0.031 / 0.030      31 / 32      true position 0.074 / 0.077 mm
1.25           0.025 / 0.024      41 / 43
=============  =================  ===========  =========================================================

The boundary layer trades its steady error (proportional to phi times the disturbance over B) against TV. At the
plant's full disturbance bound (``--set plant.disturbance_fraction=1.0``, seeds 0-1) rho = 1 kept the error at
NTSM's (0.157 / 0.155 against 0.142 / 0.154 mm) while rho = 0.5 more than doubled it (0.37 mm); rho = 1 keeps a
factor 2 of gain margin to the discrete limit gamma T = 2 (a fixed phi = 0.6 mm, gamma T ~ 1.6 at steady state,
rings: TV 821 / 895).

**Alternatives measured and not taken** (same command and runs; position [mm], TV [1/s], Case 1 / Case 2):

* a fixed layer, phi = 2 mm: 0.055 / 0.055 mm, TV 21 / 86 (the reaching-phase ringing above);
  phi = 0.8 mm: 0.022 mm, TV 84 / 146; phi = 4 mm: 0.110 mm, TV 11 / 62; phi = 0.6 mm: rings.
* a power-rate layer sign(s) min(1, |s/phi|^0.5), phi = 4 mm: 0.011 mm, TV 103 / 154 (infinite slope at s = 0).
* super-twisting on the NTSM surface (normalised by phi = 4 mm, k1 = 0.5, k2 = 5 1/s): 0.007 mm, TV 35 / 56;
  a boundary layer with a conditional integrator (phi = 4 mm, k2 = 40 1/s): 0.019 mm, TV 10.5 / 61. Both track
  better under large disturbances, but both carry an integrator from cycle to cycle, which a pure
  ``law(pose, wheel_speed, ref, gains, out)`` cannot hold (``smooth_study`` runs them as law objects with a state
  slot, ``firmware.laws.StatefulLaw``). Their transient TV (61 / 56 in Case 2 against 32 here) is also the fixed
  layer's reaching-phase ringing.

The promise, TV <= 0.2 x NTSM's at <= 1.5 x its steady error (issue 8, restated in issue 21 once B was in volts;
``python -m mwomr.tools.studies.smooth_study check --seeds 20 --laws ntsm,ntsm-smooth``, the true error judged,
the dead-reckoned beside). Before the noise rule the TV ratio was 0.032 / 0.034 (Case 1 / Case 2) when B was
not in volts, and 0.44-0.53 after. With it, c = 0.15, measured 2026-12-22:

* ideal plant, the paper's gains, seeds 0-19: TV ratio at most 0.183 / 0.149 on the worst seed (0.162 / 0.136 of
  the means); true-error ratio at most 1.110 / 0.985; dead-reckoned error ratio at most 2.16 / 2.03 (1.69 / 1.62
  of the means: 0.012 against 0.007 mm, under one encoder count). Every run STOPPED.
* MuJoCo world, a commissioned robot.toml (``--config robot.toml --plant mujoco``), world seeds 100-119 (the
  commissioning saw seed 0), measured 2026-12-22: TV ratio at most 0.125 / 0.123 (0.89 before, as issue 21 quotes
  it). True-error ratio in Case 1 at most 1.061. In Case 2 it runs from 0.34 to 2.43 from seed to seed, median
  0.99 (bootstrap 95 % interval 0.66-1.56), of the means 0.85 (9.99 against 11.80 mm): the true error there is
  the dead reckoning's heading drift (the commissioned rotation scale against the yaw the wheels over-count,
  0.50-0.97 % from seed to seed and law to law), and NTSM against itself with B x 0.95 scatters the same way
  (``check --null-scale 0.95``; docs/commissioning.md, "ntsm-smooth's promise in the faithful world"), so the
  promise holds there on TV and on Case 1, and Case 2's per-seed true error does not judge the law. Both laws
  hold their own estimate to 0.16 / 0.21 mm (Case 2 means); that dead-reckoned ratio is 2.0-2.4 in Case 1 (0.21 against
  0.09 mm: the layer is about 20 times the rate rule's there), 0.85-2.25 in Case 2.

**Null-space damping.** Four wheels drive three body coordinates: theta_dot along n = [1, 1, -1, -1] moves
nothing (h n = 0), and h^-1 never commands that direction, but the compensation b0 theta_dot does: where that
mode is free and the true friction b is below b0, J theta_ddot_n = (b0 - b) theta_dot_n - d_n is slightly
unstable and the disturbance excites it. On the ground it is not free: the rollers cannot slip that way, and the
ideal plant (host_sim/plant.py) enforces that no-slip constraint, projecting n out of the wheel speeds every
sub-step. The runaway this term was designed against (the null-space wheel speed at 125 rad/s by t = 14 s under
NTSM and CSM, and wheel-speed faults on 2.8 % of a 1000-draw Case 2 sweep) came from an earlier plant that left
the mode free, and went with the constraint. Measured since (scalar closed loop, Case 2, seeds 0-1, the default
plant and plant.inertia_scale = 0.6, k_n = 0 and 1): every run ends STOPPED, the true null-space residual stays
below 1e-15 rad/s, the estimated one below 0.14 rad/s (encoder quantisation), and position RMS and TV agree to
1 %. The term stays for where the mode is free: the lifted robot (plant.wheels_on_ground = false, the
pre-flight check) and a world whose rollers slip (host_sim/physics). -k_n n n^T theta_dot / 4 damps that mode
alone: h n = 0, so the body's dynamics, s and the Lyapunov argument are those without it. With k_n = 1 V*s/rad
the mode's time constant is about J0/k_n = 0.1 s.

Properties (tests/firmware/test_ntsm_smooth.py)
--------------------------------------
* Outside the layer (|s_i| >= phi_i) this is NTSM: sat = sign, and h v equals NTSM's h v (equal v with k_n = 0).
* There, the paper's argument holds unchanged: s_i s_dot_i < 0 for every |d_j| < d_bar (eq. 35-41).
* Inside the layer, s_i s_dot_i < 0 wherever |s_i| > phi_i |(h d)_i| / B_i: s stays within that fraction of phi.
* v is continuous in s and in e_dot: no jump across s = 0. phi_i >= its noise floor > 0, so s/phi is finite.
"""

from __future__ import annotations

from math import sqrt
from typing import MutableSequence, Sequence

from ..config import Config
from .common import mix_and_compensate
from .gains import NtsmGains
from .ntsm import ntsm_core


class NtsmSmoothGains(NtsmGains):
    """NTSM's constants plus the layer's: phi_i = cphi_i * max(|e_dot_i|, sigma_i)^(p/q - 1), and k_n / 4.

    cphi_i folds r B_i T / (4 J0 rho) and lambda_i p/q into one number, so that the law does no arithmetic on
    parameters.
    """

    __slots__ = ("rho", "sig1", "sig2", "sig3", "pq_minus_1", "cphi1", "cphi2", "cphi3", "kn4", "noise_share")

    def __init__(self, cfg: Config) -> None:
        super().__init__(cfg)
        sm = cfg.ntsm_smooth
        rob = cfg.robot
        self.rho = sm.rate_per_period
        self.sig1 = sm.edot_noise_xy_mps
        self.sig2 = sm.edot_noise_xy_mps
        self.sig3 = sm.edot_noise_psi_rad_s
        self.pq_minus_1 = self.pq - 1.0
        self.noise_share = float(sm.noise_share)
        # phi_i = lambda_i p/q max(|e_dot_i|, sigma_i)^(p/q-1) * max(the rate rule, the noise rule) (module
        # docstring): gamma_i T <= rho, and sigma_i moves a wheel's command by at most noise_share of NTSM's
        # switching there, min(kappa_i B_i, V_s). kappa_i is axis i's largest share on one wheel (h^-1, eq. 25:
        # sqrt(2)/4 for x and y, (a+b)/4 for psi).
        rate = rob.r_m * float(cfg.loop.period_s) / (4.0 * rob.J0_Vs2_per_rad * self.rho)
        v_s = float(cfg.drive.supply_voltage_V)
        kappa_xy, kappa_psi = 0.25 * sqrt(2.0), 0.25 * self.ab
        self.cphi1 = self.lam1 * self.pq * max(rate * self.B1, _noise_width(self.sig1, kappa_xy * self.B1, v_s,
                                                                             self.noise_share))
        self.cphi2 = self.lam2 * self.pq * max(rate * self.B2, _noise_width(self.sig2, kappa_xy * self.B2, v_s,
                                                                             self.noise_share))
        self.cphi3 = self.lam3 * self.pq * max(rate * self.B3, _noise_width(self.sig3, kappa_psi * self.B3, v_s,
                                                                             self.noise_share))
        self.kn4 = 0.25 * float(sm.null_damping_Vs_per_rad)

    def layer_widths(self, e_dot: Sequence[float]) -> tuple[float, float, float]:
        """phi_i [m, m, rad] for an e_dot [m/s, m/s, rad/s]; what the law uses (for tests and plots)."""
        m = self.pq_minus_1
        out = []
        for x, sig, c in zip(e_dot, (self.sig1, self.sig2, self.sig3), (self.cphi1, self.cphi2, self.cphi3)):
            a = abs(x)
            out.append(c * (a if a > sig else sig) ** m)
        return out[0], out[1], out[2]


def _noise_width(sigma: float, wheel_switching_V: float, supply_V: float, share: float) -> float:
    """phi / M [m/s or rad/s] at which an e_dot noise of ``sigma`` moves a wheel's command by ``share`` of NTSM's
    switching there: B kappa M sigma / phi = share * min(kappa B, V_s) (module docstring)."""
    delivered = min(wheel_switching_V, supply_V)
    if not delivered > 0.0:
        return 0.0
    return sigma * wheel_switching_V / (share * delivered)


def ntsm_smooth_law(
    pose: Sequence[float],
    wheel_speed: Sequence[float],
    ref: Sequence[float],
    g: NtsmSmoothGains,
    out: MutableSequence[float],
) -> None:
    """Evaluate the smooth NTSM law: the arguments (``g`` an :class:`NtsmSmoothGains`) and the output layout are
    :func:`~mwomr.firmware.laws.ntsm.ntsm_law`'s, documented there once."""
    s1, s2, s3, a1, a2, a3 = ntsm_core(pose, wheel_speed, ref, g, out)
    ad1, ad2, ad3 = abs(out[10]), abs(out[11]), abs(out[12])

    # Layer widths. `a if a > sig else sig` rather than max(): a NaN e_dot then gives the finite floor, and the
    # NaN reaches v through a_i anyway for the saturation's non-finite check.
    m = g.pq_minus_1
    y1 = s1 / (g.cphi1 * (ad1 if ad1 > g.sig1 else g.sig1) ** m)
    y2 = s2 / (g.cphi2 * (ad2 if ad2 > g.sig2 else g.sig2) ** m)
    y3 = s3 / (g.cphi3 * (ad3 if ad3 > g.sig3 else g.sig3) ** m)
    if y1 > 1.0: y1 = 1.0  # noqa: E701
    elif y1 < -1.0: y1 = -1.0  # noqa: E701
    if y2 > 1.0: y2 = 1.0  # noqa: E701
    elif y2 < -1.0: y2 = -1.0  # noqa: E701
    if y3 > 1.0: y3 = 1.0  # noqa: E701
    elif y3 < -1.0: y3 = -1.0  # noqa: E701
    a1 -= g.B1 * y1
    a2 -= g.B2 * y2
    a3 -= g.B3 * y3

    mix_and_compensate(a1, a2, a3, g, out)
    # Null-space damping along n = [1, 1, -1, -1] (h n = 0): uses the wheel speeds held to the input domain.
    wn = g.kn4 * (((out[13] + out[14]) - out[15]) - out[16])
    out[0] -= wn
    out[1] -= wn
    out[2] += wn
    out[3] += wn
    out[4] = s1; out[5] = s2; out[6] = s3  # noqa: E702
