"""The reality gap, attributed: which hardware effects bring the faithful world's figures to the paper's.

The paper measured its errors by dead reckoning (its section 3.4) and printed six hardware figures (Case 1's
steady X error, Case 2's peak and steady heading error, NTSM and CSM: :data:`mwomr.tools.runs.paper_hardware.
PAPER_FIGURES`). In the faithful (MuJoCo) world, with the drive's ideal hardware, the firmware tracks its own
dead-reckoned pose to about a hundredth of a millimetre. This study varies one hardware effect at a time from the
world's defaults, then combines the best values, and reports the six figures of each configuration the paper's
way (dead-reckoned) with the true-pose figures beside, and the factor to the paper's.

The effects (:data:`EFFECTS`), each through the parameter of the layer it belongs to:

* the loop period ``loop.period_s`` (firmware);
* the encoder resolution ``motor.encoder_counts_per_motor_rev`` (world; the firmware's ``encoder.counts_per_rev``
  follows it, as it does for any world: it knows its own encoder);
* an actuator delay ``plant.actuation_delay_cycles`` (world), stated in milliseconds (rounded to whole loop
  periods where combined with a longer period);
* a current-mode driver (the paper's drivers "convert the control input signals to current signals", its
  section 2) with a limited current-loop bandwidth, ``drivetrain.mode = "current"`` and
  ``drivetrain.current_loop_hz`` (world);
* the PWM resolution, steps per full duty = 40 MHz / f_pwm, through ``drive.pwm_frequency_hz`` (firmware: the FPGA
  quantises the compare register), with ``drivetrain.dead_time_us`` scaled so that the bridge's dead-time duty
  ``t_dead * f_pwm`` stays 0.02 and only the resolution changes;
* a dead band: the bridge's dead time ``drivetrain.dead_time_us`` (a duty error of ``t_dead * f_pwm`` against the
  current, dead band around zero current);
* stiction: the motor's Coulomb friction ``motor.coulomb_friction_Nm`` (MuJoCo's ``frictionloss``: it sticks).

Each configuration's firmware gets eq. 9's J0, b0 and d_bar from ``mwomr identify`` on that configuration's world
(a user commissions the hardware they have) where the effect changes what eq. 9 sees (the current-mode driver, the
dead band, stiction); the others keep the nominal world's identification, which they do not change. The gains are
the paper's throughout: this is the paper's experiment on other hardware, not a tuning.

The combinations: every effect at its best single value (the one with the lowest mean |log10 factor| over the six
figures), and the best two effects alone. The lowest-scoring configuration of all (alone or combined) is the preset
``configs/paper_hardware.toml``.

``python -m mwomr.tools.studies.reality_gap --write`` runs the full grid on seed 0 (each value of each effect
once, four 15 s runs a configuration, each distinct world identified once) and writes
``configs/paper_hardware_study.json``, the preset ``configs/paper_hardware.toml``, the study's block of
``docs/reality-gap.md`` (its tables) and the figure of each effect ``docs/img/reality_gap_<effect>.png``; the page
states the study's measured wall time and load (:data:`FULL_WALL_NOTE` is its round figure). ``--render``
rewrites the block, the preset and the figures from the committed JSON without a run. Without ``--write`` the
study prints its Markdown. ``--quick`` is the smoke test: each effect at its default and its last value only, 2 s
runs (the windows scale with it), one identification (the nominal world's) for all, no combination
(:data:`QUICK_WALL_NOTE`). ``--effects loop_period,delay``, ``--values`` and ``--duration-s`` restrict the grid
further.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

from ...firmware.config import Config, ConfigError
from ..runs import paper_hardware as ph
from ..runs.world_runs import faithful_config, identify_on_world

#: The MuJoCo world's bridge dead time and PWM carrier at their defaults (host_sim/params.toml, firmware/params.toml).
_DEAD_TIME_DUTY = 1.0e-6 * 20000.0
_FPGA_CLOCK_HZ = 40.0e6


@dataclass(frozen=True)
class Effect:
    """One hardware effect: its grid, the default of the world, and how a value becomes configuration."""

    name: str
    what: str  # words, with the parameter
    unit: str
    values: tuple[float, ...]
    default: float  # the world's value without the effect
    apply: Callable[[Config, float], Mapping[str, Any]]  # (configuration, value) -> overrides
    reidentify: bool  # the effect changes what eq. 9 sees: identify J0, b0, d_bar on its world


def _period(cfg: Config, ms: float) -> Mapping[str, Any]:
    return {"loop": {"period_s": ms * 1e-3}}


def _encoder(cfg: Config, counts_per_wheel_rev: float) -> Mapping[str, Any]:
    per_motor = counts_per_wheel_rev / float(cfg.gearbox.ratio)
    if abs(per_motor - round(per_motor)) > 1e-9:
        raise ConfigError("encoder resolution", counts_per_wheel_rev,
                          f"must be a whole number of counts per motor revolution (gear ratio {cfg.gearbox.ratio})")
    return {"motor": {"encoder_counts_per_motor_rev": int(round(per_motor))}}


def _delay(cfg: Config, ms: float) -> Mapping[str, Any]:
    # Rounded to whole loop periods (the plant delays by cycles): with a 20 ms loop, 5 ms is no delay at all; the
    # row's overrides say what ran.
    period_ms = float(cfg.loop.period_s) * 1e3
    return {"plant": {"actuation_delay_cycles": int(round(ms / period_ms))}}


def _current(cfg: Config, hz: float) -> Mapping[str, Any]:
    if hz <= 0.0:  # the default: the voltage-mode bridge
        return {"drivetrain": {"mode": "voltage"}}
    return {"drivetrain": {"mode": "current", "current_loop_hz": hz}}


def _pwm(cfg: Config, steps: float) -> Mapping[str, Any]:
    f = _FPGA_CLOCK_HZ / steps
    return {"drive": {"pwm_frequency_hz": f}, "drivetrain": {"dead_time_us": 1e6 * _DEAD_TIME_DUTY / f}}


def _dead_band(cfg: Config, duty: float) -> Mapping[str, Any]:
    return {"drivetrain": {"dead_time_us": 1e6 * duty / float(cfg.drive.pwm_frequency_hz)}}


def _stiction(cfg: Config, mnm: float) -> Mapping[str, Any]:
    return {"motor": {"coulomb_friction_Nm": mnm * 1e-3}}


EFFECTS: tuple[Effect, ...] = (
    Effect("loop_period", "loop period loop.period_s", "ms", (1.0, 2.0, 5.0, 10.0, 20.0), 1.0, _period, False),
    Effect("encoder", "encoder resolution (motor.encoder_counts_per_motor_rev x gear ratio)", "counts/wheel rev",
           (3200.0, 800.0, 200.0, 100.0), 3200.0, _encoder, False),
    Effect("delay", "actuator delay plant.actuation_delay_cycles x loop.period_s", "ms",
           (0.0, 2.0, 5.0, 10.0, 20.0), 0.0, _delay, False),
    Effect("current_driver", "current-mode driver, its loop bandwidth drivetrain.current_loop_hz (0 = voltage mode)",
           "Hz", (0.0, 2000.0, 200.0, 50.0, 20.0), 0.0, _current, True),
    Effect("pwm", "PWM resolution, steps per full duty = 40 MHz / drive.pwm_frequency_hz", "steps",
           (2000.0, 200.0, 40.0), 2000.0, _pwm, False),
    Effect("dead_band", "bridge dead band t_dead x f_pwm (drivetrain.dead_time_us)", "duty",
           (0.02, 0.1, 0.2, 0.3), 0.02, _dead_band, True),
    Effect("stiction", "motor Coulomb friction motor.coulomb_friction_Nm", "mN*m", (1.1, 3.3, 11.0, 33.0), 1.1,
           _stiction, True),
)
EFFECT = {e.name: e for e in EFFECTS}


def _merge(a: dict[str, Any], b: Mapping[str, Any]) -> dict[str, Any]:
    out = {k: dict(v) for k, v in a.items()}
    for sec, vals in b.items():
        out.setdefault(sec, {}).update(vals)
    return out


def overrides_for(base: Config, setting: Mapping[str, float]) -> dict[str, Any]:
    """The configuration overrides of ``{effect name: value}``, the loop period first (the delay is in time)."""
    names = sorted(setting, key=lambda n: (n != "loop_period", n))
    cfg, over = base, {}  # type: ignore[var-annotated]
    for n in names:
        o = EFFECT[n].apply(cfg, float(setting[n]))
        over = _merge(over, o)
        cfg = base.replace(over)
    return over


class Study:
    """Runs configurations of the world and remembers the identifications it made (one per distinct world)."""

    def __init__(self, base: Config, seed: int = 0, duration_s: float | None = None,
                 log: Callable[[str], None] | None = None, reidentify: bool = True) -> None:
        self.base = base
        self.reidentify = reidentify  # False (--quick): every world keeps the nominal world's identification
        self.seed = seed
        self.duration_s = duration_s
        self.log = log or (lambda s: None)
        self._ident: dict[str, Any] = {}
        self._measured: dict[str, dict[str, Any]] = {}

    def _identified(self, cfg: Config, key: str) -> Any:
        if key not in self._ident:
            t0 = time.perf_counter()
            self._ident[key] = identify_on_world(cfg, seed=self.seed)
            self.log(f"  identified ({key}) in {time.perf_counter() - t0:.1f} s")
        return self._ident[key]

    def config(self, setting: Mapping[str, float]) -> tuple[Config, dict[str, Any]]:
        """The firmware and world of ``setting``, identified as the module docstring says; and its overrides."""
        over = overrides_for(self.base, setting)
        world = self.base.replace(over)
        reid = {n: v for n, v in setting.items()
                if self.reidentify and EFFECT[n].reidentify and v != EFFECT[n].default}
        key = json.dumps(sorted(reid.items())) if reid else "nominal"
        ident_world = self.base.replace(overrides_for(self.base, reid)) if reid else self.base
        ident = self._identified(ident_world, key)
        return faithful_config(world, ident), {**over, **ident.overrides()}

    def measure(self, setting: Mapping[str, float]) -> dict[str, Any]:
        """The six figures of one configuration (:func:`mwomr.tools.runs.paper_hardware.run_figures`)."""
        cfg, over = self.config(setting)
        # An effect at the world's default is the same configuration as every other effect's default (its overrides
        # restate a default): the cache keys on the setting without its defaults, so it runs once.
        changed = {n: v for n, v in setting.items() if v != EFFECT[n].default}
        key = json.dumps(self.config(changed)[1] if changed != dict(setting) else over, sort_keys=True)
        if key not in self._measured:
            self._measured[key] = ph.run_figures(cfg, seed=self.seed, duration_s=self.duration_s)
            self.log(f"  {dict(setting)}: score {self._measured[key]['score']:.3f}, "
                     f"{self._measured[key]['wall_s']:.1f} s")
        return {"setting": dict(setting), "overrides": over, **self._measured[key]}


#: ``--quick``: each run lasts this long [s] (the windows scale with it), and each effect takes only its default and
#: its last value.
QUICK_DURATION_S = 2.0
#: --quick's measured wall time.
QUICK_WALL_NOTE = ("8 configurations and 1 identification, 61 s wall (11.3 s CPU) under nice -n 10 on 2 shared "
                   "cores, load average 8.4 before and after (2026-12-22 15:30-15:31 UTC)")
#: The full study's measured wall time, for --help (the page and the JSON carry the exact figure of the run that
#: made them).
FULL_WALL_NOTE = ("the full grid: 25 configurations and 12 identifications, 22.5 min measured at a load of 12-26 "
                  "on 2 cores (2026-12-22; that run also reran the nominal world once per effect)")


def quick_values(effect: Effect) -> tuple[float, ...]:
    """The quick grid of one effect: its default and its last (farthest) value."""
    return tuple(dict.fromkeys((effect.default, effect.values[-1])))


def effect_rows(study: Study, effect: Effect, values: Sequence[float] | None = None) -> list[dict[str, Any]]:
    """One effect alone, at each of its values (``values`` or its grid), every other effect at the world's default."""
    rows = []
    for v in (values if values is not None else effect.values):
        study.log(f"{effect.name} = {v:g} {effect.unit}")
        rows.append({"value": float(v), **study.measure({effect.name: float(v)})})
    return rows


