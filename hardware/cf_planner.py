"""The high-level commander's plans and the trajectory memory they read, for the simulated
Crazyflie (hardware.crazyflie_sim).

What the firmware does (crtp_commander_high_level.c, planner.c, pptraj.c), as facts:
take-off, land and go_to are smooth point-to-point moves that start and end at rest (the
firmware fits a 7th-degree polynomial with zero velocity, acceleration and jerk at both
ends; here the same boundary conditions, in closed form); go_to's `linear` flag makes it a
straight constant-speed line; take-off/land "with velocity" take |Δz| / velocity as their
duration. A trajectory is a list of poly4d pieces in the 4 KiB trajectory memory (per piece
four 8-coefficient polynomials, x y z yaw in ascending powers of t, then the duration: 33
little-endian floats), defined by id (up to 31) as (offset, number of pieces) and flown
with a time scale, optionally reversed and shifted to start where the drone is (relative
position) and rotated by its current yaw (relative yaw). The group mask: a command for
group g applies when g == 0 or g & mask.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

import numpy as np

TRAJECTORY_MEMORY_SIZE = 4096
NUM_TRAJECTORY_DEFINITIONS = 31
POLY4D_SIZE = 33 * 4
ENOENT, EINVAL = 2, 22


def smooth7(s: float) -> tuple[float, float]:
    """The rest-to-rest 7th-degree blend and its derivative, s in [0, 1]."""
    s = min(1.0, max(0.0, s))
    f = s ** 4 * (35 - 84 * s + 70 * s * s - 20 * s ** 3)
    df = 140 * s ** 3 * (1 - s) ** 3
    return f, df


def wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


@dataclass
class Setpoint:
    pos: np.ndarray
    vel: np.ndarray
    yaw: float  # rad


class Plan:
    """One flown segment: `at(t)` gives the setpoint, `finished(t)` when it is done."""

    kind = "plan"
    t0 = 0.0
    duration = 0.0

    def at(self, t: float) -> Setpoint:
        raise NotImplementedError

    def finished(self, t: float) -> bool:
        return t >= self.t0 + self.duration


class Move(Plan):
    """Take-off, land, go_to: from rest at `start` to rest at `goal`."""

    def __init__(self, kind, start, start_yaw, goal, goal_yaw, t0, duration, linear=False):
        self.kind = kind
        self.start, self.goal = np.array(start, float), np.array(goal, float)
        self.yaw0, self.dyaw = start_yaw, wrap(goal_yaw - start_yaw)
        self.t0, self.duration, self.linear = t0, max(0.0, duration), linear

    def at(self, t: float) -> Setpoint:
        if self.duration <= 0:
            f, df = 1.0, 0.0
        elif self.linear:
            s = min(1.0, max(0.0, (t - self.t0) / self.duration))
            f, df = s, (1.0 if s < 1.0 else 0.0)
        else:
            f, df = smooth7((t - self.t0) / self.duration)
        d = self.goal - self.start
        vel = d * df / self.duration if self.duration > 0 else np.zeros(3)
        return Setpoint(self.start + d * f, vel, wrap(self.yaw0 + self.dyaw * f))


class Hold(Plan):
    """What the commander holds when no plan runs."""

    kind = "hold"

    def __init__(self, pos, yaw):
        self.pos, self.yaw = np.array(pos, float), yaw
        self.duration = math.inf

    def at(self, t: float) -> Setpoint:
        return Setpoint(self.pos.copy(), np.zeros(3), self.yaw)


class Trajectory(Plan):
    """poly4d pieces flown from t0, scaled in time, maybe reversed, shifted and rotated."""

    kind = "trajectory"

    def __init__(self, pieces, t0, timescale, reversed_, shift, yaw_offset, origin):
        self.pieces = pieces  # [(duration, 4×8 coefficients)]
        self.t0, self.scale = t0, timescale if timescale > 0 else 1.0
        self.reversed, self.shift, self.yaw_offset = reversed_, shift, yaw_offset
        self.origin = origin  # the trajectory's own start, rotated about it for relative yaw
        self.length = sum(d for d, _ in pieces)
        self.duration = self.length * self.scale

    @staticmethod
    def evaluate(pieces, tau: float) -> tuple[np.ndarray, np.ndarray, float]:
        """Position, velocity (per unit of trajectory time) and yaw at trajectory time tau."""
        for k, (duration, c) in enumerate(pieces):
            # the last piece also takes a tau rounded just past the trajectory's end
            if tau <= duration or k == len(pieces) - 1:
                t = min(max(tau, 0.0), duration)
                powers = t ** np.arange(8)
                dpowers = np.concatenate([[0.0], np.arange(1, 8) * t ** np.arange(7)])
                values, rates = c @ powers, c @ dpowers
                return values[:3], rates[:3], float(values[3])
            tau -= duration
        return np.zeros(3), np.zeros(3), 0.0

    def at(self, t: float) -> Setpoint:
        tau = min(max(0.0, (t - self.t0) / self.scale), self.length)
        if self.reversed:
            tau = self.length - tau
        pos, rate, yaw = self.evaluate(self.pieces, tau)
        vel = rate / self.scale * (-1 if self.reversed else 1)
        c, s = math.cos(self.yaw_offset), math.sin(self.yaw_offset)
        rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
        pos = self.origin + rot @ (pos - self.origin) + self.shift
        return Setpoint(pos, rot @ vel, wrap(yaw + self.yaw_offset))


class TrajectoryStore:
    """The trajectory memory (bytes, written by the memory port) and the definitions."""

    def __init__(self):
        self.memory = bytearray(TRAJECTORY_MEMORY_SIZE)
        self.definitions: dict[int, tuple[int, int, int]] = {}  # id → (type, offset, pieces)

    def define(self, ident: int, location: int, kind: int, offset: int, n_pieces: int) -> int:
        if ident >= NUM_TRAJECTORY_DEFINITIONS or location != 1 or kind != 0:
            return EINVAL  # only uploaded, uncompressed poly4d trajectories are simulated
        self.definitions[ident] = (kind, offset, n_pieces)
        return 0

    def pieces(self, ident: int):
        kind, offset, n = self.definitions[ident]
        if offset + n * POLY4D_SIZE > len(self.memory) or n == 0:
            raise KeyError(ident)
        out = []
        for k in range(n):
            floats = struct.unpack_from("<33f", self.memory, offset + k * POLY4D_SIZE)
            out.append((floats[32], np.array(floats[:32], float).reshape(4, 8)))
        return out

    def start(self, ident, t0, timescale, reversed_, rel_pos, rel_yaw, pos, yaw) -> Trajectory:
        pieces = self.pieces(ident)
        start, _, start_yaw = Trajectory.evaluate(pieces, 0.0)
        if reversed_:
            start, _, start_yaw = Trajectory.evaluate(pieces, sum(d for d, _ in pieces))
        yaw_offset = wrap(yaw - start_yaw) if rel_yaw else 0.0
        shift = (np.asarray(pos, float) - start) if rel_pos else np.zeros(3)
        return Trajectory(pieces, t0, timescale, reversed_, shift, yaw_offset, start)


def in_group(group: int, mask: int) -> bool:
    return group == 0 or (group & mask) != 0
