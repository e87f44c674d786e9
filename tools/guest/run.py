#!/usr/bin/env python3
"""Run one command inside a QEMU guest whose kernel has CAN, with ``vcan0`` up, and return its exit status.

    python3 tools/guest/run.py -- .venv/bin/python -m pytest tests/hal/test_hal_contract.py -k socketcan
    python3 tools/guest/run.py --timeout 300 -- sh -c 'candump -n 10 vcan0 & cansend vcan0 123#01'
    python3 tools/guest/run.py --check          # can a guest be had here? (installs what it needs, as root)

For hosts whose kernel has no CAN (this project's development and CI machines, WSL2, many containers), where
``tools/vcan-up.sh`` cannot work. The guest is Debian's own kernel (``linux-image-amd64``) under QEMU's TCG
(``-accel tcg -cpu max``: under KVM the kernel hung in its early boot on these machines), with a tiny initramfs
that this script builds from ``busybox-static`` and the kernel's own modules (resolved from its ``modules.dep``,
so no kernel version is written down here). The init script loads the virtio, 9p and CAN modules, mounts the
host's ``/`` (shared read-write over virtio-9p, ``security_model=passthrough``) with fresh ``proc``, ``sys``,
``dev`` and a ``tmpfs`` on ``/run`` (``TMPDIR=/run/tmp``), creates ``vcan0``, chroots into the host's tree, runs
the command in the project directory with a clean environment (``PATH``, ``HOME``, ``LANG``, ``CI``,
``MWOMR_GUEST=1`` and whatever ``--env`` adds), writes its exit status to a file on the share, and powers off.
The command's output (stdout and stderr, merged: they
share the guest's serial console) is streamed to this script's stdout.

Exit status: the command's own; 124 when ``--timeout`` expired (the guest is killed); 125 when no guest can be
had here or the guest failed before the command ran (one line on stderr says why); 130 / 143 when this script
got SIGINT / SIGTERM (the guest is killed first); 2 for bad arguments.

Nothing outlives the run: QEMU runs in a process group of its own, which is killed (SIGTERM, then SIGKILL) on
timeout, on SIGINT, SIGTERM and SIGHUP, and on any error here; it also gets SIGKILL from the kernel if this
script dies (``PR_SET_PDEATHSIG``). Artefacts live under ``build/guest/`` (the initramfs, keyed by what went
into it, and one folder per run that is removed afterwards unless ``--keep``): all of it can be rebuilt.

Missing pieces (``qemu-system-x86``, ``linux-image-amd64``, ``busybox-static``, ``can-utils``) are installed with
``apt-get`` when this runs as root on Debian and ``--no-install`` is not given; otherwise the refusal names the
packages to install.
"""

from __future__ import annotations

import argparse
import ctypes
import gzip
import hashlib
import io
import lzma
import os
import re
import select
import shlex
import shutil
import signal
import stat
import struct
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable, Sequence

#: Exit statuses of this script itself (the command's own status is passed through otherwise).
EXIT_USAGE = 2
EXIT_TIMEOUT = 124
EXIT_UNAVAILABLE = 125
EXIT_SIGINT = 130
EXIT_SIGTERM = 143

#: The modules the guest needs, by name; their dependencies and load order come from the kernel's modules.dep.
ROOT_MODULES: tuple[str, ...] = ("virtio_pci", "9pnet_virtio", "9p", "can_raw", "vcan")

#: Debian packages, by what they provide.
PKG_QEMU = "qemu-system-x86"
PKG_KERNEL = "linux-image-amd64"
PKG_BUSYBOX = "busybox-static"
PKG_CAN_UTILS = "can-utils"
PACKAGES: tuple[str, ...] = (PKG_QEMU, PKG_KERNEL, PKG_BUSYBOX, PKG_CAN_UTILS)

QEMU_BINARY = "qemu-system-x86_64"
#: QEMU's accelerator flags by ``--accel``. TCG is the default: under KVM the guest hangs in the kernel's early
#: boot on these machines (nested under another hypervisor; seen with -cpu host, max and qemu64).
ACCELS: dict[str, tuple[str, ...]] = {"tcg": ("-accel", "tcg", "-cpu", "max"), "kvm": ("-accel", "kvm", "-cpu", "host")}
MOUNT_TAG = "hostroot"
#: Console lines the guest's init prints around the command; everything between them is the command's output.
START_MARK = "@@mwomr-guest-start@@"
EXIT_MARK = "@@mwomr-guest-exit="
ERROR_MARK = "@@mwomr-guest-error: "
#: Environment variables passed from the caller into the guest (when set), before ``--env`` additions.
PASS_ENV: tuple[str, ...] = ("PATH", "HOME", "USER", "LOGNAME", "LANG", "LC_ALL", "LC_CTYPE", "CI", "PIP_NO_INPUT")

