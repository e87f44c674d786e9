"""Which glibc an ELF file needs, from its GNU symbol versions: a reader on the standard library alone.

A binary linked against glibc records, for each symbol it takes from a versioned library, the version of that
symbol it was linked with (``memcpy@GLIBC_2.14``, ``__libc_start_main@GLIBC_2.34``). The dynamic loader refuses
to start it where the library lacks that version ("version `GLIBC_2.34' not found"). The records live in the
GNU version-needs table (``.gnu.version_r``, ``SHT_GNU_verneed``): one entry per needed library with its
version names; the symbol-version table (``.gnu.version``, ``SHT_GNU_versym``) gives each dynamic symbol
(``.dynsym``) the index of its version. This module reads those tables, for 32- and 64-bit ELF of either byte
order, from the section headers, or from the dynamic segment where the section headers were stripped.

    python -m mwomr.tools.target.elf PATH... [--glibc 2.24]

prints the highest ``GLIBC_x.y`` each file (or every ELF file under a folder) needs, naming the symbol and the
file, and exits 1 when that is newer than ``--glibc``.

The layouts are those of the System V gABI and the LSB's symbol-versioning chapter ("Symbol Versioning",
Linux Standard Base Core Specification, Generic Part); constants as in glibc's ``elf.h``.
"""

from __future__ import annotations

import os
import re
import struct
import sys
from dataclasses import dataclass, field
from typing import IO, Iterable, Iterator, Sequence

ELF_MAGIC = b"\x7fELF"

# e_machine values (elf.h) that matter here; others are shown as numbers.
MACHINES = {3: "x86", 40: "arm", 62: "x86_64", 183: "aarch64", 243: "riscv"}
EM_ARM = 40

# ARM e_flags (ARM ELF ABI, "ELF header"): the float ABI of an EABI v5 object.
EF_ARM_EABIMASK = 0xFF000000
EF_ARM_ABI_FLOAT_SOFT = 0x200
EF_ARM_ABI_FLOAT_HARD = 0x400

ET_EXEC, ET_DYN = 2, 3
PT_LOAD, PT_DYNAMIC, PT_INTERP = 1, 2, 3
SHT_DYNSYM = 11
SHT_GNU_VERNEED = 0x6FFFFFFE
SHT_GNU_VERSYM = 0x6FFFFFFF
DT_NULL, DT_NEEDED, DT_HASH, DT_STRTAB, DT_SYMTAB, DT_STRSZ, DT_SYMENT = 0, 1, 4, 5, 6, 10, 11
DT_GNU_HASH = 0x6FFFFEF5
DT_VERSYM = 0x6FFFFFF0
DT_VERNEED = 0x6FFFFFFE
DT_VERNEEDNUM = 0x6FFFFFFF
VERSYM_HIDDEN = 0x8000

# Version names that are no number but imply one: a binary linked with -z pack-relative-relocs needs a loader
# that understands DT_RELR, which glibc has from 2.36 on (glibc NEWS, 2.36).
IMPLIED_GLIBC = {"GLIBC_ABI_DT_RELR": (2, 36)}
_GLIBC_RE = re.compile(r"^GLIBC_(\d+)\.(\d+)(?:\.(\d+))?$")


class ElfError(ValueError):
    """The file is not an ELF file this reader understands, or its tables are inconsistent."""


@dataclass(frozen=True)
class VersionNeed:
    """One version a file needs from one library, and the symbols it takes at that version."""

    library: str  # e.g. "libc.so.6"
    version: str  # e.g. "GLIBC_2.34"
    symbols: tuple[str, ...]  # may be empty (version needed by a table entry no symbol refers to)

    @property
    def glibc(self) -> tuple[int, ...] | None:
        """The glibc release this version implies, or None for a non-glibc version (GCC_3.0, GLIBCXX_...)."""
        return glibc_version(self.version)


