"""The MuJoCo plant: the robot as a rigid body on Mecanum rollers, driven through the shared drive train.

It implements the plant interface of WORLD_INTERFACE.md (``period_s``, ``pose``, ``omega``, ``step(duties)``,
``encoder_counts(out)``, built as ``MujocoPlant(cfg, seed, start_pose)``) and offers ``torque``, ``current_A``,
``slip`` (and ``ground_speed``, ``voltage_V``) for the metrics.

Each MuJoCo step the drive train (host_sim/drivetrain.py) advances the motor currents with the rotor speeds of
the step's start held (the electrical time constant, 0.5 ms, is far below every mechanical one: the rotor
alone has J R/(k_t k_e) = 50 ms) and its mean torque is applied to the rotor joint; MuJoCo integrates everything
mechanical: rotor inertia, motor friction (joint ``frictionloss``, ``damping``), the backlash (a limited tendon),
the wheels, the passive rollers, the roller-floor contacts with friction, and the chassis as a free body.

Where the robot has its sensors
-------------------------------
* **Encoders** sit on the motor shafts (the Pololu 37D's Hall encoder, 64 counts per motor revolution): the count
  is ``floor(theta_rotor * N * 64 / 2 pi)``, i.e. 3200 counts per wheel revolution, and the backlash lies
  between the encoder and the wheel. The firmware's ``encoder.counts_per_rev`` must be set to
  ``motor.encoder_counts_per_motor_rev * gearbox.ratio`` for this world.
* ``omega`` is the true wheel (not rotor) speed.

``slip`` [m/s]
-------------
For wheel i at ``p_i`` with roller hand ``s_i``, the ground's motion at the wheel, expressed as the wheel speed
that would roll it without slip, is ``ground_speed_i = v_y + s_i v_x`` (the chassis velocity at ``p_i`` in the
chassis frame; eq. 2's row for that wheel). ``slip_i = r * omega_i - ground_speed_i``: positive when the wheel's
surface runs ahead of the ground (driving), negative when it lags (braking). Lifted, the ground speed is 0.

Disturbance
-----------
Where it makes physical sense: a bounded horizontal force and yaw torque on the chassis (cable drag, an uneven
floor), ``|F_x|, |F_y| <= physics.disturbance_force_N`` and ``|M_z| <= physics.disturbance_torque_Nm``, each a
sinusoid (share ``plant.disturbance_smooth_share`` at ``plant.disturbance_smooth_hz``, random phase) plus
filtered noise (``plant.disturbance_noise_hz``), all from ``random.Random(seed)``. None when lifted.

The robot of a seed
-------------------
Each seed draws its robot within the ``[variation]`` tolerances (host_sim/variation.py): chassis mass and yaw
inertia, per wheel the floor friction and the rollers' bearing friction, per motor k_t = k_e and the winding
resistance, per gearbox the efficiency and the backlash. ``drawn`` (and ``metrics.json``'s ``plant.drawn``) says
what this seed drew. ``variation.enabled = false`` gives the nominal robot on every seed.

``plant.*`` on this plant
-------------------------
host_sim/plant_params.py says what each means here; the ones that mean nothing here (``inertia_scale``,
``friction_scale``, ``wheel_spread``, ``disturbance_fraction``, ``substeps``) are refused away from their
defaults, at load and again here. ``plant.drive_gain_scale`` scales the bridges' supply.
"""

from __future__ import annotations

import math
import os
import random
import sys
from typing import Any, MutableSequence, Sequence

from ..drivetrain import DriveParams, DriveTrain
from ..plant_params import check_plant_params
from ..variation import draw_robot
from .model import build_mjcf

TAU = 2.0 * math.pi


