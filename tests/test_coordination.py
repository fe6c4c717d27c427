"""The pure coordination rules: terms (who may steer whom), the wall-clock view, and the
robot core's late-plan path, the group step's merge-once. No processes, no Zenoh."""

import numpy as np
import pytest

from agents.robot_core import HOLD_STEPS, LOCAL, Condition, RobotCore
from coordinator.election import TAKEOVER_STEPS, Choice, StateClaim, choose, deputy_of
from coordinator.terms import TERM_ID_BITS, Terms, epoch_of, next_term, owner_of, plan_rank
from coordinator.roles import Followed, WallRoles
from coordinator.view import HeardView
from sim_backend.physics import SimRobot
from tracking.scenario import load_scenario


# ---- terms -----------------------------------------------------------------------------

def test_next_term_outranks_and_names_its_coordinator():
    t = next_term(0, 3)
    assert t > 0 and t & ((1 << TERM_ID_BITS) - 1) == 3
    assert next_term(t, 1) > t and epoch_of(next_term(t, 1)) == epoch_of(t) + 1


def test_two_sides_of_a_partition_never_share_a_term():
    a, b = Terms(0), Terms(2)
    for t in (a, b):
        t.hear(256)
    assert a.coordinate((0, 1))[0] != b.coordinate((2, 3))[0]


def test_coordinator_keeps_its_term_while_its_view_holds():
    c = Terms(0)
    first, new = c.coordinate((0, 1, 2))
    assert new
    assert c.coordinate((0, 1, 2)) == (first, False)
    second, new = c.coordinate((0, 1))
    assert new and second > first


def test_a_member_back_with_a_higher_term_is_outranked_in_the_same_step():
    """The split that never healed: robot 1 came back from planning alone with a term
    above its coordinator's and refused every plan after. The coordinator now opens a term
    above anything its members report."""
    coord, member = Terms(0), Terms(1)
    t0, _ = coord.coordinate((0, 1))
    member.follow(t0)
    member.coordinate((1,))  # alone for a while: a term of its own, above t0
    assert member.heard > t0 and not member.accepts(t0)
    coord.hear(member.heard)  # its measurement carries that term
    t1, new = coord.coordinate((0, 1))
    assert new and t1 > member.heard and member.accepts(t1)
    member.follow(t1)
    assert member.current == t1


def test_a_deposed_coordinator_cannot_steer_a_member():
    old, new, member = Terms(0), Terms(1), Terms(2)
    t_old, _ = old.coordinate((0, 1, 2))
    member.follow(t_old)
    new.hear(t_old)
    t_new, _ = new.coordinate((1, 2))
    member.follow(t_new)
    assert not member.accepts(t_old)  # the thawed old coordinator's plan is refused


def test_members_are_not_fenced_by_what_teammates_merely_claim():
    member = Terms(2)
    member.follow(512)
    member.hear(5000)  # another robot's measurement says so; no plan of it was applied
    assert member.accepts(512)


def test_a_coordinator_applying_its_own_plan_keeps_coordinating():
    c = Terms(0)
    t, _ = c.coordinate((0, 1))
    c.follow(t)
    assert c.coordinate((0, 1)) == (t, False)


# ---- the wall-clock view ------------------------------------------------------------------

def test_a_late_measurement_does_not_change_the_view():
    v = HeardView(0, window=5)
    for s in range(10):
        v.heard(1, s)
        v.heard(2, s)
    v.heard(1, 10)  # robot 2 is late this step
    assert v.view(10, alive={1, 2}) == (0, 1, 2)


def test_a_silent_teammate_leaves_the_view_after_the_window_and_a_dead_one_at_once():
    v = HeardView(0, window=3)
    v.heard(1, 0)
    v.heard(2, 0)
    assert v.view(3, alive={1, 2}) == (0, 1, 2)
    assert v.view(4, alive={1, 2}) == (0,)
    assert v.view(1, alive={2}) == (0, 2)


