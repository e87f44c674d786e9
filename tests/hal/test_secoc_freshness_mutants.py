"""The freshness module's edges that the second mutation sample (issue 25, seed 26: tools/mutation/secoc_freshness.toml)
found untested: the lower bounds of an epoch and of a synchronised value, the last value of the 64-bit space, the
sync count, and the clean-up when an epoch file cannot be written or its folder cannot be locked."""

from __future__ import annotations

import errno

import pytest

from mwomr.hal.can.secoc import freshness
from mwomr.hal.can.secoc.freshness import (FV_MASK, OUT_OF_WINDOW, TRUNC_MASK, EpochError, EpochStore, FreshnessRx,
                                           fv_of)


def test_an_epoch_or_a_synchronised_value_below_zero_is_refused():
    with pytest.raises(ValueError, match="epoch = -1"):
        fv_of(-1, 0)
    assert fv_of(0, 5) == 5
    rx = FreshnessRx()
    with pytest.raises(ValueError, match="synchronised freshness -1"):
        rx.sync(-1)
    assert rx.syncs == 0 and not rx.synced


def test_each_sync_is_counted_once_from_zero():
    rx = FreshnessRx()
    assert rx.syncs == 0
    rx.sync(0)
    assert rx.syncs == 1 and rx.last == 0
    rx.sync(100)
    assert rx.syncs == 2 and rx.last == 100


def test_the_last_value_of_the_64_bit_space_is_still_accepted_and_nothing_after_it():
    rx = FreshnessRx()
    rx.sync(FV_MASK - 1)
    assert rx.candidate(FV_MASK & TRUNC_MASK) == FV_MASK
    rx.commit(FV_MASK)
    assert rx.candidate(0) == OUT_OF_WINDOW  # the next value would wrap: refused


def test_a_failed_write_leaves_no_temporary_file_behind(tmp_path, monkeypatch):
    """The new epoch file is written to a temporary one and renamed over the old; when the rename fails, the
    temporary one is removed and the store reports an EpochError."""
    store = EpochStore(tmp_path / "epoch")

    def refuse(src: object, dst: object) -> None:
        raise OSError(errno.EIO, "I/O error")

    monkeypatch.setattr(freshness.os, "replace", refuse)
    with pytest.raises(EpochError, match="cannot be advanced"):
        store.create()
    monkeypatch.undo()
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_a_folder_that_cannot_be_opened_for_the_lock_closes_no_descriptor(tmp_path, monkeypatch):
    """The lock opens the folder; when that fails nothing was opened, so nothing may be closed (a descriptor left
    at a small number would close someone else's, stdout's say)."""
    closed: list[int] = []

    def spy_close(fd: int) -> None:  # records only: a wrong close here must not close the test's own stdout
        closed.append(fd)

    monkeypatch.setattr(freshness.os, "close", spy_close)
    store = EpochStore(tmp_path / "missing" / "epoch")
    with pytest.raises(EpochError, match="cannot be advanced"):
        store.claim()
    monkeypatch.undo()
    assert closed == []
