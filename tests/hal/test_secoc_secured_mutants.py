"""The secured-frame module's edges that the second mutation sample (issue 25, seed 26:
tools/mutation/secoc_secured.toml) found untested: the CAN FD length table it exports, the invalid-MAC budget's
defaults and its refusal of a bool limit; with the survivors no test can kill and why."""

from __future__ import annotations

import pytest

from mwomr.hal.can.secoc.secured import FD_LENGTHS, InvalidMacBudget


def test_the_fd_lengths_are_the_iso_11898_1_table_by_dlc_code():
    """DLC 0..8 carry that many bytes; 9..15 carry 12, 16, 20, 24, 32, 48, 64 (ISO 11898-1:2015, CAN FD)."""
    assert len(FD_LENGTHS) == 16
    assert FD_LENGTHS[:9] == tuple(range(9))
    assert FD_LENGTHS[9:] == (12, 16, 20, 24, 32, 48, 64)


def test_the_budget_defaults_are_8_failures_a_second_and_65536_in_a_keys_life():
    b = InvalidMacBudget()
    assert (b.limit, b.window_s, b.lifetime_limit, b.total) == (8, 1.0, 1 << 16, 0)
    assert not b.tripped and not b.worn_out


@pytest.mark.parametrize("limit", [True, False, 0, 1025, 2.0])
def test_a_limit_that_is_not_an_integer_in_1_to_1024_is_refused(limit):
    """A bool is an int in Python, and True is 1: it is refused by name, not taken as a limit of 1."""
    with pytest.raises(ValueError, match="invalid-MAC limit"):
        InvalidMacBudget(limit=limit)


# Mutants no test can kill (cosmic-ray, tools/mutation/secoc_secured.toml; tests/mutants.py).
EQUIVALENT_MUTANTS = [
    ("budget: InvalidMacBudget | None = None) -> None:", "budget: InvalidMacBudget << None = None) -> None:",
     "an annotation: the module has `from __future__ import annotations`, so annotations are never evaluated"),
    ("tag = (data[at] << 24) | (data[at + 1] << 16) | (data[at + 2] << 8) | data[at + 3]",
     "tag = (data[at] << 24) | (data[at + 1] << 16) + (data[at + 2] << 8) | data[at + 3]",
     "bytes shifted by 16 and by 8 occupy distinct bits (16..23 and 8..15): their sum is their bitwise or"),
    ("r = R_NOT_SYNCED if fv == NOT_SYNCED else BAD_FRESHNESS",
     "r = R_NOT_SYNCED if fv >= NOT_SYNCED else BAD_FRESHNESS",
     "the branch runs for fv < 0 only, and candidate() returns no negative value but NOT_SYNCED (-1) and "
     "OUT_OF_WINDOW (-2): among those, fv >= -1 is fv == -1"),
    ("self._i = 0", "self._i = -1",
     "the ring of failure times starts all -inf, so starting it at its last slot instead of its first is the same "
     "ring turned by one: each record writes the next slot and compares with the one after it, and nothing else "
     "reads the index"),
]


def test_equivalent_mutants_name_lines_of_secured() -> None:
    from mutants import check_equivalents

    check_equivalents("hal/can/secoc/secured.py", EQUIVALENT_MUTANTS)
