"""The MuJoCo world validated against physics no one here wrote: the Mecanum kinematics (eq. 5) as an outcome
of contact and friction, the lifted wheel against the drive train's closed-form solution, slip on a slippery
floor, and energy conservation without friction; plus the plant interface (encoders, seeds, geometry)."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")

from mwomr.firmware.kinematics import wheel_to_pose_rate  # noqa: E402
from mwomr.host_sim.physics.model import build_mjcf, roller_geometry  # noqa: E402
from mwomr.host_sim.physics.plant import MujocoPlant  # noqa: E402
from mwomr.tools.runs.config import load_full_config  # noqa: E402

BASE = load_full_config(None)
# The closed forms below are the nominal robot's: no disturbance, and no per-seed draw (host_sim/variation.py).
TAU_RAD = 2.0 * math.pi
QUIET = {"physics": {"disturbance_force_N": 0.0, "disturbance_torque_Nm": 0.0}, "variation": {"enabled": False}}


def _cfg(**sections):
    over = {k: dict(v) for k, v in QUIET.items()}
    for sec, vals in sections.items():
        over.setdefault(sec, {}).update(vals)
    return BASE.replace(over)


def _exact_linear(A, B, u, x0, t):
    """x(t) of x' = A x + B u, u constant, by eigen-decomposition."""
    lam, V = np.linalg.eig(A)
    x_ss = -np.linalg.solve(A, B @ u)
    c = np.linalg.solve(V, x0 - x_ss)
    return np.real((V[None, :, :] * (np.exp(np.outer(t, lam)) * c)[:, None, :]).sum(axis=2) + x_ss)


PATTERNS = {
    "pure x": (-1.0, 1.0, -1.0, 1.0),  # sideways (the robot frame's x)
    "pure y": (1.0, 1.0, 1.0, 1.0),  # forward
    "pure rotation": (1.0, -1.0, -1.0, 1.0),
    "diagonal": (0.0, 1.0, 0.0, 1.0),
}


@pytest.mark.parametrize("name", list(PATTERNS))
def test_low_speed_twist_follows_eq5(name):
    """On a high-friction floor at about 0.12 m/s, the chassis twist measured in MuJoCo (pose change over 1 s)
    agrees with eq. 5 applied to the true wheel speeds within 2 %; the kinematics are not coded into the world,
    they come out of the rollers' contacts."""
    cfg = _cfg(physics={"floor_friction": 1.0})
    plant = MujocoPlant(cfg, start_pose=(0.0, 0.0, 0.3))
    pat = PATTERNS[name]
    duties = [0.15 * x for x in pat]
    for _ in range(1000):  # spin up
        plant.step(duties)
    p0 = list(plant.pose)
    ab = cfg.robot.a_m + cfg.robot.b_m
    rate = [0.0, 0.0, 0.0]
    eq5 = np.zeros(3)
    n = 1000
    for _ in range(n):
        plant.step(duties)
        wheel_to_pose_rate(plant.pose[2], plant.omega, cfg.robot.r_m, ab, rate)
        eq5 += np.array(rate) / n
    meas = (np.array(plant.pose) - np.array(p0)) / (n * plant.period_s)
    scale = np.array([1.0, 1.0, ab])  # yaw rate as the speed of a wheel's contact about the centre [m/s]
    err = np.linalg.norm((meas - eq5) * scale) / np.linalg.norm(eq5 * scale)
    assert np.linalg.norm(eq5 * scale) > 0.05  # it moved
    assert err < 0.02, (name, meas, eq5, err)


def _lifted_run(cfg, duty, n_on, n_off):
    plant = MujocoPlant(cfg, lifted=True)
    w, i = [], []
    for k in range(n_on + n_off):
        plant.step([duty if k < n_on else 0.0] * 4)
        w.append(list(plant.omega))
        i.append(plant.drivetrain.current_A[0])
    return plant, np.array(w), np.array(i)


