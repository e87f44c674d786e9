"""Flags that several subcommands share, their parsing, and the checks every command makes before any work.

Bad input is one line on stderr and exit status 2, before anything runs (tools/cli/main.py prints it). So every
value is checked here, where it is parsed or right after the configuration is loaded:

* a flag that sets a parameter is checked against that parameter's declared bounds (:func:`param_type`:
  ``hil --bitrate 0`` reports ``can.bitrate``'s rule);
* a run's length has declared bounds (:data:`MAX_RUN_S`, at least :data:`MIN_CYCLES` loop periods, and
  :data:`MIN_PLOT_CYCLES` with figures: :func:`check_duration`);
* seeds are 0..:data:`SEED_MAX`; counts have a declared upper bound (:func:`int_range`);
* an output folder or file is checked up front (:func:`check_out_dir`, :func:`check_out_file`): not '', not a
  file where a folder is wanted (or under one), writable.
"""

from __future__ import annotations

import argparse
import functools
import math
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Mapping, Sequence

from ...firmware.config import ConfigError, Param, load_schema
from ...firmware.laws import LAWS
from ..errors import CliError

if TYPE_CHECKING:
    import numpy as np

    from ..runs.runner import RunResult

#: [s] the longest run any command accepts (a day: the telemetry of a longer one is better split into runs).
MAX_RUN_S = 24 * 3600.0
#: A run is at least this many loop periods: its metrics difference consecutive rows.
MIN_CYCLES = 2
#: A run with figures is at least this many loop periods: fewer draw nothing readable.
MIN_PLOT_CYCLES = 50
#: The largest seed: the plant's streams and numpy's SeedSequence take any non-negative integer; 32 bits is the
#: range every seeded generator here treats alike.
SEED_MAX = 2**32 - 1


# --- values ----------------------------------------------------------------------------------------------------


def _flag_error(message: str) -> argparse.ArgumentTypeError:
    return argparse.ArgumentTypeError(message)


def int_range(lo: int, hi: int, unit: str = "") -> Callable[[str], int]:
    """An argparse type: an integer in ``lo..hi`` (both included)."""
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise _flag_error(f"{text!r}: must be an integer") from None
        if not lo <= v <= hi:
            raise _flag_error(f"{text!r}: must be in {lo}..{hi}{f' [{unit}]' if unit else ''}")
        return v
    parse.__name__ = "integer"
    return parse


def float_range(lo: float, hi: float, unit: str = "", lo_open: bool = False) -> Callable[[str], float]:
    """An argparse type: a finite number in ``[lo, hi]`` (``(lo, hi]`` with ``lo_open``)."""
    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise _flag_error(f"{text!r}: must be a number{f' [{unit}]' if unit else ''}") from None
        ok = math.isfinite(v) and (v > lo if lo_open else v >= lo) and v <= hi
        if not ok:
            left = "(" if lo_open else "["
            raise _flag_error(f"{text!r}: must be a finite number in {left}{lo:g}, {hi:g}]"
                              f"{f' [{unit}]' if unit else ''}")
        return v
    parse.__name__ = "number"
    return parse


#: ``--seed``: 0..SEED_MAX.
seed_type = int_range(0, SEED_MAX)
#: ``--duration``: a positive, finite number of seconds up to MAX_RUN_S (the cycle count is checked against the
#: configuration's period by :func:`check_duration`).
duration_type = float_range(0.0, MAX_RUN_S, "s", lo_open=True)


@functools.lru_cache(maxsize=None)
def _params() -> dict[str, Param]:
    from ..runs.config import schemas

    return {p.name: p for schema in schemas() for p in load_schema(schema)}


def param_type(name: str) -> Callable[[str], Any]:
    """An argparse type for a flag that sets parameter ``name``: parsed as its declared type and checked against
    its declared rule, so the flag and the configuration file accept exactly the same values."""
    def parse(text: str) -> Any:
        p = _params()[name]
        value: Any = text
        try:
            if p.type == "int":
                value = int(text)
            elif p.type == "float":
                value = float(text)
            elif p.type == "bool":
                value = {"true": True, "false": False}[text.lower()]
        except (ValueError, KeyError):
            raise _flag_error(f"{text!r}: {name} must be {'an integer' if p.type == 'int' else 'a ' + p.type}"
                              + (f" [{p.unit}]" if p.unit else "")) from None
        try:
            return p.check(value)
        except ConfigError as exc:
            raise _flag_error(f"{name} = {text!r}: {exc.rule} (the parameter's rule: {p.rule_text()})") from None
    parse.__name__ = name
    return parse


