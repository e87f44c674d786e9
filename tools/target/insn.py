"""Guest instructions per loop cycle on ARMv7 CPython, counted under qemu-user with this project's TCG plugin, and
their projection to a myRIO's 667 MHz Cortex-A9 (issue 26). A count does not move with the load of the machine it
is taken on; a time does, by 2x here.

    python -m mwomr.tools.target.insn count [--config NAME ...] [--cycles 512] [--root DIR] [--repeat 2]
                                            [--json | --markdown] [--baseline-only]
    python -m mwomr.tools.target.insn gate [--baseline FILE] [--tolerance 0.10] [--root DIR]
    python -m mwomr.tools.target.insn gate --refresh     # count and write the baseline (deliberately)
    python -m mwomr.tools.target.insn selftest           # the plugin on a loop of known length

The pieces:

* **the counter**, ``insn_plugin.c``: a TCG plugin of this project's own, built here with ``cc``. On each
  translation block it has QEMU add the block's instruction count inline to one counter per execution, and prints
  ``mwomr-insn: N`` at exit (``-d plugin -D FILE``). It needs Debian's dynamic ``qemu-arm`` (package
  ``qemu-user``): the static build does not take ``-plugin``.
* **per cycle, by difference**: each configuration runs twice in the guest, ``N`` and ``2N`` cycles
  (``insn_cycle.py``), and the count per cycle is ``(C(2N) - C(N)) / N``. Python's start-up, the imports, the
  configuration's loading, the world's or the session's construction and the exit are the same in both runs, so
  they cancel, without a marker in the guest code (a marker would itself be instructions, and it would need
  the interpreter to call into the plugin). ``N`` is a multiple of the telemetry drain interval, so both runs
  hold whole drains. ``PYTHONHASHSEED=0``: string hashes, and with them dict and set layouts, are the same in
  every run, so a loop configuration's count repeats to the instruction (``--repeat 2`` shows it); the CAN
  configurations, whose HAL waits on the wall clock, repeat within about 0.1 % (docs/target-budget.md).
* **the guest**: Debian's armhf root (``tools/target/armv7.sh`` builds ``build/armhf-root``), run as a prefix
  (``qemu-arm -L ROOT``), with the project tree, NI's ``nifpga`` and ``future`` (pure Python) and an armhf build
  of ``host_sim/nifpga_c`` (``arm-linux-gnueabihf-gcc``) copied under ``ROOT/opt/mwomr-insn``.

What a count includes: every guest instruction of the cycle in user space: the interpreter, libc, libm, and for
the loopback configurations the host simulator's world (the plant, which a myRIO does not run: on the target the
nifpga configurations are the ones that apply). Not the kernel's work for system calls (the disk writes of the
telemetry, for one): qemu-user executes those on the host.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import struct
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Optional, Sequence

HERE = Path(__file__).resolve().parent
PACKAGE = HERE.parent.parent  # the repository root is the package
PLUGIN_SOURCE = HERE / "insn_plugin.c"
GUEST_SCRIPT = HERE / "insn_cycle.py"
BASELINE = HERE / "insn_baseline.json"
DEFAULT_ROOT = PACKAGE / "build" / "armhf-root"
#: Where the guest's copy of the tree, the bundled packages and the armhf library go inside the root.
GUEST_DIR = "opt/mwomr-insn"
CROSS_CC = "arm-linux-gnueabihf-gcc"
DEFAULT_CYCLES = 512  # two telemetry drains at the shipped 256-cycle interval
GATE_TOLERANCE = 0.10

#: The configurations counted, in report order: (what it is, for people).
CONFIGS: dict[str, str] = {
    "loopback": "loopback HAL with the host simulator's world, dead reckoning, telemetry dropped",
    "nifpga-clib": "nifpga backend, NI's nifpga package over the C library (prebound ctypes hot path), "
                   "dead reckoning, telemetry dropped",
    "nifpga-clib-ekf": "nifpga over the C library, localization.mode = ekf (predict every cycle, no fix: the "
                       "backend has no position source), telemetry dropped",
    "nifpga-clib-disk": "nifpga over the C library, dead reckoning, telemetry to disk (binary spool): "
                        "the default target configuration",
    "can-stdlib": "CAN HAL I/O alone (write, read, tick; tools/target/can_cycle.py) on the stdlib SocketCAN "
                  "driver over a socketpair, the simulated driver nodes answering in the same process",
    "can-python-can": "the same CAN HAL I/O on python-can's socketcan bus over the same socketpair and peer",
}
#: The configurations that need the armhf libNiFpga.so, and those that need python-can in the guest.
NIFPGA_CONFIGS = tuple(c for c in CONFIGS if c.startswith("nifpga"))
PYTHON_CAN_CONFIGS = ("can-python-can",)
#: python-can's socketcan bus sets SO_TIMESTAMPNS on its socket, which qemu-arm 7.2 refuses (ENOPROTOOPT): under
#: qemu-user the count's harness (can_cycle.py) has it use SO_TIMESTAMP instead, and the row says so.
TIMESTAMP_NOTE = ("python-can's receive timestamps are SO_TIMESTAMP here (qemu-user refuses SO_TIMESTAMPNS): its "
                  "send and receive path runs line for line, the HAL's round-trip samples are not stored "
                  "(docs/target-budget.md)")

# -- the projection ---------------------------------------------------------------------------------------------
#: The myRIO-1900's processor clock [Hz] (Xilinx Zynq-7010, dual Cortex-A9).
CPU_HZ = 667e6
#: Cycles per instruction of an interpreter on the Cortex-A9, the band of the projection (lo, hi). The reasoning
#: and its sources are in docs/target-budget.md ("The projection"): the A9 is a 2-wide out-of-order core whose best
#: case is near 0.5 CPI; an interpreter's dispatch (indirect branches the A9 predicts poorly), pointer chasing and
#: misses out of its 32 KiB L1 caches into a 512 KiB L2 put it between 1 and 3.
CPI_BAND = (1.0, 3.0)
PERIOD_S = 1e-3
RATES_HZ = (1000, 500, 250)
#: The share of the period the busy part may take (the doctor's rule, tools/target/budget.py).
BUDGET_SHARE = 0.60


class Unavailable(RuntimeError):
    """Something the counter needs cannot be had here (no compiler, no dynamic qemu-arm, no armhf root)."""


class BaselineError(ValueError):
    """The baseline file cannot be used (missing, not JSON, not the expected shape)."""


# -- the plugin ------------------------------------------------------------------------------------------------


def build_plugin(out_dir: Optional[Path] = None, cc: Optional[str] = None) -> Path:
    """Compile ``insn_plugin.c`` into ``out_dir/libmwomr_insn.so`` (reused when newer than the source)."""
    compiler = cc or os.environ.get("CC") or "cc"
    exe = shutil.which(compiler)
    if exe is None:
        raise Unavailable(f"no C compiler {compiler!r} on the PATH: the instruction-counting plugin cannot be built")
    d = out_dir if out_dir is not None else Path(tempfile.gettempdir()) / f"mwomr-insn-{os.getuid()}"
    d.mkdir(parents=True, exist_ok=True)
    out = d / "libmwomr_insn.so"
    if out.is_file() and out.stat().st_mtime >= PLUGIN_SOURCE.stat().st_mtime:
        return out
    tmp = d / f".libmwomr_insn.so.{os.getpid()}"
    cmd = [exe, "-O2", "-std=gnu11", "-Wall", "-Wextra", "-Werror", "-shared", "-fPIC", "-o", str(tmp),
           str(PLUGIN_SOURCE)]
    r = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if r.returncode != 0:
        raise RuntimeError(f"building the plugin failed ({' '.join(cmd)}):\n{r.stderr.strip()}")
    os.replace(tmp, out)
    return out


def qemu_arm() -> str:
    """The dynamic ``qemu-arm`` (Debian's ``qemu-user``), which takes ``-plugin``."""
    exe = shutil.which("qemu-arm")
    if exe is None:
        raise Unavailable("no qemu-arm on the PATH: install Debian's dynamic qemu-user (apt-get install qemu-user; "
                          "qemu-user-static does not take -plugin)")
    return exe


def qemu_version(exe: str) -> str:
    """``qemu-arm --version``'s first line, e.g. ``qemu-arm version 7.2.22 (Debian 1:7.2+dfsg-7+deb12u18+b3)``."""
    r = subprocess.run([exe, "--version"], capture_output=True, text=True, check=False, timeout=30)
    return r.stdout.splitlines()[0].strip() if r.stdout else "?"


# -- a guest program of known length ------------------------------------------------------------------------------


def loop_program(n: int) -> bytes:
    """A static ARM (A32) ELF executable that counts ``n`` down to zero and exits 0: ``2 n + 3`` instructions.

        movw r0, #n         @ 1
    1:  subs r0, r0, #1     @ n times
        bne  1b             @ n times
        mov  r7, #1         @ 1 (__NR_exit)
        svc  #0             @ 1

    Written out by hand (the encodings are the ARM ARM's A32 ones), so that the plugin's test needs no cross
    toolchain.
    """
    if not 1 <= n <= 0xFFFF:
        raise ValueError(f"n = {n}: must be 1..65535 (one movw)")
    code = (0xE3000000 | (n >> 12) << 16 | (n & 0xFFF),  # movw r0, #n
            0xE2500001,  # subs r0, r0, #1
            0x1AFFFFFD,  # bne to the subs: offset (-12 - 8 + 8) / 4 = -3 from pc + 8
            0xE3A07001,  # mov r7, #1
            0xEF000000)  # svc #0
    body = b"".join(struct.pack("<I", c) for c in code)
    base, eh, ph = 0x10000, 52, 32
    size = eh + ph + len(body)
    # ELF32, little-endian, EXEC, EM_ARM (40), EABI version 5 with the hard-float flag; one PT_LOAD, R+X.
    header = (b"\x7fELF\x01\x01\x01\x00" + bytes(8)
              + struct.pack("<HHIIIIIHHHHHH", 2, 40, 1, base + eh + ph, eh, 0, 0x05000400, eh, ph, 1, 0, 0, 0))
    phdr = struct.pack("<IIIIIIII", 1, 0, base, base, size, size, 5, 0x1000)
    return header + phdr + body


def loop_program_count(n: int) -> int:
    """The guest instructions :func:`loop_program` executes."""
    return 2 * n + 3


# -- counting --------------------------------------------------------------------------------------------------

_COUNT_LINE = re.compile(r"^mwomr-insn: (\d+)$", re.MULTILINE)


@dataclass
class GuestRun:
    """One guest process under the counter: its instruction count, stdout and exit status."""

    insns: int
    stdout: str
    returncode: int
    stderr: str = ""


def _no_aslr() -> list[str]:
    """``setarch -R`` where there is one: without address-space randomisation qemu-user's mappings, and so the
    guest's addresses, are the same in every run. Object hashes (``id`` based) and with them some set and dict
    layouts depend on addresses, and the count on those."""
    exe = shutil.which("setarch")
    return [exe, "-R"] if exe is not None else []


def run_counted(argv: Sequence[str], plugin: Path, prefix: Optional[Path] = None,
                env: Optional[dict[str, str]] = None, timeout_s: float = 900.0) -> GuestRun:
    """Run ``argv`` (a guest program and its arguments) under ``qemu-arm`` with the plugin; return its count.

    Raises RuntimeError when qemu refuses the plugin or the count line is missing (the program died by a signal,
    for one), naming the command and the last lines qemu wrote.
    """
    exe = qemu_arm()
    with tempfile.TemporaryDirectory(prefix="mwomr-insn-log-") as d:
        log = Path(d) / "qemu.log"
        cmd = [*_no_aslr(), exe, *(["-L", str(prefix)] if prefix is not None else []), "-plugin", str(plugin),
               "-d", "plugin", "-D", str(log), *argv]
        r = subprocess.run(cmd, capture_output=True, text=True, check=False, env=env, timeout=timeout_s)
        text = log.read_text(errors="replace") if log.exists() else ""
    m = _COUNT_LINE.findall(text)
    if not m:
        tail = " | ".join((r.stderr.strip().splitlines() or ["(no stderr)"])[-3:])
        raise RuntimeError(f"no instruction count from {' '.join(cmd)} (exit {r.returncode}): {tail}")
    return GuestRun(int(m[-1]), r.stdout, r.returncode, r.stderr)


def selftest(plugin: Path, ns: Sequence[int] = (1000, 2000), work: Optional[Path] = None) -> dict[str, Any]:
    """Count :func:`loop_program` for each ``n`` and return the counts beside the expected ``2 n + 3``."""
    rows = []
    with tempfile.TemporaryDirectory(prefix="mwomr-insn-self-", dir=work) as d:
        for n in ns:
            exe = Path(d) / f"loop{n}"
            exe.write_bytes(loop_program(n))
            exe.chmod(0o755)
            r = run_counted([str(exe)], plugin)
            rows.append({"n": n, "counted": r.insns, "expected": loop_program_count(n), "exit": r.returncode})
    return {"rows": rows, "exact": all(x["counted"] == x["expected"] for x in rows)}


#: What the guest gets besides the tree: NI's nifpga and its dependency ``future`` (the target bundle's), and
#: python-can with its dependencies for the python-can comparison (not the target's: the host's bus library).
GUEST_PACKAGES = ("nifpga", "future", "past", "libfuturize", "libpasteurize",
                  "can", "wrapt", "packaging", "msgpack", "typing_extensions")


def _site_packages() -> list[Path]:
    """The folders (or single-file modules) of :data:`GUEST_PACKAGES` on this interpreter, where installed."""
    import importlib.util

    out = []
    for name in GUEST_PACKAGES:
        spec = importlib.util.find_spec(name)
        if spec is None:
            continue
        if spec.submodule_search_locations:
            out.append(Path(next(iter(spec.submodule_search_locations))))
        elif spec.origin and spec.origin.endswith(".py"):
            out.append(Path(spec.origin))
    return out


def _copytree(src: Path, dst: Path) -> None:
    """Python sources only: no byte code, and no compiled extension (this host's are x86-64; wrapt and msgpack
    then run their pure-Python fallbacks in the guest)."""
    if src.is_file():
        shutil.copy2(src, dst)
        return
    shutil.copytree(src, dst, ignore=shutil.ignore_patterns("__pycache__", "*.pyc", "*.so", ".venv", "build",
                                                            ".git", "tests", "docs", "*.egg-info", ".mypy_cache",
                                                            ".ruff_cache", ".pytest_cache", ".hypothesis"))


@dataclass
class Stage:
    """What :func:`stage` put in the root (paths as this host names them)."""

    root: Path
    src: str
    site: str
    lib: Optional[str]
    lib_missing: Optional[str]  # why there is no armhf libNiFpga.so (the nifpga configurations then skip)


def stage(root: Path) -> Stage:
    """Copy the tree, the bundled packages and an armhf ``libNiFpga.so`` into ``root/opt/mwomr-insn`` (fresh)."""
    if not (root / "usr" / "bin" / "python3").exists():
        raise Unavailable(f"no armhf root at {root} (bash tools/target/armv7.sh builds build/armhf-root, as root)")
    base = root / GUEST_DIR
    if base.exists():
        shutil.rmtree(base)
    (base / "src").mkdir(parents=True)
    _copytree(PACKAGE, base / "src" / "mwomr")
    (base / "site").mkdir()
    for p in _site_packages():
        _copytree(p, base / "site" / p.name)
    lib: Optional[str] = None
    why: Optional[str] = None
    if not (base / "site" / "nifpga").is_dir():
        why = "NI's nifpga package is not installed on this host (pip install 'mwomr[myrio]')"
    else:
        from ...host_sim.nifpga_c import CompilerNotFound, build_library

        try:
            build_library(base / "lib", cc=CROSS_CC)
            lib = str(base / "lib" / "libNiFpga.so")
        except CompilerNotFound:
            why = (f"no {CROSS_CC} on the PATH to build libNiFpga.so for armhf "
                   "(apt-get install gcc-arm-linux-gnueabihf)")
    # Paths as this host names them: with -L, qemu-user maps a guest path into the root for open(), but not for
    # every system call (stat, for one: os.path.exists("/opt/...") is False in the guest), so none is relied on.
    return Stage(root, str(base / "src"), str(base / "site"), lib, why)


#: The guest interpreter's flags: no user site-packages (-s), no script folder on sys.path (-P). Not -I: it
#: implies -E, which ignores PYTHONHASHSEED, and a random hash seed moves the count by about 0.1 % run to run
#: (dict and set layouts of strings). The environment is the guest's whole one (:func:`guest_env`) instead.
GUEST_FLAGS = ("-s", "-P")


def guest_env() -> dict[str, str]:
    """The guest's whole environment: nothing of this host's but a PATH, a locale and a fixed hash seed."""
    return {"PATH": "/usr/bin:/bin", "LANG": "C.UTF-8", "PYTHONHASHSEED": "0"}


def count_cycles(st: Stage, config: str, cycles: int, plugin: Path) -> GuestRun:
    """One guest run of ``config`` for ``cycles`` cycles."""
    argv = _guest_argv(st, config, cycles)
    r = run_counted(argv, plugin, prefix=st.root, env=guest_env())
    if r.returncode != 0:
        raise RuntimeError(f"{config}: the guest run of {cycles} cycles exited {r.returncode}: {r.stdout[-300:]}"
                           f"{r.stderr[-300:]}")
    return r


def _guest_argv(st: Stage, config: str, cycles: int) -> list[str]:
    """The guest command line of one run; its files go to a fixed folder, emptied first (the same path in every
    run: a random name's draws would vary the count by a few hundred instructions)."""
    work = st.root / "tmp" / "mwomr-insn-work"
    if work.exists():
        shutil.rmtree(work)
    return [str(st.root / "usr" / "bin" / "python3"), *GUEST_FLAGS, f"{st.src}/mwomr/tools/target/insn_cycle.py",
            "--src", st.src, "--site", st.site, "--config", config, "--cycles", str(cycles), "--work", str(work),
            *(["--lib", st.lib] if st.lib is not None else [])]


def warm_up(st: Stage, config: str) -> None:
    """One uncounted guest run of ``config`` (1 cycle), so that the imports it makes are compiled to byte code
    (``__pycache__``) before the two counted runs: else the first counted run compiles them and the second loads
    them, and the difference is not the cycles'."""
    argv = _guest_argv(st, config, 1)
    r = subprocess.run([qemu_arm(), "-L", str(st.root), *argv], capture_output=True, text=True, check=False,
                       env=guest_env(), timeout=900)
    if r.returncode != 0:
        tail = " | ".join((r.stderr.strip().splitlines() or ["(no stderr)"])[-3:])
        raise RuntimeError(f"{config}: the guest's warm-up run exited {r.returncode}: {tail}")


def count_config(st: Stage, config: str, cycles: int, plugin: Path) -> dict[str, Any]:
    """Instructions per cycle of ``config``: ``(C(2N) - C(N)) / N``, with both counts and the guest's summary."""
    warm_up(st, config)
    a = count_cycles(st, config, cycles, plugin)
    b = count_cycles(st, config, 2 * cycles, plugin)
    summary = json.loads(b.stdout.strip().splitlines()[-1])
    return {"config": config, "insns_per_cycle": (b.insns - a.insns) / cycles, "cycles": cycles,
            "count_n": a.insns, "count_2n": b.insns, "startup_insns": 2 * a.insns - b.insns,
            "guest_python": summary["python"], "guest_machine": summary["machine"],
            "final_state": summary["final_state"], "hot_path": summary.get("hot_path"),
            "rtt_samples_2n": summary.get("rtt_samples"), "timestamp_option": summary.get("timestamp_option")}


#: Where count reports are kept, by the digest of everything a count depends on (:func:`inputs_digest`).
CACHE_DIR = PACKAGE / "build" / "insn"


def inputs_digest(root: Path, configs: Sequence[str], cycles: int, qemu: str) -> str:
    """sha256 over what a count depends on: the package's sources (.py, .toml, .c), the bundled packages', the
    plugin's, the guest interpreter (its file name and size), qemu's version, the configurations and N. A count is
    deterministic, so a report with the same digest is the count again (``mwomr bench`` reuses the gate's)."""
    import hashlib

    h = hashlib.sha256()
    folders = [PACKAGE / d for d in ("firmware", "hal", "host_sim", "tools")] + _site_packages()
    for folder in folders:
        for f in sorted(folder.rglob("*")):
            if f.suffix in (".py", ".toml", ".c") and "__pycache__" not in f.parts:
                h.update(str(f.relative_to(folder.parent)).encode() + b"\0" + f.read_bytes())
    interp = (root / "usr" / "bin" / "python3").resolve()  # python3 -> python3.11, a relative link in the root
    h.update(f"{interp.name} {interp.stat().st_size if interp.exists() else -1}".encode())
    h.update(f"|{qemu}|{','.join(configs)}|{cycles}".encode())
    return h.hexdigest()[:16]


def count_all(configs: Sequence[str], cycles: int, root: Path = DEFAULT_ROOT, repeat: int = 1,
              say: Callable[[str], None] = lambda s: None, reuse: bool = True) -> dict[str, Any]:
    """Count every configuration (``repeat`` times each, to show it repeats); the report's JSON.

    With ``reuse`` a report of the same inputs (:func:`inputs_digest`) under ``build/insn`` is returned as it is,
    marked ``"reused"``; a fresh count is written there. Raises :class:`Unavailable` when the plugin, qemu-arm
    or the root cannot be had.
    """
    plugin = build_plugin()
    exe = qemu_arm()
    if not (root / "usr" / "bin" / "python3").exists():
        raise Unavailable(f"no armhf root at {root} (bash tools/target/armv7.sh builds build/armhf-root, as root)")
    digest = inputs_digest(root, configs, cycles, qemu_version(exe))
    cached = CACHE_DIR / f"report-{digest}.json"
    if reuse and repeat == 1 and cached.is_file():
        report: dict[str, Any] = json.loads(cached.read_text())
        report["reused"] = str(cached)
        say(f"insn: the counts of these inputs are in {cached} (a count does not move with the load): reused")
        return report
    t0 = time.monotonic()
    st = stage(root)
    say(f"insn: staged the tree in {root / GUEST_DIR} ({time.monotonic() - t0:.0f} s)")
    rows: list[dict[str, Any]] = []
    skipped: dict[str, str] = {}
    failed: dict[str, str] = {}
    for name in configs:
        if name in NIFPGA_CONFIGS and st.lib is None:
            skipped[name] = str(st.lib_missing)
            continue
        if name in PYTHON_CAN_CONFIGS and not (root / GUEST_DIR / "site" / "can").is_dir():
            skipped[name] = "python-can is not installed on this host (pip install python-can)"
            continue
        runs = []
        try:
            for _ in range(repeat):
                say(f"insn: counting {name}, {cycles} and {2 * cycles} cycles")
                runs.append(count_config(st, name, cycles, plugin))
        except (RuntimeError, subprocess.TimeoutExpired, ValueError, KeyError) as exc:
            # A configuration whose guest run fails is reported (the gate fails on it) and the others still counted.
            failed[name] = " ".join(str(exc).split())[-600:]
            say(f"insn: {name} FAILED: {failed[name]}")
            continue
        row = runs[0]
        say(f"insn: {name}: {row['insns_per_cycle']:.0f} instructions per cycle "
            f"({time.monotonic() - t0:.0f} s wall since the start)")
        row["repeats"] = [r["insns_per_cycle"] for r in runs]
        row["projection"] = projection(row["insns_per_cycle"])
        rows.append(row)
    report = {"qemu": qemu_version(exe), "guest_python": rows[0]["guest_python"] if rows else None,
              "cycles": cycles, "method": "difference of N and 2N cycles, PYTHONHASHSEED=0",
              "cpu_hz": CPU_HZ, "cpi_band": list(CPI_BAND), "configs": rows, "skipped": skipped,
              "failed": failed, "inputs_digest": digest, "wall_s": time.monotonic() - t0}
    report["can_ratio"] = can_ratio(report)
    if not failed:  # only a whole count is kept for reuse
        CACHE_DIR.mkdir(parents=True, exist_ok=True)
        cached.write_text(json.dumps(report, indent=2) + "\n")
    return report


# -- the projection ---------------------------------------------------------------------------------------------


def projection(insns_per_cycle: float, cpi_band: Sequence[float] = CPI_BAND, cpu_hz: float = CPU_HZ,
               rates_hz: Sequence[int] = RATES_HZ) -> dict[str, Any]:
    """Time per cycle on the Cortex-A9 at both ends of the CPI band [us], the share of each rate's period, and
    which rates fit within ``BUDGET_SHARE`` of their period at the band's upper end (the pessimistic one)."""
    lo_us, hi_us = (insns_per_cycle * c / cpu_hz * 1e6 for c in cpi_band)
    shares = {str(r): [lo_us * r / 1e6, hi_us * r / 1e6] for r in rates_hz}
    return {"us": [lo_us, hi_us], "share_of_period": shares,
            "fits_upper": [int(r) for r in rates_hz if hi_us * r / 1e6 <= BUDGET_SHARE],
            "fits_lower": [int(r) for r in rates_hz if lo_us * r / 1e6 <= BUDGET_SHARE]}


# -- baseline and gate ------------------------------------------------------------------------------------------


def load_baseline(path: Path) -> dict[str, Any]:
    """The baseline's JSON, checked: ``{"qemu": str, "guest_python": str, "configs": {name: insns_per_cycle}}``."""
    try:
        data = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise BaselineError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise BaselineError(f"{path}: cannot be read ({exc})") from None
    except json.JSONDecodeError as exc:
        raise BaselineError(f"{path}: not JSON ({exc.msg} at line {exc.lineno})") from None
    if not isinstance(data, dict) or not isinstance(data.get("configs"), dict) or not data["configs"]:
        raise BaselineError(f"{path}: no \"configs\" object of configuration -> instructions per cycle")
    for name, v in data["configs"].items():
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not v > 0:
            raise BaselineError(f"{path}: configs.{name} = {v!r}: must be a positive number of instructions")
    for key in ("qemu", "guest_python"):
        if not isinstance(data.get(key), str):
            raise BaselineError(f"{path}: no \"{key}\" string (the version the baseline was taken on)")
    return data


def gate(current: dict[str, float], baseline: dict[str, float], tolerance: float = GATE_TOLERANCE
         ) -> tuple[list[str], list[str]]:
    """Compare counts per cycle: (failures, notes). A configuration fails when it grew by more than
    ``tolerance`` of its baseline; one in the baseline but not counted now is a note (it was skipped, with its
    reason), as is one counted but not in the baseline."""
    fails: list[str] = []
    notes: list[str] = []
    for name, base in baseline.items():
        if name not in current:
            notes.append(f"{name}: in the baseline, not counted now")
            continue
        growth = current[name] / base - 1.0
        line = (f"{name}: {current[name]:.0f} instructions per cycle against {base:.0f} in the baseline "
                f"({100 * growth:+.1f} %)")
        # Compared as a difference, not as a ratio minus one: 1100 / 1000 - 1 is 0.10000000000000009 in floats.
        (fails if current[name] - base > tolerance * base else notes).append(line)
    for name in current:
        if name not in baseline:
            notes.append(f"{name}: {current[name]:.0f} per cycle, not in the baseline")
    return fails, notes


REFRESH_HINT = ("to take a new baseline deliberately (a change that is meant to cost more, or a new QEMU or "
                "CPython): python -m mwomr.tools.target.insn gate --refresh, and commit "
                "tools/target/insn_baseline.json with the reason in the message")


def baseline_record(report: dict[str, Any]) -> dict[str, Any]:
    """The baseline file's content from a count report."""
    return {"qemu": report["qemu"], "guest_python": report["guest_python"], "cycles": report["cycles"],
            "method": report["method"],
            "configs": {r["config"]: r["insns_per_cycle"] for r in report["configs"]},
            "skipped": dict(report.get("skipped", {})),
            # python-can's receive timestamp option in the count (SO_TIMESTAMP: the harness's substitute)
            "timestamp_options": {r["config"]: r["timestamp_option"] for r in report["configs"]
                                  if r.get("timestamp_option")}}


def merge_baseline(base: dict[str, Any], record: dict[str, Any]) -> dict[str, Any]:
    """``base`` with the configurations of ``record`` (a partial count) replaced, and removed from its skipped
    ones. Refuses (ValueError) a record taken on another QEMU or guest CPython: a baseline is of one version."""
    for key in ("qemu", "guest_python"):
        if base.get(key) != record.get(key):
            raise ValueError(f"the baseline's {key} is {base.get(key)!r}, this count's {record.get(key)!r}: refresh "
                             "every configuration (gate --refresh without --config)")
    out = dict(base)
    out["configs"] = {**base["configs"], **record["configs"]}
    out["timestamp_options"] = {k: v for k, v in {**base.get("timestamp_options", {}),
                                                  **record.get("timestamp_options", {})}.items()
                                if k not in record["configs"] or k in record.get("timestamp_options", {})}
    out["skipped"] = {k: v for k, v in {**base.get("skipped", {}), **record.get("skipped", {})}.items()
                      if k not in out["configs"]}
    return out


def _refresh(path: Path, report: dict[str, Any], partial: bool) -> int:
    """Write the baseline from ``report`` (merged into the existing one where ``partial``); 1 if anything failed
    to count (nothing written)."""
    print(format_text(report))
    if report.get("failed"):
        print(f"insn: FAIL: not written: {', '.join(report['failed'])} could not be counted")
        return 1
    record = baseline_record(report)
    stamp = (f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, gate --refresh"
             f"{' --config ' + ' --config '.join(record['configs']) if partial else ''} "
             f"(load average {os.getloadavg()[0]:.1f})")
    if report.get("reused"):
        stamp += f", the count of the same inputs in {Path(str(report['reused'])).name}"
    if partial:
        base = load_baseline(path)
        try:
            record = merge_baseline(base, record)
        except ValueError as exc:
            print(f"insn: FAIL: not written: {exc}")
            return 1
        record["counted"] = f"{base.get('counted', '?')}; {', '.join(report_configs(report))}: {stamp}"
    else:
        record["counted"] = stamp
    path.write_text(json.dumps(record, indent=2) + "\n")
    print(f"insn: baseline written to {path}: commit it with the reason")
    return 0


def report_configs(report: dict[str, Any]) -> list[str]:
    """The configurations a report counted, in its order."""
    return [str(r["config"]) for r in report["configs"]]


def report_from_baseline(path: Optional[Path] = None) -> dict[str, Any]:
    """A count report made of the baseline's counts (default: the committed one; no count taken now), each with
    its projection: what ``mwomr bench`` shows where the counter cannot run. ``"source"`` says where they come
    from."""
    path = BASELINE if path is None else path
    base = load_baseline(path)
    options = base.get("timestamp_options", {})
    rows = [{"config": name, "insns_per_cycle": float(v), "repeats": [float(v)], "projection": projection(float(v)),
             "timestamp_option": options.get(name)} for name, v in base["configs"].items()]
    return {"qemu": base["qemu"], "guest_python": base["guest_python"], "cycles": base.get("cycles", "?"),
            "method": base.get("method", "?"), "cpu_hz": CPU_HZ, "cpi_band": list(CPI_BAND), "configs": rows,
            "skipped": dict(base.get("skipped", {})), "source": f"the committed baseline {Path(path).name}"}


def report_source(report: dict[str, Any]) -> str:
    """Where a report's counts come from, for people: counted now, a reused count of the same inputs, or the
    baseline."""
    if report.get("source"):
        return str(report["source"])
    if report.get("reused"):
        return f"a count of these same inputs, reused from {report['reused']} (a count does not move with the load)"
    return "counted now"


def can_ratio(report: dict[str, Any]) -> Optional[dict[str, Any]]:
    """python-can's count per cycle over the stdlib driver's, where both were counted (in one run or one
    baseline), with the timestamp option python-can ran with; else None."""
    rows = {r["config"]: r for r in report["configs"]}
    std, pcan = rows.get("can-stdlib"), rows.get("can-python-can")
    if std is None or pcan is None:
        return None
    a, b = float(std["insns_per_cycle"]), float(pcan["insns_per_cycle"])
    return {"stdlib": a, "python_can": b, "ratio": b / a, "timestamp_option": pcan.get("timestamp_option")}


def can_ratio_line(report: dict[str, Any]) -> Optional[str]:
    """The ratio for people, or None."""
    r = can_ratio(report)
    if r is None:
        return None
    line = (f"CAN I/O per cycle: the stdlib driver {r['stdlib']:.0f} instructions beside python-can's "
            f"{r['python_can']:.0f} ({r['ratio']:.2f}x)")
    if r["timestamp_option"] == "SO_TIMESTAMP":
        line += f"; {TIMESTAMP_NOTE}"
    return line


# -- the text report --------------------------------------------------------------------------------------------


def format_text(report: dict[str, Any]) -> str:
    """The counts and their projection, for people."""
    lo, hi = report["cpi_band"]
    out = [f"ARMv7 guest instructions per loop cycle ({report['qemu']}; guest CPython {report['guest_python']}; "
           f"{report['method']}, N = {report['cycles']})",
           f"  projected to a {report['cpu_hz'] / 1e6:.0f} MHz Cortex-A9 at CPI {lo:g} to {hi:g} "
           "(docs/target-budget.md gives the band's sources)",
           f"  {'configuration':<18}{'insns/cycle':>13}{'repeats':>10}{'us at CPI':>16}{'share of 1 ms':>16}"
           f"  fits (CPI {hi:g})"]
    for r in report["configs"]:
        p = r["projection"]
        rep = "same" if len(set(r["repeats"])) == 1 else "DIFFER"
        out.append(f"  {r['config']:<18}{r['insns_per_cycle']:>13.0f}{rep if len(r['repeats']) > 1 else '-':>10}"
                   f"{p['us'][0]:>8.0f}-{p['us'][1]:<7.0f}{100 * p['share_of_period']['1000'][0]:>8.1f}-"
                   f"{100 * p['share_of_period']['1000'][1]:<6.1f}%  "
                   + (", ".join(f"{h} Hz" for h in p["fits_upper"]) or "none of 1000/500/250 Hz"))
    for name, why in report["skipped"].items():
        out.append(f"  {name:<18}{why}")
    for name, why in report.get("failed", {}).items():
        out.append(f"  {name:<18}FAILED: {why}")
    line = can_ratio_line(report)
    if line is not None:
        out.append(f"  {line}")
    out.append(f"  source: {report_source(report)}")
    return "\n".join(out)


def format_markdown(report: dict[str, Any]) -> str:
    """The docs' tables (docs/target-budget.md): per configuration the count, the projected time and share of each
    rate's period at both ends of the CPI band, and the fastest rate whose period the band's upper end keeps
    within 50 % and within the doctor's 60 %."""
    lo, hi = report["cpi_band"]
    rates = [str(r) for r in RATES_HZ]
    out = [f"| configuration | insns/cycle | us at CPI {lo:g} | us at CPI {hi:g} | "
           + " | ".join(f"share of {r} Hz" for r in rates) + " |",
           "|---|---:|---:|---:|" + "---:|" * len(rates)]
    for r in report["configs"]:
        p = r["projection"]
        shares = " | ".join(f"{100 * p['share_of_period'][k][0]:.0f}-{100 * p['share_of_period'][k][1]:.0f} %"
                            for k in rates)
        out.append(f"| `{r['config']}` | {r['insns_per_cycle']:.0f} | {p['us'][0]:.0f} | {p['us'][1]:.0f} | "
                   f"{shares} |")
    out += ["", f"| configuration | upper end (CPI {hi:g}) <= 50 % of the period | upper end <= 60 % "
            "(doctor's rule) | lower end (CPI " f"{lo:g}) <= 60 % |", "|---|---|---|---|"]
    for r in report["configs"]:
        hi_us = r["projection"]["us"][1]
        lo_us = r["projection"]["us"][0]

        def fits(t_us: float, share: float) -> str:
            ok = [f"{h} Hz" for h in RATES_HZ if t_us * h / 1e6 <= share]
            return ", ".join(ok) or "none of " + "/".join(str(h) for h in RATES_HZ) + " Hz"
        out.append(f"| `{r['config']}` | {fits(hi_us, 0.5)} | {fits(hi_us, BUDGET_SHARE)} | "
                   f"{fits(lo_us, BUDGET_SHARE)} |")
    line = can_ratio_line(report)
    if line is not None:
        out += ["", line + "."]
    return "\n".join(out)


# -- the command line -------------------------------------------------------------------------------------------


def _parse(argv: Optional[Sequence[str]]) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m mwomr.tools.target.insn", description=(__doc__ or "").split("\n\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    for name in ("count", "gate"):
        s = sub.add_parser(name)
        s.add_argument("--root", type=Path, default=DEFAULT_ROOT, help="the armhf root (default build/armhf-root)")
        s.add_argument("--cycles", type=int, default=DEFAULT_CYCLES, help="N: the runs are N and 2N cycles")
        s.add_argument("--config", action="append", choices=sorted(CONFIGS), help="default: all")
        s.add_argument("--json", action="store_true")
        s.add_argument("--markdown", action="store_true", help="the docs' tables (docs/target-budget.md)")
        s.add_argument("--fresh", action="store_true", help="count even where a report of the same inputs exists")
    sub.choices["count"].add_argument("--repeat", type=int, default=1, help="count each configuration this often")
    sub.choices["count"].add_argument("--baseline-only", action="store_true",
                                      help="count nothing: the committed baseline's counts and their projection")
    g = sub.choices["gate"]
    g.add_argument("--baseline", type=Path, default=BASELINE)
    g.add_argument("--tolerance", type=float, default=GATE_TOLERANCE, help="allowed growth, a fraction (0.10)")
    g.add_argument("--current", type=Path, help="a count report (JSON) to gate instead of counting now")
    g.add_argument("--refresh", action="store_true", help="count and write the baseline file")
    sub.add_parser("selftest")
    return p.parse_args(argv)


def _check_args(a: argparse.Namespace) -> Optional[str]:
    if a.cmd == "selftest":
        return None
    if a.cycles < 1:
        return f"--cycles {a.cycles}: must be >= 1"
    if a.cmd == "count" and a.repeat < 1:
        return f"--repeat {a.repeat}: must be >= 1"
    if a.json and a.markdown:
        return "--json and --markdown: one output at a time"
    if a.cmd == "count" and a.baseline_only:
        try:
            load_baseline(BASELINE)
        except BaselineError as exc:
            return f"--baseline-only: {exc}"
    if a.cmd == "gate":
        if not 0.0 < a.tolerance < 10.0:
            return f"--tolerance {a.tolerance}: must be a fraction > 0 (0.10 is 10 %)"
        if a.refresh and a.current is not None:
            return "--refresh counts now: not with --current"
        if not a.refresh or a.config:  # a partial refresh keeps the other configurations' baseline
            try:
                base = load_baseline(a.baseline)
            except BaselineError as exc:
                return f"--baseline {exc}"
            if a.refresh and a.cycles != base.get("cycles", a.cycles):
                return (f"--cycles {a.cycles}: the baseline {a.baseline} was counted with N = {base['cycles']}; "
                        "a partial refresh (--config) must use the same N")
        if a.current is not None and not a.current.is_file():
            return f"--current {a.current}: no such file"
    return None


def main(argv: Optional[Sequence[str]] = None) -> int:
    a = _parse(argv)
    err = _check_args(a)
    if err is not None:
        print(f"insn: error: {err}", file=sys.stderr)
        return 2
    say = lambda s: print(s, file=sys.stderr, flush=True)  # noqa: E731
    try:
        if a.cmd == "selftest":
            res = selftest(build_plugin())
            for r in res["rows"]:
                print(f"insn: loop of n = {r['n']}: counted {r['counted']}, expected 2 n + 3 = {r['expected']}")
            return 0 if res["exact"] else 1
        if a.cmd == "gate" and a.current is not None:
            report = json.loads(a.current.read_text())
        elif a.cmd == "count" and a.baseline_only:
            report = report_from_baseline()
        else:
            report = count_all(a.config or list(CONFIGS), a.cycles, a.root, getattr(a, "repeat", 1), say,
                               reuse=not a.fresh)
    except Unavailable as exc:
        print(f"insn: SKIPPED: {exc}")
        return 0
    if a.cmd == "count":
        print(json.dumps(report, indent=2) if a.json else format_markdown(report) if a.markdown
              else format_text(report))
        return 0
    if a.refresh:
        return _refresh(a.baseline, report, partial=bool(a.config))
    base = load_baseline(a.baseline)
    current = {r["config"]: float(r["insns_per_cycle"]) for r in report["configs"]}
    fails, notes = gate(current, {k: float(v) for k, v in base["configs"].items()}, a.tolerance)
    print(format_text(report) if not a.json else json.dumps(report, indent=2))
    print(f"insn: baseline {a.baseline.name} taken on {base['qemu']}, guest CPython {base['guest_python']}")
    if report.get("qemu") != base["qemu"] or report.get("guest_python") != base["guest_python"]:
        print(f"insn: note: counted now on {report.get('qemu')}, guest CPython {report.get('guest_python')}: "
              "another version may count differently")
    for line in notes:
        print(f"insn: ok: {line}")
    for line in fails:
        print(f"insn: FAIL: {line}: more than {100 * a.tolerance:.0f} % over the baseline")
    for name, why in report.get("failed", {}).items():
        print(f"insn: FAIL: {name}: its guest run failed, so it was not counted: {why}")
    if fails or report.get("failed"):
        print(f"insn: {REFRESH_HINT}")
        return 1
    print(f"insn: gate passed (no configuration grew by more than {100 * a.tolerance:.0f} %)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
