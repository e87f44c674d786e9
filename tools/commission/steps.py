"""The commissioning steps, registered by name in the order they run: identify -> limits -> gains -> verify.

Each step is a function of a :class:`StepContext` that returns a :class:`StepResult`, ``(overrides, evidence,
summary_lines)``: the configuration overrides it contributes to ``robot.toml`` (section -> key -> value), what it
measured or decided (JSON-able), and the lines a person reads. A step reads what the earlier ones found from
``ctx.cfg`` (every earlier step's overrides applied) and ``ctx.evidence``; a step run alone (``--steps gains``)
takes those values from the ``--config`` file instead (a robot.toml written before), and says so.

The odometry step (after ``identify``, before the gains, so that the verification runs on the calibrated dead
reckoning) calls :func:`mwomr.tools.commission.odometry.calibrate_odometry` with the beacon method by default
(``--odometry-method hand`` with ``--odometry-measured FILE`` for poses measured by hand, docs/odometry.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable, NamedTuple

import numpy as np

from ...firmware.config import AUTO, Config
from ...firmware.rt.loop import F_SATURATED
from ...firmware.rt.telemetry import COL
from ..runs.feasibility import Limits, largest_speed_mps, limits_of, required
from .design import (ERROR_SCALE_M, FEEDBACK_SHARE, MIN_REACHING_MPS, SWITCHING_MARGIN, DesignError,
                     design_gains, drive_limits)


class StepResult(NamedTuple):
    """What a step gives: its overrides (section -> key -> value), its evidence (JSON-able) and summary lines."""

    overrides: dict[str, dict[str, Any]]
    evidence: dict[str, Any]
    summary_lines: list[str]


@dataclass
class StepContext:
    """What a step sees: the configuration so far, the HAL and world to use, and the earlier steps' evidence."""

    cfg: Config
    hal: str = "loopback"
    plant: str | None = None
    seed: int = 0
    evidence: dict[str, Any] = field(default_factory=dict)
    progress: Callable[[str], None] | None = None
    options: dict[str, Any] = field(default_factory=dict)  # design choices (CommissionOptions' fields)
    #: The design paths: the scenarios whose references the gains are designed for and verified on.
    scenarios: tuple[str, ...] = ("lateral", "circle")
    #: ``hal_factory(cfg)`` builds the identification's HAL instead of the registry's ``hal`` (tests inject the
    #: fake FPGA, as ``mwomr identify`` and ``mwomr check`` take one).
    hal_factory: Callable[[Config], Any] | None = None

    def say(self, text: str) -> None:
        if self.progress is not None:
            self.progress(text)


class CommissionError(RuntimeError):
    """A step cannot go on (the HAL failed, the design does not fit the drive); the message is one line."""


def _identify(ctx: StepContext) -> StepResult:
    from ...hal import HalError
    from ..runs.identify import IdentifyAborted, identify, make_hal_for

    envelope = float(ctx.options.get("max_travel_m", 0.3))
    ctx.say(f"identify: open-loop excitation on hal {ctx.hal} inside a {envelope:g} m envelope")
    try:
        hal = ctx.hal_factory(ctx.cfg) if ctx.hal_factory is not None else make_hal_for(ctx.hal, ctx.cfg, ctx.seed,
                                                                                          False)
        res = identify(hal, max_travel_m=envelope)
    except (HalError, IdentifyAborted) as exc:
        raise CommissionError(f"identify: {exc}") from None
    f = res.fit
    ev = {k: v for k, v in res.to_dict().items()}
    over = {"robot": {"J0_Vs2_per_rad": f.J0, "b0_Vs_per_rad": f.b0, "d_bar_V": f.residual_max}}
    true = "" if res.true_max_travel_m is None else f" ({1e3 * res.true_max_travel_m:.0f} mm true)"
    lines = [f"identify: J0 = {f.J0:.4g} V*s^2/rad, b0 = {f.b0:.4g} V*s/rad, d_bar = {f.residual_max:.3g} V "
             f"(R^2 {f.r_squared:.4f}, residual RMS {f.residual_rms:.3g} V); farthest "
             f"{1e3 * res.max_travel_m:.0f} mm from the start{true}, envelope {envelope:g} m"]
    return StepResult(over, ev, lines)


