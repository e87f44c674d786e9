"""Figures of ``mwomr sweep``: box plots of the distributions and the lambda-p/q trade-off.

Drawn on :class:`matplotlib.figure.Figure` objects with an Agg canvas, as :mod:`.plots` does; controllers keep
their colours (NTSM blue, CSM orange, ntsm-smooth green).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Any, Mapping

import numpy as np

if TYPE_CHECKING:
    from matplotlib.figure import Figure

from ..runs.plots import controller_label

TITLES = {"lateral": "Case 1: lateral", "circle": "Case 2: circle"}
_COLOURS = {"ntsm": "C0", "csm": "C1", "ntsm-smooth": "C2"}
_DPI = 120


def _figure(w: float, h: float) -> Figure:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w, h), dpi=_DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _save(fig: Figure, path: Path | str) -> Path:
    """Write ``fig`` as a PNG at ``path`` (its folder made), at the house's resolution."""
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=_DPI)
    return out


def _positive(x: Any) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    out: np.ndarray = a[np.isfinite(a) & (a > 0)]
    return out


def _plain_ticks(ax: Any, log: bool) -> None:
    """Tick labels as plain numbers ("1010", "0.5"), not "1.01x10^3"; minor ticks labelled too on a log axis
    that spans less than a decade (else it would show one label or none)."""
    from matplotlib.ticker import FuncFormatter, LogLocator

    fmt = FuncFormatter(lambda v, _pos: f"{v:g}")
    ax.yaxis.set_major_formatter(fmt)
    if log:
        lo, hi = ax.get_ylim()
        if hi / max(lo, 1e-300) < 10.0:
            ax.yaxis.set_minor_locator(LogLocator(subs=(1.0, 1.5, 2.0, 3.0, 5.0, 7.0)))
            ax.yaxis.set_minor_formatter(fmt)
        else:
            ax.yaxis.set_minor_formatter(FuncFormatter(lambda _v, _pos: ""))


def plot_boxes(summary: Mapping[str, Any], path: Path) -> Path:
    """One row per case: steady-state position error [mm] and control TV [1/s] per controller.

    Boxes span the quartiles, whiskers the 5th to 95th percentiles; dots beyond them are single runs; each box's
    median line has its law's colour (black edge). Control TV is on a linear scale: its laws differ by a few
    tens of percent (NTSM against CSM), which a log scale flattens; each panel's title gives the medians' ratio
    to CSM. The position error goes on a log scale only where the draws span more than a factor 30 (faulted runs
    among them), with plain tick labels.
    """
    cases = list(summary["cases"])
    fig = _figure(11.0, 3.8 * max(1, len(cases)) + 0.6)
    axes = np.atleast_2d(fig.subplots(len(cases), 2, squeeze=False))
    for row, case in zip(axes, cases):
        runs = summary["cases"][case]["runs"]
        ctrls = list(runs)
        for ax, key, scale, label in ((row[0], "steady_state_position_rms_m", 1e3, "steady-state position error [mm]"),
                                      (row[1], "control_tv_per_s", 1.0, "control total variation [1/s]")):
            data = [_positive(runs[c][key]) * scale for c in ctrls]
            bp = ax.boxplot(data, whis=(5, 95), patch_artist=True, showfliers=True,
                            flierprops={"markersize": 2, "alpha": 0.5})
            for patch, median, c in zip(bp["boxes"], bp["medians"], ctrls):
                colour = _COLOURS.get(c, "C3")
                patch.set_facecolor(colour)
                patch.set_alpha(0.45)
                median.set_color(colour)
                median.set_linewidth(2.2)
                median.set_path_effects(_edge())
            faults = [100.0 * float(np.mean(runs[c]["faulted"])) for c in ctrls]
            ax.set_xticks(range(1, len(ctrls) + 1),
                          [f"{controller_label(c)}\n{f:.1f} % faulted" for c, f in zip(ctrls, faults)])
            values = np.concatenate([d for d in data if d.size]) if any(d.size for d in data) else np.empty(0)
            log = key != "control_tv_per_s" and values.size > 0 and np.percentile(values, 95) > 30 * max(
                np.percentile(values, 5), 1e-300)
            if log:
                ax.set_yscale("log")
            else:
                ax.set_ylim(bottom=0.0)
            _plain_ticks(ax, log)
            ax.set_ylabel(label)
            ax.grid(True, axis="y", which="both", alpha=0.3)
        row[0].set_title(f"{TITLES.get(case, case)}: position error")
        row[1].set_title(f"{TITLES.get(case, case)}: chattering" + _median_ratios(runs, "control_tv_per_s"))
    n = summary["spec"]["runs"]
    fig.suptitle(f"Monte Carlo sweep: {n} draws per case (boxes: quartiles; whiskers: 5th-95th percentile; "
                 "bar: median)")
    return _save(fig, path)


