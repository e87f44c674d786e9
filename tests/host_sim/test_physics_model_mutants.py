"""Mutants of host_sim/physics/model.py that the second mutation sample (issue 25, seed 26:
tools/mutation/physics_model.toml) left alive and no test can kill, with the argument for each (tests/mutants.py);
the first sample's are in tests/host_sim/test_physics_model.py."""

from __future__ import annotations

_ANNOTATION = "an annotation: the module has `from __future__ import annotations`, so annotations are never evaluated"
_BUILD = "def build_mjcf(cfg: Any, lifted: bool | None = None, drive: DriveParams | None = None,"
EQUIVALENT_MUTANTS = [
    (_BUILD, "def build_mjcf(cfg: Any, lifted: bool & None = None, drive: DriveParams | None = None,", _ANNOTATION),
    (_BUILD, "def build_mjcf(cfg: Any, lifted: bool | None = None, drive: DriveParams << None = None,", _ANNOTATION),
]


def test_equivalent_mutants_name_lines_of_the_physics_model() -> None:
    from mutants import check_equivalents

    check_equivalents("host_sim/physics/model.py", EQUIVALENT_MUTANTS)
