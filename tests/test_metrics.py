"""Which report speaks for the team (`team_report`): the paper's R^c, the largest group."""

from __future__ import annotations

import numpy as np
import pytest

from agents.robot_core import StepReport
from sim_backend.metrics import team_report
from tracking.ekf import Estimate


def report(robot: int, leader: int, trace: float) -> StepReport:
    est = Estimate(np.zeros((1, 2)), np.array([np.eye(2) * trace / 2]))
    return StepReport(robot, 0, "nominal", leader, 256, [], est, 0.0, 0)


def test_a_stood_in_group_is_the_team_not_its_jammed_coordinators_lone_estimate():
    """Wall clock: robot 0 jammed, its deputy planned the 3 others under its term. Only
    groups whose coordinator reported leading itself counted, so robot 0's lone estimate
    was taken for the team's."""
    reports = {0: report(0, -1, 2.28), **{i: report(i, 0, 1.08) for i in (1, 2, 3)}}
    team = team_report(reports)
    assert team.leader == 0 and team.estimate.total_trace() == pytest.approx(1.08)


def test_the_larger_group_speaks_through_its_coordinator():
    reports = {0: report(0, 0, 0.2), 1: report(1, 0, 0.2),
               **{i: report(i, 2, 0.5) for i in (2, 3, 4, 5)}}
    assert team_report(reports).robot == 2  # 4 robots beat 2, whatever the traces
    reports[2] = report(2, -1, 3.0)  # its coordinator alone this step: a member speaks
    assert team_report(reports).robot == 3 and team_report(reports).leader == 2


def test_with_no_group_the_best_informed_lone_robot_stands_for_the_team():
    assert team_report({0: report(0, -1, 0.9), 1: report(1, -1, 0.4)}).robot == 1
