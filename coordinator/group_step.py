"""What a coordinator does for its communication group in one control step, without I/O.

Fed the members' poses, readings, knowledge and any rejoining member's local estimate, it
returns per-robot commands, the new group state and the events it caused. The Zenoh
coordinator and the in-memory run drive this same object; the state it returns is plain
data that every member keeps, so whoever coordinates next continues from it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from tracking.ekf import Estimate, Reading, predict, update
from tracking.events import Event
from tracking.fusion import merge_estimates
from tracking.methods import KnowledgePolicy, Method, ZoneKnowledge
from tracking.plan_inputs import plan_input, shape_for
from tracking.planner import PlanResult, planner_for
from tracking.scenario import Scenario


@dataclass
class GroupState:
    """The group's shared state after a step: what a new coordinator needs to go on."""

    estimate: Estimate
    knowledge: ZoneKnowledge = ZoneKnowledge()
    step: int = -1


@dataclass
class MemberInput:
    robot: int
    position: np.ndarray
    sensing_ok: bool
    readings: list[Reading] = field(default_factory=list)
    knowledge: ZoneKnowledge = ZoneKnowledge()  # what the robot itself has learned
    rejoin: Estimate | None = None  # its local estimate, on the step it comes back


@dataclass
class GroupOutput:
    commands: dict[int, np.ndarray]
    state: GroupState
    knowledge: dict[int, ZoneKnowledge]  # what each member plans with (and now knows)
    plan: PlanResult
    events: list[Event]


class GroupStep:
    """One coordinator's step. Holds the planner (built once per team size) between steps."""

    def __init__(self, scenario: Scenario, method: Method | str):
        self.sc = scenario
        self.policy = KnowledgePolicy.of(method)
        self.ids = [r.id for r in scenario.robots]
        self.planner = planner_for(shape_for(scenario, len(self.ids)), scenario.dt,
                                   scenario.sensor)

    def step(self, state: GroupState, step: int, members: list[MemberInput],
             leader: int) -> GroupOutput:
        sc, pol = self.sc, self.policy
        events: list[Event] = []
        est = predict(state.estimate, sc.estimator.Q)
        for m in members:
            if m.rejoin is not None:
                est = merge_estimates(est, predict(m.rejoin, sc.estimator.Q))
                events.append(Event(step, m.robot, "merge", {"leader": leader}))
        group_k = state.knowledge
        if pol.shares:
            for m in members:
                for l in m.knowledge.sensing - group_k.sensing:
                    events.append(Event(step, m.robot, "zone_known",
                                        {"zone": f"sensing{l}", "shared": True}))
                for k in m.knowledge.comm - group_k.comm:
                    events.append(Event(step, m.robot, "zone_known",
                                        {"zone": f"comm{k}", "shared": True}))
                group_k = group_k | m.knowledge
        est = update(est, [r for m in members if m.sensing_ok for r in m.readings], sc.sensor)
        knowledge = {m.robot: self._plans_with(group_k, m.knowledge) for m in members}
        prior = predict(est, sc.estimator.Q)
        member_ids = [m.robot for m in members]
        positions = {i: np.array(sc.robots[i].start, float) for i in self.ids}
        positions.update({m.robot: m.position for m in members})
        can_sense = {m.robot: m.sensing_ok for m in members}
        plan_k = {i: knowledge.get(i, ZoneKnowledge()) for i in self.ids}
        result = self.planner.solve(plan_input(sc, self.ids, positions, member_ids, can_sense,
                                               prior, plan_k))
        commands = {i: result.u[self.ids.index(i)].copy() for i in member_ids}
        new_state = GroupState(est, group_k, step)
        return GroupOutput(commands, new_state, knowledge, result, events)

    def _plans_with(self, group_k: ZoneKnowledge, own: ZoneKnowledge) -> ZoneKnowledge:
        pol = self.policy
        if not pol.uses_zones:
            return ZoneKnowledge()
        if pol.all_known:
            return ZoneKnowledge(frozenset(range(len(self.sc.sensing_zones))),
                                 frozenset(range(len(self.sc.comm_zones))))
        return group_k | own if pol.shares else own
