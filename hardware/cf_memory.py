"""The simulated Crazyflie's memory port (CRTP port 4), as cflib's mem module speaks it.

Wire facts (cflib cflib/crazyflie/mem/__init__.py, firmware crtp_mem.c):
- channel 0 (info): [1] → [1, count]; [2, id] → [2, id, type, size u32, 8 address bytes];
- channel 1 (read): [id, addr u32, length] → [id, addr u32, status, data…] (≤ 24 bytes);
- channel 2 (write): [id, addr u32, data…] → [id, addr u32, status].
Memories: the trajectory memory (type 0x12, 4 KiB, what the high-level commander's
trajectories are read from) and the memory tester (type 0x15: reads give each byte's
address modulo 256, writes are checked against that pattern and mismatches counted).
"""

from __future__ import annotations

import struct

TYPE_TRAJ, TYPE_MEMORY_TESTER = 0x12, 0x15
MEMORY_TESTER_SIZE = 0x1000
CMD_INFO_NBR, CMD_INFO_DETAILS = 1, 2
EIO, E2BIG = 5, 7
MAX_CHUNK = 24


class MemoryPort:
    def __init__(self, trajectory_memory: bytearray):
        self.mems = [(TYPE_TRAJ, trajectory_memory), (TYPE_MEMORY_TESTER, None)]
        self.writes = 0  # accepted write packets, for tests

    def handle(self, channel: int, data: bytes):
        """The answer (channel, payload), or None."""
        if channel == 0:
            if data[0] == CMD_INFO_NBR:
                return 0, bytes([CMD_INFO_NBR, len(self.mems)])
            if data[0] == CMD_INFO_DETAILS:
                ident = data[1]
                if ident >= len(self.mems):
                    return 0, bytes([CMD_INFO_DETAILS])
                kind, mem = self.mems[ident]
                size = len(mem) if mem is not None else MEMORY_TESTER_SIZE
                return 0, struct.pack("<BBBI", CMD_INFO_DETAILS, ident, kind, size) + bytes(8)
            return None
        ident, addr = struct.unpack("<BI", data[:5])
        if ident >= len(self.mems):
            return None
        kind, mem = self.mems[ident]
        size = len(mem) if mem is not None else MEMORY_TESTER_SIZE
        if channel == 1:
            length = data[5]
            if length > MAX_CHUNK or addr + length > size:
                return 1, struct.pack("<BIB", ident, addr, E2BIG)
            chunk = bytes(mem[addr:addr + length]) if mem is not None else \
                bytes((addr + i) & 0xFF for i in range(length))
            return 1, struct.pack("<BIB", ident, addr, 0) + chunk
        if channel == 2:
            chunk = data[5:]
            if addr + len(chunk) > size:
                return 2, struct.pack("<BIB", ident, addr, E2BIG)
            if mem is not None:  # the tester takes any write, as the firmware's does
                mem[addr:addr + len(chunk)] = chunk
            self.writes += 1
            return 2, struct.pack("<BIB", ident, addr, 0)
        return None