@dataclass
class ElfFile:
    """What this reader takes from one ELF file."""

    path: str
    bits: int  # 32 or 64
    little_endian: bool
    machine: str  # "arm", "x86_64", ... or "em_<n>"
    e_type: int
    e_flags: int
    interpreter: str | None  # PT_INTERP, e.g. "/lib/ld-linux-armhf.so.3"
    needed: list[str] = field(default_factory=list)  # DT_NEEDED
    needs: list[VersionNeed] = field(default_factory=list)
    symbols_known: bool = True  # False where only the dynamic segment's version table could be read

    @property
    def float_abi(self) -> str | None:
        """For 32-bit ARM: "hard" (gnueabihf), "soft" (gnueabi, incl. softfp) or "unknown"; None elsewhere."""
        if self.machine != "arm":
            return None
        if self.e_flags & EF_ARM_ABI_FLOAT_HARD:
            return "hard"
        if self.e_flags & EF_ARM_ABI_FLOAT_SOFT:
            return "soft"
        # EABI v5 objects without either flag predate the flags (binutils < 2.24); assume nothing.
        return "unknown"

    def glibc_needs(self) -> list[tuple[tuple[int, ...], str, str]]:
        """Every (glibc version, symbol, version name) this file needs; symbol "?" where unknown."""
        out = []
        for need in self.needs:
            v = need.glibc
            if v is None:
                continue
            for sym in need.symbols or ("?",):
                out.append((v, sym, need.version))
        return out

    def private_needs(self) -> list[tuple[str, str]]:
        """(symbol, library) pairs bound to GLIBC_PRIVATE: internal glibc ABI, valid only on the glibc it was
        built against."""
        return [(s, n.library) for n in self.needs if n.version == "GLIBC_PRIVATE" for s in (n.symbols or ("?",))]


def glibc_version(name: str) -> tuple[int, ...] | None:
    """``"GLIBC_2.34"`` -> (2, 34); ``"GLIBC_2.3.4"`` -> (2, 3, 4); implied versions per IMPLIED_GLIBC; else None."""
    m = _GLIBC_RE.match(name)
    if m:
        return tuple(int(g) for g in m.groups() if g is not None)
    return IMPLIED_GLIBC.get(name)


def parse_version(text: str) -> tuple[int, ...]:
    """``"2.24"`` -> (2, 24). Raises ValueError with the rule on anything else."""
    parts = text.strip().split(".")
    if len(parts) < 2 or not all(p.isdigit() for p in parts):
        raise ValueError(f"{text!r}: a glibc version is MAJOR.MINOR, e.g. 2.24")
    return tuple(int(p) for p in parts)


def fmt_version(v: Sequence[int]) -> str:
    return ".".join(str(p) for p in v)


class _Reader:
    """Bounds-checked structured reads from an in-memory image of the file."""

    def __init__(self, data: bytes, little: bool, bits: int) -> None:
        self.data = data
        self.e = "<" if little else ">"
        self.bits = bits

    def unpack(self, fmt: str, off: int) -> tuple[int, ...]:
        size = struct.calcsize(self.e + fmt)
        if off < 0 or off + size > len(self.data):
            raise ElfError(f"truncated: {size} bytes at offset {off} of {len(self.data)}")
        return struct.unpack_from(self.e + fmt, self.data, off)

    def cstr(self, off: int) -> str:
        if off < 0 or off >= len(self.data):
            raise ElfError(f"string offset {off} outside the file")
        end = self.data.find(b"\0", off)
        if end < 0:
            raise ElfError(f"unterminated string at offset {off}")
        return self.data[off:end].decode("utf-8", "replace")


def is_elf(path: str | os.PathLike[str]) -> bool:
    try:
        with open(path, "rb") as fh:
            return fh.read(4) == ELF_MAGIC
    except OSError:
        return False


def read_elf(path: str | os.PathLike[str], fh: IO[bytes] | None = None) -> ElfFile:
    """Read the header, interpreter, needed libraries and GNU version needs of one ELF file.

    Raises
    ------
    ElfError
        Not ELF, an unknown class or byte order, or tables that point outside the file.
    """
    if fh is None:
        with open(path, "rb") as f:
            data = f.read()
    else:
        data = fh.read()
    if data[:4] != ELF_MAGIC:
        raise ElfError(f"{path}: not an ELF file")
    if len(data) < 20:
        raise ElfError(f"{path}: truncated ELF header")
    ei_class, ei_data = data[4], data[5]
    if ei_class not in (1, 2) or ei_data not in (1, 2):
        raise ElfError(f"{path}: unknown ELF class {ei_class} or byte order {ei_data}")
    bits = 32 if ei_class == 1 else 64
    r = _Reader(data, ei_data == 1, bits)
    if bits == 32:
        (e_type, e_machine, _ver, _entry, e_phoff, e_shoff, e_flags, _ehsize, e_phentsize, e_phnum,
         e_shentsize, e_shnum, e_shstrndx) = r.unpack("HHIIIIIHHHHHH", 16)
    else:
        (e_type, e_machine, _ver, _entry, e_phoff, e_shoff, e_flags, _ehsize, e_phentsize, e_phnum,
         e_shentsize, e_shnum, e_shstrndx) = r.unpack("HHIQQQIHHHHHH", 16)
    elf = ElfFile(str(path), bits, ei_data == 1, MACHINES.get(e_machine, f"em_{e_machine}"), e_type, e_flags, None)
    phdrs = [_phdr(r, e_phoff + i * e_phentsize) for i in range(e_phnum)] if e_phoff else []
    for p_type, p_offset, _vaddr, _filesz in phdrs:
        if p_type == PT_INTERP:
            elf.interpreter = r.cstr(p_offset)
    shdrs = [_shdr(r, e_shoff + i * e_shentsize) for i in range(e_shnum)] if (e_shoff and e_shnum) else []
    dynamic = _dynamic(r, phdrs)
    strtab_off = _vaddr_to_offset(phdrs, dynamic.get(DT_STRTAB, [None])[0])
    if strtab_off is not None:
        elf.needed = [r.cstr(strtab_off + v) for v in dynamic.get(DT_NEEDED, [])]
    if any(s[1] == SHT_GNU_VERNEED for s in shdrs):
        elf.needs = _needs_from_sections(r, shdrs)
    elif DT_VERNEED in dynamic and strtab_off is not None:
        elf.needs = _needs_from_dynamic(r, phdrs, dynamic, strtab_off)
    return elf


