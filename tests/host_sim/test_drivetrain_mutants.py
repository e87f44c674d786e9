"""The drive train's pieces that the second mutation sample (issue 25, seed 26: tools/mutation/drivetrain.toml) found
untested: the H-bridge's duty clamp at the top, the current loop's response to a load torque, and the mean current
behind the torque a current-mode step reports."""

from __future__ import annotations

import math

import pytest

from mwomr.host_sim.drivetrain import DriveParams, LumpedDrive, bridge_voltage
from mwomr.tools.runs.config import load_full_config

P = DriveParams.from_config(load_full_config(None))
J_LOAD = 0.0079  # [kg*m^2] a wheel's share of the chassis, as in tests/host_sim/test_drivetrain.py


def test_a_duty_lengthened_past_one_by_the_dead_time_is_the_full_supply():
    """Current against the commanded direction lengthens the on-pulse by the dead time; near full duty that goes
    past 1 and is clamped to it: the whole supply, not more and not nothing."""
    assert bridge_voltage(0.99, -1.0, 12.0, 0.05) == 12.0
    assert bridge_voltage(-0.99, 1.0, 12.0, 0.05) == -12.0
    assert bridge_voltage(0.9, -1.0, 12.0, 0.05) == pytest.approx(12.0 * 0.95)


def test_in_current_mode_a_load_torque_leaves_the_current_alone_and_brakes_the_rotor_exactly():
    """Current mode, set-point 0 from rest: the current loop's state stays at 0 whatever the load does, and the
    engaged wheel obeys J w' = -b w - tau_ext, so w(t) = -(tau_ext / b) (1 - exp(-b t / J)), J = J_rotor + J_load,
    b = b_out (no Coulomb friction, no backlash)."""
    p = P.replace(mode="current", backlash_rad=0.0, tau_c_m=0.0)
    h, tau = 1e-4, 0.02  # [s], [N*m]
    d = LumpedDrive(p, J_LOAD, 0.0, h, n=1)
    J, b = p.J_rotor_out + J_LOAD, p.b_out
    assert b > 0.0
    for k in range(1, 201):
        d.step([0.0], [tau])
        t = k * h
        assert d.current_A[0] == pytest.approx(0.0, abs=1e-12)
        assert d.omega[0] == pytest.approx(-(tau / b) * (1.0 - math.exp(-b * t / J)), rel=1e-9)


def test_a_current_mode_step_reports_the_torque_of_its_mean_current():
    """torque = K_out times the step's mean current, (i0 + i1) / 2 on the current loop's exact piece."""
    p = P.replace(mode="current", backlash_rad=0.0, tau_c_m=0.0)
    d = LumpedDrive(p, J_LOAD, 0.0, 1e-4, n=1)
    i0 = 0.0
    for _ in range(10):  # the loop's first 1 ms: the current still rising towards its set-point
        d.step([0.3], [0.0])
        i1 = d.current_A[0]
        assert i0 < i1 < 0.3 * p.current_limit_A
        assert d.torque[0] == pytest.approx(p.K_out * 0.5 * (i0 + i1), rel=1e-12)
        i0 = i1


# Mutants no test can kill (cosmic-ray, tools/mutation/drivetrain.toml; tests/mutants.py).
_L_NONNEGATIVE = ("an inductance is never negative (host_sim/params.toml: L/R = 0.5 ms, and 0 is the algebraic "
                  "limit), and for L >= 0, > 0 and != 0 are the same test")
EQUIVALENT_MUTANTS = [
    ('if self.mode == "voltage":', 'if self.mode >= "voltage":',
     'the mode is "voltage" or "current" (the configuration\'s Literal), and "current" >= "voltage" is False as '
     '"current" == "voltage" is'),
    ("self._gc = [0.0] * n", "self._gc = [ 1.0] * n",
     "the initial value is never read: _h starts at -1.0, so the first advance calls _prepare, which writes every "
     "_gc[k] before the loop reads it"),
    ('self._fast = [q.mode == "voltage" and q.L_H > 0.0 for q in ps]',
     'self._fast = [q.mode == "voltage" and q.L_H != 0.0 for q in ps]', _L_NONNEGATIVE),
    ("if tau_e > 0.0:", "if tau_e != 0.0:", "tau_e = L / R with R > 0: " + _L_NONNEGATIVE),
]


def test_equivalent_mutants_name_lines_of_drivetrain() -> None:
    from mutants import check_equivalents

    check_equivalents("host_sim/drivetrain.py", EQUIVALENT_MUTANTS)
