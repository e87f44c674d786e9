"""The ``mwomr`` command line. Each subcommand lives in its own module under ``tools/cli/`` and registers itself
here; heavy imports (matplotlib, python-can) happen inside the commands that need them.

Exit status, the same for every command (the contract in the README's "Exit status"):

* 0 the job ran and ended as it should (a run: STOPPED);
* 1 a check found a mismatch (``check``, ``busload`` over budget, ``target doctor``);
* 2 bad input: one line on stderr, ``mwomr CMD: error: ...``, before any work starts;
* 3 a run ended in FAULT: one line on stderr naming the fault reason and its time;
* 4 a real-time run ended STOPPED but DEGRADED: fresh feedback in fewer than ``safety.min_fresh_fraction`` of its
  cycles (default 99 %); one line on stderr giving the share (a FAULT or a signal takes precedence);
* 128 + N stopped by signal N (130 Ctrl-C, 143 SIGTERM, 129 SIGHUP; 141 when the reader of stdout went away, as in
  ``mwomr params --json | head``).
"""

from __future__ import annotations

import argparse
import importlib
import os
import signal
import sys
from typing import NoReturn, Sequence

from ...firmware.config import ConfigError
from ...hal.base import HalError
from ..errors import CliError

# module name (under mwomr.tools.cli) -> each defines register(subparsers) and sets func on its parser
COMMAND_MODULES = (
    "reproduce_cmd",
    "run_cmd",
    "hil_cmd",
    "sim_node_cmd",
    "faults_cmd",
    "sweep_cmd",
    "identify_cmd",
    "commission_cmd",
    "check_cmd",
    "bench_cmd",
    "busload_cmd",
    "keys_cmd",
    "attack_cmd",
    "params_cmd",
    "target_cmd",
    "service_cmd",
)

EXIT_OK, EXIT_MISMATCH, EXIT_BAD_INPUT, EXIT_FAULT, EXIT_DEGRADED = 0, 1, 2, 3, 4
EXIT_SIGPIPE = 128 + 13


class OneLineParser(argparse.ArgumentParser):
    """argparse with its errors on one line (``mwomr run: error: ...``, exit 2), without the usage block: every
    error of the command line, argparse's own and the commands', looks the same."""

    def error(self, message: str) -> NoReturn:
        print(f"{self.prog}: error: {message}", file=sys.stderr)
        sys.exit(EXIT_BAD_INPUT)


class RaisingParser(argparse.ArgumentParser):
    """argparse with its errors raised as one-line ``ValueError``s, not its usage block and exit: for a module's
    own ``main`` that reports them (and its other bad input) itself, one line and exit 2."""

    def error(self, message: str) -> NoReturn:
        raise ValueError(message)


def version() -> str:
    """The installed package's version (the source tree's ``mwomr.__version__`` when it is not installed)."""
    try:
        from importlib.metadata import PackageNotFoundError, version as dist_version

        return dist_version("mwomr")
    except (ImportError, PackageNotFoundError):  # pragma: no cover - run from a bare source tree
        from ... import __version__

        return str(__version__)


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(
        prog="mwomr",
        description="NTSM path-following control of a four-Mecanum-wheel robot (Sun et al.): the firmware, a "
                    "host simulator with an ideal plant and a faithful MuJoCo world, the CAN bus to the motor "
                    "drivers, and tools to reproduce the paper's experiments. `mwomr COMMAND --help` describes each "
                    "command. Exit status: 0 done, 1 a check found a mismatch, 2 bad input (one line on stderr), "
                    "3 a run ended in FAULT, 4 a real-time run DEGRADED (too little fresh feedback), 128+N stopped by "
                    "signal N.",
    )
    parser.add_argument("--version", action="version", version=f"mwomr {version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=OneLineParser)
    sub.required = True
    for name in COMMAND_MODULES:
        try:
            importlib.import_module(f"{__package__}.{name}").register(sub)
        except ImportError as exc:
            # A host package this command needs is missing: the target bundle carries none of them (numpy,
            # python-can), yet its launcher runs `mwomr check`, `params` and `service` through this parser.
            _register_unavailable(sub, name, exc)
    return parser


def _register_unavailable(sub: argparse._SubParsersAction[OneLineParser], module: str, exc: ImportError) -> None:
    """A subcommand whose module cannot be imported here: listed, and one line naming what is missing."""
    command = module.removesuffix("_cmd").replace("_", "-")
    missing = exc.name or str(exc)
    p = sub.add_parser(command, help=f"(not available here: needs {missing})", add_help=False,
                       description=f"Not available in this installation: it needs {missing}.")
    p.add_argument("rest", nargs=argparse.REMAINDER)

    def unavailable(_args: argparse.Namespace) -> int:
        raise CliError(f"needs {missing}, which is not installed here (pip install mwomr, on a host)")

    p.set_defaults(func=unavailable)


def _stdout_gone() -> int:
    # The reader of our stdout went away (`mwomr params --json | head`): what is left in the buffer cannot be
    # written, and Python would report that as a second BrokenPipeError at exit. Point stdout at /dev/null so the
    # interpreter's final flush succeeds, and exit as a process killed by SIGPIPE would.
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):  # stdout is not a real file (a test's capture): nothing to redirect
        pass
    return EXIT_SIGPIPE


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:
        if exc.code in (0, None):
            raise  # --help, --version: printed, and argparse's own exit
        # A bad flag: OneLineParser has printed its one line. Return the status, as every other error does, so
        # that a caller of main() (a test, a script) gets 2 rather than an exception.
        return exc.code if isinstance(exc.code, int) else EXIT_BAD_INPUT
    name = getattr(args, "cmd_name", args.command)  # "target bundle" for a command with subcommands
    try:
        rc = int(args.func(args) or 0)
        sys.stdout.flush()
        return rc
    except BrokenPipeError:
        return _stdout_gone()
    except (ConfigError, CliError, HalError, KeyError, FileNotFoundError) as exc:
        msg = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
        print(f"mwomr {name}: error: {' '.join(str(msg).split())}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except ModuleNotFoundError as exc:
        # A package this command needs that is not installed (the commands check their optional ones up front
        # with the extra's name; this catches the rest, on a minimal install such as the target bundle).
        from ..runs.config import EXTRAS

        extra = EXTRAS.get(str(exc.name), ("", ""))[0]
        how = f"pip install 'mwomr[{extra}]'" if extra else "pip install mwomr (on a host)"
        print(f"mwomr {name}: error: needs {exc.name}, which is not installed here: {how}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt as exc:
        signum = int(getattr(exc, "signum", signal.SIGINT))
        phase = getattr(exc, "phase", None)  # a run's set-up phase (firmware/rt/app.py PHASES): metrics.json says it
        during = f" during {phase} (metrics.json written where --out was checked)" if phase else ""
        print(f"mwomr {name}: interrupted by {signal.Signals(signum).name}{during}", file=sys.stderr)
        return 128 + signum


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
