"""Lockstep: the world moves each member by its coordinator's plan, not by its report.

A lockstep step went world → robots (status) → coordinator (measurements) → members
(plan) → world (reports): four messages in a row. A member applies its coordinator's plan
as it comes, and its motion is the physics the world owns (`tracking.dynamics`), so the
world moves it by the plan itself and sends the next status without waiting for its
report: three messages. The reports still come, for the record and to check each move.
"""

from __future__ import annotations

import logging

import numpy as np

from tracking.dynamics import step_robot
from tracking.scenario import Scenario
from transport.gate import LockstepRadio

log = logging.getLogger("rtt.world")


def planned_command(robot: int, group, plan_of, passes) -> np.ndarray | None:
    """The command `robot` applies this step by its coordinator's plan, or None while that
    is not known. The plan is that of a robot of its radio `group` that names it
    (`plan_of(sender)`: the sender's plan of the step, or None), and the robot's radio must
    pass it and its estimate (`passes(sender, kind)`, the member's own LockstepRadio
    verdict): a member that never hears its plan plans alone, and its report says so."""
    for c in group:
        p = plan_of(c)
        if p is None or robot not in p.commands:
            continue
        if c != robot and not (passes(c, "plan") and passes(c, "estimate")):
            return None
        return np.asarray(p.commands[robot], float)
    return None


class PlanMoves:
    """Where the plans moved each robot: (step, position after it), one entry per robot."""

    def __init__(self, scenario: Scenario, radio: LockstepRadio):
        self.sc = scenario
        self.radio = radio
        self._moved: dict[int, tuple[int, np.ndarray]] = {}
        self.corrected = 0  # reports that disagreed with a move (metrics `moves_corrected`)

    def moved(self, robot: int, step: int) -> bool:
        return self._moved.get(robot, (-1,))[0] == step

    def after(self, robot: int, step: int) -> np.ndarray | None:
        """Where the plan of `step` moved `robot`, if it did."""
        m = self._moved.get(robot)
        return m[1].copy() if m is not None and m[0] == step else None

    def update(self, k: int, t: float, group_of: dict, todo, positions: dict,
               plan_of) -> None:
        """Move each robot of `todo` (live, not reported, not moved yet) whose plan of step
        k has come: `plan_of(sender)` is that sender's plan, `positions` where each robot
        was at step k."""
        for i in todo:
            if self.moved(i, k):
                continue
            u = planned_command(i, group_of.get(i, [i]), plan_of,
                                lambda c, kind: self.radio.passes(c, i, kind, k, t))
            if u is not None:
                spec = self.sc.robots[i]
                self._moved[i] = (k, step_robot(positions[i], u, self.sc.dt, spec.u_max,
                                                self.sc.bounds.as_tuple()))

    def check(self, step: int, reports: dict) -> None:
        """A report that disagrees with the move made for it (a member that did not apply
        its plan, which lockstep's one rule for who plans should rule out): counted and
        logged; the report's position holds from the next step."""
        for i, r in reports.items():
            moved = self.after(i, step)
            if r is not None and moved is not None \
                    and not np.array_equal(np.asarray(r.position, float), moved):
                self.corrected += 1
                log.warning("step %d: robot %d reports %s, its plan moved it to %s", step, i,
                            r.position, moved.tolist())
