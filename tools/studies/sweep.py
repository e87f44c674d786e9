"""Monte Carlo sweeps on the batch simulator: distributions of tracking error and chattering per controller.

A sweep draws ``runs`` plants per case and runs each draw with every controller (paired: the same plant seed,
mismatch, disturbance and start for NTSM, CSM and ntsm-smooth), plus a lambda x p/q grid for the NTSM laws on
one case (Section 3.2's guideline made quantitative). The work is split into tasks (consecutive draws, all
controllers of a draw in one batch so that they share its random streams) and run on local processes or on a
Dask cluster (:func:`run_tasks`); both give the same numbers, bit for bit.

What is drawn, per run (uniformly, from one ``numpy.random.SeedSequence(seed)``):

==========================  =================  ==================================================================
quantity                    range              why
==========================  =================  ==================================================================
plant seed                  0 .. 2**31 - 1     wheel spread, disturbance phases and noise (``host_sim.plant``)
``plant.inertia_scale``     0.8 .. 1.5         the default 1.2 in the middle of a +/-30 % band
``plant.friction_scale``    0.7 .. 1.3         friction mismatch: the laws compensate with b0, the wheels have b
``plant.drive_gain_scale``  0.9 .. 1.1         drive gain tolerance
``plant.disturbance_fraction`` 0.005 .. 0.05  the disturbance bound, as a fraction of d_bar (default 0.02)
start offset                disc of radius     Case 2: 0.2 m around the path start (the paper's (0.1, 0.1) is
                            0.2 m / 0.02 m     0.14 m away); Case 1: 0.02 m (the paper starts on the path)
==========================  =================  ==================================================================

**On the faithful world** (``SweepSpec.plant = "mujoco"``, ``mwomr sweep --plant mujoco``) the batch simulator,
which is the ideal plant vectorised, does not apply: each draw is a scalar closed-loop run on the MuJoCo world
(:func:`mwomr.tools.runs.runner.run_case`), one draw (all its controllers) per task, run on local processes or on
the Dask cluster exactly as the batches are. The firmware runs the faithful report's configuration (J0, b0, d_bar
identified once on the nominal world, before the draws: :func:`mwomr.tools.runs.world_runs.faithful_config`), and
each mismatch is drawn where the world has it:

==========================  ====================================================================================
drawn                       in the MuJoCo world
==========================  ====================================================================================
plant seed                  the chassis disturbance's phases and noise, and the robot (``host_sim/variation.py``)
inertia scale               ``physics.chassis_mass_kg`` and ``chassis_yaw_inertia_kgm2`` times the scale
friction scale              ``physics.floor_friction`` times the scale (0.56-1.04 around the default 0.8)
drive gain scale            ``drivetrain.supply_voltage_V`` times the scale (the firmware believes 12 V)
disturbance fraction        ``physics.disturbance_force_N`` and ``disturbance_torque_Nm`` times fraction / 0.02
start offset                as on the ideal plant
==========================  ====================================================================================

The lambda x p/q trade-off is not run on the world (it is the batch's job: about a hundred times more runs).

Metrics are those of :func:`mwomr.tools.runs.metrics.compute_metrics` (the batch simulator accumulates them with
the same definitions): steady-state position error = RMS over the last half of the run of the dead-reckoned
position error (what the paper measured), control TV = mean over the wheels of sum |diff(duty)| per second.
A run that faults keeps its (large) errors in the distribution and is counted in the fault rate.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from ...firmware.config import Config
from ...firmware.references import make_reference
from ...host_sim.batch import (BatchResult, BatchSim, RobotParams, config_from_state, config_state,
                              merge_results, process_context, run_part)

CASES = ("lateral", "circle")
CONTROLLERS = ("ntsm", "csm", "ntsm-smooth")
TITLES = {"lateral": "Case 1: lateral", "circle": "Case 2: circle"}

# The metrics a sweep keeps per run (keys of BatchResult.metrics).
KEPT = (
    "steady_state_position_rms_m",
    "truth.steady_state_position_rms_m",
    "steady_state_rms.psi_rad",
    "peak.psi_rad",
    "control_tv_per_s",
    "saturated_fraction",
    "faulted",
)

# A claim "A smaller than B" on one draw needs A < (1 - this) * B, as the report's comparisons do.
MIN_RELATIVE_DIFFERENCE = 0.05
# Across the distribution a paired claim "holds" when it holds on at least this fraction of the draws, "does
# not hold" when on fewer than half of them, and "partly" in between.
HOLDS_FRACTION = 0.9


@dataclass(frozen=True)
class SweepSpec:
    """What a sweep runs. The defaults are those of ``mwomr sweep``."""

    runs: int = 200
    cases: tuple[str, ...] = CASES
    controllers: tuple[str, ...] = CONTROLLERS
    seed: int = 0
    inertia_scale: tuple[float, float] = (0.8, 1.5)
    friction_scale: tuple[float, float] = (0.7, 1.3)
    drive_gain_scale: tuple[float, float] = (0.9, 1.1)
    disturbance_fraction: tuple[float, float] = (0.005, 0.05)
    offset_radius_m: Mapping[str, float] = field(default_factory=lambda: {"lateral": 0.02, "circle": 0.2})
    tradeoff_runs: int = 8
    tradeoff_case: str | None = None  # default: the circle if it is swept, else the first case
    tradeoff_controllers: tuple[str, ...] = ("ntsm", "ntsm-smooth")
    tradeoff_lambdas: tuple[float, ...] = (0.25, 0.5, 1.0, 1.5, 3.0)
    tradeoff_pq: tuple[tuple[int, int], ...] = ((9, 7), (7, 5), (5, 3), (9, 5))
    duration_s: float | None = None  # None: each scenario's own duration
    exact: bool = False
    robots_per_task: int = 1500
    plant: str = "ideal"  # "mujoco": scalar runs on the faithful world (module docstring)

    def tradeoff_scenario(self) -> str | None:
        if self.plant != "ideal":
            return None
        if self.tradeoff_runs <= 0 or not any(c in self.controllers for c in self.tradeoff_controllers):
            return None
        if self.tradeoff_case is not None:
            return self.tradeoff_case
        return "circle" if "circle" in self.cases else self.cases[0]


@dataclass
class Task:
    """One batch: consecutive robots of one part of the sweep (``kind`` "mc" or "tradeoff") on one case."""

    kind: str
    case: str
    index: int  # position of this task's robots within its (kind, case) robot list
    robots: RobotParams
    duration_s: float | None
    exact: bool
    steps: int  # control periods each robot runs
    world: bool = False  # scalar runs on the configuration's own plant (the MuJoCo world), not the batch

    @property
    def robot_steps(self) -> int:
        return len(self.robots) * self.steps


# --- drawing the runs ----------------------------------------------------------------------------------------


def draw_runs(cfg: Config, spec: SweepSpec, case: str, runs: int, stream: int) -> dict[str, np.ndarray]:
    """``runs`` plant draws for ``case`` (see the module docstring), reproducible from ``spec.seed``."""
    rng = np.random.default_rng(np.random.SeedSequence(spec.seed, spawn_key=(CASES.index(case), stream)))

    def u(lohi: tuple[float, float]) -> np.ndarray:
        return rng.uniform(lohi[0], lohi[1], runs)

    seeds = rng.integers(0, 2**31 - 1, runs)
    inertia, friction, drive, dist = u(spec.inertia_scale), u(spec.friction_scale), u(spec.drive_gain_scale), \
        u(spec.disturbance_fraction)
    radius = float(spec.offset_radius_m.get(case, 0.0)) * np.sqrt(rng.uniform(0.0, 1.0, runs))
    angle = rng.uniform(0.0, math.tau, runs)
    ref = make_reference(case, cfg)
    path_start = getattr(ref, "path_start", (0.0, 0.0))
    start = np.zeros((runs, 3))
    start[:, 0] = path_start[0] + radius * np.cos(angle)
    start[:, 1] = path_start[1] + radius * np.sin(angle)
    return {"seed": seeds, "inertia_scale": inertia, "friction_scale": friction, "drive_gain_scale": drive,
            "disturbance_fraction": dist, "start_pose": start}


def robots_for(draws: Mapping[str, np.ndarray], controllers: Sequence[str], lo: int, hi: int,
               lam: float | None = None, pq: tuple[int, int] | None = None) -> RobotParams:
    """Draws ``lo:hi`` with every controller, controller-major (each controller's robots consecutive)."""
    k = hi - lo
    sel = slice(lo, hi)

    def rep(a: np.ndarray) -> np.ndarray:
        return np.concatenate([a[sel]] * len(controllers))

    return RobotParams(
        law=np.repeat(np.array(list(controllers), dtype=object), k), seed=rep(draws["seed"]),
        inertia_scale=rep(draws["inertia_scale"]), friction_scale=rep(draws["friction_scale"]),
        drive_gain_scale=rep(draws["drive_gain_scale"]), disturbance_fraction=rep(draws["disturbance_fraction"]),
        start_pose=np.concatenate([draws["start_pose"][sel]] * len(controllers)),
        lam=np.full(k * len(controllers), np.nan if lam is None else float(lam)),
        p=np.full(k * len(controllers), 0 if pq is None else pq[0], dtype=np.int64),
        q=np.full(k * len(controllers), 0 if pq is None else pq[1], dtype=np.int64),
    )


def make_tasks(cfg: Config, spec: SweepSpec) -> list[Task]:
    """Split the sweep into tasks of at most about ``spec.robots_per_task`` robots."""
    tasks: list[Task] = []
    T = float(cfg.loop.period_s)
    for case in spec.cases:
        draws = draw_runs(cfg, spec, case, spec.runs, stream=0)
        world = spec.plant != "ideal"
        # On the world a task is one draw with all its controllers: a scalar run costs seconds, not microseconds.
        per = 1 if world else max(1, spec.robots_per_task // max(1, len(spec.controllers)))
        for i, lo in enumerate(range(0, spec.runs, per)):
            hi = min(spec.runs, lo + per)
            tasks.append(Task("mc", case, i, robots_for(draws, spec.controllers, lo, hi), spec.duration_s,
                              spec.exact, _steps(cfg, case, spec.duration_s, T), world))
    tcase = spec.tradeoff_scenario()
    if tcase is not None:
        ctrls = [c for c in spec.tradeoff_controllers if c in spec.controllers]
        draws = draw_runs(cfg, spec, tcase, spec.tradeoff_runs, stream=1)
        parts = [robots_for(draws, ctrls, 0, spec.tradeoff_runs, lam, pq)
                 for lam in spec.tradeoff_lambdas for pq in spec.tradeoff_pq]
        allr = RobotParams.concat(parts)
        per = max(1, spec.robots_per_task)
        for i, lo in enumerate(range(0, len(allr), per)):
            tasks.append(Task("tradeoff", tcase, i, allr.take(slice(lo, lo + per)), spec.duration_s, spec.exact,
                              _steps(cfg, tcase, spec.duration_s, T)))
    return tasks


def _steps(cfg: Config, case: str, duration_s: float | None, T: float) -> int:
    d = make_reference(case, cfg).duration_s if duration_s is None else duration_s
    return int(round(d / T))


# --- running the tasks -----------------------------------------------------------------------------------------


def _run_task(state: Any, task: Task) -> BatchResult:
    """The function a worker (a local process or a Dask worker) runs: one batch, or one draw on the world."""
    if task.world:
        return _run_world_task(state, task)
    return run_part(state, task.case, task.robots, task.duration_s, task.exact)


#: The disturbance fraction the world's default disturbance bounds correspond to (the ideal plant's default).
WORLD_NOMINAL_DISTURBANCE_FRACTION = 0.02


def world_draw_config(cfg: Config, robots: RobotParams, i: int) -> Config:
    """Draw ``i``'s mismatch put where the MuJoCo world has it (the module docstring's table)."""
    ph, dt = cfg.physics, cfg.drivetrain
    k = float(robots.disturbance_fraction[i]) / WORLD_NOMINAL_DISTURBANCE_FRACTION
    m = float(robots.inertia_scale[i])
    return cfg.replace({
        "physics": {"chassis_mass_kg": float(ph.chassis_mass_kg) * m,
                    "chassis_yaw_inertia_kgm2": float(ph.chassis_yaw_inertia_kgm2) * m,
                    "floor_friction": float(ph.floor_friction) * float(robots.friction_scale[i]),
                    "disturbance_force_N": float(ph.disturbance_force_N) * k,
                    "disturbance_torque_Nm": float(ph.disturbance_torque_Nm) * k},
        "drivetrain": {"supply_voltage_V": float(dt.supply_voltage_V) * float(robots.drive_gain_scale[i])},
    })


def _run_world_task(state: Any, task: Task, progress: Callable[[int], None] | None = None) -> BatchResult:
    """One task's robots as scalar runs on the configuration's plant, collected into a :class:`BatchResult` with
    the keys the summary reads (``KEPT``). ``progress(periods)`` after each run, with that run's periods."""
    from ..runs.runner import run_case

    cfg = config_from_state(state)
    R = task.robots
    cols: dict[str, list[Any]] = {k: [] for k in KEPT}
    t0 = time.perf_counter()
    for i in range(len(R)):
        res = run_case(world_draw_config(cfg, R, i), task.case, str(R.law[i]), seed=int(R.seed[i]),
                       duration_s=task.duration_s, start_pose=R.start_pose[i])
        m = res.metrics
        for key in KEPT:
            if key == "faulted":
                cols[key].append(m["final_state"] == "FAULT")
                continue
            v: Any = m
            for part in key.split("."):
                v = v.get(part) if isinstance(v, dict) else None
            cols[key].append(np.nan if v is None else float(v))
        if progress is not None:
            progress(task.steps)
    metrics = {k: np.asarray(v, dtype=bool if k == "faulted" else float) for k, v in cols.items()}
    return BatchResult(metrics, {}, task.steps, float(cfg.loop.period_s), time.perf_counter() - t0, R)


_PROGRESS_QUEUE: Any = None


def _init_local_worker(queue: Any) -> None:
    global _PROGRESS_QUEUE
    _PROGRESS_QUEUE = queue


def _run_task_reporting(state: Any, task_id: int, task: Task) -> BatchResult:
    """``_run_task`` that reports its steps to the parent's progress queue every 500 steps."""
    q = _PROGRESS_QUEUE
    n = len(task.robots)
    last = [0]

    def report(done: int, total: int) -> None:
        if q is not None:
            q.put((task_id, (done - last[0]) * n))
        last[0] = done

    if task.world:
        return _run_world_task(state, task, lambda periods: q.put((task_id, periods)) if q is not None else None)
    sim = BatchSim(config_from_state(state), task.case, task.robots, exact=task.exact)
    return sim.run(task.duration_s, progress=report, progress_every=500)


def run_tasks(cfg: Config, tasks: Sequence[Task], workers: int = 1, scheduler: str | None = None,
              progress: Callable[[int, int], None] | None = None) -> list[BatchResult]:
    """Run ``tasks`` and return their results in order.

    ``scheduler``: the address of an existing Dask distributed scheduler (``tcp://HOST:PORT``); the tasks are
    submitted to it and gathered. Otherwise ``workers`` local processes (1: this process). ``progress(done,
    total)`` counts robot-steps.
    """
    state = config_state(cfg)
    total = sum(t.robot_steps for t in tasks)
    results: list[BatchResult | None] = [None] * len(tasks)
    done = 0
    if scheduler is not None:
        try:
            from dask.distributed import Client, as_completed
        except ImportError as exc:  # pragma: no cover - depends on the installation
            raise RuntimeError("--scheduler needs Dask: pip install 'mwomr[cluster]'") from exc
        with Client(scheduler, timeout=30) as client:  # type: ignore[no-untyped-call]  # dask ships it untyped
            state_f = client.scatter(state, broadcast=True)
            futs = [client.submit(_run_task, state_f, t, pure=False) for t in tasks]
            index = {f.key: i for i, f in enumerate(futs)}
            for fut in as_completed(futs):  # type: ignore[no-untyped-call]  # dask ships it untyped
                i = index[fut.key]
                results[i] = fut.result()
                done += tasks[i].robot_steps
                if progress is not None:
                    progress(done, total)
    elif workers <= 1:
        for i, t in enumerate(tasks):
            base = done

            def report(k: int, n: int, base: int = base, t: Task = t) -> None:
                if progress is not None:
                    progress(base + k * len(t.robots), total)

            if t.world:
                acc = [base]

                def add(periods: int, acc: list[int] = acc) -> None:
                    acc[0] += periods
                    if progress is not None:
                        progress(acc[0], total)

                results[i] = _run_world_task(state, t, add)
            else:
                results[i] = BatchSim(cfg, t.case, t.robots, exact=t.exact).run(t.duration_s, progress=report)
            done += t.robot_steps
    else:
        import concurrent.futures as cf
        import queue as queue_mod

        ctx = process_context()
        q = ctx.Queue()
        with cf.ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init_local_worker,
                                    initargs=(q,)) as pool:
            pool_futs = {pool.submit(_run_task_reporting, state, i, t): i for i, t in enumerate(tasks)}
            pending = set(pool_futs)
            while pending:
                finished, pending = cf.wait(pending, timeout=0.2, return_when=cf.FIRST_COMPLETED)
                try:
                    while True:
                        _, steps = q.get_nowait()
                        done += steps
                except queue_mod.Empty:
                    pass
                for f in finished:
                    results[pool_futs[f]] = f.result()
                if progress is not None:
                    progress(min(done, total), total)
    return [r for r in results if r is not None]


# --- summarising -----------------------------------------------------------------------------------------------


def _pct(x: np.ndarray) -> dict[str, float | None]:
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return {"p50": None, "p95": None, "max": None}
    return {"p50": float(np.percentile(x, 50)), "p95": float(np.percentile(x, 95)), "max": float(np.max(x))}


def _collect(tasks: Sequence[Task], results: Sequence[BatchResult], kind: str, case: str) -> BatchResult | None:
    parts = [r for t, r in sorted(zip(tasks, results), key=lambda tr: tr[0].index)
             if t.kind == kind and t.case == case]
    return merge_results(parts) if parts else None


def _paired_fraction(a: np.ndarray, b: np.ndarray, better: str) -> float:
    """Fraction of draws on which a is clearly smaller ("smaller") or clearly larger ("larger") than b."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    a = np.where(np.isfinite(a), a, np.inf)
    b = np.where(np.isfinite(b), b, np.inf)
    if better == "smaller":
        ok = a < (1.0 - MIN_RELATIVE_DIFFERENCE) * b
    else:
        ok = a > b / (1.0 - MIN_RELATIVE_DIFFERENCE)
    return float(np.mean(ok)) if ok.size else float("nan")


def _verdict(fraction: float) -> str:
    if not math.isfinite(fraction):
        return "not evaluated"
    if fraction >= HOLDS_FRACTION:
        return "holds"
    return "does not hold" if fraction < 0.5 else "partly"


def summarise(spec: SweepSpec, tasks: Sequence[Task], results: Sequence[BatchResult]) -> dict[str, Any]:
    """The sweep's distributions, the paper's claims evaluated on them, and the lambda-p/q trade-off."""
    out: dict[str, Any] = {"spec": {k: (dict(v) if isinstance(v, Mapping) else v) for k, v in asdict(spec).items()},
                           "cases": {}, "claims": [], "tradeoff": None}
    for case in spec.cases:
        res = _collect(tasks, results, "mc", case)
        if res is None:
            continue
        per: dict[str, dict[str, np.ndarray]] = {}
        laws = np.array([str(x) for x in res.robots.law])
        for c in spec.controllers:
            sel = laws == c
            per[c] = {k: res.metrics[k][sel] for k in KEPT}
        table = {}
        for c, m in per.items():
            table[c] = {
                "runs": int(m["faulted"].size),
                "fault_rate": float(np.mean(m["faulted"])) if m["faulted"].size else None,
                "steady_state_position_rms_m": _pct(m["steady_state_position_rms_m"]),
                "truth_steady_state_position_rms_m": _pct(m["truth.steady_state_position_rms_m"]),
                "steady_state_heading_rms_rad": _pct(m["steady_state_rms.psi_rad"]),
                "control_tv_per_s": _pct(m["control_tv_per_s"]),
                "saturated_fraction": _pct(m["saturated_fraction"]),
            }
        out["cases"][case] = {"table": table,
                              "runs": {c: {k: v.tolist() for k, v in m.items()} for c, m in per.items()}}
        out["claims"] += _claims(case, per)
    tcase = spec.tradeoff_scenario()
    if tcase is not None:
        res = _collect(tasks, results, "tradeoff", tcase)
        if res is not None:
            out["tradeoff"] = _tradeoff(tcase, res)
    return out


_PAPER_BY_CASE: dict[str, dict[str, str]] = {
    "lateral": {"position": "Sec. 4.1: steady-state X error 20 mm NTSM vs 44 mm CSM",
                "heading": "Sec. 4.1 gives peaks only (about -0.3 vs 0.5 deg), no steady state",
                "chatter": "Fig. 6 (shown, not quantified)"},
    "circle": {"position": "Sec. 4.2: X and Y errors settle smaller with NTSM (shown, not quantified)",
               "heading": "Sec. 4.2: steady-state heading error about 2 deg NTSM vs 4 deg CSM",
               "chatter": "Fig. 9 (shown, not quantified)"},
}


def _claims(case: str, per: Mapping[str, Mapping[str, np.ndarray]]) -> list[dict[str, Any]]:
    claims = []

    def add(key: str, text: str, a: str, b: str, metric: str, better: str, paper: str) -> None:
        if a not in per or b not in per:
            return
        fa, fb = per[a][metric], per[b][metric]
        frac = _paired_fraction(fa, fb, better)
        pa, pb = _pct(fa), _pct(fb)
        claims.append({"key": f"{case}-{key}", "case": case, "claim": text, "paper": paper, "metric": metric,
                       "a": a, "b": b, "fraction_of_draws": frac, "verdict": _verdict(frac),
                       "p50_ratio": _ratio(pa["p50"], pb["p50"]), "p95_ratio": _ratio(pa["p95"], pb["p95"])})

    # What the paper says for this case (Section 4.1 is Case 1, 4.2 Case 2): each row quotes its own case.
    paper = _PAPER_BY_CASE.get(case, {})
    add("ntsm-tracks-better", "NTSM's steady-state position error is smaller than CSM's", "ntsm", "csm",
        "steady_state_position_rms_m", "smaller", paper.get("position", "-"))
    add("ntsm-heading-better", "NTSM's steady-state heading error is smaller than CSM's", "ntsm", "csm",
        "steady_state_rms.psi_rad", "smaller", paper.get("heading", "-"))
    add("ntsm-chatters-more", "NTSM chatters more than CSM (larger control TV)", "ntsm", "csm",
        "control_tv_per_s", "larger", paper.get("chatter", "-"))
    if "ntsm" in per and "ntsm-smooth" in per:
        tv = np.asarray(per["ntsm-smooth"]["control_tv_per_s"]) / np.asarray(per["ntsm"]["control_tv_per_s"])
        err = (np.asarray(per["ntsm-smooth"]["steady_state_position_rms_m"])
               / np.asarray(per["ntsm"]["steady_state_position_rms_m"]))
        ok = (tv <= 0.2) & (err <= 1.5)
        frac = float(np.mean(ok)) if ok.size else float("nan")
        claims.append({"key": f"{case}-smooth-target", "case": case,
                       "paper": "not the paper's: this project's design target for ntsm-smooth",
                       "claim": "ntsm-smooth: control TV <= 0.2 x NTSM's and position error <= 1.5 x NTSM's",
                       "metric": "both", "a": "ntsm-smooth", "b": "ntsm", "fraction_of_draws": frac,
                       "verdict": _verdict(frac), "p50_tv_ratio": _q(tv, 50), "p95_tv_ratio": _q(tv, 95),
                       "p50_error_ratio": _q(err, 50), "p95_error_ratio": _q(err, 95)})
    return claims


def _q(x: np.ndarray, p: float) -> float | None:
    x = x[np.isfinite(x)]
    return float(np.percentile(x, p)) if x.size else None


def _ratio(a: float | None, b: float | None) -> float | None:
    if a is None or b is None or b == 0.0:
        return None
    return a / b


def _tradeoff(case: str, res: BatchResult) -> dict[str, Any]:
    laws = np.array([str(x) for x in res.robots.law])
    pts = []
    keys = sorted({(str(law), float(lam), int(p), int(q)) for law, lam, p, q in
                   zip(laws, res.robots.lam, res.robots.p, res.robots.q)})
    for law, lam, p, q in keys:
        sel = (laws == law) & (res.robots.lam == lam) & (res.robots.p == p) & (res.robots.q == q)
        err = res.metrics["steady_state_position_rms_m"][sel]
        tv = res.metrics["control_tv_per_s"][sel]
        pts.append({"controller": law, "lambda": lam, "p": p, "q": q, "pq": p / q, "runs": int(sel.sum()),
                    "fault_rate": float(np.mean(res.metrics["faulted"][sel])),
                    "error_p50_m": _q(err, 50), "error_p95_m": _q(err, 95),
                    "tv_p50_per_s": _q(tv, 50), "tv_p95_per_s": _q(tv, 95)})
    return {"case": case, "points": pts, "guideline": _guideline(pts)}


def _guideline(pts: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """Section 3.2's two statements, checked on the grid for each controller.

    lambda: at the p/q nearest the paper's 5/3, from the largest to the smallest lambda: is the error smaller
    (more accurate) and the TV larger (more chattering)? p/q: at the lambda nearest the paper's 1.5, from the
    smallest to the largest p/q: is the TV larger? (The paper also says a larger p/q converges faster; the
    steady-state error is reported beside it.)
    """
    out = []
    for ctrl in sorted({p["controller"] for p in pts}):
        mine = [p for p in pts if p["controller"] == ctrl and p["error_p50_m"] and p["tv_p50_per_s"]]
        if not mine:
            continue
        pq0 = min({p["pq"] for p in mine}, key=lambda x: abs(x - 5 / 3))
        lam0 = min({p["lambda"] for p in mine}, key=lambda x: abs(x - 1.5))
        by_lam = sorted((p for p in mine if p["pq"] == pq0), key=lambda p: p["lambda"])
        by_pq = sorted((p for p in mine if p["lambda"] == lam0), key=lambda p: p["pq"])
        if len(by_lam) >= 2:
            lo, hi = by_lam[0], by_lam[-1]
            er, tv = lo["error_p50_m"] / hi["error_p50_m"], lo["tv_p50_per_s"] / hi["tv_p50_per_s"]
            out.append({"controller": ctrl, "parameter": "lambda", "at": f"p/q = {lo['p']}/{lo['q']}",
                        "from": hi["lambda"], "to": lo["lambda"], "error_ratio": er, "tv_ratio": tv,
                        "more_accurate": er < 1.0 - MIN_RELATIVE_DIFFERENCE,
                        "more_chattering": tv > 1.0 / (1.0 - MIN_RELATIVE_DIFFERENCE)})
        if len(by_pq) >= 2:
            lo, hi = by_pq[0], by_pq[-1]
            er, tv = hi["error_p50_m"] / lo["error_p50_m"], hi["tv_p50_per_s"] / lo["tv_p50_per_s"]
            out.append({"controller": ctrl, "parameter": "p/q", "at": f"lambda = {lam0:g}",
                        "from": f"{lo['p']}/{lo['q']}", "to": f"{hi['p']}/{hi['q']}", "error_ratio": er,
                        "tv_ratio": tv, "more_accurate": er < 1.0 - MIN_RELATIVE_DIFFERENCE,
                        "more_chattering": tv > 1.0 / (1.0 - MIN_RELATIVE_DIFFERENCE)})
    return out


# --- writing -----------------------------------------------------------------------------------------------------


def _fmt(v: float | None, scale: float = 1.0, digits: int = 3) -> str:
    if v is None or not math.isfinite(v):
        return "n/a"
    x = v * scale
    if x != 0.0 and (abs(x) >= 1e4 or abs(x) < 1e-3):
        return f"{x:.2e}"
    return f"{x:.{digits}g}"


def markdown(summary: Mapping[str, Any], wall_s: float | None = None) -> str:
    """The sweep's tables and verdicts as Markdown."""
    spec = summary["spec"]
    lines = ["# Monte Carlo sweep", ""]
    lines.append(
        f"{spec['runs']} draws per case, each run with {', '.join(spec['controllers'])} (paired: the same plant "
        f"seed, mismatch, disturbance and start); seed {spec['seed']}. Drawn uniformly: inertia scale "
        f"{spec['inertia_scale'][0]:g}-{spec['inertia_scale'][1]:g}, friction scale {spec['friction_scale'][0]:g}-"
        f"{spec['friction_scale'][1]:g}, drive gain scale {spec['drive_gain_scale'][0]:g}-"
        f"{spec['drive_gain_scale'][1]:g}, disturbance bound {spec['disturbance_fraction'][0]:g}-"
        f"{spec['disturbance_fraction'][1]:g} x d_bar, start offset within "
        + ", ".join(f"{v:g} m ({k})" for k, v in spec["offset_radius_m"].items()) + "."
        + (f" Wall time {wall_s:.1f} s." if wall_s is not None else ""))
    if spec.get("plant", "ideal") != "ideal":
        lines += ["", f"World: plant.model = {spec['plant']!r}, one scalar closed-loop run per draw and controller; "
                  "the firmware runs J0, b0 and d_bar identified on the nominal world. The scales are applied where "
                  "the world has them: inertia to the chassis mass and yaw inertia, friction to the floor's friction "
                  "coefficient, drive gain to the supply voltage, the disturbance fraction to the chassis force and "
                  f"torque bounds (over {WORLD_NOMINAL_DISTURBANCE_FRACTION:g})."]
    lines += ["", "Position error: steady-state RMS (last half) of the dead-reckoned position error, as the paper "
              "measured it; 'true' uses the plant's pose. TV: control total variation [1/s]. Faulted runs stay in "
              "the distributions.", ""]
    for case, block in summary["cases"].items():
        lines += [f"## {TITLES.get(case, case)}", "",
                  "| controller | runs | faults | position p50 [mm] | p95 | max | true position p50 [mm] | p95 |"
                  " heading p50 [deg] | TV p50 [1/s] | p95 | max | saturated p50 [%] |",
                  "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
        for c, r in block["table"].items():
            pos, tpos, hd, tv, sat = (r["steady_state_position_rms_m"], r["truth_steady_state_position_rms_m"],
                                     r["steady_state_heading_rms_rad"], r["control_tv_per_s"], r["saturated_fraction"])
            lines.append(
                f"| {c} | {r['runs']} | {_fmt(r['fault_rate'], 100)} % | {_fmt(pos['p50'], 1e3)} | "
                f"{_fmt(pos['p95'], 1e3)} | {_fmt(pos['max'], 1e3)} | {_fmt(tpos['p50'], 1e3)} | "
                f"{_fmt(tpos['p95'], 1e3)} | {_fmt(hd['p50'], 180 / math.pi)} | {_fmt(tv['p50'])} | "
                f"{_fmt(tv['p95'])} | {_fmt(tv['max'])} | {_fmt(sat['p50'], 100)} |")
        lines.append("")
    if summary["claims"]:
        lines += ["## The paper's claims across the distribution", "",
                  f"A claim holds on a draw when it holds by more than {100 * MIN_RELATIVE_DIFFERENCE:g} %; across "
                  f"the distribution it 'holds' on at least {100 * HOLDS_FRACTION:g} % of the paired draws, "
                  "'does not hold' on fewer than half, 'partly' in between.", "",
                  "Ratios on the NTSM-CSM rows: NTSM's p50 (median) over CSM's p50, a ratio of medians and not "
                  "the median of the paired ratios; likewise p95 over p95. On the ntsm-smooth row: the p50 and "
                  "p95 of the per-draw ratios ntsm-smooth / NTSM.", "",
                  "| case | claim | paper | draws where it holds | verdict | ratio at p50 | ratio at p95 |",
                  "| --- | --- | --- | ---: | --- | ---: | ---: |"]
        for cl in summary["claims"]:
            if cl["metric"] == "both":
                r50 = f"TV {_fmt(cl['p50_tv_ratio'])}, error {_fmt(cl['p50_error_ratio'])}"
                r95 = f"TV {_fmt(cl['p95_tv_ratio'])}, error {_fmt(cl['p95_error_ratio'])}"
            else:
                r50, r95 = _fmt(cl["p50_ratio"]), _fmt(cl["p95_ratio"])
            lines.append(f"| {TITLES.get(cl['case'], cl['case'])} | {cl['claim']} | {cl['paper']} | "
                         f"{_fmt(cl['fraction_of_draws'], 100)} % | **{cl['verdict']}** | {r50} | {r95} |")
        lines.append("")
    tr = summary.get("tradeoff")
    if tr:
        lines += [f"## lambda and p/q against tracking error and chattering ({TITLES.get(tr['case'], tr['case'])})",
                  "", "Section 3.2: a smaller lambda gives higher accuracy but amplifies noise and chattering; a "
                  "larger p/q converges faster but chatters more. p50 over the draws of each point:", "",
                  "| controller | lambda | p/q | position p50 [mm] | p95 | TV p50 [1/s] | p95 | faults |",
                  "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
        for pt in tr["points"]:
            lines.append(f"| {pt['controller']} | {pt['lambda']:g} | {pt['p']}/{pt['q']} | "
                         f"{_fmt(pt['error_p50_m'], 1e3)} | {_fmt(pt['error_p95_m'], 1e3)} | "
                         f"{_fmt(pt['tv_p50_per_s'])} | {_fmt(pt['tv_p95_per_s'])} | {_fmt(pt['fault_rate'], 100)} % |")
        lines.append("")
        if tr.get("guideline"):
            lines += ["The guideline, checked (p50 ratios; 'yes' needs a change of more than "
                      f"{100 * MIN_RELATIVE_DIFFERENCE:g} %):", "",
                      "| controller | change | at | error ratio | more accurate | TV ratio | more chattering |",
                      "| --- | --- | --- | ---: | --- | ---: | --- |"]
            for g in tr["guideline"]:
                lines.append(f"| {g['controller']} | {g['parameter']} {g['from']} -> {g['to']} | {g['at']} | "
                             f"{_fmt(g['error_ratio'])} | {'yes' if g['more_accurate'] else 'no'} | "
                             f"{_fmt(g['tv_ratio'])} | {'yes' if g['more_chattering'] else 'no'} |")
            lines += ["", "Section 3.2 expects a smaller lambda to be more accurate and to chatter more, and a larger "
                      "p/q to converge faster and to chatter more.", ""]
    return "\n".join(lines)


def write_outputs(summary: Mapping[str, Any], out_dir: Path, wall_s: float | None = None,
                  plots: bool = True) -> dict[str, Path]:
    """Write ``sweep.md``, ``sweep.json`` and (with matplotlib) ``boxplots.png`` and ``tradeoff.png``."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {"markdown": out_dir / "sweep.md", "json": out_dir / "sweep.json"}
    doc = dict(summary)
    doc["wall_s"] = wall_s
    paths["json"].write_text(json.dumps(doc, indent=1, default=_json_default) + "\n")
    text = markdown(summary, wall_s)
    if plots:
        from .sweep_plots import plot_boxes, plot_tradeoff

        figs = [plot_boxes(summary, out_dir / "boxplots.png")]
        paths["boxplots"] = figs[0]
        if summary.get("tradeoff"):
            paths["tradeoff"] = plot_tradeoff(summary, out_dir / "tradeoff.png")
            figs.append(paths["tradeoff"])
        text += "\n" + "\n".join(f"![{p.stem}]({p.name})" for p in figs) + "\n"
    paths["markdown"].write_text(text)
    return paths


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON: {type(o)}")


def run_sweep(cfg: Config, spec: SweepSpec, workers: int = 1, scheduler: str | None = None,
              progress: Callable[[int, int], None] | None = None) -> tuple[dict[str, Any], float]:
    """Draw, run and summarise a sweep; returns (summary, wall time [s])."""
    t0 = time.perf_counter()
    if spec.plant != "ideal":
        from ..runs.world_runs import faithful_config, identify_on_world

        base = cfg.replace({"plant": {"model": spec.plant}})
        cfg = faithful_config(base, identify_on_world(base))
    tasks = make_tasks(cfg, spec)
    results = run_tasks(cfg, tasks, workers=workers, scheduler=scheduler, progress=progress)
    summary = summarise(spec, tasks, results)
    return summary, time.perf_counter() - t0
