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