def check_duration(flag: str, duration_s: float | None, period_s: float, plots: bool = False,
                   default_s: float | None = None, min_cycles: int | None = None, why: str = "") -> None:
    """A run of ``duration_s`` (or ``default_s`` when it is None) must span at least MIN_CYCLES periods (and
    MIN_PLOT_CYCLES with figures, or ``min_cycles`` for the reason ``why``), and at most MAX_RUN_S.

    Raises
    ------
    CliError
        Naming the flag, the value, the cycle count and the bound.
    """
    d = default_s if duration_s is None else duration_s
    if d is None:
        return
    if not (math.isfinite(d) and 0.0 < d <= MAX_RUN_S):
        raise CliError(f"{flag} {d:g}: must be a finite number in (0, {MAX_RUN_S:g}] [s]")
    cycles = int(round(d / period_s))
    need = min_cycles if min_cycles is not None else (MIN_PLOT_CYCLES if plots else MIN_CYCLES)
    if cycles < need:
        more = why if min_cycles is not None else (" with figures (or --no-plots)" if plots else "")
        raise CliError(f"{flag} {d:g}: {cycles} loop period(s) of {period_s:g} s; a run needs at least {need}"
                       f"{more}, i.e. {need * period_s:g} s")


def _first_existing(path: Path) -> Path:
    p = path
    while not p.exists():
        if p.parent == p:
            break
        p = p.parent
    return p


def _path_text(flag: str, path: Path | str, what: str) -> str:
    """``path`` as text, refused with one line when it is empty or holds a NUL or another control character (a
    newline in a name splits every line that names the file: logs, frames.log's header, the summary), ``what``:
    "a folder", "a file"."""
    text = os.fspath(path)
    if not text.strip():
        raise CliError(f"{flag} {text!r}: an empty name; give {what}")
    if "\0" in text:
        raise CliError(f"{flag} {text!r}: contains a NUL character")
    bad = next((c for c in text if ord(c) < 0x20 or ord(c) == 0x7F), None)
    if bad is not None:
        raise CliError(f"{flag} {text!r}: contains the control character {bad!r}; a name must be printable")
    return text


def _can_create_in(base: Path) -> bool:
    """Whether this process can make an entry in folder ``base``: tried, not asked. ``os.access`` says yes to root
    everywhere, also on /sys and /proc, where mkdir then fails; a probe folder made and removed at once does not
    lie."""
    import tempfile

    try:
        os.rmdir(tempfile.mkdtemp(prefix=".mwomr-probe-", dir=base))
    except OSError:
        return False
    return True


def _out_path(flag: str, path: Path | str, what: str) -> tuple[str, Path]:
    """The first step of :func:`check_out_dir` and :func:`check_out_file`: ``path`` as checked text (``what``: "a
    folder", "a file") and as a Path."""
    text = _path_text(flag, path, what)
    return text, Path(text)


def check_out_dir(flag: str, path: Path | str) -> Path:
    """An output folder, checked before any work: not '', no control characters, not a file or under one, and
    writable (or creatable by this process). Nothing is left behind here (a probe folder is made and removed in
    the first existing folder, since permission bits do not tell root that /sys refuses).

    Raises
    ------
    CliError
        One line naming the flag and what is wrong.
    """
    text, p = _out_path(flag, path, "a folder")
    if p.exists() and not p.is_dir():
        raise CliError(f"{flag} {text}: is a file, not a folder")
    base = _first_existing(p)
    if not base.is_dir():
        raise CliError(f"{flag} {text}: {base} is a file, so no folder can be made under it")
    if not os.access(base, os.W_OK | os.X_OK) or not _can_create_in(base):
        raise CliError(f"{flag} {text}: {base} is not writable by this user")
    return p


def check_out_file(flag: str, path: Path | str) -> Path:
    """An output file, checked before any work: not '', not a folder, its folder writable or creatable.

    Raises
    ------
    CliError
        One line naming the flag and what is wrong.
    """
    text, p = _out_path(flag, path, "a file")
    if p.is_dir():
        raise CliError(f"{flag} {text}: is a folder; give a file name")
    if p.exists() and not os.access(p, os.W_OK):
        raise CliError(f"{flag} {text}: is not writable by this user")
    check_out_dir(flag, p.parent if str(p.parent) else Path("."))
    return p


