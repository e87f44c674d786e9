"""Timestep and solver study of the MuJoCo world: are the reported errors converged?

For each MuJoCo timestep (the loop stays at ``loop.period_s``; the plant takes ``period / timestep`` sub-steps),
run Case 1 and Case 2 closed loop and report the figures the reality-gap table uses: Case 1's steady-state X
error and Case 2's peak and steady heading error, against the true pose. The criterion: halving the timestep
changes each figure by less than 5 % (of the figure, or of a floor for figures near zero, below). A single run's
figure moves by a few per cent from seed to seed (the disturbance), as much as the timestep moves it: with
``--seeds N`` the criterion is applied to the mean over N seeds.

Run it::

    python -m mwomr.tools.studies.convergence                 # ntsm; timesteps 1, 0.5, 0.25 ms
    python -m mwomr.tools.studies.convergence --laws ntsm csm ntsm-smooth --solvers
    python -m mwomr.tools.studies.convergence --laws ntsm csm ntsm-smooth --timesteps-ms 1 0.5 --seeds 4

The firmware runs the faithful report's configuration (:func:`mwomr.tools.runs.world_runs.faithful_config`):
the paper's gains, ``encoder.counts_per_rev`` set to this world's encoder (64 x 50 = 3200 counts per wheel
revolution: the firmware must know its own hardware), and J0, b0, d_bar identified on the world once, at the
first timestep (the firmware does not change with the world's integration step). ``--defaults`` runs the
firmware's defaults instead.
"""

from __future__ import annotations

import argparse
import math
import sys
from typing import Any, Sequence

from ..runs.runner import run_case
from ..runs.world_runs import headline, identify_on_world, world_config

# Figures reported per case, and the floor below which a change is compared with the floor instead of the
# figure itself (a steady heading error of a few hundredths of a degree is at the encoder's resolution).
FIGURES = {
    "lateral": (("true_ss_rms_x_mm", 1.0),),
    "circle": (("true_peak_psi_deg", 0.1), ("true_ss_rms_psi_deg", 0.05)),
}


def run_study(
    base: Any,
    timesteps: Sequence[float] = (0.001, 0.0005, 0.00025),
    laws: Sequence[str] = ("ntsm",),
    variants: Sequence[tuple[str, dict[str, Any]]] = (),
    seeds: Sequence[int] = (0,),
    firmware: dict[str, dict[str, Any]] | None = None,
) -> list[dict[str, Any]]:
    """Rows of {law, case, timestep_s, variant, figures...}, each figure the mean over ``seeds`` (with its sample
    standard deviation as ``sd_<figure>`` when there are several); ``variants`` adds (label, physics overrides)
    at the first timestep. ``firmware`` overrides apply at every timestep (the identified J0, b0, d_bar)."""
    rows = []
    runs: list[tuple[float, str, dict[str, Any]]] = [(ts, "", {}) for ts in timesteps]
    runs += [(timesteps[0], label, ov) for label, ov in variants]
    for law in laws:
        for case in FIGURES:
            for ts, label, ov in runs:
                cfg = world_config(base, ts, **ov)
                if firmware:
                    cfg = cfg.replace(firmware)
                per_seed = []
                walls = []
                states = set()
                for seed in seeds:
                    res = run_case(cfg, case, law, seed=seed)
                    per_seed.append(headline(res.metrics))
                    walls.append(res.wall_s)
                    states.add(res.metrics["final_state"])
                row: dict[str, Any] = {"law": law, "case": case, "timestep_s": ts, "variant": label,
                                       "final_state": "/".join(sorted(states)), "wall_s": sum(walls) / len(walls),
                                       "seeds": len(seeds)}
                for key in per_seed[0]:
                    vals = [v for v in (h[key] for h in per_seed) if v is not None]
                    row[key] = sum(vals) / len(vals) if vals else None
                    if len(vals) > 1:
                        m = row[key]
                        row["sd_" + key] = math.sqrt(sum((v - m) ** 2 for v in vals) / (len(vals) - 1))
                rows.append(row)
    return rows


