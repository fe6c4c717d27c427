"""The in-memory reference run: world, every robot and every group in one process.

It drives the objects the distributed runtime drives (World, SimRobot, RobotCore), phase
by phase in the order the Zenoh processes do, so its metrics are the reference the Zenoh
run must reproduce.
"""

from __future__ import annotations

import time

import numpy as np

from agents.robot_core import Condition, RobotCore
from coordinator.election import choose
from sim_backend.metrics import MetricsRecorder
from sim_backend.physics import SimRobot
from sim_backend.radio import groups as radio_groups
from sim_backend.world import World, recovery_events
from tracking.methods import Method
from tracking.scenario import Scenario


def run_memory(scenario: Scenario, method: Method | str = Method.RESILIENT, seed: int | None = None,
               steps: int | None = None, progress=None) -> MetricsRecorder:
    seed = scenario.seed if seed is None else seed
    steps = scenario.steps if steps is None else steps
    method = Method(method)
    ids = [r.id for r in scenario.robots]
    world = World(scenario, seed)
    robots = {i: SimRobot(scenario, i, seed) for i in ids}
    cores = {i: RobotCore(scenario, method, i) for i in ids}
    rec = MetricsRecorder(scenario.name, method.value, seed, scenario.dt, steps, ids,
                          source=scenario.source)
    for step in range(steps):
        t_step = time.perf_counter()
        positions = {i: robots[i].pose() for i in ids}
        statuses = world.attack(np.array([positions[i] for i in ids]))
        conds = {s.robot: Condition(not s.sensing_attacked, not s.comm_jammed, s.new_sensing,
                                    s.new_comm) for s in statuses}
        truth = world.targets.copy()
        inputs = {i: cores[i].sense(step, conds[i], positions[i],
                                    robots[i].measurements(truth, conds[i].sensing_ok,
                                                           cores[i].handed))
                  for i in ids}
        commands = {}
        groups = radio_groups(ids, {i for i in ids if not conds[i].comm_ok})
        for group in groups:
            members = [inputs[i] for i in group if inputs[i] is not None]
            if not members:
                commands[group[0]] = cores[group[0]].alone(step)
                continue
            # One choice for the group (every member's input is at hand); each core still
            # takes it in, for its terms, view and leader.
            choice = choose(step, {m.robot: m.claim() for m in members})
            for i in group:
                cores[i].elect(step, members, choice=choice)
            planner = choice.planner
            out = cores[planner].lead(step, members)
            for i in group:
                commands[i] = cores[i].follow(out.state, out.commands[i], cores[planner].term,
                                              out.handed.get(i, ()))
        rec.record_step(truth, {i: cores[i].report(step) for i in ids}, positions,
                        sum(world.inside_any_zone(positions[i]) for i in ids),
                        recovery_events(step, statuses), groups)
        for i in ids:
            robots[i].apply(commands[i])
        world.advance_targets()
        rec.step_ms.append(1e3 * (time.perf_counter() - t_step))
        if progress:
            progress(step + 1, steps)
    return rec
