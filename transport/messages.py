"""Typed messages: the one declared wire schema (msgspec Structs). Every message carries the
header `v, src, seq, t`; units are SI (m, m/s, s, rad). Arrays travel as nested float lists;
`codec.encode` also accepts numpy arrays and scalars.

The header is keyword-only so payload fields stay positional: `Tick(5, src="world", seq=1)`.
`Bus.publish` fills `src` and `seq` for the caller.

What a receiver accepts is declared here: field types (bools are not ints, ints are accepted
as floats), `Meta` ranges and lengths built from `LIMITS`, closed choices as `Literal`, no
unknown fields; `__post_init__` adds what a constraint cannot say (positive-definite
covariances, duplicate ids, cross-field rules). Those checks run only while `decode_strict`
decodes: a message built in Python is never refused at construction (a sender may check it
with `codec.validate`). Every float is bounded on both sides, so NaN and ±inf never pass a
constraint; `codec` maps msgspec's errors onto its rejection reasons.

Wire form (tagged union, `tag_field="type"`): a msgpack map
`{"type": KIND, <fields>, "v": 1, "src": ..., "seq": ..., "t": ...}`; ZoneInfo and EventInfo
are nested maps, `Plan.commands` a map with int keys.

Its size (about 450 lines) is deliberate: the whole wire schema in one file, the one
place to read what any message may hold.
"""

# No `from __future__ import annotations`: msgspec reads the annotations as objects, and the
# codec executes this module a second time with other `LIMITS` (see `codec._schema`).

import math
import sys
import threading
from dataclasses import dataclass
from typing import Annotated, ClassVar, Literal, Union

import msgspec
from msgspec import Meta

SCHEMA_VERSION = 1

MODES = ("nominal", "sensing_attacked", "jammed", "escaping", "local")
ZONE_KINDS = ("sensing", "comm")
COMMANDS = ("hello", "stop")  # hello: the world is up (start-up barrier); stop: end the run
FAULT_ACTIONS = ("kill", "freeze", "thaw")  # what a FaultOrder asks of the launcher
# tracking.events.KINDS, restated so the wire schema is readable on its own.
EVENT_KINDS = ("sensing_attack", "comm_attack", "sensing_recover", "comm_recover", "zone_known",
               "leader", "merge", "fault")

# Rejection reasons raised from __post_init__ (the full list is codec.REASONS).
BAD_TYPE = "bad_type"
NON_FINITE = "non_finite"
OUT_OF_RANGE = "out_of_range"
BAD_COVARIANCE = "bad_covariance"


@dataclass(frozen=True)
class Limits:
    position: float = 1e4  # |x|, |y| of any position or zone mean, m
    speed: float = 1e3  # |u| component of any command, m/s
    targets: int = 1024  # rows of positions / means / covs; target index bound
    members: int = 256  # members/view length; robot id bound
    readings: int = 1024
    zones: int = 256  # zones per message; zone index bound
    bearing_tol: float = 1e-6  # rad beyond π still accepted (float round-off of wrapping)
    payload_bytes: int = 1 << 20
    max_int: int = (1 << 63) - 1  # step, seq, term, plan age
    max_time: float = 1e12  # t, s (wall-clock epochs fit)
    text: int = 256  # characters of free text
    solve_ms: float = 1e7


DEFAULT_LIMITS = Limits()
# The limits the constraints below are built from; the codec's copy of this module for a
# decoder with other limits sets it before executing.
LIMITS = globals().get("LIMITS", DEFAULT_LIMITS)
_L = LIMITS


# ---------------------------------------------------------------- decode-time checks

class _Decoding(threading.local):
    on = False


_DECODING = _Decoding()


def decode_strict(decoder: msgspec.msgpack.Decoder, payload: bytes):
    """`decoder.decode(payload)` with the __post_init__ checks on (this thread only)."""
    _DECODING.on = True
    try:
        return decoder.decode(payload)
    finally:
        _DECODING.on = False


def _fail(reason: str, what: str):
    raise ValueError(f"{reason}: {what}")  # msgspec turns it into a ValidationError with a path


def _unique(ids, name: str) -> None:
    if len(set(ids)) != len(ids):
        _fail(OUT_OF_RANGE, f"{name}: duplicate ids")


def _check_covs(covs, name: str) -> None:
    # Symmetric by construction (P12 sent once); positive definite via Sylvester.
    for i, (p11, p12, p22) in enumerate(covs):
        if not (p11 > 0.0 and p22 > 0.0 and p11 * p22 - p12 * p12 > 0.0):
            if not all(map(math.isfinite, (p11, p12, p22))):
                _fail(NON_FINITE, f"{name}[{i}]")
            _fail(BAD_COVARIANCE, f"{name}[{i}] not positive definite: {[p11, p12, p22]}")


