"""The simulated Crazyflie's log port (CRTP port 5): the firmware's log TOC and its log
blocks.

Wire facts (firmware log.c, cflib log.py), protocol ≥ 4: channel 0 is the TOC (info:
count, crc, 16 blocks, 128 operations); channel 1 the settings: create [6, id, (fetch
type, var id u16)…], append [7, …], delete [2, id], start [3, id, period in 10 ms], stop
[4, id], reset [5] → [cmd, id, status]; channel 2 the data: [id, timestamp u24 in ms,
values…], at most 26 bytes of values per block.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from typing import Callable

from .cf_params import toc_answer
from .cf_toc import LOG_PACK, pack_as, tocs

ENOENT, E2BIG, ENOMEM, EEXIST = 2, 7, 12, 17
LOG_MAX_LEN, LOG_MAX_BLOCKS = 26, 16
CREATE, APPEND, DELETE, START, STOP, RESET = 6, 7, 2, 3, 4, 5


@dataclass
class LogBlock:
    ident: int
    items: list = field(default_factory=list)  # (toc entry, fetch format)
    period_s: float = 0.0
    next_t: float = 0.0
    running: bool = False


class LogPort:
    def __init__(self):
        self.toc = tocs()[0]
        self.blocks: dict[int, LogBlock] = {}

    def next_due(self) -> float | None:
        due = [b.next_t for b in self.blocks.values() if b.running]
        return min(due) if due else None

    def handle(self, now: float, channel: int, data: bytes) -> list[tuple[int, bytes]]:
        if channel == 0:
            answer = toc_answer(self.toc, data)
            return [(0, answer)] if answer is not None else []
        if channel != 1:
            return []
        cmd = data[0]
        if cmd == RESET:
            self.blocks.clear()
            return [(1, bytes([RESET, 0, 0]))]
        ident = data[1]
        if cmd in (CREATE, APPEND):
            status = self._add(cmd, ident, data[2:])
        elif cmd == DELETE:
            status = 0 if self.blocks.pop(ident, None) is not None else ENOENT
        elif cmd in (START, STOP):
            block = self.blocks.get(ident)
            status = ENOENT if block is None else 0
            if block is not None and cmd == START:
                block.period_s = max(1, data[2]) * 0.01
                block.next_t, block.running = now, True
            elif block is not None:
                block.running = False
        else:
            return []
        return [(1, bytes([cmd, ident, status]))]

    def _add(self, cmd: int, ident: int, spec: bytes) -> int:
        if cmd == CREATE and ident in self.blocks:
            return EEXIST
        if cmd == APPEND and ident not in self.blocks:
            return ENOENT
        if cmd == CREATE and len(self.blocks) >= LOG_MAX_BLOCKS:
            return ENOMEM
        items = []
        for k in range(0, len(spec) - 2, 3):
            fetch = spec[k] & 0x0F
            toc_id = struct.unpack("<H", spec[k + 1:k + 3])[0]
            if toc_id >= len(self.toc) or fetch not in LOG_PACK:
                return ENOENT
            items.append((self.toc.entries[toc_id], LOG_PACK[fetch]))
        block = self.blocks.get(ident) or LogBlock(ident)
        if sum(struct.calcsize(f) for _, f in block.items + items) > LOG_MAX_LEN:
            return E2BIG
        block.items += items
        self.blocks[ident] = block
        return 0

    def due(self, now: float, t0: float, value: Callable) -> list[bytes]:
        """The data packets due by `now`; `value(entry)` reads a variable."""
        ts = int((now - t0) * 1000) & 0xFFFFFF
        out = []
        for block in self.blocks.values():
            if not block.running or now < block.next_t:
                continue
            block.next_t = max(block.next_t + block.period_s, now - block.period_s)
            body = b""
            for entry, fmt in block.items:
                body += pack_as(fmt, value(entry))
            out.append(bytes([block.ident]) + ts.to_bytes(3, "little") + body)
        return out
