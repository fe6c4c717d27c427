"""Codec, keys, gate and fault parsing: no network. (About 800 lines: one table of cases per
rejection reason and one strategy per message kind, read side by side with transport/.)"""

from __future__ import annotations

import logging
import math
import queue

import msgpack
import msgspec
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from transport import codec, freshness, keys
from transport.codec import Decoder, Limits, Rejected, decode, encode
from transport.config import SessionSettings, load_settings, loopback_settings, mesh_settings
from transport.gate import HOLD, IN, OUT, PASS, LinkGate, parse_duration, parse_fault
from transport.messages import (
    COMMANDS,
    EVENT_KINDS,
    FAULT_ACTIONS,
    MESSAGE_TYPES,
    OPTIONAL_FIELDS,
    Control,
    EventInfo,
    FaultOrder,
    GroupEstimate,
    Health,
    Measurement,
    Plan,
    Rejoin,
    Report,
    RobotStatus,
    TargetTruth,
    Tick,
    ZoneInfo,
)

RUN = "codec-test"

# ---------------------------------------------------------------- strategies

coord = st.floats(-1e4, 1e4, allow_nan=False, allow_infinity=False)
speed = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False)
vec2 = st.lists(coord, min_size=2, max_size=2)
robot_id = st.integers(0, 255)
step = st.integers(0, 2**40)
seq = st.integers(0, 2**62)
time_s = st.floats(0, 1e9, allow_nan=False, allow_infinity=False)
mode = st.sampled_from(["nominal", "sensing_attacked", "jammed", "escaping", "local"])
ids = st.lists(robot_id, max_size=8, unique=True)


@st.composite
def cov3(draw):
    a = draw(st.floats(1e-3, 1e3))
    c = draw(st.floats(1e-3, 1e3))
    r = draw(st.floats(-0.99, 0.99))
    return [a, r * math.sqrt(a * c), c]


zone = st.builds(
    ZoneInfo,
    kind=st.sampled_from(["sensing", "comm"]),
    index=st.integers(0, 255),
    mean=vec2,
    cov=st.lists(st.floats(1e-4, 1e3), min_size=2, max_size=2),
    param=st.floats(0, 1e3),
)
zones = st.lists(zone, max_size=3)


@st.composite
def estimate_arrays(draw):
    n = draw(st.integers(0, 6))
    return draw(st.lists(vec2, min_size=n, max_size=n)), draw(st.lists(cov3(), min_size=n, max_size=n))


def header(src: str):
    return {"src": st.just(src), "seq": seq, "t": time_s}


@st.composite
def any_message(draw):
    kind = draw(st.sampled_from(sorted(MESSAGE_TYPES)))
    r = draw(robot_id)
    h = {k: draw(v) for k, v in header("world" if kind in ("tick", "truth", "status", "control", "fault") else f"robot/{r}").items()}
    if kind == "tick":
        members = draw(ids)  # distinct ids, cut into radio groups of any sizes
        cuts = sorted(draw(st.sets(st.integers(1, max(1, len(members) - 1)), max_size=3)))
        groups = [members[a:b] for a, b in zip([0, *cuts], [*cuts, len(members)]) if members[a:b]]
        return keys.world_tick(RUN), Tick(draw(step), groups, **h)
    if kind == "truth":
        return keys.world_truth(RUN), TargetTruth(draw(step), draw(st.lists(vec2, max_size=8)), **h)
    if kind == "status":
        msg = RobotStatus(r, draw(step), draw(st.booleans()), draw(st.booleans()), draw(st.booleans()),
                          draw(zones), **h)
        return keys.world_status(RUN, r), msg
    if kind == "control":
        return keys.world_control(RUN), Control(draw(st.sampled_from(COMMANDS)),
                                                draw(st.text(max_size=20)), **h)
    if kind == "fault":
        return keys.world_fault(RUN), FaultOrder(draw(step), draw(st.sampled_from(FAULT_ACTIONS)),
                                                 r, **h)
    if kind == "meas":
        ok = draw(st.booleans())
        reading = st.tuples(st.integers(0, 1023), st.floats(0, 4e4), st.floats(-math.pi, math.pi))
        readings = draw(st.lists(reading, max_size=6)) if ok else []
        return keys.robot_meas(RUN, r), Measurement(r, draw(step), draw(vec2), ok, readings,
                                                    draw(zones), draw(step),
                                                    draw(st.integers(-1, 10**6)),
                                                    draw(st.booleans()), draw(step),
                                                    draw(st.integers(-1, 10**6)), **h)
    if kind == "health":
        msg = Health(r, draw(step), draw(mode), draw(st.integers(0, 10**6)), draw(ids), draw(step), **h)
        return keys.robot_health(RUN, r), msg
    if kind == "rejoin":
        means, covs = draw(estimate_arrays())
        return keys.robot_rejoin(RUN, r), Rejoin(r, draw(step), means, covs, draw(zones), draw(step), **h)
    if kind == "plan":
        members = draw(ids)
        commands = {m: draw(st.lists(speed, min_size=2, max_size=2)) for m in members if draw(st.booleans())}
        handed = {m: draw(st.lists(st.integers(0, 1023), max_size=3)) for m in members
                  if draw(st.booleans())}
        msg = Plan(draw(step), draw(step), members, commands, draw(st.floats(0, 1e6)), draw(st.booleans()),
                   handed, **h)
        return keys.group_plan(RUN, r), msg
    if kind == "report":
        means, covs = draw(estimate_arrays())
        event = st.builds(EventInfo, st.sampled_from(EVENT_KINDS), robot_id, step,
                          st.sampled_from(["", "sensing0", "comm1"]), st.integers(-1, 10**6))
        msg = Report(r, draw(step), draw(mode), draw(st.integers(-1, 255)), draw(step), draw(ids),
                     means, covs, draw(st.floats(0, 1e6)), draw(st.integers(0, 10**6)),
                     draw(vec2), draw(st.lists(speed, min_size=2, max_size=2)),
                     draw(st.lists(event, max_size=4)), draw(st.integers(0, 10**6)), **h)
        return keys.report(RUN, r), msg
    assert kind == "estimate", kind  # a new kind must get its own branch above
    means, covs = draw(estimate_arrays())
    tag = st.tuples(st.integers(-1, 255), st.integers(0, 10**6)).map(list)
    msg = GroupEstimate(draw(step), draw(step), draw(ids), means, covs, draw(zones), draw(tag),
                        draw(st.lists(tag, max_size=3)), draw(st.integers(-1, 10**6)), **h)
    return keys.group_estimate(RUN, r), msg


