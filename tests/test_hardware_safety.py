"""Flight safety rules and the gateway channel's codec, without any link or radio."""

from __future__ import annotations

import math

import msgpack
import numpy as np
import pytest

from hardware import messages as hm
from hardware.safety import (HOVER, LAND, OK, BatteryMonitor, Geofence, Reference, Watchdog,
                             clamp_velocity)

FENCE = Geofence.from_bounds(((-2.0, 2.0), (-1.0, 1.0)), 0.1)


def test_geofence_shrinks_by_margin_and_clamps():
    assert FENCE.x == (-1.9, 1.9) and FENCE.y == (-0.9, 0.9)
    q, cut = FENCE.clamp_xy([5.0, -3.0])
    assert cut and q.tolist() == [1.9, -0.9]
    q, cut = FENCE.clamp_xy([0.3, 0.2])
    assert not cut and q.tolist() == [0.3, 0.2]
    with pytest.raises(ValueError):
        Geofence.from_bounds(((0, 0.1), (0, 1)), 0.1)


def test_velocity_clamped_per_component_then_norm():
    v, cut = clamp_velocity([3.0, -0.2], u_max=1.0, max_speed=None)
    assert cut and v.tolist() == [1.0, -0.2]
    v, cut = clamp_velocity([1.0, 1.0], u_max=1.0, max_speed=1.0)
    assert cut and math.isclose(float(np.hypot(*v)), 1.0)
    v, cut = clamp_velocity([float("nan"), 0.5], u_max=1.0, max_speed=1.5)
    assert v.tolist() == [0.0, 0.5]


def test_watchdog_hover_then_land():
    w = Watchdog(0.5, 3.0)
    w.feed(10.0)
    assert w.verdict(10.49) == OK
    assert w.verdict(10.5) == HOVER
    assert w.verdict(12.99) == HOVER
    assert w.verdict(13.0) == LAND
    assert Watchdog().verdict(0.0) == LAND  # never heard: nobody is driving it


def test_battery_low_needs_to_last_and_blocks_takeoff():
    b = BatteryMonitor(land_v=3.2, takeoff_v=3.7, hold_s=0.5)
    assert not b.can_take_off()[0]  # no reading yet
    b.update(0.0, 4.0)
    assert b.can_take_off()[0]
    b.update(1.0, 3.1)  # a sag
    b.update(1.2, 3.5)
    assert not b.low(2.0)
    b.update(3.0, 3.1)
    assert not b.low(3.4) and b.low(3.5)
    assert not b.can_take_off()[0]


def test_reference_integrates_commands_and_stays_in_fence():
    r = Reference(FENCE, [0.0, 0.0])
    r.command(0.0, [1.0, 0.5], 0.1)
    assert np.allclose(r.at(0.05), [0.05, 0.025])
    assert np.allclose(r.at(0.2), [0.1, 0.05])
    r.command(0.2, [1.0, 0.0], 0.1)  # anchored at the last goal, not at the drone
    assert np.allclose(r.goal, [0.2, 0.05])
    r.command(0.3, [1.0, 1.0], 5.0)  # far outside
    assert r.clamped == 1 and FENCE.contains_xy(r.goal)
    r.hold(0.31)
    assert np.allclose(r.at(1.0), r.at(0.31))


def _cmd(**kw):
    d = {"type": "cmd", "v": 1, "src": "robot/1", "seq": 5, "t": 0.0, "robot": 1,
         "mode": "fly", "velocity": [0.1, 0.2], "duration": 0.1}
    d.update(kw)
    return msgpack.packb(d)


def test_codec_round_trip_and_rejections():
    key = hm.cmd_key("r1", 1)
    msg = hm.DroneCommand(1, "fly", [0.1, 0.2], 0.1, src="robot/1", seq=3)
    assert hm.decode(key, hm.encode(msg)) == msg
    st = hm.DroneState(0, "flying", [1.0, 2.0, 0.5], 3.9, 7, src="gateway/0")
    assert hm.decode(hm.state_key("r1", 0), hm.encode(st)) == st
    bad = [
        _cmd(velocity=[float("nan"), 0.0]),  # not finite
        _cmd(velocity=[100.0, 0.0]),  # beyond the wire limit
        _cmd(mode="flip"),
        _cmd(robot=2),  # robot differs from the key
        _cmd(src="robot/2"),  # spoofed
        _cmd(v=2),
        _cmd(extra=1),
        _cmd(duration=-1.0),
        b"\xc1garbage",
    ]
    for payload in bad:
        with pytest.raises(hm.Invalid):
            hm.decode(key, payload)
    with pytest.raises(hm.Invalid):
        hm.decode("rtt/r1/robot/1/meas", _cmd())
    assert hm.parse_key("rtt/x/hw/estop") == ("x", "estop", None)
    assert hm.parse_key(hm.gateway_key("x", 3)) == ("x", "gateway", 3)
