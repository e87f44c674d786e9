"""host_sim/physics/model.py: what the MJCF gives the chassis, read from the model text (mutation testing,
tools/mutation/physics_model.toml, found the roll and pitch inertias unchecked; the closed-loop tests are in
tests/host_sim/test_physics_plant.py)."""

from __future__ import annotations

import hashlib
import re

import numpy as np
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


#: SHA-256 of each case's MJCF text, recorded when build_mjcf was split into named steps (the split changed no
#: byte: the single 134-line function's text of commit ed0b8c3 hashed the same) and then given explicit contact
#: pairs (``FILTER_SHA256`` is the text before, which :func:`_as_filtered` recovers).
MJCF_SHA256 = {
    "nominal": "977495d2650c854af6a7b69bba56bd995cca22429f2cff0f3b0c626d651ca7ca",
    "lifted": "9aa225e35349e14d07326618973be769c1c0bb3392bedf7c17031443b772842f",
    "no_backlash_8_rollers": "f78b327e892b159a5021dca4fc24f34917737c1462ae0673ffd0401555ed810a",
    "seed7_draw": "28c8cc90b9321e2137609a10e34e312b4fbe7a5483357f8117e933058cac489f",
}
#: The same cases at commit ed0b8c3, where MuJoCo's contype/conaffinity filter chose the colliding geoms.
FILTER_SHA256 = {
    "nominal": "cc2709d866853fedfc948503614aff3a53ca7b61019e3ab560972a141307ed34",
    "lifted": "bc00c8c65508df78e77ca757c0edd1bc3eb503d713671c92cebdca09fe6389ef",
    "no_backlash_8_rollers": "59559201f51e5dff4439c078ed6f669d3743c3997abe15be9206bcd813b3dad5",
    "seed7_draw": "e2282ab96923dda563da0e05c38c7264bf896ef1b5f73492f1a3fa8f639673f6",
}


def _as_filtered(xml: str) -> str:
    """The model with explicit pairs turned back into the one where MuJoCo's filter picks the colliding geoms:
    rollers contype 2, the chassis box 4, the floor's affinity 6, no <contact> block, unnamed roller geoms."""
    xml = re.sub(r"  <contact>\n.*?  </contact>\n", "", xml, flags=re.S)
    xml = re.sub(r'<geom name="roller\d+_\d+_geom" type="ellipsoid" (size="[^"]+") (mass="[^"]+") '
                 r'contype="0" conaffinity="0"', r'<geom type="ellipsoid" \1 \2 contype="2" conaffinity="0"', xml)
    xml = re.sub(r'(<geom name="chassis_box" [^>]*) contype="0"', r'\1 contype="4"', xml)
    return re.sub(r'(<geom name="floor" [^>]*) conaffinity="0"', r'\1 conaffinity="6"', xml)


def test_the_mjcf_text_is_byte_for_byte_the_recorded_one():
    """On the floor and lifted, with and without backlash, with 12 and 8 rollers, nominal and a seed's draw of
    per-wheel friction and motors: the text hashes to the recorded figure (a change of the model must say why
    here)."""
    got = {name: hashlib.sha256(xml.encode()).hexdigest() for name, xml in _mjcf_cases().items()}
    assert got == MJCF_SHA256


def test_the_explicit_pairs_are_the_filtered_model_and_nothing_else():
    """Undoing the pairs gives back the text of ed0b8c3 byte for byte: the pairs changed nothing else."""
    got = {name: hashlib.sha256(_as_filtered(xml).encode()).hexdigest() for name, xml in _mjcf_cases().items()}
    assert got == FILTER_SHA256


_CONTACT_FIELDS = ("geom", "pos", "frame", "dist", "friction", "solref", "solreffriction", "solimp", "mu",
                   "includemargin", "dim")


def _contacts(m, d) -> list[tuple]:
    return [tuple(np.asarray(getattr(d.contact[j], k)).tobytes() for k in _CONTACT_FIELDS) for j in range(d.ncon)]


@pytest.mark.parametrize("chassis_z_m", [None, -0.02])
def test_the_pairs_give_the_filtered_models_contacts_bit_for_bit(chassis_z_m):
    """The settled robot on its rollers, and sunk so far that the chassis box meets the floor too: the same
    contacts in the same order with the same parameters (friction, solref, solimp, ...) to the last bit."""
    import mujoco

    cfg = load_full_config(None).replace({"plant": {"model": "mujoco"}})
    dp = DriveParams.from_config(cfg)
    rob = draw_robot(cfg, 7, dp)
    xml = build_mjcf(cfg, drive=dp, robot=rob, drives=rob.drive_params(dp))[0]
    got = []
    for text in (xml, _as_filtered(xml)):
        m = mujoco.MjModel.from_xml_string(text)
        d = mujoco.MjData(m)
        for _ in range(50):  # settle onto the rollers
            mujoco.mj_step(m, d)
        if chassis_z_m is not None:
            d.qpos[2] = chassis_z_m
        mujoco.mj_forward(m, d)
        got.append(_contacts(m, d))
    if chassis_z_m is not None:
        box = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "chassis_box")
        assert any(int(d.contact[j].geom[1]) == box for j in range(d.ncon))
    assert len(got[0]) >= 4 and got[0] == got[1]


def test_the_pairs_step_the_plant_exactly_as_the_filter_did(monkeypatch):
    """The plant under a changing command for 1.5 s on the floor: every position and speed equal to the last bit
    with the pairs and with MuJoCo's filter (the closed-loop figures of the faithful world are unchanged)."""
    import math

    from mwomr.host_sim.physics import plant as plant_mod

    cfg = load_full_config(None).replace({"plant": {"model": "mujoco"}})
    states = []
    for filtered in (False, True):
        if filtered:
            monkeypatch.setattr(plant_mod, "build_mjcf", lambda *a, **k: (_as_filtered(build_mjcf(*a, **k)[0]),
                                                                          build_mjcf(*a, **k)[1]))
        p = plant_mod.MujocoPlant(cfg, seed=3)
        for k in range(1500):
            s = 0.6 * math.sin(2.0 * math.pi * k / 700.0)
            p.step([s, 0.5, -s, 0.2 - s])
        states.append((p.data.qpos.copy(), p.data.qvel.copy()))
    assert np.array_equal(states[0][0], states[1][0]) and np.array_equal(states[0][1], states[1][1])
    assert abs(states[0][0][0]) + abs(states[0][0][1]) > 0.01  # it moved


# Mutants no test can kill (cosmic-ray, tools/mutation/physics_model.toml; tests/mutants.py).
EQUIVALENT_MUTANTS = [
    ('def build_mjcf(cfg: Any, lifted: bool | None = None, drive: DriveParams | None = None,',
     'def build_mjcf(cfg: Any, lifted: bool << None = None, drive: DriveParams | None = None,',
     "an annotation: the module has `from __future__ import annotations`, so annotations are never evaluated"),
]


def test_equivalent_mutants_name_lines_of_model() -> None:
    from mutants import check_equivalents

    check_equivalents("host_sim/physics/model.py", EQUIVALENT_MUTANTS)
