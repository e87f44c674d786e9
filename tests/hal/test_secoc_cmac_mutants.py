"""Mutants of hal/can/secoc/cmac.py that the second mutation sample (issue 25, seed 26: tools/mutation/secoc_cmac.toml)
left alive and no test can kill, with the argument for each (tests/mutants.py)."""

from __future__ import annotations

_OUT = ("the initial words are never read: aes.encrypt_words writes all four output words into out[0:4] before "
        "subkeys reads them")
EQUIVALENT_MUTANTS = [
    ("out = [0, 0, 0, 0]", "out = [0, 0, 1, 0]", _OUT),
    ("out = [0, 0, 0, 0]", "out = [0, 0, 0, 1]", _OUT),
    ("out = [0, 0, 0, 0]", "out = [1, 0, 0, 0]", _OUT),
    ("out = [0, 0, 0, 0]", "out = [0, 1, 0, 0]", _OUT),
    ("def openssl_available() -> str | None:", "def openssl_available() -> str + None:",
     "an annotation: the module has `from __future__ import annotations`, so annotations are never evaluated"),
]


def test_equivalent_mutants_name_lines_of_cmac() -> None:
    from mutants import check_equivalents

    check_equivalents("hal/can/secoc/cmac.py", EQUIVALENT_MUTANTS)
