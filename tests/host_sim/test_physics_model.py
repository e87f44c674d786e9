"""host_sim/physics/model.py: what the MJCF gives the chassis, read from the model text (mutation testing,
tools/mutation/physics_model.toml, found the roll and pitch inertias unchecked; the closed-loop tests are in
tests/host_sim/test_physics_plant.py)."""

from __future__ import annotations

import hashlib
import re

import pytest

pytest.importorskip("mujoco", reason="the physics world needs mujoco (mwomr[physics])")

from mwomr.host_sim.drivetrain import DriveParams
from mwomr.host_sim.physics.model import build_mjcf
from mwomr.host_sim.variation import draw_robot
from mwomr.tools.runs.config import load_full_config


@pytest.mark.parametrize("a_m,b_m", [(0.25, 0.2), (0.15, 0.3)])
def test_the_chassis_roll_and_pitch_inertias_split_its_yaw_inertia_by_the_wheelbase(a_m, b_m):
    """A plate of sides l_x = 2 b and l_y = 2 a (plus a 0.1 m thickness): I_xx : I_yy = l_y^2 : l_x^2, and
    I_xx + I_yy = I_zz (the perpendicular-axis theorem) plus twice the thickness term m 0.1^2 / 12."""
    cfg = load_full_config(None).replace({"robot": {"a_m": a_m, "b_m": b_m}, "variation": {"enabled": False}})
    xml, _layout = build_mjcf(cfg)
    m = re.search(r'<inertial pos="[^"]*" mass="([^"]+)" diaginertia="([^"]+) ([^"]+) ([^"]+)"/>', xml)
    assert m is not None, xml[:2000]
    mass, ixx, iyy, izz = (float(v) for v in m.groups())
    thick = mass * 0.1**2 / 12.0
    lx, ly = 2.0 * b_m, 2.0 * a_m
    assert (ixx - thick) / (iyy - thick) == pytest.approx(ly**2 / lx**2, rel=1e-6)
    assert ixx + iyy == pytest.approx(izz + 2.0 * thick, rel=1e-6)


def test_the_chassis_mass_sits_at_its_height_its_box_between_the_wheels_and_the_floor_is_critically_damped():
    """The chassis' centre of mass at physics.com_height_m above the floor (the body sits at the axle height r),
    its collision box centred between the wheels, and the floor contact critically damped (MuJoCo solref
    = (time constant, damping ratio 1))."""
    cfg = load_full_config(None).replace({"variation": {"enabled": False}})
    xml, _layout = build_mjcf(cfg)
    r, ph = float(cfg.robot.r_m), cfg.physics
    com = re.search(r'<body name="chassis"[^>]*>\s*(?:<freejoint[^>]*/>\s*)?<inertial pos="\S+ \S+ ([^"]+)" mass=', xml)
    assert com is not None and float(com.group(1)) == pytest.approx(float(ph.com_height_m) - r, abs=1e-12)
    box = re.search(r'<geom name="chassis_box" type="box" size="[^"]+" pos="([^"]+)"', xml)
    assert box is not None and [float(v) for v in box.group(1).split()][:2] == [0.0, 0.0]
    floor = re.search(r'<geom name="floor"[^>]* solref="([^"]+) ([^"]+)"', xml)
    assert floor is not None
    assert (float(floor.group(1)), float(floor.group(2))) == pytest.approx((float(ph.contact_timeconst_s), 1.0))

def _mjcf_cases() -> dict[str, str]:
    cfg = load_full_config(None).replace({"plant": {"model": "mujoco"}})
    dp = DriveParams.from_config(cfg)
    rob = draw_robot(cfg, 7, dp)
    plain = cfg.replace({"gearbox": {"backlash_rad": 0.0}, "physics": {"roller_count": 8}})
    return {
        "nominal": build_mjcf(cfg)[0],
        "lifted": build_mjcf(cfg, lifted=True)[0],
        "no_backlash_8_rollers": build_mjcf(plain)[0],
        "seed7_draw": build_mjcf(cfg, drive=dp, robot=rob, drives=rob.drive_params(dp))[0],
    }


#: SHA-256 of each case's MJCF text as the single 134-line build_mjcf wrote it (commit ed0b8c3), before it was
#: split into named steps: the split must not change one byte.
MJCF_SHA256 = {
    "nominal": "cc2709d866853fedfc948503614aff3a53ca7b61019e3ab560972a141307ed34",
    "lifted": "bc00c8c65508df78e77ca757c0edd1bc3eb503d713671c92cebdca09fe6389ef",
    "no_backlash_8_rollers": "59559201f51e5dff4439c078ed6f669d3743c3997abe15be9206bcd813b3dad5",
    "seed7_draw": "e2282ab96923dda563da0e05c38c7264bf896ef1b5f73492f1a3fa8f639673f6",
}


def test_the_mjcf_text_is_byte_for_byte_the_recorded_one():
    """On the floor and lifted, with and without backlash, with 12 and 8 rollers, nominal and a seed's draw of
    per-wheel friction and motors: the text hashes to the recorded figure (a change of the model must say why
    here)."""
    got = {name: hashlib.sha256(xml.encode()).hexdigest() for name, xml in _mjcf_cases().items()}
    assert got == MJCF_SHA256


# Mutants no test can kill (cosmic-ray, tools/mutation/physics_model.toml; tests/mutants.py).
EQUIVALENT_MUTANTS = [
    ('_FLOOR_AFFINITY = _ROLLER_TYPE | _CHASSIS_TYPE',
     '_FLOOR_AFFINITY = _ROLLER_TYPE + _CHASSIS_TYPE',
     "_ROLLER_TYPE = 2 and _CHASSIS_TYPE = 4 are distinct single bits: their sum is their bitwise or"),
    ('def build_mjcf(cfg: Any, lifted: bool | None = None, drive: DriveParams | None = None,',
     'def build_mjcf(cfg: Any, lifted: bool << None = None, drive: DriveParams | None = None,',
     "an annotation: the module has `from __future__ import annotations`, so annotations are never evaluated"),
]


def test_equivalent_mutants_name_lines_of_model() -> None:
    from mutants import check_equivalents

    check_equivalents("host_sim/physics/model.py", EQUIVALENT_MUTANTS)
