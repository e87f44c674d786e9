"""NTSM against CSM on Case 2 with commissioned gains: where each one's error comes from (docs/commissioning.md,
"Why CSM does worse on the circle").

    python -m mwomr.tools.studies.csm_circle --config robot.toml --plant mujoco --seeds 2 \
        --figure docs/img/csm_circle.png

For each seed and law it runs Case 2 (run_case) and splits the true steady-state error (the last half) into what
the law leaves on its own estimate (e = Q - Q_r, dead-reckoned: the law's tracking) and what the estimate is away
from the truth (Q_true - Q: the dead reckoning's drift, the same for any law that drives the same path). It also
gives the law's own steady band as the switching predicts it: in discrete time sliding holds e_dot within about
delta = r B T / (4 J0) of the surface (one period of the switching's acceleration); on CSM's linear surface
(eq. 45) that is an error of delta / lambda_c, on NTSM's terminal one (eq. 19) lambda delta^(p/q).
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ...firmware.rt.telemetry import COL
from ..runs.config import load_host_config
from ..runs.runner import run_case

LAWS = ("ntsm", "csm")


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(x ** 2)))


def one(cfg: Any, law: str, seed: int) -> tuple[dict[str, Any], np.ndarray]:
    """The split of one run's steady error, and its telemetry."""
    res = run_case(cfg, "circle", law, seed=seed)
    tel = res.telemetry
    if tel is None:
        raise RuntimeError("run_case kept no telemetry: the split needs it")
    t = tel[:, COL["t_s"]]
    half = t >= 0.5 * t[-1]
    est = {a: tel[:, COL[f"e{a}"]] for a in ("x_m", "y_m", "psi_rad")}
    drift = {"x_m": tel[:, COL["true_x_m"]] - tel[:, COL["x_m"]], "y_m": tel[:, COL["true_y_m"]] - tel[:, COL["y_m"]],
             "psi_rad": tel[:, COL["true_psi_rad"]] - tel[:, COL["psi_rad"]]}
    true = {a: est[a] + drift[a] for a in est}
    # Where the drift comes from: the heading's drift rate (a line through the last half), the wheels' null-space
    # speed n.w/4 (n = [1, 1, -1, -1] moves nothing: h n = 0), true and estimated, how often a wheel's command
    # changes sign (each reversal takes up the gearbox's backlash), and the plant's own slip figures.
    ts = t[half]
    rate = float(np.polyfit(ts, drift["psi_rad"][half], 1)[0]) if ts.size > 2 else float("nan")
    n = np.array([1.0, 1.0, -1.0, -1.0]) / 4.0
    w_true = np.stack([tel[:, COL[f"true_w{j}_rad_s"]] for j in range(1, 5)], axis=1)
    w_est = np.stack([tel[:, COL[f"w{j}_rad_s"]] for j in range(1, 5)], axis=1)
    v = np.stack([tel[:, COL[f"v{j}_V"]] for j in range(1, 5)], axis=1)[half]
    reversals = float(np.mean(np.sum(np.signbit(v[1:]) != np.signbit(v[:-1]), axis=0))) / float(ts[-1] - ts[0])
    plant = res.metrics.get("plant") or {}
    out = {"final_state": res.metrics["final_state"],
           "true_rms": {a: _rms(true[a][half]) for a in true},
           "estimate_rms": {a: _rms(est[a][half]) for a in est},
           "drift_rms": {a: _rms(drift[a][half]) for a in drift},
           "heading_drift_deg_per_s": math.degrees(rate),
           "null_speed_rms_rad_s": {"true": _rms((w_true @ n)[half]), "estimated": _rms((w_est @ n)[half])},
           "command_reversals_per_wheel_per_s": reversals,
           "command_rms_V": _rms(v),
           "slip_mean_abs_mps": (plant.get("slip_mps") or {}).get("mean_abs"),
           "wheel_torque_rms_Nm": (plant.get("wheel_torque_Nm") or {}).get("rms"),
           "control_tv_per_s": res.metrics["control_tv_per_s"]}
    return out, tel


