"""Before and after the odometry calibration: Case 1's true steady X RMS and Case 2's true steady heading RMS.

``python -m mwomr.tools.studies.odometry_study [--plant mujoco] [--method hand|beacons] [--cal-seed N]
[--seeds 21,22,23] [--laws ntsm] [--odometry K_X,K_Y,K_PSI]``

Calibrates on the world of ``--cal-seed`` (tools/commission/odometry.py; or takes ``--odometry`` as given), then
runs Case 1 (lateral) and Case 2 (circle) with the configuration's gains (the paper's by default) and dead
reckoning alone, on the held-out ``--seeds``, without and with the calibration, and prints one line per run: the
true-pose steady-state RMS of x, y and psi (tools/runs/metrics.py, the second half of the run) and the final
dead-reckoning drift. docs/odometry.md quotes its output.
"""

from __future__ import annotations

import math
import sys
from typing import Sequence

from ..cli.main import RaisingParser


def _floats3(text: str) -> tuple[float, float, float]:
    parts = text.split(",")
    if len(parts) != 3:
        raise ValueError(f"--odometry {text!r}: must be K_X,K_Y,K_PSI")
    a, b, c = (float(p) for p in parts)
    return a, b, c


def main(argv: Sequence[str] | None = None) -> int:
    """The study's command line (module docstring); one line and exit 2 on bad input."""
    p = RaisingParser(prog="python -m mwomr.tools.studies.odometry_study", description=__doc__.split("\n\n")[0])
    p.add_argument("--plant", choices=("ideal", "mujoco"), default="mujoco")
    p.add_argument("--method", choices=("hand", "beacons"), default="hand")
    p.add_argument("--cal-seed", type=int, default=100, help="the calibration's world seed (not in --seeds)")
    p.add_argument("--seeds", default="21,22,23", help="held-out seeds, comma-separated")
    p.add_argument("--laws", default="ntsm", help="comma-separated laws")
    p.add_argument("--odometry", help="K_X,K_Y,K_PSI: skip the calibration and use these scales")
    p.add_argument("--reps", type=int, default=3)
    p.add_argument("--dwell-s", type=float, default=3.0)
    try:
        a = p.parse_args(argv)
        seeds = [int(s) for s in a.seeds.split(",")]
        if a.cal_seed in seeds:
            raise ValueError(f"--cal-seed {a.cal_seed}: also in --seeds; the figures must be on held-out seeds")
        k = _floats3(a.odometry) if a.odometry else None
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    from ..commission.odometry import PARAM_OF, calibrate_odometry
    from ..runs.config import load_host_config
    from ..runs.runner import run_case

    cfg = load_host_config(None, a.plant)
    if k is None:
        over, _, summary = calibrate_odometry(cfg, method=a.method, seed=a.cal_seed, reps=a.reps, dwell_s=a.dwell_s)
        print("\n".join(summary))
        odo = over["odometry"]
    else:
        odo = dict(zip((PARAM_OF[x] for x in ("sideways", "forward", "rotation")), k))
    print(f"[odometry] {odo}")
    for label, c in (("nominal", cfg), ("calibrated", cfg.replace({"odometry": odo}))):
        for law in a.laws.split(","):
            for sc in ("lateral", "circle"):
                for s in seeds:
                    m = run_case(c, sc, law, seed=s, keep_telemetry=False, handle_signals=False).metrics
                    t = m["truth"]
                    rms = t["steady_state_rms"]
                    print(f"{label:10s} {law:11s} {sc:7s} seed {s}: true steady RMS x {rms['x_m'] * 1e3:6.2f} mm, "
                          f"y {rms['y_m'] * 1e3:6.2f} mm, psi {math.degrees(rms['psi_rad']):.3f} deg; "
                          f"drift {t['dead_reckoning_drift_m'] * 1e3:5.1f} mm; {m.get('final_state')}", flush=True)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
