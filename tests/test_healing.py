"""Every fault heals: the runs of issue #11 that split a team for good, in both clocks, now
end with one group per connected set of robots, one leader and one term."""

from __future__ import annotations


import pytest

from coordinator.terms import owner_of
from rtt.chaos import group_split, settled

from runtime_util import rtt, rtt_run

LAST = 40  # the steps at the end of a run that must show one group
# A step counts only once the radio's groups have held this many steps: the scenario's own
# zones split a team too (mixed seed 1 jams its coordinator at step 78, 2 steps before the
# last 40 begin), and in wall clock the member takes up to two steps to follow again.
SETTLE = 3


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    """Generated scenarios by name: m4 (4 × 4, seed 0) and p6 (6 robots, no zones)."""
    d = tmp_path_factory.mktemp("scn")
    made = {}
    for name, args in (("m4", ["--robots", "4", "--targets", "4", "--seed", "0"]),
                       ("p6", ["--robots", "6", "--targets", "6", "--seed", "0",
                               "--sensing-zones", "0", "--comm-zones", "0"])):
        proc = rtt("scenarios", "make", *args)
        assert proc.returncode == 0, proc.stderr
        made[name] = d / f"{name}.yaml"
        made[name].write_text(proc.stdout)
    return made


def one_group_at_the_end(m: dict) -> None:
    n = m["steps"]
    held = settled(m, [], SETTLE)  # the radio's groups unchanged for SETTLE steps
    for s in range(n - LAST, n):
        if held[s]:
            assert not group_split(m, s), (s, group_split(m, s))
        for i, r in m["per_robot"].items():
            assert r["mode"][s] != "dead", (i, s)


# (scenario, seed, steps, fault): each split the team until the end of the run in issue #11.
# (The drop ran 100 steps in the issue; 130 here, so the last 40 begin after the heal.)
SPLITS = [
    ("m4", 1, 130, "drop:robot1=0.6@6.4+0.9"),  # robot 1 `local`, term +512 a step
    ("sensing", 0, 120, "freeze:leader@5+0.3"),  # thawed robot never reported again
    ("mixed", 1, 120, "freeze:leader@7.5+0.3"),
    ("sensing", 0, 120, "freeze:leader@5+2"),  # wall: thawed at term 256 against 40449
]


@pytest.mark.parametrize("clock", ["sim", "wall"])
@pytest.mark.parametrize("scenario,seed,steps,fault", SPLITS)
def test_a_team_split_by_a_short_fault_is_one_group_again(tmp_path, generated, clock,
                                                          scenario, seed, steps, fault):
    path = str(generated.get(scenario, scenario))
    m = rtt_run(path, tmp_path / "run", "--seed", str(seed), "--steps", str(steps),
                "--clock", clock, "--fault", fault, "--no-report", "--no-rerun")
    assert m["steps_completed"] == steps
    one_group_at_the_end(m)


@pytest.mark.parametrize("clock", ["sim", "wall"])
def test_a_three_way_partition_of_six_robots_heals_into_one_group(tmp_path, generated, clock):
    m = rtt_run(str(generated["p6"]), tmp_path / "run", "--steps", "100", "--clock", clock,
                "--fault", "partition:0,1|2,3|4,5@2+3", "--no-report", "--no-rerun")
    pr = m["per_robot"]
    lead = lambda s: [pr[str(i)]["leader"][s] for i in range(6)]
    # Split (in wall clock once the sides have waited out two leases without a plan): each
    # side follows its lowest id.
    for s in range(35, 50):
        assert lead(s) == [0, 0, 2, 2, 4, 4], (s, lead(s))
    one_group_at_the_end(m)
    assert {tuple(lead(s)) for s in range(60, 100)} == {(0,) * 6}
    # The two other sides' estimates were merged back into the healed group.
    merged = {e["robot"] for e in m["events"] if e["kind"] == "merge" and e["step"] >= 50}
    assert merged & {2, 3} and merged & {4, 5}, merged


# Wall clock: the steps while a coordinator is silent. Before the deputy's stand-in every
# member was without a plan for each of them (until the deputy took over, 3 steps later).
@pytest.mark.parametrize("fault,silent", [("cut:robot0@3+0.2", 2), ("kill:leader@3", 1)])
def test_members_keep_a_plan_while_their_coordinator_is_silent(tmp_path, generated, fault,
                                                               silent):
    m = rtt_run(str(generated["m4"]), tmp_path / "run", "--steps", "60", "--clock", "wall",
                "--fault", fault, "--no-report", "--no-rerun")
    fired = m["faults_fired"][0]["step"]
    pr = {i: m["per_robot"][str(i)] for i in (1, 2, 3)}
    before = {pr[i]["term"][fired - 1] for i in pr}
    assert len(before) == 1 and before != {-1}, before
    planned = [(i, s) for s in range(fired, fired + silent) for i in pr
               if pr[i]["mode"][s] in ("nominal", "sensing_attacked")]
    # All of them in a quiet run; a busy machine may make one late.
    assert len(planned) >= 3 * silent - 1, [[pr[i]["mode"][s] for i in pr]
                                            for s in range(fired, fired + silent)]
    # ...by robot 0's deputy: standing in under robot 0's term (no new leader, no new
    # term), or, for a kill robot 1 had already seen by the liveliness token when the step
    # began, leading at once in its own name, as a dead coordinator is replaced (both were
    # seen in CI: it is a race between the kill and the step). Nobody else plans.
    for i, s in planned:
        lead, term = pr[i]["leader"][s], pr[i]["term"][s]
        stood_in = (lead, term) == (0, *before)
        took_over = (fault.startswith("kill") and lead == 1 and owner_of(term) == 1
                     and term > max(before))
        assert stood_in or took_over, (i, s, lead, term)
