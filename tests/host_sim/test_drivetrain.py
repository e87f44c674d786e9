"""The drive train shared by both plants: the datasheet's figures, the H-bridge rule, exact integration, and the
reduction to the paper's eq. 9 in the limit L -> 0, no backlash, no Coulomb friction."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mwomr.host_sim.drivetrain import DriveParams, DriveTrain, LumpedDrive, bridge_voltage, expm
from mwomr.tools.runs.config import load_full_config

CFG = load_full_config(None)
P = DriveParams.from_config(CFG)


def _exact_linear(A: np.ndarray, B: np.ndarray, u: np.ndarray, x0: np.ndarray, t: np.ndarray) -> np.ndarray:
    """x(t) of x' = A x + B u (u constant) by eigen-decomposition: independent of the module's expm."""
    lam, V = np.linalg.eig(A)
    x_ss = -np.linalg.solve(A, B @ u)
    c = np.linalg.solve(V, x0 - x_ss)
    return np.real((V[None, :, :] * (np.exp(np.outer(t, lam)) * c)[:, None, :]).sum(axis=2) + x_ss)


def test_datasheet_points_are_reproduced():
    """Pololu 37D 50:1, 12 V: 200 RPM and 0.2 A no-load, 2.06 N*m and 5.5 A at stall (the figures taken)."""
    p = P
    # No load: k_t i = tau_c + b_m w_m and V = R i + k_e w_m.
    w_m = (12.0 - p.R_ohm * p.tau_c_m / p.k_t) / (p.k_e + p.R_ohm * p.b_m / p.k_t)
    assert w_m / p.ratio * 60 / (2 * math.pi) == pytest.approx(200.0, rel=0.01)
    assert (p.tau_c_m + p.b_m * w_m) / p.k_t == pytest.approx(0.2, rel=0.02)
    i_stall = 12.0 / p.R_ohm
    assert i_stall == pytest.approx(5.5, rel=0.01)
    assert p.K_out * (i_stall - 0.2) == pytest.approx(0.21 * 9.80665, rel=0.01)
    assert p.counts_per_wheel_rev == 3200
    # The maximum-efficiency point (180 RPM: 0.66 A, 22 kg*mm) is not fitted; the model lands within 15 %.
    w_m = 180.0 * p.ratio * 2 * math.pi / 60
    i = (12.0 - p.k_e * w_m) / p.R_ohm
    tau = p.efficiency * p.ratio * (p.k_t * i - p.tau_c_m - p.b_m * w_m)
    assert i == pytest.approx(0.66, rel=0.15)
    assert tau == pytest.approx(0.022 * 9.80665, rel=0.15)


def test_bridge_dead_time_follows_the_current_direction():
    dd = 0.02
    assert bridge_voltage(0.0, 1.0, 12.0, dd) == 0.0
    assert bridge_voltage(1.0, 1.0, 12.0, dd) == 12.0  # no switching at full duty: no dead time
    assert bridge_voltage(-1.0, -1.0, 12.0, dd) == -12.0
    assert bridge_voltage(0.5, 1.0, 12.0, dd) == pytest.approx(12.0 * 0.48)  # with the current: shorter pulse
    assert bridge_voltage(0.5, -1.0, 12.0, dd) == pytest.approx(12.0 * 0.52)  # against it: longer
    assert bridge_voltage(-0.5, -1.0, 12.0, dd) == pytest.approx(-12.0 * 0.48)
    assert bridge_voltage(-0.5, 1.0, 12.0, dd) == pytest.approx(-12.0 * 0.52)
    assert bridge_voltage(0.01, 1.0, 12.0, dd) == 0.0  # the pulse vanishes; it never reverses
    assert bridge_voltage(0.5, 0.0, 12.0, dd) == pytest.approx(6.0)


def test_expm_matches_the_eigen_solution():
    A = np.array([[-2000.0, -500.0], [70.0, -0.3]])
    E = expm(A * 1e-3)
    x0 = np.array([1.0, 2.0])
    ref = _exact_linear(A, np.zeros((2, 1)), np.zeros(1), x0, np.array([1e-3]))[0]
    np.testing.assert_allclose(E @ x0, ref, rtol=1e-10, atol=1e-12)


def test_electrical_step_is_exact_and_respects_the_current_limit():
    """RL with the back-EMF held, against a fine explicit integration; the chopper caps |i|."""
    p = P.replace(dead_time_s=0.0)
    dt = DriveTrain(p, 1)
    tq = [0.0]
    h, w = 1e-3, 5.0
    dt.advance([0.6], [w], h, tq)
    # Fine reference of L di/dt = V - R i - k_e N w.
    v, e = 0.6 * 12.0, p.emf_out * w
    i, area, n = 0.0, 0.0, 100000
    for _ in range(n):
        i += (v - p.R_ohm * i - e) / p.L_H * (h / n)
        area += i * (h / n)
    assert dt.current_A[0] == pytest.approx(i, rel=1e-4)
    assert tq[0] == pytest.approx(p.K_out * area / h, rel=1e-4)
    # Full duty at standstill asks for 5.5 A; the driver holds 5 A from the moment it is reached.
    dt2 = DriveTrain(p, 1)
    for _ in range(20):
        dt2.advance([1.0], [0.0], h, tq)
        assert abs(dt2.current_A[0]) <= p.current_limit_A + 1e-12
        assert abs(dt2.mean_current_A[0]) <= p.current_limit_A + 1e-12
    assert dt2.current_A[0] == pytest.approx(p.current_limit_A)
    # A reversal at speed (back-EMF adding to the supply) is held at -5 A too.
    dt2.advance([-1.0], [20.0], h, tq)
    assert dt2.current_A[0] == pytest.approx(-p.current_limit_A)


def _eq9_speed(J0: float, b0: float, v: float, t: np.ndarray) -> np.ndarray:
    """Eq. 9 with d = 0 from rest: J0 w' + b0 w = v."""
    return v / b0 * (1.0 - np.exp(-b0 / J0 * t))


