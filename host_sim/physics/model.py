"""Generate the MuJoCo model (MJCF text) of the robot from the project's parameters.

Frames and signs (they follow the paper's kinematics, eq. 2-6, and ``firmware/kinematics.py``)
--------------------------------------------------------------------------------------------
* The chassis frame is the paper's robot frame: ``x_l`` sideways, ``y_l`` forward (eq. 2: all wheels forward
  moves along ``y_l``), ``z`` up. The world frame is the paper's ``O_q X_q Y_q``; the chassis yaw is ``psi_q``.
* Wheel positions, from the sign pattern of h(psi)'s rows (eq. 2): with wheel i at ``(p_x, p_y)`` and rolling
  direction ``y_l``, the roller rule ``r w_i = v_y + s_i v_x + (p_x - s_i p_y) psi_dot`` reproduces eq. 2 with
  ``s = (-1, +1, -1, +1)`` and ``p_x - s_i p_y = (+, -, -, +)(a + b)``, i.e.
  W1 at ``(+b, +a)``, W2 at ``(-b, +a)``, W3 at ``(-b, -a)``, W4 at ``(+b, -a)``.
* Every wheel turns about ``-x_l``, so a positive wheel speed drives the robot forward, as eq. 2 has it.
* A roller cannot slide along its own axis and rolls freely across it. So the roller in contact with the floor
  has its axis along ``(s_i, 1, 0)/sqrt(2)``, the direction in which the wheel drives the ground, and rolls
  freely along ``(1, -s_i, 0)/sqrt(2)``. W1 and W3 have one hand, W2 and W4 the other. Each roller's axis in the
  wheel frame is that of the floor roller turned about the axle to its place: ``u = (s_i e_x + t)/sqrt(2)``, with
  ``t`` the rim's tangent at the roller (``t = e_y`` at the bottom).

Rollers
-------
Each roller is an ellipsoid of radius ``rho`` at its middle, centred at ``R_c = r - rho`` from the axle, with its
long semi-axis ``c = sqrt(2 rho R_c)`` along ``u``. That ``c`` makes the roller's outer edge follow the wheel's
cylinder of radius r to second order (the axis point at ``s`` along ``u`` is ``sqrt(R_c^2 + s^2/2)`` from the
axle, the ellipsoid's edge ``rho sqrt(1 - s^2/c^2)`` from it): with 12 rollers the envelope stays within 0.5 %
of r (its highest point is r itself), with 8 within 1.6 %. The rollers of one wheel do not collide with each
other or with anything but the floor: they would lock otherwise. So no geom collides by MuJoCo's own filter
(``contype = conaffinity = 0`` on every geom) and the model lists the pairs that may touch, each roller and the
chassis box against the floor (``<contact><pair>``), with the parameters MuJoCo's mixing of the two geoms gave
them (friction the larger, solref the mean, condim 3). The contacts, their order and so every step are the same
to the last bit (tests/host_sim/test_physics_model.py), and MuJoCo skips its broad phase, a tenth of a step.

A consequence the world shows and eq. 5 does not: a roller that touches the floor at ``delta`` from the bottom has
its axis tilted out of the floor's plane, and its axis's projection on the floor makes ``atan(cos delta)``
rather than 45 deg with the axle. The drive constraint becomes ``v_y + (s_i / cos delta) v_x = r w``: forward
travel is unaffected, sideways travel per wheel turn is scaled by the mean of ``cos delta`` over a roller's
share of the turn, ``sin(pi/n)/(pi/n)``: -1.1 % with 12 rollers, -0.6 % with 16 (measured: -1.3 % and -0.8 %,
with the envelope's -0.15 % and the contacts' compliance). The dead reckoning of eq. 48 does not know it.

Drive
-----
With backlash the motor's rotor is a body of its own on the wheel's axis (inertia ``eta N^2 J_m`` as joint
armature, the motor's friction as ``frictionloss`` and ``damping``), coupled to the wheel by a fixed tendon
``theta_rotor - theta_wheel`` limited to +-backlash/2: free inside the play, a gear contact at its ends. Without
backlash the rotor's armature and friction sit on the wheel joint. The drive torque is applied to the rotor (or
wheel) joint as a generalised force by the plant; the encoder reads the rotor, i.e. the motor shaft.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Callable, Sequence

from ..drivetrain import DriveParams

if TYPE_CHECKING:
    from ..variation import RobotDraw

# The chassis box's contact with the floor (it touches only if the robot tips over) as MuJoCo's mixing of the
# box's default geom parameters with the floor's gave it: friction the larger of each (the floor's are 0), solref
# the mean (solmix 1 each) of the box's default (0.02 s, 1) and the floor's.
_BOX_FRICTION = (1.0, 1.0, 0.005, 0.0001, 0.0001)
_DEFAULT_SOLREF_S = 0.02

# Wheel i: position signs (x: +-b, y: +-a) and the roller hand s_i (eq. 2's first row).
WHEEL_SIGNS = ((+1, +1), (-1, +1), (-1, -1), (+1, -1))
ROLLER_HAND = (-1, +1, -1, +1)


@dataclass(frozen=True)
class Layout:
    """Names in the generated model (the plant looks their indices up)."""

    wheel_joints: tuple[str, ...]
    drive_joints: tuple[str, ...]  # where the drive torque goes and the encoder sits (rotor, or wheel)
    roller_joints: tuple[tuple[str, ...], ...]
    chassis_body: str
    free: bool  # chassis has a free joint (on the ground); False: fixed in the air (lifted)
    backlash: bool
    wheel_pos: tuple[tuple[float, float], ...]  # (p_x, p_y) in the chassis frame [m]
    roller_hand: tuple[int, ...]


def roller_geometry(r: float, ratio: float) -> tuple[float, float, float]:
    """(rho, R_c, c): roller mid radius, centre radius, long semi-axis [m]."""
    rho = ratio * r
    rc = r - rho
    return rho, rc, math.sqrt(2.0 * rho * rc)


def _f(x: float) -> str:
    return repr(float(x))


def _v(*xs: float) -> str:
    return " ".join(_f(x) for x in xs)


@dataclass(frozen=True)
class _Figures:
    """What the model text is made of, read once from the configuration and the seed's draw (SI units)."""

    ph: Any  # the configuration's [physics] section
    lifted: bool
    drives: tuple[DriveParams, ...]  # per wheel
    r: float
    a: float
    b: float
    n_rollers: int
    rho: float
    rc: float
    c: float
    floor_friction: tuple[float, ...]  # per wheel
    roller_damping: tuple[float, ...]  # per wheel [N*m*s/rad]
    chassis_mass_kg: float
    chassis_inertia: tuple[float, float, float]  # (I_xx, I_yy, I_zz) [kg*m^2]
    com_z: float  # centre of mass above the axle [m]
    z0: float  # the chassis body's height [m]
    backlash: bool


