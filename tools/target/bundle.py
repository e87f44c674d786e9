"""``mwomr target bundle``: one tarball that carries everything the target needs to run mwomr, Python included.

ARM NI Linux RT (the myRIO's OS) has Python 3.5 and glibc 2.24 (issue 18), so the bundle brings a relocatable
CPython that the user supplies (``--python``: for example a python-build-standalone ``install_only`` archive
for ``armv7-unknown-linux-gnueabihf``), and before packing reads the GNU symbol versions of that interpreter and
of every ELF file under it (``tools/target/elf.py``), refusing anything that needs a glibc newer than the target's.

The tarball holds one folder, ``mwomr-target/``::

    python/        the supplied CPython, as it came
    site/          mwomr (its wheel: --wheel, or built from the source tree, or rebuilt from the installed
                   distribution's own files; without its host dependencies) and the pure-Python
                   packages the target path needs (firmware/target.py: nifpga and its dependency future; tomli
                   below Python 3.11), installed with pip --target
    wheels/        those wheels, as fetched
    robot.toml     the robot's configuration, validated with the project's loader
    bin/mwomr      the launcher: the bundle's CPython on the bundle's packages, nothing of the system's Python
    init/mwomr     the SysV service script (tools/myrio/mwomr.init)
    bundle.json    what is inside: versions, the glibc check's result, sha256 of every wheel

    python -m mwomr.tools.target.bundle --python cpython-3.11.x-armv7-unknown-linux-gnueabihf-install_only.tar.gz \
        --config robot.toml [--out dist/mwomr-target.tar.gz] [--glibc 2.24] [--arch armv7hf] [--wheels DIR] \
        [--wheel mwomr-X-py3-none-any.whl]

Bad input (a missing file, a configuration that fails validation, an interpreter of the wrong architecture or
too old, a --wheel that is not one) is one line on stderr and exit status 2, before anything is unpacked, copied,
built or fetched: the interpreter's architecture and version come from the archive's metadata alone (its member
names and the ELF header of its ``bin/python3.X``, read from the stream: :func:`precheck_interpreter`). Only the
glibc check needs the archive unpacked, since it reads every ELF file in it.

Where the mwomr wheel comes from (:func:`mwomr_wheel`): ``--wheel`` when given; else, from a source checkout
(an editable install), ``pip wheel`` of the tree; else, from a regular install, the installed distribution's own
files as its RECORD lists them, packed again into a wheel (:func:`wheel_from_installed`) -- no source tree needed.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
import tarfile
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

from ...firmware.target import PYTHON_FLOOR, TARGET_GLIBC, bundled_requirements
from . import elf
from .service import INIT_SCRIPT

ROOT = Path(__file__).resolve().parents[2]  # the project tree (the folder mapped to the mwomr package)
SERVICE_SCRIPT = INIT_SCRIPT  # shipped in the wheel too (package data): `mwomr service install` writes it
TOP = "mwomr-target"

# What the target's ELF files must be, by --arch: (e_machine name, bits, ARM float ABI or None, loader).
# armv7hf: ARM NI Linux RT is built for MACHINE = xilinx-zynqhf (ni/nilrt's README), DEFAULTTUNE cortexa9hf-vfpv3
# (ni/meta-nilrt conf/machine/xilinx-zynqhf.conf): hard-float EABI, loader /lib/ld-linux-armhf.so.3.
# x86_64: the x64 NI Linux RT targets (cRIO-903x, PXI), and this machine in tests.
ARCHES: dict[str, tuple[str, int, str | None, str]] = {
    "armv7hf": ("arm", 32, "hard", "/lib/ld-linux-armhf.so.3"),
    "x86_64": ("x86_64", 64, None, "/lib64/ld-linux-x86-64.so.2"),
}


class BundleError(Exception):
    """A bad input or a refused interpreter: one line for the user."""


@dataclass
class BundleSpec:
    """What to bundle; :func:`validate` checks it before any work."""

    python: Path
    config: Path
    out: Path
    glibc: tuple[int, ...] = TARGET_GLIBC
    arch: str = "armv7hf"
    wheels: Path | None = None  # a folder of wheels to resolve from instead of PyPI
    wheel: Path | None = None  # the mwomr wheel to bundle (default: mwomr_wheel's rule)
    service: Path = SERVICE_SCRIPT
    pip: Sequence[str] = field(default_factory=lambda: (sys.executable, "-m", "pip"))


@dataclass
class Interpreter:
    """A relocatable CPython found in an unpacked archive."""

    prefix: Path  # the folder holding bin/ and lib/
    executable: Path  # bin/python3.X (the ELF file, symlinks resolved)
    version: tuple[int, int]
    report: elf.TreeReport


def validate(spec: BundleSpec) -> None:
    """Every check that needs no unpacking, building or fetching. Raises BundleError (one line)."""
    if spec.arch not in ARCHES:
        raise BundleError(f"--arch {spec.arch!r}: must be one of {', '.join(ARCHES)}")
    if not spec.python.exists():
        raise BundleError(f"--python {spec.python}: no such file")
    if spec.python.is_file():
        if spec.python.name.endswith((".zst", ".zstd")):
            raise BundleError(f"--python {spec.python}: zstandard archives need a module outside the standard "
                              "library; use the install_only .tar.gz of the same build")
        if not tarfile.is_tarfile(spec.python):
            raise BundleError(f"--python {spec.python}: not a tar archive (.tar.gz, .tar.xz, .tar.bz2)")
    if not spec.config.is_file():
        raise BundleError(f"--config {spec.config}: no such file")
    from ...firmware.config import ConfigError, load_config
    from .doctor import config_schemas

    try:
        load_config(spec.config, config_schemas())
    except ConfigError as exc:
        raise BundleError(f"--config {spec.config}: {exc}") from None
    if spec.wheels is not None and not spec.wheels.is_dir():
        raise BundleError(f"--wheels {spec.wheels}: no such folder")
    if not spec.service.is_file():
        raise BundleError(f"service script {spec.service}: no such file")
    if spec.out.exists() and spec.out.is_dir():
        raise BundleError(f"--out {spec.out}: is a folder; give the tarball's file name")
    if spec.wheel is not None:
        import zipfile

        if not spec.wheel.is_file():
            raise BundleError(f"--wheel {spec.wheel}: no such file")
        if not re.fullmatch(r"mwomr-[^-]+-py3-none-any\.whl", spec.wheel.name) or not zipfile.is_zipfile(spec.wheel):
            raise BundleError(f"--wheel {spec.wheel}: not an mwomr wheel (mwomr-VERSION-py3-none-any.whl, a zip)")
    precheck_interpreter(spec)


_EXE_NAME = re.compile(r"(?:.*/)?bin/python(\d+)\.(\d+)t?")


def _arch_problem(info: elf.ElfFile, arch: str) -> str | None:
    """Why ``info`` cannot run on ``arch`` ("is 64-bit x86_64; --arch armv7hf needs ..."), or None."""
    want_machine, want_bits, want_abi, want_loader = ARCHES[arch]
    what = f"{info.bits}-bit {info.machine}" + (f" {info.float_abi}-float" if info.float_abi else "")
    if (info.machine, info.bits) != (want_machine, want_bits) or (want_abi and info.float_abi != want_abi):
        want = f"{want_bits}-bit {want_machine}" + (f" {want_abi}-float" if want_abi else "")
        return f"is {what}; --arch {arch} needs {want}"
    if info.interpreter not in (None, want_loader):
        return f"asks for the loader {info.interpreter}, the target has {want_loader}"
    return None


def precheck_interpreter(spec: BundleSpec) -> tuple[str, tuple[int, int]]:
    """The interpreter's architecture and version from the archive's metadata, before anything is unpacked or
    copied: a tarball is read as a stream up to its ``bin/python3.X`` (whose ELF header and program headers are
    read from the member, nothing written); a folder's ``bin/python3`` is read in place.

    Returns (member name, version). Raises BundleError naming the user's file.
    """
    src = spec.python
    if src.is_dir():
        try:
            _prefix, exe, version = find_interpreter(src)
        except BundleError as exc:
            raise BundleError(f"--python {src}: {exc}") from None
        name = str(exe.relative_to(src)) if exe.is_relative_to(src) else str(exe)
        try:
            info = elf.read_elf(exe)
        except elf.ElfError as exc:
            raise BundleError(f"--python {src}: {exc}") from None
    else:
        found = None
        try:
            with tarfile.open(src, "r|*") as tf:
                for m in tf:
                    match = _EXE_NAME.fullmatch(m.name)
                    if match and m.isfile():
                        fh = tf.extractfile(m)
                        if fh is None:
                            continue
                        found = (m.name, (int(match.group(1)), int(match.group(2))), elf.read_elf(m.name, fh))
                        break
        except (tarfile.TarError, OSError, EOFError) as exc:
            raise BundleError(f"--python {src}: cannot read the archive: {exc}") from None
        except elf.ElfError as exc:
            raise BundleError(f"--python {src}: {exc}") from None
        if found is None:
            raise BundleError(f"--python {src}: no bin/python3.X in the archive (an install_only CPython has "
                              "python/bin/python3.X)")
        name, version, info = found
    problem = _arch_problem(info, spec.arch)
    if problem:
        raise BundleError(f"--python {src}: its interpreter {name} {problem}")
    if version < PYTHON_FLOOR:
        raise BundleError(f"--python {src}: CPython {version[0]}.{version[1]} is below the target's floor "
                          f"{'.'.join(map(str, PYTHON_FLOOR))} (firmware/target.py)")
    return name, version


def _safe_extract(archive: Path, dest: Path) -> None:
    with tarfile.open(archive) as tf:
        for m in tf.getmembers():
            target = os.path.normpath(os.path.join(dest, m.name))
            if m.name.startswith("/") or not target.startswith(str(dest)) or m.isdev():
                raise BundleError(f"--python {archive}: member {m.name!r} would land outside the bundle")
        if hasattr(tarfile, "data_filter"):
            tf.extractall(dest, filter="tar")  # keeps symlinks and modes; Python >= 3.12 (and 3.11.4+)
        else:  # pragma: no cover - older Pythons, members checked above
            tf.extractall(dest)


def find_interpreter(tree: Path) -> tuple[Path, Path, tuple[int, int]]:
    """(prefix, interpreter ELF, (major, minor)) of the one CPython under ``tree`` (``python/`` of an
    install_only archive, or any folder with ``bin/python3`` and ``lib/python3.X/``)."""
    # The two layouts it is documented for first (a folder walk of a whole host CPython, ~60 000 files, cost
    # 0.3 s of CPU before the refusal of a wrong architecture); any other place under tree after.
    cands = [p for p in (tree / "bin" / "python3", tree / "python" / "bin" / "python3")
             if p.is_file() or p.is_symlink()]
    if not cands:
        cands = sorted(p for p in tree.rglob("python3") if p.parent.name == "bin" and (p.is_file() or p.is_symlink()))
    if not cands:
        raise BundleError("no bin/python3 in the --python archive")
    prefix = cands[0].parent.parent
    versions = sorted({(int(m.group(1)), int(m.group(2))) for p in (prefix / "lib").glob("python3.*")
                       if (m := re.fullmatch(r"python(\d+)\.(\d+)t?", p.name)) and (p / "os.py").is_file()})
    if len(versions) != 1:
        raise BundleError(f"cannot tell the Python version: {prefix / 'lib'} holds "
                          f"{len(versions)} standard libraries (lib/python3.X/os.py)")
    exe = (cands[0].parent / os.readlink(cands[0])) if cands[0].is_symlink() else cands[0]
    exe = Path(os.path.normpath(exe))
    if not exe.is_file() or not exe.resolve().is_relative_to(prefix.resolve()):
        raise BundleError(f"bin/python3 points outside the archive ({exe})")
    return prefix, exe, versions[0]


def check_interpreter(prefix: Path, exe: Path, version: tuple[int, int], arch: str,
                      glibc: Sequence[int]) -> Interpreter:
    """Refuse an interpreter of the wrong architecture, below the floor, or needing a newer glibc.

    Raises BundleError naming the file and, for glibc, the symbol and version.
    """
    want_machine, want_bits, _want_abi, _want_loader = ARCHES[arch]
    v = ".".join(map(str, version))
    if version < PYTHON_FLOOR:
        raise BundleError(f"the --python archive holds CPython {v}, below the target's floor "
                          f"{'.'.join(map(str, PYTHON_FLOOR))} (firmware/target.py)")
    try:
        main = elf.read_elf(exe)
    except elf.ElfError as exc:
        raise BundleError(f"{exe.name}: {exc}") from None
    problem = _arch_problem(main, arch)
    if problem:
        raise BundleError(f"{exe.relative_to(prefix.parent)} {problem}")
    report = elf.scan([prefix], root=prefix.parent)
    strays = [f for f in report.files if (f.machine, f.bits) != (want_machine, want_bits)]
    if strays:
        raise BundleError(f"{os.path.relpath(strays[0].path, prefix.parent)} is {strays[0].bits}-bit "
                          f"{strays[0].machine}, not {want_machine} ({len(strays)} such files)")
    private = report.private()
    if private:
        f, sym, lib = private[0]
        raise BundleError(f"{f} uses {sym}@GLIBC_PRIVATE from {lib}: tied to the glibc it was built on, refused")
    bad = report.too_new(glibc)
    if bad:
        files = len({n.file for n in bad})
        raise BundleError(f"{bad[0].file} needs {bad[0].symbol}@{bad[0].version_name}, newer than the target's "
                          f"glibc {elf.fmt_version(glibc)} ({len(bad)} symbols in {files} files need more than "
                          f"{elf.fmt_version(glibc)}); use a CPython built for an older glibc")
    return Interpreter(prefix, exe, version, report)


def _pip(spec: BundleSpec, *args: str) -> None:
    cmd = [*spec.pip, "--disable-pip-version-check", "--no-input", *args]
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        last = (res.stderr.strip().splitlines() or ["(no output)"])[-1]
        raise BundleError(f"pip {args[0]} failed: {last}")


def build_wheel(spec: BundleSpec, dest: Path) -> Path:
    """The mwomr wheel of this tree (no dependencies fetched: the bundle installs it with --no-deps).

    Built without build isolation where the running Python can build wheels itself (setuptools with its own
    bdist_wheel, or the wheel package), which saves pip installing setuptools into a fresh environment for every
    bundle; with isolation otherwise (pip then fetches setuptools from PyPI).
    """
    import importlib.util

    def has(name: str) -> bool:
        try:
            return importlib.util.find_spec(name) is not None
        except ImportError:
            return False

    can = has("setuptools") and (has("wheel") or has("setuptools.command.bdist_wheel"))
    iso = ["--no-build-isolation"] if can else []
    # setuptools builds in the tree (build/lib, build/bdist.*, *.egg-info): two builds of one tree at once, two
    # bundles or two test workers, trample each other's files and one fails. One lock per tree serialises them.
    import fcntl

    lock = Path(tempfile.gettempdir()) / f"mwomr-wheel-{hashlib.sha256(str(ROOT).encode()).hexdigest()[:16]}.lock"
    with open(lock, "a") as held:
        fcntl.flock(held, fcntl.LOCK_EX)
        _pip(spec, "wheel", "--no-deps", *iso, "-q", "-w", str(dest), str(ROOT))
    wheels = sorted(dest.glob("mwomr-*.whl"))
    if len(wheels) != 1:
        raise BundleError(f"pip wheel left {len(wheels)} mwomr wheels in {dest}")
    return wheels[0]


def _record_hash(data: bytes) -> str:
    import base64

    return "sha256=" + base64.urlsafe_b64encode(hashlib.sha256(data).digest()).rstrip(b"=").decode("ascii")


#: dist-info files an installer writes: not part of the wheel it installed.
_INSTALL_ONLY = {"INSTALLER", "REQUESTED", "direct_url.json", "RECORD"}


def wheel_from_installed(dest: Path, dist_name: str = "mwomr") -> Path:
    """The wheel of the installed distribution ``dist_name``, packed again from the files its RECORD lists.

    What goes in: the package's files and its ``.dist-info`` (METADATA, WHEEL, entry points, licence, top level),
    each with a fresh sha256 in a new RECORD; what stays out: byte code (``__pycache__``), what the installer wrote
    (INSTALLER, REQUESTED, direct_url.json) and anything outside site-packages (the console scripts, which the
    target's installer writes again from entry_points.txt). A file RECORD lists but that is gone is refused.
    """
    import zipfile
    from importlib import metadata

    try:
        dist = metadata.distribution(dist_name)
    except metadata.PackageNotFoundError:
        raise BundleError(f"{dist_name} is not installed as a distribution here: give its wheel with --wheel") from None
    files = dist.files
    if not files:
        raise BundleError(f"the installed {dist_name} has no RECORD: give its wheel with --wheel")
    info_dir = next((f.parts[0] for f in files if f.parts[0].endswith(".dist-info")), None)
    if info_dir is None:
        raise BundleError(f"the installed {dist_name} has no .dist-info in its RECORD: give its wheel with --wheel")
    wheel_meta = Path(str(dist.locate_file(f"{info_dir}/WHEEL"))).read_text(encoding="utf-8")
    tags = [line.split(":", 1)[1].strip() for line in wheel_meta.splitlines() if line.startswith("Tag:")]
    if tags != ["py3-none-any"]:
        raise BundleError(f"the installed {dist_name} is tagged {tags}, not py3-none-any: give its wheel with --wheel")
    out = dest / f"{dist_name}-{dist.version}-py3-none-any.whl"
    record: list[str] = []
    with zipfile.ZipFile(out, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for f in sorted(files, key=str):
            rel = str(f).replace(os.sep, "/")
            if rel.startswith("../") or "__pycache__" in f.parts or rel.endswith(".pyc"):
                continue
            if f.parts[0] == info_dir and f.name in _INSTALL_ONLY:
                continue
            path = Path(str(dist.locate_file(f)))
            if not path.is_file():
                raise BundleError(f"the installed {dist_name} lacks {rel}, which its RECORD lists: reinstall it, "
                                  "or give its wheel with --wheel")
            data = path.read_bytes()
            zf.writestr(rel, data)
            record.append(f"{rel},{_record_hash(data)},{len(data)}")
        record.append(f"{info_dir}/RECORD,,")
        zf.writestr(f"{info_dir}/RECORD", "\n".join(record) + "\n")
    return out


def mwomr_wheel(spec: BundleSpec, dest: Path) -> Path:
    """The mwomr wheel to bundle: ``--wheel``; else the source tree's (a checkout has pyproject.toml at its
    root); else the installed distribution's (:func:`wheel_from_installed`)."""
    if spec.wheel is not None:
        shutil.copyfile(spec.wheel, dest / spec.wheel.name)
        return dest / spec.wheel.name
    if (ROOT / "pyproject.toml").is_file():
        return build_wheel(spec, dest)
    return wheel_from_installed(dest)