@pytest.mark.parametrize("duty", [0.3, -0.7])
def test_ideal_wheel_with_this_drive_is_eq9_in_volts(duty):
    """L -> 0, no backlash, no Coulomb friction, no dead time, no current limit: the wheel obeys eq. 9 exactly with
    J0 = J R/(eta N k_t), b0 = b R/(eta N k_t) + N k_e and v = duty * V_s [V]."""
    p = P.replace(L_H=0.0, backlash_rad=0.0, tau_c_m=0.0, dead_time_s=0.0, current_limit_A=1e6)
    J_load, b_load = 0.0079, 0.002  # a wheel with its share of the chassis, and a bearing's friction
    J0, b0 = p.eq9_equivalent(J_load, b_load)
    assert J0 == pytest.approx(
        (J_load + p.efficiency * p.ratio**2 * p.J_m) * p.R_ohm / (p.efficiency * p.ratio * p.k_t))
    assert b0 == pytest.approx(
        (b_load + p.efficiency * p.ratio**2 * p.b_m) * p.R_ohm / (p.efficiency * p.ratio * p.k_t) + p.ratio * p.k_e)
    h = 1e-3
    wheel = LumpedDrive(p, J_load, b_load, h, n=1)
    t = np.arange(1, 1001) * h
    w = np.empty_like(t)
    for k in range(len(t)):
        wheel.step([duty], [0.0])
        w[k] = wheel.omega[0]
    ref = _eq9_speed(J0, b0, duty * p.supply_V, t)
    np.testing.assert_allclose(w, ref, rtol=1e-9, atol=1e-12)
    # ...and the current is the algebraic one, (V - k_e N w)/R.
    assert wheel.current_A[0] == pytest.approx((duty * 12.0 - p.emf_out * w[-1]) / p.R_ohm, rel=1e-9)


