"""The reproduction report: renders the runs' metrics, the figures and the evaluated claims as Markdown.

What the report checks is declared in :mod:`mwomr.tools.runs.claims` (the paper's claims and their pure
evaluation); this module only writes what it is given and what ``claims`` computes into ``report.md``:
the runs, a metrics table per case, the claims against the paper (dead-reckoned and true pose), the seed study,
the estimator study, the design studies and the summary of what holds.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Iterable, Mapping, Sequence

import numpy as np

from .claims import (BOOTSTRAP_RESAMPLES, BOOTSTRAP_SEED, CONFIDENCE, JUDGED_VERDICTS, MAGNITUDE_FACTOR,
                     MIN_RELATIVE_DIFFERENCE, SATURATED_MOOT, START_FRACTION, VERDICTS, WINDOWS, CaseMetrics,
                     Judgement, PaperClaim, design_explanation, evaluate_claims, judge_case, num_text, ratio_text,
                     reality_gap_rows, verdict_explanations)
from .plots import controller_label, scenario_title

if TYPE_CHECKING:  # pragma: no cover
    from ...firmware.config import Config


@dataclass(frozen=True)
class DesignStudy:
    """Runs that differ in one design choice, for a section of their own at the end of the report.

    Attributes
    ----------
    title : str
        The section's heading.
    intro : str
        What was run and why, in a sentence or two.
    runs : Mapping[str, Mapping[str, Any]]
        ``{variant: metrics}`` of :func:`mwomr.tools.runs.metrics.compute_metrics`, the default first.
    varies : str, optional
        What the study varies, in a word or two ("the saturation"), for the sentence of why.
    rationale : str, optional
        Why the default was chosen, as a clause: said when another variant beats it
        (:func:`mwomr.tools.runs.claims.design_explanation`).
    """

    title: str
    intro: str
    runs: Mapping[str, Mapping[str, Any]]
    varies: str = ""
    rationale: str = ""


# --- tables -------------------------------------------------------------------------------------------

# (label, unit, path into the metrics, scale from SI to the unit)
_DEG = 180.0 / math.pi
_ERROR_ROWS: tuple[tuple[str, str, tuple[str, ...], float], ...] = (
    ("peak X error", "mm", ("peak", "x_m"), 1e3),
    ("peak Y error", "mm", ("peak", "y_m"), 1e3),
    ("peak orientation error", "deg", ("peak", "psi_rad"), _DEG),
    ("steady-state RMS X", "mm", ("steady_state_rms", "x_m"), 1e3),
    ("steady-state RMS Y", "mm", ("steady_state_rms", "y_m"), 1e3),
    ("steady-state RMS orientation", "deg", ("steady_state_rms", "psi_rad"), _DEG),
    ("steady-state mean X (lag)", "mm", ("steady_state_mean", "x_m"), 1e3),
    ("steady-state mean Y", "mm", ("steady_state_mean", "y_m"), 1e3),
    ("steady-state mean orientation", "deg", ("steady_state_mean", "psi_rad"), _DEG),
    ("steady-state position RMS", "mm", ("steady_state_position_rms_m",), 1e3),
)
# The true pose first (where the HAL sees the plant), the firmware's dead-reckoned errors beside them, then the
# rest: what does not depend on which pose the errors are measured from, and what only the plant knows.
_ROWS: tuple[tuple[str, str, tuple[str, ...], float], ...] = (
    *((f"true {label}", unit, ("truth", *path), k) for label, unit, path, k in _ERROR_ROWS),
    *((f"dead-reckoned {label}", unit, path, k) for label, unit, path, k in _ERROR_ROWS),
    ("control total variation", "1/s", ("control_tv_per_s",), 1.0),
    ("saturated cycles", "%", ("saturated_fraction",), 100.0),
    ("dead-reckoning drift at the end", "mm", ("truth", "dead_reckoning_drift_m"), 1e3),
    ("wheel-speed estimate RMS error", "rad/s", ("truth", "wheel_speed_rms_error_rad_s"), 1.0),
    ("mean |slip| (wheel surface - ground)", "mm/s", ("plant", "slip_mps", "mean_abs"), 1e3),
    ("p95 |slip|", "mm/s", ("plant", "slip_mps", "p95_abs"), 1e3),
    ("median slip ratio", "%", ("plant", "slip_ratio", "median"), 100.0),
    ("mean |wheel torque|", "N*m", ("plant", "wheel_torque_Nm", "mean_abs"), 1.0),
    ("max |wheel torque|", "N*m", ("plant", "wheel_torque_Nm", "max_abs"), 1.0),
    ("mean |motor current|", "A", ("plant", "motor_current_A", "mean_abs"), 1.0),
    ("max |motor current|", "A", ("plant", "motor_current_A", "max_abs"), 1.0),
)
_RUN_ROWS: tuple[tuple[str, str], ...] = (
    ("cycles", "cycles"),
    ("overruns", "overruns"),
    ("telemetry rows", "telemetry_rows"),
    ("telemetry dropped", "telemetry_dropped"),
    ("final state", "final_state"),
)


def _lookup(m: Mapping[str, Any], path: Sequence[str]) -> Any:
    v: Any = m
    for p in path:
        if not isinstance(v, Mapping):
            return None
        v = v.get(p)
    return v


def _ordered_controllers(names: Sequence[str]) -> list[str]:
    """NTSM and CSM first (the paper's pair), then the rest in the order they were given."""
    first = [c for c in ("ntsm", "csm") if c in names]
    return first + [c for c in names if c not in first]


def _cell(v: Any, scale: float = 1.0) -> str:
    if v is None:
        return "n/a"
    if isinstance(v, (int, np.integer)) and not isinstance(v, bool) and scale == 1.0:
        return str(int(v))  # counts and seeds
    if isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool):
        return num_text(float(v) * scale)
    return str(v)


