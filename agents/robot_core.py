"""A robot's own state and decisions, without I/O: what it knows, which role it plays.

One control step is four phases, in this order for every robot:

1. `sense`  — learn from this step's attacks, take readings; a robot that can talk
              returns the `MemberInput` it sends its group (None when cut off).
2. `elect`  — from the group's member inputs, the term and the coordinator.
3. `lead`   — the coordinator only: the group step (EKF, CI merges, joint plan).
4. `follow` (the coordinator's output reached it) or `alone` (cut off, or no plan in
   time): the command to apply. Then `report` says what the step did, for the metrics.

The Zenoh agent process calls these phases as messages arrive; the in-memory run calls
them in the same order with the same data, so both give the same numbers.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from coordinator.election import elect
from coordinator.group_step import (INITIAL_TAG, GroupOutput, GroupState, GroupStep,
                                    MemberInput, Tag)
from tracking.ekf import Estimate, Reading
from tracking.events import Event, comm_zone, sensing_zone
from tracking.methods import KnowledgePolicy, Method, ZoneKnowledge
from tracking.scenario import Scenario

from .solo_step import SoloStep

# Robot ids fit in 8 bits (the wire protocol allows 256 robots).
TERM_ID_BITS = 8

NOMINAL, SENSING_ATTACKED, JAMMED, ESCAPING, LOCAL = (
    "nominal", "sensing_attacked", "jammed", "escaping", "local")


@dataclass(frozen=True)
class Condition:
    """The robot's own view of itself this step (from its backend / the world)."""

    sensing_ok: bool
    comm_ok: bool
    new_sensing: tuple[int, ...] = ()
    new_comm: tuple[int, ...] = ()


@dataclass
class StepReport:
    """What one robot held and did at one step: the referee's input for the metrics."""

    robot: int
    step: int
    mode: str
    leader: int  # whose plan it applied; −1 when it planned alone
    term: int
    members: list[int]
    estimate: Estimate
    solve_ms: float
    plan_age_steps: int
    events: list[Event] = field(default_factory=list)


def mode_of(cond: Condition) -> str:
    if not cond.comm_ok:
        return JAMMED if cond.sensing_ok else ESCAPING
    return NOMINAL if cond.sensing_ok else SENSING_ATTACKED