def fetch_dependencies(spec: BundleSpec, version: tuple[int, int], dest: Path) -> list[Path]:
    """The pure-Python wheels of firmware/target.py's requirements and their dependencies, for ``version``.

    From PyPI, or from ``spec.wheels`` only (offline). Only ``py*-none-any`` wheels are accepted: numpy-like
    binary wheels would need the target's architecture and glibc, and tomli's mypyc builds are refused in favour
    of its pure one.
    """
    reqs = bundled_requirements(version)
    if not reqs:
        return []
    source = ["--no-index", "--find-links", str(spec.wheels)] if spec.wheels is not None else []
    with tempfile.TemporaryDirectory(prefix="mwomr-wheels-") as tmp:
        _pip(spec, "download", "-q", "--only-binary=:all:", "--platform", "any", "--implementation", "py",
             "--abi", "none", "--python-version", f"{version[0]}.{version[1]}", "-d", tmp, *source, *reqs)
        got = []
        for w in sorted(Path(tmp).glob("*.whl")):
            got.append(dest / w.name)
            shutil.move(str(w), got[-1])
    impure = [w.name for w in got if not w.name.endswith("-none-any.whl")]
    if impure:
        raise BundleError(f"not a pure-Python wheel: {impure[0]}")
    return got


LAUNCHER = """#!/bin/sh
# mwomr launcher from the target bundle: the bundle's CPython on the bundle's packages only (-s: no user
# site-packages; PYTHONPATH: the bundle's site/ alone), whatever Python the system has.
#   mwomr doctor [...]    is this target ready (python -m mwomr.tools.target.doctor)
#   mwomr app [...]       the target app (python -m mwomr.firmware.rt.app)
#   mwomr python [...]    the bundle's interpreter itself
#   mwomr COMMAND [...]   any other mwomr command (check, params, ...)
# Resolve a symlink (/usr/local/bin/mwomr -> .../mwomr-target/bin/mwomr) to find the bundle itself.
here=$(cd "$(dirname "$(readlink -f "$0")")/.." && pwd)
py="$here/python/bin/python3"
export PYTHONPATH="$here/site"
export PYTHONNOUSERSITE=1
case "${1:-}" in
    doctor) shift; exec "$py" -s -m mwomr.tools.target.doctor "$@" ;;
    app) shift; exec "$py" -s -m mwomr.firmware.rt.app "$@" ;;
    python) shift; exec "$py" -s "$@" ;;
    *) exec "$py" -s -m mwomr.tools.cli "$@" ;;
esac
"""


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def make_bundle(spec: BundleSpec, log: Callable[[str], None] = print) -> dict[str, Any]:
    """Validate, unpack and check the interpreter, build and fetch the wheels, and pack the tarball.

    Returns the manifest (also written as ``bundle.json`` in the tarball). Raises BundleError on bad input.
    """
    validate(spec)
    with tempfile.TemporaryDirectory(prefix="mwomr-bundle-") as tmp:
        stage = Path(tmp) / TOP
        stage.mkdir()
        if spec.python.is_dir():
            shutil.copytree(spec.python, stage / "python.in", symlinks=True)
        else:
            _safe_extract(spec.python, stage / "python.in")
        prefix, exe, version = find_interpreter(stage / "python.in")
        interp = check_interpreter(prefix, exe, version, spec.arch, spec.glibc)
        top = interp.report.highest_glibc()
        log(f"bundle: CPython {version[0]}.{version[1]} ({spec.arch}): {len(interp.report.files)} ELF files, "
            f"highest need GLIBC_{elf.fmt_version(top.version) if top else '-'}"
            f"{f' ({top})' if top else ''}; target glibc {elf.fmt_version(spec.glibc)}")
        os.rename(prefix, stage / "python")
        shutil.rmtree(stage / "python.in", ignore_errors=True)
        wheels = stage / "wheels"
        wheels.mkdir()
        ours = mwomr_wheel(spec, wheels)
        deps = fetch_dependencies(spec, version, wheels)
        log(f"bundle: wheels {', '.join(w.name for w in [ours, *deps])}")
        _pip(spec, "install", "-q", "--no-deps", "--no-compile", "--target", str(stage / "site"),
             "--python-version", f"{version[0]}.{version[1]}", "--only-binary=:all:", "--implementation", "py",
             "--platform", "any", "--abi", "none", str(ours), *map(str, deps))
        shutil.copyfile(spec.config, stage / "robot.toml")
        (stage / "bin").mkdir()
        (stage / "bin" / "mwomr").write_text(LAUNCHER)
        (stage / "bin" / "mwomr").chmod(0o755)
        (stage / "init").mkdir()
        shutil.copyfile(spec.service, stage / "init" / "mwomr")
        (stage / "init" / "mwomr").chmod(0o755)
        from ... import __version__

        manifest = {
            "mwomr": __version__,
            "arch": spec.arch,
            "python": {"version": f"{version[0]}.{version[1]}", "executable": str(exe.relative_to(prefix)),
                       "source": spec.python.name},
            "target_glibc": elf.fmt_version(spec.glibc),
            "glibc_needed": ({"version": list(top.version), "symbol": top.symbol, "file": top.file}
                             if top else None),
            "elf_files": len(interp.report.files),
            "wheels": {w.name: _sha256(w) for w in [ours, *deps]},
            "config": spec.config.name,
        }
        (stage / "bundle.json").write_text(json.dumps(manifest, indent=2) + "\n")
        spec.out.parent.mkdir(parents=True, exist_ok=True)
        partial = spec.out.with_name(spec.out.name + ".partial")
        with tarfile.open(partial, "w:gz") as tf:
            tf.add(stage, arcname=TOP)
        os.replace(partial, spec.out)
    log(f"bundle: wrote {spec.out} ({spec.out.stat().st_size / 1e6:.1f} MB)")
    return manifest


