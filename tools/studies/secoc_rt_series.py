"""Real-time authenticated HIL runs (issue 22): ``runs`` consecutive ``mwomr hil --mode realtime --interface
udp_multicast`` runs (hop limit 0, a fresh interface-local group per run) on the secured protocol
(``can.secoc = true``, one key file generated for the series in a private temporary folder), with the stall probe
(cyclictest, where ``bash tools/dev.sh rt-tests`` installed it) beside each run.

Per run: the exit status, the final state and reason, the fraction of fresh cycles (both nodes' feedback in the
cycle's read), the stall count and the longest stall, the sync exchanges and the secured receivers' refusals by
reason, the freshness alarm, and cyclictest's largest latency beside the loop's. The runs themselves are
:func:`mwomr.tools.bench.bench_hil_series.series` (the same command users type); this adds the keys and the
secured figures.

Figures, not a test: they depend on the machine and on what else runs on it (record ``uptime`` beside them).

``python -m mwomr.tools.studies.secoc_rt_series [--runs 10] [--duration 30] [--out DIR]``
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
from pathlib import Path
from typing import Any

from ..cli.main import OneLineParser


def secured_figures(metrics: dict[str, Any]) -> dict[str, Any]:
    """The secured protocol's figures of one run's metrics.json (plain types)."""
    sec = (metrics.get("hal_stats") or {}).get("secoc") or {}
    refused = {k: v for k, v in sec.get("results", {}).items() if k != "OK"}
    nodes = sec.get("nodes", [])
    node_side = (metrics.get("node") or {}).get("stats", {}).get("nodes", [])
    return {
        "secoc": bool(sec),
        "fw_refused": refused,
        "sync_exchanges": [n.get("sessions") for n in nodes],
        "sync_requests": [n.get("sync_requests") for n in nodes],
        "freshness_alarm": any(n.get("freshness_alarm") for n in nodes),
        "invalid_mac_total": [n.get("invalid_mac_total") for n in nodes],
        "node_refused": [{k: v for k, v in ((n.get("secoc") or {}).get("commands") or {}).items() if k != "OK"}
                         for n in node_side],
    }


def run_series(runs: int, duration_s: float, out: Path) -> list[dict[str, Any]]:
    """The series, keys generated in a private temporary folder; one row per run."""
    from ...hal.can.secoc import generate_key_file
    from ..bench.bench_hil_series import series

    with tempfile.TemporaryDirectory(prefix="mwomr-secoc-rt-") as tmp:
        keys = generate_key_file(Path(tmp) / "keys.toml")
        cfg = Path(tmp) / "secoc.toml"
        cfg.write_text(f'[can]\nsecoc = true\nkey_file = "{keys}"\n')
        rows = series(runs, duration_s, out, cfg)
    for row in rows:
        mpath = out / f"run{row['run']}" / "ntsm" / "metrics.json"
        if mpath.exists():
            row.update(secured_figures(json.loads(mpath.read_text())))
    return rows


def _fmt(d: dict[str, int]) -> str:
    return " ".join(f"{k} {v}" for k, v in sorted(d.items()) if v) or "-"


def markdown_table(rows: list[dict[str, Any]]) -> str:
    """One line per run."""
    head = ("| run | exit | final | fresh fraction | stalls | longest stall [ms] | sync exchanges (DRV0, DRV1) | "
            "refused by the firmware | refused by the nodes | freshness alarm | cyclictest max [us] | "
            "loop max lateness [us] |")
    lines = [head, "|" + "---|" * 12]
    for r in rows:
        if "final_state" not in r:
            lines.append(f"| {r['run']} | {r['exit_status']} | no metrics ({' '.join(r.get('stderr', []))}) |"
                         + " - |" * 9)
            continue
        final = r["final_state"] + (f" ({r['fault_reason']})" if r["final_state"] == "FAULT" else "")
        ff = r.get("fresh_fraction")
        nodes = " / ".join(_fmt(d) for d in r.get("node_refused", [])) or "-"
        ct = r.get("cyclictest_max_us")
        lat = r.get("loop_max_lateness_us")
        lines.append(
            f"| {r['run']} | {r['exit_status']} | {final} | {'-' if ff is None else f'{ff:.5f}'} | {r['stalls']} | "
            f"{r['longest_stall_ms']:g} | {', '.join(str(x) for x in r.get('sync_exchanges', []))} | "
            f"{_fmt(r.get('fw_refused', {}))} | {nodes} | {'yes' if r.get('freshness_alarm') else 'no'} | "
            f"{'-' if ct is None else f'{ct:.0f}'} | {'-' if lat is None else f'{lat:.0f}'} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = OneLineParser(prog="python -m mwomr.tools.studies.secoc_rt_series",
                      description="Real-time authenticated HIL runs over udp_multicast (hop limit 0).")
    p.add_argument("--runs", type=int, default=10, help="runs, one after the other (default 10)")
    p.add_argument("--duration", type=float, default=30.0, metavar="S", help="each run's length [s] (default 30)")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="folder for the runs, series.json and series.md (default a new temporary folder)")
    args = p.parse_args(argv)
    if not 1 <= args.runs <= 100:
        p.error(f"--runs {args.runs}: must be in 1..100")
    if not 0.5 <= args.duration <= 600.0:
        p.error(f"--duration {args.duration}: must be in 0.5..600 [s]")
    out = args.out if args.out is not None else Path(tempfile.mkdtemp(prefix="mwomr-secoc-rt-series-"))
    if out.exists() and any(out.iterdir()):
        p.error(f"--out {out}: not empty (the runs go in run1, run2, ...)")
    out.mkdir(parents=True, exist_ok=True)
    load = os.getloadavg()
    rows = run_series(args.runs, args.duration, out)
    load_after = os.getloadavg()
    (out / "series.json").write_text(json.dumps({"runs": args.runs, "duration_s": args.duration,
                                                 "load_before": load, "load_after": load_after, "rows": rows},
                                                indent=2) + "\n")
    table = markdown_table(rows)
    (out / "series.md").write_text(table)
    sys.stdout.write(table)
    print(f"load average (1, 5, 15 min): {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} before, "
          f"{load_after[0]:.2f} {load_after[1]:.2f} {load_after[2]:.2f} after; written: {out}/series.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