def best_value(effect: Effect, rows: Sequence[Mapping[str, Any]]) -> tuple[float, float]:
    """The effect's value with the lowest score, and the score (ties: the first, nearest the world's default)."""
    best = min(rows, key=lambda r: float(r["score"]))
    return float(best["value"]), float(best["score"])


def combinations(per_effect: Mapping[str, Sequence[Mapping[str, Any]]]) -> list[tuple[str, dict[str, float]]]:
    """The combined settings to try: every effect at its best value (where that is not the default), and the two
    effects whose best values score lowest, alone together."""
    bests = []
    for name, rows in per_effect.items():
        e = EFFECT[name]
        v, s = best_value(e, rows)
        if v != e.default:
            bests.append((s, name, v))
    bests.sort()
    out: list[tuple[str, dict[str, float]]] = []
    if bests:
        out.append(("every effect at its best value", {n: v for _, n, v in bests}))
    if len(bests) > 2:
        out.append(("the two best effects", {n: v for _, n, v in bests[:2]}))
    return out


def run_study(base: Config, effects: Sequence[str] | None = None, values: Sequence[float] | None = None,
              seed: int = 0, duration_s: float | None = None, combine: bool = True,
              log: Callable[[str], None] | None = None, quick: bool = False) -> dict[str, Any]:
    """The whole study: each effect alone, then the combinations; the best configuration is ``best``.

    Parameters
    ----------
    base : Config
        The faithful world's configuration (``plant.model = "mujoco"``).
    effects : sequence of str, optional
        Names from :data:`EFFECTS` (default all).
    values : sequence of float, optional
        One grid for every effect named (for a single effect; default each effect's own grid).
    seed : int
        The world's seed.
    duration_s : float, optional
        Shorten every run (the windows scale with it).
    combine : bool
        Also run the combinations.
    quick : bool
        Each effect at :func:`quick_values` only (where ``values`` is not given), every world with the nominal
        world's identification (one identification in all: a smoke test of the study, not its evidence).

    Returns
    -------
    dict
        ``paper`` (the six figures), ``effects`` ``{name: {what, unit, default, rows}}``, ``combinations`` (rows
        with ``label``), ``best`` (the lowest-scoring row of all) and ``wall_s``.
    """
    t0 = time.perf_counter()
    study = Study(base, seed=seed, duration_s=duration_s, log=log, reidentify=not quick)
    names = list(effects) if effects else [e.name for e in EFFECTS]
    per: dict[str, list[dict[str, Any]]] = {}
    for n in names:
        per[n] = effect_rows(study, EFFECT[n], values if values is not None or not quick
                             else quick_values(EFFECT[n]))
    combos = []
    if combine:
        for label, setting in combinations(per):
            study.log(f"combination: {label}")
            combos.append({"label": label, **study.measure(setting)})
    every = [r for rows in per.values() for r in rows] + combos
    best = min(every, key=lambda r: float(r["score"]))
    return {
        "paper": [{"key": p.key, "case": p.case, "law": p.law, "figure": p.figure, "unit": p.unit,
                   "paper": p.paper, "source": p.source} for p in ph.PAPER_FIGURES],
        "seed": seed, "duration_s": duration_s, "configurations_run": len(study._measured),
        "identifications": len(study._ident),
        "effects": {n: {"what": EFFECT[n].what, "unit": EFFECT[n].unit, "default": EFFECT[n].default,
                        "reidentified": EFFECT[n].reidentify, "rows": per[n]} for n in names},
        "combinations": combos,
        "best": best,
        "closest": ph.closest(every),
        "wall_s": time.perf_counter() - t0,
    }


