"""Mailbox: what it keeps of the messages a process has received, and for how long.
(Its `wait` and `pump` over a real bus are exercised by every multi-process test, and by
the last test here.)"""

from __future__ import annotations

import time
import uuid

import pytest

from coordinator.terms import displaces
from transport import Bus, keys
from transport.config import free_tcp_ports, loopback_settings
from transport.mailbox import AHEAD_STEPS, Mailbox, Stopped
from transport.messages import Control, Measurement, Plan, RobotStatus

RUN = "r1-abc"


def _plan(term: int, step: int, x: float) -> Plan:
    return Plan(term, step, [0, 1], {0: [x, 0.0], 1: [0.0, 0.0]}, 1.0, True, src="robot/0",
                seq=step + 1)


def _meas(robot: int, step: int) -> Measurement:
    return Measurement(robot, step, [0.0, 0.0], True, [(0, 1.0, 0.1)], src=f"robot/{robot}",
                       seq=step + 1)


def _status(robot: int, step: int) -> RobotStatus:
    return RobotStatus(robot, step, False, False, True, src="world", seq=step + 1)


def box(keep: int = 8) -> Mailbox:
    # store/get/advance never touch the bus; the team's loops pass the rule of terms
    return Mailbox(bus=None, keep_steps=keep, displaces=displaces)


def test_without_a_rule_the_latest_copy_wins():
    b = Mailbox(bus=None)
    b.store(keys.group_plan(RUN, 0), _plan(term=513, step=3, x=0.5))
    b.store(keys.group_plan(RUN, 0), _plan(term=256, step=3, x=-0.5))
    assert b.get("plan", 0, 3).term == 256


def test_an_older_term_never_displaces_a_newer_plan_for_the_same_step():
    b = box()
    b.store(keys.group_plan(RUN, 0), _plan(term=513, step=3, x=0.5))
    b.store(keys.group_plan(RUN, 0), _plan(term=256, step=3, x=-0.5))  # a deposed term, late
    assert b.get("plan", 0, 3).term == 513


def test_a_newer_term_replaces_the_held_plan():
    b = box()
    b.store(keys.group_plan(RUN, 0), _plan(term=256, step=3, x=-0.5))
    b.store(keys.group_plan(RUN, 0), _plan(term=513, step=3, x=0.5))
    assert b.get("plan", 0, 3).commands[0] == [0.5, 0.0]


def test_robot_1_and_robot_10_are_different_senders():
    b = box()
    b.store(keys.robot_meas(RUN, 1), _meas(1, 2))
    b.store(keys.robot_meas(RUN, 10), _meas(10, 2))
    assert b.get("meas", 1, 2).robot == 1 and b.get("meas", 10, 2).robot == 10
    b.take("meas", 1, 2)
    assert b.get("meas", 1, 2) is None and b.get("meas", 10, 2) is not None


@pytest.mark.parametrize("ahead, kept", [(AHEAD_STEPS, True), (AHEAD_STEPS + 1, False)])
def test_a_message_from_far_ahead_is_not_kept(ahead, kept):
    """A valid-looking message from step 10⁹ must neither be kept nor move latest_step (a
    wall-clock robot reads its statuses up to latest_step)."""
    b = box()
    b.advance(5)
    b.store(keys.world_status(RUN, 0), _status(0, 5 + ahead))
    assert (b.get("status", 0, 5 + ahead) is not None) is kept
    assert (b.latest_step == 5 + ahead) is kept


def test_advance_forgets_what_fell_out_of_the_window():
    b = box(keep=4)
    for k in range(10):
        b.store(keys.world_status(RUN, 0), _status(0, k))
    b.advance(9)
    assert [k for k in range(10) if b.get("status", 0, k)] == [5, 6, 7, 8, 9]
    assert sorted(b.arrived) == [5, 6, 7, 8, 9]


def test_a_message_older_than_the_window_is_not_kept():
    b = box(keep=4)
    b.advance(20)
    b.store(keys.robot_meas(RUN, 1), _meas(1, 15))
    b.store(keys.robot_meas(RUN, 1), _meas(1, 16))
    assert b.get("meas", 1, 15) is None and b.get("meas", 1, 16) is not None


def test_a_status_keeps_the_time_it_first_arrived():
    """Wall-clock deadlines count from the status's arrival: a re-sent copy must not move
    them later."""
    b = box()
    b.store(keys.world_status(RUN, 0), _status(0, 3))
    first = b.arrived[3]
    b.store(keys.world_status(RUN, 0), _status(0, 3))
    assert b.arrived[3] == first


def test_stop_ends_every_wait_at_once():
    b = box()
    b.store(keys.world_control(RUN), Control("stop", src="world", seq=1))
    assert b.stopped and b.controls[0].command == "stop"
    with pytest.raises(Stopped):
        b.wait(lambda: True, deadline=0.0)


def test_a_wait_that_is_ready_at_once_still_reads_a_stop_that_has_arrived():
    """Over a real bus: a stop already queued when `wait` is called raises Stopped even if
    the wait's condition holds at once. Before, the world's lockstep wait for robots that had
    left (they had obeyed a forged stop) returned at once each step, never read the stop,
    and the run ended as if complete (CI, test_trust, on a busy machine)."""
    run = f"t{uuid.uuid4().hex[:10]}"
    pa, pb = free_tcp_ports(2)
    with Bus(loopback_settings(pa, [], 500), run, "robot/0") as robot, \
            Bus(loopback_settings(pb, [pa], 500), run, "world") as world:
        robot.subscribe([keys.world_expr(run)])
        assert world.wait_matching(keys.world_control(run), 10.0)
        world.publish(keys.world_control(run), Control("stop", "run complete"))
        deadline = time.monotonic() + 10.0  # its arrival in the queue has no event to await
        while robot._raw.empty() and time.monotonic() < deadline:
            time.sleep(0.001)
        assert not robot._raw.empty()
        b = Mailbox(robot)
        with pytest.raises(Stopped):
            b.wait(lambda: True, time.monotonic() + 1.0)