def check_in_file(flag: str, path: Path | str) -> Path:
    """An input file: it exists and is a regular file (a FIFO would block, a folder or device is a mistake)."""
    import stat as stat_mod

    text = os.fspath(path)
    if not text.strip():
        raise CliError(f"{flag} {text!r}: an empty name; give a file")
    try:
        st = os.stat(text)
    except FileNotFoundError:
        raise CliError(f"{flag} {text}: no such file") from None
    except (OSError, ValueError) as exc:
        raise CliError(f"{flag} {text!r}: cannot be read: {exc}") from None
    if not stat_mod.S_ISREG(st.st_mode):
        raise CliError(f"{flag} {text}: not a regular file")
    return Path(text)


def path_type(text: str) -> Path:
    """An argparse type for a path: '' (which ``Path`` would turn into '.') and NUL are refused."""
    if not text.strip():
        raise _flag_error(f"{text!r}: an empty name")
    return Path(text)


# --- flags -----------------------------------------------------------------------------------------------------


def add_command(sub: argparse._SubParsersAction[argparse.ArgumentParser], name: str, help: str,
                description: str) -> argparse.ArgumentParser:
    """A subcommand's parser, as every command's ``register`` makes it: ``name``, its line in ``mwomr --help``
    (``help``), and ``description``, the paragraph of ``mwomr NAME --help``, written as a text block: its lines are
    joined with single spaces (argparse fills the paragraph to the terminal's width either way)."""
    return sub.add_parser(name, help=help, description=" ".join(description.split()))


class DeprecatedAlias(argparse.Action):
    """An old spelling of a flag: sets the same destination (converted as ``convert`` says) and warns on stderr
    once, naming the new spelling."""

    def __init__(self, option_strings: Sequence[str], dest: str, new: str, convert: Callable[[Any], Any] | None = None,
                 **kwargs: Any) -> None:
        self.new = new
        self.convert = convert
        super().__init__(option_strings, dest, **kwargs)

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace, values: Any,
                 option_string: str | None = None) -> None:
        try:
            value = self.convert(values) if self.convert is not None else values
        except (argparse.ArgumentTypeError, ValueError) as exc:
            # argparse reports a `type=` error itself, but not one raised inside an action: same one line here.
            parser.error(f"argument {option_string}: {exc}")
        setattr(namespace, self.dest, value)
        print(f"{parser.prog}: warning: {option_string} is deprecated; use {self.new}", file=sys.stderr)


def add_config_args(p: argparse.ArgumentParser) -> None:
    """``--config FILE.toml``: the overrides :func:`mwomr.tools.runs.config.load_full_config` loads."""
    p.add_argument("--config", metavar="FILE.toml", type=path_type,
                   help="TOML file of parameter overrides (`mwomr params` lists them; a regular file of at most 1 MiB)")


def add_plant_arg(p: argparse.ArgumentParser, default: str | None = None, extra: tuple[str, ...] = ()) -> None:
    """``--plant ideal|mujoco``: the simulated world's plant, over ``plant.model`` of ``--config``."""
    from ..runs.config import PLANTS

    p.add_argument("--plant", choices=PLANTS + extra, default=default,
                   help="the simulated world: ideal (eq. 9 per wheel, no slip) or mujoco (the faithful world: rigid "
                        "body on Mecanum rollers, DC motors; needs mwomr[physics]); default plant.model of --config "
                        "(ideal)" + (f"; {', '.join(extra)} as described" if extra else ""))


LOCALIZATION_MODES = ("dead_reckoning", "ekf")


def add_localization_arg(p: argparse.ArgumentParser) -> None:
    """``--localization dead_reckoning|ekf``: the pose the law sees, over ``localization.mode`` of ``--config``."""
    p.add_argument("--localization", choices=LOCALIZATION_MODES, default=None,
                   help="the pose the law sees: dead_reckoning (eq. 48 alone, the paper's) or ekf (fused with the "
                        "beacon fixes the HAL delivers: the loopback world's, or localization.serial_device's; "
                        "docs/localization.md); default localization.mode of --config (dead_reckoning)")


