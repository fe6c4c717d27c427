"""`rtt chaos`: the nemesis draws valid schedules from a seed, each invariant catches the
failure it names, and a small seeded lockstep campaign of real processes has none."""

from __future__ import annotations

import json
import random

from rtt import chaos
from transport.gate import cannot_fire, parse_fault

from runtime_util import rtt

N = 150  # steps of the synthetic runs, dt 0.1


def metrics(robots: int = 3, faults=(), clock: str = "sim") -> dict:
    """A fault-free-looking run: one group, robot 0 leads under one term, flat trace."""
    ids = [str(i) for i in range(robots)]
    return {
        "dt": 0.1, "steps": N, "steps_completed": N,
        "trace": [0.1] * N, "nees": [2.0] * N, "team_leader": [0] * N,
        "radio_groups": [[list(range(robots))] for _ in range(N)],
        "per_robot": {i: {"mode": ["nominal"] * N, "leader": [0] * N, "term": [256] * N}
                      for i in ids},
        "faults_fired": list(faults), "run": {"clock": clock},
    }


RUN = chaos.ChaosRun("l000", "team.yaml", 3, 7, "sim", N, ())


def invariants(m, base=None, rc=0, orphans=()) -> list[str]:
    v = chaos.judge(RUN, m, base or metrics(), rc, "", list(orphans))
    return [x["invariant"] for x in v.violations]


def test_a_clean_run_has_no_violation():
    assert invariants(metrics()) == []


def test_a_team_split_for_good_after_a_freeze_is_a_split():
    """The bug of issue #11: a thawed robot kept its old term and planned alone."""
    m = metrics(faults=[{"spec": "freeze:leader@5+0.3", "step": 50, "robot": 0}])
    r1 = m["per_robot"]["1"]
    for s in range(66, N):
        r1["leader"][s], r1["term"][s] = -1, 18433
    got = invariants(m)
    assert got and set(got) == {"split"}
    # Inside the fault window plus lease and settling, the same is no violation.
    m = metrics(faults=[{"spec": "freeze:leader@5+0.3", "step": 50, "robot": 0}])
    m["per_robot"]["1"]["leader"][53:61] = [1] * 8
    assert invariants(m) == []


def test_two_terms_under_one_leader_is_a_split():
    m = metrics()
    m["per_robot"]["2"]["term"][100] = 512
    assert invariants(m) == ["split"]


def test_a_jammed_robot_alone_is_its_own_group_not_a_split():
    m = metrics()
    for s in range(40, 80):
        m["radio_groups"][s] = [[0, 1], [2]]
        m["per_robot"]["2"]["leader"][s] = -1
    assert invariants(m) == []


def test_a_live_robot_two_steps_without_a_plan_is_caught_but_a_killed_one_is_not():
    m = metrics()
    m["per_robot"]["1"]["mode"][90:92] = ["dead", "dead"]
    assert invariants(m) == ["no_plan"]
    m = metrics()
    m["per_robot"]["1"]["mode"][90] = "dead"  # one step: allowed
    assert invariants(m) == []
    m = metrics(faults=[{"spec": "kill:robot1@3", "step": 30, "robot": 1}])
    m["per_robot"]["1"]["mode"][30:] = ["dead"] * (N - 30)
    m["radio_groups"][30:] = [[[0, 2]]] * (N - 30)
    assert invariants(m) == []


def test_a_frozen_robot_is_not_live_until_its_thaw():
    m = metrics(faults=[{"spec": "freeze:robot2@3+2", "step": 30, "robot": 2}])
    m["per_robot"]["2"]["mode"][30:50] = ["dead"] * 20
    assert invariants(m) == []
    m["per_robot"]["2"]["mode"][50:52] = ["dead"] * 2  # still silent after the thaw
    assert invariants(m) == ["no_plan"]


def test_a_trace_that_does_not_come_back_is_caught():
    m = metrics(faults=[{"spec": "cut:robot1@3+1", "step": 30, "robot": 1}])
    m["trace"][40:] = [0.25] * (N - 40)
    assert invariants(m) == ["trace"]
    m["trace"][40:] = [0.19] * (N - 40)
    assert invariants(m) == []


def test_after_a_kill_the_trace_is_judged_against_the_survivors_fault_free_run():
    from tracking.scenario import load_scenario

    sc = load_scenario("comm")  # robot 0 tracks target 0, robot 1 target 1
    alone = chaos.survivors(sc, {0})
    assert [r.id for r in alone.robots] == [0]
    assert alone.robots[0].start == sc.robots[1].start
    assert alone.assignment_array().tolist() == [[1.0, 1.0]]  # the orphan is its now
    assert alone.name.endswith("-without-0")


def test_two_steps_at_the_start_are_the_team_forming_not_a_split():
    m = metrics()
    m["per_robot"]["1"]["leader"][0] = -1  # missed the very first plan
    assert invariants(m) == []


def test_an_inconsistent_filter_is_caught_but_not_a_one_step_spike():
    m = metrics()
    m["nees"] = [7.0] * N  # > 2 x 2 + 2
    assert invariants(m) == ["nees"]
    m["nees"] = [2.0] * N
    m["nees"][100] = 300.0  # the EKF passing close to a target (issue #14)
    assert invariants(m) == []