# -- output ----------------------------------------------------------------------------------------------------


def counts(doc: Mapping[str, Any]) -> tuple[int, int]:
    """How many configurations the study ran and how many worlds it identified: as :class:`Study` counted them, or
    for an output without the counts, recounted from its rows (distinct overrides)."""
    if "configurations_run" in doc:
        return int(doc["configurations_run"]), int(doc["identifications"])
    rows = [r for e in doc["effects"].values() for r in e["rows"]] + list(doc["combinations"])
    conf = {json.dumps(r["overrides"], sort_keys=True) for r in rows}
    ident = {json.dumps(sorted((n, v) for n, v in r["setting"].items()
                               if EFFECT[n].reidentify and v != EFFECT[n].default)) for r in rows}
    return len(conf), len(ident)


def _factor_cell(f: Mapping[str, Any]) -> str:
    x = f.get("factor")
    return "-" if x is None else (f"**{x:.2g}**" if ph.within(x) else f"{x:.2g}")


def factor_table(doc: Mapping[str, Any]) -> list[str]:
    """One row per configuration of the study (each effect alone at each value, then the combinations): the factor
    dead-reckoned / paper of each of the six figures (bold within a factor of 2; "-" where a run faulted before
    the window), the score, how many are within, and how the runs ended."""
    keys = [p["key"] for p in doc["paper"]]
    out = ["| configuration | " + " | ".join(keys) + " | score | within x2 | runs ended |",
           "|---|" + "---|" * (len(keys) + 3)]

    def row(label: str, r: Mapping[str, Any]) -> str:
        f = r["figures"]
        n = sum(1 for k in keys if ph.within(f[k].get("factor")))
        ended = "/".join(sorted({str(f[k].get("final_state")) for k in keys}))
        return (f"| {label} | " + " | ".join(_factor_cell(f[k]) for k in keys)
                + f" | {r['score']:.2f} | {n} of 6 | {ended} |")

    for name, e in doc["effects"].items():
        for r in e["rows"]:
            label = f"{name} {r['value']:g} {e['unit']}" + (" (the world's default)" if r["value"] == e["default"]
                                                            else "")
            out.append(row(label, r))
    for r in doc["combinations"]:
        out.append(row(f"{r['label']}: " + ", ".join(f"{k} {v:g}" for k, v in r["setting"].items()), r))
    return out