def _ideal_plant_and_lumped_drive(L_H: float):
    """The ideal plant (host_sim/plant.py) set to this drive's eq. 9 equivalent, lifted (no ground coupling), with
    no mismatch and no disturbance; and the drive train's lumped wheel with inductance L_H, no backlash, no Coulomb
    friction, no dead time and no current limit."""
    from mwomr.host_sim.plant import Plant

    p = P.replace(L_H=0.0, backlash_rad=0.0, tau_c_m=0.0, dead_time_s=0.0, current_limit_A=1e6)
    J_load, b_load = 0.0079, 0.002
    J0, b0 = p.eq9_equivalent(J_load, b_load)
    cfg = CFG.replace({"robot": {"J0_Vs2_per_rad": J0, "b0_Vs_per_rad": b0},
                       "drive": {"supply_voltage_V": p.supply_V},
                       "plant": {"inertia_scale": 1.0, "friction_scale": 1.0, "wheel_spread": 0.0,
                                 "drive_gain_scale": 1.0, "wheels_on_ground": False}})
    plant = Plant(cfg, seed=3)
    wheel = LumpedDrive(p.replace(L_H=L_H), J_load, b_load, float(cfg.loop.period_s) / 10, n=4)
    return plant, wheel


@pytest.mark.parametrize("L_H,max_rel_gap", [(0.0, 1e-9), (1.1e-3, None)])
def test_the_ideal_plant_is_this_drive_trains_limit_L_to_0(L_H, max_rel_gap):
    """The ideal plant is eq. 9 in volts. The shared drive train reduces to it as L -> 0 (no backlash, no Coulomb
    friction): the same duties, a different sequence on every wheel, give the same wheel speeds to 1e-9. With the
    motor's real L = 1.1 mH the two differ measurably, so the comparison can fail."""
    plant, wheel = _ideal_plant_and_lumped_drive(L_H)
    rng = np.random.default_rng(7)
    duties = rng.uniform(-1.0, 1.0, size=(400, 4)).repeat(5, axis=0)  # held 5 ms each
    gap, scale = 0.0, 0.0
    for d in duties:
        plant.step(list(d))
        for _ in range(10):
            wheel.step(list(d), [0.0] * 4)
        gap = max(gap, max(abs(a - b) for a, b in zip(plant.omega, wheel.omega)))
        scale = max(scale, max(abs(a) for a in plant.omega))
    assert scale > 1.0  # the wheels did move
    if max_rel_gap is not None:
        assert gap / scale < max_rel_gap
    else:
        assert gap / scale > 1e-4


def test_small_inductance_tends_to_eq9():
    """With L > 0 the response lags eq. 9 by about L/R; the gap shrinks with L (the limit, not a special case)."""
    J_load, b_load = 0.0079, 0.0
    gaps = []
    for L in (1e-3, 1e-4, 1e-5):
        p = P.replace(L_H=L, backlash_rad=0.0, tau_c_m=0.0, dead_time_s=0.0, current_limit_A=1e6)
        J0, b0 = p.replace(L_H=0.0).eq9_equivalent(J_load, b_load)
        wheel = LumpedDrive(p, J_load, b_load, 1e-4, n=1)
        t = np.arange(1, 5001) * 1e-4
        w = np.empty_like(t)
        for k in range(len(t)):
            wheel.step([0.5], [0.0])
            w[k] = wheel.omega[0]
        ref = _eq9_speed(J0, b0, 6.0, t)
        gaps.append(np.abs(w - ref).max() / ref[-1])
    assert gaps[0] > gaps[1] > gaps[2]
    assert gaps[2] < 1e-3


def test_current_mode_is_eq9_in_torque_units():
    """A current-mode driver within its voltage limit: J w' + b w = eta N k_t i*, i.e. eq. 9 with v in N*m."""
    p = P.replace(mode="current", backlash_rad=0.0, tau_c_m=0.0, current_loop_hz=1e5)
    J_load = 0.0079
    J0, b0 = p.eq9_equivalent(J_load, 0.0)
    assert J0 == pytest.approx(J_load + p.J_rotor_out) and b0 == pytest.approx(p.b_out)
    wheel = LumpedDrive(p, J_load, 0.0, 1e-3, n=1)
    duty = 0.2
    t = np.arange(1, 301) * 1e-3
    w = np.empty_like(t)
    for k in range(len(t)):
        wheel.step([duty], [0.0])
        w[k] = wheel.omega[0]
    ref = _eq9_speed(J0, b0, duty * p.full_command, t)
    # The 1.6 us current loop lags a little; the voltage needed stays below 12 V over this window.
    np.testing.assert_allclose(w, ref, rtol=2e-3)
    assert p.R_ohm * wheel.current_A[0] + p.emf_out * w[-1] < p.supply_V