def test_an_incomplete_run_or_an_orphan_process_is_caught():
    m = metrics()
    m["trace"] = m["trace"][:100]
    assert "incomplete" in invariants(m)
    assert invariants(metrics(), rc=1) == ["incomplete"]
    assert invariants(None) == ["incomplete"]
    assert invariants(metrics(), orphans=[4242]) == ["orphan"]


def test_recovery_and_failover_times_are_measured_from_the_fault():
    m = metrics(faults=[{"spec": "kill:leader@3", "step": 30, "robot": 0}])
    for i in ("1", "2"):
        m["per_robot"][i]["leader"][30:] = [1] * (N - 30)
        m["per_robot"][i]["term"][30:] = [513] * (N - 30)
    m["per_robot"]["0"]["mode"][30:] = ["dead"] * (N - 30)
    m["radio_groups"][30:] = [[[1, 2]]] * (N - 30)
    m["team_leader"][30:] = [-1] + [1] * (N - 31)  # one step without a leader
    v = chaos.judge(RUN, m, metrics(), 0, "", [])
    assert v.violations == [] and v.failovers == [{"signal": "SIGKILL", "s": 0.1}]


def test_the_nemesis_is_seeded_covers_every_kind_and_draws_only_faults_that_fire():
    teams = [(f"team-{m}.yaml", m) for m in range(2, 7)]
    a = chaos.draw_campaign(3, 30, 10, teams)
    assert a == chaos.draw_campaign(3, 30, 10, teams)
    assert a != chaos.draw_campaign(4, 30, 10, teams)
    kinds = {c: {f.split(":")[0] for r in a if r.clock == c for f in r.faults}
             for c in ("sim", "wall")}
    assert kinds == {"sim": set(chaos.LOCKSTEP_KINDS), "wall": set(chaos.KINDS)}
    for r in a:
        assert sum(f.startswith("kill") for f in r.faults) <= 1
        for f in r.faults:
            fault = parse_fault(f)
            assert cannot_fire(fault, list(range(r.robots)), r.steps * 0.1) is None
            end = fault.at + (fault.duration or 0.0)
            assert end + chaos.TRACE_AFTER_S + chaos.TRACE_WINDOW_S <= r.steps * 0.1
    durations = [parse_fault(f).duration for r in a for f in r.faults if "+" in f]
    assert min(durations) < 0.5 < max(durations)  # shorter and longer than the lease
    sides = chaos._sides(random.Random(1), 5)
    assert sorted(int(x) for part in sides.split("|") for x in part.split(",")) == list(range(5))


def test_bad_campaign_input_is_one_line_and_exit_2(tmp_path):
    for args in (["--robots", "3-2"], ["--robots", "1-3"], ["--robots", "x"],
                 ["--lockstep", "-1"], ["--lockstep", "0", "--wall", "0"], ["--jobs", "0"],
                 ["--steps", "10"], ["no-such-scenario"]):
        proc = rtt("chaos", *args, "--out", str(tmp_path / "c"))
        assert proc.returncode == 2, (args, proc.stderr)
        assert len(proc.stderr.strip().splitlines()) == 1, (args, proc.stderr)


def test_a_seeded_lockstep_campaign_has_no_violation_and_resumes(tmp_path):
    out = tmp_path / "chaos"
    args = ("chaos", "--lockstep", "4", "--wall", "0", "--robots", "2-3", "--seed", "5",
            "--out", str(out))
    proc = rtt(*args, timeout=1200)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["runs"] == 4 and summary["violations"] == 0
    for run in json.loads((out / "campaign.json").read_text())["runs"]:
        verdict = json.loads((out / "runs" / run["id"] / "verdict.json").read_text())
        assert verdict["violations"] == [] and verdict["command"].startswith("rtt run ")
    assert (out / "recovery_times.png").stat().st_size > 0
    again = rtt(*args, timeout=600)
    assert again.returncode == 0 and "skipped 4" in again.stdout, again.stdout + again.stderr


def _results(out) -> dict:
    """Per run: what it did (trace, modes, leaders, terms, faults) and its violations."""
    got = {}
    for d in sorted((out / "runs").iterdir()):
        m = json.loads((d / "metrics.json").read_text())
        v = json.loads((d / "verdict.json").read_text())
        pr = m["per_robot"]
        got[d.name] = (m["trace"], [[pr[r][f] for r in sorted(pr)] for f in ("mode", "leader",
                                                                              "term")],
                       m["faults_fired"], v["violations"],
                       v["command"].replace(str(out), "DIR"))  # the same line but for DIR
    return got


def test_a_campaign_on_a_two_worker_dask_cluster_gives_the_local_results(tmp_path):
    from distributed import LocalCluster

    args = ("chaos", "--lockstep", "2", "--wall", "0", "--robots", "2-2", "--seed", "11")
    local = rtt(*args, "--out", str(tmp_path / "local"), timeout=900)
    assert local.returncode == 0, local.stdout + local.stderr
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster:
        remote = rtt(*args, "--out", str(tmp_path / "cluster"), "--cluster",
                     cluster.scheduler_address, timeout=900)
    assert remote.returncode == 0, remote.stdout + remote.stderr
    assert _results(tmp_path / "cluster") == _results(tmp_path / "local")
    # An address nobody answers at is one line and exit 2.
    proc = rtt(*args, "--out", str(tmp_path / "none"), "--cluster", "tcp://127.0.0.1:9",
               timeout=120)
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
