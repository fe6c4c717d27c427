"""The simulated Crazyflie's parameter port (CRTP port 2): the firmware's parameter TOC
(hardware.cf_toc), values of the declared types, and the firmware's answers.

Wire facts (firmware param_logic.c / param_task.c, cflib param.py), protocol ≥ 11:
- channel 0 TOC: [3] → [3, count u16, crc u32]; [2, id u16] → [2, id, type, group\\0name\\0];
- channel 1 read: [id u16] → [id, status, value] (status ENOENT for an unknown id);
- channel 2 write: [id u16, value] → the same bytes echoed back once written; a read-only
  parameter is not written and not answered; an unknown id → [id, PARAM_NOT_FOUND];
- channel 3 misc: 0 set by name [0, group\\0name\\0, type, value] → [0, group\\0name\\0,
  status]; 7 extended type [7, id] → [7, id, status, extended type]; 8 default value
  [8, id] → [8, id, status, value]; 4 persistent state [4, id] → [4, id, stored?, default
  (, stored value)]; 3 store / 5 clear [cmd, id] → [cmd, id, status].
A non-finite value written to a float parameter is stored as given, as the firmware does.
Persistent storage lasts as long as the simulated drone (it has no flash to survive in).
"""

from __future__ import annotations

import struct
from typing import Callable

from .cf_toc import EXTENDED_PERSISTENT, pack, tocs

ENOENT, EACCES, EINVAL = 2, 13, 22
PARAM_NOT_FOUND = 2
CMD_GET_ITEM_V2, CMD_GET_INFO_V2 = 2, 3
MISC_SETBYNAME, MISC_PERSISTENT_STORE = 0, 3
MISC_PERSISTENT_GET_STATE, MISC_PERSISTENT_CLEAR = 4, 5
MISC_GET_EXTENDED_TYPE_V2, MISC_GET_DEFAULT_VALUE_V2 = 7, 8


def toc_answer(toc, data: bytes) -> bytes | None:
    """The TOC channel's answer, shared by the log and parameter ports."""
    if data[0] == CMD_GET_INFO_V2:
        return struct.pack("<BHI", CMD_GET_INFO_V2, len(toc), toc.crc)
    if data[0] == CMD_GET_ITEM_V2:
        ident = struct.unpack("<H", data[1:3])[0]
        if ident >= len(toc):
            return bytes([CMD_GET_ITEM_V2])
        return struct.pack("<BH", CMD_GET_ITEM_V2, ident) + toc.entries[ident].item()
    return None


class ParamPort:
    """Values by TOC id. `on_write(name, value)` runs after every write from the link, so
    the simulated firmware can act on the parameters that matter."""

    def __init__(self, overrides: dict[str, float] | None = None,
                 on_write: Callable[[str, float], None] | None = None):
        self.toc = tocs()[1]
        self.defaults = {e.ident: _typed(e, e.default) for e in self.toc.entries}
        for name, value in (overrides or {}).items():
            e = self.toc.entries[self.toc.id(name)]
            self.defaults[e.ident] = _typed(e, value)
        self.values = dict(self.defaults)
        self.stored: dict[int, float] = {}
        self.on_write = on_write
        self.writes: list[tuple[str, float]] = []

    def get(self, name: str):
        return self.values[self.toc.id(name)]

    def set(self, name: str, value) -> None:
        """The firmware changing its own parameter."""
        ident = self.toc.id(name)
        self.values[ident] = _typed(self.toc.entries[ident], value)

    def handle(self, channel: int, data: bytes) -> list[tuple[int, bytes]]:
        if channel == 0:
            answer = toc_answer(self.toc, data)
            return [(0, answer)] if answer is not None else []
        if channel == 1:
            ident = struct.unpack("<H", data[:2])[0]
            if ident not in self.values:
                return [(1, data[:2] + bytes([ENOENT]))]
            e = self.toc.entries[ident]
            return [(1, data[:2] + bytes([0]) + pack(e, self.values[ident]))]
        if channel == 2:
            ident = struct.unpack("<H", data[:2])[0]
            if ident not in self.values:
                return [(2, data[:2] + bytes([PARAM_NOT_FOUND]))]
            e = self.toc.entries[ident]
            if e.readonly:
                return []
            size = struct.calcsize(e.fmt)
            value = struct.unpack(e.fmt, data[2:2 + size])[0]
            self._write(e, value)
            # The firmware echoes the packet it wrote, before anything acts on the value
            # (kalman.resetEstimation is cleared by the estimator later, not in the echo).
            return [(2, data[:2 + size])]
        if channel == 3:
            return self._misc(data)
        return []

    def _write(self, e, value) -> None:
        self.values[e.ident] = _typed(e, value)
        self.writes.append((e.full, self.values[e.ident]))
        if self.on_write is not None:
            self.on_write(e.full, self.values[e.ident])

    def _misc(self, data: bytes) -> list[tuple[int, bytes]]:
        cmd = data[0]
        if cmd == MISC_SETBYNAME:
            group, name, rest = data[1:].split(b"\0", 2)
            head = data[:len(group) + len(name) + 3]
            full = f"{group.decode()}.{name.decode()}"
            if full not in self.toc.index:
                return [(3, head + bytes([ENOENT]))]
            e = self.toc.entries[self.toc.id(full)]
            if rest[0] != e.type_byte & 0x0F:
                return [(3, head + bytes([EINVAL]))]
            if e.readonly:
                return [(3, head + bytes([EACCES]))]
            self._write(e, struct.unpack(e.fmt, rest[1:1 + struct.calcsize(e.fmt)])[0])
            return [(3, head + bytes([0]))]
        ident = struct.unpack("<H", data[1:3])[0]
        head = data[:3]
        e = self.toc.entries[ident] if ident < len(self.toc) else None
        if cmd == MISC_GET_EXTENDED_TYPE_V2:
            if e is None or not e.persistent:
                return [(3, head + bytes([ENOENT]))]
            return [(3, head + bytes([0, EXTENDED_PERSISTENT]))]
        if cmd == MISC_GET_DEFAULT_VALUE_V2:
            if e is None or e.readonly:
                return [(3, head + bytes([ENOENT]))]
            return [(3, head + bytes([0]) + pack(e, self.defaults[ident]))]
        if cmd == MISC_PERSISTENT_GET_STATE:
            if e is None:
                return [(3, head + bytes([PARAM_NOT_FOUND]))]
            out = head + bytes([int(ident in self.stored)]) + pack(e, self.defaults[ident])
            if ident in self.stored:
                out += pack(e, self.stored[ident])
            return [(3, out)]
        if cmd == MISC_PERSISTENT_STORE:
            ok = e is not None and e.persistent
            if ok:
                self.stored[ident] = self.values[ident]
            return [(3, head + bytes([0 if ok else ENOENT]))]
        if cmd == MISC_PERSISTENT_CLEAR:
            ok = e is not None and self.stored.pop(ident, None) is not None
            return [(3, head + bytes([0 if ok or e is not None else ENOENT]))]
        return []


def _typed(e, value):
    """A value as the parameter's C type holds it (a float32, or a clamped integer)."""
    return struct.unpack(e.fmt, pack(e, value))[0]