def add_seed_arg(p: argparse.ArgumentParser, what: str = "plant seed (disturbance, wheel spread)") -> None:
    """``--seed N``: 0..SEED_MAX."""
    p.add_argument("--seed", type=seed_type, default=0, metavar="N", help=f"{what}, 0..2^32-1; default 0")


def add_duration_arg(p: argparse.ArgumentParser, what: str = "run time [s]; default the scenario's") -> None:
    """``--duration S``: (0, MAX_RUN_S] seconds; the cycle count is checked by :func:`check_duration`."""
    p.add_argument("--duration", type=duration_type, metavar="S",
                   help=f"{what}; at most {MAX_RUN_S:g} s, at least {MIN_CYCLES} loop periods "
                        f"({MIN_PLOT_CYCLES} with figures)")


def add_mode_arg(p: argparse.ArgumentParser, what: str) -> None:
    """``--mode lockstep|realtime`` (``run``, ``hil`` and ``sim-node`` alike)."""
    p.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep",
                   help=f"lockstep: simulated time, deterministic (default); realtime: {what}")


def add_bus_args(p: argparse.ArgumentParser) -> None:
    """The bus flags ``sim-node`` and ``hil`` share; they override ``can.*`` of the configuration and are checked
    against those parameters' rules."""
    p.add_argument("--interface", type=param_type("can.interface"),
                   help="python-can interface: socketcan (default), udp_multicast, virtual, any other python-can has "
                   "(pcan, kvaser, slcan, ...; with --channel), or python-can to read CAN_INTERFACE / ~/.canrc")
    p.add_argument("--channel", type=param_type("can.channel"),
                   help="socketcan netdev (vcan0), or udp_multicast IPv6 group (default can.channel: auto = vcan0, "
                        "or a group of this run's own)")
    p.add_argument("--port", type=param_type("can.udp_port"),
                   help="udp_multicast UDP port (default can.udp_port: 0 = derived per run)")
    p.add_argument("--bitrate", type=param_type("can.bitrate"), help="bit rate [bit/s] (default can.bitrate)")


def add_rt_priority_arg(p: argparse.ArgumentParser) -> None:
    """``--rt-priority N``: SCHED_FIFO for a real-time process (0 keeps the normal scheduler)."""
    p.add_argument("--rt-priority", type=int_range(0, 99), metavar="N", default=0,
                   help="real-time mode: run under SCHED_FIFO at priority N (1..99; needs root or CAP_SYS_NICE); "
                        "0 (default) keeps the normal scheduler")


def add_controller_arg(p: argparse.ArgumentParser, default: str, known: Sequence[str]) -> None:
    """``--controller a,b`` (and the deprecated ``--controllers``): one or more registered laws."""
    p.add_argument("--controller", default=default, metavar="LAW[,LAW...]",
                   help=f"one or more of {', '.join(known)}, comma-separated; default {default}")
    p.add_argument("--controllers", action=DeprecatedAlias, new="--controller", dest="controller",
                   help=argparse.SUPPRESS)


def parse_controllers(text: str, known: Sequence[str] | None = None) -> list[str]:
    """``--controller a,b``: the names of registered firmware laws (or of ``known``), in the order given; any
    case (``NTSM`` is ``ntsm``, as the report writes it).

    Raises
    ------
    CliError
        For an empty list, an unknown name, or a name given twice (both runs would write the same folder, the
        second over the first).
    """
    known = list(LAWS) if known is None else list(known)
    given = [c.strip().lower() for c in text.split(",") if c.strip()]
    names = list(dict.fromkeys(given))
    bad = [c for c in names if c not in known]
    if not names or bad:
        raise CliError(f"--controller {text!r}: unknown {', '.join(bad) or 'empty'}; known: {', '.join(known)}")
    if len(names) != len(given):
        twice = sorted({c for c in given if given.count(c) > 1})
        raise CliError(f"--controller {text!r}: {', '.join(twice)} given more than once; name each controller once")
    return names


def check_hal(name: str) -> str:
    """``--hal NAME``: a registered HAL backend."""
    from ...hal import BACKENDS

    if name not in BACKENDS:
        raise CliError(f"--hal {name!r}: unknown backend; known: {', '.join(BACKENDS)}")
    return name