def _analytic_lifted(plant, duty, n_on, n_off, J):
    """The rigid drive train's closed-form solution: L di/dt = V - R i - N k_e w, J w' = eta N k_t i - b w -
    tau_c, with V = V_s (D - dead duty) while driven and V = 0 (the bridge brakes) after."""
    p = plant.dp
    A = np.array([[-p.R_ohm / p.L_H, -p.emf_out / p.L_H], [p.K_out / J, -p.b_out / J]])
    B = np.array([[1.0 / p.L_H, 0.0], [0.0, 1.0 / J]])
    T = plant.period_s
    on = _exact_linear(A, B, np.array([p.supply_V * (duty - p.dead_duty), -p.tau_c_out]), np.zeros(2),
                       np.arange(1, n_on + 1) * T)
    off = _exact_linear(A, B, np.array([0.0, -p.tau_c_out]), on[-1], np.arange(1, n_off + 1) * T)
    w = np.concatenate([on[:, 1], np.maximum(off[:, 1], 0.0)])
    return w, on[-1, 1]


def test_lifted_wheel_step_and_coast_down_match_the_analytic_solution():
    """No backlash: the wheel speed stays within 5 % (of the steady speed) of the closed form at every sample of
    a 0.6 s step to half duty and a 0.6 s coast-down with the bridge braking."""
    cfg = _cfg(gearbox={"backlash_rad": 0.0})
    n_on = n_off = 600
    plant, w, _ = _lifted_run(cfg, 0.5, n_on, n_off)
    M = np.zeros((plant.model.nv, plant.model.nv))
    mujoco.mj_fullM(plant.model, plant.data, M)
    J = M[plant._wheel_dof[0], plant._wheel_dof[0]]  # wheel with rollers, and the rotor's armature
    ref, w_ss = _analytic_lifted(plant, 0.5, n_on, n_off, J)
    assert w_ss > 9.0  # about 100 RPM
    for k in range(4):
        err = np.abs(w[:, k] - ref) / w_ss
        assert err.max() < 0.05, (k, err.max())
    # The settled speed and the time to 63 % agree closely, not only within the band.
    assert w[n_on - 1, 0] == pytest.approx(w_ss, rel=0.005)
    t63 = lambda s: np.argmax(s >= 0.632 * w_ss)  # noqa: E731
    assert t63(w[:n_on, 0]) == pytest.approx(t63(ref[:n_on]), abs=2)


def test_lifted_wheel_with_backlash_waits_for_the_play_then_follows():
    """With the 1.5 deg play the wheel stands still while the rotor crosses it, then follows the closed form,
    shifted by the crossing, within 5 %; the steady speed is the rigid one."""
    cfg = _cfg()
    n_on = 600
    plant, w, _ = _lifted_run(cfg, 0.5, n_on, 0)
    M = np.zeros((plant.model.nv, plant.model.nv))
    mujoco.mj_fullM(plant.model, plant.data, M)
    J = M[plant._wheel_dof[0], plant._wheel_dof[0]] + plant.dp.J_rotor_out
    ref, w_ss = _analytic_lifted(plant, 0.5, n_on, 0, J)
    start = int(np.argmax(np.abs(w[:, 0]) > 1e-3))
    # The rotor alone (J_rotor) crosses half the play, 0.013 rad, in about 12 ms at 1.9 N*m.
    assert 8 <= start <= 20
    assert w[n_on - 1, 0] == pytest.approx(w_ss, rel=0.005)
    # After the impact (the light wheel rattles in the play for about 15 ms) it follows the rigid solution, late
    # by no more than the crossing time.
    settle = start + 30
    shift = int(np.argmin([np.abs(w[settle:n_on, 0] - ref[settle - s: n_on - s]).max() for s in range(0, start + 1)]))
    err = np.abs(w[settle:n_on, 0] - ref[settle - shift: n_on - shift]).max() / w_ss
    assert err < 0.05, (shift, err)


