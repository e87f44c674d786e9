"""The MuJoCo plant's pieces that the second mutation sample (issue 25, seed 26: tools/mutation/physics_plant.toml)
found untested: the heading of a tilted chassis, the default start pose, and the settling step feeding every
wheel's speed to the drive train; with the survivors no test can kill and why."""

from __future__ import annotations

import math

import pytest

pytest.importorskip("mujoco")

from mwomr.host_sim.physics.plant import MujocoPlant, _yaw
from mwomr.tools.runs.config import load_full_config

CFG = load_full_config(None)


def _quat_zyx(psi: float, theta: float, phi: float) -> tuple[float, float, float, float]:
    """(w, x, y, z) of the rotation yaw psi, then pitch theta, then roll phi (intrinsic z-y'-x'')."""
    cy, sy = math.cos(0.5 * psi), math.sin(0.5 * psi)
    cp, sp = math.cos(0.5 * theta), math.sin(0.5 * theta)
    cr, sr = math.cos(0.5 * phi), math.sin(0.5 * phi)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy)


@pytest.mark.parametrize("psi", [0.0, 0.7, -2.0, 3.0])
@pytest.mark.parametrize("theta, phi", [(0.0, 0.0), (0.2, 0.0), (0.0, -0.15), (0.3, 0.25)])
def test_the_heading_of_a_tilted_chassis_is_its_yaw_angle(psi, theta, phi):
    """A chassis pitched or rolled on the floor (settling, a bump) has the heading of its yaw angle: the body x
    axis projected on the floor points at psi, whatever the tilt (|pitch| < 90 deg)."""
    qw, qx, qy, qz = _quat_zyx(psi, theta, phi)
    assert _yaw(qw, qx, qy, qz) == pytest.approx(psi, abs=1e-12)


def test_the_default_start_is_the_origin_facing_x():
    plant = MujocoPlant(CFG, settle_s=0.0)
    assert plant.pose == [0.0, 0.0, 0.0]
    q = plant.data.qpos
    assert (q[0], q[1]) == (0.0, 0.0)


def test_the_settling_step_gives_the_drive_train_every_wheels_speed():
    plant = MujocoPlant(CFG, settle_s=0.0)
    qv = plant.data.qvel
    for i, dof in enumerate(plant._drive_dof):
        qv[dof] = 1.0 + i  # [rad/s] a different speed on each drive joint
    want = [float(qv[dof]) for dof in plant._drive_dof]
    plant._substep([0.0, 0.0, 0.0, 0.0])
    assert plant._w_drive == want


# Mutants no test can kill (cosmic-ray, tools/mutation/physics_plant.toml; tests/mutants.py).
_FOUR = ("a per-wheel buffer of the four channels: every loop that writes or reads it runs over range(4) (the drive "
         "train's advance over its 4 channels), so a fifth entry is never touched")
EQUIVALENT_MUTANTS = [
    ("self._tq = [0.0] * 4", "self._tq = [0.0] * 5", _FOUR),
    ("self._v_sum = [0.0] * 4", "self._v_sum = [0.0] * 5", _FOUR),
    ("if settle_s > 0.0:", "if settle_s != 0.0:",
     "only a negative settle_s differs: no sub-step runs (range of a negative count) and the chassis is placed "
     "again at the same pose keeping its height, which changes nothing: measured, qpos bit-identical at headings "
     "0, 0.3, 1.0 and -2.5 rad"),
    ("q[3], q[4], q[5], q[6] = math.cos(0.5 * psi), 0.0, 0.0, math.sin(0.5 * psi)",
     "q[3], q[4], q[ 4], q[6] = math.cos(0.5 * psi), 0.0, 0.0, math.sin(0.5 * psi)",
     "_place without keep_height runs once, on fresh data whose free joint's quaternion is the MJCF's identity "
     "(1, 0, 0, 0): q[5] is 0 already, so not writing it changes nothing"),
]


def test_equivalent_mutants_name_lines_of_the_physics_plant() -> None:
    from mutants import check_equivalents

    check_equivalents("host_sim/physics/plant.py", EQUIVALENT_MUTANTS)
