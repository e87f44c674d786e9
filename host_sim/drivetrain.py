"""The drive train of one wheel, shared by both plants: H-bridge, DC motor, gearbox, friction.

What it models
--------------
* **H-bridge** (sign-magnitude PWM from the FPGA, drive-brake switching, synchronous rectification): the average
  terminal voltage is ``V = V_s * (D - delta * sgn(i))`` for ``0 < |D| < 1``, with ``delta = t_dead * f_pwm``.
  During each dead time both switches of the switching leg are off and a body diode carries the current: with the
  current in the commanded direction the terminal sits at the off-state rail (the on-pulse is ``t_dead`` short),
  against it at the on-state rail (``t_dead`` long). At ``D = 0`` and ``|D| = 1`` the bridge does not switch, so
  there is no dead time. ``|D_eff|`` never changes sign (``max(0, |D| - delta)``).
* **The driver's current limit**: the chopper holds ``|i| <= I_lim`` (the switching instant is solved exactly).
* **DC motor**: ``L di/dt = V - R i - k_e w_m``; electromagnetic torque ``k_t i``; Coulomb ``tau_c sgn(w_m)`` and
  viscous ``b_m w_m`` friction at the motor shaft; rotor inertia ``J_m``.
* **Gearbox**: ratio ``N`` (``w_m = N w``), efficiency ``eta`` as a constant factor on every torque the motor
  side passes to the output (so the rotor inertia reflects as ``eta N^2 J_m``, the motor friction as
  ``eta N tau_c`` and ``eta N^2 b_m``; a direction-dependent efficiency is left out), and backlash: a play of
  ``backlash_rad`` at the output, inside which motor and wheel move freely (MuJoCo: a limited tendon; the lumped
  model: two inertias with a plastic impact on engagement).
* **Current mode** (``drivetrain.mode = "current"``) as the alternative: the duty is a current set-point
  ``i* = D * I_lim``, tracked with a first-order loop of ``drivetrain.current_loop_hz`` while the supply can
  deliver the voltage ``R i + k_e w_m``; beyond it the driver is a voltage source at ``+-V_s``.

The motor: Pololu 37D 50:1 12 V gearmotor with 64 CPR encoder (item #4753)
-------------------------------------------------------------------------
Source: Pololu, "37D Metal Gearmotors" datasheet, rev 1.2 (performance summary table), and the product pages of
the 37D family. The class fits a myRIO-sized Mecanum robot: 37 mm, 12 V, 10 W, 21 kg*cm, encoder on the motor.

Taken from the datasheet (12 V row of item 4743/4753):
  no-load speed 200 RPM at the output (10,000 RPM at the motor) and 0.2 A; stall (extrapolated) 210 kg*mm =
  2.06 N*m and 5.5 A; gear ratio 50:1; maximum efficiency at 180 RPM, 22 kg*mm, 0.66 A; encoder 64 counts per
  motor revolution (both edges of both channels), i.e. 3200 counts per wheel revolution.
Derived:
  R = 12 V / 5.5 A = 2.18 Ohm.  k_e = (12 V - R * 0.2 A) / 1047 rad/s = 0.01104 V*s/rad, and k_t = k_e
  (SI units).  eta = 2.06 / (50 * k_t * (5.5 - 0.2)) = 0.70 (the gearbox's loss at stall).  Check at the
  maximum-efficiency point: the model gives 0.73 A and 0.21 N*m at 180 RPM against 0.66 A and 0.22 N*m.
  No-load friction k_t * 0.2 A = 2.2 mN*m at 10,000 RPM, split (an assumption: one point cannot separate them)
  half Coulomb (1.1 mN*m) and half viscous (1.05e-6 N*m*s/rad).
Not in the datasheet, assumed:
  rotor inertia J_m = 3.2e-6 kg*m^2: the figure Ametek Pittman gives for its 9233 series (252 g, k_t = 0.037
  N*m/A), a motor of the same size class; a geometric estimate of a 22 mm x 25 mm iron rotor gives 4e-6.
  Inductance L = 1.1 mH: an electrical time constant L/R = 0.5 ms, usual for iron-core brushed motors of this
  size; L/R is 25 times the 20 kHz PWM period, so the averaged-voltage model holds.
  Backlash 1.5 deg (0.026 rad) at the output: typical play of a multi-stage spur gearbox of this class.
  Dead time 1 us and the current limit 5 A: the Pololu dual MC33926 carrier (two channels per board, so two
  boards for four motors, as the paper's "two motor drivers"; 5 A peak per channel, PWM up to 20 kHz).

Units: what the firmware commands (the decision)
------------------------------------------------
The firmware commands **volts**: the law's ``v`` is the motor's average terminal voltage [V] and the drive maps
it to the duty as ``D = v / V_s``. The alternative, a torque (current) command through a current-mode driver,
was weighed and not chosen:

1. *Eq. 9 holds exactly in volts.* With a voltage-mode bridge and L -> 0, ``i = (V - k_e N w)/R``, and the wheel
   equation ``J w' + b w + tau_load = eta N k_t i`` becomes, multiplied by ``R / (eta N k_t)``::

       J0 w' + b0 w + d = V,   J0 = J R/(eta N k_t),   b0 = b R/(eta N k_t) + N k_e,   d = tau_load R/(eta N k_t)

   where J and b are everything the motor moves, reflected to the wheel (rotor ``eta N^2 J_m``, wheel, chassis
   share; ``eta N^2 b_m`` and the wheel's own damping). The law's structure is unchanged; only J0, b0 and d_bar
   take volt units ([V*s^2/rad], [V*s/rad], [V]). With this motor, ``R/(eta N k_t) = 5.6 V/(N*m)`` and
   ``N k_e = 0.55 V*s/rad``: the back-EMF dominates b0, and the law already compensates b0 * theta_dot.
2. *Nothing is invented between the law and the volts.* ``D = v / V_s`` is the bridge's physics; a torque
   command needs a drive gain ``eta N k_t I_lim`` that nobody measured (the project's former
   ``drive.torque_per_volt_NmV = 10`` was such a number: 120 N*m at full duty, where this motor gives 2 N*m).
3. *It can be identified through the myRIO alone*: duty out, encoder in, a least-squares fit of J0 and b0 in
   volts (tools/runs/identify_fit.py). Torque units would need a current sensor or a trusted k_t.
4. *It is the hardware a myRIO drives*: PWM and a direction line into an H-bridge. A current-mode driver needs a
   current loop in the driver; its torque limit then shrinks with speed, ``|i| <= (V_s - k_e N |w|)/R``, a
   saturation the law cannot see (at 15 rad/s only 1.7 A of the 5 A are left).
5. *Measured in the MuJoCo world* (tools/runs/world_runs.py, identification on the floor, then Case 1 with
   NTSM): in volts eq. 9 fits with R^2 = 0.98 and the law saturates the drive on 0.7 % of the cycles; in current
   mode the fit has R^2 = 0.90 (the speed-dependent voltage limit is outside eq. 9) and NTSM saturates on 100 %.
The paper's sentence that its drivers "convert the control input signals to current signals" does not settle it:
every power stage turns a logic signal into motor current, and its own word for v is "input voltages".
Current mode stays available here for the comparison (``drivetrain.mode = "current"``); there the command is the
output torque ``eta N k_t i`` [N*m] and ``D = v / (eta N k_t I_lim)``.

Integration
-----------
:class:`DriveTrain` integrates the electrical state exactly over a step with the motor speed held (the mechanics
are someone else's: MuJoCo's, or :class:`LumpedDrive`'s). :class:`LumpedDrive` is the ideal wheel with this drive:
the linear system [i, w, theta] is integrated exactly (matrix exponential of the held-input system), with the
nonlinear pieces (current limit, Coulomb stick, backlash engagement) switched at sub-step boundaries. Both are
allocation-free per step after construction.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, MutableSequence, Sequence

import numpy as np

from math import tau as TAU  # 2 pi (the one definition: the standard library's)


@dataclass(frozen=True)
class DriveParams:
    """Drive-train figures of one wheel, in SI units; build with :meth:`from_config`.

    Motor-side quantities (``k_t``, ``k_e``, ``J_m``, ``tau_c_m``, ``b_m``) are at the motor shaft; the
    properties ending in ``_out`` are reflected to the gearbox output (the wheel).
    """

    mode: str  # "voltage" or "current"
    supply_V: float
    dead_time_s: float
    pwm_hz: float
    current_limit_A: float
    current_loop_hz: float
    R_ohm: float
    L_H: float
    k_t: float  # [N*m/A]
    k_e: float  # [V*s/rad]
    J_m: float  # [kg*m^2]
    tau_c_m: float  # [N*m]
    b_m: float  # [N*m*s/rad]
    ratio: float
    efficiency: float
    backlash_rad: float
    encoder_cpr_motor: int

    @classmethod
    def from_config(cls, cfg: Any) -> "DriveParams":
        """Read the ``drivetrain``, ``motor`` and ``gearbox`` sections (and ``drive.pwm_frequency_hz``)."""
        dt, m, g = cfg.drivetrain, cfg.motor, cfg.gearbox
        return cls(
            mode=str(dt.mode),
            supply_V=float(dt.supply_voltage_V),
            dead_time_s=float(dt.dead_time_us) * 1e-6,
            pwm_hz=float(cfg.drive.pwm_frequency_hz),
            current_limit_A=float(dt.current_limit_A),
            current_loop_hz=float(dt.current_loop_hz),
            R_ohm=float(m.resistance_ohm),
            L_H=float(m.inductance_H),
            k_t=float(m.torque_constant_Nm_per_A),
            k_e=float(m.back_emf_constant_Vs_per_rad),
            J_m=float(m.rotor_inertia_kgm2),
            tau_c_m=float(m.coulomb_friction_Nm),
            b_m=float(m.viscous_friction_Nms_per_rad),
            ratio=float(g.ratio),
            efficiency=float(g.efficiency),
            backlash_rad=float(g.backlash_rad),
            encoder_cpr_motor=int(m.encoder_counts_per_motor_rev),
        )

    def replace(self, **changes: Any) -> "DriveParams":
        """A copy with some fields changed (``L_H=0.0``, ``backlash_rad=0.0``, ...)."""
        d = dict(self.__dict__)
        d.update(changes)
        return DriveParams(**d)

    # -- reflected to the output ------------------------------------------------------------------------
    @property
    def K_out(self) -> float:
        """Output torque per ampere, eta * N * k_t [N*m/A]."""
        return self.efficiency * self.ratio * self.k_t

    @property
    def J_rotor_out(self) -> float:
        """Rotor inertia seen at the output, eta * N^2 * J_m [kg*m^2]."""
        return self.efficiency * self.ratio**2 * self.J_m

    @property
    def tau_c_out(self) -> float:
        """Motor Coulomb friction seen at the output, eta * N * tau_c [N*m]."""
        return self.efficiency * self.ratio * self.tau_c_m

    @property
    def b_out(self) -> float:
        """Motor viscous friction seen at the output, eta * N^2 * b_m [N*m*s/rad]."""
        return self.efficiency * self.ratio**2 * self.b_m

    @property
    def emf_out(self) -> float:
        """Back-EMF per output rad/s, N * k_e [V*s/rad]."""
        return self.ratio * self.k_e

    @property
    def dead_duty(self) -> float:
        """Duty lost (or gained) per PWM period to the dead time, t_dead * f_pwm."""
        return self.dead_time_s * self.pwm_hz

    @property
    def counts_per_wheel_rev(self) -> int:
        """Encoder counts per wheel revolution: CPR at the motor shaft times the gear ratio."""
        return int(round(self.encoder_cpr_motor * self.ratio))

    @property
    def full_command(self) -> float:
        """The firmware command at full duty: V_s [V] in voltage mode, eta N k_t I_lim [N*m] in current mode."""
        return self.supply_V if self.mode == "voltage" else self.K_out * self.current_limit_A

    def eq9_equivalent(self, J_load: float, b_load: float) -> tuple[float, float]:
        """Eq. 9's J0 and b0 in the firmware's command units for a load (wheel, chassis share) on the output.

        Parameters
        ----------
        J_load : float
            Inertia on the output besides the rotor [kg*m^2].
        b_load : float
            Viscous friction on the output besides the motor's [N*m*s/rad].

        Returns
        -------
        (J0, b0)
            Voltage mode: [V*s^2/rad], [V*s/rad] (J0 = J R/(eta N k_t), b0 = b R/(eta N k_t) + N k_e, L -> 0).
            Current mode: [kg*m^2], [N*m*s/rad] (J0 = J, b0 = b).
        """
        J = J_load + self.J_rotor_out
        b = b_load + self.b_out
        if self.mode == "voltage":
            k = self.R_ohm / self.K_out
            return J * k, b * k + self.emf_out
        return J, b


def bridge_voltage(duty: float, current: float, supply_V: float, dead_duty: float) -> float:
    """Average terminal voltage of the sign-magnitude, drive-brake H-bridge with dead time [V]."""
    if duty == 0.0:
        return 0.0
    if duty >= 1.0:
        return supply_V
    if duty <= -1.0:
        return -supply_V
    if duty > 0.0:
        # Current in the commanded direction shortens the on-pulse, against it lengthens it.
        m = duty - dead_duty if current > 0.0 else (duty + dead_duty if current < 0.0 else duty)
        if m < 0.0:
            m = 0.0
        elif m > 1.0:
            m = 1.0
        return supply_V * m
    m = -duty - dead_duty if current < 0.0 else (-duty + dead_duty if current > 0.0 else -duty)
    if m < 0.0:
        m = 0.0
    elif m > 1.0:
        m = 1.0
    return -supply_V * m


class DriveTrain:
    """The electrical side of four (or ``n``) drive trains, advanced with the motor speeds held over a step.

    :meth:`advance` writes the mean electromagnetic torque at the gearbox output, ``eta N k_t * mean(i)``, over
    the step. Motor friction and rotor inertia are mechanical: the caller applies them (MuJoCo joint
    ``frictionloss``, ``damping`` and ``armature``, see :attr:`DriveParams.tau_c_out`, ``b_out``,
    ``J_rotor_out``).

    Parameters
    ----------
    params : DriveParams or sequence of DriveParams
        One set of figures for every channel, or one per channel (no two motors alike: host_sim/variation.py).
    n : int
        Number of channels (the length of ``params`` when it is a sequence).
    """

    def __init__(self, params: DriveParams | Sequence[DriveParams], n: int = 4) -> None:
        ps = (params,) * n if isinstance(params, DriveParams) else tuple(params)
        if len(ps) != n:
            raise ValueError(f"DriveTrain: {len(ps)} parameter sets for {n} channels")
        self.ps = ps  # per channel
        self.p = ps[0]
        self.n = n
        self.current_A = [0.0] * n  # [A] at the end of the last step
        self.mean_current_A = [0.0] * n  # [A] mean over the last step
        self.voltage_V = [0.0] * n  # [V] mean bridge voltage over the last step
        self._h = -1.0
        self._a = [0.0] * n
        self._g = [0.0] * n
        self._ac = [0.0] * n
        self._gc = [0.0] * n
        # Per channel, computed once: the hot path reads lists, not the dataclass's derived properties.
        self._K = [q.K_out for q in ps]
        self._emf = [q.emf_out for q in ps]
        self._dead = [q.dead_duty for q in ps]
        self._supply = [q.supply_V for q in ps]
        self._R = [q.R_ohm for q in ps]
        self._lim = [q.current_limit_A for q in ps]
        # The channels :meth:`advance` steps inline: voltage mode with an inductance (the others take _rolled).
        self._fast = [q.mode == "voltage" and q.L_H > 0.0 for q in ps]

    def _prepare(self, h: float) -> None:
        self._h = h
        for k, p in enumerate(self.ps):
            tau_e = p.L_H / p.R_ohm
            if tau_e > 0.0:
                a = math.exp(-h / tau_e)
                self._a[k] = a
                self._g[k] = (1.0 - a) * tau_e / h  # mean of exp(-t/tau) over [0, h]
            else:
                self._a[k], self._g[k] = 0.0, 0.0
            tau_c = 1.0 / (TAU * p.current_loop_hz)
            ac = math.exp(-h / tau_c)
            self._ac[k] = ac
            self._gc[k] = (1.0 - ac) * tau_c / h

    def reset(self) -> None:
        """Zero current everywhere."""
        for i in range(self.n):
            self.current_A[i] = 0.0
            self.mean_current_A[i] = 0.0
            self.voltage_V[i] = 0.0

    def advance(self, duties: Sequence[float], omega_out: Sequence[float], h: float,
                torque_out: MutableSequence[float]) -> None:
        """Advance the currents over ``h`` [s] with the output speeds ``omega_out`` [rad/s] held.

        Parameters
        ----------
        duties : sequence of float
            PWM duties in [-1, 1] (clipped).
        omega_out : sequence of float
            Gearbox output (rotor side) speeds [rad/s].
        h : float
            Step [s].
        torque_out : mutable sequence of float
            Receives the mean electromagnetic torque at the output [N*m].
        """
        if h != self._h:
            self._prepare(h)
        cur, mean_cur, volt = self.current_A, self.mean_current_A, self.voltage_V
        K, emf, dead, supply, R, lims, a, g = (self._K, self._emf, self._dead, self._supply, self._R, self._lim,
                                              self._a, self._g)
        for k in range(self.n):
            d = duties[k]
            d = 1.0 if d > 1.0 else (-1.0 if d < -1.0 else d)
            e = emf[k] * omega_out[k]
            i0 = cur[k]
            if self._fast[k]:
                # Voltage mode with inductance, inside the current limit: _step_voltage's first branch, inline
                # (tests/host_sim/test_drivetrain.py holds this path to the rolled one bit for bit).
                v = bridge_voltage(d, i0, supply[k], dead[k])
                i_inf = (v - e) / R[k]
                i1 = i_inf + (i0 - i_inf) * a[k]
                lim = lims[k]
                if -lim <= i1 <= lim and -lim <= i0 <= lim:
                    im = i_inf + (i0 - i_inf) * g[k]
                else:
                    i1, im = self._step_voltage(k, v, i0, e, h)
            else:
                i1, im, v = self._rolled(k, d, i0, e, h)
            cur[k] = i1
            mean_cur[k] = im
            volt[k] = v
            torque_out[k] = K[k] * im

    def _rolled(self, k: int, d: float, i0: float, e: float, h: float) -> tuple[float, float, float]:
        """Channel k over one step, any mode: (i_end, i_mean, v). The reference the inline path of
        :meth:`advance` must equal."""
        p = self.ps[k]
        if p.mode == "current":
            return self._step_current_mode(k, d * p.current_limit_A, i0, e, h)
        v = bridge_voltage(d, i0, p.supply_V, self._dead[k])
        i1, im = self._step_voltage(k, v, i0, e, h)
        return i1, im, v

    def _step_voltage(self, k: int, v: float, i0: float, e: float, h: float) -> tuple[float, float]:
        """Exact RL step of channel k with the back-EMF held, and the chopper's current limit. Returns
        (i_end, i_mean)."""
        p = self.ps[k]
        lim = p.current_limit_A
        i_inf = (v - e) / p.R_ohm
        if p.L_H <= 0.0:
            i = lim if i_inf > lim else (-lim if i_inf < -lim else i_inf)
            return i, i
        a, g = self._a[k], self._g[k]
        i1 = i_inf + (i0 - i_inf) * a
        im = i_inf + (i0 - i_inf) * g
        if -lim <= i1 <= lim and -lim <= i0 <= lim:
            return i1, im
        # The chopper holds the current at the limit from the instant it is reached.
        s = 1.0 if i1 > lim else -1.0 if i1 < -lim else (1.0 if i0 > 0.0 else -1.0)
        target = s * lim
        if s * i0 >= lim:  # already at (or beyond) the limit: held there while the drive pushes further
            if s * i_inf >= lim:
                return target, target
            # Decaying back inside the limit from the limit itself.
            i1 = i_inf + (target - i_inf) * a
            return i1, i_inf + (target - i_inf) * g
        tau_e = p.L_H / p.R_ohm
        t_hit = tau_e * math.log((i0 - i_inf) / (target - i_inf))  # i(t_hit) = target, 0 < t_hit < h
        area = i_inf * t_hit + (i0 - i_inf) * tau_e * (1.0 - math.exp(-t_hit / tau_e))
        return target, (area + target * (h - t_hit)) / h

    def _step_current_mode(self, k: int, i_set: float, i0: float, e: float, h: float) -> tuple[float, float, float]:
        """Channel k: the driver's current loop while the supply suffices, else the bridge at +-V_s."""
        p = self.ps[k]
        v_need = p.R_ohm * i_set + e
        if -p.supply_V <= v_need <= p.supply_V:
            i1 = i_set + (i0 - i_set) * self._ac[k]
            im = i_set + (i0 - i_set) * self._gc[k]
            return i1, im, p.R_ohm * im + e + p.L_H * (i1 - i0) / h
        v = p.supply_V if v_need > 0.0 else -p.supply_V
        i1, im = self._step_voltage(k, v, i0, e, h)
        return i1, im, v