def test_lumped_step_with_inductance_and_coulomb_matches_the_analytic_solution():
    """Full drive (L, Coulomb, dead time) from rest: the linear ODE [i, w] solved in closed form."""
    p = P.replace(backlash_rad=0.0)
    J_load = 4.6e-4  # a lifted wheel
    J = J_load + p.J_rotor_out
    b = p.b_out
    h = 1e-3
    wheel = LumpedDrive(p, J_load, 0.0, h, n=1)
    duty = 0.5
    t = np.arange(1, 401) * h
    sim = np.empty((len(t), 2))
    for k in range(len(t)):
        wheel.step([duty], [0.0])
        sim[k] = wheel.current_A[0], wheel.omega[0]
    A = np.array([[-p.R_ohm / p.L_H, -p.emf_out / p.L_H], [p.K_out / J, -b / J]])
    B = np.array([[1.0 / p.L_H, 0.0], [0.0, 1.0 / J]])
    v = 12.0 * (duty - p.dead_duty)  # the current is positive throughout
    ref = _exact_linear(A, B, np.array([v, -p.tau_c_out]), np.zeros(2), t)
    # The first sub-step starts at rest where Coulomb friction holds what it can: a 1 ms offset at most.
    np.testing.assert_allclose(sim[5:, 1], ref[5:, 1], rtol=0.01, atol=0.01 * ref[-1, 1])
    assert sim[-1, 0] == pytest.approx(ref[-1, 0], rel=0.01)


def test_backlash_delays_the_wheel_and_conserves_momentum_on_engagement():
    p = P.replace(tau_c_m=0.0, dead_time_s=0.0)
    J_load = 0.0079
    wheel = LumpedDrive(p, J_load, 0.0, 1e-4, n=1)
    assert not wheel.engaged[0]
    moved_at = None
    for k in range(2000):
        before = (p.J_rotor_out * wheel.omega_rotor[0] + J_load * wheel.omega[0])
        engaged_before = wheel.engaged[0]
        wheel.step([0.5], [0.0])
        if wheel.engaged[0] and not engaged_before:
            moved_at = k
            # The impact changes no momentum (only the drive's impulse over the sub-step).
            after = (p.J_rotor_out * wheel.omega_rotor[0] + J_load * wheel.omega[0])
            assert after == pytest.approx(before, rel=0.05)
            assert wheel.omega[0] == wheel.omega_rotor[0]
            break
        assert wheel.omega[0] == 0.0  # the wheel waits while the rotor crosses the play
    assert moved_at is not None and moved_at > 10
    assert wheel.theta_rotor[0] - wheel.theta[0] == pytest.approx(0.5 * p.backlash_rad)
    # Reversing the drive opens the play again and closes it on the other side.
    for _ in range(3000):
        wheel.step([-0.5], [0.0])
    assert wheel.engaged[0]
    assert wheel.theta_rotor[0] - wheel.theta[0] == pytest.approx(-0.5 * p.backlash_rad)
    assert wheel.omega[0] < 0.0


def test_lumped_drive_is_allocation_light():
    """After the first steps (the exact maps are cached), a step allocates no new maps."""
    wheel = LumpedDrive(P, 0.0079, 0.0, 1e-3, n=4)
    for _ in range(200):
        wheel.step([0.3, -0.3, 0.9, -1.0], [0.0, 0.1, -0.1, 0.0])
    n_maps = len(wheel._maps)
    for _ in range(200):
        wheel.step([0.3, -0.3, 0.9, -1.0], [0.0, 0.1, -0.1, 0.0])
    assert len(wheel._maps) == n_maps <= 4