def normalise(msg):
    d = codec.to_dict(msg)
    if "readings" in d:
        d["readings"] = [list(x) for x in d["readings"]]
    return d


@settings(max_examples=300, deadline=None)
@given(any_message())
def test_round_trip_every_message(item):
    key, msg = item
    got = decode(key, encode(msg))
    assert type(got) is type(msg)
    assert normalise(got) == normalise(msg)


def test_every_kind_is_covered_by_the_strategy():
    # The round trip above draws from all kinds; make sure the schema table has no orphan.
    assert set(MESSAGE_TYPES) == set(keys.ALL_KINDS)


def test_numpy_fields_encode_as_lists():
    means = np.array([[1.0, 2.0], [3.0, 4.0]])
    covs = np.array([[0.2, 0.0, 0.2], [0.3, 0.1, 0.3]])
    msg = GroupEstimate(np.int64(2), 7, [0, 1], means, covs, [], src="robot/0", seq=1, t=0.7)
    got = decode(keys.group_estimate(RUN, 0), encode(msg))
    assert got.means == means.tolist() and got.covs == covs.tolist() and got.term == 2


def test_zoneinfo_round_trips_tracking_zones():
    from tracking.zones import CommZone, SensingZone

    for z in (SensingZone((0.1, 0.0), (0.3, 0.3), 0.2), CommZone((1.0, 0.2), (0.2, 0.2), 0.5)):
        assert ZoneInfo.from_zone(z, 0).to_zone() == z


# ---------------------------------------------------------------- rejections

def health(robot=0, **kw):
    """The smallest robot message: the header cases use it."""
    base = dict(src=f"robot/{robot}", seq=1, t=0.1)
    base.update(kw)
    return Health(robot, 1, "nominal", 0, [robot], 0, **base)


def raw(msg, **changes):
    d = codec.to_dict(msg)
    d.update(changes)
    return msgpack.packb(d)


HEALTH_KEY = keys.robot_health(RUN, 0)
MEAS_KEY = keys.robot_meas(RUN, 0)
MEAS = Measurement(0, 1, [0.0, 0.0], True, [(0, 1.0, 0.0)],
                   [ZoneInfo("sensing", 0, [0.0, 0.0], [0.1, 0.1], 0.2)], src="robot/0", seq=1)
ZONE = codec.to_dict(MEAS)["zones"][0]
PLAN_KEY = keys.group_plan(RUN, 0)
EST_KEY = keys.group_estimate(RUN, 0)


def plan(**kw):
    return Plan(1, 1, [0, 1], {0: [0.1, 0.1]}, 1.0, True, src="robot/0", seq=1, **kw)


def estimate(means, covs):
    return GroupEstimate(1, 1, [0], means, covs, [], src="robot/0", seq=1)


CASES = [
    ("undecodable", HEALTH_KEY, b"\xc1\x00garbage", codec.UNDECODABLE),
    ("empty", HEALTH_KEY, b"", codec.UNDECODABLE),
    ("not a map", HEALTH_KEY, msgpack.packb([1, 2, 3]), codec.UNDECODABLE),
    ("truncated", HEALTH_KEY, encode(health())[:-3], codec.UNDECODABLE),
    ("foreign key", "rtt/other-run/robot/0/health", encode(health()), codec.BAD_KEY),
    ("not our key", "elsewhere/robot/0/health", encode(health()), codec.BAD_KEY),
    ("wrong kind", keys.robot_meas(RUN, 0), encode(health()), codec.KIND_MISMATCH),
    ("version 2", HEALTH_KEY, raw(health(), v=2), codec.VERSION),
    ("version missing", HEALTH_KEY, msgpack.packb({k: v for k, v in codec.to_dict(health()).items() if k != "v"}),
     codec.MISSING_FIELD),
    ("missing field", HEALTH_KEY, msgpack.packb({k: v for k, v in codec.to_dict(health()).items() if k != "mode"}),
     codec.MISSING_FIELD),
    ("unknown field", HEALTH_KEY, raw(health(), extra=1), codec.UNKNOWN_FIELD),
    ("wrong type", HEALTH_KEY, raw(health(), step="one"), codec.BAD_TYPE),
    ("bool as int", HEALTH_KEY, raw(health(), step=True), codec.BAD_TYPE),
    ("NaN", MEAS_KEY, raw(MEAS, position=[float("nan"), 0.0]), codec.NON_FINITE),
    ("inf", PLAN_KEY, raw(plan(), commands={0: [0.0, float("inf")]}), codec.NON_FINITE),
    ("NaN time", HEALTH_KEY, raw(health(), t=float("nan")), codec.NON_FINITE),
    ("far away", MEAS_KEY, raw(MEAS, position=[2e4, 0.0]), codec.OUT_OF_RANGE),
    ("bad mode", HEALTH_KEY, raw(health(), mode="flying"), codec.OUT_OF_RANGE),
    ("negative step", HEALTH_KEY, raw(health(), step=-1), codec.OUT_OF_RANGE),
    ("robot id too big", keys.robot_health(RUN, 300), encode(health(300)), codec.OUT_OF_RANGE),
    ("negative range", keys.robot_meas(RUN, 0),
     encode(Measurement(0, 1, [0.0, 0.0], True, [(0, -1.0, 0.0)], src="robot/0", seq=1)), codec.OUT_OF_RANGE),
    ("bearing beyond pi", keys.robot_meas(RUN, 0),
     encode(Measurement(0, 1, [0.0, 0.0], True, [(0, 1.0, 3.2)], src="robot/0", seq=1)), codec.OUT_OF_RANGE),
    ("readings while attacked", keys.robot_meas(RUN, 0),
     encode(Measurement(0, 1, [0.0, 0.0], False, [(0, 1.0, 0.0)], src="robot/0", seq=1)), codec.OUT_OF_RANGE),
    ("command for non-member", PLAN_KEY, encode(Plan(1, 1, [0], {5: [0.0, 0.0]}, 1.0, True, src="robot/0", seq=1)),
     codec.OUT_OF_RANGE),
    ("duplicate members", PLAN_KEY, encode(Plan(1, 1, [0, 0], {}, 1.0, True, src="robot/0", seq=1)),
     codec.OUT_OF_RANGE),
    ("targets handed to a non-member", PLAN_KEY,
     encode(Plan(1, 1, [0], {0: [0.0, 0.0]}, 1.0, True, {3: [1]}, src="robot/0", seq=1)),
     codec.OUT_OF_RANGE),
    ("cov not PD", EST_KEY, encode(estimate([[0.0, 0.0]], [[1.0, 2.0, 1.0]])), codec.BAD_COVARIANCE),
    ("cov negative", EST_KEY, encode(estimate([[0.0, 0.0]], [[-1.0, 0.0, 1.0]])), codec.BAD_COVARIANCE),
    ("cov wrong shape", EST_KEY, encode(estimate([[0.0, 0.0]], [[1.0, 1.0]])), codec.BAD_TYPE),
    ("means/covs mismatch", EST_KEY, encode(estimate([[0.0, 0.0]] * 2, [[1.0, 0.0, 1.0]])), codec.BAD_TYPE),
    ("zone cov zero", keys.world_status(RUN, 0),
     encode(RobotStatus(0, 1, True, False, True, [ZoneInfo("sensing", 0, [0.0, 0.0], [0.0, 0.3], 0.2)],
                        src="world", seq=1)), codec.BAD_COVARIANCE),
    ("too many targets", keys.world_truth(RUN),
     encode(TargetTruth(1, [[0.0, 0.0]] * 1025, src="world", seq=1)), codec.OVERSIZE),
    ("too many members", PLAN_KEY, encode(Plan(1, 1, list(range(257)), {}, 1.0, True, src="robot/0", seq=1)),
     codec.OVERSIZE),
    ("too many readings", keys.robot_meas(RUN, 0),
     encode(Measurement(0, 1, [0.0, 0.0], True, [(0, 1.0, 0.0)] * 1025, src="robot/0", seq=1)), codec.OVERSIZE),
    ("huge payload", HEALTH_KEY, b"\x00" * (2 << 20), codec.OVERSIZE),
    ("long text", keys.world_control(RUN), encode(Control("stop", "x" * 300, src="world", seq=1)), codec.OVERSIZE),
    ("spoofed src", HEALTH_KEY, encode(health(src="robot/1")), codec.SPOOFED),
    ("world impersonated", keys.world_tick(RUN), encode(Tick(1, src="robot/0", seq=1)), codec.SPOOFED),
    ("robot field mismatch", keys.robot_health(RUN, 1), encode(health(0, src="robot/1")), codec.SPOOFED),
    ("status for another robot", keys.world_status(RUN, 1),
     encode(RobotStatus(0, 1, False, False, True, [], src="world", seq=1)), codec.SPOOFED),
]