def test_a_jammed_coordinator_is_passed_over_after_one_step():
    v = HeardView(1, window=5)
    for s in range(5):
        v.heard(0, s)
    assert v.coordinator(5, alive={0, 1}) == 0  # silent this step only: still it
    assert v.coordinator(6, alive={0, 1}) == 1  # silent for two: the next lowest id
    assert 0 in v.view(6, alive={0, 1})  # but still a member of the view


def test_the_coordinator_waits_only_for_those_heard_last_step():
    v = HeardView(0, window=5)
    v.heard(1, 4)
    v.heard(2, 2)
    assert v.expected(5, alive={1, 2}) == {1}


def test_a_member_back_from_a_one_step_jam_is_waited_for():
    """Robot 2 was jammed at step 4. Its measurement and rejoin of step 5 came after the
    others', the coordinator planned without it, and it coasted where memory merged it."""
    v = HeardView(0, window=5)
    for s in range(5):
        v.own_radio(s, True)
        v.heard(1, s)
        if s != 4:
            v.heard(2, s)
    v.heard(3, 2)  # silent for two steps: taken if it comes, not waited for
    assert v.awaited(5, alive={1, 2, 3}) == {1, 2}
    assert v.expected(5, alive={1, 2, 3}) == {1}
    assert v.coordinator(5, alive={1, 2, 3}) == 0


def test_a_coordinator_back_from_a_jam_waits_for_those_it_heard_before_it():
    """Jammed at step 5 it heard nobody there; at step 6 it used to wait for nobody and
    plan alone, every member left without a plan for a second step."""
    v = HeardView(0, window=5)
    for s in range(5):
        v.own_radio(s, True)
        v.heard(1, s)
        v.heard(2, s)
    v.own_radio(5, False)
    assert v.expected(6, alive={1, 2}) == {1, 2}
    assert v.coordinator(6, alive={1, 2}) == 0
    v.own_radio(6, True)
    assert v.expected(7, alive={1, 2}) == set()  # heard nobody at 6 with its radio up


def test_a_member_that_listened_still_passes_over_a_silent_coordinator():
    v = HeardView(1, window=5)
    for s in range(7):
        v.own_radio(s, True)
    for s in range(5):
        v.heard(0, s)
    assert v.coordinator(6, alive={0, 1}) == 1


# ---- the deputy's stand-in -----------------------------------------------------------------

def test_the_deputy_is_the_lowest_other_member_and_a_lone_coordinator_has_none():
    assert deputy_of(3, [5, 3, 4]) == 4
    assert deputy_of(0, [0, 1, 2]) == 1
    assert deputy_of(2, [2]) is None


def test_a_member_prefers_its_coordinators_plan_over_a_stand_in_of_the_same_term():
    """A stand-in (the deputy's plan under the coordinator's term) is only a stand-in: a
    member that had both took the higher sender id, the deputy's, and the team split its
    commands between two planners."""
    t = next_term(0, 0)  # robot 0's term
    assert owner_of(t) == 0 and owner_of(next_term(t, 7)) == 7
    assert max([(plan_rank(t, 1), 1), (plan_rank(t, 0), 0)])[1] == 0
    # a newer term wins whoever sent it (the deputy that took over)
    t1 = next_term(t, 1)
    assert max([(plan_rank(t, 0), 0), (plan_rank(t1, 1), 1)])[1] == 1


# ---- who plans (coordinator.election.choose) ---------------------------------------------

T0 = next_term(0, 0)  # robot 0's term


def claims(owner_step: int, **by_robot) -> dict[int, StateClaim]:
    """r<i>=state step (all under T0) → the claims of those robots."""
    return {int(k[1:]): StateClaim(v, T0 if v >= 0 else 0, owner_step if v >= 0 else -1)
            for k, v in by_robot.items()}