class RobotCore:
    def __init__(self, scenario: Scenario, method: Method | str, robot: int):
        self.sc = scenario
        self.id = robot
        self.policy = KnowledgePolicy.of(method)
        self.group_step = GroupStep(scenario, method)
        self.solo = SoloStep(scenario, method, robot)
        self.knowledge = (ZoneKnowledge.everything(len(scenario.sensing_zones),
                                                   len(scenario.comm_zones))
                          if self.policy.all_known else ZoneKnowledge())
        starts = np.array([t.start for t in scenario.targets], float)
        self.group_state = GroupState(Estimate.initial(starts, scenario.estimator.P0))
        self.local: Estimate | None = None  # set while the robot plans alone
        self.local_tag: Tag = INITIAL_TAG
        # An estimate the group has not folded in (this robot's side of a healed
        # partition), sent with the next measurement.
        self.pending: tuple[Estimate, Tag] | None = None
        self.term = 0
        self.view: tuple[int, ...] = ()
        self.leader = -1
        self.plan_age = 0
        # Per-step scratch, reset by `sense`.
        self._cond = Condition(True, True)
        self._position = np.zeros(2)
        self._readings: list[Reading] = []
        self._events: list[Event] = []
        self._solve_ms = 0.0
        self._mode = NOMINAL
        self._rejoin_tag: Tag | None = None

    # 1 ---------------------------------------------------------------------------------
    def sense(self, step: int, cond: Condition, position: np.ndarray,
              readings: list[Reading]) -> MemberInput | None:
        self._cond, self._position = cond, np.asarray(position, float)
        self._readings = readings if cond.sensing_ok else []
        self._events, self._solve_ms = self._learn(step, cond), 0.0
        self._rejoin_tag = None
        if not cond.comm_ok:
            return None
        if self.local is not None:
            rejoin, tag = self.local, self.local_tag
            self.local = None
        elif self.pending is not None:
            rejoin, tag = self.pending
        else:
            rejoin, tag = None, None
        self.pending = None
        self._rejoin_tag = tag
        return MemberInput(self.id, self._position, cond.sensing_ok, self._readings,
                           self.knowledge, rejoin, tag, self.term, self.group_state.step)

    def _learn(self, step: int, cond: Condition) -> list[Event]:
        """An attack reveals its zone to the attacked robot; the group hears of it through
        the member input (at once for sensing zones, on rejoin for comm zones)."""
        events = []
        for l in cond.new_sensing:
            events.append(Event(step, self.id, "sensing_attack", sensing_zone(l)))
            if l not in self.knowledge.sensing:
                self.knowledge = self.knowledge.with_sensing(l)
                events.append(Event(step, self.id, "zone_known", sensing_zone(l)))
        for k in cond.new_comm:
            events.append(Event(step, self.id, "comm_attack", comm_zone(k)))
            if k not in self.knowledge.comm:
                self.knowledge = self.knowledge.with_comm(k)
                events.append(Event(step, self.id, "zone_known", comm_zone(k)))
        return events

    # 2 ---------------------------------------------------------------------------------
    def elect(self, step: int, members: list[MemberInput]) -> int:
        """Term and coordinator from the members heard this step (itself included)."""
        self._set_view(tuple(sorted(m.robot for m in members)),
                       max(m.term for m in members))
        leader = elect(list(self.view), {m.robot: m.state_step for m in members})
        if leader == self.id and self.leader != self.id:
            self._events.append(Event(step, self.id, "leader", value=self.term))
        self.leader = leader
        return leader

    def _set_view(self, view: tuple[int, ...], heard_term: int) -> None:
        """The term grows on every change of view, past any term heard.

        A term is (epoch, lowest id of the view) packed as epoch·256 + id: two partitions
        that change view at the same moment get different terms, and the view after a heal
        outranks both.
        """
        if view != self.view:
            epoch = max(self.term, heard_term) >> TERM_ID_BITS
            self.term = ((epoch + 1) << TERM_ID_BITS) | view[0]
            self.view = view

    # 3 ---------------------------------------------------------------------------------
    def lead(self, step: int, members: list[MemberInput]) -> GroupOutput:
        out = self.group_step.step(self.group_state, step, members, self.id, self.term)
        self._events.extend(out.events)
        self._solve_ms = out.plan.solve_ms
        return out

    # 4 ---------------------------------------------------------------------------------
    def follow(self, state: GroupState, command: np.ndarray) -> np.ndarray:
        """Apply the coordinator's plan and keep its state (to coordinate next, if need be)."""
        held = self.group_state
        if held.tag not in state.includes and held.step >= 0 and self._rejoin_tag is None:
            self.pending = (held.estimate, held.tag)
        self.group_state = state
        self.knowledge = self.policy.knows(state.knowledge, self.knowledge)
        self.plan_age = 0
        self._mode = mode_of(self._cond)
        return np.asarray(command, float)

    def alone(self, step: int, reason: str | None = None) -> np.ndarray:
        """Plan with its own EKF: cut off (jammed), or (`reason="local"`) no plan in time."""
        self._set_view((self.id,), self.term)
        self.leader = -1
        if self.local is None:
            self.local_tag = (self.id, self.term)
        start = self.local if self.local is not None else self.group_state.estimate
        out = self.solo.step(start, self._position, self._cond.sensing_ok, self._readings,
                             self.knowledge)
        self.local = out.estimate
        self._solve_ms = out.plan.solve_ms
        if self._cond.comm_ok:
            self.plan_age += 1
        self._mode = reason or mode_of(self._cond)
        return out.command

    def report(self, step: int) -> StepReport:
        members = list(self.view) if self.leader >= 0 else [self.id]
        return StepReport(self.id, step, self._mode, self.leader, self.term, members,
                          self.estimate(), self._solve_ms, self.plan_age, self._events)

    def estimate(self) -> Estimate:
        return self.local if self.local is not None else self.group_state.estimate
