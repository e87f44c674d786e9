"""The drive train's backlash against its analytic pieces (mutation testing, issue 25: tools/mutation/drivetrain.toml):
the wheel's free coast inside the play with no viscous load, which is motion at constant acceleration, and the rule
that opens the play, the sign of the gear torque that would make both sides accelerate together."""

from __future__ import annotations

import pytest

from mwomr.host_sim.drivetrain import DriveParams, LumpedDrive
from mwomr.tools.runs.config import load_full_config

P = DriveParams.from_config(load_full_config(None))
J_LOAD = 0.0079  # [kg*m^2] a wheel's share of the chassis, as in tests/host_sim/test_drivetrain.py


@pytest.mark.parametrize("w0, tau_ext", [(0.8, 0.05), (-0.5, 0.02), (0.3, -0.04), (0.0, 0.03)])
def test_inside_the_play_a_load_without_viscous_friction_coasts_at_constant_acceleration(w0, tau_ext):
    """b_load = 0: J w' = -tau_ext, so w(t) = w0 + f t / J and theta(t) = w0 t + f t^2 / (2 J) with f = -tau_ext,
    exactly, step after step, while the rotor (duty 0, at rest, held by its Coulomb friction) waits. The span is
    kept inside the half play so that the gap never closes."""
    assert P.backlash_rad > 0.0
    h = 1e-4  # [s] sub-step
    d = LumpedDrive(P, J_LOAD, 0.0, h, n=1)
    assert not d.engaged[0]
    d.omega[0] = w0
    f = -tau_ext
    hg = 0.5 * P.backlash_rad
    n = 0
    for k in range(1, 400):
        t = k * h
        th_want = w0 * t + 0.5 * f * t * t / J_LOAD
        if abs(th_want) > 0.5 * hg:
            break
        d.step([0.0], [tau_ext])
        n = k
        assert not d.engaged[0]
        assert d.omega_rotor[0] == 0.0 and d.theta_rotor[0] == 0.0
        assert d.omega[0] == pytest.approx(w0 + f * t / J_LOAD, rel=1e-12, abs=1e-15)
        assert d.theta[0] == pytest.approx(th_want, rel=1e-9, abs=1e-15)
    assert n >= 20, "the coast left the play too soon to test anything"
    # One step alone, from the state reached: the constant-acceleration increment w h + f h^2 / (2 J).
    w, th = d.omega[0], d.theta[0]
    d.step([0.0], [tau_ext])
    assert d.theta[0] - th == pytest.approx(w * h + f * h * h / (2.0 * J_LOAD), rel=1e-9, abs=1e-18)


def _engaged(side: float, w: float, torque: float, b_load: float) -> LumpedDrive:
    """A channel engaged on ``side`` (+1: rotor ahead, -1: behind) at speed ``w`` [rad/s], with ``torque`` [N*m]
    the last step's electromagnetic torque at the output."""
    d = LumpedDrive(P.replace(tau_c_m=0.0), J_LOAD, b_load, 1e-4, n=1)
    d.engaged[0] = True
    d.omega[0] = d.omega_rotor[0] = w
    d.theta[0] = 0.0
    d.theta_rotor[0] = side * 0.5 * P.backlash_rad
    d.torque[0] = torque
    return d


@pytest.mark.parametrize("side", [1.0, -1.0])
@pytest.mark.parametrize("w", [12.0, 3.0, -7.0])
@pytest.mark.parametrize("b_load", [0.0, 2e-3])
def test_the_play_opens_exactly_where_the_gear_torque_changes_sign(side, w, b_load):
    """Engaged, the rotor side alone accelerates at f_r / J_r with f_r = torque - b_out w (no Coulomb friction
    here) and the load side at f_l / J_l with f_l = -b_load w - tau_ext. Both accelerate together when the gears
    pass (J_l f_r - J_r f_l) / (J_r + J_l); the play opens when that torque would pull the teeth apart (negative
    with the rotor ahead, positive behind). So the threshold load torque is tau* = -b_load w - (J_l / J_r) f_r: a
    little to one side of it keeps the mesh, a little to the other side opens it."""
    Jr = P.J_rotor_out
    torque = 0.05 * side  # [N*m] the motor drives towards the engaged side
    f_r = torque - P.b_out * w
    tau_star = -b_load * w - (J_LOAD / Jr) * f_r
    eps = 1e-6 * max(1.0, abs(tau_star))
    # Rotor ahead (+): the mesh holds while the gear torque is >= 0, i.e. for tau_ext >= tau*.
    keeps, opens = (tau_star + eps, tau_star - eps) if side > 0 else (tau_star - eps, tau_star + eps)
    d = _engaged(side, w, torque, b_load)
    d._maybe_disengage(0, keeps)
    assert d.engaged[0], f"tau_ext {keeps} on the mesh's side of tau* = {tau_star}"
    d = _engaged(side, w, torque, b_load)
    d._maybe_disengage(0, opens)
    assert not d.engaged[0], f"tau_ext {opens} beyond tau* = {tau_star}"


def test_the_rotors_viscous_friction_moves_the_opening_threshold():
    """The rotor's own viscous load b_out w is part of f_r: at 12 rad/s it shifts tau* by (J_l / J_r) b_out w,
    which is far more than the bracket above; against a rule without it the two bracketing torques would both keep
    the mesh (or both open it)."""
    w = 12.0
    shift = (J_LOAD / P.J_rotor_out) * P.b_out * w
    assert P.b_out > 0.0 and shift > 1e-3
    torque = 0.05
    tau_star = -(J_LOAD / P.J_rotor_out) * (torque - P.b_out * w)
    # Between the threshold with and without the viscous term: the mesh opens (with the term, this is below tau*).
    between = tau_star - 0.5 * shift
    d = _engaged(1.0, w, torque, 0.0)
    d._maybe_disengage(0, between)
    assert not d.engaged[0]
