"""What a coordinator does for its communication group in one control step, without I/O.

Fed the members' poses, readings, knowledge and any rejoining member's local estimate, it
returns per-robot commands, the new group state and the events it caused. The Zenoh
coordinator and the in-memory run drive this same object; the state it returns is plain
data that every member keeps, so whoever coordinates next continues from it.
"""

from __future__ import annotations

from collections.abc import Callable, Collection
from dataclasses import dataclass, field

import numpy as np

from coordinator.election import StateClaim
from coordinator.terms import owner_of
from tracking.assignment import reassigned
from tracking.ekf import Estimate, Reading, predict, update
from tracking.events import Event, comm_zone, sensing_zone
from tracking.fusion import merge_estimates
from tracking.methods import KnowledgePolicy, Method, ZoneKnowledge
from tracking.plan_inputs import plan_input, shape_for
from tracking.planner import PlanResult, planner_for
from tracking.scenario import Scenario


Tag = tuple[int, int]
# Every robot starts from the same prior; its tag names that common origin.
INITIAL_TAG: Tag = (-1, 0)
# Tags a group state remembers (the newest terms): a member's held state is older than
# this many changes of term only after a long absence, and then it is merged once more.
LINEAGE_TAGS = 32


def _recent(tags: set) -> frozenset:
    return frozenset(sorted(tags, key=lambda t: (t[1], t[0]))[-LINEAGE_TAGS:])


@dataclass
class GroupState:
    """The group's shared state after a step: what a new coordinator needs to go on.

    `tag` names the estimate (the coordinator and term that produced it, or a lone robot's
    id and term); `includes` the tags of every estimate folded into it this step. A member
    whose held tag is not among them holds information the group lacks (the other side of
    a healed partition) and sends it back for a merge.
    """

    estimate: Estimate
    knowledge: ZoneKnowledge = ZoneKnowledge()
    step: int = -1
    tag: Tag = INITIAL_TAG
    includes: frozenset[Tag] = frozenset({INITIAL_TAG})
    # The last step the coordinator owning `tag`'s term planned itself (a deputy's stand-in
    # carries it on): how long that coordinator has been away (coordinator.election).
    owner_step: int = -1


@dataclass
class MemberInput:
    robot: int
    position: np.ndarray
    sensing_ok: bool
    readings: list[Reading] = field(default_factory=list)
    knowledge: ZoneKnowledge = ZoneKnowledge()  # what the robot itself has learned
    # An estimate the group lacks (the member's local one, or another group's), carried to
    # it by a Rejoin message, and its tag.
    to_merge: Estimate | None = None
    to_merge_tag: Tag | None = None
    term: int = 0  # the highest term it has seen
    state_step: int = -1  # step of the group state it holds (for the election)
    state_term: int = 0  # the term that state was planned under
    owner_step: int = -1  # the state's owner_step

    def claim(self) -> StateClaim:
        return StateClaim(self.state_step, self.state_term, self.owner_step)


@dataclass
class GroupOutput:
    commands: dict[int, np.ndarray]
    state: GroupState
    knowledge: dict[int, ZoneKnowledge]  # what each member knows after the step
    plan: PlanResult
    events: list[Event]
    # member → targets it tracks beyond the scenario's assignment (a dead robot's): the
    # plan carries them, so the member measures them from the next step on
    handed: dict[int, tuple[int, ...]] = field(default_factory=dict)


def lacks(state: GroupState, held: GroupState) -> bool:
    """Whether a group's new `state` lacks what a member `held` before it: an estimate of a
    lineage the state never folded in (the other side of a healed partition), which the
    member then sends back to be merged once. The common prior (step −1) is everyone's."""
    return held.tag not in state.includes and held.step >= 0


