"""The filter's pieces that the second mutation sample (issue 25, seed 26: tools/mutation/localization.toml) found
untested: the health's position std as the largest eigenvalue of the position covariance, and the variance cap
when only the y or only the heading variance passes it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mwomr.firmware import localization as loc_mod
from mwomr.firmware.config import load_config
from mwomr.firmware.localization import Localizer

CFG = load_config()


def _pos_block(loc: Localizer) -> np.ndarray:
    c = [0.0] * 6
    loc.covariance(c)
    return np.array([[c[0], c[1]], [c[1], c[3]]])


def test_the_position_std_is_the_root_of_the_largest_eigenvalue_of_the_position_covariance():
    """pos_std_m is the std along the worst direction: sqrt(lambda_max) of [[xx, xy], [xy, yy]], checked against
    numpy's eigenvalues while the covariance grows on odometry with a turn (so xx, yy and xy all differ)."""
    loc = Localizer(CFG.replace({"localization": {"slip_fraction": 0.2}}))
    w = [20.0, 19.0, 21.0, 20.5]  # [rad/s] about 1 m/s with a turn
    checked = 0
    for k in range(3000):
        loc.predict(w, w, 0.001)
        if k % 300 == 299:
            blk = _pos_block(loc)
            assert abs(blk[0, 1]) > 0.0 and blk[0, 0] != blk[1, 1]
            lam_max = float(np.linalg.eigvalsh(blk)[-1])
            assert loc.status.pos_std_m == pytest.approx(math.sqrt(lam_max), rel=1e-9)
            checked += 1
    assert checked == 10


@pytest.mark.parametrize("index", [0, 3, 5])
def test_a_variance_past_the_cap_on_any_one_axis_is_scaled_back(index):
    """Any one of the x, y or heading variances beyond _VAR_MAX alone brings the whole covariance back under it,
    scaled (so it stays positive definite) at the next predict."""
    loc = Localizer(CFG)
    P = loc._P
    P[0], P[1], P[2], P[3], P[4], P[5] = 1.0, 0.0, 0.0, 1.0, 0.0, 1.0
    P[index] = 4.0 * loc_mod._VAR_MAX
    loc.predict([0.0] * 4, [0.0] * 4, 0.001)
    assert max(P[0], P[3], P[5]) <= loc_mod._VAR_MAX * (1.0 + 1e-12)
    assert P[index] == pytest.approx(loc_mod._VAR_MAX, rel=1e-6)


def test_the_quantile_bisection_stops_at_its_tolerance():
    """chi2_quantile bisects to a relative width of 1e-13 and stops there: for 2 dof against the closed form
    x = -2 ln(1 - p), within 1e-12, in far fewer than its 200-step bound of chi2_cdf evaluations."""
    calls = [0]
    real = loc_mod.chi2_cdf

    def counting(x: float, dof: int) -> float:
        calls[0] += 1
        return real(x, dof)

    for p in (0.5, 0.95, 0.999):
        calls[0] = 0
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(loc_mod, "chi2_cdf", counting)
            x = loc_mod.chi2_quantile(p, 2)
        assert x == pytest.approx(-2.0 * math.log(1.0 - p), rel=1e-12)
        assert calls[0] < 100, calls[0]


def test_a_fresh_status_has_accepted_nothing():
    st = loc_mod.LocStatus()
    assert (st.accepted, st.gated, st.refused, st.inputs_rejected) == (0, 0, 0, 0)


@pytest.mark.parametrize("bad", [2.0 * loc_mod._VAR_MAX, math.nan, math.inf])
def test_a_fix_whose_noise_is_beyond_the_guard_or_not_a_number_is_invalid(bad):
    """Each entry of R is checked against _VAR_MAX: one beyond it, NaN or infinite makes the fix invalid; at the
    guard itself it is still taken."""
    loc = Localizer(CFG)
    for _ in range(50):
        loc.predict([0.0] * 4, [0.0] * 4, 0.001)
    R = [1e-4, 0.0, 0.0, 1e-4, 0.0, 1e-4]
    R[3] = bad
    assert loc.fix(loc.t_s, 0.0, 0.0, 0.0, R) == loc_mod.FIX_INVALID
    R[3] = loc_mod._VAR_MAX
    assert loc.fix(loc.t_s, 0.0, 0.0, 0.0, R) != loc_mod.FIX_INVALID


# Mutants no test can kill (cosmic-ray, tools/mutation/localization.toml; tests/mutants.py).
_A_P_OVERWRITTEN = ("the initial anchor covariance is never read: __init__ calls reset(), which writes all six "
                    "entries (self._a_P[:] = P) before anything reads them. Measured: with [1.0] * 6 the session's "
                    "tests passed (40 in 25 s at a load of 1); the first sample had counted it killed by a timeout "
                    "at a load of 11-23")
EQUIVALENT_MUTANTS = [
    ("self._a_P = [0.0] * 6", "self._a_P = [ 1.0] * 6", _A_P_OVERWRITTEN),
    ("self._a_P = [0.0] * 6", "self._a_P = [ -1.0] * 6", _A_P_OVERWRITTEN),
]


def test_equivalent_mutants_name_lines_of_localization_second_sample() -> None:
    from mutants import check_equivalents

    check_equivalents("firmware/localization.py", EQUIVALENT_MUTANTS)