@pytest.mark.parametrize("duty", [0.5, -0.3])
def test_current_mode_tracks_its_set_point_with_the_loops_first_order_lag(duty):
    """drivetrain.mode = "current": i* = D * I_lim, reached as 1 - exp(-t / tau) with tau = 1 / (2 pi f_loop)
    while the supply suffices (at rest, R i* is well inside V_s)."""
    p = P.replace(mode="current")
    dt = DriveTrain(p, n=1)
    h, tau = 1e-4, 1.0 / (2.0 * math.pi * p.current_loop_hz)
    out = [0.0]
    i_set = duty * p.current_limit_A
    for m in range(1, 31):
        dt.advance([duty], [0.0], h, out)
        assert dt.current_A[0] == pytest.approx(i_set * (1.0 - math.exp(-m * h / tau)), rel=1e-9, abs=1e-12)


@pytest.mark.parametrize("duty,want_A", [(1.0, "limit"), (0.2, "ohm"), (-1.0, "-limit")])
def test_without_inductance_the_current_is_ohms_law_clipped_at_the_limit(duty, want_A):
    p = P.replace(L_H=0.0)
    dt = DriveTrain(p, n=1)
    out = [0.0]
    dt.advance([duty], [0.0], 1e-4, out)
    ohm = bridge_voltage(duty, 0.0, p.supply_V, p.dead_duty) / p.R_ohm
    assert abs(p.supply_V / p.R_ohm) > p.current_limit_A > abs(ohm if want_A == "ohm" else 0.0)
    want = {"limit": p.current_limit_A, "-limit": -p.current_limit_A, "ohm": ohm}[want_A]
    assert dt.current_A[0] == pytest.approx(want, rel=1e-12)
    assert out[0] == pytest.approx(p.K_out * want, rel=1e-12)


@pytest.mark.parametrize("piece,duty", [("rl", 0.3), ("r0", 0.3), ("cm", 0.3), ("rl", 1.0), ("r0", 1.0)])
def test_the_lumped_drives_angle_is_the_integral_of_its_speed(piece, duty):
    """Each exact map (with inductance, without it, the current loop) advances the angle by the speed's
    integral: per 0.1 ms sub-step the trapezoid of the end speeds to within 1e-6 rad (measured here: at most
    4.4e-8 rad, over 400 sub-steps from rest at duty 0.3, engaged, no backlash; at duty 1 the chopper's piece runs
    too); without inductance and inside the limit the mean current is Ohm's law with the step's mean back-EMF,
    (v - E dtheta / h) / R."""
    p = {"rl": P, "r0": P.replace(L_H=0.0), "cm": P.replace(mode="current")}[piece].replace(backlash_rad=0.0)
    h = 1e-4
    d = LumpedDrive(p, 2e-3, 1e-4, h, n=1)
    for _ in range(400):
        th0, w0 = d.theta[0], d.omega[0]
        d.step([duty], [0.0])
        dth = d.theta[0] - th0
        assert dth == pytest.approx(0.5 * h * (w0 + d.omega[0]), abs=1e-6)
        if piece == "r0" and abs(d.current_A[0]) < p.current_limit_A:
            assert d.torque[0] == pytest.approx(p.K_out * (d.voltage_V[0] - p.emf_out * dth / h) / p.R_ohm,
                                                rel=1e-9)
    assert d.theta[0] > 0.04  # it moved: about 0.05 rad in the 40 ms

def test_at_the_current_limit_the_speed_follows_the_viscous_first_order_response():
    """Duty 1 without inductance against a heavy viscous load (2 N*m*s/rad): the back-EMF never brings Ohm's
    current below the 5 A limit, so the chopper holds it and J w' = K I_lim - tau_c - b w: w approaches
    (K I_lim - tau_c) / b with the time constant J / b (to 1 %: the first sub-step starts with no current)."""
    p = P.replace(L_H=0.0, backlash_rad=0.0)
    J_load, b_load, h = 2e-3, 2.0, 1e-4
    d = LumpedDrive(p, J_load, b_load, h, n=1)
    for _ in range(400):
        d.step([1.0], [0.0])
        assert d.current_A[0] == p.current_limit_A
    J, b = p.J_rotor_out + J_load, p.b_out + b_load
    w_inf = (p.K_out * p.current_limit_A - p.tau_c_out) / b
    assert d.omega[0] == pytest.approx(w_inf * (1.0 - math.exp(-b * 400 * h / J)), rel=1e-2)