def markdown(doc: Mapping[str, Any], command: str, title: bool = True) -> str:
    """The study as Markdown: the factor table, per effect a table of its figures, then the combinations and the
    best match. ``title=False`` leaves out the page title (the docs page has its own)."""
    keys = [p["key"] for p in doc["paper"]]
    n_conf, n_ident = counts(doc)
    head = "| value | " + " | ".join(f"{k} DR (true)" for k in keys) + " | score | final |"
    out = (["# The reality gap, attributed", ""] if title else []) + [
           f"Made by `{command}` on {doc.get('date', '?')} (load: {doc.get('load', '?')}), seed {doc['seed']}: "
           f"{n_conf} configurations and {n_ident} identifications in "
           f"{doc.get('wall_s', 0.0) / 60.0:.1f} min wall. Each figure is dead-reckoned (the paper's way) with the "
           "true pose in brackets; the score is the mean |log10(DR / paper)| over the six (0 = all the paper's).", "",
           "The paper's figures: " + ", ".join(f"{p['key']} {p['paper']:g} {p['unit']} ({p['source']})"
                                              for p in doc["paper"]) + ".", "",
           "## The factor to the paper, every configuration", "",
           "Dead-reckoned / paper, NTSM and CSM side by side; bold where within a factor of 2.", "",
           *factor_table(doc), ""]

    def cells(r: Mapping[str, Any]) -> str:
        f = r["figures"]

        def n(v: Any) -> str:
            return "-" if v is None else f"{v:.3g}"

        finals = sorted({str(f[k].get("final_state")) for k in keys})
        return (" | ".join(f"{n(f[k]['dr'])} ({n(f[k]['true'])})" for k in keys)
                + f" | {r['score']:.3f} | {'/'.join(finals)} |")

    for name, e in doc["effects"].items():
        out += [f"## {name}: {e['what']}", "",
                f"Unit: {e['unit']}; the world's default {e['default']:g}"
                + ("; J0, b0, d_bar identified on each value's world." if e["reidentified"] else "."), "",
                head, "|" + "---|" * (len(keys) + 3)]
        out += [f"| {r['value']:g} | " + cells(r) for r in e["rows"]]
        out.append("")
    if doc["combinations"]:
        out += ["## Combinations", "", "| combination | setting | " + head[len("| value | "):],
                "|---|---|" + "---|" * (len(keys) + 2)]
        for r in doc["combinations"]:
            out.append(f"| {r['label']} | {json.dumps(r['setting'])} | " + cells(r))
        out.append("")
    b = doc["best"]
    out += ["## The best match (the preset)", "", f"Setting: `{json.dumps(b['setting'])}`, score {b['score']:.3f}.",
            "", *ph.markdown_table(b["figures"]), "", ph.summary_line(b["figures"]) + ".", "",
            "## How near any configuration came, figure by figure", "",
            "| figure | paper | nearest dead-reckoned value | factor | in configuration |", "|---|---|---|---|---|"]
    for key, c in (doc.get("closest") or {}).items():
        out.append(f"| {key} | {c['paper']:g} {c['unit']} | {c['dr']:.3g} {c['unit']} | {c['factor']:.3g} "
                   f"| `{json.dumps(c['setting'])}` |" if c.get("dr") is not None else f"| {key} | - | - | - | - |")
    out.append("")
    return "\n".join(out)


