"""Between the robot core's dataclasses and the wire messages: what the election and the
merge rely on crosses the bus unchanged (no processes)."""

import msgspec
import numpy as np

from agents import wire
from coordinator.election import StateClaim
from coordinator.group_step import GroupState, MemberInput
from coordinator.terms import next_term
from tracking.ekf import Estimate
from tracking.scenario import load_scenario
from transport import keys
from transport.codec import decode, encode


def sent_by(msg, robot: int):
    return msgspec.structs.replace(msg, src=f"robot/{robot}", seq=1)


def test_a_members_claim_on_the_group_state_crosses_the_wire():
    """Who plans is decided from these three numbers at every member (lockstep): one lost
    on the way would make a returning coordinator's deputy and its members choose apart."""
    sc = load_scenario("comm")
    term = next_term(0, 0)
    mine = MemberInput(1, np.array([0.5, -1.0]), True, state_step=41, state_term=term,
                       owner_step=39, term=term + 1)
    msg = wire.measurement(sc, mine, 42, 4.2)
    back = decode(keys.robot_meas("rtt", 1), encode(sent_by(msg, 1)))
    assert wire.member_input(back, None).claim() == StateClaim(41, term, 39)


def test_a_stand_ins_group_state_keeps_its_coordinators_last_own_step():
    sc = load_scenario("comm")
    est = Estimate.initial(np.array([t.start for t in sc.targets], float), sc.estimator.P0)
    state = GroupState(est, step=12, tag=(1, next_term(0, 0)), owner_step=10)
    msg = wire.group_estimate(sc, next_term(0, 0), [1, 2], state, 1.2)
    back = wire.group_state(decode(keys.group_estimate("rtt", 1), encode(sent_by(msg, 1))))
    assert (back.step, back.tag, back.owner_step) == (12, state.tag, 10)