def _figures(cfg: Any, lifted: bool | None, drive: DriveParams | None, robot: "RobotDraw | None",
             drives: Sequence[DriveParams] | None) -> _Figures:
    """Step 1 of :func:`build_mjcf`: the figures, from ``cfg`` and the seed's robot (the nominal one without)."""
    rob, ph = cfg.robot, cfg.physics
    if lifted is None:
        lifted = not bool(cfg.plant.wheels_on_ground)
    dp = drive if drive is not None else DriveParams.from_config(cfg)
    dps = tuple(drives) if drives is not None else (dp, dp, dp, dp)
    r, a, b = float(rob.r_m), float(rob.a_m), float(rob.b_m)
    rho, rc, c = roller_geometry(r, float(ph.roller_radius_ratio))
    if robot is not None:
        mus = tuple(robot.floor_friction)
        roller_damping = tuple(robot.roller_damping_Nms_per_rad)
        m_ch, izz = robot.chassis_mass_kg, robot.chassis_yaw_inertia_kgm2
    else:
        mu = float(ph.floor_friction)
        mus = (mu, mu, mu, mu)
        d_r = float(ph.roller_damping_Nms_per_rad)
        roller_damping = (d_r, d_r, d_r, d_r)
        m_ch, izz = float(ph.chassis_mass_kg), float(ph.chassis_yaw_inertia_kgm2)
    lx, ly = 2.0 * b, 2.0 * a
    # Roll and pitch inertia: the yaw inertia split as for a plate of the wheelbase's proportions, plus a 0.1 m
    # thickness (they barely matter on a flat floor; MuJoCo needs the triangle inequality to hold strictly).
    thick = m_ch * 0.1**2 / 12.0
    ixx = izz * ly * ly / (lx * lx + ly * ly) + thick
    iyy = izz * lx * lx / (lx * lx + ly * ly) + thick
    return _Figures(
        ph=ph, lifted=lifted, drives=dps, r=r, a=a, b=b, n_rollers=int(ph.roller_count), rho=rho, rc=rc, c=c,
        floor_friction=mus, roller_damping=roller_damping, chassis_mass_kg=m_ch, chassis_inertia=(ixx, iyy, izz),
        com_z=float(ph.com_height_m) - r, z0=r + (0.05 if lifted else 0.0),
        backlash=any(q.backlash_rad > 0.0 for q in dps))


