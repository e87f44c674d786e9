"""The closed-loop localisation study (tools/studies/localization_study.py): a short pair of runs, and bad flags."""

from __future__ import annotations

import math

import pytest

from mwomr.tools.runs.config import load_full_config
from mwomr.tools.studies import localization_study as study


def test_a_pair_runs_both_modes_on_the_same_world_and_reports_the_figures():
    """Ideal world (no slip), 3 s: both runs end STOPPED; the dead reckoning is nearly exact there, so the EKF run
    is the one with the larger true error (the fixes' noise), and its estimation error stays within a few fix
    noises. The table has one line per pair."""
    cfg = load_full_config(None)
    r = study.run_pair(cfg, "lateral", "ntsm", 0, 3.0, settle_s=1.0)
    assert r["dr_final_state"] == r["ekf_final_state"] == "STOPPED"
    assert r["fixes_accepted"] >= 15
    assert r["dr_true_ss_rms_m"] < 1e-3 < r["ekf_true_ss_rms_m"]
    assert r["ekf_est_max_after_1s_m"] < 3 * cfg.localization.fix_position_std_m
    assert math.isclose(r["true_ss_ratio_ekf_over_dr"], r["ekf_true_ss_rms_m"] / r["dr_true_ss_rms_m"])
    assert len(r["series"]["t_s"]) == len(r["series"]["ekf_est_m"]) == 300
    text = study.table([r], 0.0071, 0.01).splitlines()
    assert len(text) == 4 and text[2].startswith("lateral ntsm")


