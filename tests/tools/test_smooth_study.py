"""ntsm-smooth's promise in closed loop (issue 21): control TV <= 0.2 x NTSM's at <= 1.5 x its steady error, on the
ideal plant with the paper's gains, judged on the true pose (``smooth_study check``; the 20-seed figures are in
firmware/laws/ntsm_smooth.py). Two seeds here, full-length runs; the study itself runs the twenty."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mwomr.firmware.rt.telemetry import COL, N_COLS
from mwomr.tools.runs.config import load_full_config
from mwomr.tools.studies.smooth_study import NULL_PREFIX, _case_summary, _one, check, rotation_overcount


@pytest.mark.slow
def test_ntsm_smooth_keeps_its_promise_on_the_ideal_plant_with_the_papers_gains():
    res = check(2, 1, laws=("ntsm", "ntsm-smooth"), first_seed=0)
    assert res["seeds"] == [0, 1] and res["world"] == {"config": None, "plant": None}
    for case in ("lateral", "circle"):
        r = res["cases"][case]
        assert r["faults"] == {"ntsm": 0, "ntsm-smooth": 0}, (case, r["faults"])
        # The promise, on every seed (seeds 100-119 at noise_share 0.12: TV <= 0.146 / 0.125, true error <= 1.14)...
        assert max(r["tv_ratio_per_seed"]) <= 0.2, (case, r["tv_ratio_per_seed"])
        assert max(r["true_error_ratio_per_seed"]) <= 1.5, (case, r["true_error_ratio_per_seed"])
        assert r["met"]
        # ... and it is smoothing, not doing nothing: TV is cut, NTSM's own TV is the switching's.
        assert r["mean"]["ntsm"]["tv_per_s"] > 500.0 and min(r["tv_ratio_per_seed"]) > 0.05


# --- the faithful world's decomposition (issue 21, Case 2 on seeds 1, 5, 9) ------------------------------------------

#: The gains and odometry `mwomr commission --plant mujoco` wrote on seed 0 (2026-12-22), as the study used them:
#: test inputs, rounded to 4 digits.
COMMISSIONED = {
    "ntsm": {"lambda1": 2.0047, "lambda2": 2.0047, "lambda3": 0.99563, "B_xy_V": 3.7307, "B_psi_V_per_m": 10.659},
    "csm": {"lambda_c1": 7.9133, "lambda_c2": 7.9133, "lambda_c3": 7.9133, "N_xy_V": 3.7307, "N_psi_V_per_m": 10.659},
    "limits": {"max_wheel_speed_rad_s": 11.34, "max_wheel_accel_rad_s2": 108.85, "voltage_reserve_V": 4.538},
    "odometry": {"sideways_scale": 0.987761, "forward_scale": 0.999807, "rotation_scale": 0.990241},
    "robot": {"J0_Vs2_per_rad": 0.068555, "b0_Vs_per_rad": 0.65802, "d_bar_V": 1.9064},
}


def _spinning_telemetry(overcount: float, cfg, rows: int = 2001, rate_rad_s: float = 0.5) -> np.ndarray:
    """Rows of a robot turning at ``rate_rad_s`` whose true wheel speeds give (1 + overcount) x that by eq. 5."""
    tel = np.full((rows, N_COLS), np.nan)
    t = np.linspace(0.0, 10.0, rows)
    tel[:, COL["t_s"]] = t
    tel[:, COL["true_psi_rad"]] = np.angle(np.exp(1j * rate_rad_s * t))  # wrapped, as telemetry logs it
    ab, r = float(cfg.robot.a_m + cfg.robot.b_m), float(cfg.robot.r_m)
    c = (1.0 + overcount) * rate_rad_s * ab / r  # r / (4 (a+b)) (w1 - w2 - w3 + w4) with w = (c, -c, -c, c)
    for i, sgn in zip(range(1, 5), (1.0, -1.0, -1.0, 1.0)):
        tel[:, COL[f"true_w{i}_rad_s"]] = sgn * c
    return tel


@pytest.mark.parametrize("overcount", [0.0, 0.009, -0.004])
def test_rotation_overcount_reads_the_wheels_yaw_against_the_bodys(overcount):
    cfg = load_full_config(None)
    got = rotation_overcount(_spinning_telemetry(overcount, cfg), cfg)
    assert got == pytest.approx(overcount, abs=2e-4)


def test_rotation_overcount_is_none_without_truth_or_without_yaw_travel():
    cfg = load_full_config(None)
    tel = _spinning_telemetry(0.01, cfg)
    tel[:, COL["true_w2_rad_s"]] = np.nan  # a HAL that cannot see the plant
    assert rotation_overcount(tel, cfg) is None
    assert rotation_overcount(_spinning_telemetry(0.01, cfg, rate_rad_s=0.005), cfg) is None  # 0.05 rad of travel


def _rows(true_ratio: list[float], tv_ratio: float = 0.12) -> dict:
    by: dict = {"ntsm": {}, "ntsm-smooth": {}}
    for s, k in enumerate(true_ratio):
        base = {"final_state": "STOPPED", "position_m": 1e-4, "true_psi_rad": 1e-3, "drift_rms_m": 4e-3,
                "rotation_overcount": None, "saturated": 0.0}
        by["ntsm"][s] = {**base, "seed": s, "true_position_m": 4e-3, "tv_per_s": 100.0}
        by["ntsm-smooth"][s] = {**base, "seed": s, "true_position_m": 4e-3 * k, "tv_per_s": 100.0 * tv_ratio}
    return by


def test_the_paired_verdict_follows_the_median_interval_and_the_every_seed_one_every_seed():
    seeds = list(range(20))
    two_bad = _case_summary(_rows([1.0] * 18 + [1.9, 1.9]), seeds, None)
    assert not two_bad["met"] and two_bad["met_paired"]
    assert two_bad["true_error_share_within"] == pytest.approx(0.9)
    assert two_bad["true_error_ratio_median_ci"][0] == pytest.approx(1.0)
    all_bad = _case_summary(_rows([1.9] * 20), seeds, None)
    assert not all_bad["met"] and not all_bad["met_paired"]
    noisy = _case_summary(_rows([1.0] * 20, tv_ratio=0.25), seeds, None)  # TV is judged on every seed in both
    assert not noisy["met"] and not noisy["met_paired"]


@pytest.mark.slow
def test_in_the_faithful_world_case_2s_true_error_is_the_dead_reckonings_drift():
    """Issue 21, Case 2 with the commissioned gains, seeds 5 and 9 (ntsm-smooth's true error 1.91 / 1.76 x NTSM's):
    both laws hold their own pose to under 0.5 mm, the true error is the drift to within that, and NTSM against
    itself with B x 0.95 moves the per-seed true-error ratio as far as ntsm-smooth does (measured 1.86 / 1.69)."""
    pytest.importorskip("mujoco")
    world = (None, "mujoco")
    got: dict = {}
    for seed in (5, 9):
        for law in ("ntsm", "ntsm-smooth", f"{NULL_PREFIX}0.95"):
            r = _one(("circle", law, seed, COMMISSIONED, world))
            assert r["final_state"] == "STOPPED", (seed, law)
            assert r["position_m"] < 0.5e-3, (seed, law, r["position_m"])  # the law's own error, dead-reckoned
            # the rest of the true error is the drift: true - drift <= the dead-reckoned error (triangle inequality)
            assert abs(r["true_position_m"] - r["drift_rms_m"]) <= r["position_m"] + 1e-6, (seed, law, r)
            assert r["true_position_m"] > 5.0 * r["position_m"], (seed, law, r)
            got[seed, law] = r
        smooth, ntsm = got[seed, "ntsm-smooth"], got[seed, "ntsm"]
        assert smooth["tv_per_s"] <= 0.2 * ntsm["tv_per_s"], (seed, smooth["tv_per_s"], ntsm["tv_per_s"])
    null = [got[s, f"{NULL_PREFIX}0.95"]["true_position_m"] / got[s, "ntsm"]["true_position_m"] for s in (5, 9)]
    assert max(null) > 1.5, null  # the same law "fails" the per-seed bound: the ratio is the drift's, not the law's
    assert all(math.isfinite(got[k]["rotation_overcount"]) for k in got)


@pytest.mark.slow
def test_with_beacons_the_faithful_world_keeps_the_promise_on_every_seed():
    """Issue 21, the faithful world with the commissioned gains and the beacons' fixes fused (``localization.mode =
    "ekf"``), so that the true error is the laws' and not the dead reckoning's drift: TV <= 0.2 x NTSM's at <= 1.5 x
    its true error, both cases. Seed 111 is the one where noise_share 0.15 gave a Case 2 TV ratio of 0.206; at 0.12
    (the default) seeds 103 / 111 measured TV 0.135 / 0.137 (Case 1) and 0.147 / 0.179 (Case 2), true error
    1.02-1.06 x (``smooth_study check --seeds 20 --first-seed 100``, 2026-12-22)."""
    pytest.importorskip("mujoco")
    world = (None, "mujoco")
    overrides = {**COMMISSIONED, "localization": {"mode": "ekf"}, "beacons": {"enabled": True}}
    for case in ("lateral", "circle"):
        for seed in (103, 111):
            ntsm, smooth = (_one((case, law, seed, overrides, world)) for law in ("ntsm", "ntsm-smooth"))
            assert ntsm["final_state"] == smooth["final_state"] == "STOPPED", (case, seed)
            assert smooth["tv_per_s"] <= 0.2 * ntsm["tv_per_s"], (case, seed, smooth["tv_per_s"], ntsm["tv_per_s"])
            assert smooth["true_position_m"] <= 1.5 * ntsm["true_position_m"], (case, seed, smooth, ntsm)
            # the fixes hold the drift down: the true error is no longer many times the law's own
            assert ntsm["true_position_m"] < 10e-3, (case, seed, ntsm["true_position_m"])
