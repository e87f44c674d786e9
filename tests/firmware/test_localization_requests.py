"""The filter's requests to the loop told apart (mutation testing, issue 25: tools/mutation/localization.toml).

``status.request`` is one of three codes; the loop slows the reference's time on ``REQ_SLOW`` and faults on
``REQ_STOP``. A slow-down code that equals ``REQ_NONE`` would make a healthy filter slow the robot down and a
slow one look healthy, and the tests that only collect the set of codes seen cannot tell."""

from __future__ import annotations

import numpy as np

from mwomr.firmware.config import load_config
from mwomr.firmware.localization import LOC_SLOW, LOC_STOP, REQ_NONE, REQ_SLOW, REQ_STOP, Localizer
from mwomr.firmware.references import make_reference
from mwomr.firmware.rt.clock import LockstepClock
from mwomr.firmware.rt.loop import ControlLoop
from mwomr.firmware.rt.telemetry import COL
from mwomr.firmware.safety import State
from mwomr.hal import make_hal
from mwomr.host_sim.world import make_world
from mwomr.tools.runs.config import load_full_config


def test_the_three_requests_are_distinct_codes():
    assert len({REQ_NONE, REQ_SLOW, REQ_STOP}) == 3
    assert REQ_NONE == 0  # the status a fresh filter starts with reads as "nothing asked"
    assert Localizer(load_config()).status.request == REQ_NONE


def test_between_the_slow_and_the_stop_bounds_the_request_is_slow_and_not_none():
    """No fix: the covariance grows on odometry. While the position std is past the slow bound and below the stop
    bound, LOC_SLOW is up and the request is REQ_SLOW, a code apart from REQ_NONE (before) and REQ_STOP (after)."""
    cfg = load_config().replace({"localization": {"slip_fraction": 0.2}})
    loc = Localizer(cfg)
    w = [20.0, 19.0, 21.0, 20.5]  # [rad/s] about 1 m/s with a turn
    phases: list[int] = []
    for _ in range(120000):
        loc.predict(w, w, 0.001)
        st = loc.status
        slow = st.pos_std_m > loc.slow_pos or st.psi_std_rad > loc.slow_psi
        stop = st.pos_std_m > loc.stop_pos or st.psi_std_rad > loc.stop_psi
        want = REQ_STOP if stop else REQ_SLOW if slow else REQ_NONE
        assert st.request == want
        if slow and not stop:
            assert st.flags & LOC_SLOW and not st.flags & LOC_STOP
            assert st.request != REQ_NONE and st.request != REQ_STOP
        if not phases or phases[-1] != st.request:
            phases.append(st.request)
        if stop:
            break
    assert phases == [REQ_NONE, REQ_SLOW, REQ_STOP]


def test_a_healthy_filter_leaves_the_reference_at_full_speed():
    """localization.mode = "ekf" with the beacons on and the default bounds: the filter stays under the slow bound,
    so the reference's time runs at rate 1 the whole run (no lag), and the loop tracks the path to its end."""
    cfg = load_full_config(None)
    cfg = cfg.replace({"localization": {"mode": "ekf"}, "beacons": {"enabled": True}})
    ref = make_reference("lateral", cfg)
    world = make_world(cfg, 0, ref.start_pose)
    loop = ControlLoop(cfg, make_hal("loopback", cfg, LockstepClock(cfg.loop.period_s), world=world), ref,
                       law="ntsm")
    rows: list[list[float]] = []
    rates: list[float] = []

    def keep(r: object) -> None:
        rows.append(list(r))  # type: ignore[call-overload]
        rates.append(loop.ref_rate)

    loop.run(int(round(2.0 / loop.T)), consumer=keep)
    tel = np.array(rows)
    assert loop.safety.state is State.STOPPED, loop.safety.reason
    assert not (tel[:, COL["loc_flags"]].astype(int) & LOC_SLOW).any()
    assert set(rates) == {1.0}
    assert loop.ref_lag_s == 0.0


# Mutants no test can kill (cosmic-ray, tools/mutation/localization.toml; tests/mutants.py).
_M3_UNREAD = ("M[3] is written and never read: _invert_S reads M[0], M[1] and M[4] of its scratch and _joseph, the "
              "list's only other user, writes each entry before it reads it (the mutant's M[4] is overwritten on the "
              "next line). Measured: with M[3] = nan there, two 4 s EKF runs (lateral and circle, seed 1) gave "
              "bit-identical telemetry and covariance, and tests/firmware/test_localization.py passed")
EQUIVALENT_MUTANTS = [
    ("M[3] = M[1]", "M[ 4] = M[1]", _M3_UNREAD),
    ("M[3] = M[1]", "M[3] = M[ 0]", _M3_UNREAD),
    ("M[3] = M[1]", "M[3] = M[ 2]", _M3_UNREAD),
]


def test_equivalent_mutants_name_lines_of_localization() -> None:
    from mutants import check_equivalents

    check_equivalents("firmware/localization.py", EQUIVALENT_MUTANTS)