def test_slip_appears_on_a_slippery_floor_under_a_large_torque_step():
    """mu = 0.1 and full duty (5 A, 1.9 N*m per wheel, against a friction limit of about 0.3 N*m per wheel): the
    ground moves slower than the wheels' surfaces."""
    cfg = _cfg(physics={"floor_friction": 0.1})
    plant = MujocoPlant(cfg)
    r = cfg.robot.r_m
    surface, ground = [], []
    for k in range(500):
        plant.step([1.0, 1.0, 1.0, 1.0])
        if k >= 100:
            surface.append([r * w for w in plant.omega])
            ground.append(list(plant.ground_speed))
            np.testing.assert_allclose(plant.slip, np.array(surface[-1]) - np.array(ground[-1]))
    surface, ground = np.array(surface), np.array(ground)
    assert (ground < surface).all()
    assert (ground.mean(axis=0) < 0.5 * surface.mean(axis=0)).all()
    # The chassis accelerates at no more than mu*g (friction-limited), though the wheels could give ~13 m/s^2.
    assert plant.pose[1] < 0.5 * 0.1 * 9.81 * 0.5**2 * 1.05
    # On the default floor (mu = 0.8) the same moderate run barely slips.
    grip = MujocoPlant(_cfg())
    for _ in range(500):
        grip.step([0.3] * 4)
    assert max(abs(s) for s in grip.slip) < 0.02 * r * max(grip.omega)


@pytest.mark.parametrize("duties", [(0.3, 0.3, 0.3, 0.3), (-0.3, 0.3, -0.3, 0.3)], ids=["forward", "sideways"])
def test_the_ground_speeds_and_slip_do_not_depend_on_the_heading(duties):
    """Kills the mutant of ``MujocoPlant.step`` that rotates the chassis velocity from the world frame into the
    body frame the wrong way (``c * vx_w - s * vy_w, s * vx_w + c * vy_w``): at heading 0 both ways agree, so a
    run that starts at heading 0 (as the slip figure's does) cannot tell them apart. The floor is the same in
    every direction, so the same drive started at headings 0, 1.0 and -2.0 rad gives the same per-wheel ground
    speeds and slip, and on the default floor the wheels barely slip at any heading."""
    cfg = _cfg()
    r = cfg.robot.r_m
    runs = {}
    for psi in (0.0, 1.0, -2.0):
        plant = MujocoPlant(cfg, start_pose=(0.0, 0.0, psi))
        for _ in range(300):
            plant.step(list(duties))
        runs[psi] = (np.array(plant.ground_speed), np.array(plant.slip), np.array(plant.omega))
    g0, _, w0 = runs[0.0]
    assert np.abs(g0).min() > 0.1 * r * np.abs(w0).max()  # every wheel's contact moves
    for psi, (g, slip, w) in runs.items():
        np.testing.assert_allclose(g, g0, atol=0.02 * np.abs(g0).max(), err_msg=f"heading {psi}")
        assert np.abs(slip).max() < 0.02 * r * np.abs(w).max(), (psi, slip)


def test_kinetic_energy_is_conserved_without_input_and_friction():
    """No floor friction, no roller or motor friction, no drive: the chassis slides and spins on its rollers with
    its kinetic energy within 1 % over 1 s."""
    cfg = _cfg(physics={"floor_friction": 0.0, "roller_damping_Nms_per_rad": 0.0},
               motor={"coulomb_friction_Nm": 0.0, "viscous_friction_Nms_per_rad": 0.0})
    plant = MujocoPlant(cfg)
    m, d = plant.model, plant.data
    d.qvel[0], d.qvel[1], d.qvel[5] = 0.3, -0.2, 0.8
    # The bridge would brake the motors; with no floor friction nothing turns them, so no current flows.
    M = np.zeros((m.nv, m.nv))

    def ke():
        mujoco.mj_fullM(m, d, M)
        return 0.5 * d.qvel @ M @ d.qvel

    mujoco.mj_forward(m, d)
    e0 = ke()
    es = []
    for _ in range(1000):
        plant.step([0.0] * 4)
        es.append(ke())
    es = np.array(es)
    assert e0 > 0.5
    assert np.abs(es / e0 - 1.0).max() < 0.01
    assert math.hypot(plant.pose[0], plant.pose[1]) > 0.3  # it did slide