#: 9p caching in the guest: ``loose`` keeps what the guest read of the host's files in the guest's page and dentry
#: caches. Python's imports (thousands of stat and open calls over 9p, each a round trip through an emulated
#: device) then cost a third to a half of what ``none`` costs here. The price: files the *host* changes while the
#: guest runs may look stale inside it, so a guest job reads the host's tree as it was at boot.
CACHE_9P = "loose"

PROJECT_DIR = Path(__file__).resolve().parents[2]


class GuestUnavailable(Exception):
    """No guest can be had here (QEMU, a kernel with CAN modules or a static busybox missing); the text says what
    to install."""


class GuestFailed(Exception):
    """The guest started but could not run the command (a module would not load, the share would not mount)."""


# ----------------------------------------------------------------------------------------------------------------
# What the guest is made of


@dataclass(frozen=True)
class Kernel:
    """An installed kernel: its image and its module tree."""

    version: str
    image: Path
    modules_dir: Path


def _version_key(v: str) -> list[tuple[int, object]]:
    """Natural sort key: ``6.1.0-50`` after ``6.1.0-9``."""
    return [(0, int(p)) if p.isdigit() else (1, p) for p in re.split(r"(\d+)", v) if p]


def find_kernels(boot: Path = Path("/boot"), modules_root: Path = Path("/lib/modules")) -> list[Kernel]:
    """Installed kernels with both an image (``vmlinuz-V``) and a module tree with ``modules.dep``, newest first."""
    found = []
    if boot.is_dir():
        for image in boot.glob("vmlinuz-*"):
            version = image.name[len("vmlinuz-"):]
            mdir = modules_root / version
            if (mdir / "modules.dep").is_file():
                found.append(Kernel(version, image, mdir))
    return sorted(found, key=lambda k: _version_key(k.version), reverse=True)


def _module_name(path: str) -> str:
    """``kernel/net/can/can-raw.ko.xz`` -> ``can_raw`` (the kernel treats ``-`` and ``_`` alike)."""
    base = path.rsplit("/", 1)[-1]
    base = re.sub(r"\.ko(\.(xz|gz|zst))?$", "", base)
    return base.replace("-", "_")


def read_modules_dep(modules_dir: Path) -> dict[str, tuple[str, list[str]]]:
    """``modules.dep`` as ``name -> (path relative to modules_dir, [dependency paths])``."""
    table: dict[str, tuple[str, list[str]]] = {}
    for line in (modules_dir / "modules.dep").read_text().splitlines():
        if ":" not in line:
            continue
        path, deps = line.split(":", 1)
        table[_module_name(path)] = (path.strip(), deps.split())
    return table


def read_builtin(modules_dir: Path) -> set[str]:
    f = modules_dir / "modules.builtin"
    return {_module_name(line.strip()) for line in f.read_text().splitlines() if line.strip()} if f.is_file() else set()


def resolve_modules(modules_dir: Path, roots: Iterable[str] = ROOT_MODULES) -> list[str]:
    """The module files (paths relative to ``modules_dir``) that load ``roots`` and everything they need, in an
    order where each module comes after its dependencies. Built-in modules are left out.

    Raises
    ------
    GuestUnavailable
        When a module is neither in ``modules.dep`` nor built in.
    """
    dep = read_modules_dep(modules_dir)
    builtin = read_builtin(modules_dir)
    by_path = {path: name for name, (path, _) in dep.items()}
    order: list[str] = []
    seen: set[str] = set()

    def visit(name: str, stack: tuple[str, ...]) -> None:
        if name in seen:
            return
        if name in stack:
            cycle = " -> ".join(stack + (name,))
            raise GuestUnavailable(f"modules.dep in {modules_dir} has a dependency cycle: {cycle}")
        if name not in dep:
            if name in builtin:
                seen.add(name)
                return
            raise GuestUnavailable(
                f"kernel {modules_dir.name} has no module {name!r} (neither in modules.dep nor built in): "
                "the guest needs virtio-9p and CAN "
                "(CONFIG_NET_9P_VIRTIO, CONFIG_9P_FS, CONFIG_CAN_RAW, CONFIG_CAN_VCAN)"
            )
        path, deps = dep[name]
        for d in deps:
            visit(by_path.get(d, _module_name(d)), stack + (name,))
        seen.add(name)
        order.append(path)

    for root in roots:
        visit(root.replace("-", "_"), ())
    return order


def load_module_bytes(path: Path) -> bytes:
    """A module file, decompressed (busybox's insmod takes plain ELF)."""
    data = path.read_bytes()
    name = path.name
    if name.endswith(".ko.xz"):
        return lzma.decompress(data)
    if name.endswith(".ko.gz"):
        return gzip.decompress(data)
    if name.endswith(".ko.zst"):
        zstd = shutil.which("zstd")
        if zstd is None:
            raise GuestUnavailable(f"{path} is zstd-compressed and there is no zstd here: apt-get install zstd")
        return subprocess.run([zstd, "-dc", str(path)], check=True, capture_output=True).stdout
    return data


