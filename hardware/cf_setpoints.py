"""The generic commander's setpoint packets (CRTP port 7, channel 0), decoded into what the
simulated Crazyflie flies (hardware.crazyflie_sim).

Wire facts (firmware crtp_commander_generic.c, cflib commander.py): one type byte, then
0 stop; 1 legacy velocity-world (vx vy vz yawrate, yaw rate of the opposite sign) and 8
velocity-world; 2 legacy / 9 z-distance (roll pitch yawrate z); 4 alt-hold (roll pitch
yawrate vz); 5 legacy / 10 hover (vx vy in the body frame, yawrate, z); 6 full state
(int16 mm, mm/s, mm/s², a compressed quaternion, int16 mrad/s); 7 position (x y z, yaw in
degrees); 11 manual (roll pitch yawrate, thrust percentage, rate flag). Floats are little-
endian float32, yaw rates in deg/s, positive turning left (counter-clockwise from above).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

import numpy as np


@dataclass
class LowLevel:
    """A low-level setpoint, as the firmware's setpoint_t holds it (axes set by mode)."""
    kind: str
    pos: np.ndarray | None = None  # absolute x, y (or None: velocity or hold)
    vel: np.ndarray | None = None  # x, y velocity
    body: bool = False  # vel is in the body frame (hover)
    z: float | None = None  # absolute height
    vz: float | None = None
    yaw: float | None = None  # rad, absolute
    yaw_rate: float = 0.0  # rad/s when yaw is None


def decode_setpoint(kind: int, body: bytes, here: np.ndarray) -> LowLevel | None:
    """The setpoint a packet asks for; None for a stop. `here`: where the drone is, which
    attitude-only setpoints hold (attitude flight is not simulated)."""
    def f4():
        return struct.unpack("<ffff", body[:16])

    def rate(deg_s: float, legacy: bool) -> float:
        return math.radians(-deg_s if legacy else deg_s)

    hold = here[:2].copy()
    if kind == 0:
        return None
    if kind in (1, 8):
        vx, vy, vz, r = f4()
        return LowLevel("velocity", vel=np.array([vx, vy]), vz=vz, yaw_rate=rate(r, kind == 1))
    if kind in (2, 9):
        _, _, r, z = f4()
        return LowLevel("zdistance", pos=hold, z=z, yaw_rate=rate(r, kind == 2))
    if kind == 4:
        _, _, r, vz = f4()
        return LowLevel("althold", pos=hold, vz=vz, yaw_rate=rate(r, False))
    if kind in (5, 10):
        vx, vy, r, z = f4()
        return LowLevel("hover", vel=np.array([vx, vy]), body=True, z=z,
                        yaw_rate=rate(r, kind == 5))
    if kind == 6:
        x, y, z = struct.unpack("<hhh", body[:6])
        r = struct.unpack("<h", body[26:28])[0] / 1000.0
        return LowLevel("fullstate", pos=np.array([x, y]) / 1000.0, z=z / 1000.0, yaw_rate=r)
    if kind == 7:
        x, y, z, yaw = f4()
        return LowLevel("position", pos=np.array([x, y]), z=z, yaw=math.radians(yaw))
    if kind == 11:
        struct.unpack("<fffHB", body[:15])  # a short packet is malformed
        return LowLevel("manual", pos=hold, z=float(here[2]))
    raise ValueError(f"setpoint type {kind}")