def without(msg, name):
    return msgpack.packb({k: v for k, v in codec.to_dict(msg).items() if k != name})


REPORT = Report(0, 5, "nominal", 0, 1, [0], [[0.0, 0.0]], [[1.0, 0.0, 1.0]], 0.0, 0,
                events=[EventInfo("leader", 0, 1, "", 1)], src="robot/0", seq=1)
TICK = Tick(1, [[0, 1]], src="world", seq=1)

# The same reasons through the paths msgspec adds: the union's tag, defaults, nested maps,
# dict keys and values, __post_init__ checks.
MORE_CASES = [
    ("type missing", HEALTH_KEY, without(health(), "type"), codec.KIND_MISMATCH),
    ("type not a kind", HEALTH_KEY, raw(health(), type="flying"), codec.KIND_MISMATCH),
    ("version is a bool", HEALTH_KEY, raw(health(), v=True), codec.VERSION),
    ("version 2 with a v2 field first", HEALTH_KEY,
     msgpack.packb({"extra": 1, **codec.to_dict(health()), "v": 2}), codec.VERSION),
    ("defaulted field missing", MEAS_KEY, without(MEAS, "zones"), codec.MISSING_FIELD),
    ("header field missing", HEALTH_KEY, without(health(), "seq"), codec.MISSING_FIELD),
    ("zone field missing", MEAS_KEY,
     raw(MEAS, zones=[{k: v for k, v in ZONE.items() if k != "param"}]), codec.MISSING_FIELD),
    ("zone field unknown", MEAS_KEY, raw(MEAS, zones=[dict(ZONE, q=1)]), codec.UNKNOWN_FIELD),
    ("field name not a str", HEALTH_KEY, msgpack.packb({**codec.to_dict(health()), 5: 1}),
     codec.UNKNOWN_FIELD),
    ("vector too long", MEAS_KEY, raw(MEAS, position=[0.0, 0.0, 0.0]), codec.BAD_TYPE),
    ("vector too short", PLAN_KEY, raw(plan(), commands={0: [0.0]}), codec.BAD_TYPE),
    ("bool as float", MEAS_KEY, raw(MEAS, position=[True, 0.0]), codec.BAD_TYPE),
    ("reading of two", MEAS_KEY, raw(MEAS, readings=[[0, 1.0]]), codec.BAD_TYPE),
    ("zone not a map", MEAS_KEY, raw(MEAS, zones=[5]), codec.BAD_TYPE),
    ("command key not an int", PLAN_KEY, raw(plan(), commands={"0": [0.0, 0.0]}), codec.BAD_TYPE),
    ("NaN command value", PLAN_KEY, raw(plan(), commands={0: [math.nan, 0.0]}), codec.NON_FINITE),
    ("inf covariance", EST_KEY, raw(estimate([[0.0, 0.0]], [[1.0, 0.0, 1.0]]),
                                    covs=[[math.inf, 0.0, 1.0]]), codec.NON_FINITE),
    ("-inf time", HEALTH_KEY, raw(health(), t=-math.inf), codec.NON_FINITE),
    ("negative time", HEALTH_KEY, raw(health(), t=-1.0), codec.OUT_OF_RANGE),
    ("seq beyond int64", HEALTH_KEY, raw(health(), seq=2**64 - 1), codec.OUT_OF_RANGE),
    ("zone kind", MEAS_KEY, raw(MEAS, zones=[dict(ZONE, kind="lava")]), codec.OUT_OF_RANGE),
    ("zone index", MEAS_KEY, raw(MEAS, zones=[dict(ZONE, index=256)]), codec.OUT_OF_RANGE),
    ("target index", MEAS_KEY, raw(MEAS, readings=[[1024, 1.0, 0.0]]), codec.OUT_OF_RANGE),
    ("command for robot 300", PLAN_KEY, raw(plan(), commands={300: [0.0, 0.0]}), codec.OUT_OF_RANGE),
    ("a robot in two groups", keys.world_tick(RUN), raw(TICK, groups=[[0, 1], [1]]), codec.OUT_OF_RANGE),
    ("duplicate view", keys.robot_health(RUN, 0),
     encode(Health(0, 1, "nominal", 0, [0, 0], 0, src="robot/0", seq=1)), codec.OUT_OF_RANGE),
    ("tag coordinator", EST_KEY, raw(estimate([], []), tag=[300, 1]), codec.OUT_OF_RANGE),
    ("tag term", EST_KEY, raw(estimate([], []), includes=[[0, -1]]), codec.OUT_OF_RANGE),
    ("event zone name", keys.report(RUN, 0),
     raw(REPORT, events=[dict(kind="leader", robot=0, step=1, zone="x" * 40, value=1)]),
     codec.OUT_OF_RANGE),
    ("event kind", keys.report(RUN, 0),
     raw(REPORT, events=[dict(kind="boom", robot=0, step=1, zone="", value=1)]), codec.OUT_OF_RANGE),
    ("leader -2", keys.report(RUN, 0), raw(REPORT, leader=-2), codec.OUT_OF_RANGE),
    ("report cov not PD", keys.report(RUN, 0), raw(REPORT, covs=[[1.0, 2.0, 1.0]]),
     codec.BAD_COVARIANCE),
    ("too many zones", MEAS_KEY, raw(MEAS, zones=[ZONE] * 257), codec.OVERSIZE),
    ("too many commands", PLAN_KEY,
     raw(plan(), members=list(range(256)), commands={i: [0.0, 0.0] for i in range(257)}),
     codec.OVERSIZE),
    ("long src", HEALTH_KEY, raw(health(), src="x" * 300), codec.OVERSIZE),
    ("trailing bytes", HEALTH_KEY, encode(health()) + b"\x00", codec.UNDECODABLE),
    ("array header past the end", HEALTH_KEY, b"\xdd\xff\xff\xff\xff", codec.UNDECODABLE),
]