def is_static_elf(path: Path) -> bool:
    """True when ``path`` is an ELF executable without a program interpreter (statically linked)."""
    with open(path, "rb") as fh:
        head = fh.read(64)
        if head[:4] != b"\x7fELF" or head[4] != 2:  # 64-bit only (the x86_64 guest)
            return False
        endian = "<" if head[5] == 1 else ">"
        phoff, = struct.unpack_from(endian + "Q", head, 32)
        phentsize, phnum = struct.unpack_from(endian + "HH", head, 54)
        for i in range(phnum):
            fh.seek(phoff + i * phentsize)
            p_type, = struct.unpack(endian + "I", fh.read(4))
            if p_type == 3:  # PT_INTERP
                return False
    return True


# ----------------------------------------------------------------------------------------------------------------
# The initramfs


def cpio_newc(entries: Sequence[tuple[str, int, bytes]]) -> bytes:
    """A ``newc`` cpio archive of ``(name, mode, data)`` entries (for symlinks ``data`` is the target; for device
    nodes ``mode`` carries the type and ``data`` is ``b"major,minor"``), as the kernel unpacks an initramfs."""
    out = io.BytesIO()

    def pad4() -> None:
        out.write(b"\0" * (-out.tell() % 4))

    for ino, (name, mode, data) in enumerate([*entries, ("TRAILER!!!", 0, b"")], start=1):
        rdev_major = rdev_minor = 0
        body = data
        if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
            rdev_major, rdev_minor = (int(x) for x in data.decode().split(","))
            body = b""
        fields = (ino, mode, 0, 0, 1, 0, len(body), 0, 0, rdev_major, rdev_minor, len(name) + 1, 0)
        out.write(b"070701" + b"".join(b"%08X" % f for f in fields))
        out.write(name.encode() + b"\0")
        pad4()
        out.write(body)
        pad4()
    return out.getvalue()


INIT_SCRIPT = r"""#!/bin/busybox sh
# The guest's init (built by tools/guest/run.py): modules, the host's root over 9p, vcan0, the job, power off.
/bin/busybox mkdir -p /proc /sys /dev /newroot
/bin/busybox --install -s /bin
export PATH=/bin
mount -t proc proc /proc
mount -t sysfs sysfs /sys
mount -t devtmpfs devtmpfs /dev 2>/dev/null
# The console stays byte-exact: no LF -> CR LF translation.
stty -onlcr -echo 2>/dev/null
dmesg -n 1
fail() { echo "@@mwomr-guest-error: $*@@"; sync; poweroff -f; sleep 60; }
while read -r m; do
    insmod "/lib/modules/$m" || fail "insmod $m failed"
done < /lib/modules/order
mount -t 9p -o trans=virtio,version=9p2000.L,msize=262144,access=client,cache=@CACHE@ @TAG@ /newroot \
    || fail "cannot mount the host's root over 9p (tag @TAG@)"
R=/newroot
mount -t proc proc $R/proc || fail "mount proc"
mount -t sysfs sysfs $R/sys || fail "mount sys"
mount -t devtmpfs devtmpfs $R/dev || fail "mount dev"
mkdir -p $R/dev/pts $R/dev/shm
mount -t devpts devpts $R/dev/pts
mount -t tmpfs tmpfs $R/dev/shm
# The guest's scratch space (TMPDIR) is its own memory, not the host's disk; the host's /tmp stays visible, as
# the project or the build folder may live there.
mount -t tmpfs -o mode=755 tmpfs $R/run || fail "mount /run"
mkdir -p -m 1777 $R/run/tmp
ip link set lo up
ip link add dev vcan0 type vcan || fail "ip link add dev vcan0 type vcan"
# MTU 72 (CANFD_MTU): vcan carries CAN FD frames only then (the secured protocol, can.secoc); classic frames too.
ip link set vcan0 mtu 72 || fail "ip link set vcan0 mtu 72"
ip link set up vcan0 || fail "ip link set up vcan0"
[ -n "$mwomr_job" ] && [ -f "$R$mwomr_job/job.sh" ] || fail "no job at $mwomr_job/job.sh on the share"
echo "@@mwomr-guest-start@@"
chroot $R /bin/sh "$mwomr_job/job.sh" </dev/null
rc=$?
echo "$rc" > "$R$mwomr_job/status"
sync
echo "@@mwomr-guest-exit=$rc@@"
poweroff -f
sleep 60
"""


def initramfs_inputs(kernel: Kernel, busybox: Path) -> tuple[list[str], str]:
    """The module list for ``kernel`` and a key over everything that goes into the initramfs."""
    modules = resolve_modules(kernel.modules_dir)
    h = hashlib.sha256()
    h.update(INIT_SCRIPT.encode() + MOUNT_TAG.encode() + CACHE_9P.encode())
    h.update(kernel.version.encode())
    for p in [busybox, *(kernel.modules_dir / m for m in modules)]:
        st = p.stat()
        h.update(f"{p}:{st.st_size}:{st.st_mtime_ns}\n".encode())
    return modules, h.hexdigest()[:16]