# ----------------------------------------------------------------------------------------------------------
def expm(M: np.ndarray) -> np.ndarray:
    """Matrix exponential by scaling and squaring with a 20-term Taylor series (small matrices, set-up only)."""
    norm = float(np.max(np.sum(np.abs(M), axis=1))) if M.size else 0.0
    s = max(0, int(math.ceil(math.log2(norm))) + 1) if norm > 0.5 else 0
    A = M / (2.0**s)
    E = np.eye(M.shape[0])
    term = np.eye(M.shape[0])
    for k in range(1, 21):
        term = term @ A / k
        E = E + term
    for _ in range(s):
        E = E @ E
    return E


def held_input_map(A: np.ndarray, B: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact discretisation of x' = A x + B u with u held over h: x(h) = Phi x(0) + Gamma u."""
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n] = A
    M[:n, n:] = B
    E = expm(M * h)
    return E[:n, :n], E[:n, n:]


class LumpedDrive:
    """The ideal wheel with this drive: motor, gearbox and a lumped load inertia per channel, integrated exactly.

    Per channel the state is the current i, and the rotor and wheel angles and speeds (equal while the gearbox is
    engaged). Engaged: ``(J_rotor + J_load) w' = eta N k_t i - (b_out + b_load) w - tau_c sgn(w) - tau_ext``.
    Inside the backlash the rotor (with the motor's friction) and the load (with ``b_load`` and ``tau_ext``) move
    on their own; when the play closes, a plastic impact gives both the momentum-weighted common speed.

    Parameters
    ----------
    params : DriveParams
    J_load : float
        Inertia on each output besides the rotor (wheel, chassis share) [kg*m^2].
    b_load : float
        Viscous friction of the load [N*m*s/rad].
    h : float
        Sub-step [s]; :meth:`step` advances by one sub-step.
    n : int
        Number of channels.
    """

    def __init__(self, params: DriveParams, J_load: float, b_load: float, h: float, n: int = 4) -> None:
        self.p = params
        self.n = n
        self.h = h
        self.J_load = J_load
        self.b_load = b_load
        self.current_A = [0.0] * n
        self.voltage_V = [0.0] * n
        self.omega = [0.0] * n  # load (wheel) speed [rad/s]
        self.theta = [0.0] * n  # load (wheel) angle [rad]
        self.omega_rotor = [0.0] * n  # rotor speed at the output [rad/s]
        self.theta_rotor = [0.0] * n  # rotor angle at the output [rad] (the encoder's shaft, over N)
        self.engaged = [params.backlash_rad <= 0.0] * n
        self.torque = [0.0] * n  # mean electromagnetic torque at the output over the last step [N*m]
        p = params
        self._half_gap = 0.5 * p.backlash_rad
        self._maps: dict[tuple[str, float, float], tuple[list[float], list[float], int]] = {}
        # Sub-system inertias and damping: engaged (rotor + load), rotor alone, load alone.
        self._J_eng = p.J_rotor_out + J_load
        self._b_eng = p.b_out + b_load

    # -- exact maps of the linear pieces ---------------------------------------------------------------
    def _map(self, kind: str, J: float, b: float) -> tuple[list[float], list[float], int]:
        """(Phi, Gamma) flattened, and the state size, for one linear piece.

        kinds: 'rl' state [i, w, th] input [V, tau]; 'r0' (L = 0) state [w, th] input [V, tau];
        'cl' (current held) state [w, th] input [tau]; 'cm' (current loop) state [i, w, th] input [i*, tau].
        """
        key = (kind, J, b)
        hit = self._maps.get(key)
        if hit is not None:
            return hit
        p = self.p
        K, R, L, E = p.K_out, p.R_ohm, p.L_H, p.emf_out
        if kind == "rl":
            A = np.array([[-R / L, -E / L, 0.0], [K / J, -b / J, 0.0], [0.0, 1.0, 0.0]])
            B = np.array([[1.0 / L, 0.0], [0.0, 1.0 / J], [0.0, 0.0]])
        elif kind == "r0":
            A = np.array([[-(b + K * E / R) / J, 0.0], [1.0, 0.0]])
            B = np.array([[K / (R * J), 1.0 / J], [0.0, 0.0]])
        elif kind == "cl":
            A = np.array([[-b / J, 0.0], [1.0, 0.0]])
            B = np.array([[1.0 / J], [0.0]])
        elif kind == "cm":
            wc = TAU * p.current_loop_hz
            A = np.array([[-wc, 0.0, 0.0], [K / J, -b / J, 0.0], [0.0, 1.0, 0.0]])
            B = np.array([[wc, 0.0], [0.0, 1.0 / J], [0.0, 0.0]])
        else:  # pragma: no cover - programming error
            raise ValueError(kind)
        Phi, Gam = held_input_map(A, B, self.h)
        out = (Phi.ravel().tolist(), Gam.ravel().tolist(), A.shape[0])
        self._maps[key] = out
        return out

    def _advance_rotor(self, k: int, duty: float, J: float, b: float, tau_c: float, tau_ext: float) -> None:
        """One sub-step of a drive-connected inertia (J, b) carrying the current; updates rotor state and i."""
        p = self.p
        h = self.h
        w0 = self.omega_rotor[k]
        th0 = self.theta_rotor[k]
        i0 = self.current_A[k]
        # Coulomb friction: opposes motion; at rest it holds whatever it can (stick).
        if w0 > 0.0:
            tc = -tau_c
        elif w0 < 0.0:
            tc = tau_c
        else:
            drive = p.K_out * i0 - tau_ext
            tc = -drive if abs(drive) <= tau_c else (-tau_c if drive > 0.0 else tau_c)
        tau = tc - tau_ext
        lim = p.current_limit_A
        if p.mode == "current":
            i_set = duty * lim
            if abs(p.R_ohm * i_set + p.emf_out * w0) <= p.supply_V:
                Phi, Gam, _ = self._map("cm", J, b)
                x0, x1, x2 = i0, w0, th0
                u0, u1 = i_set, tau
                i1 = Phi[0] * x0 + Phi[1] * x1 + Phi[2] * x2 + Gam[0] * u0 + Gam[1] * u1
                w1 = Phi[3] * x0 + Phi[4] * x1 + Phi[5] * x2 + Gam[2] * u0 + Gam[3] * u1
                th1 = Phi[6] * x0 + Phi[7] * x1 + Phi[8] * x2 + Gam[4] * u0 + Gam[5] * u1
                v = p.R_ohm * 0.5 * (i0 + i1) + p.emf_out * 0.5 * (w0 + w1)
                self._commit(k, i1, 0.5 * (i0 + i1), w0, w1, th1, v)
                return
            v = p.supply_V if p.R_ohm * i_set + p.emf_out * w0 > 0.0 else -p.supply_V
        else:
            v = bridge_voltage(duty, i0, p.supply_V, p.dead_duty)
        if p.L_H > 0.0:
            Phi, Gam, _ = self._map("rl", J, b)
            x0, x1, x2 = i0, w0, th0
            i1 = Phi[0] * x0 + Phi[1] * x1 + Phi[2] * x2 + Gam[0] * v + Gam[1] * tau
            if -lim <= i1 <= lim:
                w1 = Phi[3] * x0 + Phi[4] * x1 + Phi[5] * x2 + Gam[2] * v + Gam[3] * tau
                th1 = Phi[6] * x0 + Phi[7] * x1 + Phi[8] * x2 + Gam[4] * v + Gam[5] * tau
                self._commit(k, i1, 0.5 * (i0 + i1), w0, w1, th1, v)
                return
            i_c = lim if i1 > lim else -lim
        else:
            i_alg = (v - p.emf_out * w0) / p.R_ohm
            if -lim <= i_alg <= lim:
                Phi, Gam, _ = self._map("r0", J, b)
                w1 = Phi[0] * w0 + Phi[1] * th0 + Gam[0] * v + Gam[1] * tau
                th1 = Phi[2] * w0 + Phi[3] * th0 + Gam[2] * v + Gam[3] * tau
                i_end = (v - p.emf_out * w1) / p.R_ohm
                im = (v - p.emf_out * (th1 - th0) / h) / p.R_ohm
                self._commit(k, i_end, im, w0, w1, th1, v)
                return
            i_c = lim if i_alg > lim else -lim
        # The chopper holds the current at the limit for this sub-step.
        Phi, Gam, _ = self._map("cl", J, b)
        u = p.K_out * i_c + tau
        w1 = Phi[0] * w0 + Phi[1] * th0 + Gam[0] * u
        th1 = Phi[2] * w0 + Phi[3] * th0 + Gam[1] * u
        self._commit(k, i_c, i_c, w0, w1, th1, v)

    def _commit(self, k: int, i1: float, im: float, w0: float, w1: float, th1: float, v: float) -> None:
        # A Coulomb-braked speed that crosses zero within the step stops there (it would stick).
        tc_m = self.p.tau_c_out
        if tc_m > 0.0 and w0 != 0.0 and (w0 > 0.0) != (w1 > 0.0):
            w1 = 0.0
        self.current_A[k] = i1
        self.omega_rotor[k] = w1
        self.theta_rotor[k] = th1
        self.voltage_V[k] = v
        self.torque[k] = self.p.K_out * im

    def step(self, duties: Sequence[float], tau_ext: Sequence[float]) -> None:
        """Advance one sub-step ``h`` with the duties and the external load torques [N*m] held."""
        p = self.p
        h = self.h
        for k in range(self.n):
            d = duties[k]
            d = 1.0 if d > 1.0 else (-1.0 if d < -1.0 else d)
            if self.engaged[k]:
                play = self.theta_rotor[k] - self.theta[k]  # closed: stays at its bound while engaged
                self._advance_rotor(k, d, self._J_eng, self._b_eng, p.tau_c_out, tau_ext[k])
                self.omega[k] = self.omega_rotor[k]
                self.theta[k] = self.theta_rotor[k] - play
                if self._half_gap > 0.0:
                    self._maybe_disengage(k, tau_ext[k])
            else:
                self._advance_rotor(k, d, p.J_rotor_out, p.b_out, p.tau_c_out, 0.0)
                # The load coasts on its own: J w' = -b w - tau_ext, exact.
                J, b = self.J_load, self.b_load
                w0 = self.omega[k]
                f = -tau_ext[k]
                if b > 0.0:
                    a = math.exp(-b * h / J)
                    w_inf = f / b
                    w1 = w_inf + (w0 - w_inf) * a
                    dth = w_inf * h + (w0 - w_inf) * J / b * (1.0 - a)
                else:
                    w1 = w0 + f * h / J
                    dth = w0 * h + 0.5 * f * h * h / J
                self.omega[k] = w1
                self.theta[k] += dth
                gap = self.theta_rotor[k] - self.theta[k]
                hg = self._half_gap
                if gap >= hg or gap <= -hg:
                    # Plastic impact: both sides take the momentum-weighted speed; the play is closed.
                    Jr = p.J_rotor_out
                    w = (Jr * self.omega_rotor[k] + J * self.omega[k]) / (Jr + J)
                    self.omega[k] = w
                    self.omega_rotor[k] = w
                    side = hg if gap > 0.0 else -hg
                    self.theta[k] = self.theta_rotor[k] - side
                    self.engaged[k] = True

    def _maybe_disengage(self, k: int, tau_ext: float) -> None:
        """Open the play when the torque through the gears would pull the sides apart."""
        p = self.p
        Jr, Jl = p.J_rotor_out, self.J_load
        w = self.omega[k]
        # Torques on each side alone; the gear torque that makes them accelerate together:
        f_r = self.torque[k] - p.b_out * w - (p.tau_c_out if w > 0.0 else -p.tau_c_out if w < 0.0 else 0.0)
        f_l = -self.b_load * w - tau_ext
        gear = (Jl * f_r - Jr * f_l) / (Jr + Jl)  # torque the rotor passes to the load
        gap = self.theta_rotor[k] - self.theta[k]
        # Engaged on the + side (rotor ahead) transmits gear >= 0; on the - side gear <= 0.
        if (gap > 0.0 and gear < 0.0) or (gap < 0.0 and gear > 0.0):
            self.engaged[k] = False