@pytest.mark.parametrize("name,key,payload,reason", CASES + MORE_CASES,
                         ids=[c[0] for c in CASES + MORE_CASES])
def test_each_rejection_is_typed_and_counted(name, key, payload, reason):
    dec = Decoder(run=RUN)
    with pytest.raises(Rejected) as info:
        dec.decode(key, payload)
    assert info.value.reason == reason, info.value
    assert dec.counter.counts == {reason: 1}


def test_all_reasons_are_exercised():
    # the history-dependent ones have tests of their own below; FOREIGN_WORLD is a mailbox's
    assert {c[3] for c in CASES} | {codec.REPLAY, codec.SEQ_GAP, codec.UNKNOWN_ROBOT,
                                    codec.FOREIGN_WORLD} == set(codec.REASONS)


# FOREIGN_WORLD is a robot's mailbox's reason, not the decoder's (tested above).
@pytest.mark.parametrize("reason", [r for r in codec.REASONS if r != codec.FOREIGN_WORLD])
def test_each_rejection_reason_is_reachable(reason):
    """One message per reason, decoded the way a Bus decodes: the reason comes out."""
    dec = Decoder(run=RUN, robots={0} if reason != codec.UNKNOWN_ROBOT else {1})
    if reason in (codec.REPLAY, codec.SEQ_GAP):
        dec.decode(HEALTH_KEY, encode(health(seq=3)))  # accepted once, then the same seq again
        name, key = reason, HEALTH_KEY  # or one far past it
        payload = encode(health(seq=3 if reason == codec.REPLAY else (1 << 63) - 1))
    elif reason == codec.UNKNOWN_ROBOT:
        name, key, payload = reason, HEALTH_KEY, encode(health(seq=3))
    else:
        name, key, payload, _ = next(c for c in CASES + MORE_CASES if c[3] == reason)
    with pytest.raises(Rejected) as info:
        dec.decode(key, payload)
    assert info.value.reason == reason, (name, info.value)
    assert dec.counter.counts == {reason: 1}


# Every float field, each way a float can fail to be a number. msgspec's `ge`/`le` reject NaN
# (and ±inf beyond the bound) in the version pinned here; the codec's own walk names them.
FLOAT_FIELDS = [
    ("position", MEAS_KEY, lambda x: raw(MEAS, position=[0.0, x])),
    ("t", HEALTH_KEY, lambda x: raw(health(), t=x)),
    ("range", MEAS_KEY, lambda x: raw(MEAS, readings=[[0, x, 0.0]])),
    ("bearing", MEAS_KEY, lambda x: raw(MEAS, readings=[[0, 1.0, x]])),
    ("zone mean", MEAS_KEY, lambda x: raw(MEAS, zones=[dict(ZONE, mean=[x, 0.0])])),
    ("zone cov", MEAS_KEY, lambda x: raw(MEAS, zones=[dict(ZONE, cov=[0.1, x])])),
    ("zone param", MEAS_KEY, lambda x: raw(MEAS, zones=[dict(ZONE, param=x)])),
    ("truth", keys.world_truth(RUN),
     lambda x: raw(TargetTruth(1, [[0.0, 0.0]], src="world", seq=1), positions=[[x, 0.0]])),
    ("means", EST_KEY, lambda x: raw(estimate([[0.0, 0.0]], [[1.0, 0.0, 1.0]]), means=[[0.0, x]])),
    ("P11", EST_KEY, lambda x: raw(estimate([[0.0, 0.0]], [[1.0, 0.0, 1.0]]), covs=[[x, 0.0, 1.0]])),
    ("P12", EST_KEY, lambda x: raw(estimate([[0.0, 0.0]], [[1.0, 0.0, 1.0]]), covs=[[1.0, x, 1.0]])),
    ("plan command", PLAN_KEY, lambda x: raw(plan(), commands={0: [0.0, x]})),
    ("plan solve_ms", PLAN_KEY, lambda x: raw(plan(), solve_ms=x)),
    ("report solve_ms", keys.report(RUN, 0), lambda x: raw(REPORT, solve_ms=x)),
    ("report position", keys.report(RUN, 0), lambda x: raw(REPORT, position=[x, 0.0])),
]


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf], ids=["nan", "inf", "-inf"])
@pytest.mark.parametrize("name,key,payload", FLOAT_FIELDS, ids=[f[0] for f in FLOAT_FIELDS])
def test_nan_and_inf_are_non_finite_everywhere(name, key, payload, value):
    for limits in (codec.DEFAULT_LIMITS, Limits(position=1e6, speed=1e6)):
        with pytest.raises(Rejected) as info:
            decode(key, payload(value), limits)
        assert info.value.reason == codec.NON_FINITE, (name, info.value)