def _check_estimate(means, covs) -> None:
    _check_covs(covs, "covs")
    if len(means) != len(covs):
        _fail(BAD_TYPE, f"{len(means)} means but {len(covs)} covs")


def _check_tag(tag, name: str) -> None:
    if tag[0] > _L.members - 1 or tag[1] < 0:
        _fail(OUT_OF_RANGE, f"{name}: {list(tag)} not a [coordinator, term]")


# ---------------------------------------------------------------- field types

_FMAX = sys.float_info.max


def _ints(lo: int, hi: int = _L.max_int):
    return Annotated[int, Meta(ge=lo, le=hi)]


def _floats(lo: float, hi: float):
    # Both bounds always: a one-sided float constraint lets +inf (or -inf) through.
    return Annotated[float, Meta(ge=lo, le=hi)]


def _vector(item, n: int):
    return Annotated[list[item], Meta(min_length=n, max_length=n)]


def _upto(item, n: int):
    return Annotated[list[item], Meta(max_length=n)]


Count = _ints(0)  # step, seq, term, plan age, rejected
StateStep = _ints(-1)
RobotId = _ints(0, _L.members - 1)
Leader = _ints(-1, _L.members - 1)  # −1: none (alone)
Coord = _floats(-_L.position, _L.position)
Speed = _floats(-_L.speed, _L.speed)
Finite = _floats(-_FMAX, _FMAX)
Time = _floats(0.0, _L.max_time)
SolveMs = _floats(0.0, _L.solve_ms)
Text = Annotated[str, Meta(max_length=_L.text)]

Position = _vector(Coord, 2)  # m
Velocity = _vector(Speed, 2)  # m/s
Points = _upto(Position, _L.targets)  # N×2, m
Covs = _upto(_vector(Finite, 3), _L.targets)  # N×3 (P11, P12, P22), m²; PD in __post_init__
Ids = _upto(RobotId, _L.members)  # duplicates refused in __post_init__
Tag = _vector(_ints(-1), 2)  # [coordinator or lone robot, term]; ranges in _check_tag
Tags = _upto(Tag, _L.members + 1)
Reading = tuple[_ints(0, _L.targets - 1),  # target
                _floats(0.0, 4.0 * _L.position),  # range, m
                _floats(-(math.pi + _L.bearing_tol), math.pi + _L.bearing_tol)]  # bearing, rad
Readings = _upto(Reading, _L.readings)
Commands = Annotated[dict[RobotId, Velocity], Meta(max_length=_L.members)]
Targets = _upto(_ints(0, _L.targets - 1), _L.targets)
Handed = Annotated[dict[RobotId, Targets], Meta(max_length=_L.members)]
Mode = Literal[MODES]


# ---------------------------------------------------------------- messages

class Header(msgspec.Struct, kw_only=True, tag_field="type", forbid_unknown_fields=True):
    v: Literal[SCHEMA_VERSION] = SCHEMA_VERSION
    src: Text = ""  # "world" or "robot/<id>"; must equal the sender the key names
    seq: Count = 0  # strictly increasing per sender incarnation and key
    # The sending process's incarnation: a random id drawn when its bus is made, so a
    # restart is a new sender and a forged seq cannot poison the real one
    # (transport.freshness). 0: a sender older than the field.
    inc: Count = 0
    t: Time = 0.0  # sim time (s) of the step the message belongs to

    KIND: ClassVar[str] = ""  # = the struct's tag (set below)


class ZoneInfo(msgspec.Struct, forbid_unknown_fields=True):
    """A revealed danger zone: centre mean/diagonal covariance and its parameter
    (`param` = clearance r_l for a sensing zone, ratio δ_k for a comm zone)."""

    kind: Literal[ZONE_KINDS]
    index: _ints(0, _L.zones - 1)  # the zone's index in the scenario, per kind
    mean: Position  # [2], m
    cov: Position  # [2], diagonal of Σ, m² (> 0)
    param: _floats(0.0, _L.position)

    def __post_init__(self):
        if _DECODING.on and not (self.cov[0] > 0.0 and self.cov[1] > 0.0):
            _fail(BAD_COVARIANCE, f"zone variances must be > 0: {self.cov}")

    @classmethod
    def from_zone(cls, zone, index: int) -> "ZoneInfo":
        from tracking.zones import SensingZone

        if isinstance(zone, SensingZone):
            return cls("sensing", index, list(zone.mean), list(zone.cov), float(zone.clearance))
        return cls("comm", index, list(zone.mean), list(zone.cov), float(zone.ratio))

    def to_zone(self):
        from tracking.zones import CommZone, SensingZone

        mean = (float(self.mean[0]), float(self.mean[1]))
        cov = (float(self.cov[0]), float(self.cov[1]))
        if self.kind == "sensing":
            return SensingZone(mean, cov, float(self.param))
        return CommZone(mean, cov, float(self.param))