def test_at_the_start_the_lowest_id_leads_in_its_own_name():
    got = choose(0, {i: StateClaim(-1, 0, -1) for i in (2, 0, 1)})
    assert got == Choice(0, 0) and not got.stand_in


def test_a_coordinator_jammed_for_a_step_is_stood_in_for_by_its_deputy():
    """A one-step jam used to cost two elections (a successor, then the coordinator back),
    and the wall-clock run, where a deputy stands in instead, parted from the reference."""
    got = choose(10, claims(9, r1=9, r2=9, r3=9))
    assert got == Choice(1, 0) and got.stand_in


def test_a_coordinator_back_with_a_stale_state_serves_a_step_as_a_member():
    # jammed at 10 (its deputy stood in), back at 11 holding the state of step 9
    got = choose(11, {**claims(9, r1=10, r2=10), 0: StateClaim(9, T0, 9)})
    assert got == Choice(1, 0)
    # and at 12, fresh again, it leads in its own name
    assert choose(12, claims(9, r0=11, r1=11, r2=11)) == Choice(0, 0)


@pytest.mark.parametrize("away", [TAKEOVER_STEPS + 1, TAKEOVER_STEPS + 10])
def test_a_coordinator_away_past_the_takeover_is_replaced(away):
    assert choose(9 + away, claims(9, r1=8 + away, r2=8 + away)) == Choice(1, 1)


def test_a_dead_coordinator_is_replaced_at_once():
    assert choose(10, claims(9, r1=9, r2=9), lost={0}) == Choice(1, 1)


def test_only_a_fresh_member_stands_in():
    # robot 1 is back from planning alone too: robot 2 holds the newest state
    assert choose(10, {**claims(9, r2=9, r3=9), 1: StateClaim(7, T0, 7)}) == Choice(2, 0)


def test_a_healed_partition_is_led_by_the_lowest_fresh_id():
    t2 = next_term(T0, 2)
    got = choose(20, {0: StateClaim(19, T0, 19), 1: StateClaim(19, T0, 19),
                      2: StateClaim(19, t2, 19), 3: StateClaim(19, t2, 19)})
    assert got == Choice(0, 0)


def test_a_lone_robot_keeps_its_teams_fence():
    """Back from a one-step jam, a coordinator refused the plan its deputy had made for it
    under its own term: going alone had raised its fence above that term."""
    c = Terms(0)
    t, _ = c.coordinate((0, 1, 2))
    c.follow(t)
    local = c.solo()
    assert local > t and owner_of(local) == 0 and c.current == local
    assert c.accepts(t)
    c.follow(t)  # the deputy's stand-in, under its own term
    assert c.current == t


# ---- wall clock: one robot's part (coordinator.roles.WallRoles) --------------------------

def roles(robot: int, ids=(0, 1, 2, 3), window: int = 5) -> WallRoles:
    return WallRoles(robot, ids, window)


def test_at_the_start_only_the_coordinator_and_its_deputy_listen():
    assert [roles(i).candidate(0) for i in range(4)] == [True, True, False, False]


def test_a_robot_stays_a_candidate_for_a_lease_after_its_last_reason():
    r = roles(1)
    assert r.candidate(0)
    r.follow(1, 0, (0, 2, 3))  # a plan that no longer names it
    assert r.deputy() == 2
    assert all(r.candidate(s) for s in range(1, 6)) and not r.candidate(6)


def test_a_robot_no_plan_reached_for_two_leases_listens_again():
    r = roles(3)
    assert not r.candidate(10)
    assert r.candidate(11)  # 11 − 0 > 2 × 5: orphaned, it may have to elect its own


def test_a_coordinator_whose_plans_still_come_is_not_taken_over():
    r = roles(1)
    r.follow(9, 0, (0, 1, 2))
    r.heard.heard(2, 9)  # robot 0 not heard at step 9: jammed, or only late
    r.heard.own_radio(9, True)
    assert r.coordinator(10, {0, 1, 2}, plans_from=lambda c: True) == 0
    assert r.coordinator(10, {0, 1, 2}, plans_from=lambda c: False) == 1
    assert r.coordinator(10, {1, 2}, plans_from=lambda c: True) == 1  # dead: at once