def preset_toml(doc: Mapping[str, Any], command: str) -> str:
    """The best configuration as a ``--config`` file: the world, the hardware effects and the identified eq. 9."""
    b = doc["best"]
    lines = ["# The paper's hardware, as well as the faithful world reproduces it: the best match of the reality-gap",
             "# study (tools/studies/reality_gap.py). Its evidence: docs/reality-gap.md and",
             "# configs/paper_hardware_study.json.",
             f"# Regenerate with: {command}",
             f"# Setting: {json.dumps(b['setting'])}; score {b['score']:.3f} (mean |log10(DR / paper)| over six).",
             f"# {ph.summary_line(b['figures'])}.",
             "# [robot] holds eq. 9's J0, b0, d_bar as `mwomr identify` measured them on this world; the gains are",
             "# the paper's. Use: mwomr run --config configs/paper_hardware.toml --scenario circle --controller ntsm",
             "", "[plant]", 'model = "mujoco"']
    over = dict(b["overrides"])
    plant = dict(over.pop("plant", {}))
    plant.pop("model", None)
    for k, v in sorted(plant.items()):
        lines.append(f"{k} = {_toml_value(v)}")
    for sec in sorted(over):
        lines += ["", f"[{sec}]"]
        for k, v in sorted(over[sec].items()):
            lines.append(f"{k} = {_toml_value(v)}")
    return "\n".join(lines) + "\n"


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, float):
        return repr(v)
    return str(v)