def changes(rows: list[dict[str, Any]], timesteps: Sequence[float]) -> list[dict[str, Any]]:
    """Relative change of each figure from each timestep to its half, per law and case."""
    out = []
    plain = [r for r in rows if not r["variant"]]
    for law in sorted({r["law"] for r in plain}):
        for case, figs in FIGURES.items():
            by_ts = {r["timestep_s"]: r for r in plain if r["law"] == law and r["case"] == case}
            for a, b in zip(timesteps, timesteps[1:]):
                if a not in by_ts or b not in by_ts:
                    continue
                for name, floor in figs:
                    va, vb = by_ts[a][name], by_ts[b][name]
                    rel = abs(va - vb) / max(abs(vb), floor)
                    out.append({"law": law, "case": case, "figure": name, "from_s": a, "to_s": b,
                                "value_from": va, "value_to": vb, "change": rel, "ok": rel < 0.05})
    return out


def _fmt(x: Any) -> str:
    if isinstance(x, float):
        return f"{x:.4g}"
    return str(x)


def main(argv: Sequence[str] | None = None) -> int:
    from ..runs.config import load_full_config

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--laws", nargs="+", default=["ntsm"], choices=["ntsm", "csm", "ntsm-smooth"])
    ap.add_argument("--timesteps-ms", nargs="+", type=float, default=[1.0, 0.5, 0.25])
    ap.add_argument("--solvers", action="store_true", help="also PGS and a pyramidal cone at the first timestep")
    ap.add_argument("--seeds", type=int, default=1, help="average each figure over this many seeds (0, 1, ...)")
    ap.add_argument("--defaults", action="store_true", help="the firmware's defaults instead of the identified J0, "
                                                             "b0, d_bar")
    args = ap.parse_args(argv)
    base = load_full_config(None)
    ts = [t * 1e-3 for t in args.timesteps_ms]
    variants = [("PGS", {"solver": "PGS"}), ("pyramidal", {"cone": "pyramidal"})] if args.solvers else []
    firmware = None
    if not args.defaults:
        ident = identify_on_world(world_config(base, ts[0]))
        firmware = ident.overrides()
        print(f"identified at {ts[0] * 1e3:g} ms: " + ", ".join(f"{k} = {v:.4g}" for k, v in firmware["robot"].items()))
    rows = run_study(base, ts, args.laws, variants, tuple(range(args.seeds)), firmware)
    cols = ["law", "case", "timestep_s", "variant", "true_ss_rms_x_mm", "true_peak_psi_deg", "true_ss_rms_psi_deg",
            "dr_ss_rms_x_mm", "dr_peak_psi_deg", "dr_ss_rms_psi_deg", "saturated_fraction", "final_state", "wall_s"]
    if args.seeds > 1:
        cols[7:7] = ["sd_true_ss_rms_x_mm", "sd_true_peak_psi_deg", "sd_true_ss_rms_psi_deg"]
    print("| " + " | ".join(cols) + " |")
    print("|" + "---|" * len(cols))
    for r in rows:
        print("| " + " | ".join(_fmt(r.get(c)) for c in cols) + " |")
    print()
    ch = changes(rows, ts)
    print("| law | case | figure | dt -> dt/2 [ms] | value | value at dt/2 | change | < 5 % |")
    print("|---|---|---|---|---|---|---|---|")
    for c in ch:
        print(f"| {c['law']} | {c['case']} | {c['figure']} | {c['from_s'] * 1e3:g} -> {c['to_s'] * 1e3:g} | "
              f"{c['value_from']:.4g} | {c['value_to']:.4g} | {100 * c['change']:.2f} % | "
              f"{'yes' if c['ok'] else 'NO'} |")
    return 0 if all(c["ok"] for c in ch if math.isclose(c["from_s"], ts[0])) else 1


if __name__ == "__main__":
    sys.exit(main())