def test_only_the_deputy_of_the_followed_plan_stands_in_under_its_coordinators_term():
    t0 = next_term(0, 0)
    deputy, other = roles(1), roles(2)
    for r in (deputy, other):
        r.follow(9, 0, (0, 1, 2))
    assert deputy.stands_in_for(0, t0)
    assert not other.stands_in_for(0, t0)
    assert not deputy.stands_in_for(0, next_term(t0, 1))  # it follows another term now
    assert not deputy.stands_in_for(None, t0)


def test_a_late_plan_keeps_a_member_with_its_coordinator_for_a_lease():
    r = roles(2)
    r.follow(10, 0, (0, 1, 2))
    assert r.still_led(15, late_plan=False) and not r.still_led(16, late_plan=False)
    assert r.still_led(40, late_plan=True)
    r.saw_late(14, next_term(0, 1), (1, 2))
    assert r.followed == Followed(14, 1, (1, 2)) and r.deputy() == 2


# ---- the robot core when a plan is late --------------------------------------------------

@pytest.fixture
def core():
    sc = load_scenario("sensing")
    c = RobotCore(sc, "resilient", 1)
    c.sense(0, Condition(True, True), np.array(sc.robots[1].start, float), [])
    return c


def test_a_late_plan_holds_the_last_command_without_solving(core, monkeypatch):
    solves = []
    monkeypatch.setattr(core.solo.planner, "solve", lambda inp: solves.append(inp))
    core._command = np.array([0.1, -0.2])
    u = core.alone(0, LOCAL)
    assert not solves and np.allclose(u, [0.1, -0.2]) and core.report(0).mode == LOCAL


def test_a_plan_late_for_longer_than_the_hold_is_solved_alone(core):
    core.plan_age = HOLD_STEPS
    core.alone(0, LOCAL)
    assert core.report(0).solve_ms > 0


def test_back_from_a_late_plan_nothing_is_merged(core):
    """A late plan with the radio up is no information lost: no CI merge on return
    (every such merge made the next coordinator late at 16 robots)."""
    pos = np.array(core.sc.robots[1].start, float)
    core.alone(0, LOCAL)
    back = core.sense(1, Condition(True, True), pos, [])
    assert back.to_merge is None


def test_back_from_a_cut_the_local_estimate_is_merged(core):
    pos = np.array(core.sc.robots[1].start, float)
    core.sense(0, Condition(True, False), pos, [])
    core.alone(0)
    back = core.sense(1, Condition(True, True), pos, [])
    assert back.to_merge is not None and back.to_merge_tag[0] == 1


def test_a_late_member_keeps_its_groups_estimate_and_runs_no_filter(core, monkeypatch):
    """Wall clock, its coordinator late: no EKF, no solve, no estimate of its own (each
    was CPU on a loaded machine and a merge at the coordinator later); the group's
    estimate, term and leader are kept and the held command is clipped to the box."""
    import agents.solo_step as solo_step
    monkeypatch.setattr(solo_step, "update", lambda *a: pytest.fail("EKF ran"))
    monkeypatch.setattr(core.solo.planner, "solve", lambda inp: pytest.fail("solved"))
    core.leader, term, before = 0, core.term, core.estimate()
    core._command = np.array([50.0, 0.0])  # far past the speed limit
    u = core.late(0)
    r = core.report(0)
    assert core.local is None and core.estimate() is before
    assert r.mode == LOCAL and r.leader == 0 and r.term == term and core.plan_age == 1
    assert np.linalg.norm(u) <= core.sc.robots[1].u_max * 1.0001


# ---- the world's clock ---------------------------------------------------------------------