def _path_voltage(cfg: Config, scenarios: tuple[str, ...]) -> tuple[float, dict[str, Any]]:
    reqs = {s: required(cfg, s) for s in scenarios}
    return max(r.peak_voltage_V for r in reqs.values()), {s: r.as_dict() for s, r in reqs.items()}


def _design(ctx: StepContext) -> tuple[Any, dict[str, Any]]:
    cfg = ctx.cfg
    rob = cfg.robot
    v_path, reqs = _path_voltage(cfg, ctx.scenarios)
    o = ctx.options
    cap = 2.0 * math.pi * float(cfg.estimator.bandwidth_hz) / 4.0  # a quarter of the speed estimator's bandwidth
    try:
        g = design_gains(float(rob.J0_Vs2_per_rad), float(rob.b0_Vs_per_rad), float(rob.d_bar_V),
                         float(cfg.drive.supply_voltage_V), float(rob.r_m), float(rob.a_m + rob.b_m), v_path,
                         p=int(cfg.ntsm.p), q=int(cfg.ntsm.q),
                         switching_margin=float(o.get("switching_margin", SWITCHING_MARGIN)),
                         drive_margin=float(o.get("drive_margin", 0.05)),
                         feedback_share=float(o.get("feedback_share", FEEDBACK_SHARE)),
                         error_scale_m=float(o.get("error_scale_m", ERROR_SCALE_M)), bandwidth_cap_rad_s=cap)
    except DesignError as exc:
        raise CommissionError(f"gains: {exc}") from None
    return g, reqs


def _source_note(ctx: StepContext) -> list[str]:
    if "identify" in ctx.evidence:
        return []
    return ["  (J0, b0, d_bar from the configuration: no identify step in this session)"]


def _limits(ctx: StepContext) -> StepResult:
    ctx.say("limits: the drive's limits from eq. 9 and the law's reserve")
    g, reqs = _design(ctx)
    rob = ctx.cfg.robot
    lim = drive_limits(float(rob.J0_Vs2_per_rad), float(rob.b0_Vs_per_rad), float(ctx.cfg.drive.supply_voltage_V),
                       g.reserve_V, float(ctx.options.get("drive_margin", 0.05)))
    over: dict[str, dict[str, Any]] = {"limits": {"max_wheel_speed_rad_s": lim.max_wheel_speed_rad_s,
                       "max_wheel_accel_rad_s2": lim.max_wheel_accel_rad_s2,
                       "voltage_reserve_V": lim.voltage_reserve_V}}
    choice = ctx.options.get("infeasible")
    if choice is not None:  # the user's choice for paths beyond these limits, written beside them
        over["preflight"] = {"infeasible": str(choice)}
    r = float(rob.r_m)
    table = ", ".join(f"{w:.1f} rad/s: {v:.2f} V" for w, v in lim.headroom_table)
    fits = what_fits(ctx.cfg, limits_of(ctx.cfg.replace(over)))  # what pre-flight will check against
    lines = [f"limits: top wheel speed {lim.top_speed_rad_s:.1f} rad/s at {lim.supply_V - lim.drive_margin_V:.3g} V "
             f"({lim.top_speed_rad_s * r:.2f} m/s of wheel rim); with the law's reserve of {lim.reserve_V:.2f} V a "
             f"reference may ask {lim.max_wheel_speed_rad_s:.1f} rad/s and {lim.max_wheel_accel_rad_s2:.0f} rad/s^2",
             f"  voltage headroom at speed (no reserve): {table}",
             "  paths that fit (the reference's demand within these limits): lateral up to "
             f"{fits['lateral_mps']:.3g} m/s; circle of radius "
             + ", ".join(f"{R:g} m up to {v:.3g} m/s" for R, v in fits["circle_mps_by_radius_m"].items()),
             _beyond_line(choice)] \
        + _source_note(ctx)
    return StepResult(over, {**lim.as_dict(), "design_paths": reqs, "fits": fits}, lines)