def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    def esc(s: str) -> str:
        return str(s).replace("|", "\\|").replace("\n", " ")

    lines = ["| " + " | ".join(esc(h) for h in header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(esc(c) for c in r) + " |" for r in rows]
    return lines


def _link(path: Path, out_dir: Path) -> str:
    return Path(os.path.relpath(Path(path).resolve(), out_dir.resolve())).as_posix()


def _figure_lines(paths: Sequence[Path], out_dir: Path) -> list[str]:
    lines: list[str] = []
    for p in paths:
        lines += [f"![{Path(p).stem}]({_link(p, out_dir)})", ""]
    return lines


def _metrics_table(case: CaseMetrics) -> list[str]:
    ctrls = _ordered_controllers(list(case))
    pair = "ntsm" in case and "csm" in case
    header = ["metric", "unit"] + [controller_label(c) for c in ctrls] + (["NTSM/CSM"] if pair else [])
    has_truth = any(m.get("truth") for m in case.values())
    has_plant = any((m.get("plant") or {}).get("available") for m in case.values())
    rows = []
    for label, unit, path, scale in _ROWS:
        if (path[0] == "truth" and not has_truth) or (path[0] == "plant" and not has_plant):
            continue
        # A run that safe-stopped has no tracking errors to show (its final state says why and when).
        error = label.startswith(("true ", "dead-reckoned "))
        vals = [None if error and case[c].get("final_state") == "FAULT" else _lookup(case[c], path) for c in ctrls]
        row = [label, unit] + ["-" if v is None and error and case[c].get("final_state") == "FAULT"
                               else _cell(v, scale) for c, v in zip(ctrls, vals)]
        if pair:
            n, c = vals[ctrls.index("ntsm")], vals[ctrls.index("csm")]
            row.append(ratio_text(float(n), float(c)) if n is not None and c is not None else "n/a")
        rows.append(row)
    for label, key in _RUN_ROWS:
        cells = [final_state_text(case[c]) if key == "final_state" else _cell(case[c].get(key)) for c in ctrls]
        rows.append([label, ""] + cells + ([""] if pair else []))
    return _table(header, rows)


def _claims_table(est: list[tuple[PaperClaim, str, str]], tru: list[tuple[PaperClaim, str, str]] | None) -> list[str]:
    """The claims with the true-pose verdict first (where the plant's pose is known), the dead-reckoned one (what
    the paper measured) beside it."""
    header = ["figure", "claim", "paper"]
    if tru is not None:
        header += ["simulated (true pose)", "verdict (true pose)"]
    header += ["simulated (dead-reckoned, as the paper measured)", "verdict (dead-reckoned)"]
    rows = []
    truth_by_key = {c.key: (t, v) for c, t, v in tru} if tru is not None else {}
    for claim, text, verdict in est:
        row = [claim.figure, f"{claim.description} [{claim.metric}]", claim.paper]
        if tru is not None:
            t, v = truth_by_key.get(claim.key, ("", "not evaluated"))
            row += [t, f"**{v}**"]
        row += [text, f"**{verdict}**"]
        rows.append(row)
    return _table(header, rows)


def _seed_lines(seed_study: Mapping[str, Mapping[str, Sequence[float]]]) -> tuple[list[str], list[str]]:
    """The seed-study table and its summary items."""
    ctrls = _ordered_controllers(list(dict.fromkeys(c for per in seed_study.values() for c in per)))
    header = ["case", "seeds", "NTSM < CSM"] + [f"{controller_label(c)} p50 / max [mm]" for c in ctrls]
    rows, summary = [], []
    for scenario, per in seed_study.items():
        n_seeds = max((len(v) for v in per.values()), default=0)
        if "ntsm" in per and "csm" in per:
            n = np.asarray(per["ntsm"], dtype=float)
            c = np.asarray(per["csm"], dtype=float)
            k = min(n.size, c.size)
            # Seeds are paired by position: entry i of every list is the same seed.
            wins = int(np.count_nonzero(n[:k] < c[:k]))
            count = f"{wins} of {k}"
            summary.append(f"{scenario_title(scenario)}, seed study: NTSM's steady-state position error is "
                           f"smaller than CSM's in {wins} of {k} seeds.")
        else:
            count = "n/a"
        cells = []
        for ctrl in ctrls:
            v = np.asarray(per.get(ctrl, ()), dtype=float)
            v = v[np.isfinite(v)]
            cells.append(f"{num_text(float(np.median(v)) * 1e3)} / {num_text(float(np.max(v)) * 1e3)}"
                         if v.size else "n/a")
        rows.append([scenario_title(scenario), str(n_seeds), count] + cells)
    return _table(header, rows), summary


def _estimator_lines(study: Mapping[str, Mapping[str, Any]]) -> list[str]:
    header = ["method", "wheel-speed RMS error [rad/s]", "steady-state position RMS [mm]",
              "true steady-state position RMS [mm]", "dead-reckoning drift [mm]", "control TV [1/s]",
              "saturated [%]"]
    rows = []
    for method, m in study.items():
        rows.append([
            method,
            _cell(_lookup(m, ("truth", "wheel_speed_rms_error_rad_s"))),
            _cell(m.get("steady_state_position_rms_m"), 1e3),
            _cell(_lookup(m, ("truth", "steady_state_position_rms_m")), 1e3),
            _cell(_lookup(m, ("truth", "dead_reckoning_drift_m")), 1e3),
            _cell(m.get("control_tv_per_s")),
            _cell(m.get("saturated_fraction"), 100.0),
        ])
    first = next(iter(study.values()), {})
    lines = []
    if first:
        lines += [f"Runs: {scenario_title(str(first.get('scenario', '?')))}, controller "
                  f"{controller_label(str(first.get('controller', '?')))}, seed {first.get('seed', '?')}; "
                  "only the wheel-speed estimator differs.", ""]
    return lines + _table(header, rows)


def _fmt_mm(v: float | None) -> str:
    return "n/a" if v is None else f"{1e3 * v:.3f}"


def _fmt_deg(v: float | None) -> str:
    return "n/a" if v is None else f"{math.degrees(v):.3f}"


def _why_lines(case: CaseMetrics, results: Sequence[tuple[PaperClaim, str, str]],
               dead_reckoned: Sequence[tuple[PaperClaim, str, str]] | None = None) -> list[str]:
    why = verdict_explanations(case, results, dead_reckoned)
    return (["### Why the verdicts are what they are", ""] + [f"- {w}" for w in why] + [""]) if why else []


def final_state_text(m: Mapping[str, Any]) -> str:
    """A run's final state; a FAULT with its reason and the time it latched, as the run summary gives them."""
    state = str(m.get("final_state", "n/a"))
    if state != "FAULT":
        return state
    t = m.get("fault_t_s")
    when = f" at t = {float(t):.3f} s" if t is not None else ""
    return f"FAULT ({m.get('fault_reason') or 'reason not recorded'}{when})"


def _study_lines(study: DesignStudy, seed_span_m: tuple[float, float] | None = None) -> list[str]:
    lines = [f"## {study.title}", "", study.intro, "",
             "| variant | true steady-state position RMS [mm] | true peak heading error [deg] | dead-reckoned "
             "steady-state position RMS [mm] | dead-reckoned peak heading error [deg] | control TV [1/s] |"
             " saturated [%] | final state |",
             "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for name, m in study.runs.items():
        if m.get("final_state") == "FAULT":
            # A safe stop's errors are those of a truncated run: a figure beside "FAULT" would read as a result.
            lines.append(f"| {name} | - | - | - | - | - | - | {final_state_text(m)} |")
            continue
        tr = m.get("truth") or {}
        lines.append(
            f"| {name} | {_fmt_mm(tr.get('steady_state_position_rms_m'))} |"
            f" {_fmt_deg((tr.get('peak') or {}).get('psi_rad'))} | {_fmt_mm(m.get('steady_state_position_rms_m'))} |"
            f" {_fmt_deg(m['peak']['psi_rad'])} | {m['control_tv_per_s']:.1f} | {100 * m['saturated_fraction']:.1f} |"
            f" {m['final_state']} |"
        )
    lines.append("")
    why = design_explanation(study.varies or study.title, study.runs, study.rationale, seed_span_m) \
        if study.rationale else None
    return lines + ([why, ""] if why else [])


def _holds_lines(est_all: list[tuple[PaperClaim, str, str]],
                 tru_all: list[tuple[PaperClaim, str, str]] | None) -> list[str]:
    """One item per claim, grouped by verdict: the true-pose verdict first where there is one, the dead-reckoned
    verdict (what the paper measured) beside it. The figures behind each verdict stand once, in the claims
    tables; this list does not repeat them."""
    if not est_all:
        return ["- No case of the paper was run, so no claim was evaluated."]
    est_by_key = {c.key: (t, v) for c, t, v in est_all}
    primary = tru_all if tru_all is not None else est_all
    lines = []
    for verdict in VERDICTS:
        for claim, _text, v in primary:
            if v != verdict:
                continue
            if tru_all is not None:
                dv = est_by_key.get(claim.key, ("", "not evaluated"))[1]
                lines.append(f"- **{v}** (true pose; dead-reckoned: **{dv}**): {scenario_title(claim.case)}, "
                             f"{claim.figure}: {claim.description}.")
            else:
                lines.append(f"- **{v}**: {scenario_title(claim.case)}, {claim.figure}: {claim.description}.")
    return lines


# --- the paired judgement ------------------------------------------------------------------------------


@dataclass(frozen=True)
class JudgedColumn:
    """One gain column of the paired judgement: NTSM and CSM on the same seeds, windowed metrics per run.

    Attributes
    ----------
    label : str
        "the paper's gains", "commissioned gains".
    runs : Mapping
        ``{case: {seed: {law: windowed metrics}}}`` (:func:`mwomr.tools.runs.metrics.windowed_metrics`).
    seeds : int
        Seeds asked for (a faulted or missing run leaves its seed out of a claim's pairs).
    """

    label: str
    runs: Mapping[str, Mapping[int, Mapping[str, Mapping[str, Any]]]]
    seeds: int

    def pose(self) -> str:
        """"true" where every run knows the true pose, else "dead_reckoned"."""
        blocks = [((wm.get("poses") or {}).get("true")) for per in self.runs.values() for laws in per.values()
                  for wm in laws.values()]
        return "true" if blocks and all(b for b in blocks) else "dead_reckoned"

    def judgements(self, case: str, pose: str | None = None) -> list[Judgement]:
        """The case's claims judged on this column (:func:`mwomr.tools.runs.claims.judge_case`)."""
        return judge_case(case, self.runs.get(case, {}), pose or self.pose())

    def as_dict(self) -> dict[str, Any]:
        """The column as plain data for ``metrics.json``: every judgement on both poses, and the runs."""
        def one(j: Judgement) -> dict[str, Any]:
            return {"claim": j.claim.key, "pose": j.pose, "seeds": j.seeds, "ratios": list(j.ratios),
                    "median": j.median, "ci95": [j.low, j.high], "share_holding": j.share_holding,
                    "verdict": j.verdict, "ntsm_median": j.ntsm_median, "csm_median": j.csm_median,
                    "confounders": dict(j.confounders), "note": j.note}

        poses = ("true", "dead_reckoned") if self.pose() == "true" else ("dead_reckoned",)
        return {"label": self.label, "seeds": self.seeds,
                "bootstrap": {"resamples": BOOTSTRAP_RESAMPLES, "seed": BOOTSTRAP_SEED, "confidence": CONFIDENCE},
                "judgements": [one(j) for case in self.runs for pose in poses for j in self.judgements(case, pose)],
                "runs": {case: {str(seed): dict(laws) for seed, laws in per.items()}
                         for case, per in self.runs.items()}}


_UNIT_SCALE = {"mm": 1e3, "deg": _DEG, "1/s": 1.0, "": 1.0}
_RATE_UNIT = {"mm": "mm/s", "deg": "deg/s"}


def _judged_cell(j: Judgement, dr: Judgement | None) -> str:
    if j.median is None or j.low is None or j.high is None:
        return f"**{j.verdict}** ({j.note})"
    u = j.claim.statistic.unit
    k = _UNIT_SCALE.get(u, 1.0)
    share = round((j.share_holding or 0.0) * j.seeds)
    text = (f"{num_text(j.median)} [{num_text(j.low)}, {num_text(j.high)}], {share}/{j.seeds} seeds, "
            f"**{j.verdict}**<br>NTSM {num_text((j.ntsm_median or 0.0) * k)} vs CSM "
            f"{num_text((j.csm_median or 0.0) * k)} {u}")
    if dr is not None and dr.median is not None and dr.low is not None and dr.high is not None \
            and j.claim.statistic.kind != "control":
        text += (f"<br>dead-reckoned: {num_text(dr.median)} [{num_text(dr.low)}, {num_text(dr.high)}], "
                 f"{dr.verdict}")
    return text


def _confounder_cell(j: Judgement) -> str:
    c = j.confounders
    parts = []
    sn, sc = c.get("ntsm_saturated"), c.get("csm_saturated")
    if sn is not None and sc is not None:
        parts.append(f"saturated {100 * sn:.0f} / {100 * sc:.0f} %")
    rn, rc = c.get("ntsm_drift_rate_per_s"), c.get("csm_drift_rate_per_s")
    u = j.claim.statistic.unit
    if rn is not None and rc is not None and u in _RATE_UNIT:
        k = _UNIT_SCALE[u]
        parts.append(f"drift {num_text(rn * k)} / {num_text(rc * k)} {_RATE_UNIT[u]}")
    en, ec = c.get("ntsm_peak_at_window_end"), c.get("csm_peak_at_window_end")
    if en is not None and ec is not None:
        parts.append(f"peak at the window's end on {en} / {ec} seeds")
    return "; ".join(parts) or "-"


def _window_text(claim_case: str, window: str, runs: Mapping[int, Mapping[str, Mapping[str, Any]]]) -> str:
    key = "startup_s" if window == "start-up" else "steady_s"
    for laws in runs.values():
        for wm in laws.values():
            a, b = wm.get(key, (None, None))
            if a is not None:
                return f"{window} {num_text(float(a))}-{num_text(float(b))} s"
    w = WINDOWS[claim_case][window]
    return f"{window} {num_text(w.t_from_s)}-{num_text(w.t_to_s)} s"


def judged_lines(case: str, columns: Sequence[JudgedColumn]) -> list[str]:
    """The verdict table of one case: a row per claim, a cell per gain column (median NTSM/CSM ratio with its
    interval, the share of seeds where it holds, the verdict; the dead-reckoned figures beneath) and the
    confounders of each column beside it."""
    if not columns:
        return []
    per_col = [(col, col.judgements(case), col.judgements(case, "dead_reckoned") if col.pose() == "true" else None)
               for col in columns]
    if not per_col[0][1]:
        return []
    pose = "true pose" if per_col[0][0].pose() == "true" else "dead-reckoned pose"
    header = ["figure", "claim (holds if NTSM/CSM)", "paper", "window"]
    for col, _j, _d in per_col:
        header += [f"{col.label}: median NTSM/CSM [95 % CI], seeds holding, verdict ({pose})",
                   f"{col.label}: confounders (NTSM / CSM)"]
    rows = []
    for i, j0 in enumerate(per_col[0][1]):
        cl = j0.claim
        row = [cl.figure, f"{cl.description} ({'< 1' if cl.holds_if == 'below' else '> 1'})", cl.paper,
               _window_text(case, cl.window, per_col[0][0].runs.get(case, {}))]
        for _col, js, drs in per_col:
            row += [_judged_cell(js[i], drs[i] if drs else None), _confounder_cell(js[i])]
        rows.append(row)
    return _table(header, rows)


def judged_caveats(case: str, columns: Sequence[JudgedColumn]) -> list[str]:
    """Sentences on what, beside the laws, the case's verdicts measure: a start-up peak found at its window's end
    (a ramp, not a transient), a steady error whose drift is a large part of it, both laws saturated, and
    intervals that the seeds cannot move off 1. Computed from the judgements, like the verdicts."""
    out: list[str] = []
    for col in columns:
        saturated: list[str] = []
        undecided: list[str] = []
        negligible: list[str] = []
        drifted: list[str] = []
        builtup = False
        for j in col.judgements(case):
            c, cl, u = j.confounders, j.claim, j.claim.statistic.unit
            k = _UNIT_SCALE.get(u, 1.0)
            tag = f"{cl.figure}, {cl.description} ({col.label}, **{j.verdict}**)"
            if cl.statistic.kind == "startup_peak":
                ends = [c.get("ntsm_peak_at_window_end") or 0, c.get("csm_peak_at_window_end") or 0]
                if max(ends) * 2 >= max(1, j.seeds):
                    out.append(f"{tag}: the peak falls at the start-up window's end on {ends[0]} (NTSM) and "
                               f"{ends[1]} (CSM) of {j.seeds} seeds: there the error still grows, so the figure "
                               "is the start of a ramp more than a transient of the law.")
            if cl.statistic.kind == "steady" and u in _RATE_UNIT:
                rates = [c.get("ntsm_drift_rate_per_s"), c.get("csm_drift_rate_per_s")]
                wm0 = next(iter(next(iter(col.runs.get(case, {}).values()), {}).values()), {})
                a, b = wm0.get("steady_s", (0.0, 0.0))
                span = float(b) - float(a)
                stat = [x for x in (j.ntsm_median, j.csm_median) if x]
                if rates[0] is not None and rates[1] is not None and stat and span > 0:
                    rate = max(abs(float(rates[0])), abs(float(rates[1])))
                    grown = rate * span
                    if grown >= 0.5 * min(stat):
                        before = rate * float(a)
                        drifted.append(
                            f"{cl.figure} {cl.key}: the error drifts {num_text(float(rates[0]) * k)} (NTSM) and "
                            f"{num_text(float(rates[1]) * k)} (CSM) {_RATE_UNIT[u]}, up to {num_text(grown * k)} "
                            f"{u} over the {num_text(span)} s window and about {num_text(before * k)} {u} before it "
                            f"opens at {num_text(float(a))} s, against a median {num_text(min(stat) * k)} {u} "
                            "judged")
                        builtup = builtup or before >= 0.5 * min(stat)
            sn, sc = c.get("ntsm_saturated"), c.get("csm_saturated")
            if sn is not None and sc is not None and min(sn, sc) >= SATURATED_MOOT:
                saturated.append(f"{cl.figure} {cl.key} ({100 * sn:.0f} / {100 * sc:.0f} %)")
            if j.verdict == "undecided":
                undecided.append(f"{cl.key} [{num_text(j.low or 0.0)}, {num_text(j.high or 0.0)}]")
            elif j.verdict != "not evaluated" and j.low is not None and j.high is not None and \
                    1.0 - MIN_RELATIVE_DIFFERENCE < j.low and j.high < 1.0 + MIN_RELATIVE_DIFFERENCE:
                negligible.append(f"{cl.key} [{num_text(j.low)}, {num_text(j.high)}]")
        if drifted:
            text = (f"{col.label}, drift: {'; '.join(drifted)}. The verdicts use the error with the window's ramp "
                    "removed (its level at the window's start kept): a ramp shared by both laws is the dead "
                    "reckoning's drift, not the law's, and would make the figure the run's length.")
            if builtup:
                text += (" The drift built up before the window is most of the judged level, so the true-pose "
                         "figure still measures the dead reckoning more than the law; the dead-reckoned ratio "
                         "beneath it is the law's own tracking.")
            out.append(text)
        if saturated:
            out.append(f"{col.label}: both laws were at the drive's limit on most of the window's cycles for "
                       f"{', '.join(saturated)} (NTSM / CSM): those comparisons are between two saturated drives "
                       "more than between two laws; a saturated duty is the limit whatever the law asks.")
        if undecided:
            out.append(f"{col.label}: the interval contains 1 for {', '.join(undecided)}; on {col.seeds} seeds "
                       "the two laws are not told apart on those figures.")
        if negligible:
            out.append(f"{col.label}: {', '.join(negligible)}: the seeds resolve the difference, but it is under "
                       f"{MIN_RELATIVE_DIFFERENCE:.0%} either way; the verdict says which law is smaller, not that "
                       "the difference is the paper's (its ratios are in the paper column).")
    return out


def _judged_section(title: str, columns: Sequence[JudgedColumn], out_dir: Path,
                    figures: Sequence[Path] = ()) -> list[str]:
    if not columns:
        return []
    n = columns[0].seeds
    lines = [f"## {title}", "",
             f"Each claim is judged on {n} seeds, NTSM and CSM on the same seed (a paired comparison): per seed the "
             "ratio of NTSM's figure to CSM's, their median with a percentile-bootstrap "
             f"{CONFIDENCE:.0%} interval ({BOOTSTRAP_RESAMPLES} resamples, seed {BOOTSTRAP_SEED}) and the seeds "
             "where it lies on the claimed side of 1. The verdict follows from the interval: **holds** when it "
             "lies wholly on the claimed side, **does not hold** when wholly on the other, **undecided** when it "
             "contains 1. Peaks are taken in the declared start-up window, steady errors in the steady window as "
             "the RMS with the window's linear drift removed (its level at the window's start kept); the drift "
             "rate and the saturated share are shown beside each verdict.", ""]
    for case in CASES_ORDER:
        if not any(case in col.runs for col in columns):
            continue
        lines += [f"### {scenario_title(case)}", ""] + judged_lines(case, columns) + [""]
        why = judged_caveats(case, columns)
        if why:
            lines += ["Why the verdicts are what they are:", ""] + [f"- {w}" for w in why] + [""]
    lines += _figure_lines(figures, out_dir)
    return lines


CASES_ORDER = ("lateral", "circle")


def _judged_holds(columns: Sequence[JudgedColumn]) -> list[str]:
    lines = []
    for col in columns:
        js = [j for case in CASES_ORDER if case in col.runs for j in col.judgements(case)]
        for verdict in JUDGED_VERDICTS:
            keys = [f"{scenario_title(j.claim.case).split(':')[0]} {j.claim.figure} ({j.claim.key})"
                    for j in js if j.verdict == verdict]
            if keys:
                lines.append(f"- {col.label}, **{verdict}**: {', '.join(keys)}.")
    return lines


@dataclass(frozen=True)
class FaithfulWorld:
    """The paper's cases and the design studies run again on the faithful world (``plant.model = "mujoco"``).

    Attributes
    ----------
    cases : Mapping
        ``{scenario: {controller: metrics}}`` on the world, seed 0.
    identified : Mapping
        :meth:`mwomr.tools.runs.identify.IdentifyResult.to_dict` of ``mwomr identify`` on the world: the firmware
        ran these J0, b0 and d_bar.
    paper_params : Mapping[str, float]
        The paper's J0, b0 and d_bar (Section 3.2; the firmware's defaults), keyed like ``identified``.
    notes : Sequence[str]
        What was run, in sentences.
    figures : Mapping[str, Sequence[Path]]
        As :func:`write_report`'s, for the world ("reality_gap" first).
    studies : Sequence[DesignStudy]
        The saturation and compensation studies on the world.
    estimator_study : Mapping, optional
        ``{method: metrics}`` on the world.
    seed_study : Mapping, optional
        ``{scenario: {controller: [headline dict per seed]}}`` (:func:`mwomr.tools.runs.world_runs.headline`).
    """

    cases: Mapping[str, CaseMetrics]
    identified: Mapping[str, Any]
    paper_params: Mapping[str, float]
    notes: Sequence[str] = ()
    figures: Mapping[str, Sequence[Path]] = field(default_factory=dict)
    studies: Sequence[DesignStudy] = ()
    estimator_study: Mapping[str, Mapping[str, Any]] | None = None
    seed_study: Mapping[str, Mapping[str, Sequence[Mapping[str, Any]]]] | None = None
    judged: Sequence["JudgedColumn"] | None = None
    commissioned_cases: Mapping[str, CaseMetrics] | None = None
    #: The paper's hardware preset run beside the paper (:func:`mwomr.tools.runs.paper_hardware.run_figures`), with
    #: ``plots`` (the committed study's figure per effect) and ``study`` (its command, date and load), or None.
    paper_hardware: Mapping[str, Any] | None = None
    #: The localisation section's rows (:func:`mwomr.tools.runs.reproduce.localization_rows`), empty: no section.
    localization: Sequence[Mapping[str, Any]] = ()


def _gap_cell(v: float | None) -> str:
    return "-" if v is None else num_text(v)


def _reality_gap_lines(fw: FaithfulWorld, ideal_cases: Mapping[str, CaseMetrics] | None,
                       out_dir: Path) -> list[str]:
    rows = reality_gap_rows(fw.cases, ideal_cases or None)
    ideal = any(r["ideal"] is not None for r in rows)
    header = ["case", "figure", "controller", "paper (hardware)", "faithful world, true pose",
              "faithful world, dead-reckoned"] + (["ideal plant, true pose"] if ideal else [])
    body = []
    for r in rows:
        body.append([scenario_title(r["case"]), f"{r['figure']} [{r['unit']}]", controller_label(r["law"]),
                     _gap_cell(r["paper"]), _gap_cell(r["true"]), _gap_cell(r["dr"])]
                    + ([_gap_cell(r["ideal"])] if ideal else []))
    lines = ["## The reality gap", "",
             "The paper's hardware figures beside the same figures on the faithful world (a rigid body on Mecanum "
             "rollers in MuJoCo, DC motors through gearboxes; the firmware's J0, b0 and d_bar identified on it by "
             "`mwomr identify`; the gains are the paper's) and on the ideal plant. The paper measured by dead "
             "reckoning; the true pose is what the robot did. Magnitudes; seed 0. Nothing in the world was tuned "
             "towards the paper's numbers.", ""]
    lines += _table(header, body) + [""]
    lines += _drift_lines(fw)
    lines += _figure_lines(fw.figures.get("reality_gap", ()), out_dir)
    lines += _paper_hardware_lines(fw.paper_hardware, out_dir)
    lines += ["Details, the identified parameters and the claims judged on the world: "
              "[In the faithful world](#in-the-faithful-world).", ""]
    return lines


def _paper_hardware_lines(ph: Mapping[str, Any] | None, out_dir: Path) -> list[str]:
    """The preset ``configs/paper_hardware.toml`` run here beside the paper, and the committed study's figures."""
    if not ph:
        return []
    from .paper_hardware import markdown_table, summary_line

    st = ph.get("study") or {}
    lines = ["### The reality gap attributed: the paper's hardware preset", "",
             "Which hardware effects bring the world's dead-reckoned figures (the paper's way of measuring) to the "
             "paper's: the loop period, the encoder resolution, an actuator delay, a current-mode driver, the PWM "
             "resolution, a dead band and stiction, each alone and then combined. The study is too slow for this "
             f"job; its committed evidence is `{st.get('path', 'docs/reality-gap.md')}`, made by "
             f"`{st.get('command', '?')}` on {st.get('date', '?')} (load {st.get('load', '?')}). Its best match is "
             f"the preset `configs/paper_hardware.toml` ({st.get('setting', '?')}), run here, seed 0, with the "
             f"paper's gains ({ph.get('wall_s', 0.0):.0f} s for its four runs):", ""]
    lines += markdown_table(ph["figures"]) + ["", summary_line(ph["figures"]) + ".", ""]
    if st.get("why"):
        lines += [str(st["why"]), ""]
    if ph.get("plots"):
        lines += ["Each effect alone, from the committed study (dashed: the paper's value):", ""]
        lines += _figure_lines(ph["plots"], out_dir)
    return lines


def _drift_lines(fw: FaithfulWorld) -> list[str]:
    """Why the world's true errors are what they are, in numbers from its runs: the firmware tracks its own
    dead-reckoned pose closely while the dead reckoning drifts from the true pose."""
    runs = [m for case in fw.cases.values() for m in case.values()]
    dr = _present(m.get("steady_state_position_rms_m") for m in runs)
    drift = _present((m.get("truth") or {}).get("dead_reckoning_drift_m") for m in runs)
    if not dr or not drift:
        return []
    slip = _present(((m.get("plant") or {}).get("slip_mps") or {}).get("mean_abs") for m in runs)
    text = (f"In the world the firmware follows its own dead-reckoned pose to within {num_text(1e3 * max(dr))} mm "
            f"(the largest dead-reckoned steady-state position RMS of the {len(runs)} runs), while its dead "
            f"reckoning has drifted {num_text(1e3 * min(drift))}-{num_text(1e3 * max(drift))} mm from the true "
            "position by the end of a run: the true errors are mostly the dead reckoning's, which the paper's own "
            "conclusion names (wheel slip). The sideways travel of a Mecanum wheel is also about 1 % shorter than "
            "eq. 5 says (a few discrete rollers, their count under 'What was run'; host_sim/physics/model.py), and "
            "a turn moves every wheel's contact partly sideways (a of a + b): eq. 5's heading runs ahead of the "
            "true one by a similar fraction (about 0.6 % of the turn predicted), so the true heading error grows "
            "steadily through Case 2.")
    if slip:
        text += f" Mean |slip| at the rollers: {num_text(1e3 * min(slip))}-{num_text(1e3 * max(slip))} mm/s."
    return [text, ""]


def _present(values: Iterable[float | None]) -> list[float]:
    """The figures that are there (a run without ground truth or plant statistics leaves None)."""
    return [v for v in values if v is not None]


def _params_lines(fw: FaithfulWorld) -> list[str]:
    idf = fw.identified
    pp = fw.paper_params
    rows = [
        ["J0", "V*s^2/rad", _cell(pp.get("J0_Vs2_per_rad")), _cell(idf.get("J0_Vs2_per_rad")),
         ", ".join(num_text(x) for x in idf.get("J0_per_wheel", []))],
        ["b0", "V*s/rad", _cell(pp.get("b0_Vs_per_rad")), _cell(idf.get("b0_Vs_per_rad")),
         ", ".join(num_text(x) for x in idf.get("b0_per_wheel", []))],
        ["d_bar", "V", _cell(pp.get("d_bar_V")), _cell(idf.get("d_bar_V")),
         "largest filtered residual (a lower bound of sup d)"],
    ]
    lines = _table(["parameter", "unit", "paper (Sec. 3.2, read in volts)", "identified on the world (used)",
                    "per wheel / note"], rows)
    where = "lifted" if idf.get("lifted") else "on the floor"
    lines += ["", f"Identification: `mwomr identify --plant mujoco`, {where}, duty {_cell(idf.get('duty'))} x "
              f"{_cell(idf.get('supply_V'))} V, {idf.get('periods')} periods; fit R^2 = "
              f"{num_text(float(idf.get('r_squared', float('nan'))))}, residual RMS "
              f"{_cell(idf.get('residual_rms_V'))} V, condition {_cell(idf.get('condition'))}. "
              "The paper's values describe its own robot, whose drive it does not name; the world's motor's "
              "back-EMF at the wheel alone (N k_e, under 'What was run') is most of b0.", ""]
    return lines


def _world_seed_lines(study: Mapping[str, Mapping[str, Sequence[Mapping[str, Any]]]]) -> list[str]:
    figs = {"lateral": (("true_ss_rms_x_mm", "true steady-state RMS X [mm]"),),
            "circle": (("true_peak_psi_deg", "true peak heading [deg]"),
                       ("true_ss_rms_psi_deg", "true steady-state RMS heading [deg]"))}
    rows = []
    for scenario, per in study.items():
        ctrls = _ordered_controllers(list(per))
        for key, label in figs.get(scenario, ()):
            cells = []
            for c in ctrls:
                v = np.abs(np.asarray([h.get(key) for h in per[c] if h.get(key) is not None], dtype=float))
                cells.append(f"{num_text(float(np.median(v)))} ({num_text(float(v.min()))}-"
                             f"{num_text(float(v.max()))})" if v.size else "n/a")
            wins = "n/a"
            if "ntsm" in per and "csm" in per:
                a = [abs(h[key]) for h in per["ntsm"] if h.get(key) is not None]
                b = [abs(h[key]) for h in per["csm"] if h.get(key) is not None]
                k = min(len(a), len(b))
                wins = f"{sum(x < (1 - MIN_RELATIVE_DIFFERENCE) * y for x, y in zip(a[:k], b[:k]))} of {k}"
            rows.append([scenario_title(scenario), label, wins] + cells)
        header_ctrls = ctrls
    if not rows:
        return []
    return _table(["case", "figure", "NTSM clearly smaller than CSM"] +
                  [f"{controller_label(c)} median (min-max)" for c in header_ctrls], rows)


def _faithful_lines(fw: FaithfulWorld, out_dir: Path) -> list[str]:
    est_all = evaluate_claims(fw.cases, "estimate")
    tru_all = evaluate_claims(fw.cases, "truth")
    lines = ["# In the faithful world", "",
             "The same two cases, the same firmware and gains, on `plant.model = \"mujoco\"` (host_sim/physics/: "
             "a rigid chassis on four Mecanum wheels with passive rollers, driven by DC motors through an "
             "H-bridge with dead time, a current limit and gearbox backlash; encoders on the motor shafts). "
             "Its figures, each from the run's configuration, are under 'What was run'.", ""]
    if fw.notes:
        lines += ["What was run:", ""] + [f"- {n}" for n in fw.notes] + [""]
    lines += ["## Eq. 9's parameters: the paper's and the world's", ""] + _params_lines(fw)
    if fw.judged:
        lines += _judged_section("The paper's claims judged on seeds (faithful world)", fw.judged, out_dir,
                                 fw.figures.get("judged", ()))
        if len(fw.judged) < 2:
            lines += ["Commissioned gains: not run. `mwomr reproduce --config robot.toml` (a file written by "
                      "`mwomr commission`) or `--commission` adds them as a second column.", ""]
    for scenario, case in fw.cases.items():
        lines += [f"## {scenario_title(scenario)} (faithful world)", "", "### Metrics", ""]
        lines += _metrics_table(case) + [""]
        if fw.figures.get(scenario):
            lines += ["### Figures", ""] + _figure_lines(fw.figures[scenario], out_dir)
        est = [r for r in est_all if r[0].case == scenario]
        if est and not fw.judged:
            tru = [r for r in tru_all if r[0].case == scenario]
            lines += ["### Against the paper", ""] + _claims_table(est, tru) + [""]
            lines += _why_lines(case, tru or est, est if tru else None)
    if fw.seed_study:
        n = max((len(v) for per in fw.seed_study.values() for v in per.values()), default=0)
        lines += ["## Seed study (faithful world)", "",
                  f"The headline figures against the true pose over {n} seeds (the chassis disturbance's phases "
                  "and noise), and on how many of them NTSM's is smaller than CSM's by more than "
                  f"{MIN_RELATIVE_DIFFERENCE:.0%}.", ""] + _world_seed_lines(fw.seed_study) + [""]
    if fw.estimator_study:
        lines += ["## Wheel-speed estimators (faithful world)", ""] + _estimator_lines(fw.estimator_study) + [""]
        lines += _figure_lines(fw.figures.get("estimators", ()), out_dir)
    for study in fw.studies:
        st = _study_lines(study)
        st[0] = st[0] + " (faithful world)"
        lines += st
    if fw.localization:
        lines += _localization_lines(fw.localization)
    lines += ["## What holds and what does not (faithful world)", ""]
    lines += (_judged_holds(fw.judged) if fw.judged else _holds_lines(est_all, tru_all)) + [""]
    return lines


def _localization_lines(rows: Sequence[Mapping[str, Any]]) -> list[str]:
    """The localisation section: the true error with the law on dead reckoning and on the EKF's pose."""

    def mm(v: Any) -> str:
        return "-" if v is None else f"{1e3 * float(v):.2f}"

    settle = max((float(r.get("settle_s") or 0.0) for r in rows), default=0.0)
    lines = ["## Localisation: the law on the EKF's pose (faithful world)", "",
             "Each case and law again with `localization.mode = \"ekf\"`: the world's beacon system (8 Hz fixes, "
             "150 ms latency, 1 cm noise per beacon; host_sim/beacons.py) fused with odometry (firmware/"
             "localization.py), and the law on the fused pose. Errors against the plant's **true** pose; ss = RMS "
             f"over the last half; peak after {settle:.3g} s; est = |Q_est - Q_true|; own = the law's error against "
             "the pose it sees. docs/localization.md has the transports (CAN frame, serial line) and the faults.",
             "", "| case | law | true ss, dead reckoning [mm] | true ss, EKF [mm] | ratio | true peak, EKF [mm] | "
             "est ss [mm] | own ss, EKF [mm] | final |", "|" + "---|" * 9]
    for r in rows:
        ratio = r.get("ratio_ekf_over_dr")
        lines.append(f"| {r['case']} | {r['law']} | {mm(r.get('dr_true_ss_rms_m'))} | "
                     f"{mm(r.get('ekf_true_ss_rms_m'))} | {'-' if ratio is None else f'{ratio:.3f}'} | "
                     f"{mm(r.get('ekf_true_peak_after_settle_m'))} | {mm(r.get('ekf_est_ss_rms_m'))} | "
                     f"{mm(r.get('ekf_own_ss_rms_m'))} | {r.get('final_state', '-')} |")
    return lines + [""]


def setup_notes(cfg: Config, quick: bool = False) -> list[str]:
    """What ``mwomr reproduce`` ran, in sentences for the report's intro: plant, loop, what can be compared."""
    pl = cfg.plant
    notes = [
        f"Plant ('ideal': eq. 9 in volts per wheel, no slip): true wheel inertia J = {pl.inertia_scale:g} x J0 and "
        f"friction b = {pl.friction_scale:g} x b0, "
        f"each wheel a further +/-{100 * pl.wheel_spread:g} % (seeded); disturbance |d_i| <= "
        f"{pl.disturbance_fraction:g} x d_bar = {pl.disturbance_fraction * cfg.robot.d_bar_V:g} V, "
        f"{100 * pl.disturbance_smooth_share:g} % a {pl.disturbance_smooth_hz:g} Hz sinusoid and the rest "
        f"{pl.disturbance_noise_hz:g} Hz filtered noise; {pl.substeps} sub-steps per period; "
        f"actuation delay {pl.actuation_delay_cycles} cycle(s).",
        f"Loop: {1 / cfg.loop.period_s:g} Hz, encoders {cfg.encoder.counts_per_rev} counts/rev, wheel speeds by "
        f"the '{cfg.estimator.method}' estimator ({cfg.estimator.bandwidth_hz:g} Hz), saturation "
        f"'{cfg.drive.saturation}', full duty = {cfg.drive.supply_voltage_V:g} V (the law commands volts), "
        f"compensation '{cfg.laws.compensation}'.",
        "Absolute figures are not expected to match the paper's on this plant: it is the law's own model "
        "(eq. 9 per wheel, the body moving by eq. 5), with no chassis, no wheel slip, no back-EMF beyond b, no "
        "backlash or floor; its errors are far below a millimetre against the paper's 20-44 mm. The switching "
        f"gain B = 8 d_bar = {8 * cfg.robot.d_bar_V:g} V is beyond the {cfg.drive.supply_voltage_V:g} V supply, "
        "so the sliding-mode laws saturate the drive. The faithful world below is where the figures can be "
        "compared; here, only the claims about NTSM against CSM.",
    ]
    if quick:
        notes.append("QUICK RUN: 2 s per case and no design studies; not a reproduction.")
    return notes


def world_notes(cfg: Config, quick: bool = False) -> list[str]:
    """What ran in the faithful world, in sentences: the world's figures, the firmware's configuration."""
    ph, dt, m, g = cfg.physics, cfg.drivetrain, cfg.motor, cfg.gearbox
    notes = [
        f"World: MuJoCo, {float(ph.timestep_s) * 1e3:g} ms step ({ph.integrator}, {ph.solver}, {ph.cone} cone), "
        f"chassis {float(ph.chassis_mass_kg):g} kg and {float(ph.chassis_yaw_inertia_kgm2):g} kg*m^2, "
        f"{int(ph.roller_count)} rollers per wheel, floor friction {float(ph.floor_friction):g}; a seeded chassis "
        f"disturbance up to {float(ph.disturbance_force_N):g} N and {float(ph.disturbance_torque_Nm):g} N*m.",
        f"Drive ({dt.mode} mode): H-bridge at {float(dt.supply_voltage_V):g} V with {float(dt.dead_time_us):g} us "
        f"dead time and a {float(dt.current_limit_A):g} A current limit; motor R = {float(m.resistance_ohm):g} "
        f"Ohm, L = {float(m.inductance_H) * 1e3:g} mH, k_t = k_e = {float(m.torque_constant_Nm_per_A):g} N*m/A "
        f"(= V*s/rad); gearbox {float(g.ratio):g}:1, efficiency {float(g.efficiency):g}, backlash "
        f"{float(g.backlash_rad):g} rad, so the back-EMF at the wheel is N k_e = "
        f"{float(g.ratio) * float(m.torque_constant_Nm_per_A):.3g} V*s/rad (host_sim/drivetrain.py names the "
        "motor's datasheet).",
        f"Firmware: the paper's gains; encoder.counts_per_rev = {cfg.encoder.counts_per_rev} (the world's motor-"
        f"shaft encoder); J0 = {num_text(float(cfg.robot.J0_Vs2_per_rad))} V*s^2/rad, b0 = "
        f"{num_text(float(cfg.robot.b0_Vs_per_rad))} V*s/rad and d_bar = {num_text(float(cfg.robot.d_bar_V))} V "
        f"as identified; saturation '{cfg.drive.saturation}', estimator '{cfg.estimator.method}', "
        f"compensation '{cfg.laws.compensation}'.",
    ]
    if quick:
        notes.append("QUICK RUN: 2 s per case and no design studies; not a reproduction.")
    return notes


def write_report(
    cases: Mapping[str, CaseMetrics],
    figures: Mapping[str, Sequence[Path]],
    out_dir: Path,
    seed_study: Mapping[str, Mapping[str, Sequence[float]]] | None = None,
    estimator_study: Mapping[str, Mapping[str, Any]] | None = None,
    notes: Sequence[str] | None = None,
    studies: Sequence[DesignStudy] = (),
    faithful: FaithfulWorld | None = None,
    judged: Sequence[JudgedColumn] | None = None,
) -> Path:
    """Write ``out_dir/report.md``: the runs, their metrics and figures, and the comparison with the paper.

    Parameters
    ----------
    cases : Mapping
        ``{scenario: {controller: metrics}}``, metrics as returned by
        :func:`mwomr.tools.runs.metrics.compute_metrics`.
    figures : Mapping[str, Sequence[Path]]
        PNGs by section: a scenario name puts them in that case's section, "estimators" and "seed_study" in
        those sections; any other key gets a section of its own. Links are relative to ``out_dir``.
    out_dir : Path
        Directory of the report (created if missing).
    seed_study : Mapping, optional
        ``{scenario: {controller: [steady_state_position_rms_m per seed]}}``, seeds in the same order in every
        list.
    estimator_study : Mapping, optional
        ``{method: metrics}`` of runs that differ only in the wheel-speed estimator.
    notes : Sequence[str], optional
        What was run, in sentences: plant mismatch, disturbance, estimator, saturation, ... Listed in the intro;
        :func:`setup_notes` writes them for a configuration.
    studies : Sequence[DesignStudy], optional
        Design studies, each a section with a table after the summary.
    faithful : FaithfulWorld, optional
        The same cases and studies on the faithful world: the reality-gap table after the intro, and a part of
        its own at the end (:class:`FaithfulWorld`).
    judged : Sequence[JudgedColumn], optional
        The paired judgement of the paper's claims on seeds (the ideal plant's columns): it replaces the
        single-run claims tables, and the summary of what holds follows from it. ``figures["judged"]`` goes
        with it.

    Returns
    -------
    Path
        The report file.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    figs = {k: [Path(p) for p in v] for k, v in figures.items()}

    est_all = evaluate_claims(cases, "estimate")
    any_truth = any(m.get("truth") for case in cases.values() for m in case.values())
    tru_all = evaluate_claims(cases, "truth") if any_truth else None

    lines = _intro_lines(cases, out_dir, notes, faithful, judged)
    lines += _case_sections(cases, figs, out_dir, est_all, tru_all, judged)
    if judged:
        lines += _judged_section("The paper's claims judged on seeds" + (" (ideal plant)" if faithful else ""),
                                 judged, out_dir, figs.get("judged", ()))
    seed_lines, seed_summary = _seed_section(seed_study, figs, out_dir)
    lines += seed_lines
    if estimator_study:
        lines += ["## Wheel-speed estimators", ""] + _estimator_lines(estimator_study) + [""]
    if figs.get("estimators"):
        if not estimator_study:
            lines += ["## Wheel-speed estimators", ""]
        lines += _figure_lines(figs["estimators"], out_dir)

    others = [k for k in figs if k not in cases and k not in ("seed_study", "estimators", "judged") and figs[k]]
    for key in others:
        lines += [f"## {key}", ""] + _figure_lines(figs[key], out_dir)

    if cases or faithful is None:
        heading = "## What holds and what does not" + (" (ideal plant)" if faithful is not None else "")
        lines += [heading, ""] + (_judged_holds(judged) if judged else _holds_lines(est_all, tru_all))
        lines += [f"- {s}" for s in seed_summary] + [""]
    span = None
    circle_ntsm = [x for x in ((seed_study or {}).get("circle") or {}).get("ntsm", ()) if x is not None]
    if circle_ntsm:
        span = (float(min(circle_ntsm)), float(max(circle_ntsm)))
    for study in studies:
        lines += _study_lines(study, span)
    if faithful is not None:
        lines += _faithful_lines(faithful, out_dir)

    path = out_dir / "report.md"
    path.write_text("\n".join(lines), encoding="utf-8")
    return path


def _intro_lines(cases: Mapping[str, CaseMetrics], out_dir: Path, notes: Sequence[str] | None,
                 faithful: FaithfulWorld | None, judged: Sequence[JudgedColumn] | None) -> list[str]:
    """The title, what the report does, the reality gap (with a faithful world), what was run, the runs table,
    and how the verdicts read."""
    lines: list[str] = ["# Reproduction of the paper's experiments in simulation", ""]
    lines += [
        "Sun, Xie, Zheng, Man and He compare their nonsingular terminal sliding-mode law (NTSM) with a "
        "conventional sliding-mode law (CSM) on a Mecanum-wheel robot in two experiments. This report runs "
        "the same two cases on the simulated robot and checks each of the paper's statements about its "
        "figures against the simulated metrics. Every verdict below is computed from the metrics.",
        "",
        "Errors are e = Q - Q_r per axis. The errors against the plant's true pose come first (rows and columns "
        "marked *true*); the firmware's own, from its dead-reckoned pose, beside them: that is what the paper "
        "measured, and on a world with slip it can understate the true error many times over. \"Steady state\" "
        "is the last half of each run; angles are wrapped to (-180, 180] deg.",
        "",
    ]
    if faithful is not None:
        lines += _reality_gap_lines(faithful, cases, out_dir)
        if cases:
            lines += ["# On the ideal plant", "",
                      "The law's own model (`plant.model = \"ideal\"`): what the paper's claims look like without "
                      "a chassis, contact or slip. The faithful world follows in the second part.", ""]
    if notes:
        lines += ["What was run:", ""] + [f"- {n}" for n in notes] + [""]
    run_rows = []
    for scenario, case in cases.items():
        for ctrl in _ordered_controllers(list(case)):
            m = case[ctrl]
            run_rows.append([scenario_title(scenario), controller_label(ctrl)] + [
                _cell(m.get(k)) for k in ("hal", "seed", "duration_s", "period_s", "cycles", "overruns",
                                          "telemetry_dropped", "final_state")])
    if run_rows or faithful is None:
        lines += _table(["case", "controller", "HAL", "seed", "duration [s]", "period [s]", "cycles", "overruns",
                         "telemetry dropped", "final state"], run_rows)
    lines += [""]
    if judged or (faithful is not None and faithful.judged):
        lines += ["The metrics tables below are seed 0's runs. The verdicts are not: each claim of the paper is "
                  "judged on many seeds, with a paired statistic, in the sections named *judged on seeds*.", ""]
    else:
        lines += [
            f"Verdicts: **holds** when every condition of a claim is met, **does not hold** when none is, "
            f"**partly** otherwise; **not evaluated** when a needed run is missing. One value is smaller than "
            f"another only when it is smaller by more than {MIN_RELATIVE_DIFFERENCE:.0%}. An absolute value from "
            f"the paper counts as met within a factor {MAGNITUDE_FACTOR:g} either way, since the paper does not "
            f"give the robot's dimensions or drive. \"At the start\" means in the first {START_FRACTION:.0%} "
            f"of the run.",
            "",
        ]
    return lines


def _case_sections(cases: Mapping[str, CaseMetrics], figures: Mapping[str, Sequence[Path]], out_dir: Path,
                   est_all: Sequence[Any], tru_all: Sequence[Any] | None,
                   judged: Sequence[JudgedColumn] | None) -> list[str]:
    """A section per case: its metrics table, its figures and, without a judgement on seeds, its single-run
    verdicts against the paper with the sentences of why."""
    lines: list[str] = []
    for scenario, case in cases.items():
        lines += [f"## {scenario_title(scenario)}", "", "### Metrics", ""]
        lines += _metrics_table(case) + [""]
        if "ntsm" in case and "csm" in case:
            lines += ["NTSM/CSM is the ratio of magnitudes measured in the same run; below 1 means NTSM is "
                      "smaller.", ""]
        if figures.get(scenario):
            lines += ["### Figures", ""] + _figure_lines(figures[scenario], out_dir)
        est = [r for r in est_all if r[0].case == scenario]
        if est and not judged:
            tru = [r for r in tru_all if r[0].case == scenario] if tru_all is not None else None
            lines += ["### Against the paper", ""] + _claims_table(est, tru) + [""]
            lines += _why_lines(case, tru or est, est if tru else None)
    return lines


def _seed_section(seed_study: Mapping[str, Mapping[str, Sequence[float]]] | None,
                  figures: Mapping[str, Sequence[Path]], out_dir: Path) -> tuple[list[str], list[str]]:
    """The seed study's table and figures, and its summary sentences for "what holds"."""
    lines: list[str] = []
    seed_summary: list[str] = []
    if seed_study:
        table, seed_summary = _seed_lines(seed_study)
        lines += ["## Seed study", "",
                  "Steady-state position RMS error (dead-reckoned, last half of each run), one run per seed "
                  "and controller.", ""]
        lines += table + [""]
    if figures.get("seed_study"):
        if not seed_study:
            lines += ["## Seed study", ""]
        lines += _figure_lines(figures["seed_study"], out_dir)
    return lines, seed_summary