def _edge() -> list[Any]:
    from matplotlib import patheffects

    return [patheffects.Stroke(linewidth=3.4, foreground="k"), patheffects.Normal()]


def _median_ratios(runs: Mapping[str, Any], key: str) -> str:
    """", median / CSM's: NTSM 1.06, NTSM-smooth 0.03" (empty without a CSM run)."""
    if "csm" not in runs:
        return ""
    base = np.median(_positive(runs["csm"][key])) if _positive(runs["csm"][key]).size else math.nan
    parts = []
    for c in runs:
        v = _positive(runs[c][key])
        if c != "csm" and v.size and math.isfinite(base) and base > 0:
            parts.append(f"{controller_label(c)} {np.median(v) / base:.2f}")
    return ("\nmedian / CSM's median: " + ", ".join(parts)) if parts else ""


def plot_tradeoff(summary: Mapping[str, Any], path: Path) -> Path:
    """Tracking error against chattering over the lambda x p/q grid (p50 over the draws of each point).

    One panel per controller, log-log; one line per p/q through increasing lambda (the marker grows with
    lambda, and each point of the largest p/q is labelled with its lambda). CSM's p50 from the main sweep of the
    same case is the star on the NTSM panel.
    """
    tr = summary["tradeoff"]
    pts = tr["points"]
    ctrls = [c for c in ("ntsm", "ntsm-smooth") if any(p["controller"] == c for p in pts)]
    ctrls += sorted({p["controller"] for p in pts} - set(ctrls))
    fig = _figure(5.5 * len(ctrls) + 1.0, 5.2)
    axes = np.atleast_1d(fig.subplots(1, len(ctrls), squeeze=False)[0])
    pqs = sorted({(p["p"], p["q"]) for p in pts}, key=lambda pq: pq[0] / pq[1])
    markers = "osD^v<>"
    csm = summary["cases"].get(tr["case"], {}).get("table", {}).get("csm")
    for ax, ctrl in zip(axes, ctrls):
        for k, (p_, q_) in enumerate(pqs):
            sel = sorted((p for p in pts if p["controller"] == ctrl and (p["p"], p["q"]) == (p_, q_)),
                         key=lambda p: p["lambda"])
            xs = [p["tv_p50_per_s"] for p in sel]
            ys = [1e3 * p["error_p50_m"] if p["error_p50_m"] is not None else math.nan for p in sel]
            colour = f"C{k + 3}"
            ax.plot(xs, ys, color=colour, lw=1.0, alpha=0.8, label=f"p/q = {p_}/{q_}",
                    marker=markers[k % len(markers)], ms=3)
            for p, x, y in zip(sel, xs, ys):
                ax.plot([x], [y], marker=markers[k % len(markers)], color=colour,
                        ms=3 + 2.5 * math.log2(1 + 2 * p["lambda"]), ls="none", alpha=0.8)
                if (p_, q_) == pqs[-1]:
                    ax.annotate(f"λ={p['lambda']:g}", (x, y), textcoords="offset points", xytext=(5, -3),
                                fontsize="x-small")
        if ctrl == "ntsm" and csm:
            ax.plot([csm["control_tv_per_s"]["p50"]], [1e3 * csm["steady_state_position_rms_m"]["p50"]],
                    marker="*", ms=14, color=_COLOURS["csm"], ls="none", label="CSM (p50, main sweep)")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("control total variation, p50 [1/s]")
        ax.set_ylabel("steady-state position error, p50 [mm]")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize="x-small", loc="best")
        ax.set_title(controller_label(ctrl))
    fig.suptitle(f"{TITLES.get(tr['case'], tr['case'])}: λ and p/q against tracking error and chattering "
                 "(Section 3.2; marker size grows with λ)")
    return _save(fig, path)
