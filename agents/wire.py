"""Between the robot core's dataclasses and the wire messages, losslessly.

Floats travel as float64 and covariances as their three unique entries (the filters keep
them exactly symmetric), so a state that crosses the bus is bit-identical on arrival. That
is what lets the Zenoh run reproduce the in-memory run exactly.
"""

from __future__ import annotations

import numpy as np

from coordinator.election import StateClaim
from coordinator.group_step import GroupState, MemberInput
from tracking.ekf import Estimate, Reading
from tracking.events import Event
from tracking.methods import ZoneKnowledge
from tracking.scenario import Scenario
from transport.messages import (EventInfo, GroupEstimate, Measurement, Plan, Rejoin, Report,
                                ZoneInfo)

from .robot_core import StepReport


def covs_to_wire(covs: np.ndarray) -> list[list[float]]:
    return [[float(p[0, 0]), float(p[0, 1]), float(p[1, 1])] for p in covs]


def covs_from_wire(rows) -> np.ndarray:
    return np.array([[[a, b], [b, c]] for a, b, c in rows], float).reshape(-1, 2, 2)


def estimate_to_wire(est: Estimate) -> tuple[list, list]:
    return est.means.tolist(), covs_to_wire(est.covs)


def estimate_from_wire(means, covs) -> Estimate:
    return Estimate(np.array(means, float).reshape(-1, 2), covs_from_wire(covs))


def zones_to_wire(scenario: Scenario, known: ZoneKnowledge) -> list[ZoneInfo]:
    return ([ZoneInfo.from_zone(scenario.sensing_zones[l], l) for l in sorted(known.sensing)]
            + [ZoneInfo.from_zone(scenario.comm_zones[k], k) for k in sorted(known.comm)])


def zones_from_wire(zones: list[ZoneInfo]) -> ZoneKnowledge:
    return ZoneKnowledge(frozenset(z.index for z in zones if z.kind == "sensing"),
                         frozenset(z.index for z in zones if z.kind == "comm"))


def measurement(scenario: Scenario, m: MemberInput, step: int, t: float) -> Measurement:
    return Measurement(m.robot, step, [float(m.position[0]), float(m.position[1])],
                       m.sensing_ok, [(r.target, r.z[0], r.z[1]) for r in m.readings],
                       zones_to_wire(scenario, m.knowledge), m.term, m.state_step,
                       m.to_merge is not None, m.state_term, m.owner_step, t=t)


def rejoin(scenario: Scenario, m: MemberInput, step: int, t: float) -> Rejoin:
    means, covs = estimate_to_wire(m.to_merge)
    return Rejoin(m.robot, step, means, covs, zones_to_wire(scenario, m.knowledge), m.term,
                  list(m.to_merge_tag), t=t)


def member_input(msg: Measurement, rejoin_msg: Rejoin | None) -> MemberInput:
    pos = tuple(msg.position)
    readings = [Reading(msg.robot, int(j), pos, (rng, brg)) for j, rng, brg in msg.readings]
    local, tag = None, None
    if rejoin_msg is not None:
        local = estimate_from_wire(rejoin_msg.means, rejoin_msg.covs)
        tag = (rejoin_msg.tag[0], rejoin_msg.tag[1])
    return MemberInput(msg.robot, np.array(msg.position, float), msg.sensing_ok, readings,
                       zones_from_wire(msg.zones), local, tag, msg.term, msg.state_step,
                       msg.state_term, msg.owner_step)


def claim(msg: Measurement) -> StateClaim:
    """The claim on the group state a measurement carries (what `choose` reads), without
    converting the rest of it."""
    return StateClaim(msg.state_step, msg.state_term, msg.owner_step)


def plan(term: int, step: int, members: list[int], commands: dict[int, np.ndarray],
         solve_ms: float, ok: bool, t: float, handed=None) -> Plan:
    return Plan(term, step, members, {i: [float(u[0]), float(u[1])] for i, u in commands.items()},
                solve_ms, ok, {i: list(js) for i, js in (handed or {}).items()}, t=t)


def group_estimate(scenario: Scenario, term: int, members: list[int], state: GroupState,
                   t: float) -> GroupEstimate:
    means, covs = estimate_to_wire(state.estimate)
    return GroupEstimate(term, state.step, members, means, covs,
                         zones_to_wire(scenario, state.knowledge), list(state.tag),
                         [list(x) for x in sorted(state.includes)], state.owner_step, t=t)


def group_state(msg: GroupEstimate) -> GroupState:
    return GroupState(estimate_from_wire(msg.means, msg.covs), zones_from_wire(msg.zones),
                      msg.step, (msg.tag[0], msg.tag[1]),
                      frozenset((a, b) for a, b in msg.includes), msg.owner_step)


def report(r: StepReport, position: np.ndarray, command: np.ndarray,
           rejected_by: dict[str, int], t: float, known: ZoneKnowledge | None = None) -> Report:
    """`rejected_by`: what the robot's process dropped so far, by reason."""
    means, covs = estimate_to_wire(r.estimate)
    return Report(r.robot, r.step, r.mode, r.leader, r.term, list(r.members), means, covs,
                  float(r.solve_ms), r.plan_age_steps,
                  [float(position[0]), float(position[1])], [float(command[0]), float(command[1])],
                  [EventInfo(e.kind, e.robot, e.step, e.detail, e.value) for e in r.events],
                  sum(rejected_by.values()), sorted(known.sensing) if known else [],
                  sorted(known.comm) if known else [], dict(rejected_by), t=t)


def step_report(msg: Report) -> StepReport:
    return StepReport(msg.robot, msg.step, msg.mode, msg.leader, msg.term, list(msg.members),
                      estimate_from_wire(msg.means, msg.covs), msg.solve_ms, msg.plan_age_steps,
                      [Event(e.step, e.robot, e.kind, e.detail, e.value) for e in msg.events])
