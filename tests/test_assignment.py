"""A dead robot's targets go to the nearest member of the group that lost it; nothing else
about the paper's fixed assignment changes."""

import numpy as np

from tracking.assignment import reassigned

IDS = [0, 1, 2]
A = np.array([[1, 0, 0, 0],   # robot 0: target 0
              [0, 1, 1, 0],   # robot 1: targets 1 and 2
              [0, 0, 0, 1]])  # robot 2: target 3
POS = {0: np.array([0.0, 0.0]), 1: np.array([5.0, 5.0]), 2: np.array([4.0, 0.0])}
MEANS = np.array([[0.0, 1.0], [1.0, 0.0], [4.0, 1.0], [4.0, 0.5]])


def test_a_dead_robots_targets_go_to_the_nearest_member():
    out = reassigned(A, IDS, members=[0, 2], lost=[1], positions=POS, target_means=MEANS)
    assert out[0, 1] == 1 and out[2, 1] == 0  # target 1 at (1, 0): robot 0 is nearer
    assert out[2, 2] == 1 and out[0, 2] == 0  # target 2 at (4, 1): robot 2 is nearer
    np.testing.assert_array_equal(out[[0, 2]][:, [0, 3]], A[[0, 2]][:, [0, 3]])  # kept


def test_nobody_lost_or_nobody_left_changes_nothing():
    np.testing.assert_array_equal(reassigned(A, IDS, [0, 1, 2], [], POS, MEANS), A)
    np.testing.assert_array_equal(reassigned(A, IDS, [1], [1], POS, MEANS), A)


def test_a_target_still_covered_by_a_live_robot_is_not_handed_out():
    shared = A.copy()
    shared[2, 1] = 1  # robot 2 also tracks target 1
    out = reassigned(shared, IDS, members=[0, 2], lost=[1], positions=POS, target_means=MEANS)
    assert out[0, 1] == 0 and out[2, 1] == 1


def test_a_survivor_is_handed_and_then_measures_a_dead_robots_targets():
    """The bug: the coordinator planned the orphaned target into the survivor's plan, but the
    survivor's sensor kept measuring only its own fixed targets, so nobody ever measured it
    (the trace grew by 2·Q a step, 55× the fault-free run's after `kill:leader` on comm)."""
    from agents.robot_core import Condition, RobotCore
    from sim_backend.physics import SimRobot
    from tracking.scenario import load_scenario

    sc = load_scenario("comm")  # robot 0 tracks target 0, robot 1 target 1
    core, robot = RobotCore(sc, "resilient", 1), SimRobot(sc, 1, seed=0)
    truth = np.array([t.start for t in sc.targets], float)
    assert {r.target for r in robot.measurements(truth, True, core.handed)} == {1}
    mine = core.sense(0, Condition(True, True), robot.pose(), robot.measurements(truth, True))
    core.elect(0, [mine])
    out = core.lead(0, [mine], lost={0})
    assert out.handed == {1: (0,)}
    core.follow(out.state, out.commands[1], core.term, out.handed[1])
    assert {r.target for r in robot.measurements(truth, True, core.handed)} == {0, 1}
    # Nobody lost: nothing handed, and the next plan takes the extra target back.
    out = core.lead(1, [mine])
    assert out.handed == {}
    core.follow(out.state, out.commands[1], core.term, out.handed.get(1, ()))
    assert {r.target for r in robot.measurements(truth, True, core.handed)} == {1}