def _header_and_floor(f: _Figures, w: Callable[[str], None]) -> None:
    """Step 2: the compiler and solver options, and the floor."""
    ph, tc = f.ph, float(f.ph.contact_timeconst_s)
    w('<mujoco model="mwomr">')
    w('  <compiler angle="radian" autolimits="true"/>')
    w(f'  <option timestep="{_f(ph.timestep_s)}" integrator="{ph.integrator}" solver="{ph.solver}" '
      f'cone="{ph.cone}" iterations="{int(ph.solver_iterations)}"/>')
    w('  <worldbody>')
    w(f'    <geom name="floor" type="plane" size="0 0 1" contype="0" conaffinity="0" '
      f'condim="3" friction="{_v(0.0, 0.0, 0.0)}" solref="{_v(tc, 1.0)}"/>')


def _chassis(f: _Figures, w: Callable[[str], None]) -> None:
    """Step 3: the chassis body (free on the floor, or fixed in the air), its inertia and collision box."""
    w(f'    <body name="chassis" pos="{_v(0.0, 0.0, f.z0)}">')
    if not f.lifted:
        w('      <freejoint name="chassis_free"/>')
    w(f'      <inertial pos="{_v(0.0, 0.0, f.com_z)}" mass="{_f(f.chassis_mass_kg)}" '
      f'diaginertia="{_v(*f.chassis_inertia)}"/>')
    w(f'      <geom name="chassis_box" type="box" size="{_v(f.b * 0.7, f.a * 0.9, 0.02)}" pos="{_v(0.0, 0.0, 0.03)}" '
      'contype="0" conaffinity="0" mass="0"/>')


def _wheel(f: _Figures, i: int, w: Callable[[str], None]) -> tuple[str, str, tuple[str, ...], tuple[float, float]]:
    """Step 4, wheel i: the rotor (with backlash), the wheel body with its hub and rollers. Returns the wheel's
    joint, its drive joint, its rollers' joints and its position (p_x, p_y) [m]."""
    (sx, sy), s = WHEEL_SIGNS[i], ROLLER_HAND[i]
    px, py = sx * f.b, sy * f.a
    dw = f.drives[i]
    wj = f"wheel{i + 1}"
    drive_joint = wj
    if f.backlash:
        drive_joint = f"rotor{i + 1}"
        w(f'      <body name="rotor{i + 1}_body" pos="{_v(px, py, 0.0)}">')
        w(f'        <joint name="{drive_joint}" type="hinge" axis="-1 0 0" armature="{_f(dw.J_rotor_out)}" '
          f'frictionloss="{_f(dw.tau_c_out)}" damping="{_f(dw.b_out)}"/>')
        w('        <inertial pos="0 0 0" mass="0.001" diaginertia="1e-9 1e-9 1e-9"/>')
        w('      </body>')
        w(f'      <body name="wheel{i + 1}_body" pos="{_v(px, py, 0.0)}">')
        w(f'        <joint name="{wj}" type="hinge" axis="-1 0 0"/>')
    else:
        w(f'      <body name="wheel{i + 1}_body" pos="{_v(px, py, 0.0)}">')
        w(f'        <joint name="{wj}" type="hinge" axis="-1 0 0" armature="{_f(dw.J_rotor_out)}" '
          f'frictionloss="{_f(dw.tau_c_out)}" damping="{_f(dw.b_out)}"/>')
    hub_r, hub_half = 0.5 * f.rc, max(0.25 * f.c, 0.005)
    w(f'        <geom name="hub{i + 1}" type="cylinder" size="{_v(hub_r, hub_half)}" zaxis="1 0 0" '
      f'contype="0" conaffinity="0" mass="{_f(f.ph.wheel_hub_mass_kg)}"/>')
    rollers = tuple(_roller(f, i, k, s, w) for k in range(f.n_rollers))
    w('      </body>')
    return wj, drive_joint, rollers, (px, py)


