"""The paper's claims about its experiments, declared as data, and the one pure function that evaluates them.

The paper's experiments (Sun et al., Section 4; listed in ``shared/paper/NOTES.md``) are stated here as
:data:`PAPER_CLAIMS`. A claim names the paper's figure and the sentence of Section 4 it is read from, the
paper's values, the simulated metric, and its comparisons: :class:`Condition` objects over numbers read from the
metrics (:class:`Value`). :func:`evaluate_claim` turns a claim and the metrics of one case into
``(simulated values as text, verdict)``; nothing in a verdict is written by hand. The markdown report
(:mod:`mwomr.tools.runs.report`) only renders what this module computes.

How a verdict is reached
------------------------
A claim is split into conditions that are each true or false on the simulated metrics:

* "holds" when every condition is met, "does not hold" when none is, "partly" otherwise;
* "not evaluated" when a run the claim needs is missing (no CSM run, no truth columns, ...).

Comparisons (NTSM smaller than CSM) are the substance of the paper. One value counts as smaller than another
only when it is smaller by more than :data:`MIN_RELATIVE_DIFFERENCE` (5 %): the paper's differences are large
(20 against 44 mm), and a difference of one percent between two simulated runs is not what it describes.
Absolute values the paper gives without a comparison (NTSM's peak Y error of about 8 mm) are met when the
simulated value lies within a factor :data:`MAGNITUDE_FACTOR` of the paper's: the paper does not give the
robot's dimensions, drive or encoder (NOTES, "What the paper does not give"), so only the order of magnitude
can be expected to carry over.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Mapping, Sequence

from .plots import controller_label

if TYPE_CHECKING:
    from ...firmware.config import Config

# An absolute value from the paper is matched within this factor either way (see the module docstring).
MAGNITUDE_FACTOR = 2.0
# "A smaller than B" needs |A| < (1 - this) * |B|; closer than that is no difference (see the module docstring).
MIN_RELATIVE_DIFFERENCE = 0.05
# "At the start" of a run: within this fraction of the run's duration from its first row.
START_FRACTION = 0.1

VERDICTS = ("holds", "partly", "does not hold", "not evaluated")

CaseMetrics = Mapping[str, Mapping[str, Any]]  # controller -> metrics of compute_metrics
ClaimResult = tuple[str, str]  # (simulated values as text, verdict)

# How a Value is written in a claim's text: "mm" from metres, "deg" from radians, "" as a bare number.
UNITS = ("mm", "deg", "")


@dataclass(frozen=True)
class Value:
    """A number a claim reads from one controller's metrics.

    Attributes
    ----------
    controller : str
        Whose run: "ntsm", "csm", ...
    metric : tuple of str
        Path into the metrics dict of :func:`mwomr.tools.runs.metrics.compute_metrics`, e.g.
        ``("steady_state_rms", "x_m")``.
    unit : {"mm", "deg", ""}
        How the text writes it: millimetres (from metres), degrees (from radians), or a bare number.
    magnitude : bool
        Use |value| (a lag's size, whatever its sign).
    """

    controller: str
    metric: tuple[str, ...]
    unit: str = ""
    magnitude: bool = False


# The comparisons a Condition can make, by name: what its ``values`` mean.
TESTS = {
    "smaller": "(a, b): |a| is smaller than |b| by more than MIN_RELATIVE_DIFFERENCE of |b|",
    "near": "(a,): |a| lies within MAGNITUDE_FACTOR either way of the paper's value named by `paper_value`",
    "early": "(t, t_first, t_last): t lies in the first START_FRACTION of [t_first, t_last]",
    "signs": "(positive, negative): the first value is > 0 and the second < 0",
}


@dataclass(frozen=True)
class Condition:
    """One comparison of a claim: true or false on the claim's values.

    Attributes
    ----------
    test : str
        A key of :data:`TESTS`.
    values : tuple of str
        Names of the claim's values, in the order the test takes them.
    paper_value : str, optional
        For "near": the key in the claim's ``paper_values`` to compare with.
    """

    test: str
    values: tuple[str, ...]
    paper_value: str | None = None


@dataclass(frozen=True)
class Clause:
    """One part of a claim's simulated text, with the values it reads and the conditions it reports.

    ``text`` is a :meth:`str.format` template. Its fields are the names of values (written in their unit),
    of ratios (``|a| / |b|`` of two named values) and of conditions ("yes" or "no"), of this clause or of an
    earlier one. An optional clause is left out, conditions and all, when a controller it reads was not run.
    """

    text: str
    values: Mapping[str, Value] = field(default_factory=dict)
    ratios: Mapping[str, tuple[str, str]] = field(default_factory=dict)
    conditions: Mapping[str, Condition] = field(default_factory=dict)
    optional: bool = False


@dataclass(frozen=True)
class PaperClaim:
    """One statement of the paper about its experiments, and how to check it in simulation.

    Attributes
    ----------
    key : str
        Stable identifier, e.g. "lateral-ss-x".
    case : str
        Scenario the claim is about: "lateral" (Case 1) or "circle" (Case 2).
    figure : str
        The paper's figure the claim is read from.
    source : str
        Where the paper says it: the section and the words of its text.
    description : str
        The claim in words.
    paper : str
        The paper's values as text.
    paper_values : Mapping[str, float]
        The same values in SI units, keyed by what they are (e.g. "ntsm_m", "csm_m").
    metric : str
        Which simulated metric is compared, in words.
    clauses : tuple of Clause
        The values read, the conditions checked and the simulated text, joined by "; ".
    """

    key: str
    case: str
    figure: str
    source: str
    description: str
    paper: str
    paper_values: Mapping[str, float]
    metric: str
    clauses: tuple[Clause, ...]


# --- number formatting, shared with the report -------------------------------------------------------------


def num_text(v: float) -> str:
    """Three significant digits without switching to exponent notation for ordinary magnitudes."""
    if not math.isfinite(v):
        return "n/a"
    if v == 0.0:
        return "0"
    if abs(v) >= 1000.0:
        return f"{v:.0f}"
    if abs(v) < 1e-3:
        # Numerically zero or nearly so (e.g. 1e-14 mm of rounding): a long row of zeros reads worse.
        return f"{v:.2e}"
    # '#' keeps trailing zeros (20.0, 5.00) so every entry shows its three significant digits.
    return format(v, "#.3g").rstrip(".")


def ratio_text(a: float, b: float) -> str:
    """|a| / |b| as text; "n/a" where it is undefined."""
    if not (math.isfinite(a) and math.isfinite(b)) or (a == 0.0 and b == 0.0):
        return "n/a"
    return num_text(abs(a) / abs(b)) if b != 0.0 else "inf"


def _value_text(v: float, unit: str) -> str:
    if unit == "mm":
        return f"{num_text(v * 1e3)} mm"
    if unit == "deg":
        return f"{num_text(math.degrees(v))} deg"
    return num_text(v)


# --- evaluation --------------------------------------------------------------------------------------------


class _Missing(Exception):
    """A value a claim needs is not in the metrics: the claim is not evaluated."""


def _get(case: CaseMetrics, controller: str, *path: str) -> float:
    m: Any = case.get(controller)
    if m is None:
        raise _Missing(f"no {controller_label(controller)} run")
    for p in path:
        m = m.get(p) if isinstance(m, Mapping) else None
        if m is None:
            raise _Missing(f"{controller_label(controller)}: no {'.'.join(path)}")
    return float(m)


def _verdict(conditions: Sequence[bool]) -> str:
    met = sum(bool(c) for c in conditions)
    if met == len(conditions):
        return "holds"
    return "does not hold" if met == 0 else "partly"


def _smaller(a: float, b: float) -> bool:
    """|a| is clearly smaller than |b|: by more than MIN_RELATIVE_DIFFERENCE of |b|."""
    return abs(a) < (1.0 - MIN_RELATIVE_DIFFERENCE) * abs(b)


def _within_factor(value: float, target: float) -> bool:
    return value != 0.0 and 1.0 / MAGNITUDE_FACTOR <= abs(value) / abs(target) <= MAGNITUDE_FACTOR


def _test(claim: PaperClaim, cond: Condition, values: Sequence[float]) -> bool:
    if cond.test == "smaller":
        a, b = values
        return _smaller(a, b)
    if cond.test == "near":
        (a,) = values
        if cond.paper_value is None:
            raise ValueError(f"{claim.key}: a 'near' condition needs paper_value")
        return _within_factor(a, claim.paper_values[cond.paper_value])
    if cond.test == "early":
        t, t_first, t_last = values
        return t - t_first <= START_FRACTION * (t_last - t_first)
    if cond.test == "signs":
        positive, negative = values
        return positive > 0.0 and negative < 0.0
    raise ValueError(f"{claim.key}: unknown test {cond.test!r}; known: {', '.join(TESTS)}")


def evaluate_claim(claim: PaperClaim, case: CaseMetrics) -> ClaimResult:
    """Evaluate one claim on the metrics of its case: ``(simulated values as text, verdict)``.

    Parameters
    ----------
    claim : PaperClaim
        The claim.
    case : Mapping
        ``{controller: metrics}`` of :func:`mwomr.tools.runs.metrics.compute_metrics` for the claim's case.

    Returns
    -------
    (str, str)
        The simulated values as text, and one of :data:`VERDICTS`. A run or value the claim needs that is
        missing gives "not evaluated", with what is missing as the text.
    """
    numbers: dict[str, float] = {}
    fields: dict[str, str] = {}
    met: list[bool] = []
    parts: list[str] = []
    try:
        for clause in claim.clauses:
            if clause.optional and any(v.controller not in case for v in clause.values.values()):
                continue
            for name, v in clause.values.items():
                x = _get(case, v.controller, *v.metric)
                numbers[name] = abs(x) if v.magnitude else x
                fields[name] = _value_text(numbers[name], v.unit)
            for name, (a, b) in clause.ratios.items():
                fields[name] = ratio_text(numbers[a], numbers[b])
            for name, cond in clause.conditions.items():
                ok = _test(claim, cond, [numbers[v] for v in cond.values])
                met.append(ok)
                fields[name] = "yes" if ok else "no"
            parts.append(clause.text.format_map(fields))
    except _Missing as exc:
        return f"{exc}", "not evaluated"
    return "; ".join(parts), _verdict(met)


def truth_view(metrics: Mapping[str, Any]) -> dict[str, Any] | None:
    """The metrics with the error statistics replaced by those against the true pose; None without truth.

    Control and run statistics (total variation, saturation, duration, ...) are kept: they do not depend on
    which pose the errors are measured from.
    """
    truth = metrics.get("truth")
    if not truth:
        return None
    view = dict(metrics)
    view.update(truth)
    return view


def evaluate_claims(
    cases: Mapping[str, CaseMetrics], source: str = "estimate"
) -> list[tuple[PaperClaim, str, str]]:
    """Evaluate every claim whose case was run.

    Parameters
    ----------
    cases : Mapping
        ``{scenario: {controller: metrics}}``.
    source : {"estimate", "truth"}
        "estimate": the errors the firmware logged from its dead-reckoned pose (what the paper measured);
        "truth": the errors against the plant's true pose.

    Returns
    -------
    list of (PaperClaim, simulated text, verdict)
    """
    if source not in ("estimate", "truth"):
        raise ValueError(f"source = {source!r}: must be 'estimate' or 'truth'")
    out = []
    for claim in PAPER_CLAIMS:
        if claim.case not in cases:
            continue
        case = cases[claim.case]
        if source == "truth":
            views = {c: truth_view(m) for c, m in case.items()}
            if any(v is None for c, v in views.items() if c in ("ntsm", "csm")):
                out.append((claim, "no truth columns", "not evaluated"))
                continue
            case = {c: v for c, v in views.items() if v is not None}
        text, verdict = evaluate_claim(claim, case)
        out.append((claim, text, verdict))
    return out


# --- the claims --------------------------------------------------------------------------------------------
# The clauses that several claims share, as functions that return data.


def _pair(metric: tuple[str, ...], unit: str, magnitude: bool = False, tag: str = "") -> dict[str, Value]:
    return {f"{tag}ntsm": Value("ntsm", metric, unit, magnitude), f"{tag}csm": Value("csm", metric, unit, magnitude)}


def _steady_smaller(axis: str, unit: str) -> tuple[Clause, ...]:
    """NTSM's steady-state error on ``axis`` is smaller than CSM's, both as a lag (|mean|) and as RMS."""
    return (
        Clause("|mean| {mean_ntsm} NTSM vs {mean_csm} CSM (ratio {mean_ratio})",
               values=_pair(("steady_state_mean", axis), unit, magnitude=True, tag="mean_"),
               ratios={"mean_ratio": ("mean_ntsm", "mean_csm")},
               conditions={"mean_smaller": Condition("smaller", ("mean_ntsm", "mean_csm"))}),
        Clause("RMS {rms_ntsm} vs {rms_csm} (ratio {rms_ratio})",
               values=_pair(("steady_state_rms", axis), unit, tag="rms_"),
               ratios={"rms_ratio": ("rms_ntsm", "rms_csm")},
               conditions={"rms_smaller": Condition("smaller", ("rms_ntsm", "rms_csm"))}),
    )


def _smaller_clause(text: str, metric: tuple[str, ...], unit: str, tag: str = "") -> Clause:
    """One metric, NTSM's smaller than CSM's; ``text`` has the fields ``{tag}ntsm``, ``{tag}csm``, ``{tag}ratio``."""
    return Clause(text, values=_pair(metric, unit, tag=tag), ratios={f"{tag}ratio": (f"{tag}ntsm", f"{tag}csm")},
                  conditions={f"{tag}smaller": Condition("smaller", (f"{tag}ntsm", f"{tag}csm"))})


# NTSM's control total variation per second exceeds CSM's: CSM's is the smaller one.
_CHATTERS_MORE = (
    Clause("control TV {ntsm} 1/s NTSM vs {csm} 1/s CSM (ratio {ratio})",
           values=_pair(("control_tv_per_s",), ""), ratios={"ratio": ("ntsm", "csm")},
           conditions={"csm_smoother": Condition("smaller", ("csm", "ntsm"))}),
)
# NTSM's steady-state Euclidean position RMS error is smaller than CSM's.
_POSITION_SMALLER = (
    _smaller_clause("position RMS {ntsm} NTSM vs {csm} CSM (ratio {ratio})", ("steady_state_position_rms_m",), "mm"),
)


def _chatter_claim(case: str, figure: str, source: str) -> PaperClaim:
    """The paper's "NTSM's inputs chatter more" of one case (it shows it, does not quantify it)."""
    return PaperClaim(key=f"{case}-chatter", case=case, figure=figure, source=source,
                      description="NTSM's control inputs chatter more than CSM's",
                      paper="NTSM chatters more (shown, not quantified)", paper_values={},
                      metric="control total variation per second, mean over wheels", clauses=_CHATTERS_MORE)


def _precision_claim(case: str, case_name: str, figure: str, source: str) -> PaperClaim:
    """The paper's conclusion of one case: NTSM tracks more precisely."""
    return PaperClaim(key=f"{case}-precision", case=case, figure=figure, source=source,
                      description=f"Tracking precision higher with NTSM (the paper's conclusion for {case_name})",
                      paper="NTSM more precise", paper_values={},
                      metric="RMS of the Euclidean position error over the last half", clauses=_POSITION_SMALLER)


_PEAK_Y_NTSM_M = 0.008  # [m] the paper's "about 8 mm" (Case 1, Fig. 5(b))

PAPER_CLAIMS: tuple[PaperClaim, ...] = (
    PaperClaim(
        key="lateral-ss-x", case="lateral", figure="Fig. 5(a)",
        source="Sec. 4.1: \"the steady-state X-axis error under the CSM control is about 44 mm. However, this "
               "error under the NTSM control is 20 mm\"",
        description="Steady-state X error (a lag behind the moving reference) smaller with NTSM",
        paper="20 mm NTSM vs 44 mm CSM (ratio 0.45)",
        paper_values={"ntsm_m": 0.020, "csm_m": 0.044},
        metric="|mean| and RMS of e_x over the last half",
        clauses=_steady_smaller("x_m", "mm"),
    ),
    PaperClaim(
        key="lateral-peak-y", case="lateral", figure="Fig. 5(b)",
        source="Sec. 4.1: \"the peak Y-axis error under the NTSM control is about 8 mm, which is bigger than that "
               "of the CSM control. Nevertheless, this peak value appears at the very beginning\"",
        description="NTSM's peak Y error is about 8 mm, at the very start (and bigger than CSM's)",
        paper="about 8 mm, at the start; bigger than CSM's",
        paper_values={"ntsm_m": _PEAK_Y_NTSM_M},
        metric=f"signed peak of e_y and its time (start = first {START_FRACTION:.0%} of the run)",
        clauses=(
            Clause(f"NTSM {{ntsm}} at t = {{t}} s (in the first {START_FRACTION:.0%} of the run: {{at_start}}; "
                   f"within a factor {MAGNITUDE_FACTOR:g} of {1e3 * _PEAK_Y_NTSM_M:g} mm: {{near}})",
                   values={"ntsm": Value("ntsm", ("peak", "y_m"), "mm"), "t": Value("ntsm", ("peak_time_s", "y_m")),
                           "t_first": Value("ntsm", ("t_first_s",)), "t_last": Value("ntsm", ("t_last_s",))},
                   conditions={"at_start": Condition("early", ("t", "t_first", "t_last")),
                               "near": Condition("near", ("ntsm",), paper_value="ntsm_m")}),
            # The paper's comparison with CSM, where a CSM run exists.
            Clause("CSM {csm} (NTSM's larger: {ntsm_larger})",
                   values={"csm": Value("csm", ("peak", "y_m"), "mm")},
                   conditions={"ntsm_larger": Condition("smaller", ("csm", "ntsm"))}, optional=True),
        ),
    ),
    PaperClaim(
        key="lateral-peak-psi", case="lateral", figure="Fig. 5(c)",
        source="Sec. 4.1: \"The peak orientation-angle error under the CSM control is 0.5 degree, while the "
               "corresponding one of the NTSM control is about -0.3 degree\"",
        description="Peak orientation error smaller with NTSM",
        paper="0.5 deg CSM vs about -0.3 deg NTSM",
        paper_values={"csm_rad": math.radians(0.5), "ntsm_rad": math.radians(-0.3)},
        metric="signed peak of e_psi (the paper's CSM sign may follow its e_c = Q_r - Q, NOTES point 7)",
        clauses=(
            Clause("NTSM {ntsm} vs CSM {csm} (|NTSM| < |CSM|: {smaller}; "
                   "signs as the paper's, CSM + and NTSM -: {signs})",
                   values=_pair(("peak", "psi_rad"), "deg"),
                   conditions={"smaller": Condition("smaller", ("ntsm", "csm")),
                               "signs": Condition("signs", ("csm", "ntsm"))}),
        ),
    ),
    _chatter_claim("lateral", "Fig. 6", "Sec. 4.1: \"the NTSM control input signals contain more chattering than "
                   "those of the CSM controller as shown in Fig. 6\""),
    _precision_claim("lateral", "Case 1", "Figs. 4-5", "Sec. 4.1: \"it can be concluded that the tracking precision "
                     "of the NTSM control is higher in comparison with the CSM control\""),
    PaperClaim(
        key="circle-peak-psi", case="circle", figure="Fig. 8(c)",
        source="Sec. 4.2: \"the peak orientation error under the CSM control is about 9 degree. Nevertheless, the "
               "corresponding one of the NTSM control is only 7 degree\"",
        description="Peak orientation error smaller with NTSM",
        paper="9 deg CSM vs 7 deg NTSM (ratio 0.78)",
        paper_values={"csm_rad": math.radians(9.0), "ntsm_rad": math.radians(7.0)},
        metric="signed peak of e_psi (wrapped to (-pi, pi])",
        clauses=(_smaller_clause("NTSM {ntsm} vs CSM {csm} (|ratio| {ratio})", ("peak", "psi_rad"), "deg"),),
    ),
    PaperClaim(
        key="circle-ss-psi", case="circle", figure="Fig. 8(c)",
        source="Sec. 4.2: \"the steady-state orientation angle error under the CSM control is approximately 4 "
               "degree, which is much larger than that of the NTSM control with the value of only 2 degree\"",
        description="Steady-state orientation error smaller with NTSM",
        paper="about 4 deg CSM vs about 2 deg NTSM (ratio 0.5)",
        paper_values={"csm_rad": math.radians(4.0), "ntsm_rad": math.radians(2.0)},
        metric="|mean| and RMS of e_psi over the last half",
        clauses=_steady_smaller("psi_rad", "deg"),
    ),
    PaperClaim(
        key="circle-ss-xy", case="circle", figure="Fig. 8(a)-(b)",
        source="Sec. 4.2: \"the steady-state X-axis error under the NTSM control is evidently smaller than that of "
               "the CSM control. Similar situation also happens for the Y-axis errors\"",
        description="X and Y errors settle smaller with NTSM",
        paper="both smaller with NTSM (shown, not quantified)",
        paper_values={},
        metric="RMS of e_x and of e_y over the last half",
        clauses=(
            _smaller_clause("X RMS {x_ntsm} NTSM vs {x_csm} CSM (ratio {x_ratio})", ("steady_state_rms", "x_m"), "mm",
                            tag="x_"),
            _smaller_clause("Y RMS {y_ntsm} NTSM vs {y_csm} CSM (ratio {y_ratio})", ("steady_state_rms", "y_m"), "mm",
                            tag="y_"),
        ),
    ),
    _chatter_claim("circle", "Fig. 9", "Sec. 4.2: \"the control inputs of the NTSM controller perform severer "
                   "chattering than those of the CSM controller, which is exhibited in Fig. 9\""),
    _precision_claim("circle", "Case 2", "Figs. 7-8", "Sec. 4.2: \"we can conclude that the tracking precision of "
                     "the NTSM control is still higher in Case 2 compared with the CSM control\""),
)


# --- the reality gap ---------------------------------------------------------------------------------------
# The paper's hardware figures the faithful world is set beside (Section 4, NOTES "The paper's experiments"):
# (case, figure, unit, metric path, SI -> unit, {controller: the paper's value in the unit}).
REALITY_GAP: tuple[tuple[str, str, str, tuple[str, ...], float, Mapping[str, float]], ...] = (
    ("lateral", "steady-state X error, RMS", "mm", ("steady_state_rms", "x_m"), 1e3, {"ntsm": 20.0, "csm": 44.0}),
    ("circle", "peak heading error", "deg", ("peak", "psi_rad"), 180.0 / math.pi, {"ntsm": 7.0, "csm": 9.0}),
    ("circle", "steady-state heading error, RMS", "deg", ("steady_state_rms", "psi_rad"), 180.0 / math.pi,
     {"ntsm": 2.0, "csm": 4.0}),
)
REALITY_GAP_CONTROLLERS = ("ntsm", "csm", "ntsm-smooth")


def _path_value(m: Mapping[str, Any] | None, path: Sequence[str]) -> float | None:
    v: Any = m
    for p in path:
        v = v.get(p) if isinstance(v, Mapping) else None
    return None if v is None else float(v)


def reality_gap_rows(world: Mapping[str, CaseMetrics],
                     ideal: Mapping[str, CaseMetrics] | None = None) -> list[dict[str, Any]]:
    """The reality-gap table: for each headline figure and controller, the paper's hardware value beside the
    world's true-pose and dead-reckoned values (and the ideal plant's true-pose value), as magnitudes in the
    figure's unit; None where a run or the paper's value is missing (the paper has no ntsm-smooth)."""
    rows = []
    for case, figure, unit, path, k, paper in REALITY_GAP:
        for law in REALITY_GAP_CONTROLLERS:
            wm = (world.get(case) or {}).get(law)
            im = (ideal.get(case) or {}).get(law) if ideal else None
            if wm is None and im is None:
                continue
            vals = {
                "true": _path_value((wm or {}).get("truth"), path),
                "dr": _path_value(wm, path),
                "ideal": _path_value((im or {}).get("truth"), path) if im is not None else None,
            }
            rows.append({"case": case, "figure": figure, "unit": unit, "law": law, "paper": paper.get(law),
                         **{key: None if v is None else abs(v) * k for key, v in vals.items()}})
    return rows


# --- why a verdict is what it is ---------------------------------------------------------------------------
# The claims above are judged on the metrics alone. Where the numbers go against what the paper leads one to
# expect, the report says what in the same runs explains it: the sentences below are computed, like the verdicts.

#: Both laws at the drive's limit on at least this share of cycles: the chattering comparison says little.
SATURATED_MOOT = 0.5
#: The position error the approach of Case 2's initial offset is timed to [m].
APPROACH_THRESHOLD_M = 1e-3


def approach_metrics(tel: Any, threshold_m: float = APPROACH_THRESHOLD_M) -> dict[str, Any] | None:
    """How a run closed its initial position error: the time after which the position error stays below
    ``threshold_m``, and the share of saturated cycles before it and over the last half (the steady state).

    Uses the true pose where the telemetry has it, else the dead-reckoned one (``pose`` says which). None for a
    run without rows; ``time_s`` is None when the error never settled below the threshold.
    """
    import numpy as np

    from ...firmware.rt.telemetry import COL

    if tel is None or len(tel) == 0:
        return None
    t = tel[:, COL["t_s"]]
    true_xy = tel[:, [COL["true_x_m"], COL["true_y_m"]]] - tel[:, [COL["xr_m"], COL["yr_m"]]]
    truth = bool(np.isfinite(true_xy).all())
    exy = true_xy if truth else tel[:, [COL["ex_m"], COL["ey_m"]]]
    err = np.hypot(exy[:, 0], exy[:, 1])
    above = np.flatnonzero(~(err < threshold_m))  # NaN counts as not settled
    sat = (tel[:, COL["flags"]].astype(np.int64) & 1) != 0
    if above.size == 0:
        k = 0
    elif above[-1] + 1 < len(t):
        k = int(above[-1] + 1)
    else:
        k = None
    late = t >= t[0] + 0.5 * (t[-1] - t[0])
    return {
        "threshold_m": threshold_m,
        "initial_error_m": float(err[0]) if np.isfinite(err[0]) else None,
        "pose": "true" if truth else "dead-reckoned",
        "time_s": None if k is None else float(t[k] - t[0]),
        "saturated_fraction": float(np.mean(sat[:k])) if k else (float(np.mean(sat)) if k is None else 0.0),
        "steady_saturated_fraction": float(np.mean(sat[late])) if late.any() else None,
    }


def _pct(x: float) -> str:
    return f"{100.0 * x:.0f} %"


def verdict_explanations(case: CaseMetrics, results: Sequence[tuple[PaperClaim, str, str]],
                         dead_reckoned: Sequence[tuple[PaperClaim, str, str]] | None = None) -> list[str]:
    """Sentences for one case that say why its verdicts come out as they do where the numbers go against the
    paper's expectation: saturation that makes the chattering comparison moot, and an initial offset that CSM
    closes first although NTSM's convergence is the finite-time one.

    Parameters
    ----------
    case : Mapping
        ``{controller: metrics}``; ``metrics["approach"]`` is :func:`approach_metrics` where the report's runner
        added it.
    results : sequence of (PaperClaim, text, verdict)
        The case's evaluated claims (:func:`evaluate_claims`), on the true pose where there is one.
    dead_reckoned : sequence of (PaperClaim, text, verdict), optional
        The same claims on the dead-reckoned pose: a claim that holds there but not on the true pose gets a
        sentence on the dead reckoning's drift.
    """
    out: list[str] = []
    if "ntsm" not in case or "csm" not in case:
        return out
    n, c = case["ntsm"], case["csm"]
    verdict = {claim.key: v for claim, _t, v in results}
    chatter = [k for k in verdict if k.endswith("-chatter")]
    sn, sc = n.get("saturated_fraction"), c.get("saturated_fraction")
    if chatter and sn is not None and sc is not None and min(sn, sc) >= SATURATED_MOOT:
        out.append(
            f"The chattering verdict (**{verdict[chatter[0]]}**) says little about the laws: NTSM's duties were at "
            f"the drive's limit on {_pct(sn)} of cycles and CSM's on {_pct(sc)}. A saturated duty is the limit "
            "(or scaled with the other wheels to fit it) whatever the law asks, so the total variation counts "
            "switches between the limits, not the difference the paper's Figs. 6/9 show between the laws. The "
            "zoomed panels of the inputs figure and the chattering figure show the switching itself.")
    an, ac = n.get("approach") or {}, c.get("approach") or {}
    tn, tc = an.get("time_s"), ac.get("time_s")
    start = an.get("initial_error_m")
    offset = start is not None and start >= 10.0 * float(an.get("threshold_m", APPROACH_THRESHOLD_M))
    if offset and tn is not None and tc is not None and tn > 0 and tc < (1.0 - MIN_RELATIVE_DIFFERENCE) * tn:
        mm = 1e3 * float(an.get("threshold_m", APPROACH_THRESHOLD_M))
        out.append(
            f"CSM closes the initial offset first: its {an.get('pose', 'true')} position error stays below "
            f"{mm:g} mm from t = {tc:.2f} s, NTSM's from t = {tn:.2f} s. NTSM's convergence is the finite-time "
            "one, but only for the unsaturated law: during the approach NTSM's duties were at the limit on "
            f"{_pct(an.get('saturated_fraction', 0.0))} of cycles and CSM's on "
            f"{_pct(ac.get('saturated_fraction', 0.0))}, so the drive's limit and how the saturation shares it "
            "among the three axes, not the sliding surface's convergence rate, set how fast either law closes it.")
    failed = [(claim, v) for claim, _t, v in results if v not in ("holds", "not evaluated")]
    for claim, v in failed:
        if "-peak-" not in claim.key or tn is None or tc is None:
            continue
        axis = "y_m" if claim.key.endswith("-y") else "psi_rad"
        times = [((m.get("truth") or {}).get("peak_time_s") or m.get("peak_time_s") or {}).get(axis)
                 for m in (n, c)]
        sat_start = min(float(an.get("saturated_fraction", 0.0)), float(ac.get("saturated_fraction", 0.0)))
        if all(x is not None for x in times) and times[0] <= tn and times[1] <= tc and sat_start >= SATURATED_MOOT:
            out.append(
                f"{claim.figure}, **{v}**: both peaks come before the law has closed the start's error (NTSM's at "
                f"t = {times[0]:.2f} s, CSM's at t = {times[1]:.2f} s), while the duties were at the limit on "
                f"{_pct(an.get('saturated_fraction', 0.0))} and {_pct(ac.get('saturated_fraction', 0.0))} of "
                "cycles: the peaks are set by the saturated drive more than by either law.")
    dr_verdict = {claim.key: v for claim, _t, v in (dead_reckoned or ())}
    drift_n, drift_c = ((m.get("truth") or {}).get("dead_reckoning_drift_m") for m in (n, c))
    drift_failed = [(claim, v) for claim, v in failed if dr_verdict.get(claim.key) == "holds"
                    and ("-ss-" in claim.key or claim.key.endswith("-precision"))]
    if drift_failed and drift_n is not None and drift_c is not None:
        figs = ", ".join(f"{claim.figure} (**{v}**)" for claim, v in drift_failed)
        out.append(
            f"{figs}: on the dead-reckoned pose, the one the firmware controls, the claim holds; on the true pose "
            f"it does not, because by the end of the run the dead reckoning has drifted {1e3 * drift_n:.3g} mm "
            f"(NTSM's run) and {1e3 * drift_c:.3g} mm (CSM's) from the true position. That drift, from slip and "
            "the rollers' contact, is the same for both laws and much larger than the tracking error either "
            "controls, so the true errors compare the dead reckoning more than the laws.")
    for claim, v in failed:
        if not ("-ss-" in claim.key or claim.key.endswith("-precision")):
            continue
        ssn, ssc = an.get("steady_saturated_fraction"), ac.get("steady_saturated_fraction")
        if ssn is not None and ssc is not None and max(ssn, ssc) >= SATURATED_MOOT:
            out.append(
                f"{claim.figure}, **{v}**: in the steady state NTSM's duties were at the limit on {_pct(ssn)} of "
                f"cycles and CSM's on {_pct(ssc)}. A law held at the limit cannot show the precision its gains "
                "would give: the comparison is between two saturated drives more than between two laws.")
            break
    return out


def design_explanation(title: str, runs: Mapping[str, Mapping[str, Any]], rationale: str,
                       seed_span_m: tuple[float, float] | None = None) -> str | None:
    """A sentence when a design study's non-default variant (any but the first) beats the default on the true
    steady-state position RMS by more than :data:`MIN_RELATIVE_DIFFERENCE`: why the default stays.

    Parameters
    ----------
    title : str
        What the study varies, for the sentence ("saturation").
    runs : Mapping
        ``{variant: metrics}``, the default first.
    rationale : str
        Why the default was chosen, as a clause ("it keeps the commanded direction").
    seed_span_m : (float, float), optional
        The same case and law's steady-state position RMS across the seed study [m], min and max.
    """
    names = list(runs)
    if len(names) < 2:
        return None

    def err(m: Mapping[str, Any]) -> float | None:
        tr = m.get("truth") or {}
        v = tr.get("steady_state_position_rms_m", m.get("steady_state_position_rms_m"))
        return None if v is None else float(v)

    base = err(runs[names[0]])
    if base is None:
        return None
    scored = [(k, err(runs[k])) for k in names[1:]]
    better = [(k, v) for k, v in scored if v is not None and v < (1.0 - MIN_RELATIVE_DIFFERENCE) * base]
    if not better:
        return None
    k, v = min(better, key=lambda kv: kv[1])
    text = (f"Here `{k}` beats the default `{names[0]}` ({1e3 * v:.3g} mm against {1e3 * base:.3g} mm, true "
            f"steady-state position RMS). The default stays: {rationale}. This is one run (seed 0)")
    dr_base, dr_k = (runs[x].get("steady_state_position_rms_m") for x in (names[0], k))
    if seed_span_m is not None and dr_base is not None and dr_k is not None:
        diff = abs(float(dr_base) - float(dr_k))
        text += (f"; across the seed study the default's dead-reckoned error on the same case spans "
                 f"{1e3 * seed_span_m[0]:.3g}-{1e3 * seed_span_m[1]:.3g} mm, and the two variants' dead-reckoned "
                 f"errors differ by {1e3 * diff:.2g} mm, "
                 + ("within that spread" if diff <= seed_span_m[1] - seed_span_m[0] else "beyond that spread"))
    sat_base, sat_k = (runs[x].get("saturated_fraction") for x in (names[0], k))
    if sat_base is not None and sat_k is not None:
        text += (f"; both ran at the drive's limit on most cycles ({_pct(sat_base)} and {_pct(sat_k)}), where the "
                 "law's analysis, which assumes an unsaturated drive, does not say which is better"
                 if min(sat_base, sat_k) >= SATURATED_MOOT else "")
    return text + "."


# --- the paired judgement: each claim on many seeds ------------------------------------------------------
# The verdicts above judge one run. A claim about a control law is judged here on many randomised seeds, each
# seed run with both laws (the same world, the same disturbance: a paired comparison), on a figure taken in the
# window the claim names (metrics.windowed_metrics). The verdict follows from a bootstrap interval of the median
# NTSM/CSM ratio, and what could decide it instead of the law (saturation, drift, a peak that is the end of a
# ramp) is shown beside it.

#: Resamples of the bootstrap (percentile method) and its seed: the interval is reproducible to the bit.
BOOTSTRAP_RESAMPLES = 2000
BOOTSTRAP_SEED = 0
#: The interval's coverage.
CONFIDENCE = 0.95
#: A start-up peak this close to the start-up window's end [s] is the end of a ramp, not a transient.
EDGE_S = 0.02

JUDGED_VERDICTS = ("holds", "does not hold", "undecided", "not evaluated")


@dataclass(frozen=True)
class Window:
    """A part of a run a claim is about, in seconds from the run's first row.

    Attributes
    ----------
    t_from_s, t_to_s : float
        The window [s].
    why : str
        Why these bounds, in words, for the report.
    """

    t_from_s: float
    t_to_s: float
    why: str

    def scaled(self, factor: float) -> "Window":
        """The window with both bounds times ``factor`` (a shortened run: ``reproduce --quick``)."""
        return Window(self.t_from_s * factor, self.t_to_s * factor, self.why + f" (scaled x{factor:.3g})")

    @property
    def bounds_s(self) -> tuple[float, float]:
        return (self.t_from_s, self.t_to_s)


#: The declared windows of each case [s from the run's start] (``start-up`` for peaks, ``steady`` for steady
#: errors). Both cases start with the error the law must close: Case 1 starts on the path at rest while the
#: reference moves at 0.25 m/s; Case 2 starts (0.1, 0.1) m off the circle, which both laws close within about
#: 0.5-1 s in both worlds (the true error is below 10 mm by t = 1 s, seed 0). The steady windows are the last
#: half of the paper's runs, 9 s (Sec. 4.1) and this project's 15 s.
WINDOWS: Mapping[str, Mapping[str, Window]] = {
    "lateral": {
        "start-up": Window(0.0, 1.0, "the first second: the paper's \"very beginning\" of Fig. 5(b)"),
        "steady": Window(4.5, 9.0, "the last half of the paper's 9 s run"),
    },
    "circle": {
        "start-up": Window(0.0, 1.0, "the straight-line approach of the 0.14 m initial offset, closed within "
                                     "about 1 s"),
        "steady": Window(7.5, 15.0, "the last half of the 15 s lap"),
    },
}


@dataclass(frozen=True)
class Statistic:
    """What a judged claim reads from one run's :func:`~mwomr.tools.runs.metrics.windowed_metrics`.

    Attributes
    ----------
    kind : {"startup_peak", "steady", "control"}
        The start-up peak |e| on ``axis``; a steady figure (``field`` of :func:`~mwomr.tools.runs.metrics.drift_fit`)
        on ``axis``; or a control figure (``field`` of the windowed metrics, e.g. ``steady_control_tv_per_s``).
    axis : str
        "x_m", "y_m" or "psi_rad" (not for "control").
    field : str
        See ``kind``.
    unit : {"mm", "deg", ""}
        How the report writes the values.
    """

    kind: str
    axis: str = ""
    field: str = ""
    unit: str = ""


@dataclass(frozen=True)
class JudgedClaim:
    """A claim of the paper judged on paired seeds.

    Attributes
    ----------
    key, case, figure, description, paper : str
        As :class:`PaperClaim`'s.
    statistic : Statistic
        The figure compared, NTSM's over CSM's on each seed.
    holds_if : {"below", "above"}
        The claim holds when the NTSM/CSM ratio is below 1 (NTSM smaller) or above 1 (NTSM larger).
    window : {"start-up", "steady"}
        The window of :data:`WINDOWS` the statistic is taken in.
    paper_ntsm : float, optional
        The paper's value for NTSM in SI units, shown beside the simulated median (not judged: the paper does
        not give its robot's dimensions or drive).
    """

    key: str
    case: str
    figure: str
    description: str
    paper: str
    statistic: Statistic
    holds_if: str
    window: str
    paper_ntsm: float | None = None


_TV = Statistic("control", field="steady_control_tv_per_s", unit="1/s")

JUDGED_CLAIMS: tuple[JudgedClaim, ...] = (
    JudgedClaim("lateral-ss-x", "lateral", "Fig. 5(a)", "Steady-state X error smaller with NTSM",
                "20 mm NTSM vs 44 mm CSM (ratio 0.45)", Statistic("steady", "x_m", "rms_detrended", "mm"),
                "below", "steady", 0.020),
    JudgedClaim("lateral-peak-y", "lateral", "Fig. 5(b)", "NTSM's peak Y error at the start is bigger than CSM's",
                "about 8 mm NTSM, bigger than CSM's", Statistic("startup_peak", "y_m", unit="mm"), "above",
                "start-up", 0.008),
    JudgedClaim("lateral-peak-psi", "lateral", "Fig. 5(c)", "Peak orientation error smaller with NTSM",
                "0.5 deg CSM vs about -0.3 deg NTSM", Statistic("startup_peak", "psi_rad", unit="deg"), "below",
                "start-up", math.radians(0.3)),
    JudgedClaim("lateral-chatter", "lateral", "Fig. 6", "NTSM's control inputs chatter more than CSM's",
                "NTSM chatters more (shown)", _TV, "above", "steady"),
    JudgedClaim("circle-peak-psi", "circle", "Fig. 8(c)", "Peak orientation error smaller with NTSM",
                "9 deg CSM vs 7 deg NTSM (ratio 0.78)", Statistic("startup_peak", "psi_rad", unit="deg"), "below",
                "start-up", math.radians(7.0)),
    JudgedClaim("circle-ss-psi", "circle", "Fig. 8(c)", "Steady-state orientation error smaller with NTSM",
                "about 4 deg CSM vs 2 deg NTSM (ratio 0.5)", Statistic("steady", "psi_rad", "rms_detrended", "deg"),
                "below", "steady", math.radians(2.0)),
    JudgedClaim("circle-ss-x", "circle", "Fig. 8(a)", "Steady-state X error smaller with NTSM",
                "smaller with NTSM (shown)", Statistic("steady", "x_m", "rms_detrended", "mm"), "below", "steady"),
    JudgedClaim("circle-ss-y", "circle", "Fig. 8(b)", "Steady-state Y error smaller with NTSM",
                "smaller with NTSM (shown)", Statistic("steady", "y_m", "rms_detrended", "mm"), "below", "steady"),
    JudgedClaim("circle-chatter", "circle", "Fig. 9", "NTSM's control inputs chatter more than CSM's",
                "NTSM chatters more (shown)", _TV, "above", "steady"),
)


def bootstrap_median_ci(x: Sequence[float], n_resamples: int = BOOTSTRAP_RESAMPLES, seed: int = BOOTSTRAP_SEED,
                        level: float = CONFIDENCE) -> tuple[float, float, float]:
    """The median of ``x`` and a percentile-bootstrap interval of it.

    Parameters
    ----------
    x : sequence of float
        The sample (finite values; at least one).
    n_resamples : int
        Bootstrap resamples, each ``len(x)`` draws with replacement.
    seed : int
        Seed of the resampling (numpy PCG64): the same sample and seed give the same interval.
    level : float
        Coverage in (0, 1).

    Returns
    -------
    (median, low, high)
    """
    import numpy as np

    a = np.asarray(x, dtype=float)
    if a.ndim != 1 or a.size == 0 or not np.isfinite(a).all():
        raise ValueError(f"bootstrap_median_ci: need a 1-D sample of finite values, got {a.tolist()!r}")
    if not 0.0 < level < 1.0 or n_resamples < 1:
        raise ValueError(f"bootstrap_median_ci: level = {level} must be in (0, 1), n_resamples = {n_resamples} >= 1")
    rng = np.random.Generator(np.random.PCG64(seed))
    idx = rng.integers(0, a.size, size=(n_resamples, a.size))
    meds = np.median(a[idx], axis=1)
    lo, hi = np.quantile(meds, [(1.0 - level) / 2.0, (1.0 + level) / 2.0])
    med = float(np.median(a))
    return med, float(lo), float(hi)


def interval_verdict(low: float, high: float, holds_if: str) -> str:
    """The verdict an interval of the NTSM/CSM ratio gives: "holds" when it lies wholly on the claimed side of
    1, "does not hold" when wholly on the other side, "undecided" when it contains 1."""
    if holds_if not in ("below", "above"):
        raise ValueError(f"holds_if = {holds_if!r}: must be 'below' or 'above'")
    if high < 1.0:
        return "holds" if holds_if == "below" else "does not hold"
    if low > 1.0:
        return "holds" if holds_if == "above" else "does not hold"
    return "undecided"


def claim_value(claim: JudgedClaim, wm: Mapping[str, Any] | None, pose: str = "true") -> float | None:
    """The claim's statistic on one run's windowed metrics, as a magnitude in SI units; None where missing.

    ``pose`` "true" reads the true-pose errors, "dead_reckoned" the firmware's own (a control figure is the same
    for both)."""
    if wm is None:
        return None
    st = claim.statistic
    if st.kind == "control":
        v = wm.get(st.field)
    else:
        block = (wm.get("poses") or {}).get(pose)
        if not block:
            return None
        if st.kind == "startup_peak":
            v = (block.get("startup_peak") or {}).get(st.axis)
        elif st.kind == "steady":
            v = ((block.get("steady") or {}).get(st.axis) or {}).get(st.field)
        else:
            raise ValueError(f"{claim.key}: unknown statistic kind {st.kind!r}")
    return None if v is None or not math.isfinite(float(v)) else abs(float(v))


@dataclass(frozen=True)
class Judgement:
    """A judged claim's result over the paired seeds (:func:`evaluate_judged`)."""

    claim: JudgedClaim
    pose: str
    seeds: int  # pairs with both values
    ratios: tuple[float, ...]  # NTSM/CSM per seed, in seed order
    median: float | None
    low: float | None
    high: float | None
    share_holding: float | None  # share of seeds whose ratio is on the claimed side of 1
    verdict: str
    ntsm_median: float | None  # the statistic's median per law, SI
    csm_median: float | None
    confounders: Mapping[str, Any]
    note: str = ""


def _median(xs: Sequence[float | None]) -> float | None:
    v = [float(x) for x in xs if x is not None and math.isfinite(float(x))]
    if not v:
        return None
    v.sort()
    n = len(v)
    return v[n // 2] if n % 2 else 0.5 * (v[n // 2 - 1] + v[n // 2])


def _confounders(claim: JudgedClaim, pairs: Sequence[tuple[Mapping[str, Any], Mapping[str, Any]]],
                 pose: str) -> dict[str, Any]:
    """What could decide the claim instead of the law, per law as medians over the seeds: the saturated share in
    the claim's window, the steady drift rate on the claim's axis, and for a start-up peak how many seeds have it
    at the window's end (the end of a ramp, not a transient)."""
    win = "steady" if claim.window == "steady" else "startup"
    out: dict[str, Any] = {}
    for i, law in enumerate(("ntsm", "csm")):
        out[f"{law}_saturated"] = _median([(p[i] or {}).get(f"{win}_saturated_fraction") for p in pairs])
        axis = claim.statistic.axis
        if axis:
            out[f"{law}_drift_rate_per_s"] = _median(
                [((((p[i] or {}).get("poses") or {}).get(pose) or {}).get("steady", {}).get(axis) or {})
                 .get("rate_per_s") for p in pairs])
        if claim.statistic.kind == "startup_peak":
            edge = 0
            for p in pairs:
                wm = p[i] or {}
                t = (((wm.get("poses") or {}).get(pose) or {}).get("startup_peak_time_s") or {}).get(axis)
                if t is not None and float(t) >= float(wm.get("startup_s", [0.0, 0.0])[1]) - EDGE_S:
                    edge += 1
            out[f"{law}_peak_at_window_end"] = edge
    return out


def evaluate_judged(claim: JudgedClaim, pairs: Sequence[tuple[Mapping[str, Any] | None, Mapping[str, Any] | None]],
                    pose: str = "true", n_resamples: int = BOOTSTRAP_RESAMPLES,
                    seed: int = BOOTSTRAP_SEED) -> Judgement:
    """Judge one claim on paired runs: per seed, NTSM's statistic over CSM's; their median with a bootstrap
    interval; the share of seeds on the claimed side; the verdict from the interval (:func:`interval_verdict`).

    Parameters
    ----------
    claim : JudgedClaim
        The claim.
    pairs : sequence of (ntsm windowed metrics, csm windowed metrics)
        One pair per seed, both laws on the same seed (:func:`~mwomr.tools.runs.metrics.windowed_metrics`).
    pose : {"true", "dead_reckoned"}
        Which pose the errors are read from.
    n_resamples, seed : int
        The bootstrap's (:func:`bootstrap_median_ci`).

    Returns
    -------
    Judgement
        "not evaluated" (with a note) for fewer than 2 seeds with both values, or a CSM value of 0.
    """
    if pose not in ("true", "dead_reckoned"):
        raise ValueError(f"pose = {pose!r}: must be 'true' or 'dead_reckoned'")
    ratios: list[float] = []
    vn: list[float | None] = []
    vc: list[float | None] = []
    for n, c in pairs:
        a, b = claim_value(claim, n, pose), claim_value(claim, c, pose)
        vn.append(a)
        vc.append(b)
        if a is not None and b is not None and b > 0.0:
            ratios.append(a / b)
    conf = _confounders(claim, [(n or {}, c or {}) for n, c in pairs], pose)
    if len(ratios) < 2:
        return Judgement(claim, pose, len(ratios), tuple(ratios), None, None, None, None, "not evaluated",
                         _median(vn), _median(vc), conf,
                         note=f"{len(ratios)} of {len(pairs)} seeds have both laws' value in the window")
    med, lo, hi = bootstrap_median_ci(ratios, n_resamples, seed)
    side = [(r < 1.0) if claim.holds_if == "below" else (r > 1.0) for r in ratios]
    return Judgement(claim, pose, len(ratios), tuple(ratios), med, lo, hi, sum(side) / len(side),
                     interval_verdict(lo, hi, claim.holds_if), _median(vn), _median(vc), conf)


def judge_case(case: str, runs: Mapping[int, Mapping[str, Mapping[str, Any]]],
               pose: str = "true") -> list[Judgement]:
    """Every judged claim of ``case`` on ``{seed: {law: windowed metrics}}`` (seeds in ascending order)."""
    pairs = [(runs[s].get("ntsm"), runs[s].get("csm")) for s in sorted(runs)]
    return [evaluate_judged(c, pairs, pose) for c in JUDGED_CLAIMS if c.case == case]


def case_windows(scenario: str, duration_s: float | None, cfg: Config) -> tuple[tuple[float, float],
                                                                                tuple[float, float]]:
    """The declared start-up and steady windows of ``scenario`` [s] (:data:`WINDOWS`); for a shortened run
    (``--quick``) scaled by its duration over the scenario's."""
    from ...firmware.references import make_reference

    w = WINDOWS[scenario]
    if duration_s is None:
        return w["start-up"].bounds_s, w["steady"].bounds_s
    k = float(duration_s) / float(make_reference(scenario, cfg).duration_s)
    return w["start-up"].scaled(k).bounds_s, w["steady"].scaled(k).bounds_s