def build_initramfs(kernel: Kernel, busybox: Path, build_dir: Path, log: Callable[[str], None]) -> Path:
    """The gzip'd initramfs for ``kernel`` under ``build_dir`` (built unless one with the same inputs is there)."""
    modules, key = initramfs_inputs(kernel, busybox)
    target = build_dir / f"initramfs-{kernel.version}-{key}.cpio.gz"
    if target.is_file():
        return target
    build_dir.mkdir(parents=True, exist_ok=True)
    for old in build_dir.glob(f"initramfs-{kernel.version}-*.cpio.gz"):
        old.unlink()
    entries: list[tuple[str, int, bytes]] = [
        ("bin", stat.S_IFDIR | 0o755, b""),
        ("dev", stat.S_IFDIR | 0o755, b""),
        ("dev/console", stat.S_IFCHR | 0o600, b"5,1"),
        ("dev/null", stat.S_IFCHR | 0o666, b"1,3"),
        ("lib", stat.S_IFDIR | 0o755, b""),
        ("lib/modules", stat.S_IFDIR | 0o755, b""),
        ("bin/busybox", stat.S_IFREG | 0o755, busybox.read_bytes()),
        ("bin/sh", stat.S_IFLNK | 0o777, b"busybox"),
        ("init", stat.S_IFREG | 0o755, INIT_SCRIPT.replace("@TAG@", MOUNT_TAG).replace("@CACHE@", CACHE_9P).encode()),
    ]
    names = []
    for i, rel in enumerate(modules):
        name = f"{i:02d}-{_module_name(rel)}.ko"
        entries.append((f"lib/modules/{name}", stat.S_IFREG | 0o644, load_module_bytes(kernel.modules_dir / rel)))
        names.append(name)
    entries.append(("lib/modules/order", stat.S_IFREG | 0o644, ("\n".join(names) + "\n").encode()))
    tmp = target.with_suffix(".tmp")
    tmp.write_bytes(gzip.compress(cpio_newc(entries), compresslevel=6))
    tmp.replace(target)
    top = build_dir.parent.parent
    log(f"guest: built {target.relative_to(top) if top in target.parents else target}"
        f" ({len(modules)} modules of {kernel.version}: {', '.join(_module_name(m) for m in modules)})")
    return target


# ----------------------------------------------------------------------------------------------------------------
# Finding (and installing) what the guest needs


@dataclass
class Parts:
    qemu: Path
    kernel: Kernel
    busybox: Path
    candump: Path | None


def _find_parts() -> tuple[dict[str, object], list[str]]:
    """What is here, and the packages for what is missing (with why)."""
    have: dict[str, object] = {}
    missing: list[str] = []
    qemu = shutil.which(QEMU_BINARY)
    if qemu:
        have["qemu"] = Path(qemu)
    else:
        missing.append(f"{PKG_QEMU} (no {QEMU_BINARY})")
    kernels = find_kernels()
    if kernels:
        have["kernel"] = kernels[0]
    else:
        missing.append(f"{PKG_KERNEL} (no /boot/vmlinuz-* with /lib/modules/*/modules.dep)")
    busybox = next((Path(p) for p in ("/bin/busybox", "/usr/bin/busybox") if Path(p).is_file()), None)
    if busybox is not None and is_static_elf(busybox):
        have["busybox"] = busybox
    else:
        missing.append(f"{PKG_BUSYBOX} ({'no busybox' if busybox is None else f'{busybox} is not statically linked'})")
    candump = shutil.which("candump")
    if candump:
        have["candump"] = Path(candump)
    else:
        missing.append(f"{PKG_CAN_UTILS} (no candump)")
    return have, missing


def _apt_install(packages: Sequence[str], log: Callable[[str], None], log_file: Path) -> str | None:
    """Install ``packages`` with apt-get (an ``apt-get update`` first when the install fails); None when it worked,
    else the reason."""
    env = dict(os.environ, DEBIAN_FRONTEND="noninteractive")
    install = ["apt-get", "install", "-y", "-q", "--no-install-recommends", *packages]
    log_file.parent.mkdir(parents=True, exist_ok=True)
    with open(log_file, "w") as fh:
        for attempt in ("install", "update", "install"):
            argv = install if attempt == "install" else ["apt-get", "update", "-q"]
            log(f"guest: {' '.join(argv)}")
            rc = subprocess.run(argv, stdout=fh, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=env).returncode
            if rc == 0 and attempt == "install":
                return None
            if rc != 0 and attempt == "update":
                break
    tail = log_file.read_text().strip().splitlines()[-1:] if log_file.exists() else []
    return f"apt-get failed ({tail[0] if tail else 'no output'}; see {log_file})"