class GroupStep:
    """One coordinator's step. Holds the planner (built once per team size) between steps."""

    def __init__(self, scenario: Scenario, method: Method | str):
        self.sc = scenario
        self.policy = KnowledgePolicy.of(method)
        self.ids = [r.id for r in scenario.robots]
        self.planner = planner_for(shape_for(scenario, len(self.ids)), scenario.dt,
                                   scenario.sensor, scenario.planner.max_iter)

    def step(self, state: GroupState, step: int, members: list[MemberInput],
             leader: int, term: int, lost: Collection[int] = (),
             on_state: Callable[[GroupState], None] | None = None) -> GroupOutput:
        """`lost`: robots known dead (their liveliness gone); their targets go to this
        group (tracking.assignment) unless the scenario keeps the fixed assignment.
        `on_state`: called with the step's new group state as soon as it is known, before
        the solve (the state does not depend on the plan), so a coordinator can send its
        estimate while it solves: its members then wait only for the plan."""
        sc, pol = self.sc, self.policy
        events: list[Event] = []
        est = predict(state.estimate, sc.estimator.Q)
        # The lineage: every tag already folded into the state it continues, so a member
        # holding an older state of this same lineage (a step late, or from before a term
        # change) is not taken for the other side of a partition and merged back again.
        includes = {state.tag, *state.includes}
        for m in members:
            # Several members of a healed partition bring the same estimate: merge it once.
            if m.to_merge is not None and m.to_merge_tag not in includes:
                est = merge_estimates(est, predict(m.to_merge, sc.estimator.Q))
                includes.add(m.to_merge_tag)
                events.append(Event(step, m.robot, "merge", value=leader))
        group_k = state.knowledge
        if pol.shares:
            for m in members:
                # A zone new to the group is an event of the robot that brought it.
                events += [Event(step, m.robot, "zone_known", sensing_zone(l))
                           for l in sorted(m.knowledge.sensing - group_k.sensing)]
                events += [Event(step, m.robot, "zone_known", comm_zone(k))
                           for k in sorted(m.knowledge.comm - group_k.comm)]
                group_k = group_k | m.knowledge
        est = update(est, [r for m in members if m.sensing_ok for r in m.readings], sc.sensor,
                     sc.estimator.filter)
        knowledge = {m.robot: pol.knows(group_k, m.knowledge) for m in members}
        owner_step = step if owner_of(term) == leader else state.owner_step
        new_state = GroupState(est, group_k, step, (leader, term), _recent(includes),
                               owner_step)
        if on_state is not None:
            on_state(new_state)
        prior = predict(est, sc.estimator.Q)
        member_ids = [m.robot for m in members]
        positions = {i: np.array(sc.robots[i].start, float) for i in self.ids}
        positions.update({m.robot: m.position for m in members})
        can_sense = {m.robot: m.sensing_ok for m in members}
        nz = (len(sc.sensing_zones), len(sc.comm_zones))
        plan_k = {i: pol.plans_with(knowledge.get(i, ZoneKnowledge()), *nz) for i in self.ids}
        assignment = None
        if lost and sc.planner.reassign_lost:
            assignment = reassigned(sc.assignment_array(), self.ids, member_ids, lost,
                                    positions, prior.means)
        result = self.planner.solve(plan_input(sc, self.ids, positions, member_ids, can_sense,
                                               prior, plan_k, assignment=assignment))
        commands = {i: result.u[self.ids.index(i)].copy() for i in member_ids}
        return GroupOutput(commands, new_state, knowledge, result, events,
                           {} if assignment is None else handed(sc.assignment_array(),
                                                                assignment, self.ids, member_ids))


def handed(fixed: np.ndarray, assignment: np.ndarray, ids: list[int],
           members: list[int]) -> dict[int, tuple[int, ...]]:
    """Each member's targets in `assignment` that the scenario's `fixed` one does not give it."""
    out = {}
    for i in members:
        r = ids.index(i)
        extra = tuple(int(j) for j in np.flatnonzero((assignment[r] > 0) & (fixed[r] <= 0)))
        if extra:
            out[i] = extra
    return out
