"""Flight safety rules, pure (no I/O, clocks injected), so each is tested on its own.

The firmware has no geofence and its high-level commander no watchdog; the commander
watchdog (level at 0.5 s, motors off at 2 s) only protects against a silent *gateway*. What
protects against a silent *agent*, a command out of the arena, a too-fast command or a flat
battery lives here and is applied by the gateway to every setpoint it sends.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

OK, HOVER, LAND = "ok", "hover", "land"


@dataclass(frozen=True)
class Geofence:
    """The scenario's box shrunk by `margin`, and a ceiling."""

    x: tuple[float, float]
    y: tuple[float, float]
    z_max: float = 2.0

    @classmethod
    def from_bounds(cls, bounds, margin: float, z_max: float = 2.0) -> "Geofence":
        (x0, x1), (y0, y1) = bounds
        if x1 - x0 <= 2 * margin or y1 - y0 <= 2 * margin:
            raise ValueError(f"geofence margin {margin} m leaves no room in {bounds}")
        return cls((x0 + margin, x1 - margin), (y0 + margin, y1 - margin), z_max)

    def clamp_xy(self, p) -> tuple[np.ndarray, bool]:
        q = np.array([min(max(p[0], self.x[0]), self.x[1]), min(max(p[1], self.y[0]), self.y[1])])
        return q, bool(q[0] != p[0] or q[1] != p[1])

    def contains_xy(self, p, slack: float = 0.0) -> bool:
        return (self.x[0] - slack <= p[0] <= self.x[1] + slack
                and self.y[0] - slack <= p[1] <= self.y[1] + slack)


def clamp_velocity(u, u_max: float, max_speed: float | None) -> tuple[np.ndarray, bool]:
    """Each component into [−u_max, u_max] (the scenario's box, as the simulator), then the
    norm under `max_speed` (a hard cap for real flight). NaN becomes 0."""
    raw = np.nan_to_num(np.asarray(u, float)[:2], nan=0.0, posinf=0.0, neginf=0.0)
    v = np.clip(raw, -u_max, u_max)
    if max_speed is not None:
        n = float(np.hypot(v[0], v[1]))
        if n > max_speed:
            v = v * (max_speed / n)
    return v, bool(np.any(v != np.asarray(u, float)[:2]))


@dataclass
class Watchdog:
    """Silence of the agent driving a drone: hover after `hover_s`, land after `land_s`."""

    hover_s: float = 0.5
    land_s: float = 3.0
    last: float = -math.inf

    def feed(self, now: float) -> None:
        self.last = now

    def verdict(self, now: float) -> str:
        age = now - self.last
        if age >= self.land_s:
            return LAND
        if age >= self.hover_s:
            return HOVER
        return OK


@dataclass
class BatteryMonitor:
    """Low battery: `land_v` held for `hold_s` (a motor-load sag is brief) → land;
    below `takeoff_v` → refuse take-off."""

    land_v: float = 3.2
    takeoff_v: float = 3.7
    hold_s: float = 0.5
    vbat: float = math.nan
    _low_since: float | None = None

    def update(self, now: float, vbat: float) -> None:
        self.vbat = float(vbat)
        if self.vbat < self.land_v:
            if self._low_since is None:
                self._low_since = now
        else:
            self._low_since = None

    def low(self, now: float) -> bool:
        return self._low_since is not None and now - self._low_since >= self.hold_s

    def can_take_off(self) -> tuple[bool, str]:
        if math.isnan(self.vbat):
            return False, "no battery reading yet"
        if self.vbat < self.takeoff_v:
            return False, f"battery {self.vbat:.2f} V < {self.takeoff_v:.2f} V"
        return True, ""


class Reference:
    """The setpoint a drone is sent: a ramp at the commanded velocity for the command's
    period, then a hold, always inside the fence. Each command starts from where the last
    one's ramp stands, so the reference integrates the commands exactly as the simulator's
    x⁺ = x + dt·u, and the drone's lag never accumulates into it."""

    def __init__(self, fence: Geofence, start_xy):
        self.fence = fence
        self._a, _ = fence.clamp_xy(np.asarray(start_xy, float))
        self._b = self._a.copy()
        self._t0 = 0.0
        self._t1 = 0.0
        self.clamped = 0  # commands the fence cut short

    def command(self, now: float, velocity, duration: float) -> None:
        start = self.at(now)
        goal, cut = self.fence.clamp_xy(start + np.asarray(velocity, float) * duration)
        self.clamped += int(cut)
        self._a, self._b, self._t0, self._t1 = start, goal, now, now + max(0.0, duration)

    def hold(self, now: float) -> None:
        p = self.at(now)
        self._a, self._b, self._t0, self._t1 = p, p.copy(), now, now

    def at(self, now: float) -> np.ndarray:
        if now >= self._t1 or self._t1 <= self._t0:
            return self._b.copy()
        s = max(0.0, (now - self._t0) / (self._t1 - self._t0))
        return self._a + (self._b - self._a) * s

    @property
    def end_time(self) -> float:
        return self._t1

    @property
    def goal(self) -> np.ndarray:
        return self._b.copy()