# ---------------------------------------------------------------- wire compatibility

# Payloads written by the previous (hand-validated, dataclass) codec, byte for byte.
OLD_PAYLOADS = {
    keys.robot_meas(RUN, 3): bytes.fromhex(
        "8ea474797065a46d656173a17601a3737263a7726f626f742f33a3736571cf00060a24181e4001a174cb3f"
        "fb333333333333a5726f626f7403a47374657011a8706f736974696f6e92cb3ff8000000000000cbc0020"
        "00000000000aa73656e73696e675f6f6bc3a872656164696e6773929300cb3ff4000000000000cb3fe000"
        "00000000009304cb4008000000000000cbc008000000000000a57a6f6e65739185a46b696e64a773656e7"
        "3696e67a5696e64657801a46d65616e92cb3fe0000000000000cb3fd0000000000000a3636f7692cb3fd3"
        "333333333333cb3fc999999999999aa5706172616dcb3fd999999999999aa47465726d02aa73746174655f"
        "737465700fa672656a6f696ec3"),
    keys.group_plan(RUN, 0): bytes.fromhex(
        "8ba474797065a4706c616ea17601a3737263a7726f626f742f30a37365712aa174cb3ffb333333333333a4"
        "7465726d02a47374657011a76d656d62657273920003a8636f6d6d616e6473820092cb3fb999999999999"
        "acbbfc999999999999a0392cb0000000000000000cb3fe0000000000000a8736f6c76655f6d73cb402900"
        "0000000000a26f6bc3"),
    keys.group_estimate(RUN, 0): bytes.fromhex(
        "8da474797065a8657374696d617465a17601a3737263a7726f626f742f30a37365712ba174cb3ffb33333"
        "3333333a47465726d02a47374657011a76d656d62657273920003a56d65616e739192cb3ff00000000000"
        "00cb4000000000000000a4636f76739193cb3fe0000000000000cb3fb999999999999acb3fd9999999999"
        "99aa57a6f6e65739185a46b696e64a4636f6d6da5696e64657800a46d65616e92cb4008000000000000cb"
        "4010000000000000a3636f7692cb3fc999999999999acb3fc999999999999aa5706172616dcb3fe000000"
        "0000000a3746167920002a8696e636c7564657391920301"),
    keys.report(RUN, 3): bytes.fromhex(
        "de0013a474797065a67265706f7274a17601a3737263a7726f626f742f33a373657107a174cb3ffb33333"
        "3333333a5726f626f7403a47374657011a46d6f6465a76e6f6d696e616ca66c656164657200a47465726d"
        "02a76d656d62657273920003a56d65616e739192cb3ff0000000000000cb4000000000000000a4636f767"
        "39193cb3fe0000000000000cb3fb999999999999acb3fd999999999999aa8736f6c76655f6d73cb000000"
        "0000000000ae706c616e5f6167655f737465707301a8706f736974696f6e92cb3ff8000000000000cbc00"
        "0000000000000a7636f6d6d616e6492cb3fb999999999999acb0000000000000000a66576656e74739185"
        "a46b696e64a66c6561646572a5726f626f7403a47374657011a47a6f6e65a0a576616c756502a872656a65"
        "6374656400"),
    keys.world_tick(RUN): bytes.fromhex(
        "87a474797065a47469636ba17601a3737263a5776f726c64a373657109a174cb3fe0000000000000a4737"
        "4657005a667726f757073929200019102"),
}


def test_payloads_of_the_old_codec_decode_and_re_encode_to_the_same_map():
    want = {
        "meas": Measurement(3, 17, [1.5, -2.25], True, [(0, 1.25, 0.5), (4, 3.0, -3.0)],
                            [ZoneInfo("sensing", 1, [0.5, 0.25], [0.3, 0.2], 0.4)], 2, 15, True,
                            src="robot/3", seq=1700000000000001, t=1.7),
        "plan": Plan(2, 17, [0, 3], {0: [0.1, -0.2], 3: [0.0, 0.5]}, 12.5, True, src="robot/0",
                     seq=42, t=1.7),
        "estimate": GroupEstimate(2, 17, [0, 3], [[1.0, 2.0]], [[0.5, 0.1, 0.4]],
                                  [ZoneInfo("comm", 0, [3.0, 4.0], [0.2, 0.2], 0.5)], [0, 2],
                                  [[3, 1]], src="robot/0", seq=43, t=1.7),
        "report": Report(3, 17, "nominal", 0, 2, [0, 3], [[1.0, 2.0]], [[0.5, 0.1, 0.4]], 0.0, 1,
                         [1.5, -2.0], [0.1, 0.0], [EventInfo("leader", 3, 17, "", 2)], 0,
                         src="robot/3", seq=7, t=1.7),
        "tick": Tick(5, [[0, 1], [2]], src="world", seq=9, t=0.5),
    }
    for key, payload in OLD_PAYLOADS.items():
        got = decode(key, payload)
        assert got == want[got.KIND]
        again = msgpack.unpackb(encode(got), strict_map_key=False)
        # Same map, plus the fields added since (OPTIONAL_FIELDS) at their defaults; only
        # the key order differs (the header now comes last).
        for f in OPTIONAL_FIELDS.get(got.KIND, ()):
            assert again.pop(f) == _default(type(got), f)
        assert again == msgpack.unpackb(payload, strict_map_key=False)
        if not OPTIONAL_FIELDS.get(got.KIND):
            assert len(encode(got)) == len(payload)