def load_mujoco() -> Any:
    """The ``mujoco`` module, imported without its OpenGL rendering context when this process has not asked for one.

    ``import mujoco`` also loads GLFW for its renderer, which the world never uses: a third of the import's CPU
    and more of its wall time (0.29 against 0.20 s CPU, 1.8 against 1.4 s wall at a load of 10, ``python -c
    "import mujoco"`` with and without ``MUJOCO_GL=disable``). MuJoCo reads ``MUJOCO_GL`` once, at import; it is
    set for the import only and removed again, so a child process or a later renderer sees the environment as
    it was. A user's own ``MUJOCO_GL`` is left as it is.
    """
    mod = sys.modules.get("mujoco")
    if mod is not None:
        return mod
    unset = "MUJOCO_GL" not in os.environ
    if unset:
        os.environ["MUJOCO_GL"] = "disable"
    try:
        import mujoco  # type: ignore[import-untyped]  # MuJoCo ships no type information (no py.typed)
    finally:
        if unset:
            os.environ.pop("MUJOCO_GL", None)
    return mujoco


def _yaw(qw: float, qx: float, qy: float, qz: float) -> float:
    return math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))


class MujocoPlant:
    """The robot in MuJoCo. See the module docstring.

    Parameters
    ----------
    cfg : Config
        Full host configuration.
    seed : int
        Seeds the disturbance and (in a stream of its own) the robot's draw.
    start_pose : sequence of 3 floats
        Initial true pose [x m, y m, psi rad].
    lifted : bool, optional
        Override ``not plant.wheels_on_ground``.
    drive : DriveParams, optional
        Override the nominal drive-train figures (tests take limits such as ``L_H=0``); the seed's draw varies
        them per wheel as it varies the configuration's.
    settle_s : float
        Simulated time the robot settles on its rollers (zero duty) before the start pose is set again and the
        clock and the encoders start from zero.
    """

    def __init__(
        self,
        cfg: Any,
        seed: int = 0,
        start_pose: Sequence[float] = (0.0, 0.0, 0.0),
        *,
        lifted: bool | None = None,
        drive: DriveParams | None = None,
        settle_s: float = 0.2,
    ) -> None:
        self._mj = load_mujoco()
        check_plant_params(cfg)
        self.cfg = cfg
        self.seed = seed
        self.period_s = float(cfg.loop.period_s)
        self._build_model(cfg, seed, lifted, drive)
        self._index_model()
        self._allocate_buffers()
        self._draw_disturbance(cfg, seed)
        self._start(start_pose, settle_s)

    # -- set-up ------------------------------------------------------------------------------------------
    def _build_model(self, cfg: Any, seed: int, lifted: bool | None, drive: DriveParams | None) -> None:
        """Draw the seed's robot, build its MJCF and MuJoCo model, and check the timestep against the period."""
        mujoco = self._mj
        dp = drive if drive is not None else DriveParams.from_config(cfg)
        # plant.drive_gain_scale: the bridges' true supply over the configured one (1 by default: exact).
        self.dp = dp = dp.replace(supply_V=dp.supply_V * float(cfg.plant.drive_gain_scale))
        self.robot = robot = draw_robot(cfg, seed, dp)
        self.drives = drives = robot.drive_params(dp)  # per wheel: each motor and gearbox as drawn
        xml, layout = build_mjcf(cfg, lifted=lifted, drive=dp, robot=robot, drives=drives)
        self.xml = xml
        self.layout = layout
        self.model = m = mujoco.MjModel.from_xml_string(xml)
        self.data = mujoco.MjData(m)
        h = float(m.opt.timestep)
        n = int(round(self.period_s / h))
        if n < 1 or abs(n * h - self.period_s) > 1e-9 * self.period_s:
            raise ValueError(
                f"physics.timestep_s = {h!r}: loop.period_s = {self.period_s!r} must be a whole multiple of it")
        self.substeps = n
        self.h = h
        self.r = float(cfg.robot.r_m)
        self.on_ground = layout.free

    def _index_model(self) -> None:
        """The joints' and the chassis' addresses in the model, and the wheels' geometry."""
        mujoco, m, layout = self._mj, self.model, self.layout

        def jid(name: str) -> int:
            return int(mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name))

        self._drive_dof = [int(m.jnt_dofadr[jid(j)]) for j in layout.drive_joints]
        self._drive_qpos = [int(m.jnt_qposadr[jid(j)]) for j in layout.drive_joints]
        self._wheel_dof = [int(m.jnt_dofadr[jid(j)]) for j in layout.wheel_joints]
        self._wheel_qpos = [int(m.jnt_qposadr[jid(j)]) for j in layout.wheel_joints]
        self._chassis = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, layout.chassis_body)
        self._pos = layout.wheel_pos
        self._hand = layout.roller_hand
        self.counts_per_rad = self.dp.counts_per_wheel_rev / TAU

    def _allocate_buffers(self) -> None:
        """The hot path's views of MuJoCo's arrays, the drive train and its per-wheel sums (allocated once)."""
        d = self.data
        # MuJoCo's array properties build a new numpy view at every access: the hot path keeps one of each.
        self._qpos, self._qvel, self._qfrc = d.qpos, d.qvel, d.qfrc_applied
        self._xfrc_chassis = d.xfrc_applied[self._chassis]  # the chassis' row [F_x, F_y, F_z, M_x, M_y, M_z]
        self.drivetrain = DriveTrain(self.drives, 4)
        self._tq = [0.0] * 4
        self._w_drive = [0.0] * 4
        self._tq_sum = [0.0] * 4
        self._i_sum = [0.0] * 4
        self._v_sum = [0.0] * 4

    def _draw_disturbance(self, cfg: Any, seed: int) -> None:
        """The chassis disturbance's bounds, phases and noise filter (``random.Random(seed)``), and the delay line."""
        pl, ph = cfg.plant, cfg.physics
        self.rng = rng = random.Random(seed)
        on = self.on_ground
        self.f_bound_N = float(ph.disturbance_force_N) if on else 0.0
        self.m_bound_Nm = float(ph.disturbance_torque_Nm) if on else 0.0
        share = float(pl.disturbance_smooth_share)
        self._share = share
        self._d_omega = TAU * float(pl.disturbance_smooth_hz)
        self._d_phase = [rng.uniform(0.0, TAU) for _ in range(3)]
        self._noise_a = math.exp(-TAU * float(pl.disturbance_noise_hz) * self.period_s)
        self._noise_k = math.sqrt(1.0 - self._noise_a * self._noise_a)
        self._noise = [rng.gauss(0.0, 1.0) for _ in range(3)]
        self.disturbance = [0.0, 0.0, 0.0]  # [F_x N, F_y N, M_z N*m] in the world frame, last period
        self._disturbed = self.f_bound_N > 0.0 or self.m_bound_Nm > 0.0
        #: What this seed drew (JSON-ready): the robot, and the chassis disturbance's bounds and phases.
        self.drawn: dict[str, Any] = {**self.robot.as_dict(), "disturbance_force_N": self.f_bound_N,
                                      "disturbance_torque_Nm": self.m_bound_Nm,
                                      "disturbance_phase_rad": list(self._d_phase)}
        self.delay = int(pl.actuation_delay_cycles)
        # The delay line: `delay` duty vectors in a ring, the oldest at _ring_i (allocated once).
        self._ring = [[0.0] * 4 for _ in range(self.delay)]
        self._ring_i = 0
        self._applied = [0.0] * 4

    def _start(self, start_pose: Sequence[float], settle_s: float) -> None:
        """Zero the outputs, place the robot, let it settle, and zero the clock's and the encoders' origins."""
        mujoco, m, d, h = self._mj, self.model, self.data, self.h
        self.t = 0.0
        self.pose = [float(start_pose[0]), float(start_pose[1]), float(start_pose[2])]
        self.omega = [0.0] * 4  # true wheel speeds [rad/s]
        self.theta = [0.0] * 4  # true wheel angles since start [rad]
        self.torque = [0.0] * 4  # mean electromagnetic torque at the gearbox output, last period [N*m]
        self.current_A = [0.0] * 4  # mean motor current, last period [A]
        self.voltage_V = [0.0] * 4  # mean bridge voltage, last period [V]
        self.ground_speed = [0.0] * 4  # [rad/s * m]: see the module docstring [m/s]
        self.slip = [0.0] * 4  # r * omega - ground_speed [m/s]
        self._place(start_pose)
        if settle_s > 0.0:
            zeros = [0.0] * 4
            for _ in range(int(round(settle_s / h))):
                self._substep(zeros)
            self._place(start_pose, keep_height=True)
        self.drivetrain.reset()
        d.qvel[:] = 0.0
        d.qacc_warmstart[:] = 0.0
        mujoco.mj_forward(m, d)
        self._theta0_drive = [d.qpos.item(i) for i in self._drive_qpos]
        self._theta0_wheel = [d.qpos.item(i) for i in self._wheel_qpos]
        self._yaw_prev = self._wrapped_yaw()
        self._update_outputs()

    def _place(self, pose: Sequence[float], keep_height: bool = False) -> None:
        """Put the chassis at (x, y, psi), keeping its height (and tilt) when asked."""
        m, d = self.model, self.data
        if not self.on_ground:
            return
        x, y, psi = float(pose[0]), float(pose[1]), float(pose[2])
        q = d.qpos
        if keep_height:
            qw, qx, qy, qz = q[3], q[4], q[5], q[6]
            dpsi = psi - _yaw(qw, qx, qy, qz)
            cw, sw = math.cos(0.5 * dpsi), math.sin(0.5 * dpsi)
            # q_new = q_z(dpsi) * q: a turn about the world's vertical, tilt kept.
            q[3], q[4], q[5], q[6] = (cw * qw - sw * qz, cw * qx - sw * qy, cw * qy + sw * qx, cw * qz + sw * qw)
        else:
            q[2] = self.r
            q[3], q[4], q[5], q[6] = math.cos(0.5 * psi), 0.0, 0.0, math.sin(0.5 * psi)
        q[0], q[1] = x, y
        self._mj.mj_forward(m, d)

    def _wrapped_yaw(self) -> float:
        if not self.on_ground:
            return self.pose[2]
        q = self._qpos
        return _yaw(q.item(3), q.item(4), q.item(5), q.item(6))

    # -- the plant interface -----------------------------------------------------------------------------
    def encoder_counts(self, out: MutableSequence[int]) -> None:
        """Total quadrature counts of each motor-shaft encoder since start (unbounded ints)."""
        item, k, at, zero = self._qpos.item, self.counts_per_rad, self._drive_qpos, self._theta0_drive
        floor = math.floor
        for i in range(4):
            out[i] = floor((item(at[i]) - zero[i]) * k)

    def step(self, duties: Sequence[float]) -> None:
        """Advance one control period with the duties the FPGA applies (each clipped to [-1, 1])."""
        applied = self._applied
        if self.delay:
            held = self._ring[self._ring_i]
            for i in range(4):
                applied[i] = held[i]
                held[i] = duties[i]
            self._ring_i = (self._ring_i + 1) % self.delay
        else:
            for i in range(4):
                applied[i] = duties[i]
        if self._disturbed:
            self._disturb()
        # The substeps, with what they touch held in locals (the hot path: Python's attribute look-ups and
        # MuJoCo's array properties cost as much as the drive train's arithmetic here).
        ts, cs, vs = self._tq_sum, self._i_sum, self._v_sum
        for i in range(4):
            ts[i] = cs[i] = vs[i] = 0.0
        w, tq, dof = self._w_drive, self._tq, self._drive_dof
        vel, frc = self._qvel.item, self._qfrc
        dt = self.drivetrain
        advance, mc, vv, h = dt.advance, dt.mean_current_A, dt.voltage_V, self.h
        mj_step, m, d = self._mj.mj_step, self.model, self.data
        for _ in range(self.substeps):
            for i in range(4):
                w[i] = vel(dof[i])
            advance(applied, w, h, tq)
            for i in range(4):
                frc[dof[i]] = tq[i]
                ts[i] += tq[i]
                cs[i] += mc[i]
                vs[i] += vv[i]
            mj_step(m, d)
        k = 1.0 / self.substeps
        torque, current, volt = self.torque, self.current_A, self.voltage_V
        for i in range(4):
            torque[i] = ts[i] * k
            current[i] = cs[i] * k
            volt[i] = vs[i] * k
        self.t += self.period_s
        self._update_outputs()

    # -- internals ---------------------------------------------------------------------------------------
    def _substep(self, duties: Sequence[float]) -> None:
        """One MuJoCo step with the drive train's torque, nothing recorded (the settling before the start)."""
        qv, f, w, tq, dof = self._qvel, self._qfrc, self._w_drive, self._tq, self._drive_dof
        for i in range(4):
            w[i] = qv.item(dof[i])
        self.drivetrain.advance(duties, w, self.h, tq)
        for i in range(4):
            f[dof[i]] = tq[i]
        self._mj.mj_step(self.model, self.data)

    def _disturb(self) -> None:
        a, k, noise = self._noise_a, self._noise_k, self._noise
        gauss = self.rng.gauss
        for j in range(3):
            noise[j] = a * noise[j] + k * gauss(0.0, 1.0)
        t_mid = self.t + 0.5 * self.period_s
        share, omega, phase = self._share, self._d_omega, self._d_phase
        f_bound, m_bound = self.f_bound_N, self.m_bound_Nm
        dist = self.disturbance
        sin, tanh = math.sin, math.tanh
        for j in range(3):
            unit = share * sin(omega * t_mid + phase[j]) + (1.0 - share) * tanh(0.5 * noise[j])
            dist[j] = unit * (f_bound if j < 2 else m_bound)
        xf = self._xfrc_chassis
        xf[0] = dist[0]
        xf[1] = dist[1]
        xf[5] = dist[2]

    def _update_outputs(self) -> None:
        pos, vel = self._qpos.item, self._qvel.item
        omega, theta, wdof, wq, zero = self.omega, self.theta, self._wheel_dof, self._wheel_qpos, self._theta0_wheel
        for i in range(4):
            omega[i] = vel(wdof[i])
            theta[i] = pos(wq[i]) - zero[i]
        r = self.r
        ground, slip = self.ground_speed, self.slip
        if not self.on_ground:
            for i in range(4):
                ground[i] = 0.0
                slip[i] = r * omega[i]
            return
        yaw = _yaw(pos(3), pos(4), pos(5), pos(6))
        dy = yaw - self._yaw_prev
        if dy > math.pi:
            dy -= TAU
        elif dy < -math.pi:
            dy += TAU
        self._yaw_prev = yaw
        pose = self.pose
        pose[0] = pos(0)
        pose[1] = pos(1)
        pose[2] += dy
        # Chassis velocity in its own frame: qvel[0:3] is the world-frame velocity of the body origin,
        # qvel[3:6] the angular velocity in the body frame.
        c, s = math.cos(yaw), math.sin(yaw)
        vx_w, vy_w = vel(0), vel(1)
        vx, vy = c * vx_w + s * vy_w, -s * vx_w + c * vy_w
        wz = vel(5)
        wheel_pos, hand = self._pos, self._hand
        for i in range(4):
            px, py = wheel_pos[i]
            gx, gy = vx - wz * py, vy + wz * px
            g = gy + hand[i] * gx
            ground[i] = g
            slip[i] = r * omega[i] - g