def ensure_parts(install: bool, log: Callable[[str], None], build_dir: Path, need_candump: bool = True) -> Parts:
    """Everything the guest needs, installing what is missing where allowed.

    Raises
    ------
    GuestUnavailable
        With one line that says what is missing and what to do.
    """
    import platform

    if sys.platform != "linux" or platform.machine() not in ("x86_64", "AMD64"):
        raise GuestUnavailable(f"the guest runner supports x86_64 Linux hosts only (this is {sys.platform} "
                               f"{platform.machine()})")
    have, missing = _find_parts()
    if not need_candump:
        missing = [m for m in missing if not m.startswith(PKG_CAN_UTILS)]
    if missing:
        pkgs = [m.split()[0] for m in missing]
        can_apt = shutil.which("apt-get") is not None and os.geteuid() == 0
        if install and can_apt:
            why = _apt_install(pkgs, log, build_dir / "apt.log")
            have, missing = _find_parts()
            if not need_candump:
                missing = [m for m in missing if not m.startswith(PKG_CAN_UTILS)]
            if missing:
                raise GuestUnavailable(f"missing after apt-get: {'; '.join(missing)}" + (f": {why}" if why else ""))
        else:
            how = ("as root, " if shutil.which("apt-get") else "") + f"apt-get install {' '.join(pkgs)}"
            reason = "--no-install" if not install else ("not root" if shutil.which("apt-get") else "no apt-get")
            raise GuestUnavailable(f"missing: {'; '.join(missing)} ({reason}; install with: {how})")
    kernel = have["kernel"]
    assert isinstance(kernel, Kernel)
    if not os.access(kernel.image, os.R_OK):
        raise GuestUnavailable(f"cannot read {kernel.image} (Debian makes it root-only): run as root")
    return Parts(have["qemu"], kernel, have["busybox"], have.get("candump"))  # type: ignore[arg-type]


# ----------------------------------------------------------------------------------------------------------------
# Running the guest


@dataclass
class GuestResult:
    """What a guest run gave: the command's status (or this script's, see the module docstring) and timings [s]."""

    status: int
    boot_s: float | None = None
    total_s: float = 0.0
    why: str = ""
    console: list[str] = field(default_factory=list)
    #: the largest host load factor seen, by which ``--timeout`` was stretched (1.0 when not load-scaled)
    load_factor: float = 1.0


def write_job(run_dir: Path, cwd: Path, argv: Sequence[str], env: dict[str, str]) -> None:
    """The script the guest runs in the chroot: cd, then exec the command with exactly ``env``."""
    lines = [
        "# written by tools/guest/run.py: the command, run inside the guest",
        f"cd {shlex.quote(str(cwd))} || {{ echo {shlex.quote(f'guest: cannot cd to {cwd}')} >&2; exit 125; }}",
        "exec /usr/bin/env -i " + " ".join(shlex.quote(f"{k}={v}") for k, v in env.items()) + " "
        + " ".join(shlex.quote(a) for a in argv),
    ]
    (run_dir / "job.sh").write_text("\n".join(lines) + "\n")


def guest_env(extra: Sequence[str]) -> dict[str, str]:
    env = {k: os.environ[k] for k in PASS_ENV if k in os.environ}
    env.setdefault("PATH", "/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin")
    env.setdefault("HOME", "/root")
    env["TERM"] = "dumb"
    env["TMPDIR"] = "/run/tmp"  # a tmpfs inside the guest (see the init script)
    env["MWOMR_GUEST"] = "1"
    for kv in extra:
        k, v = kv.split("=", 1)
        env[k] = v
    return env


def qemu_argv(parts: Parts, initrd: Path, run_dir: Path, memory_mib: int, smp: int, accel: str = "tcg") -> list[str]:
    """QEMU's command line: no network, no display, the serial console on stdio, the host's ``/`` over 9p."""
    return [
        str(parts.qemu), *ACCELS[accel], "-m", str(memory_mib), "-smp", str(smp),
        "-nodefaults", "-no-user-config", "-nographic", "-no-reboot", "-monitor", "none",
        "-chardev", "stdio,id=con,signal=off", "-serial", "chardev:con",
        "-kernel", str(parts.kernel.image), "-initrd", str(initrd),
        "-append", f"console=ttyS0 quiet loglevel=1 panic=-1 rdinit=/init mwomr_job={run_dir}",
        "-virtfs", f"local,path=/,mount_tag={MOUNT_TAG},security_model=passthrough,multidevs=remap",
    ]