def _default(cls, name: str):
    info = next(f for f in msgspec.structs.fields(cls) if f.name == name)
    return info.default_factory() if info.default is msgspec.NODEFAULT else info.default


def old_style(msg) -> bytes:
    """What the old codec sent: plain msgpack of {type, v, src, seq, t, <fields in order>}."""
    d = codec.to_dict(msg)
    head = {k: d.pop(k) for k in ("type", "v", "src", "seq", "t")}
    return msgpack.packb({**head, **d}, use_bin_type=True)


@settings(max_examples=200, deadline=None)
@given(any_message())
def test_old_style_plain_msgpack_decodes_and_new_payloads_read_as_the_same_map(item):
    key, msg = item
    got = decode(key, old_style(msg))
    assert type(got) is type(msg) and normalise(got) == normalise(msg)
    # An old (dict-based) receiver sees exactly the map the old sender produced.
    assert (msgpack.unpackb(encode(msg), strict_map_key=False)
            == msgpack.unpackb(old_style(msg), strict_map_key=False))


def test_other_limits_decode_to_the_public_types():
    loose = Limits(position=1e6)
    got = decode(MEAS_KEY, raw(MEAS, position=[5e4, 0.0]), loose)
    assert type(got) is Measurement and type(got.zones[0]) is ZoneInfo
    assert got.position == [5e4, 0.0]
    with pytest.raises(Rejected):
        decode(MEAS_KEY, raw(MEAS, position=[5e4, 0.0]))


def test_building_an_invalid_message_in_python_does_not_raise():
    # The __post_init__ checks run while decoding only; a sender checks with validate().
    bad = Measurement(0, 1, [0.0, 0.0], False, [(0, 1.0, 0.0)], src="robot/0", seq=1)
    with pytest.raises(Rejected) as info:
        codec.validate(bad)
    assert info.value.reason == codec.OUT_OF_RANGE
    with pytest.raises(Rejected) as info:
        codec.validate(GroupEstimate(1, 1, [0, 0], [], [], src="robot/0"))
    assert info.value.reason == codec.OUT_OF_RANGE


def test_positional_construction_and_kinds():
    assert Tick(5, [[0, 1]], t=0.3).groups == [[0, 1]]
    m = Measurement(1, 2, [0.0, 0.0], True, [], [], 3, 4, True, t=0.5)
    assert (m.term, m.state_step, m.has_rejoin, m.t, m.v) == (3, 4, True, 0.5, 1)
    assert {cls.KIND: cls for cls in MESSAGE_TYPES.values()} == MESSAGE_TYPES
    assert codec.to_dict(Tick(1))["type"] == "tick"
    with pytest.raises(TypeError):
        encode(ZoneInfo("comm", 0, [0.0, 0.0], [1.0, 1.0], 0.0))


def test_replayed_and_duplicate_seq_are_rejected_per_key():
    dec = Decoder(run=RUN)
    dec.decode(HEALTH_KEY, encode(health(seq=5)))
    for s in (5, 4):  # duplicate, then older
        with pytest.raises(Rejected) as info:
            dec.decode(HEALTH_KEY, encode(health(seq=s)))
        assert info.value.reason == codec.REPLAY
    dec.decode(HEALTH_KEY, encode(health(seq=6)))
    # Another key of the same sender keeps its own sequence: interleaving is legal.
    meas = Measurement(0, 1, [0.0, 0.0], True, [], src="robot/0", seq=3)
    dec.decode(keys.robot_meas(RUN, 0), encode(meas))
    assert dec.counter.counts == {codec.REPLAY: 2}


def test_a_seq_at_the_top_of_its_range_is_a_gap_and_not_adopted():
    """One forged message with seq 2⁶³−1 made every later real one on its key a replay."""
    dec = Decoder(run=RUN)
    dec.decode(HEALTH_KEY, encode(health(seq=5, inc=11)))
    with pytest.raises(Rejected) as info:
        dec.decode(HEALTH_KEY, encode(health(seq=(1 << 63) - 1, inc=11)))
    assert info.value.reason == codec.SEQ_GAP
    assert dec.decode(HEALTH_KEY, encode(health(seq=6, inc=11))).seq == 6
    dec.decode(HEALTH_KEY, encode(health(seq=6 + freshness.MAX_GAP, inc=11)))  # the largest step


def test_each_incarnation_has_its_own_sequence():
    """A restarted sender (a new incarnation) is accepted whatever its counter, and a
    forger's own incarnation, however high its seq, leaves the real sender's alone."""
    dec = Decoder(run=RUN)
    dec.decode(HEALTH_KEY, encode(health(seq=1000, inc=11)))
    dec.decode(HEALTH_KEY, encode(health(seq=(1 << 63) - 1, inc=12)))  # a forger's, accepted
    dec.decode(HEALTH_KEY, encode(health(seq=3, inc=13)))  # a restart with a lower counter
    assert dec.decode(HEALTH_KEY, encode(health(seq=1001, inc=11))).seq == 1001
    with pytest.raises(Rejected) as info:
        dec.decode(HEALTH_KEY, encode(health(seq=1001, inc=11)))  # the real one, replayed
    assert info.value.reason == codec.REPLAY


def test_a_key_of_a_robot_the_scenario_lacks_is_rejected():
    dec = Decoder(run=RUN, robots={0, 1})
    with pytest.raises(Rejected) as info:
        dec.decode(keys.robot_health(RUN, 7), encode(health(7)))
    assert info.value.reason == codec.UNKNOWN_ROBOT
    assert dec.decode(HEALTH_KEY, encode(health(seq=1))).robot == 0


def test_a_robot_drops_world_messages_of_another_incarnation():
    """The first status pins the world; a Control stop of any other incarnation (one
    forged without sniffing) is dropped and counted, not obeyed."""
    from transport.mailbox import Mailbox
    box = Mailbox(bus=None)
    box.store(keys.world_status(RUN, 0), RobotStatus(0, 0, False, False, True, src="world",
                                                     seq=1, inc=11))
    box.store(keys.world_control(RUN), Control("stop", "forged", src="world", seq=2, inc=12))
    box.store(keys.world_control(RUN), Control("stop", "no inc", src="world", seq=2))  # inc 0
    assert not box.stopped
    box.store(keys.world_status(RUN, 0), RobotStatus(0, 1, False, False, True, src="world",
                                                     seq=3, inc=12))
    assert box.get("status", 0, 1) is None
    box.store(keys.world_control(RUN), Control("stop", "done", src="world", seq=4, inc=11))
    assert box.stopped


