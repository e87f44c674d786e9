"""Compare two telemetry files of ``closed_loop.py`` (and, optionally, two libm probes): which columns differ, by
how much, from which row; and which libm functions differ, by how many ulps.

    python3 compare_telemetry.py A.f64 B.f64 [--tol 1e-9] [--probe PA.f64 PB.f64] [--json]

Exit status 0 when the files are bit-identical or every difference is within ``--tol`` (absolute, in each
column's unit) with the same safety state and flags in every row; 1 otherwise; 2 on bad input. Standard library
only, so that it runs wherever ``closed_loop.py`` does.
"""

from __future__ import annotations

import json
import math
import struct
import sys
from array import array
from typing import Any, Sequence


def _load(path: str) -> array[float]:
    a = array("d")
    with open(path, "rb") as fh:
        a.frombytes(fh.read())
    if sys.byteorder != "little":
        a.byteswap()
    return a


def ulps(a: float, b: float) -> int:
    """Distance in units in the last place between two finite doubles of any sign (0 for equal ones)."""
    if a == b:
        return 0
    ia: int = struct.unpack("<q", struct.pack("<d", a))[0]
    ib: int = struct.unpack("<q", struct.pack("<d", b))[0]
    # Map the sign-magnitude bit patterns onto a monotonic integer line.
    ia = ia if ia >= 0 else -(ia & 0x7FFFFFFFFFFFFFFF)
    ib = ib if ib >= 0 else -(ib & 0x7FFFFFFFFFFFFFFF)
    return abs(ia - ib)


def compare(a: Sequence[float], b: Sequence[float], columns: Sequence[str], tol: float) -> dict[str, Any]:
    """Column by column: rows that differ, the first such row, the largest absolute difference and its ulps."""
    n_cols = len(columns)
    if len(a) % n_cols or len(b) % n_cols:
        raise ValueError(f"file sizes are not whole rows of {n_cols} doubles")
    rows_a, rows_b = len(a) // n_cols, len(b) // n_cols
    out: dict[str, Any] = {"rows": [rows_a, rows_b], "identical": bytes(memoryview(array("d", a))) == bytes(
        memoryview(array("d", b))), "columns": {}, "tol": tol}
    exact_cols = {"state", "flags"}
    ok = rows_a == rows_b
    for j, name in enumerate(columns):
        n_diff, first, worst, worst_ulps, worst_row = 0, None, 0.0, 0, None
        for i in range(min(rows_a, rows_b)):
            x, y = a[i * n_cols + j], b[i * n_cols + j]
            if x == y or (math.isnan(x) and math.isnan(y)):
                continue
            n_diff += 1
            if first is None:
                first = i
            d = abs(x - y) if (math.isfinite(x) and math.isfinite(y)) else math.inf
            if d > worst:
                worst, worst_row = d, i
                worst_ulps = ulps(x, y) if math.isfinite(d) else -1
        if n_diff:
            out["columns"][name] = {"rows_differing": n_diff, "first_row": first, "max_abs_diff": worst,
                                    "max_abs_diff_row": worst_row, "ulps_at_max": worst_ulps}
            if name in exact_cols or not worst <= tol:
                ok = False
    out["within_tol"] = ok
    return out


def compare_probe(a: Sequence[float], b: Sequence[float], functions: Sequence[str]) -> dict[str, Any]:
    """Per libm function: how many of its outputs differ and the largest difference in ulps."""
    n = len(a) // len(functions)
    if len(a) != len(b) or len(a) % len(functions):
        raise ValueError("the two probes differ in size")
    res = {}
    for k, fn in enumerate(functions):
        diff = [ulps(a[i], b[i]) for i in range(k * n, (k + 1) * n) if a[i] != b[i]]
        res[fn] = {"inputs": n, "differing": len(diff), "max_ulps": max(diff) if diff else 0}
    return res


def main(argv: list[str] | None = None) -> int:
    import argparse
    import os

    p = argparse.ArgumentParser(prog="compare_telemetry.py", description=__doc__.split("\n\n")[0])
    p.add_argument("a")
    p.add_argument("b")
    p.add_argument("--tol", type=float, default=1e-9, help="largest absolute difference allowed per value")
    p.add_argument("--probe", nargs=2, metavar=("PA", "PB"), help="two libm probes to compare as well")
    p.add_argument("--src", help="folder holding the mwomr package (for the column names)")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    for f in [args.a, args.b] + list(args.probe or []):
        if not os.path.isfile(f):
            print(f"compare_telemetry: {f}: no such file", file=sys.stderr)
            return 2
    if not args.tol >= 0.0:
        print(f"compare_telemetry: --tol {args.tol}: must be >= 0", file=sys.stderr)
        return 2
    if args.src:
        sys.path.insert(0, args.src)
    from mwomr.firmware.rt.telemetry import COLUMNS
    from mwomr.tools.target.closed_loop import PROBE_FUNCTIONS

    try:
        res = compare(_load(args.a), _load(args.b), COLUMNS, args.tol)
        if args.probe:
            res["libm_probe"] = compare_probe(_load(args.probe[0]), _load(args.probe[1]), PROBE_FUNCTIONS)
    except ValueError as exc:
        print(f"compare_telemetry: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(res, indent=2))
    else:
        print(format_report(res))
    return 0 if res["within_tol"] else 1


def format_report(res: dict[str, Any]) -> str:
    """The comparison in a few lines for a CI log."""
    lines = [f"rows: {res['rows'][0]} vs {res['rows'][1]}; "
             + ("bit-identical" if res["identical"] else f"{len(res['columns'])} column(s) differ")]
    for name, c in res["columns"].items():
        lines.append(f"  {name:>14}: {c['rows_differing']} rows from row {c['first_row']}, max |diff| "
                     f"{c['max_abs_diff']:.3g} ({c['ulps_at_max']} ulp) at row {c['max_abs_diff_row']}")
    for fn, c in res.get("libm_probe", {}).items():
        lines.append(f"  libm {fn:>6}: {c['differing']} of {c['inputs']} outputs differ, max {c['max_ulps']} ulp")
    lines.append(("within" if res["within_tol"] else "OUTSIDE") + f" the tolerance of {res['tol']:g} "
                 "(state and flags must match exactly)")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
