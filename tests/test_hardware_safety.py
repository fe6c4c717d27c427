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


# Payloads of the previous (dataclass, hand-validated) gateway codec, byte for byte.
OLD_HW_PAYLOADS = [
    (hm.cmd_key("r1", 1), hm.DroneCommand(1, "fly", [0.1, 0.2], 0.1, src="robot/1", seq=3),
     "89a474797065a3636d64a17601a3737263a7726f626f742f31a373657103a174cb0000000000000000a5726f"
     "626f7401a46d6f6465a3666c79a876656c6f6369747992cb3fb999999999999acb3fc999999999999aa86475"
     "726174696f6ecb3fb999999999999a"),
    (hm.state_key("r1", 0), hm.DroneState(0, "flying", [1.0, 2.0, 0.5], 3.9, 7, src="gateway/0",
                                          seq=4, t=2.5),
     "8ca474797065a57374617465a17601a3737263a9676174657761792f30a373657104a174cb40040000000000"
     "00a5726f626f7400a6666c69676874a6666c79696e67a8706f736974696f6e93cb3ff0000000000000cb4000"
     "000000000000cb3fe0000000000000a476626174cb400f333333333333a8636d645f646f6e6507a873657470"
     "6f696e7493cb0000000000000000cb0000000000000000cb0000000000000000a6726561736f6ea0"),
    (hm.gateway_key("r1", 2),
     hm.GatewayStatus(2, [{"robot": 1, "uri": "radio://0/80/2M", "flight": "idle", "reason": ""}],
                      src="gateway/2", seq=5),
     "87a474797065a767617465776179a17601a3737263a9676174657761792f32a373657105a174cb0000000000"
     "000000a5726164696f02a664726f6e65739184a5726f626f7401a3757269af726164696f3a2f2f302f38302f"
     "324da6666c69676874a469646c65a6726561736f6ea0"),
    (hm.targets_key("r1"), hm.TargetFeed([[0.5, 1.0]], src="mocap", seq=6),
     "86a474797065a774617267657473a17601a3737263a56d6f636170a373657106a174cb0000000000000000a9"
     "706f736974696f6e739192cb3fe0000000000000cb3ff0000000000000"),
    (hm.estop_key("r1"), hm.Estop("test", src="operator", seq=7),
     "86a474797065a56573746f70a17601a3737263a86f70657261746f72a373657107a174cb0000000000000000"
     "a6726561736f6ea474657374"),
]


@pytest.mark.parametrize("key,msg,old_hex", OLD_HW_PAYLOADS, ids=[m.KIND for _, m, _ in OLD_HW_PAYLOADS])
def test_old_gateway_payloads_decode_and_new_ones_are_the_same_map(key, msg, old_hex):
    old = bytes.fromhex(old_hex)
    assert hm.decode(key, old) == msg
    new = msgpack.unpackb(hm.encode(msg), strict_map_key=False)
    assert new.pop("inc") == 0  # the envelope's incarnation came later, 0 when unknown
    assert new == msgpack.unpackb(old, strict_map_key=False)


def test_gateway_rejections_name_the_transport_reason():
    key = hm.cmd_key("r1", 1)
    cases = [
        (_cmd(velocity=[float("nan"), 0.0]), "non_finite"),
        (_cmd(velocity=[float("-inf"), 0.0]), "non_finite"),
        (_cmd(duration=float("inf")), "non_finite"),
        (_cmd(velocity=[100.0, 0.0]), "out_of_range"),
        (_cmd(velocity=[0.1, 0.2, 0.3]), "bad_type"),
        (_cmd(robot=True), "bad_type"),
        (_cmd(mode="flip"), "out_of_range"),
        (_cmd(robot=2), "spoofed_sender"),
        (_cmd(src="robot/2"), "spoofed_sender"),
        (_cmd(v=2), "version"),
        (_cmd(extra=1), "unknown_field"),
        (msgpack.packb({k: v for k, v in msgpack.unpackb(_cmd()).items() if k != "duration"}),
         "missing_field"),
        (_cmd(type="state"), "kind_mismatch"),
        (b"\xc1garbage", "undecodable"),
        (b"\x00" * (1 << 17), "oversize"),
    ]
    for payload, reason in cases:
        with pytest.raises(hm.Invalid) as info:
            hm.decode(key, payload)
        assert str(info.value).split(":")[0] == reason, info.value
