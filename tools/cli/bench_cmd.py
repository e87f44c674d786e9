"""``mwomr bench``: timing figures measured on the machine it runs on (medians and percentiles, after warm-up),
from the suite in :mod:`mwomr.tools.bench.suite`: the law against the naive baseline, the firmware cycle and its
parts, the real-time loop and the sleep strategies, the simulation's real-time factor, the host-in-the-loop
round trip, and the simulated world's step cost and real-time
factor for every plant installed (``--plant`` chooses the world the other sections run on).
"""

from __future__ import annotations

import argparse
import json

from ..runs.config import load_host_config
from .args import add_command, add_config_args, add_plant_arg, float_range


def _rates(text: str) -> list[float]:
    try:
        rates = [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"--rates {text!r}: a comma-separated list of rates in Hz") from None
    if not rates or any(not 10.0 <= r <= 10000.0 for r in rates):
        raise argparse.ArgumentTypeError(f"--rates {text!r}: each rate must be within 10..10000 Hz")
    return rates


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = add_command(
        sub, "bench", "benchmark the control law, the firmware cycle and the real-time loop",
        """Measure, on this machine, medians and percentiles after warm-up: (a) one law evaluation against the naive
        numpy baseline (a ratio from the same run), (b) one firmware cycle and its parts, (c) the real-time loop at
        each rate and the two sleep strategies side by side, (d) the simulation's real-time factor, (e) the
        host-in-the-loop round trip, (f) each installed world's step cost. The real-time sections apply the
        [realtime.*] settings of the configuration (by default SCHED_FIFO 80, mlockall and a cpu_dma_latency
        request), and say so when they start; each is undone afterwards and skipped with the reason where not
        permitted. A part whose loop ended in FAULT is flagged. Exit status 0 (a FAULT is reported, not an error:
        real time on a shared machine may fault), 2 for bad input.""")
    add_config_args(p)
    add_plant_arg(p)
    p.add_argument("--quick", action="store_true",
                   help="few samples and short runs (well under a minute): checks that the benchmarks run")
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    p.add_argument("--duration", type=float_range(0.0, 3600.0, "s", lo_open=True), metavar="S", default=None,
                   help="seconds of real-time loop per rate (default 60; 2 with --quick; at most 3600)")
    p.add_argument("--compare-duration", type=float_range(0.0, 3600.0, "s"), metavar="S", default=None,
                   help="seconds per rate of the sleep-strategy comparison, half each (default 20; 2 with --quick; "
                        "0 skips it)")
    p.add_argument("--rates", type=_rates, metavar="HZ,HZ", default=[1000.0, 2000.0],
                   help="real-time loop rates [Hz] (default 1000,2000)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..bench.suite import format_text, run_benchmarks

    cfg = load_host_config(args.config, args.plant)
    quick = bool(args.quick)
    duration = args.duration if args.duration is not None else (2.0 if quick else 60.0)
    compare = args.compare_duration if args.compare_duration is not None else (2.0 if quick else 20.0)
    res = run_benchmarks(cfg, quick=quick, duration=duration, compare=compare, rates=args.rates)
    if args.json:
        print(json.dumps(res, indent=2))
    else:
        print(format_text(res))
    return 0