def test_bad_flags_are_one_line_and_exit_2(capsys):
    assert study.main(["--duration", "1"]) == 2
    assert study.main(["--seeds", "0"]) == 2
    assert study.main(["--settle", "100"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3 and "--duration" in err[0] and "--seeds" in err[1] and "--settle" in err[2]


def test_bad_bins_are_one_line_and_exit_2(capsys):
    assert study.main(["--duration", "5", "--bins", "0"]) == 2
    assert study.main(["--duration", "5", "--bins", "6"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all("--bins" in line for line in err)


def test_along_track_bins_split_the_true_error_along_and_across_the_path():
    """A synthetic run: the reference moves along +y at 0.1 m/s, the true pose 10 mm behind it and 4 mm to its
    left (the -x side) for the first second, 3 mm ahead and 2 mm to its right afterwards."""
    import numpy as np

    from mwomr.firmware.rt.telemetry import COL, N_COLS

    n = 2000
    tel = np.zeros((n, N_COLS))
    t = np.arange(n) * 1e-3
    tel[:, COL["t_s"]] = t
    tel[:, COL["yr_m"]] = 0.1 * t
    first = t < 1.0
    tel[:, COL["true_y_m"]] = 0.1 * t + np.where(first, -0.010, 0.003)
    tel[:, COL["true_x_m"]] = np.where(first, -0.004, 0.002)
    tel[:, COL["true_psi_rad"]] = math.pi / 2
    tel[:, COL["duty2"]] = -0.5
    tel[:, COL["s2"]] = np.where(first, -0.01, 0.003)
    b = study.along_track_bins(tel, 1.0)
    assert [(r["t0_s"], r["t1_s"]) for r in b] == [(0.0, 1.0), (1.0, 2.0)]
    assert math.isclose(b[0]["along_mean_m"], -0.010, abs_tol=1e-12)
    assert math.isclose(b[0]["cross_mean_m"], 0.004, abs_tol=1e-12)  # left of the path is +
    assert math.isclose(b[1]["along_mean_m"], 0.003, abs_tol=1e-12)
    assert math.isclose(b[1]["cross_mean_m"], -0.002, abs_tol=1e-12)
    assert math.isclose(b[0]["true_max_m"], math.hypot(0.010, 0.004), rel_tol=1e-12)
    assert math.isclose(b[0]["true_psi_deg"], 90.0) and b[0]["max_abs_duty"] == 0.5
    assert math.isclose(b[0]["s2_mean_abs"], 0.01) and b[1]["s1_mean_abs"] == 0.0


def _synthetic_run(cfg, wheel_speed, reported_error, seconds=5.0):
    """Telemetry of a run whose true pose follows ``wheel_speed`` [rad/s] exactly through the firmware's eq. 5
    (midpoint heading, as the yaw rate does not depend on the yaw), with the estimated speeds off by
    ``reported_error`` [rad/s] per wheel."""
    import numpy as np

    from mwomr.firmware.kinematics import wheel_to_pose_rate
    from mwomr.firmware.rt.telemetry import COL, N_COLS

    T = float(cfg.loop.period_s)
    r, ab = float(cfg.robot.r_m), float(cfg.robot.a_m) + float(cfg.robot.b_m)
    n = int(round(seconds / T))
    tel = np.zeros((n, N_COLS))
    pose = [0.1, -0.2, 0.3]
    rate = [0.0, 0.0, 0.0]
    for k in range(n):
        if k:  # the first row is the start pose; from then on each row ends one cycle at these speeds
            psi_dot = 0.25 * r / ab * (wheel_speed[0] - wheel_speed[1] - wheel_speed[2] + wheel_speed[3])
            wheel_to_pose_rate(pose[2] + 0.5 * T * psi_dot, wheel_speed, r, ab, rate)
            pose = [pose[i] + T * rate[i] for i in range(3)]
        tel[k, COL["true_x_m"]], tel[k, COL["true_y_m"]], tel[k, COL["true_psi_rad"]] = pose
        for j in range(4):
            tel[k, COL[f"w{j + 1}_rad_s"]] = wheel_speed[j] + reported_error[j]
    return tel


def test_slip_statistics_are_zero_without_slip_and_measure_a_wheel_offset():
    """Speeds that produce the true motion exactly leave no slip; an offset e on one wheel's reading leaves
    (3e/4, -e/4, e/4, e/4) once the null space is removed, so S over L seconds is L * e^2 / 4 on every window
    length, and the null-space direction itself leaves nothing."""
    cfg = load_full_config(None)
    w = [6.0, 9.0, 7.5, 8.0]
    exact = study.slip_from_telemetry(cfg, _synthetic_run(cfg, w, [0.0] * 4))
    assert exact["slip_S_2s_rad2_s"] < 1e-12 and exact["slip_S_0.125s_rad2_s"] < 1e-12
    assert math.isclose(exact["slip_mean_abs_wheel_speed_rad_s"], sum(w) / 4, rel_tol=1e-12)
    e = 0.4
    off = study.slip_from_telemetry(cfg, _synthetic_run(cfg, w, [e, 0.0, 0.0, 0.0]))
    for L in (0.125, 0.5, 2.0):
        assert math.isclose(off[f"slip_S_{L:g}s_rad2_s"], L * e * e / 4, rel_tol=1e-6), L
        tau = float(cfg.localization.slip_correlation_s)
        assert math.isclose(off[f"slip_sigma_{L:g}s_rad_s"], math.sqrt(L * e * e / 4 / (2 * tau)), rel_tol=1e-6)
    null = study.slip_from_telemetry(cfg, _synthetic_run(cfg, w, [e, e, -e, -e]))
    assert null["slip_S_2s_rad2_s"] < 1e-12
    lc = cfg.localization
    assert math.isclose(off["slip_sigma_model_rad_s"], float(lc.wheel_speed_noise_rad_s)
                        + float(lc.slip_fraction) * off["slip_mean_abs_wheel_speed_rad_s"])


def test_fault_figures_time_the_window_from_the_flags_and_the_error():
    """A 10 s synthetic EKF run, fault window 3-5 s: LOC_DEAD_RECKONING from 3.2 to 5.5 s, SLOW from 3.5 s, no
    STOP; the estimation error 30 mm in the window, 20 mm until 6 s, 1 mm after."""
    import numpy as np

    from mwomr.firmware.localization import LOC_DEAD_RECKONING, LOC_SLOW

    ts = np.round(np.arange(0.0, 10.0, 0.01), 6)
    flags = np.where((ts >= 3.2) & (ts < 5.5), LOC_DEAD_RECKONING, 0) | np.where(ts >= 3.5, LOC_SLOW, 0)
    e = np.where((ts >= 3.0) & (ts < 5.0), 0.030, np.where((ts >= 5.0) & (ts < 6.0), 0.020, 0.001))
    f = study.fault_figures(ts, e, flags.astype(int), 3.0, 2.0, 0.0142)
    assert f["fault_dead_reckoning_from_s"] == 3.2 and f["fault_dead_reckoning_until_s"] == 5.5
    assert f["fault_slow_from_s"] == 3.5 and f["fault_stop_from_s"] is None and f["stop_share"] == 0.0
    assert f["fault_ekf_est_max_in_window_m"] == 0.030 and f["fault_ekf_est_max_5s_after_m"] == 0.020
    assert f["fault_error_under_bound_from_s"] == 5.99  # the last sample above the bound
    lines = study.extra_lines({**f, "beacon_fault": "lost", "slow_share": 0.65}, 0.1)
    assert len(lines) == 1 and "fault lost" in lines[0] and "30.0 mm in the window" in lines[0]
    assert "STOP from - s" in lines[0]


def test_a_pair_with_a_beacon_fault_and_slip_reports_both():
    """Ideal world, 4 s, the beacons lost from 1.5 s for 1 s: the fault figures come with the pair, the
    dead-reckoning flag comes up inside the window, and --slip's statistics are there (next to nothing on the
    ideal plant, which does not slip)."""
    cfg = load_full_config(None).replace({"beacons": {"fault": "lost", "fault_start_s": 1.5,
                                                      "fault_duration_s": 1.0}})
    r = study.run_pair(cfg, "lateral", "ntsm", 0, 4.0, settle_s=1.0, slip=True)
    assert r["beacon_fault"] == "lost"
    assert r["fault_dead_reckoning_from_s"] is not None and 1.5 <= r["fault_dead_reckoning_from_s"] < 2.5
    assert r["slip_sigma_2s_rad_s"] < 0.1 * r["slip_sigma_model_rad_s"]
    assert len(study.extra_lines(r, 0.1)) == 2


@pytest.mark.slow
def test_mujoco_world_the_filter_removes_the_slip_drift():
    """With slip (MuJoCo, Case 1, 8 s): in the EKF run the filter's steady-state estimation error is under a third
    of what its own dead reckoning drifts to, and the process-noise model's sigma is within a factor 2 of the slip
    measured over 2 s windows in the dead-reckoning run."""
    pytest.importorskip("mujoco")
    from mwomr.tools.runs.world_runs import world_config

    cfg = world_config(load_full_config(None))
    r = study.run_pair(cfg, "lateral", "ntsm", 0, 8.0, settle_s=2.0, slip=True)
    assert r["ekf_drift_ss_rms_m"] > 0.01
    assert r["ekf_est_ss_rms_m"] < r["ekf_drift_ss_rms_m"] / 3
    assert 0.5 < r["slip_sigma_model_rad_s"] / r["slip_sigma_2s_rad_s"] < 2.0