def _beyond_line(choice: Any) -> str:
    if choice == "time_scale":
        return ("  a faster path is slowed to fit them before the run ([preflight] infeasible = 'time_scale' in this "
                "file; `--infeasible refuse` on a run refuses it instead)")
    if choice == "refuse":
        return ("  a faster path is refused before the run ([preflight] infeasible = 'refuse' in this file; "
                "`--infeasible time_scale` on a run slows it to fit instead)")
    return ("  a faster path is refused before the run (preflight.infeasible = 'refuse', the default) or slowed to "
            "fit them (`--infeasible time_scale` on a run, or `mwomr commission --infeasible time_scale`)")


#: The circle radii [m] whose largest speed the limits step reports (Case 2 is 1 m; the range users try).
FIT_RADII_M = (0.3, 0.5, 1.0, 2.0)


def what_fits(cfg: Config, lim: Limits) -> dict[str, Any]:
    """The largest speeds the configured paths may have within ``lim``: Case 1's, and Case 2's circle at each
    radius of :data:`FIT_RADII_M` (:func:`~mwomr.tools.runs.feasibility.largest_speed_mps`)."""
    by_radius = {R: largest_speed_mps(cfg.replace({"reference": {"circle_radius_m": R}}), "circle", lim)
                 for R in FIT_RADII_M}
    return {"lateral_mps": largest_speed_mps(cfg, "lateral", lim), "circle_mps_by_radius_m": by_radius}


def _gains(ctx: StepContext) -> StepResult:
    ctx.say("gains: switching above d_bar, bandwidth within the voltage budget")
    g, reqs = _design(ctx)
    over = g.overrides()
    lines = [
        f"gains: B = N = ({g.B_xy_V:.3g} V, {g.B_xy_V:.3g} V, {g.B_psi_V_per_m:.3g} V/m): beta = {g.beta_V:.3g} V "
        f"against d_bar = {g.d_bar_V:.3g} V x (1 + {g.switching_margin:g}) = "
        f"{(1 + g.switching_margin) * g.d_bar_V:.3g} V ({g.guarantee} guarantee), at most {g.switching_peak_V:.2f} V "
        "on a wheel",
        f"  budget per wheel: paths {g.path_voltage_V:.2f} V, headroom {g.headroom_V:.2f} V, feedback "
        f"{g.feedback_budget_V:.2f} V at e_ref = {1e3 * g.error_scale_m:g} mm -> bandwidth {g.bandwidth_rad_s:.2f} "
        f"rad/s",
        f"  NTSM lambda = ({g.lambda_xy:.4g}, {g.lambda_xy:.4g}, {g.lambda_psi:.4g}), p/q = {g.p}/{g.q}; CSM "
        f"lambda_c = {g.lambda_c:.4g} 1/s; ntsm-smooth shares NTSM's; NTSM reaching speed "
        f"{g.reaching_speed_mps:.3g} m/s",
    ] + _source_note(ctx)
    if g.guarantee == "none":
        lines.append(f"  warning: the drive cannot carry a switching above d_bar on these paths: "
                     f"{g.switching_peak_V:.2f} V per wheel < (1 + {g.switching_margin:g}) x d_bar = "
                     f"{(1 + g.switching_margin) * g.d_bar_V:.2f} V; the design covers |d| < {g.beta_V:.2f} V in the "
                     "worst direction only (slow the design paths, or see verify)")
    if g.reaching_speed_mps < MIN_REACHING_MPS:
        lines.append(f"  warning: NTSM closes an offset at {g.reaching_speed_mps:.3g} m/s at most (below "
                     f"{MIN_REACHING_MPS:g} m/s): raise --error-scale-m or --switching-margin")
    return StepResult(over, {**g.as_dict(), "design_paths": reqs}, lines)


#: The laws the verify step runs on each design path (ntsm-smooth last: it is the extra one).
VERIFY_LAWS = ("ntsm", "csm", "ntsm-smooth")


def steady_saturated_share(tel: np.ndarray) -> float:
    """Share of the last half of the run's cycles (the metrics' steady state) with the saturated flag set."""
    t = tel[:, COL["t_s"]]
    half = t >= 0.5 * (t[0] + t[-1])
    flags = np.nan_to_num(tel[half, COL["flags"]], nan=0.0).astype(np.int64)
    return float(np.count_nonzero(flags & F_SATURATED)) / max(1, int(half.sum()))