def _roller(f: _Figures, i: int, k: int, s: int, w: Callable[[str], None]) -> str:
    """Roller k of wheel i (hand s): its body, free joint about its own axis, and ellipsoid. Returns its joint."""
    n, rc, tc = f.n_rollers, f.rc, float(f.ph.contact_timeconst_s)
    phi = 2.0 * math.pi * k / n
    cp, sp = math.cos(phi), math.sin(phi)
    pos = (0.0, rc * cp, rc * sp)
    t = (0.0, -sp, cp)
    u = (s / math.sqrt(2.0), t[1] / math.sqrt(2.0), t[2] / math.sqrt(2.0))
    name = f"roller{i + 1}_{k}"
    w(f'        <body name="{name}_body" pos="{_v(*pos)}" zaxis="{_v(*u)}">')
    w(f'          <joint name="{name}" type="hinge" axis="0 0 1" '
      f'damping="{_f(f.roller_damping[i])}"/>')
    w(f'          <geom name="{name}_geom" type="ellipsoid" size="{_v(f.rho, f.rho, f.c)}" '
      f'mass="{_f(f.ph.roller_mass_kg)}" contype="0" conaffinity="0" condim="3" '
      f'friction="{_v(f.floor_friction[i], 0.0, 0.0)}" '
      f'solref="{_v(tc, 1.0)}"/>')
    w('        </body>')
    return name


def _contacts(f: _Figures, w: Callable[[str], None]) -> None:
    """Step 6: the pairs that may touch (see the module docstring), the chassis box first and then the rollers in
    body order: the order MuJoCo's broad phase found them in, so the contacts keep their order."""
    tc = float(f.ph.contact_timeconst_s)
    w('  <contact>')
    w(f'    <pair geom1="floor" geom2="chassis_box" condim="3" friction="{_v(*_BOX_FRICTION)}" '
      f'solref="{_v(0.5 * tc + 0.5 * _DEFAULT_SOLREF_S, 1.0)}"/>')
    for i in range(4):
        mu = f.floor_friction[i]
        for k in range(f.n_rollers):
            w(f'    <pair geom1="floor" geom2="roller{i + 1}_{k}_geom" condim="3" '
              f'friction="{_v(mu, mu, 0.0, 0.0, 0.0)}" solref="{_v(tc, 1.0)}"/>')
    w('  </contact>')


def _tendons(f: _Figures, w: Callable[[str], None]) -> None:
    """Step 5, with backlash: each gearbox's play as a limited fixed tendon, rotor minus wheel."""
    if not f.backlash:
        return
    w('  <tendon>')
    for i in range(4):
        g = 0.5 * f.drives[i].backlash_rad
        w(f'    <fixed name="play{i + 1}" range="{_v(-g, g)}" solreflimit="{_v(f.ph.gear_timeconst_s, 1.0)}" '
          'solimplimit="0.99 0.999 0.001">')
        w(f'      <joint joint="rotor{i + 1}" coef="1"/>')
        w(f'      <joint joint="wheel{i + 1}" coef="-1"/>')
        w('    </fixed>')
    w('  </tendon>')


def build_mjcf(cfg: Any, lifted: bool | None = None, drive: DriveParams | None = None,
               robot: "RobotDraw | None" = None,
               drives: Sequence[DriveParams] | None = None) -> tuple[str, Layout]:
    """The MJCF text of the robot and the names the plant needs.

    Parameters
    ----------
    cfg : Config
        Full host configuration (``robot``, ``physics``, ``motor``, ``gearbox``, ``drivetrain``, ``plant``).
    lifted : bool, optional
        True: the chassis is fixed 5 cm above the floor (the wheels spin freely). Default: not
        ``plant.wheels_on_ground``.
    drive : DriveParams, optional
        Drive-train figures (default: from ``cfg``); the rotor inertia and the motor's friction come from here.
    robot : RobotDraw, optional
        The seed's robot (host_sim/variation.py): chassis mass and yaw inertia, and per wheel the floor friction
        and the rollers' bearing friction. Default: the nominal figures of ``physics``.
    drives : sequence of 4 DriveParams, optional
        Per wheel drive-train figures (each motor's and gearbox's draw); default ``drive`` on every wheel.

    The floor's own friction is 0 and each wheel's rollers carry that wheel's coefficient: MuJoCo takes the larger
    of the two geoms' coefficients for a contact, so a roller's contact has exactly its wheel's.
    """
    f = _figures(cfg, lifted, drive, robot, drives)
    out: list[str] = []
    w = out.append
    _header_and_floor(f, w)
    _chassis(f, w)
    wheels = [_wheel(f, i, w) for i in range(4)]
    w('    </body>')
    w('  </worldbody>')
    _tendons(f, w)
    _contacts(f, w)
    w('</mujoco>')
    layout = Layout(
        wheel_joints=tuple(q[0] for q in wheels),
        drive_joints=tuple(q[1] for q in wheels),
        roller_joints=tuple(q[2] for q in wheels),
        chassis_body="chassis",
        free=not f.lifted,
        backlash=f.backlash,
        wheel_pos=tuple(q[3] for q in wheels),
        roller_hand=ROLLER_HAND,
    )
    return "\n".join(out) + "\n", layout