def predicted_bands(cfg: Any) -> dict[str, float]:
    """The steady error bands the discrete switching predicts on x (module docstring) [m]."""
    r, J0, T = float(cfg.robot.r_m), float(cfg.robot.J0_Vs2_per_rad), float(cfg.loop.period_s)
    B = float(cfg.ntsm.B_xy_V) if cfg.ntsm.B_xy_V != "auto" else 8.0 * float(cfg.robot.d_bar_V)
    N = float(cfg.csm.N_xy_V) if cfg.csm.N_xy_V != "auto" else 8.0 * float(cfg.robot.d_bar_V)
    pq = cfg.ntsm.p / cfg.ntsm.q
    d_ntsm, d_csm = r * B * T / (4 * J0), r * N * T / (4 * J0)
    return {"edot_band_ntsm_mps": d_ntsm, "edot_band_csm_mps": d_csm,
            "ntsm_error_band_m": float(cfg.ntsm.lambda1) * d_ntsm ** pq,
            "csm_error_band_m": d_csm / float(cfg.csm.lambda_c1)}


def figure(path: Path, tels: dict[str, np.ndarray], seed: int) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(2, 2, figsize=(10, 6), sharex=True)
    for law, style in zip(LAWS, ("-", "--")):
        tel = tels[law]
        t = tel[:, COL["t_s"]]
        for k, (col, tcol, ref, scale, unit) in enumerate((("x_m", "true_x_m", "xr_m", 1e3, "mm"),
                                                           ("psi_rad", "true_psi_rad", "psir_rad", 180 / math.pi,
                                                            "deg"))):
            ax[0][k].plot(t, scale * (tel[:, COL[tcol]] - tel[:, COL[ref]]), style, label=f"{law.upper()}")
            ax[0][k].set_ylabel(f"true error {col[:-2] if k == 0 else 'psi'} [{unit}]")
            ax[1][k].plot(t, scale * np.abs(tel[:, COL["e" + col]]), style, lw=0.6, label=f"{law.upper()}")
            ax[1][k].set_yscale("log")
            ax[1][k].set_ylabel(f"|dead-reckoned error| [{unit}]")
            ax[1][k].set_xlabel("t [s]")
    for a in ax.flat:
        a.grid(True, alpha=0.3)
        a.legend(fontsize=8)
    fig.suptitle(f"Case 2, commissioned gains, seed {seed}: the true error (top) and the law's own (bottom)")
    fig.tight_layout()
    fig.savefig(path, dpi=90)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m mwomr.tools.studies.csm_circle", description=__doc__.split("\n\n")[0])
    p.add_argument("--config", required=True, help="the commissioned robot.toml")
    p.add_argument("--plant", choices=("ideal", "mujoco"), default="mujoco")
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--figure", help="write the seed-0 figure here (PNG)")
    a = p.parse_args(argv)
    if a.seeds < 1:
        p.error(f"--seeds {a.seeds}: at least 1")
    cfg = load_host_config(Path(a.config), a.plant)
    rows: dict[str, list[dict[str, Any]]] = {law: [] for law in LAWS}
    tels: dict[str, np.ndarray] = {}
    for seed in range(a.seeds):
        for law in LAWS:
            r, tel = one(cfg, law, seed)
            rows[law].append(r)
            if seed == 0:
                tels[law] = tel
    if a.figure:
        figure(Path(a.figure), tels, 0)
    summary: dict[str, dict[str, Any]] = {
        law: {part: {ax: statistics.median(r[part][ax] for r in rr) for ax in ("x_m", "y_m", "psi_rad")}
              for part in ("true_rms", "estimate_rms", "drift_rms")} for law, rr in rows.items()}
    for law, rr in rows.items():
        for key in ("heading_drift_deg_per_s", "command_reversals_per_wheel_per_s", "command_rms_V",
                    "slip_mean_abs_mps", "wheel_torque_rms_Nm", "control_tv_per_s"):
            vals = [r[key] for r in rr if r[key] is not None]
            summary[law][key] = statistics.median(vals) if vals else None
        summary[law]["null_speed_rms_rad_s"] = {
            k: statistics.median(r["null_speed_rms_rad_s"][k] for r in rr) for k in ("true", "estimated")}
    print(json.dumps({"seeds": a.seeds, "median": summary, "predicted": predicted_bands(cfg),
                      "final_states": {law: [r["final_state"] for r in rr] for law, rr in rows.items()}}, indent=2))
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