def _pdeathsig_and_setsid() -> None:
    """In QEMU's child: a session (and process group) of its own, and SIGKILL when this script dies."""
    os.setsid()
    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL, 0, 0, 0)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def kill_group(proc: subprocess.Popen[bytes], grace_s: float = 2.0) -> None:
    """SIGTERM to ``proc``'s process group, SIGKILL after ``grace_s``; reaps ``proc``."""
    for sig, wait_s in ((signal.SIGTERM, grace_s), (signal.SIGKILL, 10.0)):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            break
        try:
            proc.wait(wait_s)
            # QEMU is gone; anything else it left in its group goes too.
            try:
                os.killpg(proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            break
        except subprocess.TimeoutExpired:
            continue
    if proc.poll() is None:
        proc.wait()


class _Interrupted(Exception):
    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum


class _Console:
    """The guest's console as it comes: the command's output relayed to ``out`` once the start mark is seen, the
    boot time, the exit mark, an error mark's reason, and the boot's own lines kept in ``res.console``."""

    def __init__(self, res: GuestResult, out: Callable[[bytes], None], log: Callable[[str], None], verbose: bool,
                 t0: float) -> None:
        self.res = res
        self.out = out
        self.log = log
        self.verbose = verbose
        self.t0 = t0
        self.buf = b""
        self.started = False
        self.exit_mark: int | None = None

    def feed(self, chunk: bytes) -> None:
        """Relay whole lines (and, once the command runs, partial ones too: progress bars)."""
        self.buf += chunk
        while True:
            nl = self.buf.find(b"\n")
            if nl < 0:
                if self.started and self.buf and not self.buf.startswith(b"@@"[: len(self.buf)]):
                    self.out(self.buf)
                    self.buf = b""
                return
            line, self.buf = self.buf[: nl + 1], self.buf[nl + 1:]
            self._line(line)

    def _line(self, line: bytes) -> None:
        res = self.res
        text = line.decode("utf-8", "replace").rstrip("\r\n")
        # (a mark may follow terminal resets from the firmware, or output without a final newline)
        i_exit = line.find(EXIT_MARK.encode())
        if not self.started and START_MARK in text:
            self.started = True
            res.boot_s = time.monotonic() - self.t0
            self.log(f"guest: booted in {res.boot_s:.1f} s; running the command")
        elif i_exit >= 0:
            if self.started and i_exit > 0:
                self.out(line[:i_exit])
            m = re.match(rb"(-?\d+)", line[i_exit + len(EXIT_MARK):])
            if m:
                self.exit_mark = int(m.group(1))
            self.started = False
        elif not self.started and ERROR_MARK in text:
            res.why = "the guest failed before the command ran: " + text.split(ERROR_MARK, 1)[1].rstrip("@")
        elif self.started:
            self.out(line)
        else:
            res.console.append(text)
            if self.verbose:
                self.log(f"guest console: {text}")


def _limit_reached(proc: subprocess.Popen[bytes], res: GuestResult, t0: float, timeout_s: float,
                   idle_timeout_s: float | None, last_output: float) -> float | None:
    """Kill the guest and say why when a limit is reached (None then); else the seconds left of the whole run's."""
    now = time.monotonic()
    factor = res.load_factor
    limit_s = timeout_s * factor
    remaining = t0 + limit_s - now
    if remaining <= 0:
        kill_group(proc)
        res.status = EXIT_TIMEOUT
        scaled = f" (--timeout {timeout_s:g} s x load factor {factor:.2f})" if factor > 1.0 else " (--timeout)"
        res.why = f"timed out after {limit_s:g} s{scaled}; the guest was killed"
        return None
    if idle_timeout_s is not None and now - last_output > idle_timeout_s:
        kill_group(proc)
        res.status = EXIT_TIMEOUT
        res.why = (f"no console output for {idle_timeout_s:g} s (--idle-timeout), "
                   f"{now - t0:.0f} s into the run; the guest was killed")
        return None
    return remaining


def _relay(proc: subprocess.Popen[bytes], console: _Console, timeout_s: float, idle_timeout_s: float | None,
           factor_of: Callable[[], float] | None) -> None:
    """Read QEMU's console until it ends or a limit is reached; ``factor_of``: the load factor (None: not
    load-scaled), its largest value kept in ``res.load_factor``."""
    res = console.res
    assert proc.stdout is not None
    fd = proc.stdout.fileno()
    last_output = console.t0
    while True:
        if factor_of is not None:
            res.load_factor = max(res.load_factor, factor_of())
        remaining = _limit_reached(proc, res, console.t0, timeout_s, idle_timeout_s, last_output)
        if remaining is None:
            return
        ready, _, _ = select.select([fd], [], [], min(remaining, 1.0))
        if not ready:
            continue
        chunk = os.read(fd, 65536)
        if not chunk:
            proc.wait()
            return
        last_output = time.monotonic()
        console.feed(chunk)


def _exit_status(res: GuestResult, run_dir: Path, exit_mark: int | None, returncode: int | None) -> None:
    """The command's status: ``run_dir/status`` (written by the guest over 9p), else the console's exit mark."""
    status_file = run_dir / "status"
    if status_file.is_file() and status_file.read_text().strip().lstrip("-").isdigit():
        res.status = int(status_file.read_text().strip())
    elif exit_mark is not None:
        res.status = exit_mark
    else:
        res.status = EXIT_UNAVAILABLE
        if not res.why:
            tail = " | ".join(res.console[-5:])
            res.why = (f"the guest stopped without an exit status (QEMU exit {returncode}); "
                       f"console: {tail or '(nothing)'}")


def run_guest(
    argv_qemu: Sequence[str],
    run_dir: Path,
    timeout_s: float,
    out: Callable[[bytes], None],
    log: Callable[[str], None],
    verbose: bool = False,
    idle_timeout_s: float | None = None,
    load_scaled: bool = False,
    load_factor: Callable[[], float] | None = None,
) -> GuestResult:
    """Start QEMU, relay the command's console output to ``out``, and return its exit status.

    The status comes from ``run_dir/status`` (written by the guest over 9p), or else from the console's exit mark.

    Two limits end a run that has stopped making progress, both on the wall clock:

    * ``timeout_s``, the whole run's limit. With ``load_scaled`` it is stretched by the largest load factor seen
      during the run (``load_factor()``, by default :func:`host_load_factor`: the 1-minute load average per CPU,
      at least 1), since an emulated guest on a shared host slows down in proportion to the load on it;
    * ``idle_timeout_s``, the longest stretch without a byte of console output (boot or command): a hung guest
      is caught this way long before the whole-run limit, however loaded the host.
    """
    t0 = time.monotonic()
    res = GuestResult(status=EXIT_UNAVAILABLE)
    caught: list[int] = []

    started_proc: list[subprocess.Popen[bytes]] = []

    def on_signal(signum: int, _frame: object) -> None:
        caught.append(signum)
        # Raised inside Popen (the child already running, the parent still waiting for its exec), the exception
        # would leave QEMU behind with no handle to kill it: hold the signal until Popen has returned.
        if started_proc:
            raise _Interrupted(signum)

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)}
    proc = None
    try:
        proc = subprocess.Popen(list(argv_qemu), stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT, preexec_fn=_pdeathsig_and_setsid)
        started_proc.append(proc)
        if caught:
            raise _Interrupted(caught[0])
        (run_dir / "qemu.pid").write_text(f"{proc.pid}\n")
        console = _Console(res, out, log, verbose, t0)
        _relay(proc, console, timeout_s, idle_timeout_s, (load_factor or host_load_factor) if load_scaled else None)
        if res.status != EXIT_TIMEOUT:
            _exit_status(res, run_dir, console.exit_mark, proc.returncode)
    except _Interrupted as exc:
        if proc is not None:
            kill_group(proc)
        res.status = EXIT_SIGINT if exc.signum == signal.SIGINT else EXIT_SIGTERM
        res.why = f"interrupted by {signal.Signals(exc.signum).name}; the guest was killed"
    finally:
        if proc is not None and proc.poll() is None:
            kill_group(proc)
        for s, h in old.items():
            signal.signal(s, h)
    res.total_s = time.monotonic() - t0
    return res