def _load() -> str:
    try:
        a, b, c = os.getloadavg()
        return f"{a:.2f}, {b:.2f}, {c:.2f} (1/5/15 min)"
    except OSError:
        return "unknown"


def _parse(argv: Sequence[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="python -m mwomr.tools.studies.reality_gap", description=__doc__.split("\n")[0],
                                 epilog=f"Run time: {FULL_WALL_NOTE}; --quick: {QUICK_WALL_NOTE}.")
    ap.add_argument("--effects", default="", help="comma-separated names from: " + ", ".join(EFFECT)
                    + " (default all)")
    ap.add_argument("--values", default="", help="comma-separated values for a single --effects name, in its unit")
    ap.add_argument("--seed", type=int, default=0, help="the world's seed (default 0)")
    ap.add_argument("--duration-s", type=float, default=None, help="shorten every run to this many seconds")
    ap.add_argument("--quick", action="store_true", help=f"each effect at its default and last value, "
                    f"{QUICK_DURATION_S:g} s runs, the nominal identification for all, no combination (a smoke test)")
    ap.add_argument("--no-combine", action="store_true", help="each effect alone only")
    ap.add_argument("--write", action="store_true", help="write configs/paper_hardware_study.json, the preset, "
                    "the study's block of docs/reality-gap.md and docs/img/reality_gap_*.png")
    ap.add_argument("--render", action="store_true", help="no run: rewrite the page's block, the preset and the "
                    "figures from the committed configs/paper_hardware_study.json")
    ap.add_argument("--json", type=Path, default=None, help="write the study's JSON here instead")
    return ap.parse_args(argv)


def _check(a: argparse.Namespace) -> tuple[list[str], list[float] | None]:
    """The arguments, checked before any run: a bad one is a CliError (one line, exit 2)."""
    from ..errors import CliError

    names = [n.strip() for n in a.effects.split(",") if n.strip()]
    for n in names:
        if n not in EFFECT:
            raise CliError(f"--effects {n!r}: unknown effect; known: {', '.join(EFFECT)}")
    values = None
    if a.values:
        if len(names) != 1:
            raise CliError(f"--values {a.values!r}: needs exactly one --effects name, got {len(names)}")
        try:
            values = [float(v) for v in a.values.split(",")]
        except ValueError:
            unit = EFFECT[names[0]].unit
            raise CliError(f"--values {a.values!r}: must be comma-separated numbers [{unit}]") from None
    if a.duration_s is not None and not a.duration_s > 0.0:
        raise CliError(f"--duration-s = {a.duration_s}: must be > 0 [s]")
    if a.seed < 0:
        raise CliError(f"--seed = {a.seed}: must be >= 0")
    partial = names or values or a.duration_s is not None or a.no_combine or a.quick
    if a.write and partial:
        raise CliError("--write: only the full study (no --effects, --values, --duration-s, --quick, --no-combine) "
                       "writes the committed output; use --json for a partial one")
    if a.render and (partial or a.write or a.json is not None or a.seed):
        raise CliError("--render: takes no other option (it reruns nothing)")
    if a.render and not ph.STUDY_JSON.is_file():
        raise CliError(f"--render: {ph.STUDY_JSON} is missing; run the study with --write first")
    if (a.write or a.render) and _page_lacks_markers(ph.DOCS_PAGE):
        raise CliError(f"--write: {ph.DOCS_PAGE} lacks the study's markers ({ph.PAGE_BEGIN} ... {ph.PAGE_END})")
    return names, values


def _page_lacks_markers(page: Path) -> bool:
    """The docs page is missing, or lacks one of the markers of the study's block."""
    if not page.is_file():
        return True
    text = page.read_text(encoding="utf-8")
    return ph.PAGE_BEGIN not in text or ph.PAGE_END not in text


def replace_block(text: str, block: str) -> str:
    """``text`` (the docs page) with the study's block between the markers replaced by ``block``."""
    head, rest = text.split(ph.PAGE_BEGIN, 1)
    _, foot = rest.split(ph.PAGE_END, 1)
    return f"{head}{ph.PAGE_BEGIN}\n\n{block.strip()}\n\n{ph.PAGE_END}{foot}"


def page_block(doc: Mapping[str, Any]) -> str:
    """The page's generated block: the study's Markdown without its title, and the figure of each effect."""
    md = markdown(doc, str(doc.get("command", "?")), title=False)
    figs = ["## The figure of each effect", "",
            f"Drawn from the study's JSON by `{doc.get('command', '?')}` (or `--render`); dead-reckoned solid, "
            "true pose dotted, the paper's value dashed, the world's default the grey vertical line.", ""]
    for name in doc["effects"]:
        figs += [f"![{name}](img/reality_gap_{name}.png)", ""]
    return md + "\n" + "\n".join(figs)


def write_outputs(doc: Mapping[str, Any]) -> list[Path]:
    """The committed outputs of ``doc``: the JSON (where it is new), the preset, the page's block, the figures."""
    from ..runs.gap_plots import plot_study

    ph.PRESET.parent.mkdir(parents=True, exist_ok=True)
    ph.PRESET.write_text(preset_toml(doc, str(doc["command"])))
    page = ph.DOCS_PAGE.read_text(encoding="utf-8")
    ph.DOCS_PAGE.write_text(replace_block(page, page_block(doc)), encoding="utf-8")
    ph.IMG_DIR.mkdir(parents=True, exist_ok=True)
    return [ph.PRESET, ph.DOCS_PAGE, *plot_study(doc, ph.IMG_DIR)]


def main(argv: Sequence[str] | None = None) -> int:
    from ..errors import CliError
    from ..runs.config import load_host_config

    a = _parse(argv)
    try:
        names, values = _check(a)
        if a.render:
            doc = ph.load_study()
            assert doc is not None  # _check saw the file
            paths = write_outputs(doc)
            print("wrote " + ", ".join(str(p) for p in paths), file=sys.stderr)
            return 0
        base = load_host_config(None, "mujoco")
        # Every setting of the grid is built (and validated) before the first run.
        for n in names or list(EFFECT):
            for v in (values if values is not None else EFFECT[n].values):
                base.replace(overrides_for(base, {n: v}))
    except (CliError, ConfigError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    args = list(argv) if argv is not None else sys.argv[1:]
    command = " ".join(["python -m mwomr.tools.studies.reality_gap", *args])
    load0 = _load()
    duration = QUICK_DURATION_S if a.quick and a.duration_s is None else a.duration_s
    doc = run_study(base, names or None, values, seed=a.seed, duration_s=duration,
                    combine=not (a.no_combine or a.quick), quick=a.quick,
                    log=lambda s: print(s, file=sys.stderr, flush=True))
    doc.update({"command": command.strip(), "date": _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
                "load": f"{load0} at the start, {_load()} at the end"})
    if a.write:
        ph.STUDY_JSON.parent.mkdir(parents=True, exist_ok=True)
        ph.STUDY_JSON.write_text(json.dumps(doc, indent=1) + "\n")
        paths = [ph.STUDY_JSON, *write_outputs(doc)]
        print("wrote " + ", ".join(str(p) for p in paths), file=sys.stderr)
    elif a.json is not None:
        a.json.write_text(json.dumps(doc, indent=1) + "\n")
    print(markdown(doc, doc["command"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