def main(argv: Sequence[str] | None = None) -> int:
    import argparse

    p = argparse.ArgumentParser(prog="mwomr target bundle", description=__doc__.split("\n\n")[0])
    p.add_argument("--python", required=True, type=Path, metavar="FILE",
                   help="relocatable CPython: an install_only tarball (or its unpacked folder)")
    p.add_argument("--config", required=True, type=Path, metavar="FILE.toml", help="the robot's configuration")
    p.add_argument("--out", type=Path, default=Path("dist") / f"{TOP}.tar.gz", help="the tarball to write")
    p.add_argument("--glibc", default=elf.fmt_version(TARGET_GLIBC),
                   help=f"the target's glibc (default {elf.fmt_version(TARGET_GLIBC)}, ARM NI Linux RT)")
    p.add_argument("--arch", default="armv7hf", help=f"one of {', '.join(ARCHES)} (default armv7hf, the myRIO)")
    p.add_argument("--wheels", type=Path, help="resolve the dependencies from this folder of wheels, not PyPI")
    p.add_argument("--wheel", type=Path, help="the mwomr wheel to bundle (default: built from the source tree, or "
                   "rebuilt from the installed distribution)")
    args = p.parse_args(argv)
    try:
        glibc = elf.parse_version(args.glibc)
    except ValueError as exc:
        print(f"mwomr target bundle: error: --glibc {exc}", file=sys.stderr)
        return 2
    spec = BundleSpec(python=args.python, config=args.config, out=args.out, glibc=glibc, arch=args.arch,
                      wheels=args.wheels, wheel=args.wheel)
    try:
        make_bundle(spec)
    except BundleError as exc:
        print(f"mwomr target bundle: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