def host_load_factor() -> float:
    """The host's 1-minute load average per CPU, at least 1: how much slower than on a quiet machine an emulated
    guest can be expected to run (TCG is CPU-bound, so its speed falls with the share of the CPUs it gets)."""
    try:
        load1 = os.getloadavg()[0]
    except OSError:  # pragma: no cover - no /proc/loadavg
        return 1.0
    return max(1.0, load1 / float(os.cpu_count() or 1))


def parse_args(argv: Sequence[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog="tools/guest/run.py",
        description="Run a command inside a QEMU guest whose kernel has CAN, with vcan0 up.",
        epilog="Exit status: the command's; 124 timeout; 125 no guest here or it failed before the command; "
               "130/143 SIGINT/SIGTERM.",
    )
    p.add_argument("--timeout", type=float, default=600.0, metavar="S",
                   help="wall-clock limit for boot and command [s] (default 600)")
    p.add_argument("--timeout-scales-with-load", action="store_true",
                   help="stretch --timeout by the largest host load factor seen during the run (1-minute load "
                        "average per CPU, at least 1): an emulated guest slows down with the load on the host")
    p.add_argument("--idle-timeout", type=float, default=None, metavar="S",
                   help="also stop the guest after this long without any console output [s] (default: no limit)")
    p.add_argument("--memory", type=int, default=3072, metavar="MIB", help="guest memory [MiB] (default 3072)")
    p.add_argument("--smp", type=int, default=2, help="guest CPUs (default 2)")
    p.add_argument("--accel", choices=sorted(ACCELS), default="tcg",
                   help="tcg (default: works everywhere, slow) or kvm (fast where nested KVM boots this kernel)")
    p.add_argument("--cwd", type=Path, default=None, help="where the command runs (default: the project root)")
    p.add_argument("--env", action="append", default=[], metavar="NAME=VALUE", help="set in the guest (repeatable)")
    p.add_argument("--build-dir", type=Path, default=None, help="artefacts (default: <project>/build/guest)")
    p.add_argument("--no-install", action="store_true", help="never run apt-get; say what is missing instead")
    p.add_argument("--qemu", type=Path, default=None, help="this QEMU binary instead of qemu-system-x86_64 on PATH")
    p.add_argument("--keep", action="store_true", help="keep the run's folder (job.sh, status, console.log)")
    p.add_argument("--verbose", action="store_true", help="also print the guest's boot console on stderr")
    p.add_argument("--check", action="store_true",
                   help="only find (and install) what the guest needs; exit 0 if a guest can be had, else 125")
    p.add_argument("command", nargs=argparse.REMAINDER, help="-- COMMAND [ARGS...]")
    args = p.parse_args(argv)
    cmd = list(args.command)
    if cmd and cmd[0] == "--":
        cmd = cmd[1:]
    args.command = cmd
    if not args.check and not cmd:
        p.error("no command given (tools/guest/run.py [options] -- COMMAND [ARGS...])")
    if not (args.timeout > 0 and args.timeout < 1e6):
        p.error(f"--timeout {args.timeout}: must be in (0, 1e6) [s]")
    if args.idle_timeout is not None and not (args.idle_timeout > 0 and args.idle_timeout < 1e6):
        p.error(f"--idle-timeout {args.idle_timeout}: must be in (0, 1e6) [s]")
    if not 256 <= args.memory <= 65536:
        p.error(f"--memory {args.memory}: must be in 256..65536 [MiB]")
    if not 1 <= args.smp <= 64:
        p.error(f"--smp {args.smp}: must be in 1..64")
    for kv in args.env:
        if "=" not in kv or not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", kv.split("=", 1)[0]):
            p.error(f"--env {kv!r}: must be NAME=VALUE")
    return args


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(sys.argv[1:] if argv is None else argv)

    def log(msg: str) -> None:
        print(msg, file=sys.stderr, flush=True)

    def out(data: bytes) -> None:
        sys.stdout.buffer.write(data)
        sys.stdout.buffer.flush()

    build_dir = (args.build_dir or PROJECT_DIR / "build" / "guest").resolve()
    cwd = (args.cwd or PROJECT_DIR).resolve()
    if not cwd.is_dir():
        log(f"guest: --cwd {cwd}: not a folder")
        return EXIT_USAGE
    for path in (cwd, build_dir):
        if re.search(r"\s", str(path)):
            log(f"guest: {path}: a path with whitespace cannot be passed to the guest; use another folder")
            return EXIT_USAGE
    try:
        if args.qemu is not None:
            if not os.access(args.qemu, os.X_OK):
                raise GuestUnavailable(f"--qemu {args.qemu}: not an executable")
            parts = ensure_parts(not args.no_install, log, build_dir, need_candump=False)
            parts.qemu = args.qemu
        else:
            parts = ensure_parts(not args.no_install, log, build_dir, need_candump=args.check)
        if args.check:
            resolve_modules(parts.kernel.modules_dir)  # a kernel without the CAN or 9p modules is no guest either
            log(f"guest: available: {parts.qemu}, kernel {parts.kernel.version}, {parts.busybox}"
                f"{', ' + str(parts.candump) if parts.candump else ''}")
            return 0
        initrd = build_initramfs(parts.kernel, parts.busybox, build_dir, log)
    except GuestUnavailable as exc:
        log(f"guest: unavailable: {exc}")
        return EXIT_UNAVAILABLE
    runs = build_dir / "runs"
    runs.mkdir(parents=True, exist_ok=True)
    run_dir = runs / f"{time.strftime('%Y%m%d-%H%M%S')}-{os.getpid()}"
    run_dir.mkdir()
    try:
        write_job(run_dir, cwd, args.command, guest_env(args.env))
        argv_q = qemu_argv(parts, initrd, run_dir, args.memory, args.smp, args.accel)
        res = run_guest(argv_q, run_dir, args.timeout, out, log, verbose=args.verbose,
                        idle_timeout_s=args.idle_timeout, load_scaled=args.timeout_scales_with_load)
        if args.keep:
            (run_dir / "console.log").write_text("\n".join(res.console) + "\n")
    finally:
        if not args.keep:
            shutil.rmtree(run_dir, ignore_errors=True)
    if res.why:
        log(f"guest: {res.why}")
    boot = f"boot {res.boot_s:.1f} s, " if res.boot_s is not None else ""
    load = f", host load factor up to {res.load_factor:.2f}" if args.timeout_scales_with_load else ""
    log(f"guest: exit status {res.status} ({boot}{res.total_s:.1f} s in all{load})")
    return res.status


if __name__ == "__main__":
    sys.exit(main())
