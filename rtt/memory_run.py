"""The in-memory reference run: world, every robot and every group in one process.

It drives exactly the objects the distributed runtime drives (World, SimRobot, RobotCore),
in the same order, so its metrics are the reference the Zenoh run must reproduce.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from coordinator.election import elect
from agents.robot_core import Condition, RobotCore, mode_of
from sim_backend.metrics import MetricsRecorder
from sim_backend.physics import SimRobot
from sim_backend.world import World
from tracking.events import Event
from tracking.methods import Method
from tracking.scenario import Scenario


@dataclass
class Groups:
    """Communication groups: the robots that can reach each other form one, a jammed robot
    is alone. The coordinator is the lowest id; the term grows on every change of view."""

    members: tuple[int, ...] = ()
    term: int = 0

    def update(self, connected: list[int]) -> bool:
        new = tuple(sorted(connected))
        if new == self.members:
            return False
        self.members = new
        self.term += 1
        return True


def run_memory(scenario: Scenario, method: Method | str = Method.RESILIENT, seed: int | None = None,
               steps: int | None = None, progress=None) -> MetricsRecorder:
    seed = scenario.seed if seed is None else seed
    steps = scenario.steps if steps is None else steps
    method = Method(method)
    ids = [r.id for r in scenario.robots]
    world = World(scenario, seed)
    robots = {i: SimRobot(scenario, i, seed) for i in ids}
    cores = {i: RobotCore(scenario, method, i) for i in ids}
    rec = MetricsRecorder(scenario.name, method.value, seed, scenario.dt, steps, ids)
    groups = Groups()
    leader: int | None = None
    for step in range(steps):
        positions = {i: robots[i].pose() for i in ids}
        statuses = world.attack(np.array([positions[i] for i in ids]))
        conds = {s.robot: Condition(not s.sensing_attacked, not s.comm_jammed, s.new_sensing,
                                    s.new_comm) for s in statuses}
        for s in statuses:
            if s.sensing_recovered:
                rec.events.append(Event(step, s.robot, "sensing_recover"))
            if s.comm_recovered:
                rec.events.append(Event(step, s.robot, "comm_recover"))
            rec.events.extend(cores[s.robot].learn(step, conds[s.robot]))
        readings = {i: robots[i].measurements(world.targets, conds[i].sensing_ok) for i in ids}
        connected = [i for i in ids if conds[i].comm_ok]
        groups.update(connected)
        commands: dict[int, np.ndarray] = {}
        if connected:
            new_leader = elect(connected, {i: cores[i].group_state.step for i in connected})
            if new_leader != leader:
                if leader is not None:
                    rec.leader_changes += 1
                rec.events.append(Event(step, new_leader, "leader", {"term": groups.term}))
                leader = new_leader
            members = [cores[i].member_input(positions[i], conds[i], readings[i])
                       for i in connected]
            out = cores[leader].coordinate(step, members)
            rec.events.extend(out.events)
            rec.solve_ms.append(out.plan.solve_ms)
            for i in connected:
                cores[i].receive_group(out.state, out.knowledge[i])
            commands.update(out.commands)
        for i in ids:
            if not conds[i].comm_ok:
                solo = cores[i].plan_alone(positions[i], conds[i], readings[i])
                rec.solve_ms.append(solo.plan.solve_ms)
                commands[i] = solo.command
        team = (cores[leader].group_state.estimate if connected else cores[min(ids)].estimate())
        rec.record_step(team, world.targets, {i: cores[i].estimate().total_trace() for i in ids},
                        {i: mode_of(conds[i]) for i in ids}, positions)
        rec.time_in_zones_steps += sum(world.inside_any_zone(positions[i]) for i in ids)
        for i in ids:
            robots[i].apply(commands[i])
        world.advance_targets()
        if progress:
            progress(step + 1, steps)
    return rec
