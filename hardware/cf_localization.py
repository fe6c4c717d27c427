"""The localization service's packets (CRTP port 6) that the simulated Crazyflie acts on.

Wire facts (firmware crtp_localization_service.c, cflib localization.py): channel 0 is
EXT_POSITION, three little-endian float32 x y z in metres (cflib `extpos.send_extpos`);
channel 1 is generic: a type byte, then for 8 EXT_POSE x y z qx qy qz qw float32 (cflib
`extpos.send_extpose`), 3 the legacy emergency stop, 4 its watchdog. The firmware feeds a
position or pose to the estimator as a measurement (standard deviation locSrv.extPosStdDev,
0.01 m); nothing times it out.
"""

from __future__ import annotations

import math
import struct

EXT_POSITION_CH, GENERIC_CH = 0, 1
EXT_POSE, EMERGENCY_STOP, EMERGENCY_STOP_WATCHDOG = 8, 3, 4


def decode(channel: int, data: bytes):
    """("pos", (x, y, z)) | ("pose", (x, y, z), (qx, qy, qz, qw)) | ("estop",) |
    ("estop_wdt",) | None for a type the simulation ignores. A short or non-finite packet
    raises ValueError (the drone drops and counts it)."""
    if channel == EXT_POSITION_CH:
        xyz = struct.unpack("<fff", data[:12])
        _finite(xyz)
        return ("pos", xyz)
    if channel != GENERIC_CH or not data:
        return None
    kind = data[0]
    if kind == EXT_POSE:
        v = struct.unpack("<7f", data[1:29])
        _finite(v)
        return ("pose", v[:3], v[3:])
    if kind == EMERGENCY_STOP:
        return ("estop",)
    if kind == EMERGENCY_STOP_WATCHDOG:
        return ("estop_wdt",)
    return None


def _finite(values) -> None:
    if not all(math.isfinite(v) for v in values):
        raise ValueError("non-finite external position")
