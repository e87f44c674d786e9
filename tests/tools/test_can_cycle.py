"""tools/target/can_cycle.py, the instruction counter's entry point: every driver runs its cycles with fresh,
accepted feedback (else the count would not be of the hot path), and bad input is refused with exit 2."""

import pytest

from mwomr.tools.target import can_cycle


@pytest.mark.parametrize("driver", can_cycle.DRIVERS)
def test_each_driver_runs_its_cycles_on_fresh_feedback(driver, capsys):
    if driver.startswith("python-can"):
        pytest.importorskip("can", reason="python-can is not installed here")
    assert can_cycle.main(["--driver", driver, "--cycles", "40", "--warmup", "5", "--json"]) == 0
    import json

    report = json.loads(capsys.readouterr().out)
    assert report["fresh_reads"] == 40 and report["rejected"] == 0
    # configure's pair and 45 cycles (the stats are taken before close); the peer answered every pair
    assert report["frames_sent"] == 2 * (1 + 45)
    assert report["pairs_answered"] >= 45
    assert report["counts"] == [7 * report["pairs_answered"]] * 4


@pytest.mark.parametrize("argv", [["--cycles", "0"], ["--warmup", "-1"]])
def test_bad_input_exits_2_before_any_work(argv, capsys):
    assert can_cycle.main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "can_cycle:" in err


# -- python-can's timestamp option under qemu-user (the count's harness) ------------------------------------------


class _Refusing:
    """A socket stand-in whose setsockopt fails with ``errno``, as qemu-user's does for SO_TIMESTAMPNS."""

    def __init__(self, err: int) -> None:
        self.err = err

    def setsockopt(self, *args: object) -> None:
        raise OSError(self.err, "refused")


def test_the_probe_tells_a_refusal_of_timestamps_ns_from_a_kernel_that_takes_it():
    import errno
    import socket

    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    try:
        assert can_cycle.refuses_timestamp_ns(a) is False  # a Linux kernel takes SO_TIMESTAMPNS on AF_UNIX
    finally:
        a.close()
        b.close()
    assert can_cycle.refuses_timestamp_ns(_Refusing(errno.ENOPROTOOPT)) is True
    with pytest.raises(OSError):  # any other error is not the refusal the fallback is for
        can_cycle.refuses_timestamp_ns(_Refusing(errno.EBADF))


def test_python_can_on_the_fallback_runs_the_same_cycles_as_the_stdlib_driver(monkeypatch, capsys):
    pytest.importorskip("can", reason="python-can is not installed here")
    import json

    from can.interfaces.socketcan import constants

    monkeypatch.setattr(constants, "SO_TIMESTAMPNS", constants.SO_TIMESTAMPNS)  # restored after the test
    argv = ["--cycles", "40", "--warmup", "5", "--json"]
    assert can_cycle.main(["--driver", "stdlib", *argv]) == 0
    std = json.loads(capsys.readouterr().out)
    monkeypatch.setattr(can_cycle, "refuses_timestamp_ns", lambda sock: True)  # as under qemu-user
    assert can_cycle.main(["--driver", "python-can-socketcan", *argv]) == 0
    pcan = json.loads(capsys.readouterr().out)
    assert pcan["timestamp_option"] == "SO_TIMESTAMP"
    assert constants.SO_TIMESTAMPNS == can_cycle.SO_TIMESTAMPNS  # python-can's own again once the rig is closed
    for key in ("fresh_reads", "frames_sent", "frames_received", "rejected", "pairs_answered", "counts"):
        assert pcan[key] == std[key], key
    # The one difference, stated in docs/target-budget.md: microseconds read as nanoseconds make every round trip
    # negative, so the HAL stores none (the stdlib driver stores one per command frame answered); one that
    # straddles a whole second is positive, hence "almost none".
    assert std["rtt_samples"] == std["frames_sent"] and pcan["rtt_samples"] <= 2


def test_python_can_keeps_its_own_option_where_the_socket_takes_it(capsys):
    pytest.importorskip("can", reason="python-can is not installed here")
    import json

    from can.interfaces.socketcan import constants

    assert can_cycle.main(["--driver", "python-can-socketcan", "--cycles", "20", "--warmup", "0", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["timestamp_option"] == "SO_TIMESTAMPNS" and constants.SO_TIMESTAMPNS == can_cycle.SO_TIMESTAMPNS
    assert report["rtt_samples"] > 0


def test_the_substitute_leaves_out_little_of_python_cans_cycle(capsys):
    # What the count's SO_TIMESTAMP substitute changes in python-can's cycle, in byte codes on this host: the HAL's
    # round-trip store, skipped; everything else is the same lines. A count of executed byte codes, not a time.
    pytest.importorskip("can", reason="python-can is not installed here")
    import json

    argv = ["--driver", "python-can-socketcan", "--cycles", "50", "--warmup", "5", "--bytecodes", "--json"]
    assert can_cycle.main(argv) == 0
    own = json.loads(capsys.readouterr().out)
    assert can_cycle.main([*argv, "--timestamps", "SO_TIMESTAMP"]) == 0
    sub = json.loads(capsys.readouterr().out)
    assert own["timestamp_option"] == "SO_TIMESTAMPNS" and sub["timestamp_option"] == "SO_TIMESTAMP"
    left_out = own["bytecodes_per_cycle"] - sub["bytecodes_per_cycle"]
    assert 0 < left_out < 0.015 * own["bytecodes_per_cycle"]
    assert can_cycle.main(["--driver", "stdlib", "--timestamps", "SO_TIMESTAMP"]) == 2  # only for python-can
