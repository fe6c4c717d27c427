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

from coordinator.election import Choice, choose
from coordinator.terms import Terms
from coordinator.group_step import (INITIAL_TAG, GroupOutput, GroupState, GroupStep,
                                    MemberInput, Tag, lacks)
from tracking.ekf import Estimate, Reading
from tracking.events import Event, comm_zone, sensing_zone
from tracking.methods import KnowledgePolicy, Method, ZoneKnowledge
from tracking.plan_inputs import plan_input
from tracking.scenario import Scenario

from .solo_step import SoloStep

NOMINAL, SENSING_ATTACKED, JAMMED, ESCAPING, LOCAL = (
    "nominal", "sensing_attacked", "jammed", "escaping", "local")
# A robot whose plan is late (its radio up) holds its last command this many steps before it
# solves its own plan: a coordinator a step late costs its members no CPU.
HOLD_STEPS = 3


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
        self._local_cut = False  # the radio was down at some step of the local episode
        # An estimate the group has not folded in (this robot's side of a healed
        # partition), sent with the next measurement.
        self.pending: tuple[Estimate, Tag] | None = None
        self.terms = Terms(robot)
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
        self._command = np.zeros(2)  # the last command applied
        # Targets beyond its scenario assignment that its coordinator handed it (a dead
        # robot's), measured from the step after the plan that named them.
        self.handed: tuple[int, ...] = ()

    def warm_up(self) -> None:
        """Run each planner once on the starting positions, then reset it (see
        Planner.warm_up): a process does this before it reports ready."""
        sc = self.sc
        starts = {r.id: np.array(r.start, float) for r in sc.robots}
        prior = self.group_state.estimate
        nz = (len(sc.sensing_zones), len(sc.comm_zones))
        known = {i: self.policy.plans_with(self.knowledge, *nz) for i in starts}
        ids = sorted(starts)
        self.group_step.planner.warm_up(plan_input(
            sc, ids, starts, ids, {i: True for i in ids}, prior, known))
        self.solo.planner.warm_up(plan_input(
            sc, [self.id], {self.id: starts[self.id]}, [self.id], {self.id: True}, prior,
            {self.id: known[self.id]}, single=True))

    # 1 ---------------------------------------------------------------------------------
    def sense(self, step: int, cond: Condition, position: np.ndarray,
              readings: list[Reading]) -> MemberInput | None:
        self._cond, self._position = cond, np.asarray(position, float)
        self._readings = readings if cond.sensing_ok else []
        self._events, self._solve_ms = self._learn(step, cond), 0.0
        self._rejoin_tag = None
        if not cond.comm_ok:
            return None
        if self.local is not None and not self._local_cut:
            # It planned alone with its radio up (its plan came late): its measurements
            # reached the group all along, so there is nothing to merge back. Merging every
            # such estimate by CI made one late step cost the next coordinator a merge per
            # member, which made that plan late too (seen at 16 robots, wall clock).
            self.local = None
            rejoin, tag = None, None
        elif self.local is not None:
            rejoin, tag = self.local, self.local_tag
            self.local = None
        elif self.pending is not None:
            rejoin, tag = self.pending
        else:
            rejoin, tag = None, None
        self.pending = None
        self._rejoin_tag = tag
        return MemberInput(self.id, self._position, cond.sensing_ok, self._readings,
                           self.knowledge, rejoin, tag, self.terms.heard, self.group_state.step,
                           self.group_state.tag[1], self.group_state.owner_step)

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
    def elect(self, step: int, members: list[MemberInput], view: tuple[int, ...] | None = None,
              choice: Choice | None = None, lost=()) -> Choice:
        """Who plans `view` (default: the members heard this step, itself included): by
        coordinator.election.choose on the members' claims (lockstep and in memory, every
        member's input at hand), or `choice` as the caller judged it (wall clock). Only a
        coordinator in its own name opens a term; a deputy standing in plans under the
        absent coordinator's, which every member keeps as its leader."""
        for m in members:
            self.terms.hear(m.term)
        self.view = tuple(sorted(view if view is not None else (m.robot for m in members)))
        if choice is None:
            choice = choose(step, {m.robot: m.claim() for m in members}, lost)
        if choice.planner == self.id and not choice.stand_in:
            term, _ = self.terms.coordinate(self.view)
            if self.leader != self.id:
                self._events.append(Event(step, self.id, "leader", value=term))
        self.leader = choice.owner
        return choice

    def join(self, leader: int, view) -> None:
        """Wall clock, a plain member: it did not elect; the plan it got names the leader
        and the view (its members)."""
        self.view = tuple(sorted(view))
        self.leader = leader

    @property
    def term(self) -> int:
        """The term it acts under: the one it opened as coordinator, else the one it follows."""
        return self.terms.current

    def accepts(self, plan_term: int) -> bool:
        """A plan of an older term than this robot's fence is never applied."""
        return self.terms.accepts(plan_term)

    # 3 ---------------------------------------------------------------------------------
    def lead(self, step: int, members: list[MemberInput], lost=(),
             on_state=None) -> GroupOutput:
        """Coordinate `members`; `lost` robots are dead and their targets are the group's.
        `on_state`: see GroupStep.step (the new group state, before the solve)."""
        out = self.group_step.step(self.group_state, step, members, self.id, self.term, lost,
                                   on_state)
        self._events.extend(out.events)
        self._solve_ms = out.plan.solve_ms
        return out

    # 4 ---------------------------------------------------------------------------------
    def follow(self, state: GroupState, command: np.ndarray, term: int,
               handed=()) -> np.ndarray:
        """Apply the coordinator's plan (of `term`) and keep its state (to coordinate next,
        if need be). `handed`: the targets the plan hands this robot beyond its own."""
        self.terms.follow(term)
        self.handed = tuple(sorted({int(j) for j in handed if 0 <= j < len(self.sc.targets)}))
        held = self.group_state
        if lacks(state, held) and self._rejoin_tag is None:
            self.pending = (held.estimate, held.tag)
        self.group_state = state
        self.knowledge = self.policy.knows(state.knowledge, self.knowledge)
        self.plan_age = 0
        self._mode = mode_of(self._cond)
        self._command = np.asarray(command, float)
        return self._command

    def alone(self, step: int, reason: str | None = None,
              late_command: np.ndarray | None = None) -> np.ndarray:
        """Plan with its own EKF: cut off (jammed), or (`reason="local"`) no plan in time.
        `late_command`: this robot's command in its coordinator's newest plan, which came
        after its deadline; it is held instead of the last applied one, and the robot does
        not solve alone while such plans keep coming."""
        if late_command is not None:
            self._command = np.asarray(late_command, float)
        self.view = (self.id,)
        if reason != LOCAL:
            # Cut off, it coordinates a group of itself: a term of its own names its local
            # estimate. A robot whose plan is merely late opens none: that made every late
            # member force a new term on its coordinator, and each new term made the
            # members' held states look like another group's, to be merged back.
            self.terms.solo()
        self.leader = -1
        if self.local is None:
            self.local_tag = (self.id, self.term)
            self._local_cut = False
        self._local_cut |= not self._cond.comm_ok
        start = self.local if self.local is not None else self.group_state.estimate
        if reason == LOCAL and (self.plan_age < HOLD_STEPS or late_command is not None):
            out = self.solo.hold(start, self._position, self._cond.sensing_ok, self._readings,
                                 self.knowledge, self._command)
        else:
            out = self.solo.step(start, self._position, self._cond.sensing_ok,
                                 self._readings, self.knowledge)
        self.local = out.estimate
        self._solve_ms = out.plan.solve_ms
        if self._cond.comm_ok:
            self.plan_age += 1
        self._mode = reason or mode_of(self._cond)
        self._command = np.asarray(out.command, float)
        return out.command

    def late(self, step: int, late_command: np.ndarray | None = None) -> np.ndarray:
        """Wall clock: its coordinator is there (a plan named it within the lease) but no
        plan for this step came in time. It keeps the group's state, term and leader and
        holds the late plan's command (else its last), clipped: no EKF, no solve, nothing
        to merge back, since its readings went to the coordinator in its measurement.
        Planning alone here made every late member cost a solve and, later, a merge at the
        coordinator, and that made the next plan late too. (It has no estimate of its own
        here: `sense` handed any to the group as a rejoin.)"""
        if late_command is not None:
            self._command = np.asarray(late_command, float)
        self._command = self.solo.coast(self.group_state.estimate, self._position,
                                        self._cond.sensing_ok, self.knowledge, self._command)
        self._solve_ms = 0.0
        if self._cond.comm_ok:
            self.plan_age += 1
        self._mode = LOCAL
        return self._command

    def report(self, step: int) -> StepReport:
        members = list(self.view) if self.leader >= 0 else [self.id]
        return StepReport(self.id, step, self._mode, self.leader, self.term, members,
                          self.estimate(), self._solve_ms, self.plan_age, self._events)

    def estimate(self) -> Estimate:
        return self.local if self.local is not None else self.group_state.estimate