Zones = _upto(ZoneInfo, _L.zones)


# ---- world → robots (physics, not team radio) ----


class Tick(Header, tag="tick"):
    """Lockstep: the world has published everything for `step`; robots may act on it."""

    step: Count
    # The simulated radio: which robots can reach each other this step (jamming and
    # injected cuts). Lockstep robots take their group from here; wall-clock robots from
    # whom they actually hear.
    groups: _upto(Ids, _L.members) = []

    def __post_init__(self):
        if _DECODING.on:
            for g in self.groups:
                _unique(g, "groups")
            flat = [x for g in self.groups for x in g]
            if len(set(flat)) != len(flat):
                _fail(OUT_OF_RANGE, "groups: a robot in two groups")


class TargetTruth(Header, tag="truth"):
    step: Count
    positions: Points  # N×2, m


class RobotStatus(Header, tag="status"):
    """The world's verdict on one robot for `step`: attacks, jamming and the zones that
    the attacks revealed to it this step."""

    robot: RobotId
    step: Count
    sensing_attacked: bool
    comm_jammed: bool
    link_up: bool  # false while jammed or cut: the robot's gate is closed
    revealed: Zones = []
    # The step's inputs in one message, so a robot receives one world message a step (every
    # delivered message costs ~0.13 ms of CPU on the receiving side, whatever its size):
    truth: Points = []  # N×2, m: the targets' true positions (what TargetTruth says)
    group: Ids = []  # the robot's group in the simulated radio (its Tick.groups entry)
    # Robots the world knows are dead (killed): their targets go to the survivors. Lockstep
    # takes this from the world, not from liveliness, whose timing is the machine's.
    lost: Ids = []

    def __post_init__(self):
        if _DECODING.on:
            _unique(self.group, "group")


class Control(Header, tag="control"):
    command: Literal[COMMANDS]
    reason: Text = ""  # free text for logs (≤ 256 chars)


class FaultOrder(Header, tag="fault"):
    """The world's order to the launcher (which owns the processes) to kill, freeze or thaw
    `robot` at `step`. The world names the victim of a fault on "leader" (the coordinator
    it recorded last), so the metrics and the launcher never disagree on whom it hit."""

    step: Count
    action: Literal[FAULT_ACTIONS]
    robot: RobotId


# ---- robot → team ----


class Measurement(Header, tag="meas"):
    robot: RobotId
    step: Count
    position: Position  # [2], m: where the robot measured from
    sensing_ok: bool  # false under a sensing attack; then readings is empty
    readings: Readings = []  # (target, m, rad)
    zones: Zones = []  # every zone this robot knows
    term: Count = 0  # the highest term it has seen
    state_step: StateStep = -1  # step of the group state it holds (−1: the initial one)
    # A Rejoin with its local estimate goes with this measurement ("rejoin" on the wire,
    # as v1 senders spell it).
    has_rejoin: bool = msgspec.field(default=False, name="rejoin")
    # That state's term, and the last step the term's coordinator planned it itself: who
    # plans the group (a deputy stands in for a coordinator away ≤ 3 steps).
    state_term: Count = 0
    owner_step: StateStep = -1

    def __post_init__(self):
        if _DECODING.on and not self.sensing_ok and self.readings:
            _fail(OUT_OF_RANGE, "readings while sensing_ok is false")


class Health(Header, tag="health"):
    """Heartbeat: what this robot hears and which term it follows."""

    robot: RobotId
    step: Count
    mode: Mode
    plan_age_steps: Count  # steps since the last plan it applied
    view: Ids  # robot ids it has heard from recently (itself included)
    term: Count  # the highest term it has seen
    ready: bool = False  # start-up barrier: it hears the world and every robot it expects

    def __post_init__(self):
        if _DECODING.on:
            _unique(self.view, "view")


class Rejoin(Header, tag="rejoin"):
    """Sent on reconnect: the robot's own estimate (all N targets) and the zones it learned
    while cut off, for the coordinator's covariance-intersection merge."""

    robot: RobotId
    step: Count
    means: Points  # N×2, m
    covs: Covs  # N×3 (P11, P12, P22), m²
    zones: Zones = []
    term: Count = 0  # the last term the robot followed before it was cut off
    # Names the estimate ([coordinator or lone robot, term]): members of a healed partition
    # send the same one, and the coordinator merges it once.
    tag: Tag = msgspec.field(default_factory=lambda: [-1, 0])

    def __post_init__(self):
        if _DECODING.on:
            _check_estimate(self.means, self.covs)
            _check_tag(self.tag, "tag")


# ---- coordinator → group ----


