"""The log and parameter TOCs of a Crazyflie 2.1, read from cf_toc.tsv (generated from the
firmware's source by cf_toc_extract; its header names the firmware commit).

Wire facts used here (firmware log.h / param.h, cflib's toc.py): a log TOC item's type byte
is the LOG_* id (1 uint8 … 7 float, 8 fp16); a parameter's is the PARAM_* bits — size in
bits 0-1, float in bit 2, unsigned in bit 3, 0x10 extended (persistent, its extended type
then says so), 0x20 core, 0x40 read-only. The TOC CRC stands in for the firmware's hash of
its TOC: equal TOCs give equal CRCs, so cflib's TOC cache hits across connections.
"""

from __future__ import annotations

import math
import struct
import zlib
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

TSV = Path(__file__).with_name("cf_toc.tsv")

LOG_TYPE_ID = {"uint8": 1, "uint16": 2, "uint32": 3, "int8": 4, "int16": 5, "int32": 6,
               "float": 7, "fp16": 8}
LOG_PACK = {1: "<B", 2: "<H", 3: "<I", 4: "<b", 5: "<h", 6: "<i", 7: "<f", 8: "<e"}
PARAM_TYPE_BITS = {"int8": 0x00, "int16": 0x01, "int32": 0x02, "float": 0x06,
                   "uint8": 0x08, "uint16": 0x09, "uint32": 0x0A}
PARAM_PACK = {0x08: "<B", 0x09: "<H", 0x0A: "<I", 0x00: "<b", 0x01: "<h", 0x02: "<i",
              0x05: "<e", 0x06: "<f", 0x07: "<d"}
P_EXTENDED, P_CORE, P_RONLY = 0x10, 0x20, 0x40
EXTENDED_PERSISTENT = 1


@dataclass(frozen=True)
class TocEntry:
    kind: str  # log | param
    ident: int
    group: str
    name: str
    ctype: str
    flags: frozenset
    default: float

    @property
    def full(self) -> str:
        return f"{self.group}.{self.name}"

    @property
    def readonly(self) -> bool:
        return "ronly" in self.flags

    @property
    def persistent(self) -> bool:
        return "persistent" in self.flags

    @property
    def type_byte(self) -> int:
        """What the TOC item says of the type (and, for a parameter, its flags)."""
        if self.kind == "log":
            return LOG_TYPE_ID[self.ctype]
        return PARAM_TYPE_BITS[self.ctype] | (P_EXTENDED if self.persistent else 0) | \
            (P_CORE if "core" in self.flags else 0) | (P_RONLY if self.readonly else 0)

    @property
    def fmt(self) -> str:
        if self.kind == "log":
            return LOG_PACK[LOG_TYPE_ID[self.ctype]]
        return PARAM_PACK[PARAM_TYPE_BITS[self.ctype]]

    def item(self) -> bytes:
        """The TOC item payload after (command, id): type, group\\0name\\0."""
        return bytes([self.type_byte]) + self.group.encode() + b"\0" + self.name.encode() + b"\0"


@dataclass(frozen=True)
class Toc:
    entries: tuple
    crc: int
    # name → id, built once: as a value-compared dataclass, a cached lookup keyed on the
    # Toc hashed all 294 entries per call (~100 µs, on every physics step and log packet)
    index: dict[str, int] = field(init=False, compare=False, repr=False)

    def __post_init__(self):
        object.__setattr__(self, "index", {e.full: e.ident for e in self.entries})

    def __len__(self) -> int:
        return len(self.entries)

    def id(self, full: str) -> int:
        return self.index[full]


@lru_cache(maxsize=1)
def tocs() -> tuple[Toc, Toc]:
    """(log TOC, parameter TOC), in the firmware's order."""
    rows: dict[str, list] = {"log": [], "param": []}
    for line in TSV.read_text().splitlines():
        if not line or line.startswith("#"):
            continue
        kind, group, name, ctype, flags, default = (line.split("\t") + [""] * 6)[:6]
        rows[kind].append((group, name, ctype, frozenset(f for f in flags.split(",") if f),
                           float(default) if default else 0.0))
    out = []
    for kind in ("log", "param"):
        entries = tuple(TocEntry(kind, i, *r) for i, r in enumerate(rows[kind]))
        crc = zlib.crc32(b"".join(e.item() for e in entries)) & 0xFFFFFFFF
        out.append(Toc(entries, crc))
    return out[0], out[1]


def pack(entry: TocEntry, value) -> bytes:
    return pack_as(entry.fmt, value)


def pack_as(fmt: str, value) -> bytes:
    """`value` in struct format `fmt`, as the firmware would hold it: integers clamped to
    the type's range, a non-finite value as 0."""
    value = float(value)
    if not math.isfinite(value):
        value = 0.0
    if fmt in ("<f", "<e", "<d"):
        return struct.pack(fmt, value)
    lo, hi = _int_range(fmt)
    return struct.pack(fmt, min(hi, max(lo, int(value))))


def _int_range(fmt: str) -> tuple[int, int]:
    bits = struct.calcsize(fmt) * 8
    return (0, (1 << bits) - 1) if fmt[1].isupper() else (-(1 << bits - 1), (1 << bits - 1) - 1)