def test_encoders_sit_on_the_motor_shafts_with_their_quantisation():
    cfg = _cfg()
    plant = MujocoPlant(cfg, lifted=True)
    counts = [0, 0, 0, 0]
    plant.encoder_counts(counts)
    assert counts == [0, 0, 0, 0]
    for _ in range(300):
        plant.step([0.4, -0.4, 0.2, 0.0])
    plant.encoder_counts(counts)
    q = plant.data.qpos
    cpr = cfg.motor.encoder_counts_per_motor_rev * cfg.gearbox.ratio
    for i in range(4):
        rotor = q[plant._drive_qpos[i]] - plant._theta0_drive[i]
        assert counts[i] == math.floor(rotor * cpr / (2 * math.pi))
        # The rotor, not the wheel: they differ by the play.
        assert abs(rotor - plant.theta[i]) <= 0.5 * cfg.gearbox.backlash_rad * 1.5
    assert counts[0] > 0 > counts[1] and counts[3] == 0


def test_a_seed_gives_the_same_run_and_another_seed_another_disturbance():
    def run(seed):
        plant = MujocoPlant(BASE, seed=seed)
        for _ in range(300):
            plant.step([0.3, 0.1, 0.3, 0.1])
        return list(plant.pose) + list(plant.omega), list(plant.disturbance)

    a, da = run(3)
    b, db = run(3)
    c, dc = run(4)
    assert a == b and da == db
    assert a != c and da != dc
    assert all(abs(x) <= BASE.physics.disturbance_force_N for x in da[:2])


def test_geometry_override_reaches_the_model():
    """r, a, b and the roller count come from the configuration: the rollers' outer edges sit on the new radius,
    the wheels at the new corners, and the robot rolls r*omega."""
    cfg = _cfg(robot={"r_m": 0.06, "a_m": 0.25, "b_m": 0.2}, physics={"roller_count": 14})
    xml, layout = build_mjcf(cfg)
    assert layout.wheel_pos == ((0.2, 0.25), (-0.2, 0.25), (-0.2, -0.25), (0.2, -0.25))
    assert len(layout.roller_joints[0]) == 14
    rho, rc, c = roller_geometry(0.06, cfg.physics.roller_radius_ratio)
    assert rho + rc == pytest.approx(0.06)
    plant = MujocoPlant(cfg)
    for _ in range(1500):
        plant.step([0.2] * 4)
    y0 = plant.pose[1]
    w = 0.0
    for _ in range(500):
        plant.step([0.2] * 4)
        w += plant.omega[0] / 500
    v = (plant.pose[1] - y0) / 0.5
    assert v == pytest.approx(0.06 * w, rel=0.01)


def test_bad_timestep_is_refused_before_any_work():
    cfg = _cfg(physics={"timestep_s": 0.0003})
    with pytest.raises(ValueError, match="physics.timestep_s"):
        MujocoPlant(cfg)


def _height_drift_m(plant: MujocoPlant, periods: int) -> float:
    """How far the chassis moves vertically over ``periods`` periods at zero duty [m]."""
    z0 = float(plant.data.qpos[2])
    zs = []
    for _ in range(periods):
        plant.step([0.0] * 4)
        zs.append(float(plant.data.qpos[2]))
    return max(abs(z - z0) for z in zs)


def test_the_robot_has_settled_on_its_rollers_before_the_clock_starts():
    """settle_s: the rollers' contacts find their equilibrium before t = 0, so the chassis then rests. Without the
    settling the same robot sinks into its contacts in the first periods (the check that this test can fail)."""
    cfg = _cfg()
    settled = _height_drift_m(MujocoPlant(cfg, settle_s=0.2), 50)
    unsettled = _height_drift_m(MujocoPlant(cfg, settle_s=0.0), 50)
    assert settled < 1e-5 < unsettled, (settled, unsettled)