def test_rejected_message_does_not_advance_seq():
    dec = Decoder(run=RUN)
    with pytest.raises(Rejected):
        dec.decode(MEAS_KEY, raw(MEAS, seq=100, position=[float("nan"), 0.0]))
    assert dec.decode(MEAS_KEY, encode(MEAS)).seq == 1


def test_limits_are_configurable():
    small = Limits(position=10.0)
    with pytest.raises(Rejected) as info:
        decode(MEAS_KEY, raw(MEAS, position=[11.0, 0.0]), small)
    assert info.value.reason == codec.OUT_OF_RANGE
    decode(MEAS_KEY, raw(MEAS, position=[9.0, 0.0]), small)


def test_validate_normalises_and_raises_on_sender_side():
    assert codec.validate(MEAS).position == [0.0, 0.0]
    with pytest.raises(Rejected):
        codec.validate(Measurement(0, 1, [math.nan, 0.0], False, [], src="robot/0"))


def test_try_decode_drops_invalid_and_counts_rejects(caplog):
    # (was Inbox, removed: a queue drained through Decoder.try_decode is all it did)
    q: queue.Queue = queue.Queue()
    q.put((HEALTH_KEY, encode(health(seq=1))))
    q.put((HEALTH_KEY, b"\xc1"))
    q.put((HEALTH_KEY, encode(health(seq=1))))  # duplicate
    q.put((HEALTH_KEY, encode(health(seq=2))))
    dec = Decoder(run=RUN)
    with caplog.at_level(logging.WARNING, logger="transport.codec"):
        got = []
        while not q.empty():
            key, payload = q.get_nowait()
            msg = dec.try_decode(key, payload)
            if msg is not None:
                got.append(msg)
    assert [m.seq for m in got] == [1, 2]
    assert dec.counter.total == 2
    assert dec.counter.counts == {codec.UNDECODABLE: 1, codec.REPLAY: 1}
    assert sum("rejected" in r.message for r in caplog.records) == 2


def test_reject_log_is_rate_limited(caplog):
    counter = codec.RejectCounter(log_interval=60.0)
    with caplog.at_level(logging.WARNING, logger="transport.codec"):
        for _ in range(50):
            counter.add(Rejected(codec.UNDECODABLE, "x"))
    assert counter.total == 50
    assert len(caplog.records) == 1


# ---------------------------------------------------------------- keys

def test_keys_parse_back():
    cases = {
        keys.world_truth(RUN): ("truth", "world", None),
        keys.world_status(RUN, 4): ("status", "world", 4),
        keys.world_tick(RUN): ("tick", "world", None),
        keys.world_control(RUN): ("control", "world", None),
        keys.robot_meas(RUN, 3): ("meas", "robot/3", 3),
        keys.robot_health(RUN, 3): ("health", "robot/3", 3),
        keys.robot_rejoin(RUN, 3): ("rejoin", "robot/3", 3),
        keys.group_plan(RUN, 2): ("plan", "robot/2", 2),
        keys.group_estimate(RUN, 2): ("estimate", "robot/2", 2),
    }
    for key, (kind, sender, subject) in cases.items():
        info = keys.parse(key)
        assert (info.run, info.kind, info.sender, info.subject) == (RUN, kind, sender, subject)
        assert info.team == keys.is_team(key) == (sender != "world")
    assert keys.parse_alive(keys.alive(RUN, "robot", 3)) == (RUN, "robot", "3")


@pytest.mark.parametrize("bad", [
    "rtt/r/robot/01/health", "rtt/r/robot/x/health", "rtt/r/robot/1/fly", "rtt/r/world/status",
    "rtt/r/world/status/1/2", "rtt//robot/1/health", "foo/r/robot/1/health", "rtt/r/alive/robot/1",
])
def test_bad_keys_raise(bad):
    with pytest.raises(ValueError):
        keys.parse(bad)


def test_run_ids_are_single_chunks():
    for bad in ("a/b", "*", "a$b", "", "x" * 65):
        with pytest.raises(ValueError):
            keys.prefix(bad)


# ---------------------------------------------------------------- gate

class Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


TEAM = keys.robot_meas(RUN, 1)
WORLD = keys.world_tick(RUN)


def test_gate_cut_blocks_team_both_ways_but_not_world():
    clk = Clock()
    g = LinkGate(clk)
    assert g.allow_out(TEAM) and g.allow_in(TEAM)
    g.cut(until=2.0)
    assert not g.allow_out(TEAM) and not g.allow_in(TEAM) and not g.link_up()
    assert g.allow_out(WORLD) and g.allow_in(WORLD)
    clk.t = 2.0
    assert g.allow_out(TEAM) and g.link_up()
    g.cut()
    assert not g.allow_in(TEAM)
    g.restore()
    assert g.allow_in(TEAM)


def test_gate_jamming_is_independent_of_restore():
    g = LinkGate(Clock())
    g.set_jammed(True)
    g.restore()
    assert not g.allow_out(TEAM)
    g.set_jammed(False)
    assert g.allow_out(TEAM)


def test_gate_drop_fraction_is_seeded_and_near_expected():
    def run(seed):
        g = LinkGate(Clock(), seed=seed)
        g.drop(0.3)
        return [g.allow_out(TEAM) for _ in range(4000)]

    a, b = run(7), run(7)
    assert a == b
    dropped = a.count(False)
    # 0.3·4000 = 1200, σ = sqrt(4000·0.3·0.7) ≈ 29: a 5σ band.
    assert abs(dropped - 1200) < 5 * 29
    assert run(8) != a


def test_gate_delay_holds_in_order_and_poll_releases():
    clk = Clock()
    g = LinkGate(clk)
    g.delay(0.2, until=1.0)
    assert g.admit(OUT, TEAM, b"a") == HOLD
    clk.t = 0.1
    assert g.admit(OUT, TEAM, b"b") == HOLD
    assert g.admit(OUT, WORLD, b"w") == PASS
    clk.t = 0.19
    assert g.poll() == []
    clk.t = 0.2
    assert g.poll() == [(OUT, TEAM, b"a")]
    clk.t = 0.31  # b was due at 0.1 + 0.2 (not exactly 0.3 in floats)
    assert g.poll() == [(OUT, TEAM, b"b")]
    clk.t = 1.0  # window over and nothing held: straight through
    assert g.admit(OUT, TEAM, b"c") == PASS