def add_output_args(p: argparse.ArgumentParser, default_out: str) -> None:
    """``--out DIR``, ``--json`` and ``--no-plots``: what a command of closed-loop runs writes (run, hil)."""
    p.add_argument("--out", type=path_type, default=Path(default_out), metavar="DIR",
                   help=f"output folder (default {default_out})")
    p.add_argument("--json", action="store_true", help="print the metrics as JSON on stdout instead of the summary")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG figures")


def run_guarded(body: Callable[[argparse.Namespace, Any], int], args: argparse.Namespace) -> int:
    """``body(args, guard)`` with every stop signal (SIGINT, SIGTERM, SIGHUP) ours from the first check on (no
    signal loses data): in a set-up phase it unwinds with metrics.json written and its phase named, while running
    it stops the loop between cycles."""
    from ...firmware.rt.app import StopOnSignals

    with StopOnSignals(phase="preflight") as guard:
        return body(args, guard)


def recording_interruptions(out: Path, first: str, call: Callable[[], int]) -> int:
    """``call()``; a stop signal in its preflight phase, before the first run wrote its metrics.json, writes one
    in ``out/first`` naming the phase (no signal loses data: the phase is on disk once ``--out`` is checked), and
    is raised on."""
    from ...firmware.rt.app import Interrupted

    try:
        return call()
    except Interrupted as exc:
        if exc.phase == "preflight" and not (out / first / "metrics.json").exists():
            from ..runs.runner import write_interrupted

            write_interrupted(out / first, exc)
        raise


def add_mcap_arg(p: argparse.ArgumentParser) -> None:
    """``--mcap``: telemetry.mcap beside each telemetry.csv (one JSON channel per signal group)."""
    p.add_argument("--mcap", action="store_true",
                   help="also write each run's telemetry as telemetry.mcap (Foxglove, PlotJuggler: one channel per "
                   "signal group; needs the mcap package, in mwomr[host])")


def run_telemetry(r: RunResult) -> np.ndarray:
    """A run's telemetry rows: in memory where kept, else read back from its files (a long run, one a signal
    stopped: ``RunResult.telemetry`` is None past KEEP_TELEMETRY_MAX_ROWS)."""
    if r.telemetry is not None:
        return r.telemetry
    from ..runs.metrics import read_telemetry

    return read_telemetry((r.metrics.get("telemetry") or {}).get("files", []))


def write_mcaps(results: Mapping[str, RunResult], out: Path) -> list[Path]:
    """telemetry.mcap per run of ``results`` (controller -> RunResult), in ``out/<controller>/``."""
    from ..runs.mcap_log import write_mcap

    keys = ("scenario", "controller", "hal", "seed", "duration_s", "period_s", "final_state", "fault_reason",
            "plant_model", "estimator", "saturation", "compensation")
    return [write_mcap(run_telemetry(r), out / name / "telemetry.mcap",
                       {k: r.metrics[k] for k in keys if r.metrics.get(k) is not None})
            for name, r in results.items()]


def print_metrics_json(results: Mapping[str, RunResult]) -> None:
    """``--json``: the metrics on stdout, one run's object alone or ``{controller: metrics}`` for several."""
    import json

    metrics = {k: r.metrics for k, r in results.items()}
    print(json.dumps(metrics if len(metrics) > 1 else next(iter(metrics.values())), indent=2))


def runs_exit(prog: str, scenario: str, results: Mapping[str, RunResult]) -> int:
    """A command of closed-loop runs ends: 3 with one line naming each faulted run's reason; else 4 with one line
    giving each degraded run's fresh share (real time, below safety.min_fresh_fraction); 0 when neither."""
    from ..runs.summary import degraded_exit, fault_text, faulted

    faults = [fault_text(f"{scenario}/{k}", r.metrics, r.telemetry) for k, r in results.items()
              if faulted(r.metrics)]
    if faults:
        print(f"{prog}: {'; '.join(faults)}", file=sys.stderr)
        return 3
    return degraded_exit(prog, results, scenario)


def plot_runs(scenario: str, results: Mapping[str, RunResult], out: Path) -> list[Path]:
    """The case's figures (runs.plots.plot_case), every run of ``results`` overlaid; the rows of a run too long to
    keep in memory are read back from its files."""
    from ..runs.plots import plot_case

    return plot_case(scenario, {k: run_telemetry(r) for k, r in results.items()}, out)
