"""How much the MuJoCo world's seeds differ: Case 2 (circle) with one law on N seeds, the true steady heading RMS
and what each seed drew (``host_sim/variation.py``), as min / median / max; and the wall time of one run.

``python -m mwomr.tools.studies.world_spread --seeds 10`` prints the table docs/world.md quotes;
``--no-variation`` runs the nominal robot on every seed (``variation.enabled = false``: only the chassis
disturbance differs, the world before the variation was drawn). ``--time N`` times one 15 s run N times instead.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from typing import Any, Sequence

from ..errors import refused
from ..runs.config import load_host_config
from ..runs.runner import run_case
from ..runs.world_runs import headline


def _spread(xs: Sequence[float]) -> dict[str, float]:
    return {"min": min(xs), "median": statistics.median(xs), "max": max(xs)}


def world_spread(seeds: int, controller: str = "ntsm", variation: bool = True,
                 duration_s: float | None = None, identified: bool = False,
                 disturbance: bool = True) -> dict[str, Any]:
    """Run Case 2 on seeds 0..seeds-1 of the MuJoCo world and summarise.

    ``identified``: the firmware's J0, b0 and d_bar from ``mwomr identify`` on the nominal robot (seed 0,
    variation off) instead of the paper's, as the faithful report runs; one identification for the whole fleet,
    so each drawn robot differs from the model the law was given. ``disturbance=False``: no chassis disturbance
    (``physics.disturbance_force_N = disturbance_torque_Nm = 0``), so that only the drawn robot differs between
    seeds.

    Returns
    -------
    dict
        ``heading_rms_deg`` {min, median, max} (true pose, steady state), ``wall_s`` {min, median, max} per run,
        ``saturated_fraction`` {min, median, max} (share of cycles with a saturated command),
        ``drawn`` {name: {min, median, max}} over the seeds (each per-wheel figure flattened over the wheels),
        and ``runs``: per seed its heading RMS, final state, wall time and draw.
    """
    cfg = load_host_config(None, "mujoco")
    if identified:
        from ..runs.world_runs import identify_on_world

        nominal = cfg.replace({"variation": {"enabled": False}}) if "variation" in cfg.as_dict() else cfg
        cfg = cfg.replace(identify_on_world(nominal, seed=0).overrides())
    if "variation" in cfg.as_dict():
        cfg = cfg.replace({"variation": {"enabled": variation}})
    if not disturbance:
        cfg = cfg.replace({"physics": {"disturbance_force_N": 0.0, "disturbance_torque_Nm": 0.0}})
    runs = []
    for seed in range(seeds):
        t0 = time.perf_counter()
        res = run_case(cfg, "circle", controller, seed=seed, duration_s=duration_s)
        wall = time.perf_counter() - t0
        h = headline(res.metrics)
        runs.append({"seed": seed, "heading_rms_deg": h["true_ss_rms_psi_deg"],
                     "saturated_fraction": h["saturated_fraction"], "final_state": res.final_state,
                     "wall_s": wall, "drawn": res.metrics.get("plant", {}).get("drawn")})
    drawn: dict[str, list[float]] = {}
    for r in runs:
        for name, v in (r["drawn"] or {}).items():
            if name == "seed":
                continue
            if isinstance(v, (int, float)) and not isinstance(v, bool):
                drawn.setdefault(name, []).append(float(v))
            elif isinstance(v, list) and all(isinstance(x, (int, float)) for x in v):
                drawn.setdefault(name, []).extend(float(x) for x in v)
    return {"controller": controller, "variation": variation, "seeds": seeds, "identified": identified,
            "disturbance": disturbance,
            "robot": {k: cfg.robot.as_dict()[k] for k in ("J0_Vs2_per_rad", "b0_Vs_per_rad", "d_bar_V")},
            "heading_rms_deg": _spread([float(r["heading_rms_deg"]) for r in runs]),
            "saturated_fraction": _spread([float(r["saturated_fraction"]) for r in runs]),
            "wall_s": _spread([r["wall_s"] for r in runs]),
            "drawn": {k: _spread(v) for k, v in drawn.items()}, "runs": runs}


def run_cost(reps: int, controller: str = "ntsm") -> dict[str, Any]:
    """Wall and CPU time of one Case 2 run (15 s, seed 0) on the MuJoCo world, ``reps`` times.

    Returns
    -------
    dict
        ``wall_s`` and ``cpu_s`` {min, median, max} over the repetitions, and ``reps``. On a shared machine the
        CPU time (``time.process_time``) is the steadier of the two: the wall time also counts the other jobs.
    """
    cfg = load_host_config(None, "mujoco")
    walls, cpus = [], []
    for _ in range(reps):
        t0, c0 = time.perf_counter(), time.process_time()
        run_case(cfg, "circle", controller, seed=0)
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    return {"reps": reps, "wall_s": _spread(walls), "cpu_s": _spread(cpus)}


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: print the spread as a table (or JSON with ``--json``)."""
    ap = argparse.ArgumentParser(prog="python -m mwomr.tools.studies.world_spread", description=__doc__)
    ap.add_argument("--seeds", type=int, default=10, help="seeds 0..N-1 (default 10)")
    ap.add_argument("--controller", default="ntsm", help="ntsm, csm or ntsm-smooth (default ntsm)")
    ap.add_argument("--no-variation", action="store_true", help="variation.enabled = false on every seed")
    ap.add_argument("--identified", action="store_true",
                    help="J0, b0, d_bar from mwomr identify on the nominal robot instead of the paper's")
    ap.add_argument("--no-disturbance", action="store_true",
                    help="no chassis disturbance: only the drawn robot differs between seeds")
    ap.add_argument("--json", action="store_true", help="print the result as JSON")
    ap.add_argument("--time", type=int, default=0, metavar="N",
                    help="instead: time one 15 s Case 2 run (seed 0) N times, wall and CPU")
    a = ap.parse_args(argv)
    if refused("--seeds = ", a.seeds, "must be at least 1", 1) or refused("--time = ", a.time, "must be at least 0", 0):
        return 2
    if a.time:
        cost = run_cost(a.time, a.controller)
        if a.json:
            print(json.dumps(cost, indent=2))
        else:
            for k in ("wall_s", "cpu_s"):
                c = cost[k]
                print(f"one Case 2 run, {k}: min {c['min']:.3f}  median {c['median']:.3f}  max {c['max']:.3f}"
                      f"  ({cost['reps']} runs)")
        return 0
    out = world_spread(a.seeds, a.controller, not a.no_variation, identified=a.identified,
                       disturbance=not a.no_disturbance)
    if a.json:
        print(json.dumps(out, indent=2))
        return 0
    print(f"Case 2 (circle), {a.controller}, MuJoCo world, seeds 0..{a.seeds - 1}, "
          f"variation {'on' if out['variation'] else 'off'}, "
          + ("J0 {J0_Vs2_per_rad:.4g}, b0 {b0_Vs_per_rad:.4g}, d_bar {d_bar_V:.4g} (identified on the nominal robot)"
             .format(**out["robot"]) if a.identified else "the paper's J0, b0, d_bar")
          + ("" if out["disturbance"] else ", no chassis disturbance"))
    print(f"{'figure':<34} {'min':>12} {'median':>12} {'max':>12}")
    rows = [("true steady heading RMS [deg]", out["heading_rms_deg"]),
            ("saturated share of cycles", out["saturated_fraction"]), ("wall time per run [s]", out["wall_s"])]
    rows += [(f"drawn {k}", v) for k, v in sorted(out["drawn"].items())]
    for name, s in rows:
        print(f"{name:<34} {s['min']:>12.6g} {s['median']:>12.6g} {s['max']:>12.6g}")
    states = sorted({r["final_state"] for r in out["runs"]})
    print("final states: " + ", ".join(states))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