def test_a_world_that_fell_behind_never_sends_ticks_back_to_back():
    """It used to publish the ticks it owed at once: each robot then had a sliver of its
    step, all planned alone, and the team never caught up."""
    from sim_backend.world_process import MIN_TICK_GAP, tick_time
    dt = 0.1
    assert tick_time(3, 10.0, dt, last_tick=10.2) == pytest.approx(10.3)  # on time
    late = tick_time(3, 10.0, dt, last_tick=10.5)  # tick 2 went out 0.3 s late
    assert late == pytest.approx(10.5 + MIN_TICK_GAP * dt)
    assert tick_time(0, 10.0, dt, last_tick=99.0) == 10.0


def test_the_launcher_carries_out_only_the_faults_it_was_asked_for():
    """A FaultOrder is a message on the bus: one that matches no fault of the command line
    (forged, or repeated) must not stop a robot."""
    from rtt.launcher import Orders
    from transport.gate import parse_fault
    from transport.messages import FaultOrder

    o = Orders([parse_fault("kill:robot1@2"), parse_fault("freeze:leader@3+0.5")])
    assert not o.admit(FaultOrder(10, "kill", 1, t=1.0))  # before its time
    assert not o.admit(FaultOrder(20, "kill", 0, t=2.0))  # not the robot asked for
    assert o.admit(FaultOrder(20, "kill", 1, t=2.0))
    assert not o.admit(FaultOrder(21, "kill", 1, t=2.1))  # once only
    assert not o.admit(FaultOrder(30, "thaw", 0, t=3.0))  # nothing frozen yet
    assert o.admit(FaultOrder(30, "freeze", 0, t=3.0))  # "leader": whoever the world names
    assert not o.admit(FaultOrder(31, "thaw", 0, t=3.1))  # before the freeze's end
    assert o.admit(FaultOrder(35, "thaw", 0, t=3.5))
    assert not o.admit(FaultOrder(40, "kill", 2, t=4.0))  # never asked for


def test_the_group_estimate_is_handed_out_before_the_solve():
    """A coordinator sends its estimate while it solves (`on_state`), so its members wait
    only for the plan: the state must be the step's whole new state, known before the
    planner runs, and the same one the step returns."""
    sc = load_scenario("sensing")
    core, robot = RobotCore(sc, "resilient", 0), SimRobot(sc, 0, seed=0)
    truth = np.array([t.start for t in sc.targets], float)
    mine = core.sense(0, Condition(True, True), robot.pose(), robot.measurements(truth, True))
    core.elect(0, [mine])
    planner, seen = core.group_step.planner, []
    solve = planner.solve
    planner.solve = lambda inp: (seen.append("solve"), solve(inp))[1]
    out = core.lead(0, [mine], on_state=lambda state: seen.append(state))
    assert seen[1] == "solve" and seen[0] is out.state
    assert out.state.step == 0 and out.state.tag == (0, core.term)


# ---- the group step merges a returning estimate once --------------------------------------

@pytest.fixture(scope="module")
def group():
    from coordinator.group_step import GroupStep
    return GroupStep(load_scenario("sensing"), "resilient")


def _merge_inputs(sc, bring: dict[int, tuple]):
    """Members 0 and 1 at their starts, no readings; `bring[i]` = (estimate, tag) member i
    carries back for a merge."""
    from coordinator.group_step import MemberInput
    return [MemberInput(r.id, np.array(r.start, float), True,
                        to_merge=bring.get(r.id, (None, None))[0],
                        to_merge_tag=bring.get(r.id, (None, None))[1]) for r in sc.robots]


def _other_side(sc):
    """An estimate the group lacks: the other side of a partition saw the targets elsewhere."""
    from tracking.ekf import Estimate
    starts = np.array([t.start for t in sc.targets], float)
    return Estimate.initial(starts + 0.5, 0.3 * sc.estimator.P0)


