"""The README's main job (``mwomr reproduce``): both cases of the paper with every controller, the paper's claims
judged on paired seeds, and the design studies the NOTES call for (estimator, saturation, compensation), on the
ideal plant and then again in the faithful world (``plant.model = "mujoco"``), written up by
:mod:`mwomr.tools.runs.report` as one Markdown report with figures.

The faithful world is part of the main job, not a flag: it is where the paper's claims can be judged at all
(the ideal plant is the controller's own model, with errors a hundred times below the paper's hardware). In it,
the firmware runs the paper's gains and the J0, b0 and d_bar that ``mwomr identify`` measures on the world first;
nothing in the world is tuned towards the paper's numbers. Commissioned gains (a ``--config robot.toml`` that sets
gains, or the commissioning pipeline) are a second column there.

The judgement (:func:`judge_column`, docs/verdicts.md): for seeds 0..N-1, NTSM and CSM on the same seed, each run
reduced to its windowed figures (:func:`mwomr.tools.runs.metrics.windowed_metrics`) in the windows the claims
declare (:data:`mwomr.tools.runs.claims.WINDOWS`); the verdicts are :func:`mwomr.tools.runs.claims.evaluate_judged`.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Mapping, Sequence

from ...firmware.config import Config

if TYPE_CHECKING:
    from .report import FaithfulWorld

CASES = ("lateral", "circle")
CONTROLLERS = ("ntsm", "csm", "ntsm-smooth")
WORLDS = ("ideal", "mujoco")
#: The laws the paired judgement compares (ntsm-smooth has seed 0's runs, not the paper's claims).
JUDGE_LAWS = ("ntsm", "csm")
#: Fewer judged runs than this run in this process, whatever ``workers`` says.
MIN_POOL_TASKS = 8
#: Seeds the claims are judged on by default (``mwomr reproduce --seeds``).
DEFAULT_SEEDS = 20
#: Runs of the paper's hardware preset in the faithful world: both cases, NTSM and CSM.
PAPER_HARDWARE_RUNS = 4
#: Runs of the design studies per world: three estimators, two saturations, two compensations.
STUDY_RUNS = 7


def _studies(one: Callable[..., Any], cfg: Config, tag: str) -> tuple[dict[str, Any], list[Any], list[Any]]:
    """The estimator, saturation and compensation studies on ``cfg`` (Case 2, NTSM, seed 0)."""
    from .report import DesignStudy

    est_runs = {}
    for method in ("diff", "window", "observer"):
        c2 = cfg.replace({"estimator": {"method": method}})
        est_runs[method] = one("circle", "ntsm", c2, sub=f"{tag}estimator_{method}", what=f"estimator {method}",
                               estimator=method)
    sat = {}
    for mode in ("scale", "clip"):
        c2 = cfg.replace({"drive": {"saturation": mode}})
        sat[mode] = one("circle", "ntsm", c2, sub=f"{tag}saturation_{mode}", what=f"saturation {mode}").metrics
    comp = {}
    for form in ("corrected", "printed"):
        c2 = cfg.replace({"laws": {"compensation": form}})
        comp[form] = one("circle", "ntsm", c2, sub=f"{tag}compensation_{form}", what=f"compensation {form}").metrics
    design = [
        DesignStudy(
            "Saturation: one common factor against clipping each wheel",
            "Case 2, NTSM, seed 0. h^-1 mixes all three axes into every wheel, so clipping wheels one by one "
            "bends the commanded body-frame direction; scaling all four by one factor keeps it (NOTES).", sat,
            varies="the saturation",
            rationale="scaling all four duties by one factor keeps the direction the law commands in the body "
                      "frame, which clipping wheel by wheel bends, so the default is the one whose saturated "
                      "command the law's analysis still describes"),
        DesignStudy(
            "Coupling compensation: corrected (with psi_dot) against the paper's printed eq. 15",
            "Case 2, NTSM, seed 0. NOTES 1: the printed form drops psi_dot from d/dt h(psi).", comp,
            varies="the compensation",
            rationale="`corrected` is eq. 7's derivative of h(psi) with its psi_dot (NOTES 1), the model the law's "
                      "proof uses; the printed form is a misprint that happens to cost little at Case 2's turn "
                      "rate of 0.42 rad/s"),
    ]
    return est_runs, design, list(est_runs.values())


def paper_hardware_run(runner: Callable[[Config, str], Callable[..., Any]], duration: float | None,
                       out: Path) -> dict[str, Any] | None:
    """The preset ``configs/paper_hardware.toml`` (the reality-gap study's best match) on seed 0, NTSM and CSM in
    both cases, reduced to the paper's six figures; with the committed study's figure per effect. None where the
    preset is missing (a trimmed install)."""
    from .gap_plots import plot_study
    from .paper_hardware import DOCS_PAGE, PRESET, load_preset, load_study, page_why, run_figures

    if not PRESET.is_file():
        return None
    pcfg = load_preset()
    one = runner(pcfg, "paper hardware")

    def go(c: Config, case: str, law: str, seed: int = 0, duration_s: float | None = None) -> Any:
        return one(case, law, c, seed=seed, sub=f"paper_hardware_{case}_{law}", what="configs/paper_hardware.toml")

    res = run_figures(pcfg, duration_s=duration, run=go)
    study = load_study()
    if study is not None:
        res["plots"] = committed_plots(study, out) or plot_study(study, out)
        best = study.get("best") or {}
        res["study"] = {"path": DOCS_PAGE.relative_to(DOCS_PAGE.parents[1]).as_posix(),
                        "command": study.get("command"), "date": study.get("date"), "load": study.get("load"),
                        "setting": json.dumps(best.get("setting")), "why": page_why()}
    return res


def committed_plots(study: Mapping[str, Any], out: Path) -> list[Path]:
    """The committed figure of each effect (docs/img/reality_gap_<effect>.png, drawn from the same JSON by the study's
    --write or --render) copied into ``out``: drawing them again costs the report ~20 s. Empty where one is missing
    (the caller draws them)."""
    import shutil

    from .paper_hardware import IMG_DIR

    src = [IMG_DIR / f"reality_gap_{name}.png" for name in study.get("effects", {})]
    if not src or not all(p.is_file() for p in src):
        return []
    out.mkdir(parents=True, exist_ok=True)
    return [Path(shutil.copy2(p, out / p.name)) for p in src]


#: [s] the start-up the localisation section's true peak leaves out (the EKF's and the law's transients).
LOC_SETTLE_S = 5.0


def localization_rows(dr: Mapping[str, Mapping[str, Any]], ekf: Mapping[str, Mapping[str, Any]]
                      ) -> list[dict[str, Any]]:
    """The report's localisation figures per case and law, from the runs' telemetry: the **true** steady-state
    position error (RMS over the last half, as ``metrics.py``) with the law on dead reckoning (``dr``) and on the
    EKF's pose (``ekf``), their ratio, the EKF run's largest true error after :data:`LOC_SETTLE_S` (or the first
    half of a shorter run), its estimation error |Q_est - Q_true| (ss RMS) and the fixes it fused."""
    import numpy as np

    from ...firmware.rt.telemetry import COL

    def dist(tel: Any, a: tuple[str, str], b: tuple[str, str]) -> Any:
        return np.hypot(tel[:, COL[a[0]]] - tel[:, COL[b[0]]], tel[:, COL[a[1]]] - tel[:, COL[b[1]]])

    ref, true, est = ("xr_m", "yr_m"), ("true_x_m", "true_y_m"), ("est_x_m", "est_y_m")
    rows: list[dict[str, Any]] = []
    for case, per in ekf.items():
        for law, res in per.items():
            base = dr[case][law]
            tel = res.telemetry
            t = tel[:, COL["t_s"]]
            half = t >= 0.5 * t[-1]
            settle = min(LOC_SETTLE_S, 0.5 * float(t[-1]))
            e_true = dist(tel, ref, true)
            dr_ss = (base.metrics.get("truth") or {}).get("steady_state_position_rms_m")
            ekf_ss = float(np.sqrt(np.mean(e_true[half] ** 2)))
            rows.append({
                "case": case, "law": law,
                "dr_true_ss_rms_m": dr_ss, "ekf_true_ss_rms_m": ekf_ss,
                "ratio_ekf_over_dr": (ekf_ss / dr_ss) if dr_ss else None,
                "ekf_true_peak_after_settle_m": float(np.max(e_true[t >= settle])), "settle_s": settle,
                "ekf_est_ss_rms_m": float(np.sqrt(np.mean(dist(tel, est, true)[half] ** 2))),
                "ekf_own_ss_rms_m": res.metrics.get("steady_state_position_rms_m"),
                "final_state": res.metrics.get("final_state"),
            })
    return rows


def plan_runs(worlds: Sequence[str], seeds: int, quick: bool, commissioned: str | None = None) -> int:
    """How many closed-loop runs :func:`reproduce` makes (the faithful world's identification and the
    commissioning count as one each)."""
    n_seeds = judged_seeds(seeds, quick)
    per_world = len(CASES) * len(CONTROLLERS)
    # Seed 0's NTSM and CSM runs are the main runs': the judgement adds seeds 1.. for both laws.
    judged = len(CASES) * len(JUDGE_LAWS) * max(0, n_seeds - 1)
    studies = 0 if quick else STUDY_RUNS
    n = 0
    if "ideal" in worlds:
        n += per_world + judged + studies
    if "mujoco" in worlds:
        # the last: the localisation section's ekf runs
        n += 1 + per_world + judged + studies + PAPER_HARDWARE_RUNS + per_world
        if commissioned:
            n += len(CASES) * len(JUDGE_LAWS) + judged + (1 if commissioned == "api" else 0)
    return n


def judged_seeds(seeds: int, quick: bool) -> int:
    """The seeds the claims are judged on: ``seeds``, at most 2 in a quick run."""
    return min(seeds, 2) if quick else seeds


def _judge_task(task: tuple[dict[str, Any], str, str, int, float | None, tuple[float, float], tuple[float, float]]
                ) -> dict[str, Any]:
    """One judged run (in a worker process): the configuration travels as its values (a Config does not
    pickle), the run's windowed metrics come back."""
    from .config import load_full_config
    from .runner import run_case

    values, scenario, law, seed, duration, startup, steady = task
    cfg = load_full_config(None).replace(values)
    res = run_case(cfg, scenario, law, seed=seed, duration_s=duration)
    return _judged_entry(res, startup, steady)


def _judged_entry(res: Any, startup: tuple[float, float], steady: tuple[float, float]) -> dict[str, Any]:
    from .metrics import windowed_metrics

    wm = windowed_metrics(res.telemetry, startup, steady)
    wm["final_state"] = res.metrics.get("final_state")
    wm["steady_state_position_rms_m"] = res.metrics.get("steady_state_position_rms_m")
    return wm


def judge_column(cfg: Config, seeds: int, duration_s: float | None, seed0: Mapping[str, Mapping[str, Any]],
                 workers: int = 1, label: str = "", progress: Callable[[str | None], None] | None = None
                 ) -> dict[str, dict[int, dict[str, dict[str, Any]]]]:
    """The windowed metrics of NTSM and CSM on seeds 0..seeds-1 of both cases: ``{case: {seed: {law: wm}}}``.

    ``seed0`` gives seed 0's runs already made (``{case: {law: RunResult}}``); the other seeds run here, over
    ``workers`` processes (1: in this one). ``progress(note)`` is called before the first run (with a note) and
    after each (None).
    """
    from .claims import case_windows

    out: dict[str, dict[int, dict[str, dict[str, Any]]]] = {}
    tasks = []
    for scenario in CASES:
        startup, steady = case_windows(scenario, duration_s, cfg)
        out[scenario] = {0: {law: _judged_entry(seed0[scenario][law], startup, steady) for law in JUDGE_LAWS}}
        for seed in range(1, seeds):
            for law in JUDGE_LAWS:
                tasks.append((scenario, law, seed, startup, steady))
    if progress is not None:
        procs = max(1, workers) if len(tasks) >= MIN_POOL_TASKS else 1
        progress(f"{label} judgement: {len(tasks)} runs on {procs} process(es)")
    values = cfg.as_dict()

    def put(t: tuple[str, str, int, Any, Any], wm: dict[str, Any]) -> None:
        out[t[0]].setdefault(t[2], {})[t[1]] = wm
        if progress is not None:
            progress(None)

    # A few runs do not pay for starting worker interpreters (a spawn imports numpy and MuJoCo afresh).
    if workers <= 1 or len(tasks) < MIN_POOL_TASKS:
        for t in tasks:
            put(t, _judge_task((values, t[0], t[1], t[2], duration_s, t[3], t[4])))
    else:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        # spawn: a fresh interpreter per worker, nothing inherited from this process's threads or MuJoCo state.
        with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as pool:
            futs = [(t, pool.submit(_judge_task, (values, t[0], t[1], t[2], duration_s, t[3], t[4])))
                    for t in tasks]
            for t, f in futs:
                put(t, f.result())
    return {s: dict(sorted(per.items())) for s, per in out.items()}


def commissioned_config(cfg: Config, out: Path) -> Config:
    """The configuration with commissioned gains from ``mwomr commission``'s Python API, run on the faithful
    world (seed 0); its ``robot.toml`` is written to ``out``."""
    try:
        from ..commission.pipeline import commission
    except ImportError as exc:  # the commissioning pipeline is a separate part of the project
        raise RuntimeError(f"--commission needs mwomr.tools.commission.pipeline ({exc})") from None
    from .config import match_firmware_to_world

    out.mkdir(parents=True, exist_ok=True)
    # As `mwomr commission --plant mujoco` loads it (load_host_config): the firmware matched to the world's
    # hardware first (its encoders, its drive), or the odometry step's speed loops drive the wrong counts.
    world = match_firmware_to_world(cfg.replace({"plant": {"model": "mujoco"}}))
    res = commission(world, hal="loopback", plant="mujoco", seed=0, out=out / "robot.toml")
    commissioned: Config = res.config
    return commissioned


#: The parameters that make a configuration's gains: a --config that sets any of them carries commissioned
#: gains (the second column), and the paper's column resets them to the schema's defaults.
GAIN_SECTIONS = ("ntsm", "csm", "ntsm_smooth")
GAIN_KEYS = {"robot": ("J0_Vs2_per_rad", "b0_Vs_per_rad", "d_bar_V")}


def sets_gains(overrides: Mapping[str, Any]) -> bool:
    """Whether a file of overrides sets any gain (:data:`GAIN_SECTIONS`, :data:`GAIN_KEYS`)."""
    if any(s in overrides and overrides[s] for s in GAIN_SECTIONS):
        return True
    return any(k in (overrides.get(s) or {}) for s, keys in GAIN_KEYS.items() for k in keys)


def paper_gains(cfg: Config) -> Config:
    """``cfg`` with every gain back at the schema's default: the paper's (Sec. 3.2)."""
    defaults: dict[str, dict[str, Any]] = {}
    for p in cfg.params:
        if p.section in GAIN_SECTIONS or p.key in GAIN_KEYS.get(p.section, ()):
            defaults.setdefault(p.section, {})[p.key] = p.default
    return cfg.replace(defaults)


def reproduce(
    cfg: Config,
    out: Path,
    seeds: int = DEFAULT_SEEDS,
    quick: bool = False,
    progress: Callable[[float, int, str | None], None] | None = None,
    worlds: Sequence[str] = WORLDS,
    commissioned: Config | str | None = None,
    workers: int = 1,
) -> Path:
    """Run everything the report needs and write ``out/report.md``, its figures, ``out/metrics.json`` and each
    seed-0 run's telemetry under ``out/runs/`` (the faithful world's as ``faithful_*``).

    Parameters
    ----------
    cfg : Config
        Full configuration; the design studies vary one section of it each. Its ``plant.model`` is ignored:
        ``worlds`` says which plants run. Its gains are the paper's column (:func:`paper_gains` resets them).
    out : Path
        The report folder (created if missing).
    seeds : int
        The paper's claims are judged on seeds 0..seeds-1 (at least 2), NTSM and CSM on each, in every world
        and gain column; seed 0 is the main runs'.
    quick : bool
        2 s per run, at most 2 seeds and no design studies: a smoke test, marked as such in the report.
    progress : callable, optional
        ``progress(runs_done, runs_total, note)``: before each run with ``note`` naming it, and during it with the
        fraction of it done added to ``runs_done`` (``note`` None: still the same run).
    worlds : sequence of {"ideal", "mujoco"}
        The plants to run: the ideal plant's sections, the faithful world's, or both (the default).
    commissioned : Config or "api", optional
        The faithful world's second column: a configuration with commissioned gains (``--config robot.toml``),
        or "api" to commission here (:func:`commissioned_config`). None: the paper's gains alone.
    workers : int
        Processes for the judgement's runs (1: this one).

    Returns
    -------
    Path
        The report file.
    """
    bad = [w for w in worlds if w not in WORLDS]
    if bad or not worlds:
        raise ValueError(f"worlds {list(worlds)}: each one of {', '.join(WORLDS)}")
    if seeds < 2:
        raise ValueError(f"seeds = {seeds}: the paired judgement needs at least 2")
    out.mkdir(parents=True, exist_ok=True)
    mode = None if commissioned is None else ("api" if isinstance(commissioned, str) else "file")
    job = _Job(out=out, quick=quick, duration=2.0 if quick else None, n_seeds=judged_seeds(seeds, quick),
               workers=workers, n_runs=plan_runs(worlds, seeds, quick, mode), progress=progress)
    found = _Findings()
    base = paper_gains(cfg)
    if "ideal" in worlds:
        _ideal_world(job, base, found)
    if "mujoco" in worlds:
        _faithful_world(job, cfg, base, commissioned, found)
    return _write_outputs(job, base, found)


@dataclass
class _Job:
    """What every step of :func:`reproduce` shares: where the runs go, how long and on how many seeds they run,
    and the count of runs done that ``progress(runs_done, runs_total, note)`` is given."""

    out: Path
    quick: bool
    duration: float | None  # [s] every run's length; None: the scenario's own
    n_seeds: int  # seeds the claims are judged on
    workers: int  # processes for the judgement's runs
    n_runs: int  # plan_runs' total
    progress: Callable[[float, int, str | None], None] | None
    done: float = 0.0  # runs finished so far

    def starting(self, note: str) -> None:
        if self.progress is not None:
            self.progress(int(self.done), self.n_runs, note)

    def within(self, k: int, n: int) -> None:
        if self.progress is not None and n > 0:
            self.progress(self.done + k / n, self.n_runs, None)

    def finished(self, note: str | None = None) -> None:
        if note is not None:
            self.starting(note)
            return
        self.done += 1
        if self.progress is not None:
            self.progress(self.done, self.n_runs, None)

    def runner(self, base: Config, label: str) -> Callable[..., Any]:
        """``one(scenario, controller, c=base, seed=0, sub=None, what=None, **meta)``: one counted run, its
        telemetry under ``out/runs/<sub>`` where ``sub`` is given."""
        from .claims import approach_metrics
        from .runner import run_case

        def one(scenario: str, controller: str, c: Config = base, seed: int = 0, sub: str | None = None,
                what: str | None = None, **meta: Any) -> Any:
            self.starting(f"{label} {scenario}/{controller} seed {seed}" + (f", {what}" if what else ""))
            res = run_case(c, scenario, controller, seed=seed, duration_s=self.duration,
                           out_dir=(self.out / "runs" / sub) if sub else None, extra_meta=meta or None,
                           progress=self.within)
            # How the run closed its initial offset, for the report's sentences of why (claims.approach_metrics).
            res.metrics["approach"] = approach_metrics(getattr(res, "telemetry", None))
            self.finished()
            return res
        return one

    def main_runs(self, one: Callable[..., Any], prefix: str,
                  laws: Sequence[str] = CONTROLLERS) -> dict[str, dict[str, Any]]:
        """Every case with every law of ``laws`` on seed 0: ``{case: {law: RunResult}}``."""
        return {s: {c: one(s, c, sub=f"{prefix}{s}_{c}") for c in laws} for s in CASES}

    def judge(self, c: Config, runs: Mapping[str, Mapping[str, Any]], label: str) -> Any:
        return judge_column(c, self.n_seeds, self.duration, runs, workers=self.workers, label=label,
                            progress=self.finished)


@dataclass
class _Findings:
    """What the worlds' steps found, for the report and metrics.json."""

    cases: dict[str, dict[str, dict[str, Any]]] = field(default_factory=dict)  # the ideal plant's metrics
    figures: dict[str, list[Path]] = field(default_factory=dict)
    design: list[Any] = field(default_factory=list)  # the ideal plant's DesignStudy list
    estimator_study: dict[str, Any] | None = None
    judged: dict[str, list[Any]] = field(default_factory=dict)  # world -> JudgedColumn list
    faithful: FaithfulWorld | None = None
    world_doc: dict[str, Any] | None = None  # the faithful world's part of metrics.json


def _ideal_world(job: _Job, base: Config, found: _Findings) -> None:
    """The ideal plant: the main runs and their figures, the judgement, the design studies."""
    from .plots import plot_case, plot_estimators
    from .report import JudgedColumn

    icfg = base.replace({"plant": {"model": "ideal"}})
    one = job.runner(icfg, "ideal")
    runs = job.main_runs(one, "")
    for scenario in CASES:
        found.cases[scenario] = {c: r.metrics for c, r in runs[scenario].items()}
        job.starting(f"ideal {scenario}: figures")
        found.figures[scenario] = plot_case(scenario, {c: r.telemetry for c, r in runs[scenario].items()}, job.out)
    found.judged["ideal"] = [JudgedColumn("the paper's gains", job.judge(icfg, runs, "ideal"), job.n_seeds)]
    if not job.quick:
        est_runs, found.design, _ = _studies(one, icfg, "")
        found.estimator_study = {k: r.metrics for k, r in est_runs.items()}
        found.figures["estimators"] = [plot_estimators({k: r.telemetry for k, r in est_runs.items()},
                                                       job.out / "estimators.png", window_s=(5.0, 5.2))]


def _identified_world(job: _Job, base: Config, commissioned: Config | str | None
                      ) -> tuple[Config, Any, Config | None]:
    """The faithful world's configuration with J0, b0 and d_bar identified on it (written to
    faithful/identified.toml), after commissioning it first where ``commissioned`` is "api": ``(wcfg, ident,
    commissioned_cfg)``."""
    from .world_runs import faithful_config, identify_on_world

    wbase = base.replace({"plant": {"model": "mujoco"}})
    commissioned_cfg: Config | None = None
    if isinstance(commissioned, str):
        # Commissioned first, so that both columns run on the calibrated odometry: a verdict between the
        # columns then compares gains, not dead reckoning's drift (the paper's column keeps the paper's gains).
        job.starting("faithful world: commissioning (mwomr commission)")
        commissioned_cfg = commissioned_config(wbase, job.out / "faithful")
        wbase = wbase.replace({"odometry": commissioned_cfg.as_dict()["odometry"]})
        job.finished()
    job.starting("faithful world: identifying J0, b0, d_bar")
    ident = identify_on_world(wbase)
    job.finished()
    (job.out / "faithful").mkdir(parents=True, exist_ok=True)
    (job.out / "faithful" / "identified.toml").write_text(ident.toml_fragment())
    return faithful_config(wbase, ident), ident, commissioned_cfg


def _localization_section(job: _Job, wcfg: Config, wruns: Mapping[str, Mapping[str, Any]]) -> list[dict[str, Any]]:
    """Every case and law again in the other localisation mode (the law on the EKF's pose with the world's
    beacons, or, with --localization ekf, on dead reckoning): the report's localisation rows."""
    from .config import wire_beacons

    if str(wcfg.localization.mode) == "ekf":
        dcfg = wcfg.replace({"localization": {"mode": "dead_reckoning"}})
        return localization_rows(job.main_runs(job.runner(dcfg, "faithful, dead reckoning"), "faithful_dr_"), wruns)
    ecfg = wire_beacons(wcfg.replace({"localization": {"mode": "ekf"}}))
    return localization_rows(wruns, job.main_runs(job.runner(ecfg, "faithful, ekf"), "faithful_ekf_"))


def _commissioned_column(job: _Job, commissioned: Config | str | None, commissioned_cfg: Config | None
                         ) -> tuple[Any, dict[str, dict[str, dict[str, Any]]]] | None:
    """The faithful world's second column, the commissioned gains (``commissioned_cfg`` where they were
    commissioned here, else the ``commissioned`` configuration): ``(its JudgedColumn, its seed-0 metrics)``, or
    None without one."""
    from .report import JudgedColumn
    from .world_runs import faithful_config

    if commissioned_cfg is not None:
        given = commissioned_cfg
    elif isinstance(commissioned, Config):
        given = commissioned
    else:
        return None
    ccfg = faithful_config(given.replace({"plant": {"model": "mujoco"}}))
    cruns = job.main_runs(job.runner(ccfg, "commissioned"), "commissioned_", JUDGE_LAWS)
    ccases = {s: {c: r.metrics for c, r in per.items()} for s, per in cruns.items()}
    return JudgedColumn("commissioned gains", job.judge(ccfg, cruns, "faithful, commissioned"), job.n_seeds), ccases


def _faithful_world(job: _Job, cfg: Config, base: Config, commissioned: Config | str | None,
                    found: _Findings) -> None:
    """The faithful world (MuJoCo): identification, the main runs, the localisation section, the judged
    columns, the design studies, the paper's hardware preset and the reality gap; into ``found.faithful`` and
    ``found.world_doc``."""
    from .claims import reality_gap_rows
    from .plots import plot_case, plot_estimators, plot_judged_ratios, plot_reality_gap
    from .report import FaithfulWorld, JudgedColumn, world_notes

    wcfg, ident, commissioned_cfg = _identified_world(job, base, commissioned)
    wone = job.runner(wcfg, "faithful")
    wruns = job.main_runs(wone, "faithful_")
    wcases = {s: {c: r.metrics for c, r in per.items()} for s, per in wruns.items()}
    loc_rows = _localization_section(job, wcfg, wruns)
    wfigs: dict[str, list[Path]] = {}
    for scenario in CASES:
        job.starting(f"faithful {scenario}: figures")
        wfigs[scenario] = plot_case(scenario, {c: r.telemetry for c, r in wruns[scenario].items()},
                                    job.out / "faithful")
    columns = [JudgedColumn("the paper's gains", job.judge(wcfg, wruns, "faithful, paper's gains"), job.n_seeds)]
    second = _commissioned_column(job, commissioned, commissioned_cfg)
    ccases = None
    if second is not None:
        columns.append(second[0])
        ccases = second[1]
    found.judged["mujoco"] = columns
    wdesign: list[Any] = []
    west = None
    if not job.quick:
        est_runs, wdesign, _ = _studies(wone, wcfg, "faithful_")
        west = {k: r.metrics for k, r in est_runs.items()}
        wfigs["estimators"] = [plot_estimators({k: r.telemetry for k, r in est_runs.items()},
                                               job.out / "faithful" / "estimators.png", window_s=(5.0, 5.2))]
    paper_hw = paper_hardware_run(job.runner, job.duration, job.out / "faithful")
    cases = found.cases or None
    wfigs = {"reality_gap": [plot_reality_gap(reality_gap_rows(wcases, cases),
                                              job.out / "faithful" / "reality_gap.png")], **wfigs}
    wfigs["judged"] = [plot_judged_ratios(columns, job.out / "faithful" / "judged_ratios.png")]
    # The paper's values are the schema's defaults (firmware/params.toml), whatever --config overrides.
    paper = {p.key: float(p.default) for p in cfg.params
             if p.section == "robot" and p.key in ("J0_Vs2_per_rad", "b0_Vs_per_rad", "d_bar_V")}
    found.faithful = FaithfulWorld(cases=wcases, identified=ident.to_dict(), paper_params=paper,
                                   notes=world_notes(wcfg, job.quick), figures=wfigs, studies=wdesign,
                                   estimator_study=west, judged=columns, commissioned_cases=ccases,
                                   paper_hardware=paper_hw, localization=loc_rows)
    found.world_doc = {"identified": ident.to_dict(), "cases": wcases, "commissioned_cases": ccases,
                       "paper_hardware": None if paper_hw is None else
                       {k: v for k, v in paper_hw.items() if k != "plots"},
                       "localization": loc_rows,
                       "estimator_study": west, "reality_gap": reality_gap_rows(wcases, cases)}


def _write_outputs(job: _Job, base: Config, found: _Findings) -> Path:
    """report.md (with the ideal plant's judged-ratios figure) and metrics.json; returns the report's path."""
    from .plots import plot_judged_ratios
    from .report import setup_notes, write_report

    out = job.out
    if "ideal" in found.judged:
        found.figures["judged"] = [plot_judged_ratios(found.judged["ideal"], out / "judged_ratios.png")]
    notes = setup_notes(base.replace({"plant": {"model": "ideal"}}), job.quick) if found.cases else []
    path = write_report(found.cases, found.figures, out, estimator_study=found.estimator_study, notes=notes,
                        studies=found.design, faithful=found.faithful, judged=found.judged.get("ideal"))
    doc: dict[str, Any] = {}
    if found.world_doc is not None:
        # The faithful world first: its true-pose errors are the result (the ideal plant is the law's own model).
        doc["reality_gap"] = found.world_doc.pop("reality_gap")
        doc["faithful_world"] = found.world_doc
    doc["judged"] = {w: [col.as_dict() for col in cols] for w, cols in found.judged.items()}
    doc.update({"cases": found.cases, "estimator_study": found.estimator_study})
    (out / "metrics.json").write_text(json.dumps(doc, indent=2) + "\n")
    return path
