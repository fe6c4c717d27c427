"""The simulated Crazyflie's commanders, driven with the packets cflib's commander and
high-level commander send (through cflib's own UDP link driver): frames, yaw, velocity
take-off, linear go_to, group masks."""

from __future__ import annotations

import math
import struct

import time

import numpy as np
import pytest
from cfsim_util import link, position, send  # noqa: F401 (link: a fixture)

from hardware.testing import wait_until


def hl(lk, fmt, *values):
    send(lk, 8, 0, struct.pack(fmt, *values))


def stream(d, lk, make, seconds: float, period: float = 0.05) -> tuple[float, float]:
    """A setpoint stream (paced by time, as a client's is) of `seconds`; returns the
    drone's (first, last) arrival times."""
    n0 = len(d.setpoint_times)
    for k in range(int(seconds / period)):
        make()
        assert wait_until(lambda: len(d.setpoint_times) > n0 + k, 1)
        time.sleep(period)
    return d.setpoint_times[n0], d.setpoint_times[-1]


def yaw_rate(d, t0: float, t1: float) -> float:
    """The drone's mean yaw rate over [t0, t1] from its path, deg/s."""
    pts = np.array([p for p in d.path if t0 <= p[0] <= t1])
    yaw = np.unwrap(pts[:, 4])
    return math.degrees((yaw[-1] - yaw[0]) / (pts[-1, 0] - pts[0, 0]))


def test_group_mask_selects_which_drones_obey(link):  # noqa: F811
    d, lk = link
    hl(lk, "<BB", 0, 2)  # set group mask: this drone is in group 2
    hl(lk, "<BBff?f", 7, 1, 0.5, 0.0, False, 1.0)  # take-off for group 1: not this drone
    hl(lk, "<BBff?f", 7, 2, 0.5, 0.0, False, 1.0)  # for group 2: this one
    assert wait_until(lambda: d.first_event("takeoff") is not None, 2)
    assert [k for _, k, _ in d.events].count("takeoff") == 1
    assert d.params.get("hlCommander.groupmask") == 2


def test_takeoff_with_velocity_takes_height_over_speed(link):  # noqa: F811
    d, lk = link
    hl(lk, "<BBf?f?f", 9, 0, 0.6, False, 0.0, True, 0.3)  # 0.6 m at 0.3 m/s: 2 s
    assert wait_until(lambda: d.first_event("takeoff") is not None, 2)
    detail = next(x for _, k, x in d.events if k == "takeoff")
    assert detail == "in 2.00s"
    assert wait_until(lambda: abs(d.p[2] - 0.6) < 0.01, 4)


def test_linear_go_to_flies_at_constant_speed(link):  # noqa: F811
    d, lk = link
    hl(lk, "<BBff?f", 7, 0, 0.5, 0.0, False, 0.5)
    assert wait_until(lambda: abs(d.p[2] - 0.5) < 0.01, 3)
    t0 = d.path[-1][0]
    hl(lk, "<BBBBfffff", 12, 0, 0, 1, 1.0, 0.0, 0.5, 0.0, 1.0)  # linear, 1 m in 1 s
    assert wait_until(lambda: abs(d.p[0] - 1.0) < 0.01, 3)
    pts = np.array([p for p in d.path if t0 + 0.3 < p[0] < t0 + 0.8])
    speed = np.diff(pts[:, 1]) / np.diff(pts[:, 0])
    assert speed.mean() == pytest.approx(1.0, abs=0.1) and speed.std() < 0.1


def test_world_velocity_ignores_yaw_and_hover_velocity_turns_with_it(link):  # noqa: F811
    d, lk = link
    position(lk, 0, 0, 0.5, 90.0)  # position setpoint with yaw 90°: faces +y
    assert wait_until(lambda: abs(d.yaw - math.pi / 2) < 0.01 and d.p[2] > 0.49, 3)
    p0 = d.p.copy()
    stream(d, lk, lambda: send(lk, 7, 0, struct.pack("<Bffff", 8, 0.5, 0, 0, 0)), 0.5)
    dp = d.p - p0
    assert dp[0] > 0.15 and abs(dp[1]) < 0.02  # world frame: +x whatever the heading
    p0 = d.p.copy()
    stream(d, lk, lambda: send(lk, 7, 0, struct.pack("<Bffff", 10, 0.5, 0, 0, 0.5)), 0.5)
    dp = d.p - p0
    assert dp[1] > 0.15 and abs(dp[0]) < 0.05  # body frame: forward is +y at yaw 90°


def test_yaw_rate_signs_legacy_and_current(link):  # noqa: F811
    d, lk = link
    position(lk, 0, 0, 0.5, 0.0)
    assert wait_until(lambda: d.p[2] > 0.49, 3)
    t = stream(d, lk, lambda: send(lk, 7, 0, struct.pack("<Bffff", 10, 0, 0, 90.0, 0.5)), 0.5)
    assert yaw_rate(d, *t) == pytest.approx(90, abs=5)  # +90°/s turns left (CCW)
    t = stream(d, lk, lambda: send(lk, 7, 0, struct.pack("<Bffff", 5, 0, 0, 90.0, 0.5)), 0.5)
    assert yaw_rate(d, *t) == pytest.approx(-90, abs=5)  # the legacy type: the other way
