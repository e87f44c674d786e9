"""The closed loop at each tested loop rate (``firmware/target.py``: ``TESTED_PERIODS_S``), as
``tests/host_sim/test_rates_closed_loop.py`` judges it, printed as a table (docs/target-budget.md, "Running at
500 Hz or 250 Hz"):

    python -m mwomr.tools.target.rates [--world ideal|mujoco] [--laws ntsm,csm,ntsm-smooth] [--duration 3]
        [--seed 0] [--localization dead_reckoning|ekf] [--json]

Case 2 (the circle, started 0.1 m off in x and y). Per run: the start error, the largest dead-reckoned position
and heading tracking errors in each quarter of the second half (what the law acts on), and the largest true
position error in the last quarter (the dead reckoning's drift on the world included). With ``--localization ekf``
the law acts on the fused estimate (``localization.mode``; the loopback world's beacon fixes) and "DR" reads as
that estimate. Exit 0, or 2 for bad input.
"""

from __future__ import annotations

import json
import sys
from typing import Any

from ..cli.main import RaisingParser

LAWS = ("ntsm", "csm", "ntsm-smooth")
WORLDS = ("ideal", "mujoco")
LOCALIZATIONS = ("dead_reckoning", "ekf")


def rate_run(world: str, law: str, period_s: float, duration_s: float = 3.0, seed: int = 0,
             localization: str = "dead_reckoning") -> dict[str, Any]:
    """One Case 2 run at ``period_s`` on ``world`` with ``localization.mode = localization``; the figures of the
    module's docstring ([m], [rad])."""
    import numpy as np

    from ...firmware.rt.telemetry import COL
    from ..runs.config import load_full_config
    from ..runs.runner import run_case

    cfg = load_full_config(None).replace({"loop": {"period_s": period_s}, "localization": {"mode": localization}})
    if world == "mujoco":
        from ..studies.world import world_config

        cfg = world_config(cfg)
    res = run_case(cfg, "circle", law, seed=seed, duration_s=duration_s, handle_signals=False)
    tel = res.telemetry
    if tel is None:
        raise RuntimeError(f"circle, {law}, period {period_s} s: the run kept no telemetry")
    n = tel.shape[0]
    e = np.hypot(tel[:, COL["ex_m"]], tel[:, COL["ey_m"]])
    psi = np.abs(tel[:, COL["epsi_rad"]])
    true_e = np.hypot(tel[:, COL["true_x_m"]] - tel[:, COL["xr_m"]], tel[:, COL["true_y_m"]] - tel[:, COL["yr_m"]])
    q3, q4 = slice(n // 2, 3 * n // 4), slice(3 * n // 4, n)
    return {"world": world, "law": law, "period_s": period_s, "localization": localization,
            "state": res.metrics["final_state"], "rows": n,
            "nonfinite": res.metrics["nonfinite_error_rows"], "e0": float(e[0]),
            "e_q": (float(e[q3].max()), float(e[q4].max())), "psi_peak": float(psi.max()),
            "psi_q": (float(psi[q3].max()), float(psi[q4].max())), "true_q4": float(true_e[q4].max())}


def main(argv: list[str] | None = None) -> int:
    ap = RaisingParser(prog="python -m mwomr.tools.target.rates",
                       description=(__doc__ or "").split("\n\n")[0])
    ap.add_argument("--world", choices=WORLDS, default="ideal")
    ap.add_argument("--laws", default=",".join(LAWS), help="comma-separated, of " + ", ".join(LAWS))
    ap.add_argument("--duration", type=float, default=3.0, help="[s] per run (> 0)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--localization", choices=LOCALIZATIONS, default="dead_reckoning",
                    help="the pose the law sees (localization.mode)")
    ap.add_argument("--json", action="store_true")
    try:
        a = ap.parse_args(argv)
    except ValueError as exc:
        print(f"rates: {exc}", file=sys.stderr)
        return 2
    laws = [x for x in a.laws.split(",") if x]
    bad = [x for x in laws if x not in LAWS]
    if bad or not laws:
        print(f"rates: --laws {a.laws!r}: each must be one of {', '.join(LAWS)}", file=sys.stderr)
        return 2
    if not a.duration > 0:
        print(f"rates: --duration {a.duration}: must be > 0 [s]", file=sys.stderr)
        return 2
    if a.world == "mujoco":
        from ..errors import CliError
        from ..runs.config import require_module

        try:
            require_module("mujoco", "--world mujoco")
        except CliError as exc:
            print(f"rates: {exc}", file=sys.stderr)
            return 2
    from ...firmware.target import TESTED_PERIODS_S

    rows = [rate_run(a.world, law, T, a.duration, a.seed, a.localization) for law in laws for T in TESTED_PERIODS_S]
    if a.json:
        print(json.dumps(rows))
        return 0
    print(f"Case 2, {a.duration:g} s, seed {a.seed}, {a.world} world, {a.localization}; errors are maxima over the "
          "quarter [mm, mrad]")
    print("| law | rate | state | start | DR pos Q3 | DR pos Q4 | DR psi Q3 | DR psi Q4 | true pos Q4 |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['law']} | {1 / r['period_s']:.0f} Hz | {r['state']} | {r['e0'] * 1e3:.0f} mm | "
              f"{r['e_q'][0] * 1e3:.3f} | {r['e_q'][1] * 1e3:.3f} | {r['psi_q'][0] * 1e3:.3f} | "
              f"{r['psi_q'][1] * 1e3:.3f} | {r['true_q4'] * 1e3:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