def _phdr(r: _Reader, off: int) -> tuple[int, int, int, int]:
    if r.bits == 32:
        p_type, p_offset, p_vaddr, _paddr, p_filesz, _memsz, _flags, _align = r.unpack("IIIIIIII", off)
    else:
        p_type, _flags, p_offset, p_vaddr, _paddr, p_filesz, _memsz, _align = r.unpack("IIQQQQQQ", off)
    return p_type, p_offset, p_vaddr, p_filesz


def _shdr(r: _Reader, off: int) -> tuple[int, int, int, int, int, int]:
    """(name, type, offset, size, link, entsize)."""
    if r.bits == 32:
        name, typ, _flags, _addr, offset, size, link, _info, _align, entsize = r.unpack("IIIIIIIIII", off)
    else:
        name, typ, _flags, _addr, offset, size, link, _info, _align, entsize = r.unpack("IIQQQQIIQQ", off)
    return name, typ, offset, size, link, entsize


def _dynamic(r: _Reader, phdrs: Sequence[tuple[int, int, int, int]]) -> dict[int, list[int]]:
    out: dict[int, list[int]] = {}
    for p_type, p_offset, _vaddr, p_filesz in phdrs:
        if p_type != PT_DYNAMIC:
            continue
        fmt, size = ("iI", 8) if r.bits == 32 else ("qQ", 16)
        for off in range(p_offset, p_offset + p_filesz - size + 1, size):
            tag, val = r.unpack(fmt, off)
            if tag == DT_NULL:
                break
            out.setdefault(tag, []).append(val)
    return out


def _vaddr_to_offset(phdrs: Sequence[tuple[int, int, int, int]], vaddr: int | None) -> int | None:
    if vaddr is None:
        return None
    for p_type, p_offset, p_vaddr, p_filesz in phdrs:
        if p_type == PT_LOAD and p_vaddr <= vaddr < p_vaddr + p_filesz:
            return vaddr - p_vaddr + p_offset
    return None


def _walk_verneed(r: _Reader, off: int, count: int | None, strtab_off: int, end: int | None
                  ) -> Iterator[tuple[int, str, str]]:
    """(version index, library, version name) for every Vernaux entry of a verneed chain."""
    seen = 0
    while True:
        vn_version, vn_cnt, vn_file, vn_aux, vn_next = r.unpack("HHIII", off)
        if vn_version != 1:
            raise ElfError(f"verneed entry of version {vn_version} at offset {off} (only 1 is defined)")
        library = r.cstr(strtab_off + vn_file)
        aoff = off + vn_aux
        for _ in range(vn_cnt):
            _hash, _flags, vna_other, vna_name, vna_next = r.unpack("IHHII", aoff)
            yield vna_other, library, r.cstr(strtab_off + vna_name)
            if vna_next == 0:
                break
            aoff += vna_next
        seen += 1
        if vn_next == 0 or (count is not None and seen >= count):
            return
        off += vn_next
        if end is not None and off >= end:
            raise ElfError("verneed chain runs past its section")


def _collect(versions: dict[int, tuple[str, str]], symbols: dict[int, list[str]]) -> list[VersionNeed]:
    return [VersionNeed(lib, ver, tuple(sorted(set(symbols.get(idx, []))))) for idx, (lib, ver) in
            sorted(versions.items(), key=lambda kv: (kv[1][0], kv[1][1]))]