def test_gate_fifo_after_delay_ends():
    clk = Clock()
    g = LinkGate(clk)
    g.delay(0.5, until=0.1)
    assert g.admit(IN, TEAM, b"a") == HOLD  # due at 0.5
    clk.t = 0.2  # delay over, "a" still held: "b" must not overtake it
    assert g.admit(IN, TEAM, b"b") == HOLD
    clk.t = 0.5
    assert [p for _, _, p in g.poll()] == [b"a", b"b"]
    assert g.admit(IN, TEAM, b"c") == PASS


def test_gate_drops_held_messages_that_come_due_while_cut():
    clk = Clock()
    g = LinkGate(clk)
    g.delay(0.2)
    g.admit(OUT, TEAM, b"a")
    g.cut(until=1.0)
    clk.t = 0.3
    assert g.poll() == [] and g.pending == 0


def test_gate_schedule_from_fault_spec():
    clk = Clock()
    g = LinkGate(clk)
    g.schedule(parse_fault("cut:robot1@1+2"))
    assert g.allow_out(TEAM)
    clk.t = 1.5
    assert not g.allow_out(TEAM)
    clk.t = 3.0
    assert g.allow_out(TEAM)
    g.schedule(parse_fault("drop:robot1=1@4"))
    clk.t = 5.0
    assert not g.allow_in(TEAM)
    g.clear()
    g.schedule(parse_fault("delay:robot1=200ms@6+1"))
    clk.t = 6.5
    assert g.admit(OUT, TEAM, b"x") == HOLD
    with pytest.raises(ValueError):
        g.schedule(parse_fault("kill:robot1@3"))


# ---------------------------------------------------------------- fault specs

def test_parse_fault_examples():
    f = parse_fault("kill:leader@5")
    assert (f.kind, f.target, f.robot, f.at, f.duration) == ("kill", "leader", None, 5.0, None)
    f = parse_fault("kill:robot1@2.5s")
    assert (f.kind, f.robot, f.at) == ("kill", 1, 2.5)
    f = parse_fault("cut:robot1@3+4")
    assert (f.kind, f.robot, f.at, f.duration, f.until) == ("cut", 1, 3.0, 4.0, 7.0)
    f = parse_fault("drop:robot0=0.3@1+2")
    assert (f.kind, f.robot, f.value, f.at, f.duration) == ("drop", 0, 0.3, 1.0, 2.0)
    f = parse_fault("delay:robot2=200ms@1+500ms")
    assert (f.kind, f.robot, f.at, f.duration) == ("delay", 2, 1.0, 0.5)
    assert f.value == pytest.approx(0.2)
    assert parse_fault("cut:robot3@10").duration is None
    assert parse_duration("1.5s") == 1.5 and parse_duration("250us") == pytest.approx(2.5e-4)


@pytest.mark.parametrize("spec,fragment", [
    ("", "bad fault spec"),
    ("boom:robot1@3", "unknown kind"),
    ("cut:leader@3+1", "target"),
    ("cut:robotX@3", "target"),
    ("cut:robot01@3", "target"),
    ("kill:robot1@3+2", "kill takes no"),
    ("cut:robot1=0.5@3", "cut takes no value"),
    ("drop:robot1@3", "needs =VALUE"),
    ("drop:robot1=1.5@3", "[0, 1]"),
    ("drop:robot1=abc@3", "not a number"),
    ("delay:robot1=fast@3", "delay"),
    ("cut:robot1@soon", "bad time"),
    ("cut:robot1@3+0", "duration must be > 0"),
    ("cut:robot1", "bad fault spec"),
])
def test_parse_fault_errors_are_clear(spec, fragment):
    with pytest.raises(ValueError) as info:
        parse_fault(spec)
    assert fragment in str(info.value)


# ---------------------------------------------------------------- settings (no session)

def test_settings_to_json_sets_lease_and_scouting():
    s = loopback_settings(7001, [7002, 7003], lease_ms=750)
    j = s.to_json()
    assert j["transport/link/tx/lease"] == 750
    assert j["scouting/multicast/enabled"] is False and j["scouting/gossip/enabled"] is False
    assert j["listen/endpoints"] == ["tcp/127.0.0.1:7001"]
    assert j["connect/endpoints"] == ["tcp/127.0.0.1:7002", "tcp/127.0.0.1:7003"]
    cfg = s.to_zenoh_config()
    assert cfg.get_json("transport/link/tx/lease") == "750"
    assert cfg.get_json("mode") == '"peer"'


def test_mesh_dials_every_pair_exactly_once():
    ports = [1, 2, 3, 4]
    mesh = mesh_settings(ports)
    assert [m.listen for m in mesh] == [[f"tcp/127.0.0.1:{p}"] for p in ports]
    dials = [(i, int(e.rsplit(":", 1)[1])) for i, m in enumerate(mesh) for e in m.connect]
    pairs = [frozenset((ports[i], p)) for i, p in dials]
    assert len(pairs) == len(set(pairs)) == 6  # every pair once, nobody dials itself
    assert all(ports[i] != p for i, p in dials)


def test_load_settings_forces_lease_only_when_absent(tmp_path):
    f = tmp_path / "a.json5"
    f.write_text('{ mode: "peer", // a comment\n connect: { endpoints: ["tcp/10.0.0.2:7447"] },\n'
                 ' scouting: { multicast: { enabled: false } } }')
    s = load_settings(f)
    assert s.lease_ms == 500 and s.connect == ["tcp/10.0.0.2:7447"] and s.multicast_scouting is False
    assert s.to_zenoh_config().get_json("transport/link/tx/lease") == "500"
    g = tmp_path / "b.json5"
    g.write_text('{ mode: "peer", transport: { link: { tx: { lease: 2000 } } } }')
    assert load_settings(g).lease_ms == 2000
    with pytest.raises(ValueError):
        SessionSettings(lease_ms=0).to_json()
