"""A robot's own state and decisions, without I/O: what it knows, which role it plays.

Each robot keeps the last group state it received (so it can coordinate next), its own
zone knowledge, and, while cut off, its own estimate. The Zenoh agent process and the
in-memory run both hold one RobotCore per robot.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from coordinator.group_step import GroupOutput, GroupState, GroupStep, MemberInput
from tracking.ekf import Estimate, Reading
from tracking.events import Event
from tracking.methods import Method, ZoneKnowledge
from tracking.scenario import Scenario

from .solo_step import SoloOutput, SoloStep

NOMINAL, SENSING_ATTACKED, JAMMED, ESCAPING = "nominal", "sensing_attacked", "jammed", "escaping"


@dataclass(frozen=True)
class Condition:
    """The robot's own view of itself this step (from its backend / the world)."""

    sensing_ok: bool
    comm_ok: bool
    new_sensing: tuple[int, ...] = ()
    new_comm: tuple[int, ...] = ()


def mode_of(cond: Condition) -> str:
    if not cond.comm_ok:
        return JAMMED if cond.sensing_ok else ESCAPING
    return NOMINAL if cond.sensing_ok else SENSING_ATTACKED


class RobotCore:
    def __init__(self, scenario: Scenario, method: Method | str, robot: int):
        self.sc = scenario
        self.id = robot
        self.method = Method(method)
        self.group_step = GroupStep(scenario, method)
        self.solo = SoloStep(scenario, method, robot)
        self.knowledge = ZoneKnowledge()
        self.group_state = GroupState(
            Estimate.initial(np.array([t.start for t in scenario.targets]), scenario.estimator.P0))
        self.local: Estimate | None = None  # set while the robot plans alone

    def learn(self, step: int, cond: Condition) -> list[Event]:
        """Attacks reveal their zones to the attacked robot (the group hears it from the
        member input, at once for sensing zones, on rejoin for comm zones)."""
        events = []
        for l in cond.new_sensing:
            events.append(Event(step, self.id, "sensing_attack", {"zone": f"sensing{l}"}))
            if l not in self.knowledge.sensing:
                self.knowledge = self.knowledge.with_sensing(l)
                events.append(Event(step, self.id, "zone_known", {"zone": f"sensing{l}"}))
        for k in cond.new_comm:
            events.append(Event(step, self.id, "comm_attack", {"zone": f"comm{k}"}))
            if k not in self.knowledge.comm:
                self.knowledge = self.knowledge.with_comm(k)
                events.append(Event(step, self.id, "zone_known", {"zone": f"comm{k}"}))
        return events

    def member_input(self, position: np.ndarray, cond: Condition,
                     readings: list[Reading]) -> MemberInput:
        """What this robot sends its coordinator; a robot coming back brings its estimate."""
        rejoin, self.local = self.local, None
        return MemberInput(self.id, np.asarray(position, float), cond.sensing_ok,
                           readings if cond.sensing_ok else [], self.knowledge, rejoin)

    def coordinate(self, step: int, members: list[MemberInput]) -> GroupOutput:
        return self.group_step.step(self.group_state, step, members, self.id)

    def receive_group(self, state: GroupState, knowledge: ZoneKnowledge) -> None:
        """The coordinator's published state; every member keeps it."""
        self.group_state = state
        self.knowledge = knowledge

    def plan_alone(self, position: np.ndarray, cond: Condition,
                   readings: list[Reading]) -> SoloOutput:
        start = self.local if self.local is not None else self.group_state.estimate
        out = self.solo.step(start, position, cond.sensing_ok, readings, self.knowledge)
        self.local = out.estimate
        return out

    def estimate(self) -> Estimate:
        return self.local if self.local is not None else self.group_state.estimate
