"""Typed messages. Every message carries the header `v, src, seq, t`; units are SI (m, m/s, s,
rad). Arrays travel as nested float lists; `encode` also accepts numpy arrays.

The header is keyword-only so payload fields stay positional: `Tick(5, src="world", seq=1)`.
`Bus.publish` fills `src` and `seq` for the caller.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

SCHEMA_VERSION = 1

MODES = ("nominal", "sensing_attacked", "jammed", "escaping", "local")
ZONE_KINDS = ("sensing", "comm")
COMMANDS = ("hello", "stop")  # hello: the world is up (start-up barrier); stop: end the run
# tracking.events.KINDS, restated so the wire schema is readable on its own.
EVENT_KINDS = ("sensing_attack", "comm_attack", "sensing_recover", "comm_recover", "zone_known",
               "leader", "merge", "fault")


@dataclass(slots=True, kw_only=True)
class Header:
    v: int = SCHEMA_VERSION
    src: str = ""  # "world" or "robot/<id>"; must equal the sender the key names
    seq: int = 0  # strictly increasing per sender and key
    t: float = 0.0  # sim time (s) of the step the message belongs to

    KIND: ClassVar[str] = ""


@dataclass(slots=True)
class ZoneInfo:
    """A revealed danger zone: centre mean/diagonal covariance and its parameter
    (`param` = clearance r_l for a sensing zone, ratio δ_k for a comm zone)."""

    kind: str  # "sensing" | "comm"
    index: int  # the zone's index in the scenario, per kind
    mean: list[float]  # [2], m
    cov: list[float]  # [2], diagonal of Σ, m²
    param: float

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


# ---- world → robots (physics, not team radio) ----


@dataclass(slots=True)
class Tick(Header):
    """Lockstep: the world has published everything for `step`; robots may act on it."""

    step: int
    # The simulated radio: which robots can reach each other this step (jamming and
    # injected cuts). Lockstep robots take their group from here; wall-clock robots from
    # whom they actually hear.
    groups: list[list[int]] = field(default_factory=list)
    KIND: ClassVar[str] = "tick"


@dataclass(slots=True)
class TargetTruth(Header):
    step: int
    positions: list[list[float]]  # N×2, m
    KIND: ClassVar[str] = "truth"


@dataclass(slots=True)
class RobotStatus(Header):
    """The world's verdict on one robot for `step`: attacks, jamming and the zones that
    the attacks revealed to it this step."""

    robot: int
    step: int
    sensing_attacked: bool
    comm_jammed: bool
    link_up: bool  # false while jammed or cut: the robot's gate is closed
    revealed: list[ZoneInfo] = field(default_factory=list)
    KIND: ClassVar[str] = "status"


@dataclass(slots=True)
class Control(Header):
    command: str  # "stop"
    reason: str = ""  # free text for logs (≤ 256 chars)
    KIND: ClassVar[str] = "control"


# ---- robot → team ----


@dataclass(slots=True)
class Pose(Header):
    robot: int
    step: int
    position: list[float]  # [2], m
    command: list[float]  # [2], m/s, the velocity applied at this step
    mode: str  # one of MODES
    KIND: ClassVar[str] = "pose"


@dataclass(slots=True)
class Measurement(Header):
    robot: int
    step: int
    position: list[float]  # [2], m: where the robot measured from
    sensing_ok: bool  # false under a sensing attack; then readings is empty
    readings: list[tuple[int, float, float]] = field(default_factory=list)  # (target, m, rad)
    zones: list[ZoneInfo] = field(default_factory=list)  # every zone this robot knows
    term: int = 0  # the highest term it has seen
    state_step: int = -1  # step of the group state it holds (−1: the initial one)
    rejoin: bool = False  # a Rejoin with its local estimate goes with this measurement
    KIND: ClassVar[str] = "meas"


@dataclass(slots=True)
class Health(Header):
    """Heartbeat: what this robot hears and which term it follows."""

    robot: int
    step: int
    mode: str
    plan_age_steps: int  # steps since the last plan it applied
    view: list[int]  # robot ids it has heard from recently (itself included)
    term: int  # the highest term it has seen
    ready: bool = False  # start-up barrier: it hears the world and every robot it expects
    KIND: ClassVar[str] = "health"


@dataclass(slots=True)
class Rejoin(Header):
    """Sent on reconnect: the robot's own estimate (all N targets) and the zones it learned
    while cut off, for the coordinator's covariance-intersection merge."""

    robot: int
    step: int
    means: list[list[float]]  # N×2, m
    covs: list[list[float]]  # N×3 (P11, P12, P22), m²
    zones: list[ZoneInfo] = field(default_factory=list)
    term: int = 0  # the last term the robot followed before it was cut off
    # Names the estimate ([coordinator or lone robot, term]): members of a healed partition
    # send the same one, and the coordinator merges it once.
    tag: list[int] = field(default_factory=lambda: [-1, 0])
    KIND: ClassVar[str] = "rejoin"


# ---- coordinator → group ----


@dataclass(slots=True)
class Plan(Header):
    term: int
    step: int
    members: list[int]
    commands: dict[int, list[float]]  # robot id → [2] velocity, m/s; keys ⊆ members
    solve_ms: float
    ok: bool  # false: solver failed, commands are the fallback
    KIND: ClassVar[str] = "plan"


@dataclass(slots=True)
class GroupEstimate(Header):
    term: int
    step: int
    members: list[int]
    means: list[list[float]]  # N×2, m
    covs: list[list[float]]  # N×3 (P11, P12, P22), m²
    zones: list[ZoneInfo] = field(default_factory=list)  # every zone the group knows
    tag: list[int] = field(default_factory=lambda: [-1, 0])  # [coordinator, term]
    includes: list[list[int]] = field(default_factory=list)  # tags folded in this step
    KIND: ClassVar[str] = "estimate"


# ---- robot → referee (the world's metrics; an observer channel, never gated) ----


@dataclass(slots=True)
class EventInfo:
    kind: str  # one of tracking.events.KINDS
    robot: int
    step: int
    zone: str = ""  # "sensing0", "comm1", … or ""
    value: int = -1  # the term of a `leader` event, the coordinator of a `merge`, else −1


@dataclass(slots=True)
class Report(Header):
    """After acting on `step`: what the robot holds and did, for ground-truth metrics."""

    robot: int
    step: int
    mode: str
    leader: int  # the coordinator whose plan it applied, −1 when it planned alone
    term: int
    members: list[int]  # its group this step (itself alone when cut off)
    means: list[list[float]]  # N×2, the estimate it holds after the step
    covs: list[list[float]]  # N×3
    solve_ms: float  # its own planner solve this step (0 when it did not plan)
    plan_age_steps: int
    position: list[float] = field(default_factory=lambda: [0.0, 0.0])  # [2], after the move
    command: list[float] = field(default_factory=lambda: [0.0, 0.0])  # [2], m/s applied
    events: list[EventInfo] = field(default_factory=list)
    rejected: int = 0  # messages this process has dropped as invalid, so far
    KIND: ClassVar[str] = "report"


Message = Tick | TargetTruth | RobotStatus | Control | Pose | Measurement | Health | Rejoin | Plan | GroupEstimate | Report

MESSAGE_TYPES: dict[str, type] = {
    cls.KIND: cls
    for cls in (Tick, TargetTruth, RobotStatus, Control, Pose, Measurement, Health, Rejoin, Plan,
                GroupEstimate, Report)
}


def term_of(msg) -> int | None:
    """The election term a message carries (Plan, GroupEstimate, Health, Rejoin), else None."""
    return getattr(msg, "term", None)
