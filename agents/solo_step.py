"""What a robot does alone in one step, when jammed or its plan is stale, without I/O.

It runs its own EKF (seeded with the last group estimate it had) on its own readings and
solves the single-robot plan (c* = 0, its own zones). Jammed and sensing-attacked, it drops
the trace term and escapes with least effort.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tracking.ekf import Estimate, Reading, predict, update
from tracking.methods import KnowledgePolicy, Method, ZoneKnowledge
from tracking.plan_inputs import plan_input, shape_for
from tracking.planner import PlanResult, fallback_command, planner_for
from tracking.scenario import Scenario


@dataclass
class SoloOutput:
    command: np.ndarray
    estimate: Estimate
    plan: PlanResult
    escaping: bool


class SoloStep:
    def __init__(self, scenario: Scenario, method: Method | str, robot: int):
        self.sc = scenario
        self.policy = KnowledgePolicy.of(method)
        self.robot = robot
        self.planner = planner_for(shape_for(scenario, 1), scenario.dt, scenario.sensor,
                                   scenario.planner.max_iter)

    def _prepare(self, estimate: Estimate, position: np.ndarray, sensing_ok: bool,
                 readings: list[Reading], knowledge: ZoneKnowledge):
        """Its own EKF on its own readings, and the single-robot plan's parameters."""
        sc = self.sc
        est = update(predict(estimate, sc.estimator.Q), readings if sensing_ok else [], sc.sensor,
                     sc.estimator.filter)
        return est, self._plan_input(est, position, sensing_ok, knowledge)

    def _plan_input(self, est: Estimate, position: np.ndarray, sensing_ok: bool,
                    knowledge: ZoneKnowledge):
        sc = self.sc
        knowledge = self.policy.plans_with(knowledge, len(sc.sensing_zones), len(sc.comm_zones))
        return plan_input(sc, [self.robot], {self.robot: position}, [self.robot],
                          {self.robot: sensing_ok}, predict(est, sc.estimator.Q),
                          {self.robot: knowledge}, single=True, escape=not sensing_ok)

    def step(self, estimate: Estimate, position: np.ndarray, sensing_ok: bool,
             readings: list[Reading], knowledge: ZoneKnowledge) -> SoloOutput:
        est, inp = self._prepare(estimate, position, sensing_ok, readings, knowledge)
        result = self.planner.solve(inp)
        return SoloOutput(result.u[0].copy(), est, result, not sensing_ok)

    def hold(self, estimate: Estimate, position: np.ndarray, sensing_ok: bool,
             readings: list[Reading], knowledge: ZoneKnowledge,
             last_command: np.ndarray) -> SoloOutput:
        """The cheap step of a robot whose plan is late: its own EKF, and the last command
        held (clipped to the box, away from a known zone it is inside) instead of a solve.
        A solve per late step made lateness feed itself on a loaded machine: the extra CPU
        of every robot planning alone made the next plan late too."""
        est, inp = self._prepare(estimate, position, sensing_ok, readings, knowledge)
        u = fallback_command(inp, np.asarray(last_command, float).reshape(1, 2), None, None,
                             self.sc.dt)
        sh = self.planner.shape
        result = PlanResult(u, np.zeros((1, sh.sensing_slots)), np.zeros((1, sh.comm_slots)),
                            ok=False, fallback=True, iterations=0, solve_ms=0.0,
                            objective=float("nan"))
        return SoloOutput(u[0].copy(), est, result, not sensing_ok)

    def coast(self, estimate: Estimate, position: np.ndarray, sensing_ok: bool,
              knowledge: ZoneKnowledge, last_command: np.ndarray) -> np.ndarray:
        """The last command, clipped to the box and away from a known zone it is inside,
        with no EKF: for a member whose coordinator is there but late (its readings went
        to the coordinator, so the group's estimate is the one to keep)."""
        inp = self._plan_input(estimate, position, sensing_ok, knowledge)
        return fallback_command(inp, np.asarray(last_command, float).reshape(1, 2), None, None,
                                self.sc.dt)[0].copy()