def _needs_from_sections(r: _Reader, shdrs: Sequence[tuple[int, int, int, int, int, int]]) -> list[VersionNeed]:
    versions: dict[int, tuple[str, str]] = {}
    for _name, typ, offset, size, link, _entsize in shdrs:
        if typ == SHT_GNU_VERNEED and size:
            str_off = shdrs[link][2]
            for idx, lib, ver in _walk_verneed(r, offset, None, str_off, offset + size):
                versions[idx] = (lib, ver)
    symbols: dict[int, list[str]] = {}
    versym = next((s for s in shdrs if s[1] == SHT_GNU_VERSYM), None)
    dynsym = next((s for s in shdrs if s[1] == SHT_DYNSYM), None)
    if versym is not None and dynsym is not None:
        sym_size = 16 if r.bits == 32 else 24
        n = dynsym[3] // (dynsym[5] or sym_size)
        str_off = shdrs[dynsym[4]][2]
        _symbols_into(r, dynsym[2], sym_size, versym[2], min(n, versym[3] // 2), str_off, versions, symbols)
    return _collect(versions, symbols)


def _symbols_into(r: _Reader, sym_off: int, sym_size: int, versym_off: int, n: int, str_off: int,
                  versions: dict[int, tuple[str, str]], symbols: dict[int, list[str]]) -> None:
    for i in range(1, n):
        (idx,) = r.unpack("H", versym_off + 2 * i)
        idx &= ~VERSYM_HIDDEN
        if idx not in versions:
            continue  # local (0), global (1) or a version this file defines itself
        # A symbol whose version index is a needed version is a reference, also where it is defined here: a
        # copy relocation (stdout@GLIBC_2.2.5 in an executable's .bss) still binds to the library's version.
        (st_name,) = r.unpack("I", sym_off + i * sym_size)
        symbols.setdefault(idx, []).append(r.cstr(str_off + st_name))


def _dynsym_count(r: _Reader, phdrs: Sequence[tuple[int, int, int, int]], dynamic: dict[int, list[int]]
                  ) -> int | None:
    """Number of dynamic symbols, from DT_HASH (nchain) or by walking DT_GNU_HASH's chains."""
    h = _vaddr_to_offset(phdrs, dynamic.get(DT_HASH, [None])[0])
    if h is not None:
        return r.unpack("II", h)[1]
    g = _vaddr_to_offset(phdrs, dynamic.get(DT_GNU_HASH, [None])[0])
    if g is None:
        return None
    nbuckets, symoffset, bloom_size, _shift = r.unpack("IIII", g)
    word = 4 if r.bits == 32 else 8
    buckets_off = g + 16 + bloom_size * word
    last = max([r.unpack("I", buckets_off + 4 * i)[0] for i in range(nbuckets)] + [0])
    if last < symoffset:
        return symoffset
    chains_off = buckets_off + 4 * nbuckets
    while not r.unpack("I", chains_off + 4 * (last - symoffset))[0] & 1:
        last += 1
    return last + 1


def _needs_from_dynamic(r: _Reader, phdrs: Sequence[tuple[int, int, int, int]], dynamic: dict[int, list[int]],
                        strtab_off: int) -> list[VersionNeed]:
    vn_off = _vaddr_to_offset(phdrs, dynamic[DT_VERNEED][0])
    if vn_off is None:
        raise ElfError("DT_VERNEED outside every loaded segment")
    count = dynamic.get(DT_VERNEEDNUM, [None])[0]
    versions = {idx: (lib, ver) for idx, lib, ver in _walk_verneed(r, vn_off, count, strtab_off, None)}
    symbols: dict[int, list[str]] = {}
    sym_off = _vaddr_to_offset(phdrs, dynamic.get(DT_SYMTAB, [None])[0])
    versym_off = _vaddr_to_offset(phdrs, dynamic.get(DT_VERSYM, [None])[0])
    n = _dynsym_count(r, phdrs, dynamic)
    if sym_off is not None and versym_off is not None and n is not None:
        sym_size = dynamic.get(DT_SYMENT, [16 if r.bits == 32 else 24])[0]
        _symbols_into(r, sym_off, sym_size, versym_off, n, strtab_off, versions, symbols)
    return _collect(versions, symbols)


# -- trees ------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class GlibcNeed:
    """One symbol of one file that needs a glibc version."""

    version: tuple[int, ...]
    symbol: str
    version_name: str
    file: str

    def __str__(self) -> str:
        return f"{self.symbol}@{self.version_name} in {self.file}"


@dataclass
class TreeReport:
    """The ELF files found under a folder (or given one by one) and what they need."""

    root: str
    files: list[ElfFile]
    unreadable: list[tuple[str, str]]  # (path, reason)

    def glibc_needs(self) -> list[GlibcNeed]:
        out = []
        for f in self.files:
            rel = os.path.relpath(f.path, self.root) if self.root else f.path
            out += [GlibcNeed(v, sym, name, rel) for v, sym, name in f.glibc_needs()]
        return out

    def highest_glibc(self) -> GlibcNeed | None:
        """The need with the highest glibc version (the first such symbol in file and name order)."""
        needs = sorted(self.glibc_needs(), key=lambda n: (-_key(n.version), n.file, n.symbol))
        return needs[0] if needs else None

    def too_new(self, max_glibc: Sequence[int]) -> list[GlibcNeed]:
        """Every need newer than ``max_glibc``, highest first."""
        lim = _key(tuple(max_glibc))
        return sorted((n for n in self.glibc_needs() if _key(n.version) > lim),
                      key=lambda n: (-_key(n.version), n.file, n.symbol))

    def private(self) -> list[tuple[str, str, str]]:
        """(file, symbol, library) bound to GLIBC_PRIVATE."""
        return [(os.path.relpath(f.path, self.root) if self.root else f.path, s, lib)
                for f in self.files for s, lib in f.private_needs()]


def _key(v: Sequence[int]) -> int:
    """A sortable number for a version of up to three parts of < 1000 each."""
    p = list(v) + [0, 0, 0]
    return p[0] * 1_000_000 + p[1] * 1000 + p[2]


def iter_elf_files(paths: Iterable[str | os.PathLike[str]]) -> Iterator[str]:
    """Regular ELF files among ``paths`` and under the folders among them (symlinks are not followed: the file
    they point to is found under its own name, or lies outside the tree)."""
    for p in paths:
        p = os.fspath(p)
        if os.path.isdir(p) and not os.path.islink(p):
            for dirpath, dirnames, filenames in os.walk(p):
                dirnames.sort()
                for name in sorted(filenames):
                    full = os.path.join(dirpath, name)
                    if not os.path.islink(full) and os.path.isfile(full) and is_elf(full):
                        yield full
        elif os.path.isfile(p) and is_elf(p):
            yield p


def scan(paths: Iterable[str | os.PathLike[str]], root: str | os.PathLike[str] | None = None) -> TreeReport:
    """Read every ELF file under ``paths``; names in the report are relative to ``root`` where given."""
    files, bad = [], []
    for path in iter_elf_files(paths):
        try:
            f = read_elf(path)
        except (ElfError, struct.error) as exc:
            bad.append((path, str(exc)))
            continue
        if f.e_type in (ET_EXEC, ET_DYN):
            files.append(f)
    return TreeReport(os.fspath(root) if root is not None else "", files, bad)


def main(argv: list[str] | None = None) -> int:
    import argparse

    p = argparse.ArgumentParser(prog="python -m mwomr.tools.target.elf",
                                description="The highest GLIBC_x.y that ELF files need, with the symbol.")
    p.add_argument("paths", nargs="+", help="ELF files or folders (searched recursively)")
    p.add_argument("--glibc", default=None, help="refuse (exit 1) anything newer than this glibc, e.g. 2.24")
    args = p.parse_args(argv)
    try:
        limit = parse_version(args.glibc) if args.glibc is not None else None
    except ValueError as exc:
        print(f"elf: --glibc {exc}", file=sys.stderr)
        return 2
    missing = [x for x in args.paths if not os.path.exists(x)]
    if missing:
        print(f"elf: {missing[0]}: no such file or folder", file=sys.stderr)
        return 2
    report = scan(args.paths)
    if not report.files:
        print("elf: no ELF executable or shared object found", file=sys.stderr)
        return 2
    for f in report.files:
        needs = f.glibc_needs()
        top = max(needs, key=lambda n: _key(n[0])) if needs else None
        what = f"GLIBC_{fmt_version(top[0])} ({top[1]})" if top else "no versioned glibc symbol"
        abi = f", float ABI {f.float_abi}" if f.float_abi else ""
        print(f"{f.path}: {f.bits}-bit {f.machine}{abi}, needs {what}")
    top_need = report.highest_glibc()
    if top_need is not None:
        print(f"highest: GLIBC_{fmt_version(top_need.version)} for {top_need}")
    for path, reason in report.unreadable:
        print(f"unreadable: {path}: {reason}")
    if limit is not None:
        bad = report.too_new(limit)
        if bad:
            print(f"refused: {len(bad)} symbol(s) need a glibc newer than {fmt_version(limit)}; first: "
                  f"{bad[0]}", file=sys.stderr)
            return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