def _verify(ctx: StepContext) -> StepResult:
    from ..runs.runner import run_case

    if ctx.hal != "loopback":
        return StepResult({}, {"skipped": f"verify runs in the simulated world (hal loopback), not on {ctx.hal}"},
                          [f"verify: skipped on hal {ctx.hal}: it runs the design in the simulated world "
                           "(--hal loopback --plant ...)"])
    laws = tuple(ctx.options.get("verify_laws", VERIFY_LAWS))
    ev: dict[str, Any] = {"plant": str(ctx.cfg.plant.model), "seed": ctx.seed, "runs": {}}
    lines = [f"verify: closed loop on the {ctx.cfg.plant.model} world, seed {ctx.seed} (steady state: the last half)"]
    worst = 0.0
    for scen in ctx.scenarios:
        for law in laws:
            ctx.say(f"verify: {scen}/{law}")
            res = run_case(ctx.cfg, scen, law, seed=ctx.seed, handle_signals=False,
                           duration_s=ctx.options.get("verify_duration_s"))
            tel = res.telemetry
            sat = steady_saturated_share(tel) if tel is not None else float("nan")
            m = res.metrics
            truth = m.get("truth") or {}
            rms = truth.get("steady_state_rms") or m["steady_state_rms"]
            row = {"final_state": res.final_state, "fault_reason": res.fault_reason,
                   "steady_saturated_share": sat, "saturated_share": m.get("saturated_fraction"),
                   "true_steady_rms": rms, "control_tv_per_s": m.get("control_tv_per_s"), "wall_s": res.wall_s}
            ev["runs"][f"{scen}/{law}"] = row
            if law == "ntsm":
                worst = max(worst, sat)
            lines.append(f"  {scen}/{law}: {res.final_state}, saturated on {100 * sat:.1f} % of steady cycles; "
                         f"true steady RMS x {1e3 * rms['x_m']:.2f} mm, y {1e3 * rms['y_m']:.2f} mm, psi "
                         f"{math.degrees(rms['psi_rad']):.3f} deg; control TV {m.get('control_tv_per_s') or 0:.3g}/s")
    ev["ntsm_worst_steady_saturated_share"] = worst
    return StepResult({}, ev, lines)


#: The odometry step's travel envelope [m] (tools/commission/odometry.py's own default).
DEFAULT_ODOMETRY_TRAVEL_M = 1.0


def _odometry(ctx: StepContext) -> StepResult:
    import sys

    from .odometry import OdometryAborted, _prompt, calibrate_odometry

    method = str(ctx.options.get("odometry_method", "beacons"))
    # The calibration's own envelope (1 m by default): its legs are 0.8 of it, and a scale's standard error
    # falls with the leg's length against the beacons' noise; identify's 0.3 m would leave 0.24 m legs.
    envelope = float(ctx.options.get("odometry_travel_m", DEFAULT_ODOMETRY_TRAVEL_M))
    # By hand on a simulated world the world's true pose is the tape measure (1 mm, 0.1 deg); on a robot the
    # end poses are asked for at the terminal.
    measured = _prompt if (method == "hand" and ctx.hal != "loopback" and sys.stdin.isatty()) else None
    ctx.say(f"odometry: {method} calibration on hal {ctx.hal} inside a {envelope:g} m envelope")
    try:
        over, ev, lines = calibrate_odometry(ctx.cfg, hal=ctx.hal, plant=ctx.plant, seed=ctx.seed, method=method,
                                             measured=measured, max_travel_m=envelope)
    except (OdometryAborted, ValueError) as exc:
        raise CommissionError(f"odometry: {exc}") from None
    return StepResult(over, ev, lines)


#: The steps by name, in the order they run (ORDER).
STEPS: dict[str, Callable[[StepContext], StepResult]] = {
    "identify": _identify,
    "odometry": _odometry,
    "limits": _limits,
    "gains": _gains,
    "verify": _verify,
}
ORDER: tuple[str, ...] = tuple(STEPS)


def uses_auto(cfg: Config, section: str, key: str) -> bool:
    """Whether ``section.key`` is 'auto' in ``cfg`` (not commissioned)."""
    return bool(getattr(getattr(cfg, section), key) == AUTO)