def test_a_coasting_drive_stops_once_and_stays_stopped():
    """Duty 0 after a spin-up: the bridge brakes and Coulomb friction stops the rotor in finite time. The speed
    does not reverse on the way (a braked speed that would cross zero in a sub-step stops there), and at rest
    friction holds it: within 1e-5 rad/s from then on (measured: a residual +-6.5e-7 rad/s, because the stick
    rule weighs the previous sub-step's current; a lost stick rule or stop leaves 2.5e-4 to 5e-4 rad/s)."""
    p = P.replace(L_H=0.0, backlash_rad=0.0)
    d = LumpedDrive(p, 2e-3, 1e-4, 1e-4, n=1)
    for _ in range(400):
        d.step([0.3], [0.0])
    assert d.omega[0] > 1.0
    ws = []
    for _ in range(4000):
        d.step([0.0], [0.0])
        ws.append(d.omega[0])
    assert min(ws) > -1e-5 and max(abs(w) for w in ws[-1000:]) < 1e-5

@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.lists(st.floats(-1.3, 1.3), min_size=4, max_size=4),
                          st.lists(st.floats(-40.0, 40.0), min_size=4, max_size=4)), min_size=1, max_size=30),
       st.sampled_from([1e-3, 2.5e-4]))
def test_the_inline_voltage_step_is_the_rolled_one_bit_for_bit(steps, h):
    """DriveTrain.advance steps voltage-mode channels with an inductance inline; every channel also has the
    rolled path (_rolled: bridge_voltage, then _step_voltage or the current mode). Four unlike channels (nominal,
    a 0.4 Ohm motor that reaches the 5 A limit, L = 0, current mode) under random duties (beyond +-1 too) and
    speeds: currents, means, voltages and torques equal to the last bit."""
    ps = (P, P.replace(R_ohm=0.4, k_t=0.02, k_e=0.02), P.replace(L_H=0.0), P.replace(mode="current"))
    fast, ref = DriveTrain(ps, 4), DriveTrain(ps, 4)
    tq = [0.0] * 4
    for duties, omegas in steps:
        fast.advance(duties, omegas, h, tq)
        if ref._h != h:
            ref._prepare(h)
        for k in range(4):
            d = min(1.0, max(-1.0, duties[k]))
            i1, im, v = ref._rolled(k, d, ref.current_A[k], ref._emf[k] * omegas[k], h)
            ref.current_A[k], ref.mean_current_A[k], ref.voltage_V[k] = i1, im, v
            assert tq[k] == ref._K[k] * im
        assert (fast.current_A, fast.mean_current_A, fast.voltage_V) == (
            ref.current_A, ref.mean_current_A, ref.voltage_V)


def test_the_inline_step_meets_the_current_limit():
    """The random test's 0.4 Ohm channel is not idle: at full duty from rest its current reaches the 5 A limit, the
    case the inline path hands to _step_voltage."""
    dt = DriveTrain(P.replace(R_ohm=0.4, k_t=0.02, k_e=0.02), 1)
    tq = [0.0]
    for _ in range(5):
        dt.advance([1.0], [0.0], 1e-3, tq)
    assert dt.current_A[0] == P.current_limit_A


# Mutants no test can kill (cosmic-ray, tools/mutation/drivetrain.toml; tests/mutants.py).
EQUIVALENT_MUTANTS = [
    ("if -lim <= i1 <= lim and -lim <= i0 <= lim:",
     "if -lim <= i1 <= lim and -lim <= i0 != lim:",
     ("only i0 == lim differs, and from there the chopper branch computes the same step: the decay from the "
      "limit (target = lim = i0) is the unclipped formula, and a drive that holds it gives i1 = lim either way")),
]


def test_equivalent_mutants_name_lines_of_drivetrain() -> None:
    from mutants import check_equivalents

    check_equivalents("host_sim/drivetrain.py", EQUIVALENT_MUTANTS)