def _start(sc):
    from coordinator.group_step import GroupState
    from tracking.ekf import Estimate
    return GroupState(Estimate.initial(np.array([t.start for t in sc.targets], float),
                                       sc.estimator.P0))


def test_an_estimate_two_members_bring_back_is_merged_once(group):
    """Both robots of a healed partition's other side carry the same estimate (same tag):
    merging it twice would count its information twice (CI is not idempotent)."""
    sc, side = group.sc, _other_side(group.sc)
    once = group.step(_start(sc), 5, _merge_inputs(sc, {1: (side, (7, 3))}), 0, next_term(0, 1))
    twice = group.step(_start(sc), 5, _merge_inputs(sc, {0: (side, (7, 3)), 1: (side, (7, 3))}),
                       0, next_term(0, 1))
    assert [e.kind for e in twice.events].count("merge") == 1
    np.testing.assert_array_equal(twice.state.estimate.covs, once.state.estimate.covs)
    np.testing.assert_array_equal(twice.state.estimate.means, once.state.estimate.means)
    none = group.step(_start(sc), 5, _merge_inputs(sc, {}), 0, next_term(0, 1))
    assert not np.array_equal(none.state.estimate.means, once.state.estimate.means)


def test_an_estimate_already_in_the_lineage_is_not_merged_again(group):
    """Sent back a step later (its Rejoin crossed the group estimate that folded it in),
    the same tag is in the state's `includes`: no second merge."""
    sc, side = group.sc, _other_side(group.sc)
    first = group.step(_start(sc), 5, _merge_inputs(sc, {1: (side, (7, 3))}), 0, next_term(0, 1))
    assert (7, 3) in first.state.includes
    again = group.step(first.state, 6, _merge_inputs(sc, {1: (side, (7, 3))}), 0,
                       next_term(0, 1))
    plain = group.step(first.state, 6, _merge_inputs(sc, {}), 0, next_term(0, 1))
    assert "merge" not in [e.kind for e in again.events]
    np.testing.assert_array_equal(again.state.estimate.means, plain.state.estimate.means)


def test_a_member_sends_back_only_a_lineage_the_group_lacks():
    from coordinator.group_step import GroupState, lacks
    sc = load_scenario("sensing")
    prior = _start(sc)
    ours = GroupState(prior.estimate, step=9, tag=(0, 256), includes=frozenset({(0, 256), (-1, 0)}))
    theirs = GroupState(prior.estimate, step=9, tag=(1, 513), includes=frozenset({(1, 513)}))
    later = GroupState(prior.estimate, step=10, tag=(0, 256), includes=frozenset({(0, 256)}))
    assert not lacks(later, ours)  # the same lineage, a step on
    assert lacks(later, theirs)  # the other side of a partition: merge it
    assert not lacks(later, prior)  # the common prior is everyone's


def test_a_member_applies_the_best_plan_it_may_and_counts_the_fenced_ones():
    from coordinator.terms import pick_plan
    from transport.messages import Plan

    def plan(term, *ids):
        return Plan(term, 7, list(ids), {i: [0.0, 0.0] for i in ids}, 0.1, True)

    old, own, standin, other = (next_term(0, 0), next_term(256, 0), next_term(256, 0),
                                next_term(256, 2))
    heard = [(0, plan(own, 0, 1)), (1, plan(standin, 1)), (2, plan(other, 1, 2)),
             (3, plan(old, 1)), (4, plan(next_term(512, 0), 0, 4))]
    fence = own
    best, stale = pick_plan(heard, 1, 0, lambda t: t >= fence)
    assert best[1] == 0  # its coordinator's own over a stand-in of the same term
    assert [s for s, _ in stale] == [3]  # an older term: refused, to be counted
    # a plan of another coordinator than the one elected is not a candidate
    assert pick_plan([(2, plan(other, 1, 2))], 1, 0, lambda t: True) == (None, [])
    assert pick_plan(heard, 1, None, lambda t: t >= fence)[0][1] == 2  # no election: newest
