"""The measurements behind ``ntsm-smooth`` (firmware/laws/ntsm_smooth.py), on the scalar closed loop (run_case).

    python -m mwomr.tools.studies.smooth_study check --seeds 20        # the issue's done-when, both cases
    python -m mwomr.tools.studies.smooth_study candidates --seeds 3    # the designs compared in the law's docstring
    python -m mwomr.tools.studies.smooth_study noise --seeds 3         # the e_dot noise the layer's floor is sized from

``check`` runs NTSM, CSM and ntsm-smooth on both cases with the default configuration for seeds 0..N-1 and
reports, per case, ntsm-smooth's control total variation (TV) and steady-state position error (RMS over the last
half: the plant's true pose, and dead-reckoned as the paper measured it beside) as ratios to NTSM's: per seed (the
worst seed) and of the means. The done-when: TV <= 0.2 x NTSM's and true error <= 1.5 x NTSM's on every seed.
``--config robot.toml --plant mujoco`` runs it in the faithful world with commissioned gains.

``candidates`` runs the alternatives the law's docstring lists. They are study code, not firmware: law objects
handed to the loop (``firmware.laws.StatefulLaw``); two of them keep an integrator between calls in their state
slot, which is exactly why they are not the firmware law.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import json
import math
import statistics
import sys
from math import copysign, sqrt
from pathlib import Path
from typing import Any, Callable, MutableSequence, Sequence

from ...firmware.laws import LAWS, StatefulLaw
from ...firmware.laws.common import mix_and_compensate, tracking_errors
from ...firmware.laws.gains import NtsmGains
from ...firmware.laws.ntsm_smooth import NtsmSmoothGains
from ...host_sim.batch import process_context
from ..runs.config import load_full_config, load_host_config
from ..runs.runner import run_case

CASES = ("lateral", "circle")


# --- the candidate designs (study only) ------------------------------------------------------------------------


def _sat(x: float) -> float:
    return 1.0 if x > 1.0 else (-1.0 if x < -1.0 else x)


class _Candidate(StatefulLaw):
    """A smooth NTSM variant: NTSM's surface and equivalent control, a different switching term.

    kind: "fixed" (sat(s/phi), phi fixed), "power" (sign(s) min(1, |s/phi|^alpha)), "sta" (super-twisting,
    normalised by phi: B (k1 sqrt|x| sign x + z), z' = k2 sign x, |z| <= 1), "cond" (sat(x + z), z' = k2 sat(x),
    a conditional integrator), "variable" (ntsm-smooth's own phi(e_dot), any rho). The integrators z of "sta" and
    "cond" live in the law object's state slot, which the loop resets at start.
    """

    def __init__(self, name: str, cfg: Any, kind: str, **opt: float) -> None:
        super().__init__(name, NtsmSmoothGains(cfg), (0.0, 0.0, 0.0))
        self.kind = kind
        self.opt = opt
        self.T = float(cfg.loop.period_s)

    def evaluate(self, pose: Sequence[float], w: Sequence[float], ref: Sequence[float], g: Any,
                 out: MutableSequence[float]) -> None:
        kind, opt, z = self.kind, self.opt, self.state
        tracking_errors(pose, w, ref, g, out)
        lam = (g.lam1, g.lam2, g.lam3)
        k = (g.k1, g.k2, g.k3)
        B = (g.B1, g.B2, g.B3)
        phi = opt.get("phi", 2e-3)
        phis = (phi, phi, opt.get("phi3", phi / 0.35))
        a = [0.0, 0.0, 0.0]
        for i in range(3):
            e, ed = out[7 + i], out[10 + i]
            s = e + lam[i] * copysign(abs(ed) ** g.pq, ed)
            out[4 + i] = s
            a[i] = g.c4J0_r * (ref[6 + i] - k[i] * copysign(abs(ed) ** g.two_minus_pq, ed))
            if kind == "variable":
                rho = opt["rho"]
                x = s / (g.layer_widths(out[10:13])[i] * g.rho / rho)
            else:
                x = s / phis[i]
            sgn = (x > 0) - (x < 0)
            if kind in ("fixed", "variable"):
                sw = _sat(x)
            elif kind == "power":
                sw = copysign(min(1.0, abs(x) ** opt["alpha"]), x)
            elif kind == "sta":
                sw = min(1.0, opt["k1"] * sqrt(abs(x))) * sgn + z[i]
                z[i] = _sat(z[i] + self.T * opt["k2"] * sgn)
            elif kind == "cond":
                sw = _sat(x + z[i])
                z[i] = _sat(z[i] + self.T * opt["k2"] * _sat(x))
            else:  # pragma: no cover
                raise ValueError(kind)
            a[i] -= B[i] * sw
        mix_and_compensate(a[0], a[1], a[2], g, out)
        if opt.get("null", 1.0):
            wn = g.kn4 * (((out[13] + out[14]) - out[15]) - out[16])
            out[0] -= wn
            out[1] -= wn
            out[2] += wn
            out[3] += wn


CANDIDATES: dict[str, tuple[str, dict[str, float]]] = {
    "fixed phi=0.6mm": ("fixed", {"phi": 0.6e-3, "null": 0.0}),
    "fixed phi=0.8mm": ("fixed", {"phi": 0.8e-3, "null": 0.0}),
    "fixed phi=2mm": ("fixed", {"phi": 2e-3, "null": 0.0}),
    "fixed phi=4mm": ("fixed", {"phi": 4e-3, "null": 0.0}),
    "power a=0.5 phi=4mm": ("power", {"phi": 4e-3, "alpha": 0.5, "null": 0.0}),
    "super-twisting phi=4mm": ("sta", {"phi": 4e-3, "k1": 0.5, "k2": 5.0, "null": 0.0}),
    "conditional integrator phi=4mm": ("cond", {"phi": 4e-3, "k2": 40.0, "null": 0.0}),
    "variable rho=0.5": ("variable", {"rho": 0.5, "null": 0.0}),
    "variable rho=1 kn=0": ("variable", {"rho": 1.0, "null": 0.0}),
    "variable rho=1.25": ("variable", {"rho": 1.25, "null": 0.0}),
}


# --- running -----------------------------------------------------------------------------------------------------


#: ``check --null-scale K`` runs NTSM a second time with its switching gain B scaled by K under this name: a change
#: that leaves the law as it is, to show how far the per-seed error ratio moves for a reason that is not the law's.
NULL_PREFIX = "ntsm@Bx"

#: A world to run in: (--config file or None, --plant or None). The default world is the configuration's own.
World = tuple[str | None, str | None]
DEFAULT_WORLD: World = (None, None)


def _one(job: tuple[str, str, int, dict[str, Any] | None] | tuple[str, str, int, dict[str, Any] | None, World]
         ) -> dict[str, Any]:
    case, controller, seed, overrides = job[:4]
    config, plant = job[4] if len(job) > 4 else DEFAULT_WORLD
    cfg = load_full_config(None) if config is None and plant is None else load_host_config(
        None if config is None else Path(config), plant)
    if overrides:
        cfg = cfg.replace(overrides)
    law: str | _Candidate = controller
    if controller.startswith(NULL_PREFIX):  # NTSM itself, its switching gain scaled: the null comparison
        k = float(controller[len(NULL_PREFIX):])
        g = NtsmGains(cfg)  # B as the law resolves it (the configuration may say "auto")
        cfg = cfg.replace({"ntsm": {"B_xy_V": k * g.B1, "B_psi_V_per_m": k * g.B3}})
        law = "ntsm"
    elif controller in CANDIDATES and controller not in LAWS:
        kind, opt = CANDIDATES[controller]
        law = _Candidate(controller, cfg, kind, **opt)  # a law object: the registry stays as it is
    result = run_case(cfg, case, law, seed=seed)
    m = result.metrics
    tr = m.get("truth") or {}
    return {"case": case, "controller": controller, "seed": seed, "final_state": m["final_state"],
            "position_m": m["steady_state_position_rms_m"], "true_position_m": tr.get("steady_state_position_rms_m"),
            "true_psi_rad": (tr.get("steady_state_rms") or {}).get("psi_rad"),
            "drift_m": tr.get("dead_reckoning_drift_m"),
            "drift_rms_m": None if result.telemetry is None else drift_rms(result.telemetry),
            "rotation_overcount": None if result.telemetry is None else rotation_overcount(result.telemetry, cfg),
            "tv_per_s": m["control_tv_per_s"], "saturated": m["saturated_fraction"]}


def drift_rms(tel: Any) -> float | None:
    """RMS over the last half of the run (the steady window of ``steady_state_position_rms_m``) of the distance
    between the true and the dead-reckoned position [m]: the part of the true error the law does not see. None
    without truth."""
    import numpy as np

    from ...firmware.rt.telemetry import COL

    t = tel[:, COL["t_s"]]
    half = t >= t[0] + 0.5 * (t[-1] - t[0])  # metrics' last half, to the row
    d = np.hypot(tel[half, COL["true_x_m"]] - tel[half, COL["x_m"]], tel[half, COL["true_y_m"]] - tel[half, COL["y_m"]])
    return float(np.sqrt(np.mean(d * d))) if d.size and np.isfinite(d).all() else None


def rotation_overcount(tel: Any, cfg: Any) -> float | None:
    """How much more the wheels turned than the body did, in yaw, over the run: the yaw that eq. 5 gives from the
    plant's true wheel speeds (nominal h, no odometry scale), over the true yaw travelled, minus 1. The dead
    reckoning's heading drifts by (1 + this) x odometry.rotation_scale - 1 of the yaw travelled. None without
    truth or without yaw travel (under 0.1 rad)."""
    import numpy as np

    from ...firmware.rt.telemetry import COL

    tw = tel[:, [COL[f"true_w{i}_rad_s"] for i in range(1, 5)]]
    t = tel[:, COL["t_s"]]
    psi = np.unwrap(tel[:, COL["true_psi_rad"]])
    if not (np.isfinite(tw).all() and np.isfinite(psi).all()) or abs(psi[-1] - psi[0]) < 0.1:
        return None
    r4_ab = 0.25 * float(cfg.robot.r_m) / float(cfg.robot.a_m + cfg.robot.b_m)
    yaw_rate = r4_ab * (tw[:, 0] - tw[:, 1] - tw[:, 2] + tw[:, 3])  # eq. 5's third row [rad/s]
    wheels = float(np.sum(yaw_rate[1:] * np.diff(t)))
    return wheels / float(psi[-1] - psi[0]) - 1.0


def run_jobs(jobs: Sequence[Any], workers: int,
             progress: Callable[[int, int], None] | None = None) -> list[dict[str, Any]]:
    out: list[dict[str, Any]] = []
    with cf.ProcessPoolExecutor(max_workers=workers, mp_context=process_context()) as pool:
        for i, r in enumerate(pool.map(_one, jobs), start=1):
            out.append(r)
            if progress is not None:
                progress(i, len(jobs))
    return out


def _edot_noise(job: tuple[str, str, int]) -> list[float]:
    """RMS of (estimated - true) e_dot per axis over the last half of a run, above 20 Hz (a 50 ms moving mean
    removed): the sensing noise the layer's floor sigma is sized from."""
    import numpy as np

    from ...firmware.rt.telemetry import COL

    case, controller, seed = job
    cfg = load_full_config(None)
    tel = run_case(cfg, case, controller, seed=seed).telemetry
    if tel is None:  # pragma: no cover - a 15 s run is far within KEEP_TELEMETRY_MAX_ROWS
        raise RuntimeError(f"{case}/{controller} seed {seed}: no telemetry kept")
    r4, ab = 0.25 * float(cfg.robot.r_m), float(cfg.robot.a_m + cfg.robot.b_m)

    def qdot(psi_col: str, w_prefix: str) -> np.ndarray:
        psi = tel[:, COL[psi_col]]
        w = tel[:, [COL[f"{w_prefix}{i}_rad_s"] for i in range(1, 5)]]
        A, C = np.sin(psi) + np.cos(psi), np.cos(psi) - np.sin(psi)
        w13, w24 = w[:, 0] + w[:, 2], w[:, 1] + w[:, 3]
        return np.stack([r4 * (C * w24 - A * w13), r4 * (C * w13 + A * w24),
                         r4 / ab * (w[:, 0] - w[:, 1] - w[:, 2] + w[:, 3])], axis=1)

    err = qdot("psi_rad", "w") - qdot("true_psi_rad", "true_w")  # Q_r_dot cancels in e_dot's error
    n = int(round(0.05 / float(cfg.loop.period_s)))
    kernel = np.ones(n) / n
    half = tel[:, COL["t_s"]] >= 0.5 * tel[-1, COL["t_s"]]
    out = []
    for i in range(3):
        hp = err[:, i] - np.convolve(err[:, i], kernel, mode="same")
        out.append(float(np.sqrt(np.mean(hp[half] ** 2))))
    return out


def noise(seeds: int, workers: int, progress: Callable[[int, int], None] | None = None) -> dict[str, Any]:
    """sigma_x, sigma_y, sigma_psi of the e_dot estimate (mean over both cases and the seeds) per controller."""
    res: dict[str, Any] = {"seeds": seeds, "edot_noise_rms": {}}
    jobs = [(c, law, s) for law in ("ntsm", "ntsm-smooth") for c in CASES for s in range(seeds)]
    with cf.ProcessPoolExecutor(max_workers=workers, mp_context=process_context()) as pool:
        rows = []
        for i, r in enumerate(pool.map(_edot_noise, jobs), start=1):
            rows.append(r)
            if progress is not None:
                progress(i, len(jobs))
    for law in ("ntsm", "ntsm-smooth"):
        sel = [r for j, r in zip(jobs, rows) if j[1] == law]
        res["edot_noise_rms"][law] = [statistics.fmean(r[i] for r in sel) for i in range(3)]
    return res


def check(seeds: int, workers: int, progress: Callable[[int, int], None] | None = None,
          world: World = DEFAULT_WORLD, laws: Sequence[str] = ("ntsm", "csm", "ntsm-smooth"),
          first_seed: int = 0, null_scale: float | None = None) -> dict[str, Any]:
    """The done-when figures over seeds first_seed..first_seed+seeds-1 (see the module docstring), in ``world``
    (a commissioned file and the MuJoCo plant: ``--config robot.toml --plant mujoco``). ``null_scale`` K also runs
    NTSM with B x K (:data:`NULL_PREFIX`) and reports its ratios to NTSM beside ntsm-smooth's."""
    seed_list = list(range(first_seed, first_seed + seeds))
    names = list(laws) + ([f"{NULL_PREFIX}{null_scale:g}"] if null_scale is not None else [])
    jobs = [(c, law, s, None, world) for c in CASES for law in names for s in seed_list]
    rows = run_jobs(jobs, workers, progress)
    res: dict[str, Any] = {"seeds": seed_list, "world": {"config": world[0], "plant": world[1]}, "cases": {},
                           "null": names[-1] if null_scale is not None else None}
    for case in CASES:
        by = {law: {r["seed"]: r for r in rows if r["case"] == case and r["controller"] == law} for law in names}
        res["cases"][case] = _case_summary(by, seed_list, res["null"])
    return res


#: The promise's bounds (issue 21): TV <= 0.2 x NTSM's at <= 1.5 x its steady error.
TV_BOUND, ERROR_BOUND = 0.2, 1.5


def _case_summary(by: dict[str, dict[int, dict[str, Any]]], seed_list: Sequence[int],
                  null: str | None) -> dict[str, Any]:
    """One case's ratios to NTSM: per seed, the worst seed, of the means, and the paired statistic."""
    from ..runs.claims import bootstrap_median_ci

    def ratios(law: str, key: str) -> list[float]:
        return [by[law][s][key] / by["ntsm"][s][key] for s in seed_list]

    tv, err, terr = (ratios("ntsm-smooth", k) for k in ("tv_per_s", "position_m", "true_position_m"))
    mean = {law: {k: statistics.fmean(r[k] for r in by[law].values())
                  for k in ("position_m", "true_position_m", "tv_per_s", "saturated")} for law in by}
    med, lo, hi = bootstrap_median_ci(terr)
    out: dict[str, Any] = {
        "mean": mean,
        "tv_ratio_per_seed": tv, "error_ratio_per_seed": err, "true_error_ratio_per_seed": terr,
        "tv_ratio_worst_seed": max(tv),
        "tv_ratio_of_means": mean["ntsm-smooth"]["tv_per_s"] / mean["ntsm"]["tv_per_s"],
        "error_ratio_worst_seed": max(err),
        "error_ratio_of_means": mean["ntsm-smooth"]["position_m"] / mean["ntsm"]["position_m"],
        "true_error_ratio_worst_seed": max(terr),
        "true_error_ratio_of_means": mean["ntsm-smooth"]["true_position_m"] / mean["ntsm"]["true_position_m"],
        # The paired statistic of issue 21 (the claims' own): the median per-seed ratio, its bootstrap 95 %
        # interval, and the share of seeds within the bound.
        "true_error_ratio_median_ci": [med, lo, hi],
        "true_error_share_within": sum(x <= ERROR_BOUND for x in terr) / len(terr),
        # Per seed, what the true error is made of: the dead reckoning's drift (RMS of |true - estimated
        # position| over the steady window) and the true heading's steady RMS, for NTSM and ntsm-smooth.
        "drift_rms_m_per_seed": {law: [by[law][s]["drift_rms_m"] for s in seed_list]
                                 for law in ("ntsm", "ntsm-smooth")},
        "true_position_m_per_seed": {law: [by[law][s]["true_position_m"] for s in seed_list]
                                     for law in ("ntsm", "ntsm-smooth")},
        "true_psi_rad_per_seed": {law: [by[law][s]["true_psi_rad"] for s in seed_list]
                                  for law in ("ntsm", "ntsm-smooth")},
        "rotation_overcount_per_seed": {law: [by[law][s]["rotation_overcount"] for s in seed_list] for law in by},
        "faults": {law: sum(r["final_state"] != "STOPPED" for r in by[law].values()) for law in by},
        # True pose first (the plant knows it); the dead-reckoned ratio is reported beside, not judged: on the
        # ideal plant both laws hold their own estimate to a few um, under one encoder count of wheel rim
        # (2 pi r / counts_per_rev = 77 um), where the ratio is the quantisation's, 0.8-1.9 from seed to seed.
        "met": max(tv) <= TV_BOUND and max(terr) <= ERROR_BOUND,
        "met_paired": max(tv) <= TV_BOUND and hi <= ERROR_BOUND,
    }
    if null is not None:
        nerr = ratios(null, "true_position_m")
        out["null_true_error_ratio_per_seed"] = nerr
        out["null_true_error_ratio_worst_seed"] = max(nerr)
        out["null_true_error_ratio_median_ci"] = list(bootstrap_median_ci(nerr))
    return out


def candidates(seeds: int, workers: int, progress: Callable[[int, int], None] | None = None,
               overrides: dict[str, Any] | None = None, only: Sequence[str] | None = None) -> dict[str, Any]:
    names = list(only) if only else ["ntsm", "csm", "ntsm-smooth", *CANDIDATES]
    jobs = [(c, name, s, overrides) for name in names for c in CASES for s in range(seeds)]
    rows = run_jobs(jobs, workers, progress)
    table: dict[str, Any] = {}
    for name in names:
        table[name] = {}
        for case in CASES:
            rr = [r for r in rows if r["controller"] == name and r["case"] == case]
            table[name][case] = {k: statistics.fmean(r[k] for r in rr) for k in ("position_m", "true_position_m",
                                                                               "tv_per_s")}
            table[name][case]["faults"] = sum(r["final_state"] != "STOPPED" for r in rr)
    return {"seeds": seeds, "overrides": overrides, "table": table}


def _print_check(res: dict[str, Any], config: str | None, plant: str | None) -> None:
    """The ``check`` report, one block per case."""
    where = f"--config {config}" if config else "default configuration"
    print(f"seeds {res['seeds'][0]}..{res['seeds'][-1]}, {where}, plant {plant or 'as configured'}, scalar "
          "closed loop (run_case)")
    for case, r in res["cases"].items():
        m = r["mean"]
        print(f"{case}: mean position " + ", ".join(
            f"{law} {1e3 * m[law]['position_m']:.4f} mm (true {1e3 * m[law]['true_position_m']:.4f})"
            for law in m) + "; TV " + ", ".join(f"{law} {m[law]['tv_per_s']:.1f}" for law in m) + " 1/s")
        print(f"  ntsm-smooth / NTSM: TV ratio worst seed {r['tv_ratio_worst_seed']:.4f} (of means "
              f"{r['tv_ratio_of_means']:.4f}); error ratio worst seed {r['error_ratio_worst_seed']:.3f} (of "
              f"means {r['error_ratio_of_means']:.3f}; true error worst seed "
              f"{r['true_error_ratio_worst_seed']:.3f}, of means {r['true_error_ratio_of_means']:.3f});"
              f" faults {r['faults']}; done-when {'met' if r['met'] else 'NOT met'}")
        med, lo, hi = r["true_error_ratio_median_ci"]
        print(f"  paired: true error ratio median {med:.3f} (95 % interval {lo:.3f}-{hi:.3f}), within "
              f"{ERROR_BOUND} on {100 * r['true_error_share_within']:.0f} % of seeds; paired verdict "
              f"{'met' if r['met_paired'] else 'NOT met'}")
        if res["null"] is not None:
            nm, nlo, nhi = r["null_true_error_ratio_median_ci"]
            print(f"  null ({res['null']} / NTSM, the same law): true error ratio worst seed "
                  f"{r['null_true_error_ratio_worst_seed']:.3f}, median {nm:.3f} ({nlo:.3f}-{nhi:.3f}); per seed "
                  + ", ".join(f"{sd}: {x:.2f}" for sd, x in zip(res["seeds"], r["null_true_error_ratio_per_seed"])))
        dn, ds = r["drift_rms_m_per_seed"]["ntsm"], r["drift_rms_m_per_seed"]["ntsm-smooth"]
        pn, ps = r["true_psi_rad_per_seed"]["ntsm"], r["true_psi_rad_per_seed"]["ntsm-smooth"]
        tn, ts = r["true_position_m_per_seed"]["ntsm"], r["true_position_m_per_seed"]["ntsm-smooth"]
        print("  per seed, NTSM / ntsm-smooth: true error [mm], its dead-reckoning drift RMS [mm], true heading "
              "RMS [deg]: " + ", ".join(
                  f"{sd}: {1e3 * e_:.2f}/{1e3 * f_:.2f}, {1e3 * a_:.2f}/{1e3 * b_:.2f}, "
                  f"{math.degrees(c_):.3f}/{math.degrees(d_):.3f}"
                  for sd, e_, f_, a_, b_, c_, d_ in zip(res["seeds"], tn, ts, dn, ds, pn, ps)))
        oc = r["rotation_overcount_per_seed"]
        if all(x is not None for v in oc.values() for x in v):
            print("  per seed, the wheels' yaw over the body's, minus 1 [%], " + " / ".join(oc) + ": " + ", ".join(
                f"{sd}: " + "/".join(f"{100 * oc[law][i]:.3f}" for law in oc) for i, sd in enumerate(res["seeds"])))
        print("  per seed (TV ratio, true error ratio, dead-reckoned error ratio): " + ", ".join(
            f"{sd}: {t:.3f}/{te:.2f}/{e:.2f}" for sd, t, te, e in zip(
                res["seeds"], r["tv_ratio_per_seed"], r["true_error_ratio_per_seed"], r["error_ratio_per_seed"])))


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m mwomr.tools.studies.smooth_study", description=__doc__.split("\n\n")[0])
    p.add_argument("what", choices=("check", "candidates", "noise"))
    p.add_argument("--seeds", type=int, default=20)
    p.add_argument("--first-seed", type=int, default=0, help="check: the seeds are first-seed .. first-seed+seeds-1")
    p.add_argument("--config", help="check: a configuration file (a commissioned robot.toml) for every run")
    p.add_argument("--plant", choices=("ideal", "mujoco"), help="check: the world (default the configuration's)")
    p.add_argument("--laws", default="ntsm,csm,ntsm-smooth", help="check: the laws run (ntsm and ntsm-smooth at least)")
    p.add_argument("--null-scale", type=float, metavar="K",
                   help="check: also run NTSM with its B x K (0 < K), the same law: its per-seed ratios to NTSM beside")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--json", action="store_true")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="candidates: a configuration override, e.g. plant.inertia_scale=0.6 (repeatable)")
    p.add_argument("--only", help="candidates: comma-separated subset of the controllers and candidates")
    a = p.parse_args(argv)
    overrides: dict[str, dict[str, Any]] = {}
    for item in a.set:
        key, _, value = item.partition("=")
        sec, _, name = key.partition(".")
        overrides.setdefault(sec, {})[name] = json.loads(value)
    from ..runs.progress import Progress

    bar = Progress(1, a.what)

    def prog(d: int, t: int) -> None:
        bar.total = t
        bar.update(d)

    if a.what == "check":
        laws = [x.strip() for x in a.laws.split(",") if x.strip()]
        if not {"ntsm", "ntsm-smooth"} <= set(laws) or not set(laws) <= set(LAWS):
            p.error(f"--laws {a.laws}: must name ntsm and ntsm-smooth, of {', '.join(LAWS)}")
        if a.seeds < 1 or a.first_seed < 0:
            p.error(f"--seeds {a.seeds} --first-seed {a.first_seed}: at least one seed, from 0")
        if a.null_scale is not None and not 0.0 < a.null_scale < 10.0:
            p.error(f"--null-scale {a.null_scale}: a factor in (0, 10)")
        res = check(a.seeds, a.workers, prog, (a.config, a.plant), laws, a.first_seed, a.null_scale)
    elif a.what == "noise":
        res = noise(a.seeds, a.workers, prog)
    else:
        only = [x.strip() for x in a.only.split(",")] if a.only else None
        res = candidates(a.seeds, a.workers, prog, overrides or None, only)
    bar.close()
    if a.json:
        print(json.dumps(res, indent=2))
        return 0
    if a.what == "noise":
        for law, (sx, sy, sp) in res["edot_noise_rms"].items():
            print(f"{law}: RMS of the e_dot estimation error above 20 Hz, seeds 0..{a.seeds - 1}, both cases: "
                  f"x {sx:.2e} m/s, y {sy:.2e} m/s, psi {sp:.2e} rad/s")
    elif a.what == "check":
        _print_check(res, a.config, a.plant)
    else:
        print(f"mean over seeds 0..{a.seeds - 1}: position [mm] (true) / TV [1/s], Case 1 | Case 2"
              + (f"; overrides {overrides}" if overrides else ""))
        for name, r in res["table"].items():
            cells = [f"{1e3 * r[c]['position_m']:.4f} ({1e3 * r[c]['true_position_m']:.4f}) / {r[c]['tv_per_s']:.1f}"
                     + (f" [{r[c]['faults']} faulted]" if r[c]["faults"] else "") for c in CASES]
            print(f"  {name:<38} {cells[0]:<34} | {cells[1]}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