class Plan(Header, tag="plan"):
    term: Count
    step: Count
    members: Ids
    commands: Commands  # robot id → [2] velocity, m/s; keys ⊆ members
    solve_ms: SolveMs
    ok: bool  # false: solver failed, commands are the fallback
    # robot id → targets it tracks beyond the scenario's assignment (those of dead robots,
    # handed to it by the coordinator); keys ⊆ members
    handed: Handed = {}

    def __post_init__(self):
        if _DECODING.on:
            _unique(self.members, "members")
            stray = set(self.commands).difference(self.members) | set(self.handed).difference(
                self.members)
            if stray:
                _fail(OUT_OF_RANGE, f"commands for non-members {sorted(stray)}")


class GroupEstimate(Header, tag="estimate"):
    term: Count
    step: Count
    members: Ids
    means: Points  # N×2, m
    covs: Covs  # N×3 (P11, P12, P22), m²
    zones: Zones = []  # every zone the group knows
    tag: Tag = msgspec.field(default_factory=lambda: [-1, 0])  # [coordinator, term]
    includes: Tags = []  # tags folded in this step
    owner_step: StateStep = -1  # the last step the term's coordinator planned itself

    def __post_init__(self):
        if _DECODING.on:
            _unique(self.members, "members")
            _check_estimate(self.means, self.covs)
            _check_tag(self.tag, "tag")
            for i, tag in enumerate(self.includes):
                _check_tag(tag, f"includes[{i}]")


# ---- robot → referee (the world's metrics; an observer channel, never gated) ----


class EventInfo(msgspec.Struct, forbid_unknown_fields=True):
    kind: Literal[EVENT_KINDS]  # one of tracking.events.KINDS
    robot: RobotId
    step: Count
    # The zone ("sensing0", …), the fault's kind, or "" (≤ 32 chars); "zone" on the wire,
    # as v1 senders spell it.
    detail: Text = msgspec.field(default="", name="zone")
    value: _ints(-1) = -1  # the term of a `leader` event, the coordinator of a `merge`, else −1

    def __post_init__(self):
        if _DECODING.on and len(self.detail) > 32:
            _fail(OUT_OF_RANGE, "zone: longer than 32 characters")


class Report(Header, tag="report"):
    """After acting on `step`: what the robot holds and did, for ground-truth metrics."""

    robot: RobotId
    step: Count
    mode: Mode
    leader: Leader  # the coordinator whose plan it applied, −1 when it planned alone
    term: Count
    members: Ids  # its group this step (itself alone when cut off)
    means: Points  # N×2, the estimate it holds after the step
    covs: Covs  # N×3
    solve_ms: SolveMs  # its own planner solve this step (0 when it did not plan)
    plan_age_steps: Count
    position: Position = msgspec.field(default_factory=lambda: [0.0, 0.0])  # [2], after the move
    command: Velocity = msgspec.field(default_factory=lambda: [0.0, 0.0])  # [2], m/s applied
    events: _upto(EventInfo, _L.zones) = []
    rejected: Count = 0  # messages this process has dropped as invalid, so far
    # The zones it plans with (its group's knowledge), by index: the world draws them.
    known_sensing: _upto(_ints(0, _L.zones - 1), _L.zones) = []
    known_comm: _upto(_ints(0, _L.zones - 1), _L.zones) = []
    # `rejected` by reason (transport.codec.REASONS and the loops' own, ≤ 32 of them)
    rejected_by: Annotated[dict[Annotated[str, Meta(max_length=32)], Count],
                           Meta(max_length=32)] = {}

    def __post_init__(self):
        if _DECODING.on:
            _unique(self.members, "members")
            _check_estimate(self.means, self.covs)


# Fields added after the first release: a sender that predates them may leave them out
# (every other field must be sent, as the first codec required).
OPTIONAL_FIELDS: dict[str, frozenset[str]] = {
    "report": frozenset({"known_sensing", "known_comm", "rejected_by"}),
    "plan": frozenset({"handed"}),
    "status": frozenset({"lost"}),
    "meas": frozenset({"state_term", "owner_step"}),
    "estimate": frozenset({"owner_step"}),
}

Message = Union[Tick, TargetTruth, RobotStatus, Control, FaultOrder, Measurement, Health,
                Rejoin, Plan, GroupEstimate, Report]

MESSAGE_TYPES: dict[str, type] = {}
for _cls in Message.__args__:
    _cls.KIND = _cls.__struct_config__.tag
    MESSAGE_TYPES[_cls.KIND] = _cls
del _cls
# The envelope's `inc` came after the first release too, on every kind.
OPTIONAL_FIELDS = {k: OPTIONAL_FIELDS.get(k, frozenset()) | {"inc"} for k in MESSAGE_TYPES}
