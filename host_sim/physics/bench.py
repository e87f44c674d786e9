"""The faithful world's speed: a case on the MuJoCo plant timed as a user runs it, and the plant's own cost.

``python -m mwomr.host_sim.physics.bench --runs 5`` runs ``mwomr run --plant mujoco --scenario circle
--controller ntsm --no-plots`` (Case 2) ``--runs`` times, each in a fresh process, and reports per run the run's own
``wall_s`` (metrics.json: the loop with its telemetry written), the process's wall time, its CPU time (user + sys,
from the children's rusage: the figure the machine's load disturbs least) and the 1-minute load average
at its start; then median and p90 of each. ``--before DIR`` also times another checkout of the repository (a
``git worktree add /tmp/before <commit>`` copy), interleaved run for run with this one so that both see the same
load, and prints the ratios now / before of the medians. ``--breakdown`` adds the plant alone (each checkout,
in fresh processes): CPU per control period of its whole step and of its Python around MuJoCo (drive train,
disturbance, outputs, encoders: the same steps with ``mj_step`` a no-op), medians of 5 repeats.

A benchmark, not an assertion: nothing here fails on a slow machine.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np


#: The package's own folder (the repository root: the package is installed from it as ``mwomr``).
HERE = Path(__file__).resolve().parents[2]


def summary(xs: Sequence[float]) -> dict[str, float]:
    """Median and p90 (numpy's linear interpolation) of ``xs``, and its count."""
    a = np.asarray(xs, dtype=float)
    return {"median": float(np.median(a)), "p90": float(np.percentile(a, 90)), "n": float(a.size)}


def _children_cpu_s() -> float:
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def time_run(args: Sequence[str], out: Path, pythonpath: str | None = None) -> dict[str, float]:
    """One ``mwomr run`` in a fresh process (``python -m mwomr.tools.cli run ... --out out``).

    Parameters
    ----------
    args : sequence of str
        The run's arguments after ``run`` (``--out`` and ``--no-plots`` are added).
    out : Path
        Its output folder; ``out/<law>/metrics.json`` is read for the run's own ``wall_s``.
    pythonpath : str, optional
        Put first on the child's ``PYTHONPATH`` (a folder whose ``mwomr`` is another checkout).

    Returns
    -------
    dict
        ``wall_s`` (metrics.json) [s], ``process_wall_s`` [s], ``cpu_s`` (user + sys) [s], ``load_1min``.

    Raises
    ------
    RuntimeError
        The run exited non-zero (its last line of stderr in the message).
    """
    env = dict(os.environ)
    if pythonpath is not None:
        env["PYTHONPATH"] = pythonpath + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    cmd = [sys.executable, "-m", "mwomr.tools.cli", "run", *args, "--out", str(out), "--no-plots"]
    load = os.getloadavg()[0]
    c0, t0 = _children_cpu_s(), time.perf_counter()
    p = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
    wall, cpu = time.perf_counter() - t0, _children_cpu_s() - c0
    if p.returncode != 0:
        tail = (p.stderr.strip().splitlines() or ["(no stderr)"])[-1]
        raise RuntimeError(f"{' '.join(cmd)} exited {p.returncode}: {tail}")
    metrics = sorted(out.glob("*/metrics.json"))
    if not metrics:
        raise RuntimeError(f"{out}: the run wrote no metrics.json")
    return {"wall_s": float(json.loads(metrics[0].read_text())["wall_s"]), "process_wall_s": wall, "cpu_s": cpu,
            "load_1min": load}


def _checkout_path(tree: Path, tmp: Path) -> str:
    """A folder whose ``mwomr`` is the checkout ``tree`` (a symbolic link), for a child's PYTHONPATH."""
    link = tmp / "before_pkg"
    link.mkdir(exist_ok=True)
    (link / "mwomr").symlink_to(tree.resolve(), target_is_directory=True)
    return str(link)


def compare(args: Sequence[str], runs: int, before: Path | None,
            say: Callable[[str], None] = print) -> dict[str, Any]:
    """``runs`` timed runs of this checkout (and of ``before``, interleaved), summarised; see the module docstring."""
    rows: dict[str, list[dict[str, float]]] = {"now": []}
    if before is not None:
        rows["before"] = []
    with tempfile.TemporaryDirectory(prefix="mwomr-bench-") as td:
        tmp = Path(td)
        paths = {"now": None, "before": _checkout_path(before, tmp) if before is not None else None}
        for k in range(runs):
            for name in rows:
                r = time_run(args, tmp / f"{name}{k}", paths[name])
                rows[name].append(r)
                say(f"{name:6s} run {k + 1}/{runs}: wall_s {r['wall_s']:.3f} s, process {r['process_wall_s']:.3f} s "
                    f"wall, {r['cpu_s']:.3f} s CPU, load {r['load_1min']:.1f}")
    # Without a bytecode cache every process compiles the package from source (~0.35 s CPU here): say which.
    res: dict[str, Any] = {"args": list(args), "runs": runs,
                           "dont_write_bytecode": bool(os.environ.get("PYTHONDONTWRITEBYTECODE"))}
    for name, rs in rows.items():
        res[name] = {key: summary([r[key] for r in rs]) for key in ("wall_s", "process_wall_s", "cpu_s", "load_1min")}
        res[name]["samples"] = rs
    if before is not None:
        res["ratio_now_over_before"] = {key: res["now"][key]["median"] / res["before"][key]["median"]
                                        for key in ("wall_s", "process_wall_s", "cpu_s")}
    return res


#: One repeat of the breakdown, run in a child process with absolute imports only, so that it measures whichever
#: checkout ``mwomr`` is on the child's path (the same code for both sides of ``--before``). Prints JSON.
_BREAKDOWN_CHILD = """
import json, math, pathlib, sys, time
import mwomr
from mwomr.firmware.config import FIRMWARE_SCHEMA, load_config
from mwomr.host_sim.physics.plant import MujocoPlant

periods = int(sys.argv[1])
cfg = load_config({"plant": {"model": "mujoco"}},
                  (FIRMWARE_SCHEMA, pathlib.Path(mwomr.__file__).parent / "host_sim" / "params.toml"))


class NoStep:  # stands in for the mujoco module: mj_step does nothing, so only the plant's Python is timed
    @staticmethod
    def mj_step(m, d):
        return None


def drive(plant):
    duties, counts = [0.0] * 4, [0] * 4
    t0 = time.process_time()
    for k in range(periods):
        s = 0.4 * math.sin(2.0 * math.pi * k / 3000.0)
        duties[0], duties[1], duties[2], duties[3] = s, 0.3, -s, 0.3
        plant.step(duties)
        plant.encoder_counts(counts)
    return (time.process_time() - t0) * 1e6 / periods


whole = drive(MujocoPlant(cfg, seed=0))
plant = MujocoPlant(cfg, seed=0)
plant._mj = NoStep
print(json.dumps({"step_us": whole, "python_us": drive(plant)}))
"""


def breakdown(periods: int = 3000, repeats: int = 5, before: Path | None = None) -> dict[str, dict[str, float]]:
    """The plant alone under a changing command, in fresh processes: CPU per control period [us] of its whole
    ``step`` (with ``encoder_counts``), and of the same steps with ``mj_step`` a no-op (its Python: drive train,
    disturbance, outputs); MuJoCo's share ``mujoco_us`` is the difference. Medians of ``repeats``, this checkout
    and ``before`` interleaved. (Back-to-back ``mj_step`` calls on a held state cost less than in the loop, where
    the forces change every period and the solver iterates more: they would not be the figure.)"""
    out: dict[str, dict[str, float]] = {}
    with tempfile.TemporaryDirectory(prefix="mwomr-bench-") as td:
        paths = {"now": None} if before is None else {"now": None, "before": _checkout_path(before, Path(td))}
        rows: dict[str, list[dict[str, float]]] = {name: [] for name in paths}
        for _ in range(repeats):
            for name, path in paths.items():
                env = dict(os.environ)
                if path is not None:
                    env["PYTHONPATH"] = path
                p = subprocess.run([sys.executable, "-c", _BREAKDOWN_CHILD, str(periods)], env=env,
                                   capture_output=True, text=True, check=False)
                if p.returncode != 0:
                    tail = (p.stderr.strip().splitlines() or ["(no stderr)"])[-1]
                    raise RuntimeError(f"the breakdown's child ({name}) exited {p.returncode}: {tail}")
                rows[name].append(json.loads(p.stdout.strip().splitlines()[-1]))
    for name, rs in rows.items():
        w = float(np.median([r["step_us"] for r in rs]))
        py = float(np.median([r["python_us"] for r in rs]))
        out[name] = {"step_us": w, "python_us": py, "mujoco_us": w - py, "periods": float(periods)}
    return out


def _report(res: dict[str, Any]) -> str:
    lines = [f"mwomr run {' '.join(res['args'])}: {res['runs']} runs each"
             + (" (PYTHONDONTWRITEBYTECODE set: each process compiles from source)" if res["dont_write_bytecode"]
                else "")]
    for name in ("now", "before"):
        if name in res:
            r = res[name]
            lines.append(f"  {name:6s} " + ", ".join(
                f"{key} median {r[key]['median']:.3f} p90 {r[key]['p90']:.3f}"
                for key in ("wall_s", "process_wall_s", "cpu_s")) + f" (load median {r['load_1min']['median']:.1f})")
    if "ratio_now_over_before" in res:
        lines.append("  now / before (medians): " + ", ".join(
            f"{k} {v:.3f}" for k, v in res["ratio_now_over_before"].items()))
    for name, b in res.get("breakdown", {}).items():
        lines.append(f"  {name:6s} plant alone, CPU per period (medians): step {b['step_us']:.1f} us = MuJoCo "
                     f"{b['mujoco_us']:.1f} us + Python {b['python_us']:.1f} us")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m mwomr.host_sim.physics.bench", description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=5, help="timed runs (each checkout), >= 1; default 5")
    ap.add_argument("--scenario", choices=("circle", "lateral"), default="circle", help="default circle (Case 2)")
    ap.add_argument("--controller", default="ntsm", help="one law; default ntsm")
    ap.add_argument("--seed", type=int, default=0, help="plant seed, >= 0; default 0")
    ap.add_argument("--duration", type=float, default=None, help="run time [s], > 0; default the scenario's")
    ap.add_argument("--before", type=Path, default=None, metavar="DIR",
                    help="another checkout of the repository to time beside this one (a git worktree)")
    ap.add_argument("--breakdown", action="store_true", help="also the plant alone: mj_step against its Python")
    ap.add_argument("--json", action="store_true", help="print the results as JSON")
    a = ap.parse_args(argv)
    if a.runs < 1:
        ap.exit(2, f"--runs {a.runs}: must be >= 1\n")
    if a.seed < 0:
        ap.exit(2, f"--seed {a.seed}: must be >= 0\n")
    if a.duration is not None and not (a.duration > 0.0 and math.isfinite(a.duration)):
        ap.exit(2, f"--duration {a.duration}: must be a finite number of seconds > 0\n")
    if "," in a.controller or not a.controller:
        ap.exit(2, f"--controller {a.controller!r}: one law (ntsm, csm, ntsm-smooth)\n")
    if a.before is not None and not (a.before / "host_sim" / "physics" / "plant.py").is_file():
        ap.exit(2, f"--before {a.before}: not a checkout of this repository (no host_sim/physics/plant.py)\n")
    run_args = ["--plant", "mujoco", "--scenario", a.scenario, "--controller", a.controller, "--seed", str(a.seed)]
    if a.duration is not None:
        run_args += ["--duration", repr(a.duration)]

    def say(line: str) -> None:
        print(line, file=sys.stderr, flush=True)

    try:
        res = compare(run_args, a.runs, a.before, say)
        if a.breakdown:
            res["breakdown"] = breakdown(before=a.before)
    except RuntimeError as exc:  # a child run failed: its own last line says why
        print(f"bench: {exc}", file=sys.stderr)
        return 1
    print(json.dumps(res, indent=2) if a.json else _report(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