def _disturbances(share: float, periods: int) -> tuple[MujocoPlant, list[list[float]], list[float]]:
    over = {"physics": {"disturbance_force_N": 2.0, "disturbance_torque_Nm": 0.5},
            "plant": {"disturbance_smooth_share": share}, "variation": {"enabled": False}}
    plant = MujocoPlant(BASE.replace(over), seed=3)
    out, ts = [], []
    for _ in range(periods):
        ts.append(plant.t)
        plant.step([0.0] * 4)
        out.append(list(plant.disturbance))
    return plant, out, ts


def test_the_smooth_disturbance_is_the_sinusoid_at_the_middle_of_each_period():
    plant, dist, ts = _disturbances(1.0, 40)
    w = 2.0 * math.pi * BASE.plant.disturbance_smooth_hz
    bounds = (2.0, 2.0, 0.5)
    for k, t in enumerate(ts):
        for j in range(3):
            want = bounds[j] * math.sin(w * (t + 0.5 * plant.period_s) + plant.drawn["disturbance_phase_rad"][j])
            assert dist[k][j] == pytest.approx(want, abs=1e-12), (k, j)


def test_the_noise_disturbance_is_zero_mean_and_takes_both_signs():
    """The filtered noise is a unit-variance AR(1) process squashed by tanh: over 5 s (100 of its 20 Hz
    correlation times) its mean is near zero, and each component takes both signs."""
    _plant, dist, _ts = _disturbances(0.0, 5000)
    for j, bound in enumerate((2.0, 2.0, 0.5)):
        u = [d[j] / bound for d in dist]
        assert abs(sum(u) / len(u)) < 0.2 and min(u) < -0.3 and max(u) > 0.3, j


@pytest.mark.parametrize("psi", [0.0, 1.0, -2.5])
def test_an_unsettled_robot_starts_level_at_its_pose_and_heading(psi):
    plant = MujocoPlant(_cfg(), start_pose=(0.3, -0.2, psi), settle_s=0.0)
    q = plant.data.qpos
    assert (float(q[0]), float(q[1]), float(q[2])) == pytest.approx((0.3, -0.2, plant.r), abs=1e-12)
    assert (float(q[3]), float(q[4]), float(q[5]), float(q[6])) == pytest.approx(
        (math.cos(0.5 * psi), 0.0, 0.0, math.sin(0.5 * psi)), abs=1e-12)


def test_placing_a_tilted_chassis_turns_it_about_the_vertical_and_keeps_its_tilt():
    """After settling, the start pose is set again with the tilt kept: q_new = q_z(dpsi) * q. A chassis rolled
    0.1 rad about its x axis, turned to psi = 0.7, is still rolled 0.1 rad about its own (turned) x axis."""
    plant = MujocoPlant(_cfg(), settle_s=0.0)
    q = plant.data.qpos
    q[3], q[4], q[5], q[6] = math.cos(0.05), math.sin(0.05), 0.0, 0.0  # roll 0.1 rad, heading 0
    plant._place((0.1, 0.2, 0.7), keep_height=True)
    c, s = math.cos(0.35), math.sin(0.35)
    want = (c * math.cos(0.05), c * math.sin(0.05), s * math.sin(0.05), s * math.cos(0.05))
    assert (float(q[3]), float(q[4]), float(q[5]), float(q[6])) == pytest.approx(want, abs=1e-12)
    assert (float(q[0]), float(q[1])) == (0.1, 0.2)


def test_at_rest_with_zero_duty_the_mean_torque_is_zero():
    plant = MujocoPlant(_cfg())
    for _ in range(20):
        plant.step([0.0] * 4)
    assert max(abs(t) for t in plant.torque) < 1e-3, plant.torque


def test_a_force_bound_alone_still_disturbs():
    """disturbance_torque_Nm = 0 switches off only the yaw moment: the forces still act."""
    over = {"physics": {"disturbance_force_N": 2.0, "disturbance_torque_Nm": 0.0}, "variation": {"enabled": False}}
    plant = MujocoPlant(BASE.replace(over), seed=3)
    fx = []
    for _ in range(200):
        plant.step([0.0] * 4)
        fx.append(abs(plant.disturbance[0]))
        assert plant.disturbance[2] == 0.0
    assert max(fx) > 0.1


@pytest.mark.parametrize("yaw_before,yaw_after,turn", [(3.1, -3.1, TAU_RAD - 6.2), (-3.1, 3.1, 6.2 - TAU_RAD)])
def test_the_heading_is_unwrapped_across_plus_minus_pi(yaw_before, yaw_after, turn):
    """The pose's heading is continuous: a yaw read as -3.1 rad after 3.1 rad is a turn of +0.083 rad, not
    -6.2 rad (and the mirror case)."""
    plant = MujocoPlant(_cfg(), start_pose=(0.0, 0.0, yaw_before), settle_s=0.0)
    q = plant.data.qpos
    q[3], q[4], q[5], q[6] = math.cos(0.5 * yaw_after), 0.0, 0.0, math.sin(0.5 * yaw_after)
    mujoco.mj_forward(plant.model, plant.data)
    plant._update_outputs()
    assert plant.pose[2] == pytest.approx(yaw_before + turn, abs=1e-9)

# Mutants no test can kill (cosmic-ray, tools/mutation/physics_plant.toml; tests/mutants.py).
EQUIVALENT_MUTANTS = [
    ('q[2] = self.r',
     'q[ 1] = self.r',
     ("_place without keep_height runs once, on fresh data whose free joint already stands at z = r (the "
      "MJCF's chassis body pos on the ground), and the mutant's q[1] is overwritten by y two lines later")),
    ('d.qacc_warmstart[:] = 0.0',
     'd.qacc_warmstart[:] = -1.0',
     ("the warm start is only the constraint solver's first guess, from which it iterates to its tolerance: "
      "with 1.0, a 1 s run (seed 1, duties 0.3/-0.2) ended at the same pose to 4e-16 m and wheel speeds to "
      "6e-14 rad/s, rounding; -1.0 is the same guess mirrored")),
    ('d.qacc_warmstart[:] = 0.0',
     'd.qacc_warmstart[:] = 1.0',
     ("the warm start is only the constraint solver's first guess, from which it iterates to its tolerance: "
      "with 1.0, a 1 s run (seed 1, duties 0.3/-0.2) ended at the same pose to 4e-16 m and wheel speeds to "
      "6e-14 rad/s, rounding; -1.0 is the same guess mirrored")),
]


def test_equivalent_mutants_name_lines_of_plant() -> None:
    from mutants import check_equivalents

    check_equivalents("host_sim/physics/plant.py", EQUIVALENT_MUTANTS)


def test_the_world_imports_mujoco_without_its_renderer_and_leaves_the_environment_as_it_was():
    """A fresh process: load_mujoco gives the module with GLFW not loaded and no MUJOCO_GL left behind; with the
    user's own MUJOCO_GL set, it is left alone (and MuJoCo loads what it names)."""
    import subprocess
    import sys

    code = ("import os, sys\n"
            "from mwomr.host_sim.physics.plant import load_mujoco\n"
            "m = load_mujoco()\n"
            "print(m.__name__, 'glfw' in sys.modules, os.environ.get('MUJOCO_GL'))\n")
    env = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["mujoco", "False", "None"]
    out = subprocess.run([sys.executable, "-c", code], env={**env, "MUJOCO_GL": "glfw"}, capture_output=True,
                         text=True, check=True)
    assert out.stdout.split() == ["mujoco", "True", "glfw"]
